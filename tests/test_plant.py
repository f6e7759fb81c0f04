"""The plant stepper: convergence, no aliasing, invariants, divergence reporting, batching."""

import numpy as np
import pytest

from ocp_crane import (CraneModel, CraneParams, Plant, SimulationDiverged, Sinusoid,
                       forcing_vector)

# a fixed input history [N]: accelerate, brake, coast (bang-bang-like move of ~1.2 m)
U_HISTORY = np.r_[np.full(10, 200.0), np.full(10, -200.0), np.zeros(40)]


def _open_loop(plant, u_history, forcing=None, x0=None):
    x = plant.model.rest_state() if x0 is None else x0
    xs = [x]
    for k, u in enumerate(u_history):
        x = plant.step(x, u, k * plant.dt, forcing)
        xs.append(x)
    return np.array(xs)


def test_response_converges_as_the_step_shrinks(model):
    forcing = forcing_vector([Sinusoid(50.0, 8.0), Sinusoid(20.0, 5.0)])
    """Both integrators converge at fourth order to the same answer (an independent-method
    check of the exponential integrator), and the default step is accurate to 1e-3 in every state."""
    ref = _open_loop(Plant(model, substeps=192, method="rk4"), U_HISTORY, forcing)
    for method, steps in (("rk4", (12, 24, 48)), ("etdrk4", (4, 8, 16))):
        runs = {n: _open_loop(Plant(model, substeps=n, method=method), U_HISTORY, forcing) for n in steps}
        errors = [np.abs(runs[n] - ref).max() for n in steps]
        # fourth order: halving the step divides the error by ~16 (here >= 6 in every state)
        assert errors[0] / errors[1] > 6 and errors[1] / errors[2] > 6, (method, errors)
    # The default (ETDRK4, 4 substeps) on this harsh input (bang-bang, 8 Hz force near mode 3):
    # measured state error 2.1e-4; relative to each output's peak x 2.8e-5, x' 2.6e-5,
    # w(L) 1.1e-5, w_t(L) 3.9e-4. (RK4 with 12 substeps: 2.8e-3, in the 18 Hz fourth mode.)
    default = _open_loop(Plant(model), U_HISTORY, forcing)
    assert np.abs(default - ref).max() < 1e-3
    y, y_ref = model.output(default), model.output(ref)
    rel = np.abs(y - y_ref).max(0) / np.abs(y_ref).max(0)
    np.testing.assert_array_less(rel[:4], [1e-4, 1e-4, 1e-4, 2e-3])


def test_default_substeps(model):
    assert Plant(model, dt=0.1).substeps == 4  # ETDRK4: 25 ms resolves the 8 Hz force
    plant = Plant(model, dt=0.1, method="rk4")  # RK4: the fastest mode sets the step
    h = plant.dt / plant.substeps
    assert h * model.max_frequency <= 1.0 < (plant.dt / (plant.substeps - 1)) * model.max_frequency


def test_tip_deflection_converges_in_the_number_of_modes():
    tips = {}
    for n in (4, 8):
        m = CraneModel(CraneParams(n_modes=n, n_quad=32))
        tips[n] = m.output(_open_loop(Plant(m), U_HISTORY))[:, 2]
    peak = np.abs(tips[8]).max()
    assert peak > 0.01  # the move really bends the load
    assert np.abs(tips[4] - tips[8]).max() < 0.01 * peak


def test_8hz_disturbance_is_not_aliased_to_2hz(model):
    """The force acts continuously inside each 0.1 s period: sampling it at 10 Hz would alias."""
    forcing = forcing_vector([Sinusoid(50.0, 8.0)])
    coarse_plant = Plant(model, dt=0.1)
    n = coarse_plant.substeps
    fine = Plant(model, dt=0.1 / n, substeps=1)  # the same substeps as the 0.1 s plant
    fine_run = _open_loop(fine, np.zeros(40 * n), forcing)
    xs = fine_run[10 * n:]  # 1..4 s sampled at 10 n Hz
    spectrum = np.abs(np.fft.rfft(xs[:, model.nz] - xs[:, model.nz].mean()))
    freqs = np.fft.rfftfreq(len(xs), d=fine.dt)
    assert freqs[np.argmax(spectrum)] == pytest.approx(8.0, abs=0.34)
    # the 0.1 s plant lands exactly on the fine plant's states at the sample times
    coarse = _open_loop(coarse_plant, np.zeros(40), forcing)
    np.testing.assert_allclose(coarse[1:], fine_run[n::n][:40], rtol=1e-9, atol=1e-12)
    # ... and differs from a force held at its 10 Hz samples (which sees a 2 Hz force)
    held = [forcing_vector(trolley_held=50 * np.sin(2 * np.pi * 8 * k * 0.1)) for k in range(40)]
    x, aliased = model.rest_state(), []
    plant = Plant(model, dt=0.1)
    for k in range(40):
        x = plant.step(x, 0.0, k * 0.1, held[k])
        aliased.append(x)
    assert np.abs(np.array(aliased)[:, 0] - coarse[1:, 0]).max() > 1e-3


def _free_motion(model, n_steps=300, dt=0.01):
    plant = Plant(model, dt=dt)
    x = model.rest_state()
    x[model.nz] = 1.0  # trolley and load moving together at 1 m/s
    x[model.nz + 1] = 0.3  # and the first mode swinging
    xs = [x]
    for k in range(n_steps):
        x = plant.step(x, 0.0, k * dt)
        xs.append(x)
    return np.array(xs)


def _series(f, xs):
    return np.array(f(xs.T)).ravel()


def test_consistent_model_energy_never_increases():
    model = CraneModel(CraneParams(model="consistent"))
    E = _series(model.energy, _free_motion(model))
    assert np.all(np.diff(E) <= 1e-9 * E[0])
    assert E[-1] < 0.9 * E[0]  # drag and damping really dissipate


def test_faithful_model_conserves_the_printed_momentum():
    model = CraneModel(CraneParams())  # drag on
    xs = _free_motion(model)
    P = _series(model.momentum, xs)
    p = model.params
    printed = p.total_mass * xs[:, model.nz] + p.mass_per_length * xs[:, model.nz + 1:] @ model.modes.coupling
    np.testing.assert_allclose(P, printed, rtol=1e-12)
    np.testing.assert_allclose(P, P[0], rtol=1e-10)  # RK4 keeps linear invariants exactly
    # the consistent model's momentum is not conserved: the water takes it
    cm = CraneModel(CraneParams(model="consistent"))
    Pc = _series(cm.momentum, _free_motion(cm))
    assert abs(Pc[-1] - Pc[0]) > 0.1 * abs(Pc[0])


def test_faithful_model_storage_never_increases_without_drag():
    """Its own storage function (trolley row scaled by m_e/m) is passive; the physical
    energy is not, even without drag: the added-mass reaction never reaches the trolley."""
    model = CraneModel(CraneParams(C_d=0.0))
    xs = _free_motion(model)
    S = _series(model.storage, xs)
    assert np.all(np.diff(S) <= 1e-9 * S[0])
    assert np.diff(_series(model.energy, xs)).max() > 1.0


def test_faithful_model_energy_can_rise_with_drag_a_known_flaw():
    """docs/decisions.md#model-variants: the drag of the load's absolute velocity never reaches the trolley, so with
    the trolley moving the faithful model's mechanical energy rises. Documented, not fixed."""
    model = CraneModel(CraneParams())
    S = _series(model.storage, _free_motion(model))
    assert np.diff(S).max() > 1.0  # joules gained in one 0.01 s step
    cm = CraneModel(CraneParams(model="consistent"))  # storage == energy there
    xs = _free_motion(cm)
    np.testing.assert_allclose(_series(cm.storage, xs), _series(cm.energy, xs), rtol=1e-12)


def test_batch_equals_single_runs_and_params_batch(model, plant):
    rng = np.random.default_rng(1)
    B = 5
    X = rng.normal(0, 0.05, (B, model.nx))
    U = rng.uniform(-200, 200, B)
    F = np.stack([forcing_vector([Sinusoid(a, 8.0)], trolley_held=c)
                  for a, c in rng.normal(0, 20, (B, 2))])
    P = np.stack([plant.param_vector(CraneParams(m_t=m, C_d=cd))
                  for m, cd in zip(rng.uniform(80, 120, B), rng.uniform(0.5, 1.0, B))])
    batch = plant.step(X, U, 0.3, F, P)
    for i in range(B):
        np.testing.assert_array_equal(batch[i], plant.step(X[i], U[i], 0.3, F[i], P[i]))
    # a parameter draw equals a plant built with those parameters
    other = Plant(CraneModel(CraneParams(m_t=P[0, 0], C_d=P[0, 7])))
    np.testing.assert_allclose(batch[0], other.step(X[0], U[0], 0.3, F[0]), rtol=1e-13, atol=1e-15)
    rk4 = Plant(model, method="rk4")  # the RK4 plant batches the same way
    batch = rk4.step(X, U, 0.3, F, P)
    np.testing.assert_array_equal(batch[3], rk4.step(X[3], U[3], 0.3, F[3], P[3]))


def test_divergence_is_reported_with_time_and_state(model):
    unstable = Plant(model, dt=0.1, substeps=1, method="rk4")  # h omega_max = 11.6: unstable
    x = model.rest_state()
    with pytest.raises(SimulationDiverged) as err:
        for k in range(200):
            x = unstable.step(x, 200.0, k * 0.1)
            unstable.check(x, (k + 1) * 0.1)
    exc = err.value
    assert exc.time > 0 and exc.state in model.state_labels
    assert f"t = {exc.time:.4f} s" in str(exc) and exc.state in str(exc)


def test_nan_state_is_reported(plant):
    x = plant.model.rest_state()
    x[3] = np.nan
    with pytest.raises(SimulationDiverged, match=r"at t = 1.5000 s: state q3 = nan is not finite"):
        plant.check(x, 1.5)
    X = np.zeros((3, plant.model.nx))
    X[2, 0] = 5e3
    with pytest.raises(SimulationDiverged, match=r"state x = 5000 left the envelope .*\(run 2 of the batch\)"):
        plant.check(X, 0.2)


def test_closed_loop_outputs_follow_per_run_parameters(model, plant):
    """Root shear EI w_yyy(0) uses each run's EI, not the plant model's."""
    from controllers import make_controller
    from studies.run import closed_loop

    R = np.zeros((21, 3))
    R[:, 0] = 1.0
    draws = [CraneParams(), CraneParams(EI=3.0e6)]
    runs = closed_loop(plant, make_controller("pid"), reference=R, seeds=[0, 1], params=draws)
    for run, p in zip(runs, draws):
        m = CraneModel(p)
        np.testing.assert_allclose(run.outputs, m.output(run.states), rtol=1e-12, atol=1e-12)
    assert not np.allclose(runs[0].outputs[:, 5], runs[1].outputs[:, 5])


def test_one_plant_shared_by_threads_gives_the_serial_bits(model):
    """Call buffers and the batch cache are per thread (a threaded Dask worker shares plants)."""
    import threading

    plant = Plant(model)
    draws = [plant.param_vector(CraneParams(m_t=m)) for m in (90.0, 130.0)]

    def run(p, batch):
        x = np.zeros((3, model.nx)) if batch else model.rest_state()
        for k in range(100):
            x = plant.step(x, 150.0 if batch else 150.0, k * 0.1, None, p)
        return x

    serial = [run(p, b) for p in draws for b in (False, True)]
    out = [None] * 4
    threads = [threading.Thread(target=lambda i=i, p=p, b=b: out.__setitem__(i, run(p, b)))
               for i, (p, b) in enumerate((p, b) for p in draws for b in (False, True))]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for a, b in zip(out, serial):
        np.testing.assert_array_equal(a, b)

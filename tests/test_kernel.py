"""The batched plant kernel: the symbolic step integrated by the same scheme, batch = single by construction.

The reference is the same period map evaluated by the CasADi virtual machine
(``Plant(..., compiled=False)``): no generated code, no hoisting, the forcing evaluated by
``sin`` at every stage time. The kernel must agree with it to 1e-12 (relative to the
state's scale) over whole 20 s closed loops of every controller, on both model variants,
with parameters that differ per run; a run must give the same bits alone and at any
position of any batch.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers import make_controller
from ocp_crane import CraneModel, CraneParams, Plant, Sinusoid, forcing_vector
from ocp_crane.batched import matvec_rows
from ocp_crane.kernel import LANES
from studies.run import closed_loop

CONTROLLERS = ("pid", "lqr", "hsmc", "nnsmc", "proposed")
K = 200  # 20 s at dt = 0.1 s
RTOL = 1e-12
#: A run whose states move by more than this when one ulp is added to its first input
#: amplifies any rounding (a limit cycle): its whole closed loop is compared step by step.
CHAOTIC = 1e-8


def _draws(variant):
    """Three runs that differ in every run-time parameter the kernel takes."""
    base = CraneParams(model=variant)
    return [base,
            dataclasses.replace(base, m_t=120.0, C_d=0.6, EI=1.8e6, current_speed=0.3, modal_damping_ratio=0.02),
            dataclasses.replace(base, m_r=40.0, C_a=1.0, c=15.0, d=0.45, rho=1000.0)]


def _forcing(n_runs, seed=0):
    """Every slot of both channels in use, a held noise per period and run."""
    rng = np.random.default_rng(seed)
    held = rng.normal(0.0, 20.0, (K, n_runs, 2))
    return np.stack([[forcing_vector([Sinusoid(20.0, 0.3), Sinusoid(20.0, 5.0, 0.3), Sinusoid(10.0, 8.0, -1.0)],
                                     [Sinusoid(30.0, 0.7)], trolley_held=h[0], distributed_held=h[1])
                      for h in row] for row in held])


def _reference():
    R = np.zeros((K + 1, 3))
    R[:, 0] = 1.2
    return R


@pytest.fixture(scope="module", params=["faithful", "consistent"])
def variant_setup(request):
    model = CraneModel(CraneParams(model=request.param))
    return {"kernel": Plant(model), "vm": Plant(model, compiled=False), "draws": _draws(request.param),
            "forcing": _forcing(3)}


def _scale_error(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


@pytest.mark.parametrize("name", CONTROLLERS)
def test_kernel_equals_the_vm_over_20_s_closed_loops_and_a_run_alone_its_batch(variant_setup, name):
    s = variant_setup
    ctrl = make_controller(name)  # closed_loop resets it: one controller serves every run below
    common = dict(reference=_reference(), forcing=s["forcing"], seeds=[0, 1, 2], params=s["draws"])
    fast = closed_loop(s["kernel"], ctrl, **common)
    ref = closed_loop(s["vm"], ctrl, **common)
    nudged = closed_loop(s["kernel"], ctrl, nudge=True, **common)
    vm = s["vm"]
    for i, (a, b, c) in enumerate(zip(fast, ref, nudged)):
        assert a.ok and b.ok, (a.status, b.status)
        # each period from the reference's own state and input: the kernel's step alone
        P = vm.param_vector(s["draws"][i])
        step = [s["kernel"].step(b.states[k], b.inputs[k], k * vm.dt, s["forcing"][k, i], P) for k in range(K)]
        assert _scale_error(np.array(step), b.states[1:]) <= RTOL, (name, i)
        if _scale_error(c.states, a.states) > CHAOTIC:
            continue  # a limit cycle: one ulp anywhere moves it (docs/reproducibility.md)
        assert _scale_error(a.states, b.states) <= RTOL, (name, i)
        np.testing.assert_allclose(a.outputs, b.outputs, rtol=0, atol=RTOL * np.abs(b.outputs).max())
        np.testing.assert_allclose(a.disturbance, b.disturbance, rtol=0, atol=RTOL * np.abs(b.disturbance).max())
    # the test can fail: the reference really is another computation, not the kernel again
    assert any(not np.array_equal(a.states, b.states) for a, b in zip(fast, ref))
    # the middle run alone: the same bits as in the batch
    alone = closed_loop(s["kernel"], ctrl, reference=_reference(), forcing=s["forcing"][:, 1:2], seeds=[1],
                        params=s["draws"][1:2])[0]
    for field in ("states", "outputs", "inputs", "disturbance"):
        np.testing.assert_array_equal(getattr(fast[1], field), getattr(alone, field), err_msg=f"{name}: {field}")


def test_nmpc_closed_loop_equals_the_vm_and_batch_equals_single(plant):
    """NMPC on a short run (its solves dominate the cost): the same two promises."""
    from controllers.nmpc import NmpcController, NmpcOptions

    vm = Plant(plant.model, compiled=False)
    draws, F = _draws("faithful")[:2], _forcing(2, seed=1)[:20]
    common = dict(reference=_reference()[:21], forcing=F, seeds=[0, 1], params=draws)
    ctrl = NmpcController(gains=NmpcOptions(horizon=10))
    fast = closed_loop(plant, ctrl, **common)
    ref = closed_loop(vm, ctrl, **common)
    alone = closed_loop(plant, ctrl, reference=_reference()[:21], forcing=F[:, 1:2], seeds=[1], params=draws[1:2])[0]
    for a, b in zip(fast, ref):
        assert a.ok and b.ok
        assert _scale_error(a.states, b.states) <= RTOL
    np.testing.assert_array_equal(fast[1].states, alone.states)


@pytest.mark.parametrize("method", ["etdrk4", "rk4"])
def test_every_position_and_batch_size_gives_the_same_bits(model, method):
    """Batch sizes across the lane blocks (padded tails), runs at every position, shared and
    per-run parameters: the step of a run depends on that run only."""
    plant = Plant(model, method=method)
    rng = np.random.default_rng(7)
    n = 2 * LANES + 1
    X = rng.normal(0.0, 0.05, (n, model.nx))
    U = rng.uniform(-200.0, 200.0, n)
    F = _forcing(n, seed=3)[5]
    P = plant.prepare([CraneParams(m_t=m, EI=e) for m, e in zip(rng.uniform(80, 120, n), rng.uniform(1.2e6, 1.8e6, n))])
    alone = np.stack([plant.step(X[i], U[i], 0.7, F[i], P[i]) for i in range(n)])
    for size in (1, 2, LANES - 1, LANES, LANES + 1, n):
        for start in {0, 1, n - size}:
            rows = slice(start, start + size)
            np.testing.assert_array_equal(plant.step(X[rows], U[rows], 0.7, F[rows], P[rows]), alone[rows])
    order = rng.permutation(n)
    np.testing.assert_array_equal(plant.step(X[order], U[order], 0.7, F[order], P[order]), alone[order])
    # one parameter set for every run (one block of constants) = the same set given per run
    shared = plant.step(X, U, 0.7, F, P[3])
    np.testing.assert_array_equal(shared, plant.step(X, U, 0.7, F, np.repeat(P[3:4], n, axis=0)))
    # and the kernel is the integrator of the VM's step
    vm = Plant(model, method=method, compiled=False)
    np.testing.assert_allclose(alone, vm.step(X, U, 0.7, F, P), rtol=0, atol=RTOL * np.abs(alone).max())


def test_bound_batch_writes_outputs_and_counts_runs_out_of_the_envelope(plant):
    model = plant.model
    n_k, B = 3, 5
    states = np.zeros((B, n_k + 1, model.nx))
    outputs = np.zeros((B, n_k + 1, 6))
    states[:, 0, model.nz] = np.linspace(-0.5, 0.5, B)
    states[3, 0, 0] = np.nan  # not finite
    states[4, 0, 0] = 2e3  # beyond the 1e3 m envelope
    by_k = states.transpose(1, 0, 2)
    u = np.full((n_k, B), 50.0)
    F = np.broadcast_to(_forcing(1)[0, 0], (n_k, B, plant.n_forcing))  # one forcing for every run
    forces = np.zeros((n_k, B, 2))
    bound = plant.bind(x=by_k, u=u, forcing=F, out=by_k[1:], outputs=outputs.transpose(1, 0, 2)[1:], forces=forces)
    assert bound.step(0, 0.3) == 2 and bound.first_bad == 3
    np.testing.assert_array_equal(outputs[:3, 1], matvec_rows(states[:3, 1], model.output_matrix))
    np.testing.assert_array_equal(states[:3, 1], plant.step(states[:3, 0], 50.0, 0.3, F[0, 0]))
    np.testing.assert_allclose(forces[0], plant.force(0.3, F[0]), rtol=1e-15, atol=1e-13)
    with pytest.raises(IndexError, match="sample 3 is outside"):
        bound.step(3, 0.3)
    with pytest.raises(ValueError, match="forcing has shape"):
        plant.bind(x=by_k, u=u, forcing=F[:, :2], out=by_k[1:])


def test_batched_set_up_equals_one_set_at_a_time_and_the_lu_formula(plant):
    """prepare() stacks the matrix exponentials: each set's coefficients are the bits
    etd_coefficients gives it alone, and the linear part from the symbolic model equals the
    modal matrices' (LU solves) to rounding."""
    from dataclasses import replace

    from ocp_crane.model import RUNTIME_PARAMETERS, modal_matrices

    draws = [CraneParams(m_t=m, C_a=c, modal_damping_ratio=z)
             for m, c, z in ((90.0, 0.7, 0.0), (110.0, 0.9, 0.01), (130.0, 1.0, 0.05))]
    P = plant.prepare(draws)
    fresh = Plant(plant.model)
    alone = [fresh.etd_coefficients(p) for p in P[::-1]][::-1]  # another order, one at a time
    for p, a in zip(P, alone):
        np.testing.assert_array_equal(plant.etd_coefficients(p), a)
    model, h = plant.model, plant.dt / plant.substeps
    nx, nz = model.nx, model.nz
    for p, coefficients in zip(P, alone):
        M, C, Km = modal_matrices(replace(model.params, **dict(zip(RUNTIME_PARAMETERS, p.tolist()))), model.modes)
        A = np.zeros((nx, nx))
        A[:nz, nz:] = np.eye(nz)
        A[nz:, :nz], A[nz:, nz:] = -np.linalg.solve(M, Km), -np.linalg.solve(M, C)
        from scipy.linalg import expm

        E = coefficients[:nx * nx].reshape(nx, nx, order="F")
        np.testing.assert_allclose(E, expm(A * h), rtol=0, atol=1e-13)

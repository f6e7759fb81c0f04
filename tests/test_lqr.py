"""LQR design, continuous and for the sampled loop: against independent Riccati solves, closed forms, stability."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg

from controllers.lqr import LQR_DESIGNS, LqrController, LqrWeights, design_lqr, discretize
from ocp_crane import CraneModel, CraneParams


@pytest.fixture(scope="module", params=[False, True], ids=["plain", "integral"])
def design(request):
    return design_lqr(CraneParams(), integral=request.param)


def test_gain_equals_direct_riccati_solution(design):
    P = scipy.linalg.solve_continuous_are(design.A, design.B, design.Q, design.R)
    K = np.linalg.solve(design.R, design.B.T @ P)
    np.testing.assert_allclose(design.P, P, rtol=1e-8, atol=1e-8 * np.abs(P).max())
    np.testing.assert_allclose(design.K, K, rtol=1e-8, atol=1e-8 * np.abs(K).max())
    n = CraneModel(CraneParams()).nx + design.integral
    assert design.K.shape == (1, n) and design.P.shape == (n, n)


def test_riccati_solution_is_the_closed_loop_cost_to_go(design):
    """Independent identity: ``P`` solves the closed-loop Lyapunov equation of ``Q + K^T R K``."""
    Acl = design.A - design.B @ design.K
    X = scipy.linalg.solve_continuous_lyapunov(Acl.T, -(design.Q + design.K.T @ design.R @ design.K))
    np.testing.assert_allclose(X, design.P, rtol=1e-6, atol=1e-8 * np.abs(design.P).max())
    assert np.all(np.linalg.eigvalsh(0.5 * (design.P + design.P.T)) > 0)


def test_closed_loop_linearized_system_is_stable(design):
    Acl = design.A - design.B @ design.K
    poles = np.linalg.eigvals(Acl)
    assert np.max(poles.real) < -0.1
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(design.closed_loop_poles), rtol=1e-8)
    # the gain applied at 10 Hz with a zero-order hold is still stable (the plant is sampled)
    Ad, Bd = discretize(design.A, design.B, 0.1)
    assert np.max(np.abs(np.linalg.eigvals(Ad - Bd @ design.K))) < 1.0


def test_scalar_closed_form():
    """Closed form of a double integrator (the rigid trolley), and weights passed through unchanged.

    For ``x'' = u / M``, ``Q = diag(q1, q2)``, ``R = r`` the LQR gain is
    ``K = [sqrt(q1/r), sqrt(q2/r + 2 M sqrt(q1/r))]``.
    """
    M, q1, q2, r = 150.0, 4.0, 1.0, 1 / 200.0**2
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1 / M]])
    import control

    K, _, _ = control.lqr(A, B, np.diag([q1, q2]), [[r]])
    k1 = np.sqrt(q1 / r)
    np.testing.assert_allclose(K[0], [k1, np.sqrt(q2 / r + 2 * M * k1)], rtol=1e-10)
    # and design_lqr passes its weights through unchanged
    d = design_lqr(CraneParams(n_modes=1), Q=np.diag([q1, 0, q2, 0]), R=r)
    np.testing.assert_array_equal(d.Q, np.diag([q1, 0, q2, 0]))
    assert d.R.shape == (1, 1) and d.R[0, 0] == r


def test_bryson_weights_and_bad_shapes():
    w = LqrWeights()
    Q, R = w.matrices(4)
    assert Q.shape == (10, 10) and Q[0, 0] == pytest.approx(1 / w.position**2)
    assert R[0, 0] == pytest.approx(1 / 200.0**2)
    with pytest.raises(ValueError, match="Q has shape"):
        design_lqr(CraneParams(), Q=np.eye(3))
    with pytest.raises(ValueError, match=r"LqrWeights\.position = -1\.0 is not allowed"):
        LqrWeights(position=-1.0)


def test_kalman_estimator_is_stable_and_tracks_the_plant(plant):
    """The estimator error of the current-form filter decays: spectral radius of (I - L C) Ad < 1."""
    ctrl = LqrController()
    n = ctrl._nx
    E = (np.eye(n) - ctrl._L @ ctrl._C) @ ctrl._Ad
    assert np.max(np.abs(np.linalg.eigvals(E))) < 1.0
    # on the faithful plant the estimate of the tip deflection follows the true one
    from studies.run import closed_loop

    from test_controllers import quintic_reference

    res = closed_loop(plant, ctrl, reference=quintic_reference(T=8.0), seeds=0)[0]
    err = res.signals["w_tip_hat"] - res.tip_deflection
    assert np.max(np.abs(err[20:])) < 0.1 * np.max(np.abs(res.tip_deflection)) + 1e-4


# -- the design for the sampled loop (the default) ------------------------------------------
@pytest.fixture(scope="module", params=[False, True], ids=["plain", "integral"])
def sampled_design(request):
    return design_lqr(CraneParams(), integral=request.param, dt=0.1)


def test_discrete_gain_equals_direct_discrete_riccati_solution(sampled_design):
    """Against scipy's DARE on an independently sampled model: ``K = (R dt + B'PB)^-1 B'PA``."""
    d, dt = sampled_design, 0.1
    M = scipy.linalg.expm(np.block([[d.A, d.B], [np.zeros((1, d.A.shape[0] + 1))]]) * dt)
    n = d.A.shape[0]
    Ad, Bd = M[:n, :n], M[:n, n:]
    P = scipy.linalg.solve_discrete_are(Ad, Bd, d.Q * dt, d.R * dt)
    K = np.linalg.solve(d.R * dt + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    np.testing.assert_allclose(d.K, K, rtol=1e-7, atol=1e-7 * np.abs(K).max())
    np.testing.assert_allclose(d.P, P, rtol=1e-7, atol=1e-7 * np.abs(P).max())
    assert d.discrete and d.dt == dt
    z = np.linalg.eigvals(Ad - Bd @ d.K)
    assert np.max(np.abs(z)) < 1.0
    np.testing.assert_allclose(np.sort_complex(z), np.sort_complex(d.closed_loop_poles), rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("dt", [None, 0.1], ids=["continuous", "discrete"])
@pytest.mark.parametrize("integral", [False, True], ids=["plain", "integral"])
def test_design_has_python_controls_bits_without_importing_it(dt, integral, fresh_imports):
    """design_lqr solves the Riccati equation as control.lqr / control.dlqr do with SciPy: the same bits."""
    d = design_lqr(CraneParams(), integral=integral, dt=dt)
    if dt is None:
        K, P, E = control.lqr(d.A, d.B, d.Q, d.R, method="scipy")
    else:
        K, P, E = control.dlqr(d.Ad, d.Bd, d.Q * dt, d.R * dt, method="scipy")
    for name, ours, theirs in (("K", d.K, K), ("P", d.P, P), ("poles", d.closed_loop_poles, E)):
        np.testing.assert_array_equal(ours, theirs, err_msg=name)
    assert "control" not in fresh_imports["lqr"], fresh_imports  # making an LQR does not import it
    with pytest.raises(ValueError, match=r"Q = .* a weight must be symmetric"):
        design_lqr(CraneParams(n_modes=1), Q=np.triu(np.ones((4, 4))), dt=dt)


def test_discrete_design_knows_the_aliased_modes_the_continuous_one_does_not():
    """The continuous gain sees the 3rd and 4th modes at 59.5 and 116 rad/s, above the Nyquist
    frequency (31.4 rad/s); sampled at 10 Hz they alias to about 3.3 and 9.8 rad/s, next to the
    first mode. The sampled design weights them there: every margin of the loop grows (measured:
    gain 3.71 -> 5.00, phase 22.6 -> 61.1 deg, delay 18 -> 66 ms, min |1 + L| 0.38 -> 0.80)."""
    from studies.analysis.margins import frequency_grid, frequency_response, lqr_system, loop_of, margins_of, plant_system

    plant = plant_system(CraneParams(), 0.1)
    m, distance = {}, {}
    for design in LQR_DESIGNS:
        loop = loop_of(lqr_system(LqrController(design=design)), plant)
        m[design] = margins_of(loop, delays=False)
        distance[design] = float(np.min(np.abs(1 + frequency_response(loop, frequency_grid(loop)))))
        assert m[design].stable and m[design].confirmed
    assert distance["discrete"] > 1.5 * distance["continuous"], distance
    assert m["discrete"].gain_margin > 1.2 * m["continuous"].gain_margin
    assert m["discrete"].phase_margin > 2 * m["continuous"].phase_margin
    assert m["discrete"].delay_margin > 2 * m["continuous"].delay_margin
    assert LqrController().design == "discrete"
    np.testing.assert_array_equal(LqrController(design="continuous").K_, design_lqr(CraneParams()).K[0])
    with pytest.raises(ValueError, match=r"LqrController\.design = 'sampled' is not allowed"):
        LqrController(design="sampled")
    with pytest.raises(ValueError, match=r"design_lqr\.dt = 0\.0 is not allowed"):
        design_lqr(CraneParams(), dt=0.0)


def test_discrete_design_chatters_less_at_about_the_same_mse(plant):
    """On the paper step (measured: chattering -42 %, MSE +1.5 %)."""
    import studies.metrics as M
    from studies.run import closed_loop

    ref = np.zeros((101, 3))
    ref[:, 0] = 1.2
    runs = {d: closed_loop(plant, LqrController(design=d), reference=ref)[0] for d in LQR_DESIGNS}
    assert M.chattering_energy(runs["discrete"]) < 0.7 * M.chattering_energy(runs["continuous"])
    assert M.mse(runs["discrete"]) < 1.05 * M.mse(runs["continuous"])

"""LQR design: against an independent Riccati solve, closed forms, and closed-loop stability."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from controllers.lqr import LqrController, LqrWeights, design_lqr, discretize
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

"""The tracking OCP and its transcription: LQR equivalence, solver agreement, integrators, checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg

from ocp_crane import CraneModel, CraneParams
from ocp_crane.ocp import (MultipleShooting, OcpWeights, SolverOptions, TrackingOcp, reference_states,
                           transcribe)

DT = 0.1


def zoh(A, B, dt):
    """Zero-order-hold discretization by one block exponential (independent of the OCP code)."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n:]


def sampled_lqr(model, w):
    """``(K, P)`` of the discrete LQR for the OCP's sampled stage cost ``dt (x'Qx + r u^2)``."""
    lin = model.linearize()
    Ad, Bd = zoh(lin.A, lin.B, DT)
    Q, R = DT * w.state_weight(model), DT * np.array([[w.input]])
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R)
    return np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)[0], P


@pytest.fixture(scope="module")
def small_model():
    return CraneModel(CraneParams(n_modes=2, n_quad=8))


def test_first_input_equals_discrete_lqr(model):
    """Cross-method: near rest with inactive bounds, the OCP's first input is the LQR input.

    The OCP's stage cost is ``dt (x'Qx + r u^2)`` on a sampled (zero-order-hold) model, so the
    LQR it reproduces is the sampled one: ``K`` from the discrete Riccati equation of the exact
    ZOH discretization (scipy, matrix exponential). With its ``P`` as the terminal cost the
    first input is ``-K x0`` for any horizon; the quadratic drag adds an error ``O(|x0|)``
    relative (measured: 1.7e-4 at |x0| ~ 1e-5, ten times less at 1e-6), so it must shrink
    tenfold with the deviation. IPOPT (which scales the tiny objective) solves it tightly.
    """
    w = OcpWeights(input_rate=0.0)
    K, P = sampled_lqr(model, w)
    direction = np.random.default_rng(3).standard_normal(model.nx)
    problem = TrackingOcp(model=model, weights=w, terminal=P)
    shooting = MultipleShooting(horizon=40, dt=DT, integrator="exp-rk4")
    solver = transcribe(problem, shooting, SolverOptions(method="ipopt", tol=1e-12))
    errors = []
    for scale in (1e-5, 1e-6):
        x0 = scale * direction
        sol = solver.solve(x0)
        assert sol.status == 0, sol.return_status
        assert abs(sol.u[0]) < 200.0  # the bound is inactive
        errors.append(abs(sol.u[0] / (-K @ x0) - 1))
    assert errors[0] < 1e-3
    assert errors[1] < errors[0] / 5  # the residual is the drag's, vanishing with the deviation


def test_long_horizon_without_terminal_cost_approaches_lqr(small_model):
    """Without a terminal cost only a long horizon recovers the LQR input (cost-to-go converges)."""
    m = small_model
    w = OcpWeights(input_rate=0.0)
    K, _ = sampled_lqr(m, w)
    x0 = np.zeros(m.nx)
    x0[0] = -1e-5
    errors = []
    for H in (5, 150):
        s = transcribe(TrackingOcp(model=m, weights=w), MultipleShooting(horizon=H, integrator="exp-rk4"),
                       SolverOptions(method="ipopt", tol=1e-12))
        sol = s.solve(x0)
        assert sol.status == 0
        errors.append(abs(sol.u[0] / (-K @ x0) - 1))
    assert errors[1] < 1e-3 < errors[0]


def step_problem(model, tip_bound=None):
    """The step 0 -> 1.2 m (the input bound is active), optionally with a tip-deflection bound."""
    w = OcpWeights()
    lin = model.linearize()
    P = scipy.linalg.solve_continuous_are(lin.A, lin.B, w.state_weight(model), np.array([[w.input]]))
    return TrackingOcp(model=model, weights=w, terminal=P, tip_bound=tip_bound)


SOLVER_CHOICES = [
    SolverOptions(method="ipopt", tol=1e-10),
    SolverOptions(method="fatrop", tol=1e-10),
    SolverOptions(method="sqp", qpsol="hpipm", tol=1e-10),
    SolverOptions(method="sqp", qpsol="qrqp", tol=1e-10),
    # first-order (ADMM) and proximal-point QP solvers: inexact multipliers, looser KKT test
    SolverOptions(method="sqp", qpsol="osqp", tol=1e-6),
    SolverOptions(method="sqp", qpsol="daqp", tol=1e-6),
    # our own Gauss-Newton SQP on the condensed, dense QP
    SolverOptions(method="sqp", qpsol="daqp", condensing="full", tol=1e-10),
    SolverOptions(method="sqp", qpsol="qpoases", condensing="full", tol=1e-10),
]
#: With the tip bound active too (OSQP, DAQP and qrqp do not converge on this one: see the report).
TIP_SOLVER_CHOICES = [SolverOptions(method="ipopt", tol=1e-10), SolverOptions(method="fatrop", tol=1e-8),
                      SolverOptions(method="sqp", qpsol="hpipm", tol=1e-8),
                      SolverOptions(method="sqp", qpsol="daqp", condensing="full", tol=1e-8)]


def _solve_all(problem, model, choices):
    shooting = MultipleShooting(horizon=8, integrator="exp-rk4")
    x_ref = reference_states(model, 1.2, 0.0)
    out = {}
    for opts in choices:
        solver = transcribe(problem, shooting, opts)
        out[opts.label] = (solver, solver.solve(model.rest_state(), x_ref=x_ref, u_prev=0.0))
    return out


@pytest.fixture(scope="module")
def step_solutions(model):
    return _solve_all(step_problem(model), model, SOLVER_CHOICES)


@pytest.fixture(scope="module")
def tip_solutions(model):
    return _solve_all(step_problem(model, tip_bound=0.02), model, TIP_SOLVER_CHOICES)


def _check_same_optimum(solutions, label, model):
    _, ref = solutions["ipopt"]
    solver, sol = solutions[label]
    assert sol.status == 0, f"{label}: {sol.return_status}"
    assert sol.objective == pytest.approx(ref.objective, rel=1e-6)
    # the problem is not trivial: the input bound is active
    assert np.max(np.abs(sol.u)) == pytest.approx(200.0, rel=1e-6)
    # the reported objective is the OCP's cost of the returned plan, which obeys the dynamics
    x_ref = reference_states(model, 1.2, 0.0)
    assert solver.objective(sol.x, sol.u, x_ref=x_ref) == pytest.approx(sol.objective, rel=1e-9)
    np.testing.assert_allclose(solver.simulate(sol.x[0], sol.u), sol.x, atol=1e-6)
    return sol


@pytest.mark.parametrize("label", [o.label for o in SOLVER_CHOICES])
def test_all_solvers_reach_the_same_optimum(label, step_solutions, model):
    _check_same_optimum(step_solutions, label, model)


@pytest.mark.parametrize("label", [o.label for o in TIP_SOLVER_CHOICES])
def test_solvers_agree_with_an_active_tip_bound(label, tip_solutions, model):
    sol = _check_same_optimum(tip_solutions, label, model)
    tips = sol.x[1:] @ model.linearize().C[2]
    assert np.max(np.abs(tips)) == pytest.approx(0.02, rel=1e-4)


def test_rti_from_the_solution_stays_there(step_solutions, model):
    """One SQP iteration warm-started at the optimum does not move (it is a fixed point)."""
    _, ref = step_solutions["sqp-gn-hpipm"]
    rti = transcribe(step_problem(model), MultipleShooting(horizon=8, integrator="exp-rk4"),
                     SolverOptions(rti=True))
    sol = rti.solve(model.rest_state(), x_ref=reference_states(model, 1.2, 0.0), guess=(ref.x, ref.u))
    assert sol.status in (0, 1) and sol.iterations <= 1
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-5)


@pytest.mark.parametrize("integrator", ["rk4", "exp-rk4"])
def test_integrators_converge_to_the_plant(model, plant, integrator):
    """Both interval integrators approach the plant's fine RK4 as their substep shrinks."""
    x0 = model.rest_state()
    x0[model.nz], x0[model.nz + 1] = 0.5, 0.02
    u = 80.0
    exact = x0
    for _ in range(10):
        exact = plant.step(exact, u, 0.0)
    errs = []
    for n in ((6, 12) if integrator == "rk4" else (1, 4)):
        f = MultipleShooting(integrator=integrator, substeps=n).interval(model)
        x = x0
        for _ in range(10):
            x = np.array(f(x, u)).reshape(-1)
        errs.append(np.max(np.abs(x - exact)))
    assert errs[1] < errs[0] / 4
    assert errs[1] < 1e-3


def test_exp_rk4_linearization_is_the_exact_zoh(small_model):
    import casadi as ca

    m = small_model
    f = MultipleShooting(integrator="exp-rk4").interval(m)
    x, u = ca.SX.sym("x", m.nx), ca.SX.sym("u")
    jac = ca.Function("j", [x, u], [ca.jacobian(f(x, u), x), ca.jacobian(f(x, u), u)])
    A, B = (np.array(v) for v in jac(np.zeros(m.nx), 0.0))
    lin = m.linearize()
    Ad, Bd = zoh(lin.A, lin.B, DT)
    np.testing.assert_allclose(A, Ad, atol=1e-12)
    np.testing.assert_allclose(B, Bd, atol=1e-12)


def test_infeasible_tip_bound_is_reported_not_raised(small_model):
    m = small_model
    x0 = m.rest_state()
    x0[1] = 0.02  # tip deflection 0.04 m, cannot drop to 1 mm within one sample
    s = transcribe(TrackingOcp(model=m, tip_bound=1e-3), MultipleShooting(horizon=5, integrator="exp-rk4"))
    sol = s.solve(x0)
    assert sol.status != 0 and not sol.success


def test_options_are_checked(model):
    with pytest.raises(ValueError, match=r"OcpWeights\.input = 0\.0 is not allowed"):
        OcpWeights(input=0.0)
    with pytest.raises(ValueError, match=r"OcpWeights\.tip = -1\.0 is not allowed"):
        OcpWeights(tip=-1.0)
    with pytest.raises(ValueError, match=r"MultipleShooting\.horizon = 0 is not allowed"):
        MultipleShooting(horizon=0)
    with pytest.raises(ValueError, match=r"MultipleShooting\.integrator = 'euler' is not allowed"):
        MultipleShooting(integrator="euler")
    with pytest.raises(ValueError, match=r"SolverOptions\.qpsol = 'cplex' is not allowed"):
        SolverOptions(qpsol="cplex")
    with pytest.raises(ValueError, match=r"hessian = 'exact' is not allowed with method = 'sqp'"):
        SolverOptions(hessian="exact")
    with pytest.raises(ValueError, match=r"rti = True is not allowed with method = 'ipopt'"):
        SolverOptions(method="ipopt", rti=True)
    with pytest.raises(ValueError, match=r"TrackingOcp\.tip_bound = 0\.0 is not allowed"):
        TrackingOcp(model=model, tip_bound=0.0)
    with pytest.raises(ValueError, match=r"TrackingOcp\.terminal has shape \(3, 3\)"):
        TrackingOcp(model=model, terminal=np.eye(3))
    with pytest.raises(dataclasses.FrozenInstanceError):
        OcpWeights().tip = 1.0


# -- the real-time iteration split into preparation and feedback ------------------------
RTI_CHOICES = [SolverOptions(rti=True), SolverOptions(rti=True, qpsol="daqp", condensing="full"),
               SolverOptions(rti=True, qpsol="qpoases", condensing="full")]


def _rti_loop(solver, model, K, split, kick=None):
    """A closed loop on the transcription's own model; ``split``: prepare from the prediction."""
    x_ref = reference_states(model, 1.2, 0.0)
    x, u_prev, guess, prep, us = model.rest_state(), 0.0, None, None, []
    for k in range(K):
        if split and prep is not None:
            sol = solver.feedback(prep, x, x_ref=x_ref, u_prev=u_prev)
        else:
            sol = solver.solve(x, x_ref=x_ref, u_prev=u_prev, guess=guess)
        assert sol.success and sol.feedback_time > 0 and sol.prepare_time > 0
        assert sol.solve_time == sol.prepare_time + sol.feedback_time
        u_prev = float(sol.u[0])
        guess = (np.vstack([sol.x[1:], sol.x[-1:]]), np.r_[sol.u[1:], sol.u[-1]])
        x = np.array(solver.interval(x, u_prev)).reshape(-1)
        if split:  # the predicted state is exact: the plant is the transcription's model
            prep = solver.prepare((np.vstack([x, guess[0][1:]]), guess[1]), u_prev=u_prev)
        us.append(u_prev)
    return np.array(us)


@pytest.mark.parametrize("opts", RTI_CHOICES, ids=lambda o: o.label)
def test_split_rti_equals_the_undivided_rti_when_the_prediction_is_exact(model, opts):
    solver = transcribe(step_problem(model), MultipleShooting(horizon=8, integrator="exp-rk4"), opts)
    whole = _rti_loop(solver, model, 25, split=False)
    split = _rti_loop(solver, model, 25, split=True)
    assert np.max(np.abs(whole)) > 200.0 - 1e-6  # the input bound is active on the way
    np.testing.assert_allclose(split, whole, rtol=0, atol=1e-9)


def test_condensed_rti_solves_the_same_qp_as_the_structured_one(model):
    """With the tip bound active: the dense QP in the inputs has the structured QP's solution."""
    problem = step_problem(model, tip_bound=0.02)
    shooting = MultipleShooting(horizon=8, integrator="exp-rk4")
    x_ref = reference_states(model, 1.2, 0.0)
    ref = transcribe(problem, shooting, SolverOptions(rti=True)).solve(model.rest_state(), x_ref=x_ref)
    for opts in RTI_CHOICES[1:]:
        sol = transcribe(problem, shooting, opts).solve(model.rest_state(), x_ref=x_ref)
        assert sol.status == 1 and sol.success, sol.return_status
        np.testing.assert_allclose(sol.u, ref.u, atol=1e-6)
        assert sol.objective == pytest.approx(ref.objective, rel=1e-9)
        assert np.max(np.abs(sol.x[1:] @ model.linearize().C[2])) == pytest.approx(0.02, rel=1e-6)


def test_feedback_from_a_predicted_state_errs_by_the_product_of_deviation_and_step(model):
    """Jacobians at the prediction ``x_p``: the inputs differ from the undivided RTI at ``x0`` by
    ``O(|x0 - x_p| |d|)``, linear in the deviation and a small part of the feedback's response."""
    solver = transcribe(step_problem(model), MultipleShooting(horizon=8, integrator="exp-rk4"), RTI_CHOICES[2])
    x_ref = reference_states(model, 1.2, 0.0)
    x, u_prev, guess = model.rest_state(), 0.0, None
    for _ in range(12):  # a moving state, away from the bound
        sol = solver.solve(x, x_ref=x_ref, u_prev=u_prev, guess=guess)
        guess, u_prev = (np.vstack([sol.x[1:], sol.x[-1:]]), np.r_[sol.u[1:], sol.u[-1]]), float(sol.u[0])
        x = np.array(solver.interval(x, u_prev)).reshape(-1)
    prep = solver.prepare((np.vstack([x, guess[0][1:]]), guess[1]), u_prev=u_prev)
    at_x = solver.solve(x, x_ref=x_ref, u_prev=u_prev, guess=guess).u
    np.testing.assert_allclose(solver.feedback(prep, x, x_ref=x_ref, u_prev=u_prev).u, at_x, atol=1e-9)
    dev = np.random.default_rng(1).standard_normal(x.size) * np.maximum(np.abs(x), 1e-3)
    errors, responses = [], []
    for eps in (0.1, 0.05, 0.025):
        x0 = x + eps * dev
        exact = solver.solve(x0, x_ref=x_ref, u_prev=u_prev, guess=guess).u
        errors.append(np.max(np.abs(solver.feedback(prep, x0, x_ref=x_ref, u_prev=u_prev).u - exact)))
        responses.append(np.max(np.abs(exact - at_x)))
    assert all(e < 1e-2 * r for e, r in zip(errors, responses))
    assert errors[0] / errors[1] == pytest.approx(2, rel=0.25) and errors[1] / errors[2] == pytest.approx(2, rel=0.25)


def test_condensing_and_preparation_arguments_are_checked(model):
    with pytest.raises(ValueError, match=r"SolverOptions\.condensing = 'partial' is not allowed"):
        SolverOptions(rti=True, condensing="partial")
    with pytest.raises(ValueError, match=r"condensing = 'full' is not allowed with method = .ipopt."):
        SolverOptions(method="ipopt", qpsol="daqp", condensing="full")
    with pytest.raises(ValueError, match=r"condensing = 'full' is not allowed .* qpsol = 'hpipm'"):
        SolverOptions(rti=True, condensing="full")
    a = transcribe(step_problem(model), MultipleShooting(horizon=3), SolverOptions(rti=True))
    b = transcribe(step_problem(model), MultipleShooting(horizon=3), SolverOptions(rti=True))
    prep = a.prepare(a.initial_guess(model.rest_state()))
    with pytest.raises(ValueError, match="Preparation made by this solver"):
        b.feedback(prep, model.rest_state())


def _closed_loop_cost(model, problem, xs, us):
    """``sum_k dt [e'Qe + r u^2 + r_du (du/dt)^2]`` of a closed loop (states (K+1, nx), inputs (K,))."""
    w, e = problem.weights, xs[:-1] - reference_states(model, 1.2, 0.0)[0]
    du = np.diff(np.r_[0.0, us]) / DT
    return float(DT * (np.einsum("ki,ij,kj->", e, problem.state_weight, e) + w.input * us @ us
                       + w.input_rate * du @ du))


def _loop(solver, model, K):
    """A closed loop on the transcription's own model, warm-started by the shifted plan."""
    x_ref = reference_states(model, 1.2, 0.0)
    x, u_prev, guess, xs, us = model.rest_state(), 0.0, None, [model.rest_state()], []
    for _ in range(K):
        sol = solver.solve(x, x_ref=x_ref, u_prev=u_prev, guess=guess)
        assert sol.success, sol.return_status
        u_prev = float(sol.u[0])
        guess = (np.vstack([sol.x[1:], sol.x[-1:]]), np.r_[sol.u[1:], sol.u[-1]])
        x = np.array(solver.interval(x, u_prev)).reshape(-1)
        xs.append(x)
        us.append(u_prev)
    return np.array(xs), np.array(us)


def test_condensed_closed_loops_cost_what_the_independent_solvers_cost(model):
    """The compiled condensing (preparation and feedback) against solvers that do not condense:
    the real-time iteration's closed loop is the structured HPIPM one's (the same QP per sample),
    and the converged condensed SQP's costs what IPOPT's does to the optimum's tolerance (1e-6)."""
    problem = step_problem(model)
    shooting = MultipleShooting(horizon=8, integrator="exp-rk4")
    loops = {o.label: _loop(transcribe(problem, shooting, o), model, 25) for o in (
        SolverOptions(rti=True), SolverOptions(rti=True, qpsol="daqp", condensing="full"),
        SolverOptions(method="ipopt", tol=1e-10), SolverOptions(qpsol="daqp", condensing="full", tol=1e-10))}
    cost = {k: _closed_loop_cost(model, problem, *v) for k, v in loops.items()}
    assert np.max(np.abs(loops["sqp-gn-hpipm-rti"][1])) > 200.0 - 1e-6  # the input bound is active on the way
    np.testing.assert_allclose(loops["sqp-gn-daqp-rti-condensed"][1], loops["sqp-gn-hpipm-rti"][1], atol=1e-4)
    assert cost["sqp-gn-daqp-rti-condensed"] == pytest.approx(cost["sqp-gn-hpipm-rti"], rel=1e-9)
    assert cost["sqp-gn-daqp-condensed"] == pytest.approx(cost["ipopt"], rel=1e-6)
    assert cost["sqp-gn-daqp-rti-condensed"] != cost["ipopt"]  # the RTI is not the converged loop

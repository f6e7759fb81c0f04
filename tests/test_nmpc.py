"""NMPC controller: closed loop on the faithful plant, fallbacks, failure counting, design models.

The common contract (batch = single runs, seeding, clipping, info keys) is checked for NMPC by
``tests/test_controllers.py`` like for every registered controller.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.nmpc import FALLBACK_CODES, NmpcController, NmpcOptions, default_solver
from ocp_crane import CraneParams
from ocp_crane import SolverOptions
from studies.run import closed_loop
from helpers import quintic_reference, settling_time

DT = 0.1


def test_quintic_reference_is_rest_to_rest():
    r = quintic_reference()
    assert r[0, 0] == 0.0 and r[-1, 0] == pytest.approx(1.2)
    np.testing.assert_allclose(r[[0, 50, -1], 1:], 0.0, atol=1e-12)
    assert np.all(np.diff(r[:, 0]) >= 0)


@pytest.fixture(scope="module", params=[pytest.param("converged", marks=pytest.mark.slow), "rti"])
def smooth_run(request, plant):
    solver = SolverOptions(rti=request.param == "rti")
    ctrl = NmpcController(gains=NmpcOptions(solver=solver))
    res = closed_loop(plant, ctrl, reference=quintic_reference(), seeds=0)[0]
    return request.param, ctrl, res


def test_closed_loop_settles_with_the_input_in_bounds(smooth_run):
    mode, ctrl, res = smooth_run
    assert res.ok, res.status
    ts = settling_time(res.time, res.position, 1.2)
    assert ts <= 15.0, f"{mode}: settling time {ts} s"
    assert abs(res.position[-1] - 1.2) <= 0.024
    # the OCP keeps the input inside the bounds by itself: nothing is clipped
    assert np.all(np.abs(res.signals["u_raw"]) <= 200.0 + 1e-6)
    assert np.all(np.abs(res.inputs) <= 200.0)
    assert ctrl.n_failures_.tolist() == [0]
    assert np.all(res.signals["fallback"] == 0)
    assert np.any(res.signals["iterations"] >= 1)  # at rest on target the first guess is optimal
    if mode == "rti":
        assert np.all(res.signals["iterations"] <= 1)


def test_design_model_may_differ_from_the_plant(plant):
    """Two modes, 8 drag nodes and a 20 % heavier trolley, on the faithful 4-mode plant."""
    design = CraneParams(n_modes=2, n_quad=8, m_t=120.0)
    ctrl = NmpcController(gains=NmpcOptions(horizon=15, solver=SolverOptions(tol_du=1e-2)), design_params=design)
    assert ctrl.model.nx == 6
    res = closed_loop(plant, ctrl, reference=quintic_reference(), seeds=0)[0]
    assert res.ok, res.status
    assert settling_time(res.time, res.position, 1.2) <= 15.0
    assert np.all(np.abs(res.inputs) <= 200.0)


def test_infeasible_tip_bound_falls_back_and_is_counted(plant):
    """A 1 mm tip bound from a 4 cm initial tip deflection: no plan exists, LQR takes over."""
    solver = SolverOptions(max_iter=10)
    ctrl = NmpcController(gains=NmpcOptions(horizon=5, tip_bound=1e-3, solver=solver))
    x0 = plant.model.rest_state()
    x0[1] = 0.02  # q1: tip deflection 0.04 m
    ref = quintic_reference(T=2.0)
    res = closed_loop(plant, ctrl, reference=ref, x0=x0, seeds=0)[0]
    assert res.ok and len(res.time) == len(ref)
    status, fallback = res.signals["status"], res.signals["fallback"]
    assert ctrl.n_failures_[0] == np.count_nonzero(status != 0) > 0
    assert fallback[0] == 2  # no previous plan at the first sample: LQR
    assert np.all((fallback != 0) == (status != 0))
    assert np.all(np.abs(res.inputs) <= 200.0)
    assert set(np.unique(fallback)) <= set(FALLBACK_CODES)


def test_failed_solve_uses_the_shifted_plan_then_lqr():
    """Forced failures: the next inputs of the last plan are applied in turn, then the LQR law."""
    H = 4
    ctrl = NmpcController(gains=NmpcOptions(horizon=H, solver=SolverOptions(tol_du=1e-2)))
    real_solve = ctrl.solver_.solve
    failing = {"on": False}

    def solve(*args, **kwargs):
        sol = real_solve(*args, **kwargs)
        return dataclasses.replace(sol, status=3, success=False) if failing["on"] else sol

    ctrl.solver_.solve = solve
    ctrl.reset(seed=0, batch_size=1)
    y = np.zeros((1, 5))
    r = np.array([[1.2, 0.0, 0.0]])
    u0, info = ctrl.step(0.0, y, r)
    plan_u = ctrl.plans_[0][1].copy()
    assert info["fallback"][0] == 0 and u0[0] == pytest.approx(plan_u[0])
    failing["on"] = True
    for k in range(1, H):
        u, info = ctrl.step(k * DT, y, r)
        assert info["fallback"][0] == 1 and info["status"][0] == 3
        assert u[0] == plan_u[k]
    u, info = ctrl.step(H * DT, y, r)
    assert info["fallback"][0] == 2  # the plan is used up: LQR (checked in the next test)
    assert ctrl.n_failures_[0] == H
    failing["on"] = False
    u, info = ctrl.step((H + 1) * DT, y, r)
    assert info["fallback"][0] == 0 and ctrl.n_failures_[0] == H


def test_lqr_fallback_is_the_riccati_law():
    """With no plan, the input is ``-K (x_hat - x_ref)`` for the terminal cost's Riccati gain."""
    ctrl = NmpcController(gains=NmpcOptions(horizon=3, tip_bound=1e-4, solver=SolverOptions(tol_du=1e-2)))
    ctrl.reset(seed=0, batch_size=1)
    y = np.array([[0.1, 0.0, 0.04, 0.0, 0.01]])  # deflected tip: the 0.1 mm bound is infeasible
    r = np.array([[1.2, 0.0, 0.0]])
    x_hat = ctrl.x_pred_ + (y - ctrl.x_pred_ @ ctrl._C.T) @ ctrl._L.T
    u, info = ctrl.step(0.0, y, r)
    assert info["fallback"][0] == 2
    x_ref = np.zeros(ctrl.model.nx)
    x_ref[0] = 1.2
    assert u[0] == pytest.approx(float(np.clip(-ctrl.lqr_.K[0] @ (x_hat[0] - x_ref), -200, 200)), rel=1e-12)


def test_options_are_checked():
    with pytest.raises(ValueError, match=r"NmpcOptions\.horizon = 0 is not allowed"):
        NmpcOptions(horizon=0)
    with pytest.raises(ValueError, match=r"NmpcOptions\.terminal = 'dare' is not allowed"):
        NmpcOptions(terminal="dare")
    with pytest.raises(ValueError, match=r"NmpcOptions\.tip_bound = -1\.0 is not allowed"):
        NmpcOptions(tip_bound=-1.0)
    with pytest.raises(ValueError, match=r"NmpcOptions\.measurement_std"):
        NmpcOptions(measurement_std=(1.0, 1.0))
    with pytest.raises(ValueError, match="gains"):
        NmpcController(gains=object())
    with pytest.raises(dataclasses.FrozenInstanceError):
        NmpcOptions().horizon = 3


def test_feedback_and_preparation_times_are_in_info_every_step(smooth_run):
    mode, ctrl, res = smooth_run
    fb, prep, solve = (res.signals[k] for k in ("feedback_time", "prepare_time", "solve_time"))
    assert np.all(fb > 0) and np.all(prep >= 0)
    # measured inside the step: together no more than its compute time (B = 1)
    assert np.all(fb + prep <= res.compute_time)
    np.testing.assert_allclose(solve, fb + prep, rtol=1e-15)
    if mode == "rti":  # after every sample the next one is prepared (the plan never fails here)
        assert np.all(prep > 0)
    else:
        assert np.all(prep == 0)


def test_split_rti_controller_stays_close_to_the_undivided_one(plant):
    """Preparing from the Kalman prediction instead of the estimate: the inputs differ by the
    product of the innovation and the step, far below the inputs themselves."""
    def run(split):
        ctrl = NmpcController(gains=NmpcOptions(solver=SolverOptions(rti=True)))
        if not split:  # drop every preparation: each sample is one undivided iteration, as before
            step = ctrl._step

            def undivided(t, y, r):
                ctrl.prepared_ = [None] * len(ctrl.prepared_)
                return step(t, y, r)

            ctrl._step = undivided
        return closed_loop(plant, ctrl, reference=quintic_reference(T=6.0), seeds=0)[0]

    split, whole = run(True), run(False)
    assert split.ok and whole.ok
    assert np.all(whole.signals["prepare_time"] > 0) and np.max(np.abs(whole.inputs)) > 40.0
    diff = np.max(np.abs(split.inputs - whole.inputs))
    assert 0 < diff < 1e-2  # N (measured 2.5e-4 N; the inputs reach 42 N)
    np.testing.assert_allclose(split.position, whole.position, atol=1e-5)


def test_options_from_plain_tables_as_a_study_file_gives_them():
    o = NmpcOptions(solver={"rti": True, "jit": False}, weights={"tip": 10.0})
    assert o.solver == dataclasses.replace(default_solver(), jit=False) and o.weights.tip == 10.0  # on the default
    assert o.weights.position == NmpcOptions().weights.position
    with pytest.raises(ValueError, match="NmpcOptions.solver has no field 'rtii'"):
        NmpcOptions(solver={"rtii": True})
    with pytest.raises(ValueError, match=r"SolverOptions\.rti = True is not allowed with method = 'ipopt'"):
        NmpcOptions(solver={"rti": True, "method": "ipopt"})

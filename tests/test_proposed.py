"""The proposed controller: sign convention, adaptive and NN update directions, the NN's effect."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controllers.proposed import ProposedController, ProposedGains
from ocp_crane import forcing_vector
from studies.run import closed_loop
from test_controllers import quintic_reference

REQUIRED_SIGNALS = {"s0", "s1", "s2", "theta", "sigma", "u_psi", "eta"}
K = 200  # 20 s at 10 Hz


def hold(F: float) -> tuple[np.ndarray, np.ndarray]:
    """Hold ``x_d = 0`` for 20 s under a constant trolley force ``F`` [N]: (reference, forcing)."""
    return np.zeros((K + 1, 3)), np.tile(forcing_vector(trolley_held=F), (K, 1))


def steady_error(res) -> float:
    """Mean position error over the last 5 s [m]."""
    return float(np.mean(res.error[res.time >= 15.0]))


def test_signals_listed():
    assert REQUIRED_SIGNALS <= set(ProposedController.signal_names)


def test_printed_sign_convention_diverges(plant):
    """As printed (``e1 = x_d - x``) every feedback path has the wrong sign: the trolley runs away.

    With our ``e1 = x - x_d`` the same gains track the smooth move within 0.2 m; with the
    printed sign the input saturates and the trolley leaves at up to 200 N (tens of metres in
    20 s), or the plant's envelope stops the run.
    """
    ref = quintic_reference()
    good = closed_loop(plant, ProposedController(), reference=ref, seeds=0)[0]
    bad = closed_loop(plant, ProposedController(gains=ProposedGains(sign_convention="printed")),
                      reference=ref, seeds=0, throw=False)[0]
    assert good.ok and np.max(np.abs(good.error)) < 0.2
    assert (not bad.ok) or np.max(np.abs(bad.error)) > 10.0
    # and it is a runaway, not an oscillation: the error grows monotonically in magnitude at the end
    tail = np.abs(bad.error[len(bad.error) // 2:])
    assert np.all(np.diff(tail) >= 0)


@pytest.fixture(scope="module")
def disturbed_run(plant):
    """20 s holding x_d = 0 against +30 N on the trolley, stepping by hand to see W and h."""
    model = plant.model
    ctrl = ProposedController()
    ctrl.reset(seed=3)
    r = np.zeros((1, 3))
    F = forcing_vector(trolley_held=30.0)
    X = model.rest_state()
    rows = []
    for k in range(K):
        y = model.measure(X)[None, :]
        h = ctrl.hidden(y, r)[0]
        W0 = ctrl.weights_[0]
        u, info = ctrl.step(k * plant.dt, y, r)
        rows.append((info["s0"][0], info["theta"][0], info["u_ad"][0], h, W0, ctrl.weights_[0],
                     ctrl.theta_[0], info["u_psi"][0], X[0]))
        X = plant.step(X, float(u[0]), k * plant.dt, F)
    return rows


def test_adaptive_law_moves_against_s0(disturbed_run):
    s0 = np.array([r[0] for r in disturbed_run])
    theta_before = np.array([r[1] for r in disturbed_run])
    u_ad = np.array([r[2] for r in disturbed_run])
    theta_after = np.array([r[6] for r in disturbed_run])
    assert np.all(theta_after - theta_before <= 0)  # Theta' = -gamma s0^2
    np.testing.assert_allclose(theta_after - theta_before, -2.5 * s0**2 * 0.1, rtol=0, atol=1e-12)
    assert theta_after[-1] < theta_before[0]
    assert np.all(u_ad * s0 <= 0)  # sigma Theta s0 pushes u against s0 (Theta < 0)
    # the disturbance pushes x forward, so s0 > 0 and the adaptive term pulls back
    x = np.array([r[8] for r in disturbed_run])
    assert x[-1] > 0 and np.mean(s0[100:]) > 0 and np.mean(u_ad[100:]) < 0


def test_nn_update_moves_against_s0(disturbed_run):
    """``W <- W - eta s0 h dt``: the change of the NN output at the same input opposes ``s0``."""
    s0 = np.array([r[0] for r in disturbed_run])
    change = np.array([(r[5] - r[4]) @ r[3] for r in disturbed_run])  # (W_{k+1} - W_k)^T h_k
    u_psi = np.array([r[7] for r in disturbed_run])
    assert np.all(change * s0 <= 0)
    assert np.sum(change * s0 < 0) > K // 2
    np.testing.assert_allclose(u_psi[0], 0.0)  # W(0) = 0
    assert u_psi[-1] < 0  # the compensator has started to oppose the +30 N


@pytest.fixture(scope="module")
def ablation(plant):
    """Steady error against +30 N: without the NN, with it, and with scaled learning rates."""
    ref, F = hold(30.0)
    base = ProposedGains()
    variants = {"off": replace(base, compensator=False), "published": base}
    for scale in (1e3, 1e5):
        variants[f"x{scale:g}"] = replace(base, eta_min=base.eta_min * scale, eta_max=base.eta_max * scale)
    return {k: steady_error(closed_loop(plant, ProposedController(gains=g), reference=ref, forcing=F,
                                        seeds=0)[0]) for k, g in variants.items()}


def test_nn_is_inert_with_published_rates(ablation):
    """With eta in [3e-4, 1.2e-3] the NN changes the steady error by < 1 % (measured: 0.03 %)."""
    off, on = ablation["off"], ablation["published"]
    assert off > 0.01  # a real steady error to reduce (measured 0.034 m)
    assert on <= off  # it moves in the right direction ...
    assert (off - on) / off < 0.01  # ... but negligibly


def test_nn_reduces_steady_error_when_scaled(ablation):
    """Scaled by 1e3 (1e5) the same NN removes ~24 % (~100 %) of the steady error.

    Measured over seeds 0-9 (hidden weights): 0.0261 +- 0.0017 m and -0.0005 +- 0.0001 m
    against 0.0344 m without the NN; 1e4 gives 0.004 +- 0.003 m (seed-dependent, not tested).
    """
    off = ablation["off"]
    assert ablation["x1000"] < 0.9 * off
    assert abs(ablation["x100000"]) < 0.05 * off


def test_options_projection_and_anti_windup(plant):
    step = np.zeros((K + 1, 3))
    step[:, 0] = 1.2  # a step: the input saturates at first
    g = ProposedGains(theta_projection=True, theta_min=-50.5)
    res = closed_loop(plant, ProposedController(gains=g), reference=step, seeds=0)[0]
    assert np.all((res.signals["theta"] >= -50.5) & (res.signals["theta"] <= 0))
    assert res.signals["theta"].min() == pytest.approx(-50.5)  # the bound is reached and held
    plain, held = ProposedController(), ProposedController(gains=ProposedGains(anti_windup=True))
    for ctrl in (plain, held):
        closed_loop(plant, ctrl, reference=step[:21], seeds=0)  # 2 s, saturated most of it
    assert abs(held.int_e1_[0]) < abs(plain.int_e1_[0])
    with pytest.raises(ValueError, match=r"ProposedGains\.sign_convention = 'as printed'"):
        ProposedGains(sign_convention="as printed")
    with pytest.raises(ValueError, match=r"ProposedGains\.theta_min"):
        ProposedGains(theta_projection=True, theta_min=-10.0)


def test_two_steps_match_the_printed_law_by_hand():
    """An independent scalar transcription of the law (docs/decisions.md#proposed-controller), two samples (derivatives, Theta, W)."""
    g = ProposedGains()
    ctrl = ProposedController(gains=g)
    ctrl.reset(seed=5)
    dt = 0.1
    ys = np.array([[0.10, 0.20, 0.010, -0.030, 0.002], [0.13, 0.35, 0.014, -0.020, 0.003]])
    rs = np.array([[0.05, 0.10, 0.3], [0.07, 0.12, 0.2]])
    V = ctrl.V_.numpy()[:, :, 0].T  # (H, 4) of run 0
    b = ctrl.b_.numpy()[:, 0]

    def sat(v):
        return v / (abs(v) + g.phi)

    I1 = I2 = 0.0
    a = 0.0
    theta = g.theta0
    W = np.zeros(g.n_hidden)
    prev = None
    for k in range(2):
        x, v, _, wt, wy = ys[k]
        e1, e1d = x - rs[k, 0], v - rs[k, 1]
        if k:
            a += (1 - np.exp(-dt / g.tau_acc)) * ((v - ys[k - 1, 1]) / dt - a)
        I1 += e1 * dt
        I2 += -wt * dt
        s1 = g.Kp1 * e1 + g.Ki1 * I1 + g.Kd1 * e1d
        s2 = g.Kp2 * (-wt) + g.Ki2 * I2 + g.Kd2 * (a - wt) + g.alpha * a + g.beta * wy
        s0 = g.K0 * (s1 + s2)
        s1d, s2d = (0.0, 0.0) if prev is None else ((s1 - prev[0]) / dt, (s2 - prev[1]) / dt)
        sigma = g.alpha1 if abs(s0) > g.delta else g.alpha2
        h = np.tanh(V @ (np.array([e1, e1d, x, v]) / np.array(g.input_scales)) + b)
        u = (-g.Ks0 * sat(s0 / g.phi0) - g.Ks1 * sat(s1 / g.phi1) - g.Kr1 * s1d
             - g.Ks2 * sat(s2 / g.phi2) - g.Kr2 * s2d + sigma * theta * s0 + W @ h)
        got, info = ctrl.step(k * dt, ys[k:k + 1], rs[k:k + 1])
        np.testing.assert_allclose(info["u_raw"][0], u, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose([info["s0"][0], info["s1"][0], info["s2"][0], info["theta"][0]],
                                   [s0, s1, s2, theta], rtol=1e-12, atol=1e-12)
        eta = g.eta_max if abs(s0) > g.delta else g.eta_min
        theta -= g.gamma * s0 * s0 * dt
        W = W - eta * s0 * h * dt
        prev = (s1, s2)
    np.testing.assert_allclose(ctrl.weights_[0], W, rtol=1e-12, atol=1e-15)
    assert np.any(W != 0)


def _scalar_law(g: ProposedGains, ys, rs, V, b, dt=0.1, u_min=-200.0, u_max=200.0):
    """The law for one run, scalar Python, with every option of ``g``: u_raw and Theta per sample."""
    def sat(v):
        return v / (abs(v) + g.phi)

    sign = 1.0 if g.sign_convention == "spec" else -1.0
    I, a = np.zeros(2), 0.0  # int e1, int e2; acceleration estimate
    theta, W, prev, saturated, out = g.theta0, np.zeros(g.n_hidden), None, False, []
    for k in range(len(ys)):
        x, v, _, wt, wy = ys[k]
        e = sign * (ys[k, :2] - rs[k, :2])  # e1, e1'
        raw = (v - ys[k - 1, 1]) / dt if k else 0.0
        a = a + (1 - np.exp(-dt / g.tau_acc)) * (raw - a)
        if not (g.anti_windup and saturated):
            I = I + np.array([e[0], -wt]) * dt
        s1 = np.dot([g.Kp1, g.Ki1, g.Kd1], [e[0], I[0], e[1]])
        s2 = np.dot([g.Kp2, g.Ki2, g.Kd2, g.alpha, g.beta], [-wt, I[1], a - wt, a, wy])
        s0 = g.K0 * (s1 + s2)
        rate = np.zeros(2) if prev is None else (np.array([s1, s2]) - prev) / dt  # s1', s2'
        large = abs(s0) > g.delta
        h = np.tanh(V @ (np.array([e[0], e[1], x, v]) / np.array(g.input_scales)) + b)
        u = (-g.Ks0 * sat(s0 / g.phi0) - g.Ks1 * sat(s1 / g.phi1) - g.Kr1 * rate[0]
             - g.Ks2 * sat(s2 / g.phi2) - g.Kr2 * rate[1] + (g.alpha1 if large else g.alpha2) * theta * s0
             + (W @ h if g.compensator else 0.0))
        out.append((u, theta))
        theta -= g.gamma * s0 * s0 * dt
        if g.theta_projection:
            theta = min(max(theta, g.theta_min), 0.0)
        W = W - (g.eta_max if large else g.eta_min) * s0 * h * dt
        prev, saturated = np.array([s1, s2]), u > u_max or u < u_min
    return np.array(out)


@pytest.mark.parametrize("options", [
    dict(anti_windup=True, theta_projection=True, theta_min=-50.2, Kr2=0.3),
    dict(sign_convention="printed", compensator=False, eta_min=0.3, eta_max=1.2),
])
def test_every_option_matches_the_scalar_law(options):
    """The compiled law's option branches (hold after saturation, projection, Kr2, printed sign, no NN).

    Six samples, bounds +-15 N so that some samples saturate and the integrals hold; two runs
    in the batch with different data, each against the scalar transcription.
    """
    g = ProposedGains(**options)
    rng = np.random.default_rng(4)
    ys = rng.normal(0, [0.3, 0.2, 0.01, 0.05, 0.003], (6, 2, 5))
    rs = rng.normal(0, [0.3, 0.1, 0.1], (6, 2, 3))
    ctrl = ProposedController(gains=g, u_min=-15.0, u_max=15.0)
    ctrl.reset(seed=[5, 6])
    got = np.array([[(info["u_raw"], info["theta"]) for info in [ctrl.step(0.1 * k, ys[k], rs[k])[1]]][0]
                    for k in range(6)])  # (K, 2 [u, theta], B)
    held = 0
    for i in range(2):
        V, b = ctrl.V_.numpy()[:, :, i].T, ctrl.b_.numpy()[:, i]
        expected = _scalar_law(g, ys[:, i], rs[:, i], V, b, u_min=-15.0, u_max=15.0)
        np.testing.assert_allclose(got[:, :, i], expected, rtol=1e-12, atol=1e-12)
        held += np.sum(np.abs(expected[:-1, 0]) > 15.0)
    assert held > 0  # the anti-windup / saturation path was exercised


def test_signals_are_not_overwritten_by_later_steps():
    """A step's signals stay as returned (read-only views of that step's own block)."""
    ctrl = ProposedController()
    ctrl.reset(seed=[1, 2, 3])
    y = np.tile([0.1, 0.2, 0.01, -0.03, 0.002], (3, 1))
    r = np.zeros((3, 3))
    _, first = ctrl.step(0.0, y, r)
    kept = {k: np.array(v, copy=True) for k, v in first.items() if k != "compute_time"}
    for k in range(1, 4):
        ctrl.step(0.1 * k, y * (1 + k), r)
    for key, value in kept.items():
        np.testing.assert_array_equal(first[key], value, err_msg=key)
    with pytest.raises(ValueError, match="read-only"):
        first["s0"][0] = 1.0


def test_signals_are_the_leading_block_columns():
    """``_step`` returns the block's first columns under ``signal_names``: the orders must agree."""
    from controllers.proposed import _COLUMNS

    names = ProposedController.signal_names
    assert _COLUMNS[:len(names)] == names and len(set(_COLUMNS)) == len(_COLUMNS)


def test_strided_measurements_and_fresh_processes_give_the_same_bits():
    """Regression: CasADi's buffer keeps raw pointers, so a temporary copy of a strided
    measurement passed to it was read after being freed (results depended on memory reuse)."""
    import numpy as np

    from controllers import make_controller

    rng = np.random.default_rng(4)
    B, steps = 50, 30  # as in closed_loop: y and r strided, r's copy can reuse y's freed one
    Y = rng.normal(0, 0.3, (steps, B, 7))  # measurements are columns 0..4 of a wider array
    R4 = np.zeros((steps, B, 4))
    R4[:, :, 0] = 1.2

    def run(strided):
        ctrl = make_controller("proposed")
        ctrl.reset(seed=list(range(B)))
        out = []
        for k in range(steps):
            y = Y[k][:, :5] if strided else np.ascontiguousarray(Y[k][:, :5])
            r = R4[k][:, :3] if strided else np.ascontiguousarray(R4[k][:, :3])
            u, _ = ctrl.step(0.1 * k, y, r)
            _junk = [np.full((B, 5), -7.0) for _ in range(20)]  # reuse freed memory
            out.append(u)
        return np.array(out)

    reference = run(strided=False)
    np.testing.assert_array_equal(run(strided=True), reference)
    np.testing.assert_array_equal(run(strided=True), reference)

"""Metrics on signals with a known answer (docs/decisions.md#metric-definitions), and their invariants."""

import math

import numpy as np
import pytest

from studies import metrics as M
from studies.result import Result


def make_result(t, x, x_d, *, u=None, u_raw=None, w_tip=None, meta=None, compute_time=None):
    """A Result from synthetic signals (only what the metrics read is meaningful)."""
    t = np.asarray(t, float)
    n = t.size
    outputs = np.zeros((n, 6))
    outputs[:, 0] = x
    outputs[:, 2] = 0.0 if w_tip is None else w_tip
    ref = np.zeros((n, 3))
    ref[:, 0] = x_d
    u = np.zeros(n) if u is None else np.asarray(u, float)
    signals = {} if u_raw is None else {"u_raw": np.asarray(u_raw, float)}
    return Result(time=t, states=np.zeros((n, 2)), outputs=outputs, measurements=outputs[:, :5],
                  reference=ref, inputs=u, disturbance=np.zeros((n, 2)), signals=signals,
                  compute_time=np.full(n, 1e-4) if compute_time is None else compute_time,
                  meta=meta or {})


# -- a first-order step response x = A (1 - exp(-t / tau)) ------------------------
TAU, A, DT, T = 1.0, 1.2, 1e-3, 20.0


@pytest.fixture(scope="module")
def first_order():
    t = np.arange(int(round(T / DT)) + 1) * DT
    return make_result(t, A * (1 - np.exp(-t / TAU)), np.full(t.size, A))


def test_first_order_settling_rise_overshoot(first_order):
    # continuous answers tau ln 50, tau ln 20, tau ln 9; sampled settling lands on the next sample
    ts2 = M.settling_time(first_order)
    assert TAU * math.log(50) <= ts2 <= TAU * math.log(50) + DT + 1e-12
    ts5 = M.settling_time_5(first_order)
    assert TAU * math.log(20) <= ts5 <= TAU * math.log(20) + DT + 1e-12
    assert M.rise_time(first_order) == pytest.approx(TAU * math.log(9), abs=1e-6)  # interpolated
    assert M.overshoot(first_order) == 0.0
    assert M.last_move(first_order) == (0.0, 0.0, A)


def test_first_order_errors(first_order):
    K = first_order.time.size - 1
    r = math.exp(-2 * DT / TAU)
    assert M.mse(first_order) == pytest.approx(A**2 * (1 - r ** (K + 1)) / (1 - r) / (K + 1), rel=1e-10)
    assert M.max_error(first_order) == pytest.approx(A)  # the step itself at t = 0
    ts = M.settling_time(first_order)
    assert M.max_error_settled(first_order) == pytest.approx(A * math.exp(-ts / TAU), rel=1e-9)
    assert M.max_error_settled(first_order) <= 0.02 * A


@pytest.mark.parametrize("start,end", [(0.0, None), (2.0, 5.0), (10.0, None), (0.0, 0.5)])
def test_mse_at_most_max_squared_on_one_window(first_order, start, end):
    assert M.mse(first_order, start=start, end=end) <= M.max_error(first_order, start=start, end=end) ** 2


def test_settling_time_inside_the_run_and_inf_when_never_settled(first_order):
    for band in (0.01, 0.02, 0.05, 0.2):
        assert 0.0 <= M.settling_time(first_order, band=band) <= first_order.time[-1]
    t = first_order.time
    slow = make_result(t, A * (1 - np.exp(-t / 100.0)), np.full(t.size, A))
    assert M.settling_time(slow) == math.inf
    assert math.isnan(M.max_error_settled(slow))
    with pytest.raises(ValueError, match="band"):
        M.settling_time(first_order, band=1.5)


def test_underdamped_overshoot_matches_closed_form():
    zeta, wn = 0.3, 2.0
    t = np.arange(20001) * 1e-3
    wd = wn * math.sqrt(1 - zeta**2)
    x = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    res = make_result(t, x, np.ones(t.size))
    assert M.overshoot(res) == pytest.approx(100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=1e-4)


def test_last_move_of_target_switching_and_smooth_move():
    # targets 1, 2, 3 at 0, 10, 20: the last move is 2 -> 3 at 20 s; first order after it
    t = np.arange(30001) * 1e-3
    xd = np.where(t < 10 - 1e-12, 1.0, np.where(t < 20 - 1e-12, 2.0, 3.0))
    x = np.where(t < 20, xd, 3.0 - np.exp(-(t - 20) / 0.5))
    res = make_result(t, x, xd)
    assert M.last_move(res) == pytest.approx((20.0, 2.0, 3.0))
    assert 0.5 * math.log(50) <= M.settling_time(res) <= 0.5 * math.log(50) + 1e-3 + 1e-12
    # a smooth move: a block of changes starting at t = 0; meta overrides inference
    s = np.clip(t / 5, 0, 1)
    smooth = make_result(t, 1.2 * s**3 * (10 - 15 * s + 6 * s**2), 1.2 * s**3 * (10 - 15 * s + 6 * s**2))
    assert M.last_move(smooth) == pytest.approx((0.0, 0.0, 1.2))
    with_meta = make_result(t, smooth.position, smooth.reference[:, 0],
                            meta={"move": {"time": 1.0, "start": 0.5, "target": 1.2}})
    assert M.last_move(with_meta) == (1.0, 0.5, 1.2)


# -- a sine over whole periods ----------------------------------------------------
def test_sine_input_and_tip_metrics():
    Au, a, f, dt, periods = 150.0, 0.03, 0.5, 0.01, 10
    K = int(round(periods / f / dt))  # 2000 samples = 10 periods; u_K is not applied
    t = np.arange(K + 1) * dt
    w = 2 * math.pi * f
    u = Au * np.sin(w * t)
    res = make_result(t, a * np.sin(w * t), np.zeros(K + 1), u=u, u_raw=u, w_tip=a * np.sin(w * t))
    T = K * dt
    assert M.control_energy(res) == pytest.approx(Au**2 * T / 2, rel=1e-10)
    h = w * dt / 2  # du_k = 2 A cos(w (k - 1/2) dt) sin(w dt / 2), k = 1..K-1
    assert M.chattering_energy(res) == pytest.approx(
        4 * Au**2 * math.sin(h) ** 2 * (K / 2 - math.cos(h) ** 2) / dt, rel=1e-10)
    # 200 samples per period hit the peaks: 4 A per period, less the missing last step
    assert M.total_variation(res) == pytest.approx(4 * Au * periods - Au * math.sin(2 * h), rel=1e-10)
    assert M.tip_peak(res) == pytest.approx(a, rel=1e-12)
    assert M.tip_rms(res) == pytest.approx(a * math.sqrt(K / 2 / (K + 1)), rel=1e-10)
    assert M.mse(res) == pytest.approx(a**2 * K / 2 / (K + 1), rel=1e-10)
    assert M.max_error(res) == pytest.approx(a, rel=1e-12)
    assert M.saturation_fraction(res) == 0.0
    # 300 sin clipped to +-200: saturated while |sin| > 2/3
    raw = 300 * np.sin(w * t)
    clipped = make_result(t, np.zeros(K + 1), np.zeros(K + 1), u=np.clip(raw, -200, 200), u_raw=raw)
    assert M.saturation_fraction(clipped) == pytest.approx(1 - 2 / math.pi * math.asin(2 / 3), abs=2 / 200)


# -- constants --------------------------------------------------------------------
def test_constant_signals():
    t = np.arange(101) * 0.1
    c = -0.25
    res = make_result(t, np.full(101, 1.0 + c), np.ones(101), u=np.full(101, 200.0), u_raw=np.full(101, 250.0),
                      w_tip=np.full(101, 0.01), compute_time=np.full(101, 2e-4))
    assert M.mse(res) == pytest.approx(c**2)
    assert M.max_error(res) == pytest.approx(abs(c))
    assert M.chattering_energy(res) == 0.0 and M.total_variation(res) == 0.0
    assert M.control_energy(res) == pytest.approx(200.0**2 * 10.0)
    assert M.saturation_fraction(res) == 1.0
    assert M.tip_peak(res) == pytest.approx(0.01) and M.tip_rms(res) == pytest.approx(0.01)
    assert M.compute_time_mean(res) == pytest.approx(2e-4) and M.compute_time_max(res) == pytest.approx(2e-4)
    # already at the target from t = 0 (a constant reference, position inside the band)
    assert M.settling_time(make_result(t, np.ones(101), np.ones(101), meta={"move": {
        "time": 0.0, "start": 0.0, "target": 1.0}})) == 0.0


def test_evaluate_names_every_metric_and_rejects_unknown(first_order):
    values = M.evaluate(first_order)
    assert set(values) == set(M.METRICS)
    with pytest.raises(ValueError, match="unknown metric"):
        M.evaluate(first_order, ["mse", "nope"])


# -- the batched evaluation is evaluate to the bit ----------------------------------------
def _same_bits(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1.0, a) == math.copysign(1.0, b))


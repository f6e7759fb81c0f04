"""The crane engineer's metrics (IAE, ITAE, steady state, peak time, residual sway, time at the
bound, input rate, deadline misses, excess MSE) on signals with a closed-form answer."""

import dataclasses
import math

import numpy as np
import pytest

from studies import metrics as M
from test_metrics import make_result

TAU, A, DT, T = 1.0, 1.2, 1e-3, 20.0


@pytest.fixture(scope="module")
def first_order():
    t = np.arange(int(round(T / DT)) + 1) * DT
    return make_result(t, A * (1 - np.exp(-t / TAU)), np.full(t.size, A))


def test_iae_itae_of_a_first_order_response(first_order):
    # |e| = A exp(-t/tau): sum dt A r^k, r = exp(-dt/tau) (geometric); ITAE: sum dt t_k A r^k
    K = first_order.time.size - 1
    r = math.exp(-DT / TAU)
    iae = DT * A * (1 - r ** (K + 1)) / (1 - r)
    k = np.arange(K + 1)
    assert M.iae(first_order) == pytest.approx(iae, rel=1e-12)
    assert M.itae(first_order) == pytest.approx(DT * A * float(np.sum(k * DT * r**k)), rel=1e-12)
    # the continuous integrals A tau and A tau^2, to the rectangle rule's O(dt)
    assert M.iae(first_order) == pytest.approx(A * TAU, rel=2 * DT)
    assert M.itae(first_order) == pytest.approx(A * TAU**2, rel=2 * DT)
    # window: from 5 s on, IAE = A tau exp(-5/tau) to O(dt); ITAE counts time from the window start
    assert M.iae(first_order, start=5.0) == pytest.approx(A * TAU * math.exp(-5.0), rel=2 * DT)
    assert M.itae(first_order, start=5.0) == pytest.approx(A * TAU**2 * math.exp(-5.0), rel=2 * DT)
    assert math.isnan(M.iae(first_order, start=30.0))


def test_steady_state_error_and_rms_in_the_last_window():
    # e = b + a sin(2 pi t) over the last 2 s (whole periods): mean b, RMS sqrt(b^2 + a^2/2)
    t = np.arange(0, 10.0 + 1e-9, 1e-3)
    b, a = 0.03, 0.02
    e = np.where(t >= 5.0, b + a * np.sin(2 * np.pi * t), 1.0)
    r = make_result(t, 1.0 + e, np.ones(t.size))
    # the window holds the samples of [8, 10]: 2001 samples, whole periods plus one endpoint
    w = t >= 8.0 - 1e-9
    assert M.steady_state_error(r) == pytest.approx(abs(np.mean(e[w])), rel=1e-12)
    assert M.steady_state_error(r) == pytest.approx(b, rel=1e-3)
    assert M.steady_state_rms(r) == pytest.approx(math.sqrt(b**2 + a**2 / 2), rel=1e-3)
    # a wider window, [4, 10] s, reaches back one second into the transient (e = 1)
    assert M.steady_state_rms(r, window=6.0) == pytest.approx(math.sqrt((1 + 5 * (b**2 + a**2 / 2)) / 6),
                                                              rel=1e-3)
    with pytest.raises(ValueError, match="window"):
        M.steady_state_error(r, window=0.0)


def test_peak_time_of_an_underdamped_step():
    # x = 1 - exp(-z wn t)(cos wd t + z/sqrt(1-z^2) sin wd t): first peak at pi / wd
    z, wn, dt = 0.3, 2.0, 1e-4
    wd = wn * math.sqrt(1 - z**2)
    t = np.arange(0, 20 + dt / 2, dt)
    x = 1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z / math.sqrt(1 - z**2) * np.sin(wd * t))
    r = make_result(t, x, np.ones(t.size))
    assert M.peak_time(r) == pytest.approx(math.pi / wd, abs=dt)
    # monotone response: the peak is the last sample
    mono = make_result(t, 1 - np.exp(-t), np.ones(t.size))
    assert M.peak_time(mono) == pytest.approx(t[-1])


def test_residual_sway_of_a_damped_sinusoid():
    # trolley: first order, settles (2 %) at T_s = tau ln 50 (next sample); the load swings
    # w = W exp(-s t) cos(2 pi f t): the largest |w| after T_s is at the first crest after it
    dt, tau, W, s, f = 1e-3, 1.0, 0.4, 0.3, 0.5
    t = np.arange(0, 20 + dt / 2, dt)
    w = W * np.exp(-s * t) * np.cos(2 * np.pi * f * t)
    r = make_result(t, A * (1 - np.exp(-t / tau)), np.full(t.size, A), w_tip=w)
    ts = M.settling_time(r)
    assert tau * math.log(50) <= ts <= tau * math.log(50) + dt + 1e-12
    # the crest of the damped cosine before t = 4 s: w' = 0 where tan(2 pi f t) = -s / (2 pi f),
    # t* = 4 - atan(s / om) / om, |w(t*)| = W exp(-s t*) om / sqrt(om^2 + s^2); t* > ts
    om = 2 * np.pi * f
    t_star = 4.0 - math.atan(s / om) / om
    assert t_star > ts
    crest = W * math.exp(-s * t_star) * om / math.hypot(om, s)
    assert M.residual_sway(r) == pytest.approx(crest, rel=1e-6)  # sampled: O(dt^2)
    # never settles: no window
    r2 = make_result(t, np.zeros(t.size), np.full(t.size, A), w_tip=w)
    assert math.isnan(M.residual_sway(r2))


def test_sway_after_move_is_the_rms_over_its_fixed_window():
    # w = W sin(2 pi f t): over whole periods the sampled mean of sin^2 is exactly 1/2, so the
    # RMS from t_m + 5 s to the end (10 whole periods of 1 s) is W / sqrt(2); before the window
    # a large swing that must not count
    dt, W = 1e-2, 0.03
    t = np.round(np.arange(0, 17 + dt / 2, dt), 12)
    w = np.where(t < 7.0 - 1e-9, 1.0, W * np.sin(2 * np.pi * (t - 7.0)))
    r = make_result(t, np.full(t.size, A), np.full(t.size, A), w_tip=w,
                    meta={"move": {"time": 2.0, "start": 0.0, "target": A}})
    k = t >= 7.0 - 1e-9
    n = int(k.sum())  # 1001 samples: 1000 over whole periods, plus the end (sin = 0)
    assert M.sway_after_move(r) == pytest.approx(W * math.sqrt(0.5 * 1000 / n), rel=1e-12)
    assert M.sway_after_move(r, delay=20.0) != M.sway_after_move(r)  # an empty window: nan
    assert math.isnan(M.sway_after_move(r, delay=20.0))


def test_time_at_bound_of_a_clipped_sine():
    # u = clip(a sin(2 pi t), -u_max, u_max), a = 2 u_max: |sin| >= 1/2 for 2/3 of each period
    dt, u_max = 1e-4, 200.0
    t = np.arange(0, 10 + dt / 2, dt)
    u = np.clip(2 * u_max * np.sin(2 * np.pi * t), -u_max, u_max)
    r = make_result(t, np.zeros(t.size), np.zeros(t.size), u=u)
    assert r.u_min == -u_max and r.u_max == u_max
    assert M.time_at_bound(r) == pytest.approx(10.0 * 2 / 3, abs=50 * dt)
    # eps widens the band: |sin| >= (u_max - eps) / (2 u_max)
    eps = 100.0
    frac = 1 - 2 / math.pi * math.asin((u_max - eps) / (2 * u_max))
    assert M.time_at_bound(r, eps=eps) == pytest.approx(10.0 * frac, abs=50 * dt)
    # an input a hair (below eps) inside the bound counts; the clip counter (saturation_fraction) does not
    inside = make_result(t, np.zeros(t.size), np.zeros(t.size), u=np.full(t.size, u_max - 0.1))
    assert M.time_at_bound(inside) == pytest.approx(10.0, abs=dt)
    assert M.saturation_fraction(inside) == 0.0
    with pytest.raises(ValueError, match="eps"):
        M.time_at_bound(r, eps=-1.0)


def test_input_rate_of_a_sine():
    # u = a sin(w t): max |du/dt| = a w; sampled differences reach a w to O(dt^2)
    dt, a, w = 1e-3, 150.0, 3.0
    t = np.arange(0, 5 + dt / 2, dt)
    r = make_result(t, np.zeros(t.size), np.zeros(t.size), u=a * np.sin(w * t))
    assert M.input_rate(r) == pytest.approx(a * w, rel=1e-5)
    step = make_result(t, np.zeros(t.size), np.zeros(t.size), u=np.where(t >= 1.0, 50.0, 0.0))
    assert M.input_rate(step) == pytest.approx(50.0 / dt)


def test_deadline_miss_fraction():
    dt = 0.1
    t = np.arange(0, 10 + dt / 2, dt)  # 101 samples
    ct = np.full(t.size, 0.01)
    ct[[3, 50, 70]] = [0.2, 0.1000001, np.nan]  # two misses; nan is no miss; exactly dt would not be
    ct[80] = dt
    r = make_result(t, np.zeros(t.size), np.zeros(t.size), compute_time=ct)
    assert M.deadline_miss_fraction(r) == pytest.approx(2 / 101)


def test_excess_mse_needs_a_floor(first_order):
    assert math.isnan(M.excess_mse(first_order))
    floor = 0.5 * M.mse(first_order)
    with_floor = dataclasses.replace(first_order, mse_floor=floor)
    assert M.excess_mse(with_floor) == pytest.approx(1.0)
    assert math.isnan(M.excess_mse(dataclasses.replace(first_order, mse_floor=0.0)))


@pytest.mark.parametrize("solver", [pytest.param({"rti": False, "condensing": "none", "qpsol": "hpipm"},
                                                  marks=pytest.mark.slow, id="converged"),  # 40 s
                                     pytest.param(None, id="default-rti")])
def test_nmpc_sits_at_the_bound_on_none_v1_without_clipping(solver):
    # the optimizer chooses the bound (to a solver tolerance): the converged solve never asks
    # beyond it, so the clip-counting saturation_fraction reads 0 while the time at the bound is
    # positive; the real-time iteration's single QP step overshoots the bound on a few samples
    from studies.experiment import ControllerSpec
    from studies.run import run_study

    spec = ControllerSpec("nmpc") if solver is None else ControllerSpec("nmpc", gains={"solver": solver})
    r = run_study([spec], ["none-v1"], progress=False).select()[0]
    u = r.inputs[:-1]
    eps = M.BOUND_TOLERANCE * 0.5 * (r.u_max - r.u_min)
    at = (u >= r.u_max - eps) | (u <= r.u_min + eps)
    assert M.time_at_bound(r) == pytest.approx(r.dt * at.sum()) and M.time_at_bound(r) > 0
    if solver is not None:
        assert M.saturation_fraction(r) == 0.0
    assert M.saturation_fraction(r) < M.time_at_bound(r) / (r.dt * (len(r.inputs) - 1))
    # nothing is exactly at the bound: with eps = 0 the count falls to the exact hits only
    assert M.time_at_bound(r, eps=0.0) <= M.time_at_bound(r)

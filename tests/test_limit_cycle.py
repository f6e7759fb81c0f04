"""The limit-cycle detector: a growing or sustained oscillation is flagged with or without
saturation, a decaying, forced or noisy one is not; PID with one sample of input delay is."""

import math

import numpy as np
import pytest

from studies import metrics as M
from test_metrics import make_result

DT = 0.1
T = np.arange(601) * DT  # 60 s
F_PID = 3.47  # Hz: PID's oscillation with one sample of input delay (22 rad/s, the second mode)


def result_of(u, *, disturbance=None, tip=None, t=T):
    r = make_result(t, np.zeros(t.size), np.zeros(t.size), u=np.clip(u, -200.0, 200.0), w_tip=tip)
    if disturbance is not None:
        r.disturbance[:, 0] = disturbance
    return r


def test_growing_sinusoid_at_a_fifth_of_the_bound_is_flagged_without_saturation():
    # amplitude 40 N (20 % of the 200 N bound) at the end, growing at 0.05 1/s: never near a bound
    sigma = 0.05
    r = result_of(40.0 * np.exp(sigma * (T - T[-1])) * np.sin(2 * np.pi * F_PID * T),
                  tip=1e-3 * np.exp(sigma * (T - T[-1])) * np.sin(2 * np.pi * F_PID * T + 0.3))
    osc = M.oscillation(r)
    assert osc.at_bound == 0.0 and not osc.saturating and osc.sustained
    assert M.limit_cycle(r) == 1.0
    # its frequency to the resolution of the zero-padded periodogram of a 20 s window (1/320 Hz)
    assert M.limit_cycle_frequency(r) == pytest.approx(F_PID, abs=1 / 320)
    # the least-squares amplitudes of an exponential envelope: the growth rate to a few per cent
    assert M.limit_cycle_growth(r) == pytest.approx(sigma, rel=0.03)
    assert osc.tip_growth == pytest.approx(sigma, rel=0.03)
    assert osc.tonal > 0.9
    # the index is the late RMS over the half-range: below 40 N / sqrt(2) / 200 N
    assert 0.05 < M.limit_cycle_index(r) < 40 / math.sqrt(2) / 200


def test_decaying_oscillations_are_not_flagged():
    # the same oscillation decaying at 0.05 1/s: 2 N at the end, still above the 1 N floor
    r = result_of(40.0 * np.exp(-0.05 * T) * np.sin(2 * np.pi * F_PID * T))
    assert M.limit_cycle_growth(r) == pytest.approx(-0.05, rel=0.03)
    assert M.limit_cycle(r) == 0.0 and M.limit_cycle_index(r) == 0.0
    # saturated at first, decaying with a 6 s time constant: nothing left above the floor
    r = result_of(600.0 * np.exp(-T / 6.0) * np.sin(2 * np.pi * T / 4.0))
    assert M.limit_cycle(r) == 0.0 and math.isnan(M.limit_cycle_frequency(r))
    # a slowly decaying one that still touches the bounds in the last third (400 -> 120 N)
    r = result_of(1100.0 * np.exp(-T / 24.0) * np.sin(2 * np.pi * T / 4.0))
    assert M.limit_cycle(r) == 0.0 and M.limit_cycle_growth(r) < -M.LIMIT_CYCLE_DECAY


def test_bang_bang_and_sustained_oscillations_are_flagged():
    u = 200.0 * np.sign(np.sin(2 * np.pi * T / 4.0) + 1e-9)  # period 4 s between the bounds
    r = result_of(u)
    osc = M.oscillation(r)
    assert osc.saturating and osc.sustained and M.limit_cycle(r) == 1.0
    assert M.limit_cycle_index(r) == pytest.approx(1.0, abs=0.03)  # the window holds 5 periods, not 5.0
    assert M.limit_cycle_frequency(r) == pytest.approx(0.25, abs=1 / 320)
    assert abs(M.limit_cycle_growth(r)) < 1e-3
    # a clipped sine of amplitude 400 N: at a bound 2/3 of the time
    r = result_of(400.0 * np.sin(2 * np.pi * T / 4.0))
    assert M.oscillation(r).at_bound == pytest.approx(2 / 3, abs=0.03) and M.limit_cycle(r) == 1.0
    # a sustained 50 N oscillation well inside the bounds: a limit cycle too
    r = result_of(50.0 * np.sin(2 * np.pi * 1.3 * T))
    assert M.limit_cycle(r) == 1.0 and not M.oscillation(r).saturating
    # NN-SMC's chattering: every sample at the other bound (the Nyquist frequency)
    r = result_of(200.0 * (-1.0) ** np.arange(T.size))
    assert M.limit_cycle(r) == 1.0 and M.limit_cycle_frequency(r) == pytest.approx(0.5 / DT)


def test_forced_noisy_and_steady_inputs_are_not_limit_cycles():
    u = 50.0 * np.sin(2 * np.pi * 0.3 * T)
    # the same oscillation forced by a disturbance at its frequency: a response, not a limit cycle
    r = result_of(u, disturbance=-50.0 * np.sin(2 * np.pi * 0.3 * T))
    assert M.limit_cycle(r) == 0.0
    # a disturbance at another frequency forces nothing at 0.3 Hz
    r = result_of(u, disturbance=50.0 * np.sin(2 * np.pi * 2.0 * T))
    assert M.limit_cycle(r) == 1.0 and M.limit_cycle_frequency(r) == pytest.approx(0.3, abs=1 / 320)
    # white noise of 20 N: no tone
    r = result_of(20.0 * np.random.default_rng(3).standard_normal(T.size))
    assert M.limit_cycle(r) == 0.0 and M.oscillation(r).tonal < M.LIMIT_CYCLE_TONAL
    # stuck at the bound without oscillating (a ramp that never arrives)
    r = result_of(np.full(T.size, 250.0))
    assert M.limit_cycle(r) == 0.0 and math.isnan(M.limit_cycle_growth(r))


def test_short_runs_options_and_registry():
    short = make_result(T[:40], np.zeros(40), np.zeros(40), u=np.sin(T[:40]))
    assert math.isnan(M.limit_cycle(short)) and M.oscillation(short) is None
    r = result_of(400.0 * np.sin(2 * np.pi * T / 4.0))
    for name in ("limit_cycle", "limit_cycle_index", "limit_cycle_frequency", "limit_cycle_growth"):
        assert name in M.METRICS
    assert M.METRICS["limit_cycle"](r) == 1.0
    # a shorter window: the last sixth against the sixth before it, still flagged
    assert M.limit_cycle(r, window=1 / 6) == 1.0
    with pytest.raises(ValueError, match="window"):
        M.limit_cycle_index(r, window=0.0)
    with pytest.raises(ValueError, match="window"):
        M.oscillation(r, window=0.7)


@pytest.fixture(scope="module")
def pid_60s():
    """PID on the step with one sample of input delay for 60 s, and alone for the usual 20 s."""
    from controllers.realtime import with_actuation
    from studies import get_scenario, run_study
    from studies.experiment import ControllerSpec, controller_spec

    base = controller_spec("pid")

    def delayed(sc):
        return with_actuation(base.build(sc), input_delay=1)

    delayed.__qualname__ = "pid-delay1"
    late = run_study([ControllerSpec("pid-delay1", delayed)], [get_scenario("none").with_(duration=60.0)],
                     progress=False).select()[0]
    return {"pid-delay1": late, "pid": run_study(["pid"], ["none"], progress=False).select()[0]}


def test_pid_with_one_sample_of_delay_is_flagged(pid_60s):
    late = pid_60s["pid-delay1"]
    # the oscillation grows all through the run, at most ~5 N: never near the bound
    assert M.limit_cycle(late) == 1.0
    osc = M.oscillation(late)
    assert not osc.saturating and osc.amplitude_late < 20.0
    assert M.limit_cycle_frequency(late) == pytest.approx(F_PID, abs=0.02)
    assert 0.02 < M.limit_cycle_growth(late) < 0.2 and osc.tip_growth > 0.02
    # without the delay the residual oscillation decays below the floor: not flagged
    assert M.limit_cycle(pid_60s["pid"]) == 0.0

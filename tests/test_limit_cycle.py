"""The limit-cycle detector: flags a bang-bang input, not a decaying or a steady one."""

import math

import numpy as np
import pytest

from studies import metrics as M
from test_metrics import make_result

DT = 0.1
T = np.arange(601) * DT  # 60 s


def result_of(u):
    return make_result(T, np.zeros(T.size), np.zeros(T.size), u=np.clip(u, -200.0, 200.0))


def test_bang_bang_is_a_limit_cycle():
    u = 200.0 * np.sign(np.sin(2 * np.pi * T / 4.0) + 1e-9)  # period 4 s between the bounds
    r = result_of(u)
    assert M.limit_cycle_index(r) == pytest.approx(1.0)
    assert M.limit_cycle(r) == 1.0
    # a limit cycle that rides the bound only part of the time: a clipped sine of amplitude 400 N
    # is at a bound where |sin| >= 0.5 - 0.01, i.e. 2/3 of the time
    r = result_of(400.0 * np.sin(2 * np.pi * T / 4.0))
    assert M.limit_cycle_index(r) == pytest.approx(2 / 3, abs=0.03)
    assert M.limit_cycle(r) == 1.0


def test_decaying_oscillation_and_steady_saturation_are_not():
    # saturated at first, decaying with a 6 s time constant: small in the last third
    r = result_of(600.0 * np.exp(-T / 6.0) * np.sin(2 * np.pi * T / 4.0))
    assert M.limit_cycle_index(r) == 0.0 and M.limit_cycle(r) == 0.0
    # a slowly decaying one that still touches the bounds in the window (amplitude 400 -> 120 N)
    r = result_of(1100.0 * np.exp(-T / 24.0) * np.sin(2 * np.pi * T / 4.0))
    assert M.limit_cycle(r) == 0.0
    # stuck at the bound without oscillating (a ramp that never arrives): not a limit cycle
    r = result_of(np.full(T.size, 250.0))
    assert M.limit_cycle(r) == 0.0
    # a sustained oscillation well inside the bounds: index 0 (never at a bound)
    r = result_of(50.0 * np.sin(2 * np.pi * T / 4.0))
    assert M.limit_cycle_index(r) == 0.0


def test_threshold_and_short_runs():
    u = 400.0 * np.sin(2 * np.pi * T / 4.0)
    r = result_of(u)
    assert M.limit_cycle(r, at_bound=0.9) == 0.0  # 2/3 at the bound < 0.9
    short = make_result(T[:10], np.zeros(10), np.zeros(10), u=u[:10])
    assert math.isnan(M.limit_cycle(short))
    assert "limit_cycle" in M.METRICS and M.METRICS["limit_cycle"](r) == 1.0
    with pytest.raises(ValueError, match="window"):
        M.limit_cycle_index(r, window=0.0)

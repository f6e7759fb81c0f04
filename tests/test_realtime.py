"""Real-time wrappers: latency with deadline misses, input delay, rate limit."""

from __future__ import annotations

import time

import numpy as np
import pytest

from controllers import Controller
from controllers.realtime import InputDelay, Latency, RateLimit, with_actuation

DT = 0.02
LATE = (3, 7, 8)


class Ramp(Controller):
    """``u_k = 10 (k + 1)`` N; sleeps 1.5 dt on the steps in ``LATE`` (an artificially slow controller)."""

    name = "ramp"
    signal_names = ("k",)

    def __init__(self, *, late=(), **kw):
        super().__init__(**kw)
        self.late = set(late)

    def _reset(self, rngs):
        self.count_ = 0

    def _step(self, t, y, r):
        if self.count_ in self.late:
            time.sleep(1.5 * self.dt)
        k = self.count_
        self.count_ += 1
        return np.full(len(y), 10.0 * (k + 1)), {"k": np.full(len(y), float(k))}


def run(ctrl, K=12, B=1):
    ctrl.reset(seed=0, batch_size=B)
    us, infos = [], []
    for k in range(K):
        u, info = ctrl.step(k * ctrl.dt, np.zeros((B, 5)), np.zeros((B, 3)))
        us.append(u.copy())
        infos.append(info)
    return np.array(us), infos


def test_measured_latency_holds_the_previous_input_on_late_steps():
    u, infos = run(Latency(Ramp(late=LATE, dt=DT), latency="measured"))
    miss = np.array([i["deadline_miss"][0] for i in infos])
    expected = np.array([10.0 * (k + 1) for k in range(12)])
    for k in LATE:  # held: the input applied at the sample before (itself held at 8)
        expected[k] = expected[k - 1]
    np.testing.assert_array_equal(miss, [float(k in LATE) for k in range(12)])
    np.testing.assert_array_equal(u[:, 0], expected)
    assert miss.mean() == pytest.approx(len(LATE) / 12)
    # the inner controller ran every step, and its own input is kept as a signal
    np.testing.assert_array_equal([i["k"][0] for i in infos], np.arange(12))
    np.testing.assert_array_equal([i["u_controller"][0] for i in infos], 10.0 * np.arange(1, 13))
    delays = np.array([i["delay"][0] for i in infos])
    assert np.all(delays[list(LATE)] > DT) and np.all(np.delete(delays, LATE) < DT)


def test_fixed_latency_and_none():
    u, infos = run(Latency(Ramp(dt=DT), latency=0.5 * DT))
    np.testing.assert_array_equal(u[:, 0], 10.0 * np.arange(1, 13))
    u, infos = run(Latency(Ramp(dt=DT), latency=2 * DT))  # every deadline missed: rest input held
    np.testing.assert_array_equal(u[:, 0], 0.0)
    assert all(i["deadline_miss"][0] == 1.0 for i in infos)
    u, infos = run(Latency(Ramp(late=(2,), dt=DT), latency="none"))  # recorded, not applied
    np.testing.assert_array_equal(u[:, 0], 10.0 * np.arange(1, 13))
    assert [i["deadline_miss"][0] for i in infos][:4] == [0.0, 0.0, 1.0, 0.0]


@pytest.mark.parametrize("n", [0, 1, 2])
def test_input_delay(n):
    u, _ = run(InputDelay(Ramp(dt=DT), samples=n), B=2)
    ramp = 10.0 * np.arange(1, 13)
    expected = np.r_[np.zeros(n), ramp[:12 - n]]
    np.testing.assert_array_equal(u, np.repeat(expected[:, None], 2, axis=1))


def test_rate_limit_and_clip():
    u, infos = run(RateLimit(Ramp(dt=DT, u_max=100.0), rate=15.0 / DT))
    # moves 15 N per sample towards min(10 (k+1), 100): 10, 20 in reach, then 35 > 30 ...
    target = np.minimum(10.0 * np.arange(1, 13), 100.0)
    expected, prev = [], 0.0
    for x in target:
        prev = prev + np.clip(x - prev, -15.0, 15.0)
        expected.append(prev)
    np.testing.assert_allclose(u[:, 0], expected, rtol=0, atol=1e-12)
    assert np.all(np.abs(np.diff(np.r_[0.0, u[:, 0]])) <= 15.0 + 1e-12)
    # past the bound the raw input is handed on, so the clip is seen
    assert infos[-1]["u_raw"][0] == 120.0 and u[-1, 0] == 100.0


def test_with_actuation_stacks_and_defaults_are_identity():
    inner = Ramp(dt=DT)
    assert with_actuation(inner) is inner
    ctrl = with_actuation(inner, latency=0.0, input_delay=1, rate_limit=1e6)
    assert isinstance(ctrl, RateLimit) and isinstance(ctrl.inner, InputDelay)
    assert ctrl.name == "ramp"
    u, infos = run(ctrl)
    np.testing.assert_array_equal(u[:, 0], np.r_[0.0, 10.0 * np.arange(1, 12)])
    assert set(infos[0]) == set(ctrl.signal_names) | {"u_raw", "compute_time"}
    with pytest.raises(ValueError, match="latency"):
        with_actuation(inner, latency="fast")
    with pytest.raises(ValueError, match="samples"):
        InputDelay(inner, samples=-1)
    with pytest.raises(ValueError, match="rate"):
        RateLimit(inner, rate=0.0)


def test_wrappers_follow_the_contract_and_expose_the_wrapped_controller():
    from controllers import check_controller, make_controller

    for kw in (dict(latency=0.01), dict(input_delay=2), dict(rate_limit=500.0),
               dict(latency=0.5, input_delay=1, rate_limit=100.0)):
        check_controller(lambda: with_actuation(make_controller("pid"), **kw))
    pid = make_controller("pid")
    wrapped = with_actuation(pid, input_delay=1)
    assert wrapped.gains is pid.gains and wrapped.u_max == pid.u_max and wrapped.name == "pid"

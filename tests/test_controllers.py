"""The controller contract, checked against every registered controller, and closed-loop settling."""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys
from dataclasses import FrozenInstanceError, replace

import numpy as np
import pytest

from controllers import CONTROLLER_NAMES, controller_class, make_controller
from controllers._common import AccelerationEstimate
from controllers.base import Controller, ControllerError
from helpers import quintic_reference, settling_time

#: Every registered controller whose module exists (NMPC joins once controllers/nmpc.py does).
AVAILABLE = tuple(n for n in CONTROLLER_NAMES
                  if importlib.util.find_spec(controller_class.__module__ + "." + n) is not None)
DT = 0.1
#: Samples of the open-loop contract checks (enough for integrators, filters and adaptation to move).
K_OPEN = 20


def synthetic_inputs(B: int, K: int, seed: int = 0, scale: float = 1.0):
    """Measurements (K, B, 5) and references (K, B, 3) that differ per run: open-loop data."""
    rng = np.random.default_rng(seed)
    t = np.arange(K)[:, None] * DT
    ph = rng.uniform(0, 2 * np.pi, (1, B))
    amp = rng.uniform(0.5, 1.5, (1, B)) * scale
    y = np.stack([amp * (1 - np.cos(0.4 * t + ph)), amp * 0.4 * np.sin(0.4 * t + ph),
                  0.02 * amp * np.sin(3.7 * t + ph), 0.074 * amp * np.cos(3.7 * t + ph),
                  0.005 * amp * np.sin(3.7 * t + ph)], -1)
    y += 1e-3 * rng.standard_normal(y.shape)
    r = np.stack([np.full((K, B), 1.2), np.zeros((K, B)), np.zeros((K, B))], -1)
    return y, r


def run_open_loop(ctrl: Controller, y, r, seed):
    """Step ``ctrl`` over recorded inputs; return inputs (K, B) and signals {name: (K, B)}."""
    K, B = y.shape[:2]
    ctrl.reset(seed=seed, batch_size=B)
    us, sig = [], {}
    for k in range(K):
        u, info = ctrl.step(k * DT, y[k], r[k])
        us.append(u)
        for key, val in info.items():
            if key != "compute_time":
                sig.setdefault(key, []).append(np.array(val, dtype=float))
    return np.array(us), {k: np.array(v) for k, v in sig.items()}


@pytest.fixture(scope="module", params=AVAILABLE)
def name(request):
    return request.param


@pytest.fixture(scope="module")
def controller(name):
    return make_controller(name)


# -- the contract ----------------------------------------------------------------------
def test_registry_is_lazy_and_checked():
    code = ("import sys, controllers, ocp_crane; "
            "assert 'torch' not in sys.modules, 'torch imported'; "
            "assert 'controllers.proposed' not in sys.modules; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
    with pytest.raises(ValueError, match="must be one of .*'pid'.*'proposed'"):
        make_controller("fuzzy")
    with pytest.raises(TypeError):
        make_controller("pid", integrall=True)  # a misspelt option is never silently accepted


def _timing(key: str) -> bool:
    """Wall-clock signals (``compute_time``, ``solve_time``, ...) legitimately differ between runs."""
    return key.endswith("_time")


def test_same_seed_gives_bit_identical_trajectories(controller):
    y, r = synthetic_inputs(2, K_OPEN)
    u1, s1 = run_open_loop(controller, y, r, [4, 5])
    u2, s2 = run_open_loop(controller, y, r, [4, 5])
    assert np.array_equal(u1, u2)
    for key in s1:
        if not _timing(key):
            assert np.array_equal(s1[key], s2[key]), key


def test_outputs_finite_and_within_bounds(controller):
    y, r = synthetic_inputs(3, K_OPEN, scale=3.0)  # up to 9 m from the target: the input saturates
    u, sig = run_open_loop(controller, y, r, [1, 2, 3])
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(sig["u_raw"]))
    assert np.all((u >= controller.u_min) & (u <= controller.u_max))
    saturated = np.abs(sig["u_raw"]) > controller.u_max
    assert saturated.any(), "the test never exercised the clipping"
    assert np.array_equal(u[saturated], np.clip(sig["u_raw"][saturated], controller.u_min, controller.u_max))


def test_batch_equals_single_runs(controller):
    seeds = [11, 12]
    y, r = synthetic_inputs(2, K_OPEN, seed=3)
    u_batch, s_batch = run_open_loop(controller, y, r, seeds)
    for i, seed in enumerate(seeds):
        u_one, s_one = run_open_loop(controller, y[:, i:i + 1], r[:, i:i + 1], seed)
        np.testing.assert_allclose(u_one[:, 0], u_batch[:, i], rtol=0, atol=1e-12)
        for key in controller.signal_names:
            if not _timing(key):
                np.testing.assert_allclose(s_one[key][:, 0], s_batch[key][:, i], rtol=1e-12, atol=1e-12,
                                           err_msg=key)


def test_info_has_its_keys(controller):
    B = 2
    controller.reset(seed=0, batch_size=B)
    y, r = synthetic_inputs(B, 1)
    u, info = controller.step(0.0, y[0], r[0])
    assert u.shape == (B,)
    assert set(controller.signal_names) | {"u_raw", "compute_time"} <= set(info)
    assert isinstance(info["compute_time"], float) and info["compute_time"] >= 0
    for key in controller.signal_names:
        assert np.shape(info[key]) == (B,), key


def test_non_finite_is_an_error_naming_controller_and_sample(controller):
    controller.reset(seed=0, batch_size=1)
    y, r = synthetic_inputs(1, 3)
    controller.step(0.0, y[0], r[0])
    controller.step(DT, y[1], r[1])
    bad = y[2].copy()
    bad[0, 0] = np.nan
    with pytest.raises(ControllerError, match=rf"{controller.name}: .* not finite at sample 2"):
        controller.step(2 * DT, bad, r[2])


def test_gains_are_frozen_and_checked(name):
    cls = controller_class(name)
    module = sys.modules[cls.__module__]
    gains_cls = next((getattr(module, a) for a in dir(module)
                      if a.endswith(("Gains", "Weights", "Options")) and isinstance(getattr(module, a), type)
                      and getattr(module, a).__module__ == module.__name__), None)
    if gains_cls is None:
        pytest.skip(f"{cls.__name__} defines no *Gains / *Weights / *Options class in its module")
    g = gains_cls()
    first = next(f for f in g.__dataclass_fields__ if isinstance(getattr(g, f), float))
    with pytest.raises(FrozenInstanceError):
        setattr(g, first, 1.0)
    with pytest.raises(ValueError, match=rf"{gains_cls.__name__}\.{first} = nan is not allowed"):
        replace(g, **{first: float("nan")})
    with pytest.raises(ValueError, match="gains"):
        cls(gains=object())


def test_acceleration_estimate_closed_form():
    """A velocity ramp ``v = a0 t``: the raw difference is a0 from the second sample on."""
    est = AccelerationEstimate(dt=0.1, tau=0.5)
    est.reset(2)
    a0 = np.array([2.0, -0.5])
    got = [est.update(a0 * k * 0.1).copy() for k in range(30)]
    k = np.arange(30)[:, None]
    expected = a0 * (1 - math.exp(-0.1 / 0.5) ** k)  # first-order step response, a_0 = 0
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-14)


# -- closed loop on the faithful plant -------------------------------------------------------
@pytest.fixture(scope="module")
def smooth_runs(plant):
    """One 20 s run of every controller on the smooth reference, no disturbance (computed once)."""
    from studies.run.simulation import closed_loop

    ref = quintic_reference()
    return {n: closed_loop(plant, make_controller(n), reference=ref, seeds=0, throw=False)[0]
            for n in AVAILABLE}


def test_settles_into_the_2_percent_band(name, smooth_runs):
    res = smooth_runs[name]
    assert res.ok, res.status
    assert res.time[-1] == pytest.approx(20.0)
    ts = settling_time(res.time, res.position, 1.2)
    # enters and stays: at least the last 4 s inside the band
    assert ts <= 16.0, f"{name}: settling time {ts} s"
    assert abs(res.position[-1] - 1.2) <= 0.024

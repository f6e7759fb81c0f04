"""The controller contract, checked against every registered controller, and closed-loop settling."""

from __future__ import annotations

import math
import re
import sys
from dataclasses import FrozenInstanceError, replace

import numpy as np
import pytest

from controllers import CONTROLLER_NAMES, ControllerCheckError, check_controller, controller_class, make_controller
from controllers._common import AccelerationEstimate
from controllers import ControllerError
from controllers.check import PROPERTIES, synthetic_measurements
from controllers.pid import PidController, PidGains
from ocp_crane import MEASUREMENT_LABELS, CraneParams
from helpers import quintic_reference, settling_time

#: Every registered controller of the paper's comparison.
AVAILABLE = CONTROLLER_NAMES
DT = 0.1


@pytest.fixture(scope="module", params=AVAILABLE)
def name(request):
    return request.param


@pytest.fixture(scope="module")
def controller(name):
    return make_controller(name)


# -- the contract ----------------------------------------------------------------------
def test_registry_is_lazy_and_checked(fresh_imports):
    assert not {"torch", "controllers.proposed"} & set(fresh_imports["controllers"]), fresh_imports
    with pytest.raises(ValueError, match="must be one of .*'pid'.*'proposed'"):
        make_controller("fuzzy")
    with pytest.raises(TypeError):
        make_controller("pid", integrall=True)  # a misspelt option is never silently accepted


def test_check_controller_passes(controller):
    """The whole contract (controllers.check_controller) on every shipped controller."""
    report = check_controller(controller)
    assert report.properties == PROPERTIES and report.name == controller.name
    assert report.batch_size == 2 and report.n_steps == 10
    if controller.name != "nmpc":  # NMPC's planned input respects the bounds by construction
        assert report.saturated_fraction > 0, "the check never exercised the clipping"
    # every shipped controller uses the trolley position, so a NaN there is a ControllerError
    assert report.nan_handling["x"] == "error"
    assert set(report.nan_handling) == set(MEASUREMENT_LABELS)
    assert 0 < report.max_compute_time < 10


def test_check_controller_takes_a_factory_and_checks_its_arguments():
    report = check_controller(PidController, n_steps=4, batch_size=3)
    assert report.n_steps == 4 and report.batch_size == 3
    assert check_controller(lambda: make_controller("pid", u_max=150.0)).saturated_fraction > 0
    with pytest.raises(ValueError, match="n_steps = 2 is not allowed"):
        check_controller(PidController(), n_steps=2)
    with pytest.raises(ValueError, match="batch_size = 1 is not allowed"):
        check_controller(PidController(), batch_size=1)
    with pytest.raises(ControllerCheckError, match=r"contract: object has no reset, step"):
        check_controller(object())


# deliberately broken controllers: each must fail with the property it breaks
class _Broken(PidController):
    name = "broken"


class _BatchPosition(_Broken):
    """Adds the run's position in the batch to the input."""

    def _step(self, t, y, r):
        u, signals = super()._step(t, y, r)
        return u + np.arange(len(u)), signals


class _IgnoresSeed(_Broken):
    """Draws an input offset from an unseeded generator instead of the run's own."""

    def _reset(self, rngs):
        super()._reset(rngs)
        self.offset_ = np.random.default_rng().normal(0.0, 1.0, len(rngs))

    def _step(self, t, y, r):
        u, signals = super()._step(t, y, r)
        return u + self.offset_, signals


class _ResetForgets(_Broken):
    """Keeps its integral across reset() (only the first reset starts it)."""

    def _reset(self, rngs):
        if not hasattr(self, "_started") or len(rngs) != len(self.int_e1_):
            self._started = True
            super()._reset(rngs)


class _WrongShape(_Broken):
    def _step(self, t, y, r):
        u, signals = super()._step(t, y, r)
        return np.r_[u, 0.0], signals


class _WrongSignalShape(_Broken):
    def _step(self, t, y, r):
        u, signals = super()._step(t, y, r)
        return u, {**signals, "p": np.stack([signals["p"]] * 2, 1)}


class _MissingSignal(_Broken):
    signal_names = PidController.signal_names + ("windup",)


class _Unclipped(_Broken):
    def step(self, t, y, r):
        _, info = super().step(t, y, r)
        return info["u_raw"], info


class _CrashesOnNan(_Broken):
    def _step(self, t, y, r):
        if np.isnan(y).any():
            raise RuntimeError("solver crashed")
        return super()._step(t, y, r)


class _Raises(_Broken):
    def _step(self, t, y, r):
        raise KeyError("gain")


@pytest.mark.parametrize("broken, prop", [
    (_BatchPosition, "batch = single runs"),
    (_IgnoresSeed, "seed determinism"),
    (_ResetForgets, "seed determinism"),
    (_WrongShape, "shapes"),
    (_WrongSignalShape, "shapes"),
    (_MissingSignal, "info"),
    (_Unclipped, "bounds"),
    (_CrashesOnNan, "nan handling"),
    (_Raises, "step"),
], ids=lambda v: v.__name__.strip("_") if isinstance(v, type) else None)
def test_check_controller_names_the_broken_property(broken, prop):
    assert prop in PROPERTIES
    with pytest.raises(ControllerCheckError, match=re.escape(f"check_controller(broken): {prop}: ")) as info:
        check_controller(broken())
    assert info.value.property == prop
    assert isinstance(info.value, ValueError) and not isinstance(info.value, ControllerError)


def test_check_controller_catches_state_shared_between_instances():
    """Every instance a factory builds must behave alike: here the second one is offset."""
    built = []

    def factory():
        ctrl = _Broken(gains=PidGains(Kp=450.0 + len(built)))
        built.append(ctrl)
        return ctrl

    with pytest.raises(ControllerCheckError, match=r"seed determinism: a fresh instance"):
        check_controller(factory)


def test_generic_repr_lists_the_arguments_that_differ_from_the_defaults():
    assert repr(make_controller("pid")) == "PidController()"
    assert repr(make_controller("pid", dt=0.05, u_max=150.0)) == "PidController(dt=0.05, u_max=150.0)"
    g = PidGains(Kp=1.0)
    assert repr(make_controller("pid", gains=g)) == f"PidController(gains={g!r})"
    lqr = make_controller("lqr", integral=True, design_params=CraneParams(n_modes=2))
    assert repr(lqr) == f"LqrController(design_params={CraneParams(n_modes=2)!r}, integral=True)"


def test_every_constructor_argument_is_stored_under_its_name(controller):
    """The generic __repr__ reads the arguments back: each must be an attribute."""
    import inspect

    params = inspect.signature(type(controller).__init__).parameters
    args = [a for a, p in params.items() if p.kind is p.KEYWORD_ONLY]
    assert {"gains", "design_params", "dt", "u_min", "u_max"} <= set(args)
    assert [a for a in args if not hasattr(controller, a)] == []
    assert type(controller.gains) is type(controller).gains_type
    assert repr(controller) == f"{type(controller).__name__}()"


def test_non_finite_is_an_error_naming_controller_and_sample(controller):
    controller.reset(seed=0, batch_size=1)
    y, r = synthetic_measurements(1, 3)
    controller.step(0.0, y[0], r[0])
    controller.step(DT, y[1], r[1])
    bad = y[2].copy()
    bad[0, 0] = np.nan
    with pytest.raises(ControllerError, match=rf"{controller.name}: .* not finite at sample 2 .*"
                                              r"measurement x = nan \(run 0\) is not finite"):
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
    from studies.run import closed_loop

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


def test_clamped_integrator_holds_only_while_saturated_outwards():
    """``u = u_rest - gain I``: above ``u_max`` a negative error (pushing u up) is held, a positive one integrates."""
    from controllers._common import ClampedIntegrator

    integ = ClampedIntegrator(dt=0.5, u_min=-10.0, u_max=10.0)
    integ.reset(4)
    e = np.array([-1.0, 1.0, -1.0, 1.0])
    u_rest = np.array([20.0, 20.0, 0.0, -20.0])  # saturated up, up, inside, saturated down
    got = integ.update(e, u_rest, gain=2.0)
    np.testing.assert_array_equal(got, [0.0, 0.5, -0.5, 0.0])
    plain = ClampedIntegrator(dt=0.5, u_min=-10.0, u_max=10.0, clamp=False)
    plain.reset(4)
    np.testing.assert_array_equal(plain.update(e, u_rest, gain=2.0), e * 0.5)
    # every trial input inside the bounds (the shortcut): nothing held; one outside among them: held
    integ.reset(4)
    np.testing.assert_array_equal(integ.update(e, np.zeros(4), gain=2.0), e * 0.5)
    integ.reset(4)
    np.testing.assert_array_equal(integ.update(e, np.array([0.0, 0.0, 0.0, 20.0]), gain=2.0),
                                  [-0.5, 0.5, -0.5, 0.5])
    integ.reset(4)
    np.testing.assert_array_equal(integ.update(e, np.array([0.0, 0.0, 20.0, 0.0]), gain=2.0),
                                  [-0.5, 0.5, 0.0, 0.5])


def test_reset_generators_are_the_seeds_own_and_a_bad_seed_is_refused_at_reset():
    """``_reset`` gets one generator per run, made when first read: each the run seed's own stream."""
    seen = {}

    class _Draws(PidController):
        def _reset(self, rngs):
            super()._reset(rngs)
            seen["first"] = [g.standard_normal(3) for g in rngs]
            seen["again"] = rngs[-1] is rngs[2]
            seen["slice"] = [g is h for g, h in zip(rngs[1:], list(rngs)[1:])]

    c = _Draws(dt=DT)
    c.reset(seed=[4, 7, 11], batch_size=3)
    for s, got in zip((4, 7, 11), seen["first"]):
        np.testing.assert_array_equal(got, np.random.default_rng(s).standard_normal(3))
    assert seen["again"] and seen["slice"] == [True, True]
    with pytest.raises(ValueError):  # PID never draws: numpy refuses the seed at reset all the same
        PidController(dt=DT).reset(seed=-1)

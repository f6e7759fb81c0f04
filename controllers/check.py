"""A reusable check of the controller contract, in the spirit of Gymnasium's ``check_env``.

Run it on a new controller before using it in a study::

    from controllers import check_controller
    report = check_controller(MyController(dt=0.1))      # an instance
    report = check_controller(lambda: MyController())    # or a factory (also checks fresh instances)

It needs no plant: it feeds the controller synthetic open-loop measurements (smooth trolley
motion and load sway that differ per run, plus seeded noise) and a step reference. A broken
property raises :class:`ControllerCheckError` naming it; a passing controller returns a
:class:`ControllerCheckReport`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import ControllerError

__all__ = ["check_controller", "ControllerCheckError", "ControllerCheckReport", "PROPERTIES",
           "synthetic_measurements"]

#: The properties checked, in order; a :class:`ControllerCheckError` names one of them.
PROPERTIES = ("contract", "step", "shapes", "info", "finite", "bounds", "seed determinism",
              "batch = single runs", "nan handling", "reset")

#: Measurement labels (as :data:`ocp_crane.MEASUREMENT_LABELS`, without importing the model).
_LABELS = ("x", "x_dot", "w_tip", "w_tip_dot", "w_tip_slope")


class ControllerCheckError(ValueError):
    """A controller breaks a property of the contract.

    Attributes
    ----------
    property : str
        The broken property, one of :data:`PROPERTIES`.
    """

    def __init__(self, name: str, prop: str, detail: str):
        self.property = prop
        super().__init__(f"check_controller({name}): {prop}: {detail}")


@dataclass(frozen=True)
class ControllerCheckReport:
    """What :func:`check_controller` exercised on a controller that passed.

    Attributes
    ----------
    name : str
        The controller's name.
    properties : tuple of str
        The properties checked (:data:`PROPERTIES`).
    n_steps, batch_size : int
        Samples per run and runs per batch of the open-loop sequences.
    saturated_fraction : float
        Fraction of the reference run's samples whose unclipped input was outside the
        bounds (0 if the check never exercised the clipping).
    max_compute_time : float
        Largest ``info["compute_time"]`` of a batch step [s].
    nan_handling : dict of str to str
        Per measurement channel, what a NaN in it did: ``"error"`` (a
        :class:`~controllers.base.ControllerError`) or ``"ignored"`` (finite, bounded output).
    """

    name: str
    properties: tuple
    n_steps: int
    batch_size: int
    saturated_fraction: float
    max_compute_time: float
    nan_handling: dict


def synthetic_measurements(batch_size: int, n_steps: int, *, dt: float = 0.1, seed: int = 0,
                           scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop measurements that differ per run, and a step reference to 1.2 m.

    The trolley swings between 0 and ``2 amp`` m (``amp`` in ``[0.5, 1.5] scale``) at
    0.4 rad/s, the load sways at the first flexible mode (3.7 rad/s); each run has its own
    phase and amplitude, plus noise of 1 mm, all from ``seed``.

    Parameters
    ----------
    batch_size, n_steps : int
        Runs ``B`` and samples ``K``.
    dt : float
        Sample period [s].
    seed : int
        Seed of the phases, amplitudes and noise.
    scale : float
        Amplitude factor (3: the trolley is up to 9 m from the target and inputs saturate).

    Returns
    -------
    y : ndarray, shape (K, B, 5)
        Measurements (:data:`ocp_crane.MEASUREMENT_LABELS`).
    r : ndarray, shape (K, B, 3)
        Reference ``x_d = 1.2`` m, ``x_d' = x_d'' = 0``.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n_steps)[:, None] * dt
    ph = rng.uniform(0, 2 * np.pi, (1, batch_size))
    amp = rng.uniform(0.5, 1.5, (1, batch_size)) * scale
    y = np.stack([amp * (1 - np.cos(0.4 * t + ph)), amp * 0.4 * np.sin(0.4 * t + ph),
                  0.02 * amp * np.sin(3.7 * t + ph), 0.074 * amp * np.cos(3.7 * t + ph),
                  0.005 * amp * np.sin(3.7 * t + ph)], -1)
    y += 1e-3 * rng.standard_normal(y.shape)
    r = np.stack([np.full((n_steps, batch_size), 1.2), np.zeros((n_steps, batch_size)),
                  np.zeros((n_steps, batch_size))], -1)
    return y, r


def check_controller(controller, *, n_steps: int = 10, batch_size: int = 2, seed: int = 0,
                     scale: float = 3.0, rtol: float = 0.0, atol: float = 0.0) -> ControllerCheckReport:
    """Check that a controller follows the :class:`~controllers.base.Controller` contract.

    Properties (:data:`PROPERTIES`), each on synthetic open-loop data
    (:func:`synthetic_measurements`):

    - **contract**: it has ``reset``, ``step``, ``name``, ``signal_names`` and finite bounds
      ``u_min < u_max``;
    - **step**: ``step`` raises nothing on finite measurements;
    - **shapes**: ``step`` returns ``(u, info)`` with ``u`` (B,) and every signal (B,);
    - **info**: ``info`` is a dict holding every name in ``signal_names``, ``u_raw`` and
      ``compute_time`` (a finite float >= 0, seconds of the batch step);
    - **finite**: ``u`` and every signal are finite;
    - **bounds**: ``u_min <= u <= u_max`` and ``u = clip(u_raw, u_min, u_max)``;
    - **seed determinism**: after ``reset`` with the same seeds the same inputs and signals
      follow, bit for bit (signals ending in ``_time`` are wall-clock and exempt); with a
      factory, also from a fresh instance;
    - **batch = single runs**: run ``i`` of a batch equals the same run alone (same seed,
      same measurements), bit for bit by default (``u`` [N] and signals; a shipped controller
      constructs this, docs/reproducibility.md), or to ``rtol``/``atol`` when given;
    - **nan handling**: a NaN in any one measurement channel (at the second sample) either
      raises a :class:`~controllers.base.ControllerError` or gives a finite input within
      bounds;
    - **reset**: after such NaNs (and their errors), ``reset`` restores the initial state.

    Parameters
    ----------
    controller : Controller or callable
        An instance, or a factory called without arguments that returns one (then two
        instances are built).
    n_steps : int
        Samples per run, >= 3.
    batch_size : int
        Runs per batch, >= 2.
    seed : int
        Seed of the synthetic data; run ``i`` is reset with seed ``seed + i``.
    scale : float
        Amplitude of the synthetic trolley motion (:func:`synthetic_measurements`).
    rtol, atol : float
        Tolerances of "batch = single runs"; both 0 (the default) asks for identical bits. A
        controller of your own that uses batched matrix products (BLAS, ``einsum``) rounds a
        run differently in a batch: compute per run in a fixed order
        (:func:`ocp_crane.batched.matvec_rows`) or loosen these.

    Returns
    -------
    ControllerCheckReport

    Raises
    ------
    ControllerCheckError
        Naming the first broken property and what was received.
    ValueError
        For bad arguments of the check itself.
    """
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 3:
        raise ValueError(f"n_steps = {n_steps!r} is not allowed: must be an integer >= 3")
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 2:
        raise ValueError(f"batch_size = {batch_size!r} is not allowed: must be an integer >= 2")
    is_factory = isinstance(controller, type) or (callable(controller) and not hasattr(controller, "step"))
    factory = controller if is_factory else None
    ctrl = factory() if factory is not None else controller
    name = _check_contract(ctrl)
    dt = float(getattr(ctrl, "dt", 0.1))
    y, r = synthetic_measurements(batch_size, n_steps, dt=dt, seed=seed, scale=scale)
    seeds = [seed + i for i in range(batch_size)]
    checker = _Checker(ctrl, name)

    u, sig, u_raw, times = checker.run(y, r, seeds)
    u2, sig2, _, _ = checker.run(y, r, seeds)
    checker.compare("seed determinism", "a second run after reset(seed=...) with the same seeds",
                    (u, sig), (u2, sig2), exact=True)
    if factory is not None:
        other = _Checker(factory(), name)
        checker.compare("seed determinism", "a fresh instance from the factory with the same seeds",
                        (u, sig), other.run(y, r, seeds)[:2], exact=True)
    singles = []
    for i, s in enumerate(seeds):
        u1, sig1, _, _ = checker.run(y[:, i:i + 1], r[:, i:i + 1], s)
        singles.append((u1, sig1))
        checker.compare("batch = single runs", f"run {i} in the batch and alone (seed {s})",
                        (u[:, i:i + 1], {k: v[:, i:i + 1] for k, v in sig.items()}), (u1, sig1),
                        exact=rtol == 0 and atol == 0, rtol=rtol, atol=atol)
    nan_handling = checker.nan_handling(y[:, :1], r[:, :1], seeds[0], singles[0])
    lo, hi = float(ctrl.u_min), float(ctrl.u_max)
    return ControllerCheckReport(
        name=name, properties=PROPERTIES, n_steps=int(n_steps), batch_size=int(batch_size),
        saturated_fraction=float(np.mean((u_raw < lo) | (u_raw > hi))),
        max_compute_time=float(max(times)), nan_handling=nan_handling)


def _check_contract(ctrl) -> str:
    """The controller's name, after checking the attributes the contract needs."""
    name = getattr(ctrl, "name", type(ctrl).__name__)
    missing = [a for a in ("reset", "step", "signal_names", "u_min", "u_max") if not hasattr(ctrl, a)]
    if missing:
        raise ControllerCheckError(str(name), "contract", f"{type(ctrl).__name__} has no {', '.join(missing)} "
                                   "(expected a controllers.base.Controller or a factory returning one)")
    if not isinstance(name, str):
        raise ControllerCheckError(repr(name), "contract", f"name = {name!r} must be a str")
    names = ctrl.signal_names
    if not isinstance(names, tuple) or not all(isinstance(n, str) for n in names):
        raise ControllerCheckError(name, "contract", f"signal_names = {names!r} must be a tuple of str")
    lo, hi = ctrl.u_min, ctrl.u_max
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ControllerCheckError(name, "contract", f"u_min, u_max = {lo!r}, {hi!r}: need finite u_min < u_max")
    return name


class _Checker:
    """Steps one controller over recorded inputs and checks every output on the way."""

    def __init__(self, ctrl, name: str):
        self.ctrl, self.name = ctrl, name

    def fail(self, prop: str, detail: str) -> ControllerCheckError:
        return ControllerCheckError(self.name, prop, detail)

    def step(self, k: int, y: np.ndarray, r: np.ndarray):
        """One checked step; ``(u, signals, u_raw, compute_time)``; exceptions propagate."""
        B = y.shape[0]
        out = self.ctrl.step(k * float(getattr(self.ctrl, "dt", 0.1)), y, r)
        if not (isinstance(out, tuple) and len(out) == 2):
            raise self.fail("shapes", f"step returned {type(out).__name__}, expected a tuple (u, info)")
        u, info = out
        u = np.asarray(u)
        if u.shape != (B,):
            raise self.fail("shapes", f"u has shape {u.shape} at sample {k}, expected {(B,)}")
        if not isinstance(info, dict):
            raise self.fail("info", f"info is a {type(info).__name__}, expected a dict")
        missing = [key for key in (*self.ctrl.signal_names, "u_raw", "compute_time") if key not in info]
        if missing:
            raise self.fail("info", f"info lacks {missing} at sample {k}")
        ct = info["compute_time"]
        if not isinstance(ct, float) or not (np.isfinite(ct) and ct >= 0):
            raise self.fail("info", f"compute_time = {ct!r} at sample {k}: expected a finite float >= 0 [s]")
        signals = {}
        for key in (*self.ctrl.signal_names, "u_raw"):
            value = np.asarray(info[key])
            if value.shape != (B,):
                raise self.fail("shapes", f"signal {key!r} has shape {value.shape} at sample {k}, expected {(B,)}")
            signals[key] = np.array(value, dtype=float)
        if not (np.all(np.isfinite(u)) and all(np.all(np.isfinite(v)) for v in signals.values())):
            bad = [key for key, v in (("u", u), *signals.items()) if not np.all(np.isfinite(v))]
            raise self.fail("finite", f"{bad} not finite at sample {k} on finite measurements")
        lo, hi = float(self.ctrl.u_min), float(self.ctrl.u_max)
        if np.any(u < lo) or np.any(u > hi):
            raise self.fail("bounds", f"u = {u} at sample {k} is outside [u_min, u_max] = [{lo}, {hi}]")
        if not np.array_equal(u, np.clip(signals["u_raw"], lo, hi)):
            raise self.fail("bounds", f"u = {u} at sample {k} is not clip(u_raw = {signals['u_raw']}, {lo}, {hi})")
        return np.array(u, dtype=float), signals, signals["u_raw"], ct

    def run(self, y, r, seeds, n_steps=None):
        """Reset with ``seeds`` and step over ``y`` (K, B, 5), ``r`` (K, B, 3).

        Returns inputs (K, B), signals {name: (K, B)} without wall-clock ones, ``u_raw``
        (K, B) and the compute times (K,).
        """
        K = y.shape[0] if n_steps is None else n_steps
        B = y.shape[1]
        self.ctrl.reset(seed=seeds, batch_size=B)
        us, raws, times, sig = [], [], [], {}
        for k in range(K):
            try:
                u, signals, u_raw, ct = self.step(k, y[k], r[k])
            except ControllerCheckError:
                raise
            except Exception as exc:  # the check reports any failure of the controller under test
                prop = _classify(exc)
                raise self.fail(prop, f"step raised {type(exc).__name__} at sample {k} on finite "
                                      f"measurements of shapes {y[k].shape}, {r[k].shape}: {exc}") from exc
            us.append(u)
            raws.append(u_raw)
            times.append(ct)
            for key, value in signals.items():
                if not key.endswith("_time"):
                    sig.setdefault(key, []).append(value)
        return np.array(us), {k: np.array(v) for k, v in sig.items()}, np.array(raws), times

    def compare(self, prop, what, a, b, *, exact, rtol=0.0, atol=0.0):
        """Fail ``prop`` unless the (inputs, signals) pairs ``a`` and ``b`` agree."""
        (ua, sa), (ub, sb) = a, b
        for key, xa, xb in (("u", ua, ub), *((k, sa[k], sb.get(k)) for k in sa)):
            if xb is None or xa.shape != xb.shape:
                raise self.fail(prop, f"{what}: signal {key!r} is missing or has another shape")
            same = np.array_equal(xa, xb) if exact else np.allclose(xa, xb, rtol=rtol, atol=atol)
            if not same:
                close = xa == xb if exact else np.isclose(xa, xb, rtol=rtol, atol=atol)
                k, i = np.argwhere(~close)[0]
                where = f"sample {k}" + (f", run {i}" if xa.shape[1] > 1 else "")
                raise self.fail(prop, f"{what}: {key} differs at {where}: "
                                      f"{float(xa[k, i])!r} != {float(xb[k, i])!r}"
                                + ("" if exact else f" (rtol = {rtol}, atol = {atol})"))

    def nan_handling(self, y, r, seed, single) -> dict:
        """A NaN in each channel in turn at sample 1 of run ``seed``; then ``reset`` must restore it."""
        behaviour = {}
        dt = float(getattr(self.ctrl, "dt", 0.1))
        for j, label in enumerate(_LABELS):
            self.ctrl.reset(seed=seed, batch_size=1)
            self.step(0, y[0], r[0])
            bad = y[1].copy()
            bad[0, j] = np.nan
            try:
                u = np.asarray(self.ctrl.step(dt, bad, r[1])[0])
            except ControllerError:
                behaviour[label] = "error"
            except Exception as exc:  # anything else is the failure this property names
                raise self.fail("nan handling", f"a NaN measurement {label} raised {type(exc).__name__} "
                                                f"({exc}), expected a ControllerError") from exc
            else:
                if u.shape != (1,) or not np.all(np.isfinite(u)) \
                        or not np.all((u >= self.ctrl.u_min) & (u <= self.ctrl.u_max)):
                    raise self.fail("nan handling", f"a NaN measurement {label} gave u = {u!r}: expected a "
                                                    "ControllerError or a finite input within bounds")
                behaviour[label] = "ignored"
        u1, sig1, _, _ = self.run(y, r, seed, n_steps=3)
        self.compare("reset", "reset(seed=...) after NaN measurements",
                     (u1, sig1), (single[0][:3], {k: v[:3] for k, v in single[1].items()}), exact=True)
        return behaviour


def _classify(exc: Exception) -> str:
    """The property an exception from ``step`` on finite measurements breaks."""
    if isinstance(exc, ControllerError):
        text = str(exc)
        if "shape" in text:  # the base class's own checks of the input size
            return "shapes"
        if "not finite" in text:
            return "finite"
    return "step"

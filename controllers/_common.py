"""Helpers shared by the controllers: gain checks, saturations, the acceleration estimate."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np

from ocp_crane import _checks

__all__ = ["check_gains", "finite_tuple", "hard_sat", "AccelerationEstimate", "design_params_or_default"]


def check_gains(obj, *, positive=(), non_negative=(), finite=(), choices=None) -> None:
    """Check the fields of a frozen gains dataclass in its ``__post_init__``.

    Parameters
    ----------
    obj : dataclass instance
        The gains object being constructed.
    positive, non_negative, finite : iterable of str
        Field names that must be finite and ``> 0``, finite and ``>= 0``, or just finite;
        every one at most :data:`ocp_crane._checks.MAX_MAGNITUDE` (1e12) in magnitude.
        Python and numpy numbers are accepted (numpy ones are stored as ``float``).
    choices : dict of str to tuple, optional
        Field names whose value must be one of the given tuple; ``(True, False)`` means a
        boolean (a string such as ``"no"`` or the number 1 is refused).

    Raises
    ------
    ValueError
        Naming the class, the field, the value and the allowed range.
    """
    cls = type(obj).__name__
    for group, lo, strict in ((positive, 0.0, True), (non_negative, 0.0, False), (finite, None, False)):
        for name in group:
            value = getattr(obj, name)
            v = _checks.real(cls, name, value, lo=lo, lo_strict=strict)
            if type(value) not in (int, float):  # numpy numbers; Python ones kept (config hashes)
                object.__setattr__(obj, name, v)
    for name, allowed in (choices or {}).items():
        value = getattr(obj, name)
        if tuple(allowed) == (True, False):
            object.__setattr__(obj, name, _checks.boolean(cls, name, value))
        elif not isinstance(value, str) or value not in allowed:
            raise ValueError(f"{cls}.{name} = {_checks.show(value)} is not allowed: must be one of {allowed}")
    known = {f.name for f in fields(obj)}
    unknown = set(positive) | set(non_negative) | set(finite) | set(choices or {})
    if not unknown <= known:  # a programming error in this package, not user input
        raise TypeError(f"{cls}: check_gains names unknown fields {sorted(unknown - known)}")


def hard_sat(r):
    """The boundary-layer saturation ``clip(r, -1, 1)``."""
    return np.clip(r, -1.0, 1.0)


def finite_tuple(obj, name: str, *, length: int | None = None, positive: bool = False) -> None:
    """Check that field ``name`` of ``obj`` is a sequence of finite numbers; store it as a tuple of floats.

    Parameters
    ----------
    length : int, optional
        Required length (default: at least 1).
    positive : bool
        Every value must be ``> 0``.

    Raises
    ------
    ValueError
        Naming the class, the field and what is allowed.
    """
    cls = type(obj).__name__
    value = getattr(obj, name)
    rule = (f"{length}" if length else "at least 1") + " finite values" + (" > 0" if positive else "") \
        + f" of magnitude <= {_checks.MAX_MAGNITUDE:g}"
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or (
            len(value) != length if length else len(value) < 1):
        raise ValueError(f"{cls}.{name} = {_checks.show(value)} is not allowed: need {rule}")
    try:
        out = tuple(_checks.real(cls, name, v, lo=0.0 if positive else None, lo_strict=True) for v in value)
    except ValueError:
        raise ValueError(f"{cls}.{name} = {_checks.show(value)} is not allowed: need {rule}") from None
    object.__setattr__(obj, name, out)


def design_params_or_default(design_params):
    """``design_params``, or the default :class:`~ocp_crane.CraneParams` when ``None``."""
    from ocp_crane import CraneParams

    if design_params is None:
        return CraneParams()
    if not isinstance(design_params, CraneParams):
        raise ValueError(f"design_params = {design_params!r} is not allowed: must be a CraneParams or None")
    return design_params


class AccelerationEstimate:
    """Trolley acceleration from the measured velocity (SPEC §1), batch-first.

    ``a_k = a_{k-1} + (1 - exp(-dt/tau)) ((x'_k - x'_{k-1})/dt - a_{k-1})``: a backward
    difference of ``x'`` through a first-order low-pass filter (exact discretization of
    ``tau a' + a = raw`` for a raw value held over the period). At the first sample there
    is no previous velocity: the raw difference is 0 and ``a_0 = 0``.

    Parameters
    ----------
    dt : float
        Sample period [s].
    tau : float
        Filter time constant [s] (SPEC: 0.5 s).
    """

    def __init__(self, dt: float, tau: float = 0.5):
        if not (math.isfinite(tau) and tau > 0):
            raise ValueError(f"tau = {tau!r} is not allowed: must be finite and > 0")
        self.dt = float(dt)
        self.tau = float(tau)
        self.gain = 1.0 - math.exp(-self.dt / self.tau)
        self.reset(1)

    def reset(self, batch_size: int) -> None:
        """Zero the filter for ``batch_size`` runs."""
        self.a_ = np.zeros(batch_size)
        self.v_prev_ = None

    def update(self, v: np.ndarray) -> np.ndarray:
        """Feed the velocity ``x'`` (B,) [m/s] of this sample; return the estimate (B,) [m/s^2]."""
        raw = np.zeros_like(v) if self.v_prev_ is None else (v - self.v_prev_) / self.dt
        self.a_ = self.a_ + self.gain * (raw - self.a_)
        self.v_prev_ = v.copy()
        return self.a_

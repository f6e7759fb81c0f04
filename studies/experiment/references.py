"""Reference trajectories ``x_d(t)`` of the trolley (docs/decisions.md#scenario-definitions).

Each reference is a frozen description that samples itself at the controller rate as
``(K+1, 3)`` rows ``[x_d, x_d', x_d'']`` and says where its last move starts, so that the
step-response metrics (settling, rise, overshoot) know their window.

========================  ==============================================================
reference                 meaning
========================  ==============================================================
:class:`Step`             ``x_d = target`` from ``time`` on (``start`` before it)
:class:`Quintic`          smooth rest-to-rest move, ``10 s^3 - 15 s^4 + 6 s^5`` in ``s``
:class:`TargetSwitching`  piecewise-constant targets switched at given times
========================  ==============================================================

A reference can also be given as text (``crane simulate --reference``, :func:`parse_reference`)
or as a table (a study file's ``[reference]``, :func:`reference_from_table`)::

    step:1.5                      Step(target=1.5)
    step:target=1.5,time=2        keyword form, any field
    quintic:0,1.2,5               Quintic(start=0, target=1.2, duration=5)
    switching:1,2,3@0,10,20       TargetSwitching(targets=(1, 2, 3), times=(0, 10, 20))
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..result import Move

__all__ = ["Reference", "Step", "Quintic", "TargetSwitching", "parse_reference"]


def _check_finite(owner, name, value, *, positive=False, non_negative=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and positive:
        ok = value > 0
    if ok and non_negative:
        ok = value >= 0
    if not ok:
        rule = "finite and > 0" if positive else "finite and >= 0" if non_negative else "finite"
        raise ValueError(f"{owner}.{name} = {value!r} is not allowed: must be {rule}")


class Reference:
    """Base class: ``sample(time) -> (K+1, 3)`` and ``last_move``."""

    kind: str = "reference"

    def sample(self, time) -> np.ndarray:  # pragma: no cover - abstract
        """``[x_d, x_d', x_d'']`` at ``time`` (K+1,) [s] -> (K+1, 3) [m, m/s, m/s^2]."""
        raise NotImplementedError

    @property
    def last_move(self) -> Move:  # pragma: no cover - abstract
        """The move whose response the settling metrics measure."""
        raise NotImplementedError

    @property
    def final_target(self) -> float:
        """Position the reference ends at [m]."""
        return self.last_move.target


@dataclass(frozen=True, kw_only=True)
class Step(Reference):
    """A step of the target position.

    Parameters
    ----------
    target : float
        Position after the step [m] (paper: 1.2).
    time : float
        Step time [s], >= 0; at ``t >= time`` the reference is ``target``.
    start : float
        Reference before the step [m] (only seen if ``time > 0``).

    Examples
    --------
    >>> Step(target=1.2).sample(np.array([0.0, 0.1]))[:, 0]
    array([1.2, 1.2])
    """

    target: float = 1.2
    time: float = 0.0
    start: float = 0.0
    kind = "step"

    def __post_init__(self):
        _check_finite("Step", "target", self.target)
        _check_finite("Step", "time", self.time, non_negative=True)
        _check_finite("Step", "start", self.start)

    def sample(self, time) -> np.ndarray:
        t = np.asarray(time, dtype=float)
        out = np.zeros(t.shape + (3,))
        out[..., 0] = np.where(t >= self.time - 1e-12, self.target, self.start)
        return out

    @property
    def last_move(self) -> Move:
        return Move(self.time, None if self.time == 0 else self.start, self.target)


@dataclass(frozen=True, kw_only=True)
class Quintic(Reference):
    """Smooth rest-to-rest move with zero velocity and acceleration at both ends.

    ``x_d = start + (target - start) p(s)``, ``s = (t - t0) / duration`` clipped to [0, 1],
    ``p(s) = 10 s^3 - 15 s^4 + 6 s^5``. Peak velocity ``1.875 (target - start) / duration``,
    peak acceleration ``5.7735 (target - start) / duration^2``.

    Parameters
    ----------
    start, target : float
        End positions [m] (default 0 -> 1.2).
    duration : float
        Move time [s], > 0 (default 5).
    t0 : float
        Start of the move [s], >= 0.

    Examples
    --------
    >>> Quintic().sample(np.array([0.0, 2.5, 5.0]))[:, 0]
    array([0. , 0.6, 1.2])
    """

    start: float = 0.0
    target: float = 1.2
    duration: float = 5.0
    t0: float = 0.0
    kind = "quintic"

    def __post_init__(self):
        _check_finite("Quintic", "start", self.start)
        _check_finite("Quintic", "target", self.target)
        _check_finite("Quintic", "duration", self.duration, positive=True)
        _check_finite("Quintic", "t0", self.t0, non_negative=True)

    def sample(self, time) -> np.ndarray:
        t = np.asarray(time, dtype=float)
        T, D = self.duration, self.target - self.start
        s = np.clip((t - self.t0) / T, 0.0, 1.0)
        out = np.empty(t.shape + (3,))
        out[..., 0] = self.start + D * s**3 * (10 - 15 * s + 6 * s**2)
        out[..., 1] = D / T * 30 * s**2 * (1 - s) ** 2
        out[..., 2] = D / T**2 * 60 * s * (1 - s) * (1 - 2 * s)
        return out

    @property
    def last_move(self) -> Move:
        return Move(self.t0, self.start, self.target)


@dataclass(frozen=True, kw_only=True)
class TargetSwitching(Reference):
    """Piecewise-constant targets: ``targets[i]`` from ``times[i]`` on.

    Parameters
    ----------
    targets : tuple of float
        Target positions [m] (paper: 1.0, 2.0, 3.0).
    times : tuple of float
        Switching times [s], strictly increasing, the first one 0 (paper: 0, 10, 20).

    Examples
    --------
    >>> TargetSwitching().sample(np.array([0.0, 9.9, 10.0, 25.0]))[:, 0]
    array([1., 1., 2., 3.])
    """

    targets: tuple = (1.0, 2.0, 3.0)
    times: tuple = (0.0, 10.0, 20.0)
    kind = "switching"

    def __post_init__(self):
        object.__setattr__(self, "targets", tuple(float(v) for v in self.targets))
        object.__setattr__(self, "times", tuple(float(v) for v in self.times))
        if len(self.targets) < 1 or len(self.targets) != len(self.times):
            raise ValueError(f"TargetSwitching: targets {self.targets} and times {self.times} "
                             "must be non-empty and of equal length")
        for i, v in enumerate(self.targets):
            _check_finite("TargetSwitching", f"targets[{i}]", v)
        for i, v in enumerate(self.times):
            _check_finite("TargetSwitching", f"times[{i}]", v, non_negative=True)
        if self.times[0] != 0.0 or any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise ValueError(f"TargetSwitching.times = {self.times} is not allowed: "
                             "must start at 0 and increase strictly")

    def sample(self, time) -> np.ndarray:
        t = np.asarray(time, dtype=float)
        idx = np.searchsorted(np.asarray(self.times), t + 1e-12, side="right") - 1
        out = np.zeros(t.shape + (3,))
        out[..., 0] = np.asarray(self.targets)[np.clip(idx, 0, None)]
        return out

    @property
    def last_move(self) -> Move:
        if len(self.targets) == 1:
            return Move(0.0, None, self.targets[0])
        return Move(self.times[-1], self.targets[-2], self.targets[-1])


#: Reference classes by ``kind`` (the word before ``:`` in :func:`parse_reference`).
REFERENCE_KINDS = {"step": Step, "quintic": Quintic, "switching": TargetSwitching}
#: Positional fields of the text form, in order.
_POSITIONAL = {"step": ("target", "time", "start"), "quintic": ("start", "target", "duration", "t0")}
_SYNTAX = ("step:TARGET[,TIME[,START]], quintic:START,TARGET,DURATION[,T0], "
           "switching:X1,X2,...@T1,T2,... (or KEY=VALUE,... for any field)")


def _number(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"reference {what} = {text!r} is not allowed: must be a number") from None


def reference_from_table(table: dict) -> Reference:
    """A reference from ``{"kind": ..., <field>: value, ...}`` (a study file's ``[reference]``).

    Raises
    ------
    ValueError
        Unknown kind or field (naming the allowed ones), or a bad value (the class's own check).
    """
    table = dict(table)
    kind = str(table.pop("kind", "")).lower()
    if kind not in REFERENCE_KINDS:
        raise ValueError(f"reference kind = {kind!r} is not allowed: must be one of {', '.join(REFERENCE_KINDS)}")
    cls = REFERENCE_KINDS[kind]
    allowed = [f for f in cls.__dataclass_fields__ if f != "kind"]
    for key in table:
        if key not in allowed:
            raise ValueError(f"reference {kind}: unknown field {key!r}: allowed are {', '.join(allowed)}")
    for key, value in table.items():
        if isinstance(value, (list, tuple)):
            table[key] = tuple(value)
    return cls(**table)


def parse_reference(text: str) -> Reference:
    """A reference from its text form (see the module docstring), e.g. ``"step:1.5"``.

    Parameters
    ----------
    text : str
        ``kind:arguments``; kinds :data:`REFERENCE_KINDS`.

    Returns
    -------
    Reference

    Raises
    ------
    ValueError
        One line naming what is wrong and the syntax.

    Examples
    --------
    >>> parse_reference("step:1.5")
    Step(target=1.5, time=0.0, start=0.0)
    >>> parse_reference("switching:1,2@0,10").targets
    (1.0, 2.0)
    """
    kind, sep, rest = str(text).strip().partition(":")
    kind = kind.lower()
    if kind not in REFERENCE_KINDS or not sep or not rest.strip():
        raise ValueError(f"reference {text!r} is not allowed: must be {_SYNTAX}")
    if "=" in rest:
        table = {}
        for item in rest.split(","):
            key, eq, value = item.partition("=")
            if not eq:
                raise ValueError(f"reference {text!r}: {item!r} is not KEY=VALUE")
            values = [_number(v, key.strip()) for v in value.split(";")]
            table[key.strip()] = tuple(values) if kind == "switching" else values[0]
        return reference_from_table({"kind": kind, **table})
    if kind == "switching":
        targets, at, times = rest.partition("@")
        xs = [_number(v, "target") for v in targets.split(",")]
        ts = [_number(v, "time") for v in times.split(",")] if at else [10.0 * i for i in range(len(xs))]
        return TargetSwitching(targets=tuple(xs), times=tuple(ts))
    values = [_number(v, "argument") for v in rest.split(",")]
    names = _POSITIONAL[kind]
    if len(values) > len(names):
        raise ValueError(f"reference {text!r}: {kind} takes at most {len(names)} values ({', '.join(names)})")
    return REFERENCE_KINDS[kind](**dict(zip(names, values)))

"""Search spaces: the tunable parameters of a controller, declared next to its gains.

A controller class names its space in :attr:`controllers.base.Controller.search_space`; a
tuner (:mod:`studies.tuning.trials`) samples a point of it and turns the point into the
controller's gains with :meth:`SearchSpace.gains`. The space is data: every bound, scale and
constraint is checked when the class is defined, and the shipped defaults are one point of
it (:meth:`SearchSpace.default_point`), so a tuning can always return the defaults.

Two kinds of space:

- *direct*: each :class:`Tunable` is a field of the gains class (LQR's ``position``, ...);
- *through a rule*: the tunables are the arguments of a classmethod of the gains class
  (``builder``), e.g. PID by its closed-loop poles (:meth:`controllers.pid.PidGains.from_poles`),
  which reaches every stable Kp:Ki:Kd ratio with the triple pole of the defaults at its origin.

A tunable is a numeric range (:class:`Tunable`) or a categorical choice (:class:`Choice`: a mode,
an on/off option).

Examples
--------
>>> from controllers.pid import PidController
>>> space = PidController.search_space
>>> space.names
('omega', 'zeta', 'pole_ratio', 'anti_windup', 'derivative')
>>> space.gains(space.default_point()) == PidController.gains_type()
True
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, fields, is_dataclass

__all__ = ["Tunable", "Choice", "Constraint", "SearchSpace", "SearchSpaceError"]


class SearchSpaceError(ValueError):
    """A search space or a point of it is not valid (names the parameter and what is allowed)."""


def _number(owner: str, name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SearchSpaceError(f"{owner}.{name} = {value!r} is not allowed: must be a finite number")
    return float(value)


@dataclass(frozen=True)
class Tunable:
    """One tunable parameter: ``low <= value <= high``, searched linearly or in ``log``.

    Parameters
    ----------
    name : str
        A field of the gains class (direct space) or an argument of its ``builder``.
    low, high : float
        Bounds in the parameter's unit, ``low < high``.
    log : bool
        Search ``log(value)`` uniformly (needs ``low > 0``): for gains whose order of
        magnitude is unknown.
    integer : bool
        An integer parameter (bounds must be whole numbers).
    unit : str
        Unit, for tables (e.g. ``"rad/s"``).
    """

    name: str
    low: float
    high: float
    log: bool = False
    integer: bool = False
    unit: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise SearchSpaceError(f"Tunable.name = {self.name!r} is not allowed: must be an identifier")
        owner = f"Tunable({self.name})"
        low, high = _number(owner, "low", self.low), _number(owner, "high", self.high)
        if not low < high:
            raise SearchSpaceError(f"{owner}.high = {high!r} is not allowed: must be > low = {low!r}")
        if self.log and low <= 0:
            raise SearchSpaceError(f"{owner}.low = {low!r} is not allowed with log = True: must be > 0 "
                                   "(a log range cannot touch 0)")
        if self.integer and not (low.is_integer() and high.is_integer()):
            raise SearchSpaceError(f"{owner} bounds {low!r}, {high!r} are not allowed for an integer "
                                   "parameter: must be whole numbers")
        for flag in ("log", "integer"):
            if not isinstance(getattr(self, flag), bool):
                raise SearchSpaceError(f"{owner}.{flag} = {getattr(self, flag)!r} is not allowed: must be True or False")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    def contains(self, value) -> bool:
        """Whether ``value`` is a point of this parameter's range (and whole, if integer)."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            return False
        return self.low <= v <= self.high and (not self.integer or v.is_integer())

    def to_unit(self, value: float) -> float:
        """``value`` mapped to ``[0, 1]`` (on the log scale for a log parameter)."""
        if self.log:
            return (math.log(value) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        return (value - self.low) / (self.high - self.low)


@dataclass(frozen=True)
class Choice:
    """One categorical parameter: a value among ``choices`` (a mode, an on/off option).

    Parameters
    ----------
    name : str
        A field of the gains class (direct space) or an argument of its ``builder``.
    choices : tuple
        At least two distinct values, each a bool, int, float or str (what Optuna stores).
    unit : str
        Unit, for tables (usually ``""``).
    """

    name: str
    choices: tuple
    unit: str = ""
    #: A choice is searched neither on a log scale nor as an integer range.
    log = False
    integer = False

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise SearchSpaceError(f"Choice.name = {self.name!r} is not allowed: must be an identifier")
        choices = tuple(self.choices) if isinstance(self.choices, (tuple, list)) else None
        if (choices is None or len(choices) < 2 or len(set(map(repr, choices))) != len(choices)
                or not all(isinstance(c, (bool, int, float, str)) for c in choices)):
            raise SearchSpaceError(f"Choice({self.name}).choices = {self.choices!r} is not allowed: must be at "
                                   "least two distinct bools, numbers or strings")
        object.__setattr__(self, "choices", choices)

    def contains(self, value) -> bool:
        """Whether ``value`` is one of the choices (of the same type: ``1`` is not ``True``)."""
        return any(type(value) is type(c) and value == c for c in self.choices)

    def describe(self) -> str:
        """The choices as a table shows them: ``{True, False}``."""
        return "{" + ", ".join(map(str, self.choices)) + "}"


@dataclass(frozen=True)
class Constraint:
    """``lower <= upper`` between two tunables (e.g. NN learning rates ``eta_min <= eta_max``)."""

    lower: str
    upper: str

    def holds(self, values: dict) -> bool:
        """Whether the constraint holds at the point ``values``."""
        return values[self.lower] <= values[self.upper]


@dataclass(frozen=True)
class SearchSpace:
    """The tunable parameters of one gains class.

    Parameters
    ----------
    gains_type : type
        The frozen gains dataclass the space produces.
    tunables : tuple of Tunable or Choice
        At least one; names unique.
    builder : str, optional
        Name of a classmethod of ``gains_type`` taking the tunables as keyword arguments
        (a space through a rule); ``None``: the tunables are fields of ``gains_type``.
    default : dict, optional
        The point that gives the shipped defaults, for a space through a rule (a direct
        space reads it from ``gains_type()``).
    constraints : tuple of Constraint
        Orderings a point must satisfy.

    Raises
    ------
    SearchSpaceError
        Unknown names, duplicate names, a default outside the bounds or not giving the
        shipped defaults, a constraint the defaults violate.
    """

    gains_type: type
    tunables: tuple
    builder: str | None = None
    default: dict | None = None
    constraints: tuple = ()

    def __post_init__(self):
        owner = f"SearchSpace({getattr(self.gains_type, '__name__', self.gains_type)!s})"
        tun = tuple(self.tunables)
        if not tun or not all(isinstance(t, (Tunable, Choice)) for t in tun):
            raise SearchSpaceError(f"{owner}.tunables is not allowed: must be a non-empty tuple of Tunable or Choice")
        names = [t.name for t in tun]
        if len(set(names)) != len(names):
            raise SearchSpaceError(f"{owner}.tunables {names} are not allowed: names must be unique")
        object.__setattr__(self, "tunables", tun)
        allowed = [f.name for f in fields(self.gains_type)]
        if self.builder is None:
            for n in names:
                if n not in allowed:
                    raise SearchSpaceError(f"{owner}: tunable {n!r} is not a gain: allowed are {', '.join(allowed)}")
            if self.default is not None:
                raise SearchSpaceError(f"{owner}.default is not allowed for a direct space: the defaults are "
                                       f"{self.gains_type.__name__}()")
        elif not callable(getattr(self.gains_type, self.builder, None)):
            raise SearchSpaceError(f"{owner}.builder = {self.builder!r} is not a classmethod of "
                                   f"{self.gains_type.__name__}")
        elif self.default is None or set(self.default) != set(names):
            raise SearchSpaceError(f"{owner}.default = {self.default!r} is not allowed: a space through "
                                   f"{self.builder!r} must give the default point of {names}")
        object.__setattr__(self, "constraints", tuple(self.constraints))
        numeric = [t.name for t in tun if isinstance(t, Tunable)]
        for c in self.constraints:
            if not isinstance(c, Constraint) or c.lower not in numeric or c.upper not in numeric:
                raise SearchSpaceError(f"{owner}.constraints: {c!r} must be a Constraint between tunables {names}")
        point = self.default_point()
        try:
            self.check(point)
        except SearchSpaceError as exc:
            raise SearchSpaceError(f"{owner}: the shipped defaults are not a point of the space: {exc}") from None
        if self.gains(point) != self.gains_type():
            raise SearchSpaceError(f"{owner}: the default point {point} does not give "
                                   f"{self.gains_type.__name__}()")

    @property
    def names(self) -> tuple:
        """Tunable names, in order."""
        return tuple(t.name for t in self.tunables)

    def tunable(self, name: str) -> Tunable:
        """The tunable called ``name``."""
        for t in self.tunables:
            if t.name == name:
                return t
        raise SearchSpaceError(f"{name!r} is not a tunable of {self.gains_type.__name__}: allowed are "
                               f"{', '.join(self.names)}")

    def default_point(self) -> dict:
        """The point of the space that gives the shipped defaults."""
        if self.builder is not None:
            return dict(self.default)
        g = self.gains_type()
        return {n: getattr(g, n) for n in self.names}

    def check(self, values: dict) -> dict:
        """``values`` if it is a point of the space (every tunable, in bounds, constraints hold).

        Raises
        ------
        SearchSpaceError
            Naming the first parameter out of place.
        """
        extra = sorted(set(values) - set(self.names))
        if extra:
            raise SearchSpaceError(f"{extra[0]!r} is not a tunable of {self.gains_type.__name__}: allowed are "
                                   f"{', '.join(self.names)}")
        for t in self.tunables:
            if t.name not in values:
                raise SearchSpaceError(f"tunable {t.name!r} is missing")
            if not t.contains(values[t.name]):
                allowed = (f"one of {t.describe()}" if isinstance(t, Choice) else
                           f"in [{t.low:g}, {t.high:g}]" + (" and whole" if t.integer else ""))
                raise SearchSpaceError(f"{t.name} = {values[t.name]!r} is not allowed: must be {allowed}")
        for c in self.constraints:
            if not c.holds(values):
                raise SearchSpaceError(f"{c.lower} = {values[c.lower]!r} is not allowed: must be <= "
                                       f"{c.upper} = {values[c.upper]!r}")
        return values

    def gains(self, values: dict):
        """The gains object at the point ``values`` (the other gains at their defaults)."""
        values = {t.name: (values[t.name] if isinstance(t, Choice) else
                           int(values[t.name]) if t.integer else float(values[t.name])) for t in self.tunables}
        if self.builder is not None:
            return getattr(self.gains_type, self.builder)(**values)
        return self.gains_type(**values)

    @functools.cached_property
    def _default_gains(self):
        """``gains_type()`` (frozen: built once per space, not once per trial)."""
        return self.gains_type()

    def gains_dict(self, values: dict) -> dict:
        """The gain overrides at ``values``, as a plain dict of the gains class's fields
        (what :class:`studies.ControllerSpec` ``gains`` and a tuned-gains file hold)."""
        g = self.gains(values)
        default = self._default_gains
        # a nested options object (NMPC's weights) as the plain table of its fields
        return {f.name: asdict(v) if is_dataclass(v := getattr(g, f.name)) else v
                for f in fields(g) if getattr(g, f.name) != getattr(default, f.name)}

    def to_rows(self) -> list[dict]:
        """One row per tunable (name, range, low, high, scale, integer, unit, default) for tables;
        a :class:`Choice` has ``low = high = None``, scale ``"categorical"`` and its choices as range."""
        point = self.default_point()
        rows = []
        for t in self.tunables:
            if isinstance(t, Choice):
                rows.append({"name": t.name, "range": t.describe(), "low": None, "high": None,
                             "scale": "categorical", "integer": False, "unit": t.unit, "default": point[t.name]})
            else:
                rows.append({"name": t.name, "range": f"[{t.low:g}, {t.high:g}]", "low": t.low, "high": t.high,
                             "scale": "log" if t.log else "linear", "integer": t.integer, "unit": t.unit,
                             "default": point[t.name]})
        return rows

"""Checks of user-supplied numbers and flags, shared by the parameter and gains dataclasses.

Python and numpy numbers are accepted alike; a bool is not a number, a string is not a
bool; a huge integer (``10**400``) or an absurd magnitude is refused with a ``ValueError``
naming the owner, the field, the value and the allowed range, never an ``OverflowError``
or a ``TypeError`` from deep inside numpy.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

__all__ = ["real", "integer", "boolean", "show", "MAX_MAGNITUDE"]

#: Largest magnitude of a gain, weight or other unbounded setting: far beyond any meaningful
#: value in SI units, small enough that products of a few of them stay finite.
MAX_MAGNITUDE = 1e12


def show(value) -> str:
    """``repr`` of a value, shortened (a 400-digit integer, a 200 kB string)."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool) and abs(int(value)) > 10**18:
        return f"<integer of {len(str(abs(int(value)))) if abs(int(value)) < 10**4000 else 'over 4000'} digits>"
    text = repr(value)
    return text if len(text) <= 80 else text[:60] + "...(" + str(len(text)) + " chars)"


def _fail(owner: str, name: str, value, allowed: str):
    raise ValueError(f"{owner}.{name} = {show(value)} is not allowed: {allowed}")


def _fmt(x: float) -> str:
    return f"{x:g}"


def real(owner: str, name: str, value, *, lo: float | None = None, hi: float | None = MAX_MAGNITUDE,
         lo_strict: bool = False) -> float:
    """``value`` as a finite float in the range, else a ``ValueError`` naming ``owner.name``.

    Parameters
    ----------
    owner, name : str
        For the message (``"CraneParams"``, ``"m_t"``).
    value
        A Python or numpy real number (not a bool, not a string).
    lo, hi : float, optional
        Bounds (``hi`` inclusive; ``lo`` inclusive unless ``lo_strict``). ``lo=None`` means
        ``-hi``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        _fail(owner, name, value, "must be a real number")
    try:
        v = float(value)
    except (OverflowError, ValueError, TypeError):
        v = math.inf
    lo_ = -hi if lo is None and hi is not None else lo
    if lo_ is not None and lo_ == 0 and lo_strict:
        rule = "> 0"
    elif lo_ is not None and lo_ == 0:
        rule = ">= 0"
    elif lo_ is not None:
        rule = f"{'>' if lo_strict else '>='} {_fmt(lo_)}"
    else:
        rule = ""
    parts = ["finite"] + [r for r in (rule, f"<= {_fmt(hi)}" if hi is not None else "") if r]
    allowed = "must be " + (", ".join(parts[:-1]) + " and " + parts[-1] if len(parts) > 1 else parts[0])
    if not math.isfinite(v):
        _fail(owner, name, value, allowed)
    if lo_ is not None and (v <= lo_ if lo_strict else v < lo_):
        _fail(owner, name, value, allowed)
    if hi is not None and v > hi:
        _fail(owner, name, value, allowed)
    return v


def integer(owner: str, name: str, value, lo: int, hi: int) -> int:
    """``value`` as an int in ``[lo, hi]`` (Python or numpy integer, not a bool)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or not lo <= value <= hi:
        _fail(owner, name, value, f"must be an integer in [{lo}, {hi}]")
    return int(value)


def boolean(owner: str, name: str, value) -> bool:
    """``value`` as a bool: only ``True``/``False`` (or numpy bools); ``"no"`` or 1 are refused."""
    if not isinstance(value, (bool, np.bool_)):
        _fail(owner, name, value, "must be true or false (a boolean)")
    return bool(value)

"""Physical parameters of the deep-sea crane (SI units)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = ["CraneParams", "MODEL_VARIANTS"]

#: The two model variants (docs/decisions.md#model-variants): as printed in the paper, and physically consistent.
MODEL_VARIANTS = ("faithful", "consistent")

# Declarative checks: field -> (predicate, description of the allowed range).
_POSITIVE = ("m_t", "m_r", "L", "d", "EI", "rho")
_NON_NEGATIVE = ("c", "C_a", "C_d", "modal_damping_ratio")
_ANY_FINITE = ("current_speed",)
_MAX_MODES = 30


@dataclass(frozen=True, kw_only=True)
class CraneParams:
    """Parameters of the trolley and its flexible load in water.

    Defaults are the paper's values, completed by ours where the paper is silent
    (docs/decisions.md#defaults-we-chose)
    (``L``, ``EI``, ``n_modes``, ``n_quad``). Derived quantities are properties.
    Use :func:`dataclasses.replace` for variants.

    Parameters
    ----------
    m_t : float
        Trolley mass [kg].
    m_r : float
        Load (rod/cable) mass [kg]; the mass per unit length is ``m = m_r / L``.
    L : float
        Load length [m].
    d : float
        Load diameter [m].
    EI : float
        Bending stiffness [N m^2].
    c : float
        Viscous damping per metre of load [N s/m^2].
    rho : float
        Water density [kg/m^3].
    C_a : float
        Added-mass coefficient [-]. ``C_a = C_d = 0`` is the load in vacuum.
    C_d : float
        Drag coefficient [-]. ``C_d = 0`` switches the quadratic drag off.
    n_modes : int
        Number of Galerkin (cantilever) modes, 1 to 30.
    n_quad : int
        Gauss-Legendre points along the load for the drag integral, at least
        ``max(4, 2 * n_modes)``.
    model : {"faithful", "consistent"}
        ``"faithful"``: the equations as printed (default). ``"consistent"``: the trolley
        row obeys Newton's law for the whole system (docs/decisions.md#model-variants).
    current_speed : float
        Uniform current speed [m/s] inside the drag, ``v = x' + w_t - U_c`` (off: 0).
    modal_damping_ratio : float
        Extra modal damping ratio zeta [-] on each mode (off: 0).

    Raises
    ------
    ValueError
        At construction, naming the field, the value and the allowed range.

    Examples
    --------
    >>> p = CraneParams()
    >>> round(p.added_mass_per_length, 1), round(p.drag_coefficient, 1)
    (161.0, 205.0)
    >>> CraneParams(EI=-1.0)
    Traceback (most recent call last):
    ...
    ValueError: CraneParams.EI = -1.0 is not allowed: must be finite and > 0
    """

    m_t: float = 100.0
    m_r: float = 50.0
    L: float = 10.0
    d: float = 0.5
    EI: float = 1.5e6
    c: float = 10.0
    rho: float = 1025.0
    C_a: float = 0.8
    C_d: float = 0.8
    n_modes: int = 4
    n_quad: int = 32
    model: str = "faithful"
    current_speed: float = 0.0
    modal_damping_ratio: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("float", float):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    _fail(f.name, value, "must be a real number")
                object.__setattr__(self, f.name, float(value))
        for name in _POSITIVE:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                _fail(name, v, "must be finite and > 0")
        for name in _NON_NEGATIVE:
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                _fail(name, v, "must be finite and >= 0")
        for name in _ANY_FINITE:
            v = getattr(self, name)
            if not math.isfinite(v):
                _fail(name, v, "must be finite")
        _check_int(self, "n_modes", 1, _MAX_MODES)
        _check_int(self, "n_quad", max(4, 2 * self.n_modes), 1000)
        if self.model not in MODEL_VARIANTS:
            _fail("model", self.model, f"must be one of {MODEL_VARIANTS}")

    # -- derived quantities -------------------------------------------------------
    @property
    def mass_per_length(self) -> float:
        """Load mass per unit length ``m = m_r / L`` [kg/m]."""
        return self.m_r / self.L

    @property
    def added_mass_per_length(self) -> float:
        """Morison added mass per unit length ``m_a = (pi/4) rho C_a d^2`` [kg/m]."""
        return 0.25 * math.pi * self.rho * self.C_a * self.d**2

    @property
    def effective_mass_per_length(self) -> float:
        """``m_e = m + m_a`` [kg/m]."""
        return self.mass_per_length + self.added_mass_per_length

    @property
    def drag_coefficient(self) -> float:
        """Quadratic drag per unit length ``k_d = rho C_d d / 2`` [N s^2/m^3]."""
        return 0.5 * self.rho * self.C_d * self.d

    @property
    def total_mass(self) -> float:
        """Trolley plus load ``m_t + m_r`` [kg]."""
        return self.m_t + self.m_r


def _fail(name, value, allowed):
    raise ValueError(f"CraneParams.{name} = {value!r} is not allowed: {allowed}")


def _check_int(p, name, lo, hi):
    v = getattr(p, name)
    if isinstance(v, bool) or not isinstance(v, int):
        _fail(name, v, f"must be an integer in [{lo}, {hi}]")
    if not lo <= v <= hi:
        _fail(name, v, f"must be an integer in [{lo}, {hi}]")

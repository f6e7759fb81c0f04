"""Physical parameters of the deep-sea crane (SI units)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import checks

__all__ = ["CraneParams", "MODEL_VARIANTS", "PARAMETER_RANGES"]

#: The two model variants (docs/decisions.md#model-variants): as printed in the paper, and physically consistent.
MODEL_VARIANTS = ("faithful", "consistent")

#: Allowed range of every real field: ``(low, high, low_excluded)`` in SI units. Wide enough
#: for any crane from a desk model to an offshore rig (and for a vacuum, ``C_a = C_d = 0``),
#: narrow enough that the model's matrices, natural frequencies and linearization stay finite
#: for every combination.
PARAMETER_RANGES = {
    "m_t": (0.0, 1e7, True),                # kg
    "m_r": (0.0, 1e7, True),                # kg
    "L": (0.01, 1e4, False),                # m
    "d": (0.0, 100.0, True),                # m
    "EI": (0.0, 1e12, True),                # N m^2
    "c": (0.0, 1e7, False),                 # N s/m^2
    "rho": (0.0, 1e5, True),                # kg/m^3
    "C_a": (0.0, 100.0, False),             # -
    "C_d": (0.0, 100.0, False),             # -
    "current_speed": (-100.0, 100.0, False),  # m/s
    "modal_damping_ratio": (0.0, 100.0, False),  # -
}
_MAX_MODES = 30
_MAX_QUAD = 1000
#: ``n_quad`` when not given: enough points for the drag integral of ``n_modes`` modes.
_DEFAULT_QUAD = 32


class _AutoQuad(int):
    """``n_quad`` chosen by the rule ``max(32, 2 n_modes)``, not by the user: stays automatic
    through :func:`dataclasses.replace` (so ``replace(p, n_modes=30)`` gets 60 points).
    An ``int`` for everything else (equality, hashing, JSON, repr)."""

    __slots__ = ()

    def __repr__(self):
        return int.__repr__(self)

    def __reduce__(self):
        return (_AutoQuad, (int(self),))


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
    n_quad : int, optional
        Gauss-Legendre points along the load for the drag integral, in
        ``[max(4, 2 * n_modes), 1000]``. Default ``max(32, 2 * n_modes)`` (32 up to 16
        modes), which follows ``n_modes`` through :func:`dataclasses.replace`.
    model : {"faithful", "consistent"}
        ``"faithful"``: the equations as printed (default). ``"consistent"``: the trolley
        row obeys Newton's law for the whole system (docs/decisions.md#model-variants).
    current_speed : float
        Uniform current speed [m/s] inside the drag, ``v = x' + w_t - U_c`` (off: 0).
    modal_damping_ratio : float
        Extra modal damping ratio zeta [-] on each mode (off: 0).

    Every real field accepts Python and numpy numbers within :data:`PARAMETER_RANGES`:
    ``m_t, m_r`` in (0, 1e7] kg, ``L`` in [0.01, 1e4] m, ``d`` in (0, 100] m, ``EI`` in
    (0, 1e12] N m^2, ``c`` in [0, 1e7] N s/m^2, ``rho`` in (0, 1e5] kg/m^3, ``C_a, C_d`` in
    [0, 100], ``current_speed`` in [-100, 100] m/s, ``modal_damping_ratio`` in [0, 100].
    The model builds for every accepted combination.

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
    ValueError: CraneParams.EI = -1.0 is not allowed: must be finite, > 0 and <= 1e+12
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
    n_quad: int = _AutoQuad(_DEFAULT_QUAD)
    model: str = "faithful"
    current_speed: float = 0.0
    modal_damping_ratio: float = 0.0

    def __post_init__(self):
        for name, (lo, hi, strict) in PARAMETER_RANGES.items():
            object.__setattr__(self, name, checks.real("CraneParams", name, getattr(self, name), lo=lo, hi=hi,
                                                        lo_strict=strict))
        n_modes = checks.integer("CraneParams", "n_modes", self.n_modes, 1, _MAX_MODES)
        object.__setattr__(self, "n_modes", n_modes)
        if isinstance(self.n_quad, _AutoQuad):
            object.__setattr__(self, "n_quad", _AutoQuad(max(_DEFAULT_QUAD, 2 * n_modes)))
        else:
            object.__setattr__(self, "n_quad", checks.integer("CraneParams", "n_quad", self.n_quad,
                                                               max(4, 2 * n_modes), _MAX_QUAD))
        if not isinstance(self.model, str) or self.model not in MODEL_VARIANTS:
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
    raise ValueError(f"CraneParams.{name} = {checks.show(value)} is not allowed: {allowed}")

"""Fixed-gain hierarchical sliding-mode control on a one-mode design model (docs/decisions.md#fixed-gain-hsmc)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ._common import check_gains, hard_sat
from .base import Controller
from .search import SearchSpace, Tunable

__all__ = ["HsmcGains", "HsmcController"]


@dataclass(frozen=True, kw_only=True)
class HsmcGains:
    """Gains of the fixed-gain HSMC (Wang, Yi, Zhao & Liu 2004; Qian & Yi 2016).

    Defaults are our starting gains (docs/decisions.md#fixed-gain-hsmc).

    Parameters
    ----------
    c1 : float
        Trolley surface slope ``s1 = c1 e1 + e1'`` [1/s].
    c2 : float
        Sway surface slope ``s2 = c2 q1 + q1'`` [1/s].
    alpha : float
        Weight of ``s1`` in ``S = alpha s1 + s2`` [-].
    kappa : float
        Proportional reaching rate [1/s].
    eta : float
        Switching gain [m/s^2].
    Phi : float
        Boundary-layer width of ``sat(S / Phi)`` [m/s].
    """

    c1: float = 2.0
    c2: float = 0.5
    alpha: float = 5.0
    kappa: float = 1.0
    eta: float = 2.0
    Phi: float = 1.0

    def __post_init__(self):
        check_gains(self, positive=("c1", "alpha", "Phi"), non_negative=("kappa", "eta"), finite=("c2",))


class HsmcController(Controller):
    """Fixed-gain HSMC: one sliding surface ``S = alpha s1 + s2`` over trolley and first mode.

    Design model: the design parameters with one mode, ``x'' = f1 + b1 u``,
    ``q1'' = f2 + b2 u`` (``f`` the model's accelerations at ``u = 0``, drag included;
    ``b`` its input column). The mode is read from the tip: ``q1 = w(L) / phi_1(L)``,
    ``q1' = w_t(L) / phi_1(L)``. With ``e1 = x - x_d``::

        s1 = c1 e1 + e1',  s2 = c2 q1 + q1',  S = alpha s1 + s2
        u  = [alpha b1 u_eq1 + b2 u_eq2 - kappa S - eta sat(S/Phi)] / (alpha b1 + b2)
        u_eq1 = (x_d'' - c1 e1' - f1) / b1,  u_eq2 = (-c2 q1' - f2) / b2

    so that ``S' = -kappa S - eta sat(S/Phi)`` on the design model; ``sat`` is the
    boundary-layer ``clip(., -1, 1)``.

    Parameters
    ----------
    gains : HsmcGains, optional
        Default ``HsmcGains()``.
    design_params : CraneParams, optional
        Design model parameters (``n_modes`` is replaced by 1).
    dt, u_min, u_max : float
        Sample period [s] and input bounds [N].

    Raises
    ------
    ValueError
        If ``alpha b1 + b2 = 0`` for the design model (the surface does not see ``u``).
    """

    name = "hsmc"
    signal_names = ("s1", "s2", "S", "u_eq", "u_sw")
    gains_type = HsmcGains
    search_space = SearchSpace(HsmcGains, (
        Tunable("c1", 0.2, 10.0, log=True, unit="1/s"),
        Tunable("c2", -2.0, 5.0, unit="1/s"),
        Tunable("alpha", 0.5, 50.0, log=True),
        Tunable("kappa", 0.1, 10.0, log=True, unit="1/s"),
        Tunable("eta", 0.05, 20.0, log=True, unit="m/s^2"),
        Tunable("Phi", 0.05, 10.0, log=True, unit="m/s")))
    model_based = True

    def __init__(self, *, gains: HsmcGains | None = None, design_params=None, dt: float = 0.1,
                 u_min: float = -200.0, u_max: float = 200.0):
        super().__init__(gains=gains, design_params=design_params, dt=dt, u_min=u_min, u_max=u_max)
        from ocp_crane import CraneModel

        self.design_model = CraneModel(replace(self.design_params, n_modes=1))
        lin = self.design_model.linearize()
        self._b1, self._b2 = float(lin.B[2, 0]), float(lin.B[3, 0])
        self._phi_L = float(lin.C[2, 1])
        self._denominator = self.gains.alpha * self._b1 + self._b2
        if abs(self._denominator) < 1e-12 * (abs(self._b1) + abs(self._b2)):
            raise ValueError(f"HsmcGains.alpha = {self.gains.alpha!r} makes alpha b1 + b2 = 0 "
                             f"(b1 = {self._b1:.4g}, b2 = {self._b2:.4g}): choose another alpha")

    def _reset(self, rngs):
        pass  # no internal state

    def _step(self, t, y, r):
        g = self.gains
        q1 = y[:, 2] / self._phi_L
        q1d = y[:, 3] / self._phi_L
        X = np.stack([y[:, 0], q1, y[:, 1], q1d])  # (4, B): design-model state
        acc = np.array(self.design_model.rhs(X, 0.0, 0.0, 0.0))  # (4, B)
        f1, f2 = acc[2], acc[3]
        e1 = y[:, 0] - r[:, 0]
        e1d = y[:, 1] - r[:, 1]
        s1 = g.c1 * e1 + e1d
        s2 = g.c2 * q1 + q1d
        S = g.alpha * s1 + s2
        u_eq = (g.alpha * (r[:, 2] - g.c1 * e1d - f1) + (-g.c2 * q1d - f2)) / self._denominator
        u_sw = (-g.kappa * S - g.eta * hard_sat(S / g.Phi)) / self._denominator
        return u_eq + u_sw, {"s1": s1, "s2": s2, "S": S, "u_eq": u_eq, "u_sw": u_sw}

"""RBF-network sliding-mode control of the trolley alone (J. Liu 2017; docs/decisions.md#nn-smc)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ocp_crane.batched import dot_rows

from ._common import check_gains, finite_tuple, hard_sat
from .base import Controller
from .search import SearchSpace, Tunable

__all__ = ["NnSmcGains", "NnSmcController", "MAX_CENTERS"]

#: Most grid values of the RBF centres per axis (a grid of 1024 RBFs).
MAX_CENTERS = 32


@dataclass(frozen=True, kw_only=True)
class NnSmcGains:
    """Gains of the RBF-network SMC; defaults are our starting gains (docs/decisions.md#nn-smc).

    Parameters
    ----------
    c : float
        Surface slope ``s = c e1 + e1'`` [1/s].
    k : float
        Proportional reaching rate [1/s].
    eta : float
        Switching gain [m/s^2].
    Phi : float
        Boundary-layer width [m/s].
    gamma : float
        Weight adaptation rate ``W' = gamma s h`` [1/m].
    centers : tuple of float
        Grid values of the RBF centres in each of ``e1`` [m] and ``e1'`` [m/s] (3 x 3 grid); at most
        :data:`MAX_CENTERS` (the grid has their square: 100,000 values asked for 74.5 GiB).
    width : float
        RBF width ``b`` in ``h_j = exp(-|z - c_j|^2 / (2 b^2))`` [m and m/s: the units of ``z = [e1, e1']``].
    """

    c: float = 2.0
    k: float = 2.0
    eta: float = 0.2
    Phi: float = 0.05
    gamma: float = 10.0
    centers: tuple = (-0.5, 0.0, 0.5)
    width: float = 0.5

    def __post_init__(self):
        check_gains(self, positive=("c", "Phi", "width"), non_negative=("k", "eta", "gamma"))
        if isinstance(self.centers, (tuple, list)) and not 1 <= len(self.centers) <= MAX_CENTERS:
            raise ValueError(f"NnSmcGains.centers has {len(self.centers)} values: must have 1 to {MAX_CENTERS} "
                             f"(the RBF grid is their square)")
        finite_tuple(self, "centers")


class NnSmcController(Controller):
    """``u = M (-W^T h(z) + x_d'' - c e1' - eta sat(s/Phi) - k s)``, ``W' = gamma s h``.

    ``e1 = x - x_d``, ``M = m_t + m_r`` of the design parameters, ``z = [e1, e1']``, ``h``
    Gaussian RBFs on the grid ``centers x centers``; the weights start at 0 and are
    updated by explicit Euler after the input is computed. No sway feedback.

    Parameters
    ----------
    gains : NnSmcGains, optional
        Default ``NnSmcGains()``.
    design_params : CraneParams, optional
        Gives ``M = m_t + m_r``.
    dt, u_min, u_max : float
        Sample period [s] and input bounds [N].
    """

    name = "nnsmc"
    signal_names = ("s", "u_nn", "w_norm")
    gains_type = NnSmcGains
    search_space = SearchSpace(NnSmcGains, (
        Tunable("c", 0.2, 10.0, log=True, unit="1/s"),
        Tunable("k", 0.2, 20.0, log=True, unit="1/s"),
        Tunable("eta", 0.01, 5.0, log=True, unit="m/s^2"),
        Tunable("Phi", 0.005, 2.0, log=True, unit="m/s"),
        Tunable("gamma", 0.01, 100.0, log=True, unit="1/m"),
        Tunable("width", 0.05, 5.0, log=True)))
    model_based = True

    def __init__(self, *, gains: NnSmcGains | None = None, design_params=None, dt: float = 0.1,
                 u_min: float = -200.0, u_max: float = 200.0):
        super().__init__(gains=gains, design_params=design_params, dt=dt, u_min=u_min, u_max=u_max)
        self.mass = self.design_params.total_mass
        c = np.asarray(self.gains.centers, dtype=float)
        self.centers_ = np.stack(np.meshgrid(c, c, indexing="ij"), -1).reshape(-1, 2)  # (9, 2)

    def _reset(self, rngs):
        self.W_ = np.zeros((len(rngs), len(self.centers_)))

    def _step(self, t, y, r):
        g = self.gains
        e1 = y[:, 0] - r[:, 0]
        e1d = y[:, 1] - r[:, 1]
        s = g.c * e1 + e1d
        z = np.stack([e1, e1d], 1)
        dz = (z[:, None, :] - self.centers_) ** 2
        h = np.exp(-(dz[:, :, 0] + dz[:, :, 1]) / (2 * g.width ** 2))  # (B, 9)
        u_nn = -self.mass * dot_rows(self.W_, h)  # fixed order: a run's bits do not depend on the batch
        u = u_nn + self.mass * (r[:, 2] - g.c * e1d - g.eta * hard_sat(s / g.Phi) - g.k * s)
        self.W_ = self.W_ + g.gamma * self.dt * s[:, None] * h
        return u, {"s": s, "u_nn": u_nn, "w_norm": np.sqrt(dot_rows(self.W_, self.W_))}

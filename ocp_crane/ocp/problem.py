"""The tracking OCP of the crane (the *what*): its weights and the problem, apart from any transcription."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model import CraneModel

__all__ = ["OcpWeights", "TrackingOcp", "reference_states"]


def _check_weight(owner, name, value, positive=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value < 0 or (positive and value == 0):
        allowed = "> 0" if positive else ">= 0"
        raise ValueError(f"{owner}.{name} = {value!r} is not allowed: must be finite and {allowed}")


@dataclass(frozen=True, kw_only=True)
class OcpWeights:
    """Weights of the tracking cost (per second of horizon; the stage cost is multiplied by ``dt``).

    Parameters
    ----------
    position : float
        On the trolley position error ``(x - x_d)^2`` [1/(m^2 s)].
    velocity : float
        On the trolley velocity error ``(x' - x_d')^2`` [1/(m^2 s)] (per (m/s)^2 and second).
    tip : float
        On the tip deflection ``w(L)^2`` [1/(m^2 s)].
    tip_rate : float
        On the tip velocity ``w_t(L)^2`` [s/m^2] (per (m/s)^2 and second).
    input : float
        On the input ``u^2`` [1/(N^2 s)], > 0.
    input_rate : float
        On the input rate ``((u_k - u_{k-1}) / dt)^2`` [s/N^2] (per (N/s)^2 and second).

    The defaults are Bryson's rule with 5 cm position error, 0.5 m/s velocity error, 5 cm tip
    deflection, 200 N input and 4000 N/s input rate.
    """

    position: float = 400.0
    velocity: float = 4.0
    tip: float = 400.0
    tip_rate: float = 0.0
    input: float = 2.5e-5
    input_rate: float = 6.25e-8

    def __post_init__(self):
        for name in ("position", "velocity", "tip", "tip_rate", "input_rate"):
            _check_weight("OcpWeights", name, getattr(self, name))
        _check_weight("OcpWeights", "input", self.input, positive=True)

    def state_weight(self, model: CraneModel) -> np.ndarray:
        """The state weight ``Q = sum_j w_j c_j c_j'`` over the weighted output rows, (nx, nx)."""
        C = model.linearize().C
        w = (self.position, self.velocity, self.tip, self.tip_rate)
        return sum(wj * np.outer(C[j], C[j]) for j, wj in enumerate(w))


@dataclass(frozen=True, kw_only=True, eq=False)
class TrackingOcp:
    """The tracking OCP of the crane (the *what*), independent of any transcription.

    Parameters
    ----------
    model : CraneModel
        The design model (may differ from the plant).
    weights : OcpWeights
        Stage-cost weights.
    u_min, u_max : float
        Input bounds [N], ``u_min < u_max``.
    tip_bound : float or None
        Bound ``|w(L)| <= tip_bound`` [m] on the tip deflection at stages ``1..H`` (off: None).
    terminal : ndarray, shape (nx, nx), optional
        Terminal weight ``P`` (symmetric, positive semi-definite); e.g. the LQR Riccati
        solution for the same ``Q, R``. None: no terminal cost.
    """

    model: CraneModel
    weights: OcpWeights = field(default_factory=OcpWeights)
    u_min: float = -200.0
    u_max: float = 200.0
    tip_bound: float | None = None
    terminal: np.ndarray | None = None

    def __post_init__(self):
        if not isinstance(self.model, CraneModel):
            raise ValueError(f"TrackingOcp.model must be a CraneModel, got {type(self.model).__name__}")
        if not isinstance(self.weights, OcpWeights):
            raise ValueError(f"TrackingOcp.weights must be an OcpWeights, got {type(self.weights).__name__}")
        if not (math.isfinite(self.u_min) and math.isfinite(self.u_max) and self.u_min < self.u_max):
            raise ValueError(f"TrackingOcp.u_min, u_max = {self.u_min!r}, {self.u_max!r} are not allowed: "
                             "need finite u_min < u_max")
        if self.tip_bound is not None and not (math.isfinite(self.tip_bound) and self.tip_bound > 0):
            raise ValueError(f"TrackingOcp.tip_bound = {self.tip_bound!r} is not allowed: "
                             "must be None or finite and > 0")
        if self.terminal is not None:
            P = np.array(self.terminal, dtype=float)
            nx = self.model.nx
            if P.shape != (nx, nx) or not np.all(np.isfinite(P)):
                raise ValueError(f"TrackingOcp.terminal has shape {P.shape}: expected finite ({nx}, {nx})")
            if not np.allclose(P, P.T, rtol=1e-8, atol=1e-10 * max(1.0, np.abs(P).max())):
                raise ValueError("TrackingOcp.terminal is not symmetric: pass (P + P.T) / 2")
            P = 0.5 * (P + P.T)
            P.setflags(write=False)
            object.__setattr__(self, "terminal", P)

    @property
    def state_weight(self) -> np.ndarray:
        """``Q`` of the stage cost, (nx, nx)."""
        return self.weights.state_weight(self.model)


def reference_states(model: CraneModel, position, velocity) -> np.ndarray:
    """Reference states: the load at rest relative to a trolley at ``position`` moving at ``velocity``.

    Parameters
    ----------
    model : CraneModel
    position, velocity : float or array_like, shape (n,)
        ``x_d`` [m] and ``x_d'`` [m/s].

    Returns
    -------
    ndarray, shape (n, nx)
    """
    pos = np.atleast_1d(np.asarray(position, dtype=float))
    vel = np.broadcast_to(np.asarray(velocity, dtype=float), pos.shape)
    X = np.zeros((pos.size, model.nx))
    X[:, 0] = pos
    X[:, model.nz] = vel
    return X


def _input_scale(problem: TrackingOcp) -> float:
    return max(abs(problem.u_min), abs(problem.u_max))

"""The hindsight trade-off frontier of one run: MSE against input activity under a residual-sway bound.

One point of the frontier is :class:`FrontierOcp`, the :class:`~ocp_crane.ocp.HindsightOcp`
of a run (its plant's own period map, disturbance realization, reference, initial state and
input bounds) with an activity term and a sway constraint::

    min_{u_0..u_{K-1}}  1/|T| sum_{k in T} (x_k - x_d,k)^2  +  lambda sum_{k=1}^{K-1} (u_k - u_{k-1})^2 / dt
    s.t. x_{k+1} = Phi(x_k, u_k, t_k, forcing_k),  x_0 given,  u_min <= u_k <= u_max,
         1/|W| sum_{k in W} w_tip,k^2 <= s_max^2         (W: the samples t_k >= t_sway)

``T`` is the run's tracking window (:attr:`HindsightOcp.tracking_rows
<ocp_crane.ocp.HindsightOcp.tracking_rows>`): the whole run, or for regulation the samples
from ``tracking_start`` on.

The activity is the chattering energy of :func:`studies.metrics.chattering_energy` and the
sway the RMS tip deflection of :func:`studies.metrics.sway_after_move` (the same sums, the
same window), so a replayed optimum's metrics are the problem's terms. ``lambda = 0`` and no
bound is the MSE floor (:func:`~ocp_crane.ocp.transcribe_hindsight`): both are solved by the one
transcription, :func:`~ocp_crane.ocp.hindsight.solve_whole_run`.

IPOPT finds a local optimum: on the drag-free plant (``C_d = 0``) the period map is linear and
the problem a convex QP (a QCQP with the bound), so the point is the global optimum there;
with drag it is the best found (a multi-start spread says how much the start matters).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .hindsight import HindsightOcp, HindsightSolution, solve_whole_run

__all__ = ["FrontierOcp", "transcribe_frontier"]


@dataclass(frozen=True, kw_only=True, eq=False)
class FrontierOcp:
    """One point of the trade-off frontier of a run (the *what*, see the module docstring).

    Parameters
    ----------
    run : HindsightOcp
        The run (plant, parameters, forcing, reference, initial state, input bounds).
    activity_weight : float
        ``lambda`` [m² s / N²], finite and >= 0 (the weight of the chattering energy).
    sway_start : float
        ``t_sway`` [s], the first sample time of the sway window, in ``[0, K dt]``.
    sway_bound : float or None
        ``s_max`` [m], finite and > 0; None: no bound.

    Raises
    ------
    ValueError
        Naming the field, the value and what is allowed.
    """

    run: HindsightOcp
    activity_weight: float = 0.0
    sway_start: float = 0.0
    sway_bound: float | None = None

    def __post_init__(self):
        if not isinstance(self.run, HindsightOcp):
            raise ValueError(f"FrontierOcp.run must be a HindsightOcp, got {type(self.run).__name__}")
        lam = self.activity_weight
        if isinstance(lam, bool) or not isinstance(lam, (int, float)) or not math.isfinite(lam) or lam < 0:
            raise ValueError(f"FrontierOcp.activity_weight = {lam!r} is not allowed: must be finite and >= 0")
        end = self.run.periods * self.run.plant.dt
        ts = self.sway_start
        if isinstance(ts, bool) or not isinstance(ts, (int, float)) or not (0 <= ts <= end + 1e-9):
            raise ValueError(f"FrontierOcp.sway_start = {ts!r} is not allowed: must be in [0, {end:g}] s")
        b = self.sway_bound
        if b is not None and (isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b)
                              or b <= 0):
            raise ValueError(f"FrontierOcp.sway_bound = {b!r} is not allowed: must be None or finite and > 0")

    @property
    def sway_rows(self) -> np.ndarray:
        """The samples ``k`` of the sway window, ``t_k = k dt >= t_sway`` (the metric's test)."""
        t = np.arange(self.run.periods + 1) * self.run.plant.dt
        return np.flatnonzero(t >= self.sway_start - 1e-9)


def transcribe_frontier(problem: FrontierOcp, *, u_start=None, tol: float = 1e-10,
                        max_iter: int = 300) -> HindsightSolution:
    """Solve one frontier point by multiple shooting over the whole run (IPOPT).

    Parameters
    ----------
    problem : FrontierOcp
    u_start : ndarray, shape (K,), optional
        The start's input [N] (one start of a multi-start); default ``u = 0``.
    tol, max_iter
        IPOPT's tolerance and iteration limit.

    Returns
    -------
    HindsightSolution
        ``objective`` is MSE + lambda * activity at the optimum.

    Raises
    ------
    RuntimeError
        When IPOPT does not converge (the status is in the message).
    """
    if not isinstance(problem, FrontierOcp):
        raise ValueError(f"problem must be a FrontierOcp, got {type(problem).__name__}")
    return solve_whole_run(problem.run, activity_weight=float(problem.activity_weight),
                           sway_rows=problem.sway_rows, sway_bound=problem.sway_bound, u_start=u_start,
                           tol=tol, max_iter=max_iter)

"""Optimal control of the crane: the problem (*what*) apart from its transcription (*how*).

The problem, :class:`TrackingOcp`, is the tracking OCP of the NMPC (docs/decisions.md#nmpc)::

    min  sum_{k=0}^{H-1} dt [ e_k' Q e_k + r u_k^2 + r_du ((u_k - u_{k-1}) / dt)^2 ] + e_H' P e_H
    s.t. x_{k+1} = F(x_k, u_k),  x_0 = x_hat,  u_min <= u_k <= u_max,  |w_tip(x_k)| <= w_max (k >= 1)

with ``e_k = x_k - x_ref,k`` (the reference state is the rest shape at ``x_d,k`` moving at
``x_d',k``), ``Q`` built from :class:`OcpWeights` on the outputs (trolley position and
velocity, tip deflection and tip velocity), ``P`` a terminal weight (the LQR Riccati solution)
and ``u_{-1}`` the input applied before the horizon.

The transcription, :class:`MultipleShooting`, integrates the design model with fixed-step RK4
substeps (or Lawson's exponential RK4) over each interval ``dt`` and orders the decision vector
stage-wise ``[s_0, u_0, s_1, u_1, .., s_H]`` (``s_k = [x_k, u_{k-1}]``, the input in units of
its bound) so that structure-exploiting solvers (HPIPM, FATROP) see the OCP blocks. :class:`SolverOptions` chooses the solver; :func:`transcribe` compiles everything
once into an :class:`OcpSolver` whose :meth:`OcpSolver.solve` is called with warm starts.

A second problem, :class:`HindsightOcp` (:mod:`~ocp_crane.ocp.hindsight`), is the best input of
one whole run known in advance (the plant's own period map, its disturbance realization): the
MSE floor no controller can beat, transcribed the same way (multiple shooting, the period map
one interval) by :func:`transcribe_hindsight`. Its generalization, :class:`FrontierOcp`
(:mod:`~ocp_crane.ocp.frontier`), adds an input-activity term and a residual-sway bound: one point
of the hindsight trade-off frontier, by the same transcription (the floor is its ``lambda = 0``,
unbounded point).

The package's modules: :mod:`~ocp_crane.ocp.problem` (the *what*),
:mod:`~ocp_crane.ocp.transcription` (the *how*), :mod:`~ocp_crane.ocp.solver` (options,
compiled solver, solution), :mod:`~ocp_crane.ocp.rti` (the real-time iteration) and
:mod:`~ocp_crane.ocp.hindsight`, :mod:`~ocp_crane.ocp.frontier`; every name is importable from ``ocp_crane.ocp``.
"""

from .frontier import FrontierOcp, transcribe_frontier
from .hindsight import HindsightOcp, HindsightSolution, transcribe_hindsight
from .problem import OcpWeights, TrackingOcp, reference_states
from .solver import (DENSE_QP_SOLVERS, QP_SOLVERS, SOLVERS, STATUS_CODES, OcpSolution, OcpSolver, Preparation,
                     SolverOptions)
from .transcription import INTEGRATORS, MultipleShooting, exp_rk4_interval, rk4_interval, transcribe

__all__ = [
    "OcpWeights", "TrackingOcp", "MultipleShooting", "SolverOptions", "OcpSolver", "OcpSolution",
    "transcribe", "reference_states", "rk4_interval", "exp_rk4_interval", "STATUS_CODES", "SOLVERS",
    "QP_SOLVERS", "INTEGRATORS", "Preparation", "DENSE_QP_SOLVERS", "HindsightOcp", "HindsightSolution",
    "transcribe_hindsight", "FrontierOcp", "transcribe_frontier",
]

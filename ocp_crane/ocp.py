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

Just-in-time compiled code is cached on disk (``cache_dir() / "jit"``) by a hash of the
generated C source, which describes the model, cost, horizon and solver options entirely:
repeated runs and CI on the same machine do not recompile.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .codegen import jit_options as _jit_options
from .model import CraneModel

__all__ = [
    "OcpWeights", "TrackingOcp", "MultipleShooting", "SolverOptions", "OcpSolver", "OcpSolution",
    "transcribe", "reference_states", "rk4_interval", "exp_rk4_interval", "STATUS_CODES", "SOLVERS",
    "QP_SOLVERS", "INTEGRATORS",
]

#: Numeric solver status reported per solve (and per run by the NMPC controller).
STATUS_CODES = {
    0: "solved",            # converged to the tolerance
    1: "iteration_limit",   # stopped at max_iter (the normal outcome of a real-time iteration)
    2: "infeasible",        # the solver declared the problem (or its QP) infeasible
    3: "failed",            # any other failure: non-finite values, solver error, restoration
}
#: NLP solvers of :class:`SolverOptions`.
SOLVERS = ("ipopt", "sqp", "fatrop")
#: QP solvers for ``method="sqp"`` (CasADi conic plugins).
QP_SOLVERS = ("hpipm", "qrqp", "osqp", "daqp")
#: Integrators of :class:`MultipleShooting`.
INTEGRATORS = ("rk4", "exp-rk4")
_HESSIANS = ("gauss-newton", "exact")
# HPIPM's "speed" mode is up to 10x faster on the first, saturated samples but less accurate:
# enough for one real-time iteration, not for a converged SQP (it stalls above tol).
_HPIPM_RTI_OPTIONS = {"mode": "speed"}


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


@dataclass(frozen=True, kw_only=True)
class MultipleShooting:
    """Multiple shooting with fixed-step RK4 substeps of the design model (the *how*).

    Parameters
    ----------
    horizon : int
        Number of intervals ``H`` >= 1.
    dt : float
        Interval length [s] (the controller period), > 0.
    substeps : int, optional
        RK4 substeps per interval; by default ``ceil(dt * omega_max / omega_h)`` from the
        design model's fastest linear mode.
    omega_h : float
        Target ``h * omega_max`` for the automatic substep, in (0, 2.5] (RK4 is stable to 2.83).
    integrator : {"rk4", "exp-rk4"}
        ``"rk4"``: classical Runge-Kutta 4 on the whole right-hand side (the substep is bounded
        by the stiff modes). ``"exp-rk4"``: Lawson's exponential RK4 (integrating factor): the
        linear part ``A x + B u`` (at rest, where the drag has zero slope) is integrated
        exactly by its matrix exponential, RK4 handles only the drag; it is stable for any
        step, so one substep per interval is the default. Its linearization at rest is the
        exact zero-order-hold discretization.
    """

    horizon: int = 20
    dt: float = 0.1
    substeps: int | None = None
    omega_h: float = 2.0
    integrator: str = "rk4"

    def __post_init__(self):
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or not 1 <= self.horizon <= 1000:
            raise ValueError(f"MultipleShooting.horizon = {self.horizon!r} is not allowed: "
                             "must be an integer in [1, 1000]")
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"MultipleShooting.dt = {self.dt!r} is not allowed: must be finite and > 0")
        if self.substeps is not None and (isinstance(self.substeps, bool) or not isinstance(self.substeps, int)
                                          or self.substeps < 1):
            raise ValueError(f"MultipleShooting.substeps = {self.substeps!r} is not allowed: "
                             "must be None or an integer >= 1")
        if not (isinstance(self.omega_h, (int, float)) and 0 < self.omega_h <= 2.5):
            raise ValueError(f"MultipleShooting.omega_h = {self.omega_h!r} is not allowed: must be in (0, 2.5]")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"MultipleShooting.integrator = {self.integrator!r} is not allowed: "
                             f"must be one of {INTEGRATORS}")

    def substeps_for(self, model: CraneModel) -> int:
        """The number of RK4 substeps used for ``model``."""
        if self.substeps is not None:
            return self.substeps
        if self.integrator == "exp-rk4":
            return 1
        return max(1, math.ceil(self.dt * model.max_frequency / self.omega_h))

    def interval(self, model: CraneModel) -> ca.Function:
        """``x_next = interval(x, u)``: one interval ``dt`` of ``model`` without disturbance."""
        n = self.substeps_for(model)
        if self.integrator == "exp-rk4":
            return exp_rk4_interval(model, self.dt, n)
        return rk4_interval(model, self.dt, n)


@dataclass(frozen=True, kw_only=True)
class SolverOptions:
    """The NLP solver and how far it iterates.

    Parameters
    ----------
    method : {"sqp", "ipopt", "fatrop"}
        CasADi ``sqpmethod``, IPOPT (interior point, MUMPS) or FATROP (structure-exploiting
        interior point).
    qpsol : {"hpipm", "qrqp", "osqp", "daqp"}
        QP solver of ``method="sqp"``; HPIPM is given the OCP block structure.
    hessian : {"gauss-newton", "exact"}
        ``"gauss-newton"``: the Hessian of the cost only (constant, convex; the dynamics'
        curvature is dropped with ``casadi.no_hess``). ``"exact"``: the Lagrangian Hessian
        (IPOPT and FATROP only).
    rti : bool
        Real-time iteration: one SQP iteration per sample (``method="sqp"`` only).
    max_iter : int
        Iteration limit of a converged solve.
    tol : float
        Convergence tolerance (KKT / primal-dual), > 0.
    tol_du : float, optional
        SQP only: a separate tolerance on the dual infeasibility ``|grad L|_inf`` (default
        ``tol``). The Gauss-Newton SQP converges linearly (the drag's curvature is left out of
        its Hessian), its multipliers slowest: a looser ``tol_du`` with a tight ``tol`` keeps
        the plan feasible and its cost optimal to ~1e-9 in a third of the iterations.
    jit : bool
        Just-in-time compile the NLP functions to C (cached on disk by a source hash).
    """

    method: str = "sqp"
    qpsol: str = "hpipm"
    hessian: str = "gauss-newton"
    rti: bool = False
    max_iter: int = 50
    tol: float = 1e-8
    tol_du: float | None = None
    jit: bool = False

    def __post_init__(self):
        if self.method not in SOLVERS:
            raise ValueError(f"SolverOptions.method = {self.method!r} is not allowed: must be one of {SOLVERS}")
        if self.qpsol not in QP_SOLVERS:
            raise ValueError(f"SolverOptions.qpsol = {self.qpsol!r} is not allowed: must be one of {QP_SOLVERS}")
        if self.hessian not in _HESSIANS:
            raise ValueError(f"SolverOptions.hessian = {self.hessian!r} is not allowed: must be one of {_HESSIANS}")
        if self.hessian == "exact" and self.method == "sqp":
            raise ValueError("SolverOptions.hessian = 'exact' is not allowed with method = 'sqp': the "
                             "Lagrangian Hessian is indefinite and CasADi's convexified SQP stalls on this "
                             "OCP; use 'gauss-newton', or method = 'ipopt' / 'fatrop' for the exact Hessian")
        if self.rti and self.method != "sqp":
            raise ValueError(f"SolverOptions.rti = True is not allowed with method = {self.method!r}: "
                             "real-time iteration needs method = 'sqp'")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ValueError(f"SolverOptions.max_iter = {self.max_iter!r} is not allowed: must be an integer >= 1")
        for name in ("tol", "tol_du"):
            v = getattr(self, name)
            if name == "tol_du" and v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"SolverOptions.{name} = {v!r} is not allowed: must be finite and > 0")

    @property
    def label(self) -> str:
        """Short description, e.g. ``"sqp-gn-hpipm-rti"``, ``"ipopt-exact"``."""
        if self.method != "sqp":
            return self.method + ("-exact" if self.hessian == "exact" else "")
        return f"sqp-gn-{self.qpsol}" + ("-rti" if self.rti else "")


@dataclass(frozen=True, eq=False)
class OcpSolution:
    """One solve of the OCP.

    Attributes
    ----------
    x : ndarray, shape (H+1, nx)
        Planned states.
    u : ndarray, shape (H,)
        Planned inputs [N].
    objective : float
        Cost at the returned point.
    status : int
        :data:`STATUS_CODES` key.
    return_status : str
        The solver's own status text.
    iterations : int
        Solver iterations.
    solve_time : float
        Wall-clock time of the solver call [s].
    lam_x, lam_g : ndarray
        Multipliers (for a warm start).
    success : bool
        The plan can be applied: solved (status 0), or a real-time iteration that finished
        (status 1 with ``rti``), with finite values.
    """

    x: np.ndarray
    u: np.ndarray
    objective: float
    status: int
    return_status: str
    iterations: int
    solve_time: float
    lam_x: np.ndarray
    lam_g: np.ndarray
    success: bool = False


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


class OcpSolver:
    """A transcribed, compiled OCP; build it with :func:`transcribe`.

    Attributes
    ----------
    problem : TrackingOcp
    transcription : MultipleShooting
    options : SolverOptions
    nlpsol : casadi.Function
        The compiled solver ``(x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0) -> (x, f, g, lam_x, lam_g)``;
        ``p`` is the reference states (H+1, nx) flattened, the initial state and previous
        input enter as equal bounds on ``s_0``. Use :meth:`solve` rather than calling it.
    interval : casadi.Function
        ``x_next = interval(x, u)``: one interval ``dt`` of the design model (RK4 substeps).
    horizon, nx : int
    """

    def __init__(self, problem, transcription, options, nlpsol, interval, n_g, ix, il, iu):
        self.problem = problem
        self.transcription = transcription
        self.options = options
        self.nlpsol = nlpsol
        self.interval = interval
        self.horizon = transcription.horizon
        self.nx = problem.model.nx
        self._n_g = n_g
        self._ix, self._il, self._iu = ix, il, iu
        n_w = ix.size + il.size + iu.size
        self._u_scale = _input_scale(problem)
        self._lbx = np.full(n_w, -np.inf)
        self._ubx = np.full(n_w, np.inf)
        self._lbx[iu] = problem.u_min / self._u_scale
        self._ubx[iu] = problem.u_max / self._u_scale
        self._lbg = np.zeros(n_g)
        self._ubg = np.zeros(n_g)
        if problem.tip_bound is not None:
            tip_rows = self._tip_rows()
            self._lbg[tip_rows] = -problem.tip_bound
            self._ubg[tip_rows] = problem.tip_bound

    def _tip_rows(self) -> np.ndarray:
        ns, H = self.nx + 1, self.horizon
        # rows: gap_0, then (gap_k, tip_k) for k = 1..H-1, then tip_H
        return np.array([ns + (k - 1) * (ns + 1) + ns for k in range(1, H)] + [H * ns + H - 1], dtype=int)

    # -- packing ------------------------------------------------------------------
    def pack(self, x: np.ndarray, u: np.ndarray, u_prev: float = 0.0) -> np.ndarray:
        """Stage-wise decision vector from states (H+1, nx), inputs (H,) and the previous input."""
        u = np.asarray(u, dtype=float).reshape(-1)
        w = np.empty(self._lbx.size)
        w[self._ix] = np.asarray(x, dtype=float)
        w[self._iu] = u / self._u_scale
        w[self._il] = np.r_[u_prev, u] / self._u_scale
        return w

    def unpack(self, w) -> tuple[np.ndarray, np.ndarray]:
        """States (H+1, nx) and inputs (H,) of a decision vector."""
        w = np.asarray(w, dtype=float).reshape(-1)
        return w[self._ix], w[self._iu] * self._u_scale

    def initial_guess(self, x0) -> tuple[np.ndarray, np.ndarray]:
        """A cold start: the state ``x0`` held over the horizon and zero input."""
        x0 = np.asarray(x0, dtype=float)
        return np.tile(x0, (self.horizon + 1, 1)), np.zeros(self.horizon)

    def simulate(self, x0, u) -> np.ndarray:
        """States (H+1, nx) of the transcription's integrator from ``x0`` under inputs ``u`` (H,)."""
        xs = [np.asarray(x0, dtype=float)]
        for uk in np.asarray(u, dtype=float).reshape(-1):
            xs.append(np.array(self.interval(xs[-1], uk)).reshape(-1))
        return np.array(xs)

    # -- solving ------------------------------------------------------------------
    def solve(self, x0, *, x_ref=None, u_prev: float = 0.0, guess=None, lam_x=None, lam_g=None) -> OcpSolution:
        """Solve the OCP from the state ``x0``.

        Parameters
        ----------
        x0 : array_like, shape (nx,)
            Initial state (the estimate of the design-model state).
        x_ref : array_like, shape (H+1, nx) or (nx,), optional
            Reference states per stage (default: rest at ``x = 0``); see :func:`reference_states`.
        u_prev : float
            Input applied before the horizon [N] (for the input-rate penalty).
        guess : tuple (x (H+1, nx), u (H,)), optional
            Primal warm start (default: :meth:`initial_guess`).
        lam_x, lam_g : ndarray, optional
            Dual warm start.

        Returns
        -------
        OcpSolution
            Never raises for a solver failure: the status says what happened.
        """
        nx, H = self.nx, self.horizon
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (nx,):
            raise ValueError(f"x0 has shape {x0.shape}: expected ({nx},)")
        if x_ref is None:
            x_ref = np.zeros((H + 1, nx))
        x_ref = np.broadcast_to(np.asarray(x_ref, dtype=float), (H + 1, nx))
        if guess is None:
            guess = self.initial_guess(x0)
        w0 = self.pack(*guess, u_prev=u_prev)
        w0[self._ix[0]] = x0
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[self._ix[0]] = ubx[self._ix[0]] = x0
        lbx[self._il[0]] = ubx[self._il[0]] = u_prev / self._u_scale
        args = dict(x0=w0, p=x_ref.reshape(-1), lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
        if lam_x is not None:
            args["lam_x0"] = lam_x
        if lam_g is not None:
            args["lam_g0"] = lam_g
        start = time.perf_counter()
        try:
            out = self.nlpsol(**args)
            failed_call = None
        except RuntimeError as exc:  # a solver that raises (error_on_fail is off; kept as a guard)
            out, failed_call = None, exc
        elapsed = time.perf_counter() - start
        if out is None:
            nan_x = np.full((H + 1, nx), np.nan)
            return OcpSolution(x=nan_x, u=np.full(H, np.nan), objective=np.nan, status=3,
                               return_status=f"exception: {failed_call}", iterations=0, solve_time=elapsed,
                               lam_x=np.zeros_like(w0), lam_g=np.zeros(self._n_g))
        try:
            stats = self.nlpsol.stats()
        except RuntimeError as exc:  # seen with an exact-Hessian SQP whose QP failed
            stats = {"return_status": f"no stats: {exc}", "success": False}
        w = np.array(out["x"]).reshape(-1)
        xs, us = self.unpack(w)
        f = float(out["f"])
        status = _status_code(stats, bool(np.all(np.isfinite(w)) and math.isfinite(f)))
        success = status == 0 or (status == 1 and self.options.rti)
        return OcpSolution(x=xs, u=us, objective=f, status=status, success=success,
                           return_status=str(stats.get("return_status", "")),
                           iterations=int(stats.get("iter_count", 0)), solve_time=elapsed,
                           lam_x=np.array(out["lam_x"]).reshape(-1), lam_g=np.array(out["lam_g"]).reshape(-1))

    def objective(self, x, u, *, x_ref=None, u_prev: float = 0.0) -> float:
        """The OCP's cost of a plan (states (H+1, nx), inputs (H,)), evaluated in NumPy."""
        p = self.problem
        H, dt = self.horizon, self.transcription.dt
        x_ref = np.zeros((H + 1, self.nx)) if x_ref is None else np.broadcast_to(x_ref, (H + 1, self.nx))
        e = np.asarray(x) - x_ref
        u = np.asarray(u, dtype=float)
        Q = p.state_weight
        du = np.diff(np.r_[u_prev, u]) / dt
        J = dt * (np.einsum("ki,ij,kj->", e[:H], Q, e[:H]) + p.weights.input * u @ u
                  + p.weights.input_rate * du @ du)
        if p.terminal is not None:
            J += e[H] @ p.terminal @ e[H]
        return float(J)


def _status_code(stats: dict, finite: bool) -> int:
    if not finite:
        return 3
    text = str(stats.get("return_status", "")).lower()
    if "infeasib" in text:
        return 2
    if stats.get("success", False) or text in ("solve_succeeded", "solved_to_acceptable_level"):
        return 0
    if "maximum" in text and "iter" in text or "max_iter" in text or "iteration limit" in text:
        return 1
    return 3


# -- transcription ------------------------------------------------------------------

def rk4_interval(model: CraneModel, dt: float, substeps: int) -> ca.Function:
    """``x_next = interval(x, u)``: ``substeps`` RK4 steps of ``model`` over ``dt`` [s], no disturbance."""
    x = ca.SX.sym("x", model.nx)
    u = ca.SX.sym("u")
    h = dt / substeps
    xk = x
    for _ in range(substeps):
        k1 = model.rhs(xk, u, 0, 0)
        k2 = model.rhs(xk + 0.5 * h * k1, u, 0, 0)
        k3 = model.rhs(xk + 0.5 * h * k2, u, 0, 0)
        k4 = model.rhs(xk + h * k3, u, 0, 0)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("interval", [x, u], [xk], ["x", "u"], ["x_next"])


def exp_rk4_interval(model: CraneModel, dt: float, substeps: int = 1) -> ca.Function:
    """``x_next = interval(x, u)`` by Lawson's exponential RK4 over ``dt`` [s].

    With ``x' = A x + B u + n(x)`` (``A, B`` the linearization at rest, ``n`` the rest, i.e. the
    drag), each substep ``h`` applies the exact affine flow ``phi_t(x) = e^{A t} x + G_t u``
    and integrates ``e^{A (h - s)} n(x(s))`` with RK4's weights.
    """
    from scipy.linalg import expm

    lin = model.linearize()
    A, B = lin.A, lin.B
    nx = model.nx
    h = dt / substeps

    def flow(t):  # e^{At} and G_t = int_0^t e^{As} ds B, from one block exponential
        blk = np.zeros((nx + 1, nx + 1))
        blk[:nx, :nx], blk[:nx, nx:] = A, B
        E = expm(blk * t)
        return ca.DM(E[:nx, :nx]), ca.DM(E[:nx, nx:])

    E1, G1 = flow(h / 2)
    E2, G2 = flow(h)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u")

    def n(xx):
        return model.rhs(xx, 0, 0, 0) - ca.mtimes(ca.DM(A), xx)

    xk = x
    for _ in range(substeps):
        half = ca.mtimes(E1, xk) + G1 * u
        full = ca.mtimes(E2, xk) + G2 * u
        k1 = n(xk)
        k2 = n(half + h / 2 * ca.mtimes(E1, k1))
        k3 = n(half + h / 2 * k2)
        k4 = n(full + h * ca.mtimes(E1, k3))
        xk = full + h / 6 * (ca.mtimes(E2, k1) + 2 * ca.mtimes(E1, k2 + k3) + k4)
    return ca.Function("interval", [x, u], [xk], ["x", "u"], ["x_next"])


def transcribe(problem: TrackingOcp, transcription: MultipleShooting | None = None,
               options: SolverOptions | None = None, *, verbose: bool = False) -> OcpSolver:
    """Transcribe ``problem`` by multiple shooting and compile its solver once.

    The input-rate penalty couples neighbouring stages; to keep every stage's cost local (as
    structure-exploiting QP solvers need) the state is lifted with the previous input,
    ``s_k = [x_k, u_{k-1}]``, ``s_{k+1} = [F(x_k, u_k), u_k]``.

    Parameters
    ----------
    problem : TrackingOcp
    transcription : MultipleShooting, optional
    options : SolverOptions, optional
    verbose : bool
        Let the solver print its iterations.

    Returns
    -------
    OcpSolver
    """
    transcription = transcription or MultipleShooting()
    options = options or SolverOptions()
    if not isinstance(problem, TrackingOcp):
        raise ValueError(f"problem must be a TrackingOcp, got {type(problem).__name__}")
    model = problem.model
    nx, H, dt = model.nx, transcription.horizon, float(transcription.dt)
    ns = nx + 1  # lifted state [x, u_prev]
    interval = transcription.interval(model)

    n_w = H * (ns + 1) + ns
    w = ca.MX.sym("w", n_w)
    SU = ca.reshape(w[: H * (ns + 1)], ns + 1, H)
    S = ca.horzcat(SU[:ns, :], w[H * (ns + 1):])  # (ns, H+1)
    # the input is a decision variable in units of u_scale: a well-scaled QP (|u| <= 1, not 200)
    u_scale = _input_scale(problem)
    X, Ulast = S[:nx, :], u_scale * S[nx, :]
    U = u_scale * SU[ns, :]                        # (1, H) [N]
    p = ca.MX.sym("x_ref", nx * (H + 1))
    Xref = ca.reshape(p, nx, H + 1)

    X_next = interval.map(H)(X[:, :H], U)
    if options.hessian == "gauss-newton":
        X_next = ca.no_hess(X_next)
    # (ns, H): F - s_{k+1} (HPIPM's sign), the input part in scaled units (an identity block)
    gaps = ca.vertcat(X_next - X[:, 1:], SU[ns, :] - S[nx, 1:])
    if options.method == "fatrop":
        gaps = -gaps  # FATROP wants x_{k+1} - F
    tips = ca.mtimes(ca.DM(model.linearize().C[2]).T, X)      # w(L) = c' x, (1, H+1)
    if problem.tip_bound is not None:
        rows = [gaps[:, 0]]
        for k in range(1, H):
            rows += [gaps[:, k], tips[:, k]]
        rows.append(tips[:, H])
        g = ca.vertcat(*rows)
        ng = [0] + [1] * H
    else:
        g = ca.reshape(gaps, -1, 1)
        ng = [0] * (H + 1)

    Q = ca.DM(problem.state_weight)
    E = X - Xref
    wts = problem.weights
    dU = (U - Ulast[:, :H]) / dt
    J = dt * (ca.sum2(ca.sum1(E[:, :H] * ca.mtimes(Q, E[:, :H]))) + wts.input * ca.sumsqr(U)
              + wts.input_rate * ca.sumsqr(dU))
    if problem.terminal is not None:
        J = J + ca.bilin(ca.DM(problem.terminal), E[:, H], E[:, H])

    nlp = {"x": w, "p": p, "f": J, "g": g}
    opts = _nlpsol_options(options, H, ns, ng, verbose)
    # The cost is quadratic: its Hessian is the Gauss-Newton Hessian, a constant.
    H_J = ca.sparsify(ca.evalf(ca.substitute(ca.hessian(J, w)[0], ca.vertcat(w, p),
                                             ca.DM.zeros(n_w + p.numel()))))
    if options.hessian == "gauss-newton" and options.method == "sqp":
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
        opts["hess_lag"] = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [lam_f * H_J],
                                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    name = f"ocp_{options.label.replace('-', '_')}"
    if options.rti:
        solver = _RealTimeIteration(nlp, H_J, options, H, ns, ng)
    else:
        solver = ca.nlpsol(name, _plugin(options), nlp, opts)

    idx = np.arange(n_w)
    stages = np.vstack([idx[: H * (ns + 1)].reshape(H, ns + 1)[:, :ns], idx[H * (ns + 1):][None, :]])
    iu = idx[: H * (ns + 1)].reshape(H, ns + 1)[:, ns]
    return OcpSolver(problem, transcription, options, solver, interval, int(g.numel()),
                     stages[:, :nx], stages[:, nx], iu)


class _RealTimeIteration:
    """One Gauss-Newton SQP iteration as a single structured QP, called like an ``nlpsol``.

    CasADi's ``sqpmethod`` with ``max_iter = 1`` evaluates the constraint Jacobian twice per
    call (before the step and again to test convergence after it); a real-time iteration needs
    only the first. The QP in the step ``d``::

        min 1/2 d' H d + grad J' d   s.t.  lbg - g <= A d <= ubg - g,  lbx - w <= d <= ubx - w

    is solved once and the full step taken (no line search, as in RTI). The cost being
    quadratic, ``J(w + d) = J + grad J' d + 1/2 d' H d`` exactly.
    """

    def __init__(self, nlp: dict, H_J: ca.DM, options: SolverOptions, H: int, ns: int, ng: list[int]):
        w, p, J, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
        fopts = _jit_options() if options.jit else {}
        A = ca.jacobian(g, w)
        self._data = ca.Function("rti_data", [w, p], [g, A, ca.gradient(J, w), J], fopts)
        qp_opts = _qp_options(options, H, ns, ng)
        self._qp = ca.conic("rti_qp", options.qpsol, {"h": H_J.sparsity(), "a": A.sparsity()}, qp_opts)
        self._H = H_J
        self._qpsol = options.qpsol
        self._stats: dict = {}

    def __call__(self, *, x0, p, lbx, ubx, lbg, ubg, lam_x0=None, lam_g0=None):
        w0 = ca.DM(x0)
        g, A, grad, J = self._data(w0, p)
        sol = self._qp(h=self._H, g=grad, a=A, lba=ca.DM(lbg) - g, uba=ca.DM(ubg) - g,
                       lbx=ca.DM(lbx) - w0, ubx=ca.DM(ubx) - w0)
        qp = self._qp.stats()
        d = sol["x"]
        f = J + ca.dot(grad, d) + 0.5 * ca.bilin(self._H, d, d)
        text = str(qp.get("return_status", ""))
        # HPIPM stopping at its iteration limit (code 1) still gives a usable step; sqpmethod
        # takes it too. The one SQP iteration done is reported as sqpmethod reports it.
        usable = qp.get("success", False) or (self._qpsol == "hpipm" and text.strip() in ("1", "MAX_ITER"))
        if usable and np.all(np.isfinite(np.array(d))):
            text = "Maximum_Iterations_Exceeded"
        elif "infeas" not in text.lower():
            text = f"QP failed: {text}"
        self._stats = {"return_status": text, "success": False, "iter_count": 1}
        return {"x": w0 + d, "f": f, "lam_x": sol["lam_x"], "lam_g": sol["lam_a"]}

    def stats(self) -> dict:
        """``return_status``, ``success`` and ``iter_count`` of the last call, like ``nlpsol``."""
        return dict(self._stats)


def _input_scale(problem: TrackingOcp) -> float:
    return max(abs(problem.u_min), abs(problem.u_max))


def _plugin(options: SolverOptions) -> str:
    return {"sqp": "sqpmethod", "ipopt": "ipopt", "fatrop": "fatrop"}[options.method]


def _qp_options(options: SolverOptions, H: int, nx: int, ng: list[int]) -> dict:
    """Options of the QP solver, with the OCP block structure for HPIPM."""
    qp_opts: dict = {"error_on_fail": False}
    if options.qpsol == "hpipm":
        qp_opts.update({"N": H, "nx": [nx] * (H + 1), "nu": [1] * H + [0], "ng": ng,
                        "hpipm": dict(_HPIPM_RTI_OPTIONS) if options.rti else {}})
    elif options.qpsol == "qrqp":
        qp_opts.update({"print_iter": False, "print_header": False, "print_info": False, "max_iter": 1000})
    elif options.qpsol == "osqp":
        qp_opts.update({"osqp": {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 20000,
                                 "polish": True}, "warm_start_primal": True})
    elif options.qpsol == "daqp":
        qp_opts.update({"daqp": {"eps_prox": 1e-2, "iter_limit": 10000}})
    return qp_opts


def _nlpsol_options(options: SolverOptions, H: int, nx: int, ng: list[int], verbose: bool) -> dict:
    opts: dict = {"print_time": False, "error_on_fail": False, "calc_lam_p": False}
    if options.jit:
        opts.update(_jit_options())
    if options.method == "ipopt":
        opts["ipopt"] = {"print_level": 5 if verbose else 0, "sb": "yes", "tol": options.tol,
                         "max_iter": options.max_iter, "acceptable_iter": 0,
                         "mu_strategy": "adaptive"}  # "gauss-newton": no_hess drops the dynamics' curvature
    elif options.method == "fatrop":
        opts.update({"structure_detection": "manual", "N": H, "nx": [nx] * (H + 1), "nu": [1] * H + [0],
                     "ng": ng, "expand": True})
        opts["fatrop"] = {"print_level": 5 if verbose else 0, "tol": options.tol, "max_iter": options.max_iter,
                          "mu_init": 1e-1}
    else:
        qp_opts = _qp_options(options, H, nx, ng)
        opts.update({
            "qpsol": options.qpsol, "qpsol_options": qp_opts,
            "max_iter": 1 if options.rti else options.max_iter,
            "tol_pr": options.tol, "tol_du": options.tol if options.tol_du is None else options.tol_du,
            "print_header": verbose, "print_iteration": verbose, "print_status": verbose,
            "expand": False,
        })
    if options.method == "ipopt":
        opts["expand"] = False
    return opts

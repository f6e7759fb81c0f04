"""Solver options, the compiled OCP solver and one solve's solution (the solving of a transcribed OCP).

Just-in-time compiled code is cached on disk by the one verified compile cache
(:func:`ocp_crane.codegen.jit_options`), keyed by a hash of the generated C source, which
describes the model, cost, horizon and solver options entirely: repeated runs and CI on the
same machine do not recompile.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..blas import limited  # one BLAS thread in every solve: bits and speed
from ..codegen import jit_options as _jit_options  # the one verified compile cache
from .problem import _input_scale

__all__ = ["SolverOptions", "OcpSolver", "OcpSolution", "Preparation", "STATUS_CODES", "SOLVERS",
           "QP_SOLVERS", "DENSE_QP_SOLVERS"]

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
QP_SOLVERS = ("hpipm", "qrqp", "osqp", "daqp", "qpoases")
#: QP solvers of a fully condensed real-time iteration (a dense QP in the inputs).
DENSE_QP_SOLVERS = ("daqp", "qpoases", "osqp")
_CONDENSING = ("none", "full")
_HESSIANS = ("gauss-newton", "exact")
# HPIPM's "speed" mode is up to 10x faster on the first, saturated samples but less accurate:
# enough for one real-time iteration, not for a converged SQP (it stalls above tol).
_HPIPM_RTI_OPTIONS = {"mode": "speed"}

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
        Real-time iteration: one SQP iteration per sample (``method="sqp"`` only), split into
        a preparation (:meth:`OcpSolver.prepare`) and a feedback phase
        (:meth:`OcpSolver.feedback`).
    condensing : {"none", "full"}
        ``method="sqp"``: ``"none"`` gives the QP solver the structured QP (HPIPM sees the OCP
        blocks); ``"full"`` eliminates the states by the linearized dynamics and leaves a dense
        QP in the ``H`` inputs (``qpsol`` one of :data:`DENSE_QP_SOLVERS`), built in a real-time
        iteration's preparation. A converged solve then iterates full Gauss-Newton steps
        itself (no line search) until the gaps are below ``tol`` and the step's gradient
        ``|Hc du|`` below ``tol_du``: a saturated input costs a dense active-set QP, not an
        interior-point one.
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
    condensing: str = "none"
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
        if self.condensing not in _CONDENSING:
            raise ValueError(f"SolverOptions.condensing = {self.condensing!r} is not allowed: "
                             f"must be one of {_CONDENSING}")
        if self.condensing == "full" and not (self.method == "sqp" and self.qpsol in DENSE_QP_SOLVERS):
            raise ValueError(f"SolverOptions.condensing = 'full' is not allowed with method = {self.method!r}, "
                             f"qpsol = {self.qpsol!r}: it needs method = 'sqp' and a dense QP solver, one of "
                             f"{DENSE_QP_SOLVERS}")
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
        return f"sqp-gn-{self.qpsol}" + ("-rti" if self.rti else "") + ("-condensed" if self.condensing == "full" else "")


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
        Wall-clock time of the solver [s]: ``prepare_time + feedback_time``.
    lam_x, lam_g : ndarray
        Multipliers (for a warm start).
    success : bool
        The plan can be applied: solved (status 0), or a real-time iteration that finished
        (status 1 with ``rti``), with finite values.
    prepare_time : float
        Wall-clock time of the preparation this solution used [s] (:meth:`OcpSolver.prepare`;
        a real-time iteration's linearization, else only the packing of the guess).
    feedback_time : float
        Wall-clock time of the feedback phase [s] (:meth:`OcpSolver.feedback`): from the new
        state to the plan.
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
    prepare_time: float = 0.0
    feedback_time: float = 0.0


class Preparation:
    """A prepared linearization point of one :class:`OcpSolver` (from :meth:`OcpSolver.prepare`).

    Attributes
    ----------
    solver : OcpSolver
        The solver that made it (and alone may use it).
    w0 : ndarray
        The packed guess.
    prepare_time : float
        Wall-clock time of the preparation [s].
    """

    __slots__ = ("solver", "w0", "lin", "prepare_time")

    def __init__(self, solver, w0, lin, prepare_time):
        self.solver, self.w0, self.lin, self.prepare_time = solver, w0, lin, prepare_time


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
        # rti.py's iteration (a real-time iteration, or the condensed SQP) takes the state and
        # previous input as they are and holds its own bounds
        self._own_iteration = options.rti or options.condensing == "full"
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
        H, nx = self.horizon, self.nx
        w = np.empty(self._lbx.size)
        stages = w[:H * (nx + 2)].reshape(H, nx + 2)  # [x_k, u_{k-1}, u_k] (views: no index arrays)
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float).reshape(-1) / self._u_scale
        stages[:, :nx] = x[:H]
        stages[0, nx] = u_prev / self._u_scale
        stages[1:, nx] = u[:-1]
        stages[:, nx + 1] = u
        w[H * (nx + 2):-1] = x[H]
        w[-1] = u[-1]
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
    @limited
    def prepare(self, guess, *, u_prev: float = 0.0) -> "Preparation":
        """The preparation phase: everything that does not need the next state.

        For a real-time iteration (``options.rti``) this linearizes the OCP at ``guess``, whose
        first state is the *predicted* next state, and (``condensing="full"``) builds the
        dense QP; :meth:`feedback` then only embeds the measured state and solves the QP.
        Other solvers keep the packed guess (their whole solve is the feedback).

        Parameters
        ----------
        guess : tuple (x (H+1, nx), u (H,))
            The linearization point / primal warm start; ``x[0]`` the predicted state.
        u_prev : float
            Input applied before the horizon [N].

        Returns
        -------
        Preparation
            To pass to :meth:`feedback` (once or more, for this solver only).
        """
        start = time.perf_counter()
        w0 = self.pack(*guess, u_prev=u_prev)
        lin = self.nlpsol.prepare(w0) if self.options.rti else None
        return Preparation(self, w0, lin, time.perf_counter() - start)

    @limited
    def feedback(self, prepared: "Preparation", x0, *, x_ref=None, u_prev: float = 0.0, lam_x=None,
                 lam_g=None) -> OcpSolution:
        """The feedback phase: the OCP from the state ``x0``, at a point made by :meth:`prepare`.

        Parameters are those of :meth:`solve`; the guess is the prepared one. A real-time
        iteration linearized at a predicted state ``x_p`` takes the QP step with
        ``d_0 = x0 - x_p``: its Jacobians are those at ``x_p``, so the result differs from
        :meth:`solve` at ``x0`` by ``O(|x0 - x_p| (|x0 - x_p| + |d|))`` (``d`` the step), and
        equals it when the prediction is exact.

        Returns
        -------
        OcpSolution
            Never raises for a solver failure: the status says what happened.
        """
        if not isinstance(prepared, Preparation) or prepared.solver is not self:
            raise ValueError("prepared must be a Preparation made by this solver's prepare()")
        start = time.perf_counter()
        nx, H = self.nx, self.horizon
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (nx,):
            raise ValueError(f"x0 has shape {x0.shape}: expected ({nx},)")
        if x_ref is None:
            x_ref = 0.0
        ul = u_prev / self._u_scale
        try:
            if prepared.lin is not None:  # a real-time iteration: the QP prepared
                out = self.nlpsol.feedback(prepared.lin, x0=x0, u_prev=ul, x_ref=x_ref)
            else:
                w0 = prepared.w0.copy()
                w0[self._ix[0]] = x0
                if self._own_iteration:  # the condensed Gauss-Newton SQP
                    out = self.nlpsol.solve(w0, x0=x0, u_prev=ul, x_ref=x_ref)
                else:
                    p = np.broadcast_to(np.asarray(x_ref, dtype=float), (H + 1, nx)).reshape(-1)
                    lbx, ubx = self._lbx.copy(), self._ubx.copy()
                    lbx[self._ix[0]] = ubx[self._ix[0]] = x0
                    lbx[self._il[0]] = ubx[self._il[0]] = ul
                    args = dict(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
                    if lam_x is not None:
                        args["lam_x0"] = lam_x
                    if lam_g is not None:
                        args["lam_g0"] = lam_g
                    out = self.nlpsol(**args)
            failed_call = None
        except RuntimeError as exc:  # a solver that raises (error_on_fail is off; kept as a guard)
            out, failed_call = None, exc
        if out is None:
            elapsed = time.perf_counter() - start
            nan_x = np.full((H + 1, nx), np.nan)
            return OcpSolution(x=nan_x, u=np.full(H, np.nan), objective=np.nan, status=3,
                               return_status=f"exception: {failed_call}", iterations=0,
                               solve_time=prepared.prepare_time + elapsed, lam_x=np.zeros_like(prepared.w0),
                               lam_g=np.zeros(self._n_g), prepare_time=prepared.prepare_time,
                               feedback_time=elapsed)
        try:
            stats = self.nlpsol.stats()
        except RuntimeError as exc:  # seen with an exact-Hessian SQP whose QP failed
            stats = {"return_status": f"no stats: {exc}", "success": False}
        f = float(out["f"])
        if "xs" in out:  # the condensed iteration's plan and multipliers, in arrays of their own
            xs, us, finite = out["xs"], out["us"], out["finite"]
            lam_xs, lam_gs = out["lam_x"], out["lam_g"]
        else:
            w = np.array(out["x"]).reshape(-1)
            xs, us = self.unpack(w)
            finite = bool(np.all(np.isfinite(w)) and math.isfinite(f))
            lam_xs, lam_gs = np.array(out["lam_x"]).reshape(-1), np.array(out["lam_g"]).reshape(-1)
        status = _status_code(stats, finite)
        success = status == 0 or (status == 1 and self.options.rti)
        elapsed = time.perf_counter() - start
        return OcpSolution(x=xs, u=us, objective=f, status=status, success=success,
                           return_status=str(stats.get("return_status", "")),
                           iterations=int(stats.get("iter_count", 0)),
                           solve_time=prepared.prepare_time + elapsed, lam_x=lam_xs, lam_g=lam_gs,
                           prepare_time=prepared.prepare_time, feedback_time=elapsed)

    @limited
    def solve(self, x0, *, x_ref=None, u_prev: float = 0.0, guess=None, lam_x=None, lam_g=None) -> OcpSolution:
        """Solve the OCP from the state ``x0``: :meth:`prepare` at the guess with ``x0`` first, then :meth:`feedback`.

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
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (self.nx,):
            raise ValueError(f"x0 has shape {x0.shape}: expected ({self.nx},)")
        if guess is None:
            guess = self.initial_guess(x0)
        xs = np.array(guess[0], dtype=float)
        xs[0] = x0  # linearized at the state itself: one undivided real-time iteration
        prepared = self.prepare((xs, guess[1]), u_prev=u_prev)
        return self.feedback(prepared, x0, x_ref=x_ref, u_prev=u_prev, lam_x=lam_x, lam_g=lam_g)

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
    elif options.qpsol == "qpoases":
        qp_opts.update({"printLevel": "none"})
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

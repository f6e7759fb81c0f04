"""The hindsight tracking problem: the best input of one whole run, known in advance (a second *problem*).

Beside the NMPC's :class:`~ocp_crane.ocp.problem.TrackingOcp` (a horizon, a design model,
disturbance unknown), :class:`HindsightOcp` fixes everything of one run but the input: the
plant's own period map (:attr:`ocp_crane.Plant.step_function`, the disturbance evaluated
continuously), its run-time parameters, the forcing of every period, the reference, the
initial state and the input bounds::

    min_{u_0..u_{K-1}}  1/|T| sum_{k in T} (x_k - x_d,k)^2        (T: the samples t_k >= t_track)
    s.t. x_{k+1} = Phi(x_k, u_k, t_k, forcing_k),  x_0 given,  u_min <= u_k <= u_max,
         u_k = 0 for k < d

The tracking window ``T`` is the whole run (``k = 0..K``, :func:`studies.metrics.mse`) by
default; a regulation problem tracks from ``t_track`` on (e.g. 10 s after the move,
:func:`studies.metrics.regulation_mse`), the inputs before it free but for their bounds.

``u_k`` is the input the plant *receives* over period ``k``. With ``d`` samples of computation
delay (:class:`controllers.realtime.InputDelay`: the input computed at ``t_k`` acts from
``t_{k+d}``, 0 N before the first one arrives) the plant receives 0 N over the first ``d``
periods whatever the controller does, and any sequence afterwards: optimising over the
received sequence with its first ``d`` values fixed at 0 N is the hindsight problem of the
delayed loop (the command sequence is the received one shifted by ``d``).

An actuator between the delay and the plant (:class:`controllers.realtime.RateLimit`, then
:class:`controllers.realtime.FirstOrderLag`, the loop's order) is a block of linear
constraints on the received sequence (:func:`actuator_commands`, :func:`actuator_inputs`).
The actuator's command ``r_k`` (what reaches it over period ``k``, after the delay: 0 N for
``k < d``) is bounded, ``u_min <= r_k <= u_max`` (the loop clips it there), and with a rate
limit ``rho`` its steps are, ``|r_k - r_{k-1}| <= rho dt`` (``r_{-1} = 0``). With a lag of
time constant ``tau`` the received force is ``f_0 = 0``, ``f_{k+1} = a f_k + (1 - a) r_k``,
``a = exp(-dt / tau)``: the command is the bidiagonal (sparse) linear map
``r_k = (f_{k+1} - a f_k) / (1 - a)`` of the received inputs, so the problem stays over
``f`` (the period map's input) with the command's bounds and rate limit as linear
inequalities; ``f_0 .. f_d`` are 0 N. Without a lag ``r = f``. A solution is projected onto
the limits (the loop's arithmetic), so replayed through the loop with its actuator the
limiter does not act and the plant receives the solution's inputs (to rounding).

Its transcription (:func:`transcribe_hindsight`) is the multiple shooting of the tracking OCP
over the whole run (the states of every period are decision variables, the period map one
shooting interval), solved by IPOPT: first with the Hessian of the cost only (Gauss-Newton,
the :class:`~ocp_crane.ocp.solver.SolverOptions` ``hessian = "gauss-newton"`` of the NMPC),
and if that stalls (target switching, where the drag matters) with the exact Hessian. The
period map needs the ETDRK4 step's matrices, which the plant gives
(:meth:`ocp_crane.Plant.etd_coefficients`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from ..model import RUNTIME_PARAMETERS, CraneModel
from ..plant import Plant

__all__ = ["HindsightOcp", "HindsightSolution", "transcribe_hindsight", "solve_whole_run", "actuator_commands",
           "actuator_inputs", "GN_ITERATIONS"]

#: Iterations of the Gauss-Newton attempt before the exact Hessian takes over.
GN_ITERATIONS = 60


@dataclass(frozen=True, kw_only=True, eq=False)
class HindsightOcp:
    """One run of a plant with everything but the input fixed (the *what*, see the module docstring).

    Parameters
    ----------
    plant : Plant
        The compiled plant of the run (its model's structure, period ``dt``, integrator and substeps).
    params : ndarray, shape (n_p,)
        The run's run-time parameters (:meth:`Plant.param_vector`).
    forcing : ndarray, shape (K, n_forcing)
        The forcing coefficients of every period.
    reference : ndarray, shape (K+1,)
        The reference position ``x_d`` at the samples [m].
    x0 : ndarray, shape (nx,)
        The initial state.
    u_min, u_max : float
        Input bounds [N], ``u_min < u_max``.
    input_delay : int
        ``d``, samples of computation delay in ``[0, K)``: the received inputs of the first ``d``
        periods are 0 N (module docstring).
    lag : float or None
        The actuator's first-order lag, time constant [s], finite and > 0; None: none.
    rate_limit : float or None
        The actuator's largest command rate [N/s], finite and > 0; None: none.
    tracking_start : float
        ``t_track`` [s], in ``[0, K dt]``: the cost is the mean squared error over the samples
        ``t_k = k dt >= t_track`` (the metrics' window test, to 1e-9 s); 0: the whole run.

    Raises
    ------
    ValueError
        Naming the field and what is allowed.
    """

    plant: Plant
    params: np.ndarray
    forcing: np.ndarray
    reference: np.ndarray
    x0: np.ndarray
    u_min: float = -200.0
    u_max: float = 200.0
    input_delay: int = 0
    lag: float | None = None
    rate_limit: float | None = None
    tracking_start: float = 0.0

    def __post_init__(self):
        if not isinstance(self.plant, Plant):
            raise ValueError(f"HindsightOcp.plant must be a Plant, got {type(self.plant).__name__}")
        ref = np.asarray(self.reference, dtype=float).reshape(-1)
        K = ref.size - 1
        if K < 1 or not np.all(np.isfinite(ref)):
            raise ValueError(f"HindsightOcp.reference has {ref.size} samples: needs K + 1 >= 2 finite values")
        F = np.asarray(self.forcing, dtype=float)
        if F.shape != (K, self.plant.n_forcing):
            raise ValueError(f"HindsightOcp.forcing has shape {F.shape}: expected ({K}, {self.plant.n_forcing})")
        nx = self.plant.model.nx
        x0 = np.asarray(self.x0, dtype=float)
        if x0.shape != (nx,):
            raise ValueError(f"HindsightOcp.x0 has shape {x0.shape}: expected ({nx},)")
        if not (math.isfinite(self.u_min) and math.isfinite(self.u_max) and self.u_min < self.u_max):
            raise ValueError(f"HindsightOcp.u_min, u_max = {self.u_min!r}, {self.u_max!r} are not allowed: "
                             "need finite u_min < u_max")
        d = self.input_delay
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 0 <= d < K:
            raise ValueError(f"HindsightOcp.input_delay = {d!r} is not allowed: must be an integer in [0, {K - 1}] "
                             "[samples]")
        object.__setattr__(self, "input_delay", int(d))
        for name, unit in (("lag", "s"), ("rate_limit", "N/s")):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                                  or v <= 0):
                raise ValueError(f"HindsightOcp.{name} = {v!r} is not allowed: must be None or finite and > 0 [{unit}]")
            if v is not None:
                object.__setattr__(self, name, float(v))
        ts = self.tracking_start
        if isinstance(ts, bool) or not isinstance(ts, (int, float)) or not 0 <= ts <= K * self.plant.dt + 1e-9:
            raise ValueError(f"HindsightOcp.tracking_start = {ts!r} is not allowed: must be in "
                             f"[0, {K * self.plant.dt:g}] s")
        object.__setattr__(self, "tracking_start", float(ts))
        object.__setattr__(self, "reference", ref)
        object.__setattr__(self, "forcing", F)
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "params", np.asarray(self.params, dtype=float))

    @property
    def periods(self) -> int:
        """``K``, the number of periods (inputs)."""
        return self.reference.size - 1

    @property
    def zero_periods(self) -> int:
        """The first periods whose received input is 0 N: ``d``, and ``f_0`` behind a lag."""
        return self.input_delay + (self.lag is not None)

    @property
    def tracking_rows(self) -> np.ndarray:
        """The samples ``k`` (in ``0..K``) of the tracking window, ``k dt >= t_track`` (to 1e-9 s)."""
        t = np.arange(self.periods + 1) * self.plant.dt
        return np.flatnonzero(t >= self.tracking_start - 1e-9)


@dataclass(frozen=True)
class HindsightSolution:
    """The solve of a :class:`HindsightOcp`.

    Attributes
    ----------
    inputs : ndarray, shape (K,)
        The optimal input the plant receives per period [N], clipped to the bounds (read-only);
        behind an actuator, :func:`actuator_inputs` of :attr:`commands`.
    commands : ndarray, shape (K,)
        The actuator's command per period [N] (module docstring; the received inputs without an
        actuator), within its bounds and rate limit (read-only). A controller computes it
        ``input_delay`` samples earlier.
    objective : float
        IPOPT's objective [m²] at the optimum.
    status : str
        IPOPT's return status and the Hessian that reached it (``"... (gauss-newton)"``).
    iterations : int
        Iterations of both attempts.
    solve_time : float
        Wall-clock time of the solves [s].
    """

    inputs: np.ndarray = field(repr=False)
    commands: np.ndarray = field(repr=False)
    objective: float
    status: str
    iterations: int
    solve_time: float


def transcribe_hindsight(problem: HindsightOcp, *, tol: float = 1e-10, max_iter: int = 300) -> HindsightSolution:
    """Transcribe ``problem`` by multiple shooting over the whole run and solve it with IPOPT.

    The MSE floor: the ``lambda = 0``, no-sway-bound point of the trade-off frontier
    (:func:`~ocp_crane.ocp.frontier.transcribe_frontier`), solved by the same transcription.

    Parameters
    ----------
    problem : HindsightOcp
    tol, max_iter
        IPOPT's tolerance and iteration limit.

    Returns
    -------
    HindsightSolution

    Raises
    ------
    RuntimeError
        When IPOPT does not converge (the status is in the message).
    """
    if not isinstance(problem, HindsightOcp):
        raise ValueError(f"problem must be a HindsightOcp, got {type(problem).__name__}")
    return solve_whole_run(problem, tol=tol, max_iter=max_iter)


def solve_whole_run(problem: HindsightOcp, *, activity_weight: float = 0.0, sway_rows=None,
                    sway_bound: float | None = None, u_start=None, tol: float = 1e-10,
                    max_iter: int = 300) -> HindsightSolution:
    """The one transcription of the whole-run problems (the floor and every frontier point).

    ``min MSE + activity_weight * sum_k (u_k - u_{k-1})^2 / dt`` (the MSE over the problem's
    :attr:`~HindsightOcp.tracking_rows`) subject to the period map, the input bounds, the
    actuator's limits (module docstring) and, with ``sway_bound``,
    ``mean_{k in sway_rows} w_tip,k^2 <= sway_bound^2``.

    Parameters
    ----------
    problem : HindsightOcp
    activity_weight : float
        ``lambda`` [m² s / N²], >= 0.
    sway_rows : ndarray of int, optional
        The samples ``k`` (in ``0..K``) of the sway window.
    sway_bound : float, optional
        Bound on the RMS tip deflection over ``sway_rows`` [m], > 0; None: no bound.
    u_start : ndarray, shape (K,), optional
        The start's input [N] (its states are the plant's response to it); default ``u = 0``.
        Its first ``problem.zero_periods`` values are replaced by 0 N, and behind an actuator
        its commands are projected onto the limits (a start the actuator can deliver).
    tol, max_iter
        IPOPT's tolerance and iteration limit.
    """
    plant, p, forcing, x0 = problem.plant, problem.params, problem.forcing, problem.x0
    K, dt, nx = problem.periods, plant.dt, plant.model.nx
    params = replace(plant.model.params, **dict(zip(RUNTIME_PARAMETERS, p.tolist())))  # the run's plant
    # the plant's period map in the CasADi VM (differentiable); the compiled plant is the same code
    sym = Plant(CraneModel(params), dt=dt, compiled=False, substeps=plant.substeps)
    etd = sym.etd_coefficients(p)  # the map's constant matrices for these parameters
    C0 = plant.model.output_matrix[0]
    C2 = plant.model.output_matrix[2]

    X = ca.MX.sym("X", nx, K)                     # x_1..x_K
    U = ca.MX.sym("U", 1, K)
    Xall = ca.horzcat(ca.DM(x0), X)
    step = sym.step_function.expand().map(K, "serial")  # SX per period: its Jacobian is built once
    Xn = step(Xall[:, :K], U, ca.DM(np.arange(K) * dt).T, ca.DM(forcing.T), ca.repmat(ca.DM(p), 1, K),
              ca.repmat(ca.DM(etd), 1, K))
    g = ca.reshape(Xn - X, -1, 1)
    e = ca.mtimes(ca.DM(C0).T, Xall) - ca.DM(problem.reference).T
    track = problem.tracking_rows
    J = ca.sumsqr(e if track.size == K + 1 else e[:, track.tolist()]) / track.size
    w = ca.vertcat(ca.reshape(X, -1, 1), U.T)
    # Hessian of the cost (constant): 2/|T| c0 c0' on the tracked state blocks; on the inputs the
    # activity's 2 lambda/dt D'D (D the first difference)
    tracked = set(track.tolist())
    Hx = [2.0 / track.size * np.outer(C0, C0) * (k in tracked) for k in range(1, K + 1)]
    Hu = np.zeros((K, K))
    if activity_weight > 0 and K > 1:
        J = J + activity_weight * ca.sumsqr(U[:, 1:] - U[:, :-1]) / dt
        D = np.diff(np.eye(K), axis=0)
        Hu = 2.0 * activity_weight / dt * (D.T @ D)
    act, act_lb, act_ub = _actuator_block(problem)  # linear rows in the received inputs
    lf, lg = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel() + (sway_bound is not None) + act.size1())
    H = lf * ca.MX(ca.sparsify(ca.triu(ca.diagcat(*[ca.DM(b) for b in Hx], ca.DM(Hu)))))
    ng = g.numel()
    if sway_bound is not None:
        rows = np.asarray(sway_rows, dtype=int)
        if rows.size == 0 or rows.min() < 0 or rows.max() > K:
            raise ValueError(f"sway_rows must be a non-empty subset of 0..{K}")
        tips = ca.mtimes(ca.DM(C2).T, Xall)
        scale = 1.0 / (rows.size * sway_bound ** 2)  # the constraint in units of the bound: <= 1
        g = ca.vertcat(g, scale * ca.sumsqr(tips[:, rows.tolist()]))
        # its Hessian (constant, on the window's state blocks), weighted by its multiplier
        Hs = [np.zeros((nx, nx)) for _ in range(K)]
        for k in rows[rows >= 1]:
            Hs[k - 1] = 2.0 * scale * np.outer(C2, C2)
        H = H + lg[ng] * ca.MX(ca.sparsify(ca.triu(ca.diagcat(*[ca.DM(b) for b in Hs], ca.DM.zeros(K, K)))))
    n_nonlinear = g.numel()
    g = ca.vertcat(g, ca.mtimes(act, U.T))  # the actuator's rows: linear, no Hessian
    hess = ca.Function("nlp_hess_l", [w, ca.MX.sym("p", 0), lf, lg], [H],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    # the start: the plant's response to u_start (a trajectory satisfying the dynamics)
    u0 = np.zeros(K) if u_start is None else np.clip(np.asarray(u_start, dtype=float).reshape(K),
                                                       problem.u_min, problem.u_max)
    d = problem.zero_periods
    u0[:d] = 0.0  # the delay's queue: nothing computed has arrived yet (nor has the lag moved)
    u0 = _feasible(problem, u0)
    xs = [x0]
    for k in range(K):
        xs.append(plant.step(xs[-1], float(u0[k]), k * dt, forcing[k], p))
    w0 = np.r_[np.array(xs[1:]).reshape(-1), u0]
    lbx = np.r_[np.full(nx * K, -np.inf), np.full(K, problem.u_min)]
    ubx = np.r_[np.full(nx * K, np.inf), np.full(K, problem.u_max)]
    lbx[nx * K:nx * K + d] = ubx[nx * K:nx * K + d] = 0.0  # the delayed periods receive 0 N
    lbg = np.zeros(g.numel())
    ubg = np.zeros(g.numel())
    if sway_bound is not None:
        lbg[n_nonlinear - 1], ubg[n_nonlinear - 1] = -np.inf, 1.0
    lbg[n_nonlinear:], ubg[n_nonlinear:] = act_lb, act_ub
    # the Gauss-Newton Hessian (the cost's) first: enough for a single step (24 iterations on
    # none-v1); the drag's curvature matters for target switching, where it stalls: then the
    # exact Hessian (27 iterations on a 12 s switch, ~2x the cost per iteration)
    elapsed, iterations = 0.0, 0
    for hessian, limit in (("gauss-newton", min(GN_ITERATIONS, max_iter)), ("exact", max_iter)):
        opts = {"print_time": False, "error_on_fail": False,
                "ipopt": {"print_level": 0, "sb": "yes", "tol": tol, "max_iter": limit}}
        if hessian == "gauss-newton":
            opts["hess_lag"] = hess
        solver = ca.nlpsol("whole_run", "ipopt", {"x": w, "f": J, "g": g}, opts)
        start = time.perf_counter()
        out = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        elapsed += time.perf_counter() - start
        stats = solver.stats()
        iterations += int(stats.get("iter_count", 0))
        status = str(stats.get("return_status", ""))
        if status in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            break
    else:
        raise RuntimeError(f"IPOPT stopped with {status!r} after {iterations} iterations (Gauss-Newton, "
                           "then exact Hessian)")
    u = np.clip(np.array(out["x"][nx * K:]).reshape(-1), problem.u_min, problem.u_max)
    u[:d] = 0.0  # exactly (IPOPT keeps fixed variables at their bound, but say so)
    r = _project(problem, actuator_commands(u, dt=dt, lag=problem.lag))  # onto the limits (IPOPT's tolerance)
    u = actuator_inputs(r, dt=dt, lag=problem.lag, u_min=problem.u_min, u_max=problem.u_max)
    for a in (u, r):
        a.setflags(write=False)
    return HindsightSolution(inputs=u, commands=r, objective=float(out["f"]), status=f"{status} ({hessian})",
                             iterations=iterations, solve_time=elapsed)


# -- the actuator (module docstring): a block of linear constraints on the received inputs ---------

def actuator_commands(inputs, *, dt: float, lag: float | None) -> np.ndarray:
    """The actuator's commands [N], shape (K,), that make a lag of time constant ``lag`` [s] deliver ``inputs``.

    ``r_k = (f_{k+1} - a f_k) / (1 - a)``, ``a = exp(-dt / lag)``, for ``k < K - 1``; the last
    command acts after the run and repeats the one before. Without a lag, ``inputs`` itself
    (a copy). ``inputs`` (shape (K,), [N]) must start at 0 N behind a lag (``f_0 = 0``).
    """
    f = np.array(inputs, dtype=float).reshape(-1)
    if lag is None or f.size < 2:
        return f
    a = math.exp(-dt / lag)
    r = (f[1:] - a * f[:-1]) / (1.0 - a)
    return np.r_[r, r[-1]]


def actuator_inputs(commands, *, dt: float, lag: float | None, u_min: float, u_max: float) -> np.ndarray:
    """The inputs [N], shape (K,), the plant receives from ``commands`` [N]: the lag's force, or the command clipped.

    The arithmetic of :class:`controllers.realtime.FirstOrderLag` (``f_0 = 0``,
    ``f_{k+1} = a f_k + (1 - a) clip(r_k)``, ``a = exp(-dt / lag)``), so that a replay through
    the loop's actuator receives the same inputs.
    """
    r = np.clip(np.asarray(commands, dtype=float).reshape(-1), u_min, u_max)
    if lag is None:
        return r
    a = math.exp(-dt / lag)
    f = np.zeros(r.size)
    for k in range(r.size - 1):
        f[k + 1] = a * f[k] + (1.0 - a) * r[k]
    return f


def _project(problem: HindsightOcp, commands) -> np.ndarray:
    """``commands`` within the bounds and, step by step, the rate limit (0 N over the delay)."""
    r = np.clip(np.asarray(commands, dtype=float), problem.u_min, problem.u_max)
    r[:problem.input_delay] = 0.0
    if problem.rate_limit is not None:
        step, prev = problem.rate_limit * problem.plant.dt, 0.0
        for k in range(r.size):
            r[k] = prev = prev + min(max(r[k] - prev, -step), step)
    return r


def _feasible(problem: HindsightOcp, inputs) -> np.ndarray:
    """A received sequence the actuator can deliver, near ``inputs`` (a start): its commands projected."""
    if problem.lag is None and problem.rate_limit is None:
        return inputs
    dt = problem.plant.dt
    r = _project(problem, actuator_commands(inputs, dt=dt, lag=problem.lag))
    return actuator_inputs(r, dt=dt, lag=problem.lag, u_min=problem.u_min, u_max=problem.u_max)


def _actuator_block(problem: HindsightOcp):
    """``(A, lb, ub)``: the actuator's limits as ``lb <= A f <= ub`` on the received inputs ``f`` (sparse DM)."""
    K, dt = problem.periods, problem.plant.dt
    entries, lb, ub = {}, [], []  # (row, column) -> coefficient

    def add(row, terms, sign=1.0):
        for c, v in terms:
            entries[row, c] = entries.get((row, c), 0.0) + sign * v

    if problem.lag is not None:  # the commands r_k = (f_{k+1} - a f_k) / (1 - a), k < K - 1, and their bounds
        a = math.exp(-dt / problem.lag)
        R = [((k + 1, 1.0 / (1.0 - a)), (k, -a / (1.0 - a))) for k in range(K - 1)]
        for k, terms in enumerate(R):
            add(k, terms)
        lb += [problem.u_min] * len(R)
        ub += [problem.u_max] * len(R)
    else:
        R = [((k, 1.0),) for k in range(K)]  # r = f: its bounds are the variables'
    if problem.rate_limit is not None:  # |r_k - r_{k-1}| <= rate dt, r_{-1} = 0
        step, base = problem.rate_limit * dt, len(lb)
        for k in range(len(R)):
            add(base + k, R[k])
            if k:
                add(base + k, R[k - 1], -1.0)
        lb += [-step] * len(R)
        ub += [step] * len(R)
    if not lb:
        return ca.DM(0, K), np.zeros(0), np.zeros(0)
    rows, cols = zip(*entries)
    return ca.DM.triplet(list(rows), list(cols), list(entries.values()), len(lb), K), np.array(lb), np.array(ub)

"""Multiple shooting of the tracking OCP (the *how*): the interval integrators and :func:`transcribe`.

:class:`MultipleShooting` integrates the design model with fixed-step RK4 substeps (or
Lawson's exponential RK4) over each interval ``dt`` and orders the decision vector
stage-wise ``[s_0, u_0, s_1, u_1, .., s_H]`` (``s_k = [x_k, u_{k-1}]``, the input in units of
its bound) so that structure-exploiting solvers (HPIPM, FATROP) see the OCP blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model import CraneModel
from ..plant import RK4_MAX_OMEGA_H, substeps_for
from .problem import TrackingOcp, _input_scale
from .rti import _RealTimeIteration
from .solver import OcpSolver, SolverOptions, _nlpsol_options, _plugin

__all__ = ["MultipleShooting", "transcribe", "rk4_interval", "exp_rk4_interval", "INTEGRATORS"]

#: Integrators of :class:`MultipleShooting`.
INTEGRATORS = ("rk4", "exp-rk4")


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
        RK4 substeps per interval; by default the plant's rule (:func:`ocp_crane.plant.substeps_for`)
        with this ``omega_h`` on the design model's fastest linear mode.
    omega_h : float
        Target ``h * omega_max`` for the automatic substep, in (0, 2.5] (RK4 is stable to 2.83):
        coarser than the plant's, a prediction model trades accuracy for speed.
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
        if not (isinstance(self.omega_h, (int, float)) and 0 < self.omega_h <= RK4_MAX_OMEGA_H):
            raise ValueError(f"MultipleShooting.omega_h = {self.omega_h!r} is not allowed: must be in "
                             f"(0, {RK4_MAX_OMEGA_H}]")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"MultipleShooting.integrator = {self.integrator!r} is not allowed: "
                             f"must be one of {INTEGRATORS}")

    def substeps_for(self, model: CraneModel) -> int:
        """The number of RK4 substeps used for ``model``."""
        if self.substeps is not None:
            return self.substeps
        if self.integrator == "exp-rk4":
            return 1
        return substeps_for("rk4", self.dt, model.max_frequency, omega_h=self.omega_h)

    def interval(self, model: CraneModel) -> ca.Function:
        """``x_next = interval(x, u)``: one interval ``dt`` of ``model`` without disturbance."""
        n = self.substeps_for(model)
        if self.integrator == "exp-rk4":
            return exp_rk4_interval(model, self.dt, n)
        return rk4_interval(model, self.dt, n)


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
    if options.rti or options.condensing == "full":
        solver = _RealTimeIteration(nlp, H_J, options, H, ns, ng, interval, u_scale,
                                    None if problem.tip_bound is None else model.linearize().C[2],
                                    u_bounds=(problem.u_min / u_scale, problem.u_max / u_scale),
                                    tip_bound=problem.tip_bound)
    else:
        solver = ca.nlpsol(name, _plugin(options), nlp, opts)

    idx = np.arange(n_w)
    stages = np.vstack([idx[: H * (ns + 1)].reshape(H, ns + 1)[:, :ns], idx[H * (ns + 1):][None, :]])
    iu = idx[: H * (ns + 1)].reshape(H, ns + 1)[:, ns]
    return OcpSolver(problem, transcription, options, solver, interval, int(g.numel()),
                     stages[:, :nx], stages[:, nx], iu)

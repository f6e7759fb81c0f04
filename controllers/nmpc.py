"""NMPC on the CasADi design model, with a Kalman estimate of its state and a safe fallback."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._common import steady_state_kalman
from .base import Controller

__all__ = ["NmpcOptions", "NmpcController", "FALLBACK_CODES"]

#: Values of the ``fallback`` signal.
FALLBACK_CODES = {0: "nmpc plan", 1: "shifted previous plan", 2: "lqr"}
_TERMINALS = ("lqr", "none")


def _ocp():
    from ocp_crane import ocp  # deferred with the rest of the CasADi set-up

    return ocp


@dataclass(frozen=True, kw_only=True)
class NmpcOptions:
    """Configuration of :class:`NmpcController`.

    Parameters
    ----------
    horizon : int
        Prediction horizon ``H`` in samples (``H dt`` seconds), 1 to 1000.
    weights : ocp_crane.ocp.OcpWeights
        Tracking-cost weights (position, velocity, tip deflection, tip velocity, input,
        input rate). Default ``OcpWeights()``.
    solver : ocp_crane.ocp.SolverOptions
        NLP solver, QP solver, Hessian, real-time iteration, tolerance, JIT. Default
        ``SolverOptions(tol_du=1e-2)``: Gauss-Newton SQP with HPIPM, converged to a primal
        tolerance of 1e-8 and a dual one of 1e-2 (``|grad L|`` is ~1e2 at a sample's first
        iterate; the cost is then optimal to ~1e-7 relative, in ~4 instead of ~15
        iterations), no JIT. ``jit=True`` is the real-time setting: the first build compiles
        (20 s to minutes, by integrator), later ones load the cached code.
    integrator : {"exp-rk4", "rk4"}
        Integrator of the multiple-shooting intervals (:class:`ocp_crane.ocp.MultipleShooting`).
        ``"exp-rk4"`` (default) is exact on the linear dynamics and about six times cheaper to
        differentiate than ``"rk4"``, whose substep the stiff modes bound.
    substeps : int, optional
        Integrator substeps per sample (default: the integrator's own).
    tip_bound : float, optional
        Constraint ``|w(L)| <= tip_bound`` [m] on the predicted tip deflection (off: None).
    terminal : {"lqr", "none"}
        Terminal cost: ``e' P e`` with ``P`` the continuous-time Riccati solution for the same
        ``Q, R`` (:func:`controllers.lqr.design_lqr`), or none.
    force_std : float
        Kalman process noise: trolley force [N].
    load_force_std : float
        Kalman process noise: total uniform load on the cable [N].
    measurement_std : tuple of 5 floats
        Kalman measurement noise of ``x, x', w(L), w_t(L), w_y(L)``.
    """

    horizon: int = 20
    weights: object = None
    solver: object = None
    integrator: str = "exp-rk4"
    substeps: int | None = None
    tip_bound: float | None = None
    terminal: str = "lqr"
    force_std: float = 20.0
    load_force_std: float = 200.0
    measurement_std: tuple = (1e-3, 1e-3, 1e-3, 1e-3, 1e-3)

    def __post_init__(self):
        ocp = _ocp()
        if self.weights is None:
            object.__setattr__(self, "weights", ocp.OcpWeights())
        if self.solver is None:
            object.__setattr__(self, "solver", ocp.SolverOptions(tol_du=1e-2))
        if not isinstance(self.weights, ocp.OcpWeights):
            raise ValueError(f"NmpcOptions.weights = {self.weights!r} is not allowed: must be an OcpWeights")
        if not isinstance(self.solver, ocp.SolverOptions):
            raise ValueError(f"NmpcOptions.solver = {self.solver!r} is not allowed: must be a SolverOptions")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or not 1 <= self.horizon <= 1000:
            raise ValueError(f"NmpcOptions.horizon = {self.horizon!r} is not allowed: must be an integer in [1, 1000]")
        if self.integrator not in ocp.INTEGRATORS:
            raise ValueError(f"NmpcOptions.integrator = {self.integrator!r} is not allowed: "
                             f"must be one of {ocp.INTEGRATORS}")
        if self.substeps is not None and (isinstance(self.substeps, bool) or not isinstance(self.substeps, int)
                                          or self.substeps < 1):
            raise ValueError(f"NmpcOptions.substeps = {self.substeps!r} is not allowed: must be None or an integer >= 1")
        if self.tip_bound is not None and not (isinstance(self.tip_bound, (int, float))
                                               and math.isfinite(self.tip_bound) and self.tip_bound > 0):
            raise ValueError(f"NmpcOptions.tip_bound = {self.tip_bound!r} is not allowed: "
                             "must be None or finite and > 0")
        if self.terminal not in _TERMINALS:
            raise ValueError(f"NmpcOptions.terminal = {self.terminal!r} is not allowed: must be one of {_TERMINALS}")
        for name in ("force_std", "load_force_std"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"NmpcOptions.{name} = {v!r} is not allowed: must be finite and > 0")
        std = tuple(float(s) for s in np.asarray(self.measurement_std, dtype=float).reshape(-1))
        if len(std) != 5 or not all(math.isfinite(s) and s > 0 for s in std):
            raise ValueError(f"NmpcOptions.measurement_std = {self.measurement_std!r} is not allowed: "
                             "need 5 finite values > 0")
        object.__setattr__(self, "measurement_std", std)


class NmpcController(Controller):
    """Nonlinear MPC on the CasADi design model (SPEC §2), batch-first.

    At each sample and for each run:

    1. **Estimate.** A current-form steady-state Kalman filter corrects the predicted
       design-model state with the measurement ``y``; its gain comes from the ZOH
       discretization of the linearization at rest (process noise: a trolley force
       ``force_std``, a load on the cable ``load_force_std`` standing for the drag, ``1e-8``
       on every state; measurement noise ``measurement_std``), while the prediction uses the
       nonlinear design model (the OCP's own interval integrator) driven by the applied,
       clipped input (the linear ZOH model if that prediction is not finite).
    2. **Solve** the tracking OCP (:class:`ocp_crane.ocp.TrackingOcp`) from the estimate, the
       reference held over the horizon (``x_d``, ``x_d'`` of the current sample) and the
       previous input, warm-started with the previous plan shifted by one sample.
    3. **Fall back** when the solve fails or does not converge (in real-time-iteration mode
       an iteration that finishes is a success): apply the next input of the previous plan
       while it lasts, else the LQR law ``u = -K (x_hat - x_ref)`` with the ``K`` of the
       terminal cost's Riccati design. Every failure is counted in :attr:`n_failures_`.

    Parameters
    ----------
    gains : NmpcOptions, optional
        Horizon, weights, solver, integrator, bounds, estimator (default ``NmpcOptions()``).
    design_params : CraneParams, optional
        The design model (default :class:`~ocp_crane.CraneParams`); may differ from the plant
        (fewer modes, the other variant, perturbed values).
    dt, u_min, u_max : float
        Sample period [s] (also the OCP interval) and input bounds [N] (also the OCP's).

    Attributes
    ----------
    solver_ : ocp_crane.ocp.OcpSolver
        The compiled OCP.
    lqr_ : controllers.lqr.LqrDesign or None
        The Riccati design (terminal cost and fallback gain).
    n_failures_ : ndarray of int, shape (B,)
        Failed or non-converged solves per run since :meth:`reset`.

    Notes
    -----
    Signals (each (B,)): ``solve_time`` [s], ``iterations``, ``status``
    (:data:`ocp_crane.ocp.STATUS_CODES`), ``fallback`` (:data:`FALLBACK_CODES`), ``x_hat``
    [m], ``w_tip_hat`` [m].
    """

    name = "nmpc"
    signal_names = ("solve_time", "iterations", "status", "fallback", "x_hat", "w_tip_hat")
    gains_type = NmpcOptions
    model_based = True

    def __init__(self, *, gains: NmpcOptions | None = None, design_params=None, dt: float = 0.1,
                 u_min: float = -200.0, u_max: float = 200.0):
        super().__init__(gains=gains, design_params=design_params, dt=dt, u_min=u_min, u_max=u_max)
        from ocp_crane import CraneModel

        from .lqr import design_lqr

        ocp = _ocp()
        gains = self.gains
        model = CraneModel(self.design_params)
        self.model = model
        w = gains.weights
        Q = w.state_weight(model)
        self.lqr_ = design_lqr(self.design_params, Q=Q, R=[[w.input]], model=model)
        problem = ocp.TrackingOcp(model=model, weights=w, u_min=self.u_min, u_max=self.u_max,
                                  tip_bound=gains.tip_bound,
                                  terminal=self.lqr_.P if gains.terminal == "lqr" else None)
        shooting = ocp.MultipleShooting(horizon=gains.horizon, dt=self.dt, substeps=gains.substeps,
                                        integrator=gains.integrator)
        self.solver_ = ocp.transcribe(problem, shooting, gains.solver)
        self._interval = self.solver_.interval
        self._K = self.lqr_.K[0]

        lin = model.linearize()
        kf = steady_state_kalman(lin, self.dt, force_std=gains.force_std, load_force_std=gains.load_force_std,
                                 measurement_std=gains.measurement_std)
        self._Ad, self._Bd, self._C, self._L = kf.Ad, kf.Bd[:, 0], kf.C, kf.L
        self._tip = lin.C[2]

    # -- the contract -------------------------------------------------------------
    def _reset(self, rngs):
        B = len(rngs)
        self.x_pred_ = np.zeros((B, self.model.nx))
        self.u_prev_ = np.zeros(B)
        self.n_failures_ = np.zeros(B, dtype=int)
        self.plans_ = [None] * B      # (x (H+1, nx), u (H,)) of the last successful solve
        self.plan_age_ = np.zeros(B, dtype=int)

    def _step(self, t, y, r):
        B, H = y.shape[0], self.solver_.horizon
        u = np.empty(B)
        out = {k: np.zeros(B) for k in ("solve_time", "iterations", "status", "fallback", "x_hat", "w_tip_hat")}
        # Run by run with 1-D arithmetic: a batch gives bit-identical results to single runs
        # (a batched matrix product may round differently, and an iterative solver amplifies it).
        for i in range(B):
            xp = self.x_pred_[i]
            xh = xp + self._L @ (y[i] - self._C @ xp)
            x_ref = _ocp().reference_states(self.model, r[i, 0], r[i, 1])
            sol = self.solver_.solve(xh, x_ref=x_ref, u_prev=self.u_prev_[i], guess=self._shifted(i))
            if sol.success:
                u[i] = sol.u[0]
                self.plans_[i] = (sol.x, sol.u)
                self.plan_age_[i] = 0
                fallback = 0
            else:
                self.n_failures_[i] += 1
                plan = self.plans_[i]
                if plan is not None and self.plan_age_[i] + 1 < H:
                    self.plan_age_[i] += 1
                    u[i] = plan[1][self.plan_age_[i]]
                    fallback = 1
                else:
                    self.plans_[i] = None
                    u[i] = -self._K @ (xh - x_ref[0])
                    fallback = 2
            u_applied = min(max(u[i], self.u_min), self.u_max)
            x_next = np.asarray(self._interval(xh, u_applied)).reshape(-1)
            if not np.all(np.isfinite(x_next)):  # the drag blew up from an absurd estimate
                x_next = self._Ad @ xh + self._Bd * u_applied
            self.x_pred_[i] = x_next
            self.u_prev_[i] = u_applied
            out["solve_time"][i] = sol.solve_time
            out["iterations"][i] = sol.iterations
            out["status"][i] = sol.status
            out["fallback"][i] = fallback
            out["x_hat"][i] = xh[0]
            out["w_tip_hat"][i] = self._tip @ xh
        return u, out

    def _shifted(self, i):
        """The previous plan shifted to the current sample (last state and input repeated)."""
        plan = self.plans_[i]
        if plan is None:
            return None
        x, u = plan
        a = int(self.plan_age_[i]) + 1
        H = len(u)
        if a >= H:
            return None
        xs = np.vstack([x[a:], np.repeat(x[-1:], a, axis=0)])
        us = np.r_[u[a:], np.repeat(u[-1], a)]
        return xs, us

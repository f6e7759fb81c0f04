"""NMPC on the CasADi design model, with a Kalman estimate of its state and a safe fallback."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import sys
import time
from dataclasses import dataclass

import numpy as np

from ocp_crane import checks as _checks  # the public checks of user-supplied numbers
from ocp_crane.blas import one_thread

from ._common import checked_preview, finite_tuple, steady_state_kalman
from .base import Controller, ControllerError
from .search import SearchSpace, Tunable

__all__ = ["NmpcOptions", "NmpcController", "FALLBACK_CODES", "default_solver"]

#: Values of the ``fallback`` signal.
FALLBACK_CODES = {0: "nmpc plan", 1: "shifted previous plan", 2: "lqr"}
_TERMINALS = ("lqr", "none")


def _ocp():
    from ocp_crane import ocp  # deferred with the rest of the CasADi set-up

    return ocp


def default_solver():
    """The default NMPC solver: the split real-time iteration on a condensed DAQP QP, JIT-compiled.

    ``SolverOptions(tol_du=1e-2, jit=True, rti=True, qpsol="daqp", condensing="full")``; see
    :class:`NmpcOptions` ``solver`` for why.
    """
    return _ocp().SolverOptions(tol_du=1e-2, jit=True, rti=True, qpsol="daqp", condensing="full")


@dataclass(frozen=True, kw_only=True)
class NmpcOptions:
    """Configuration of :class:`NmpcController`.

    Parameters
    ----------
    horizon : int
        Prediction horizon ``H`` in samples (``H dt`` seconds), 1 to 1000.
    weights : ocp_crane.ocp.OcpWeights or dict
        Tracking-cost weights (position, velocity, tip deflection, tip velocity, input,
        input rate). Default ``OcpWeights()``; a dict gives its fields (a study file's table).
        The default (condensed) solver takes them, and the terminal cost, at run time: a
        controller with other weights reuses the solver this process compiled (the tuning's
        search space, :attr:`NmpcController.search_space`); other solvers compile them in.
    solver : ocp_crane.ocp.SolverOptions or dict
        NLP solver, QP solver, Hessian, real-time iteration, tolerance, JIT. Default
        :func:`default_solver`, the real-time setting: the split real-time iteration (one
        Gauss-Newton QP per sample, prepared between samples from the predicted state, the
        feedback embedding the new measurement), fully condensed to a dense QP in the inputs and
        solved by DAQP, just-in-time compiled to C. Measured on the paper conditions it misses no
        deadline (max ~20 ms against dt = 0.1 s on a loaded 2-core machine) and tracks to four
        digits of the converged solve's MSE; the converged SQP (``{"rti": False, "condensing":
        "none", "qpsol": "hpipm"}``) missed 0.3-0.7 % of the deadlines at the target switches.
        The first build of a configuration compiles (about 40 s for the default horizon on a
        busy 2-core machine, minutes for long horizons or ``"rk4"``) and says so on stderr;
        later builds load the code from the on-disk cache (about 2 s). A ``SolverOptions``
        replaces it; a dict replaces fields of the default, e.g. ``{"jit": False}``.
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
    terminal_scale : float
        Factor on the terminal cost's ``P`` (> 0; 1: the Riccati solution itself).
    force_std : float
        Kalman process noise: trolley force [N].
    load_force_std : float
        Kalman process noise: total uniform load on the cable [N].
    measurement_std : tuple of 5 floats
        Kalman measurement noise of ``x, x', w(L), w_t(L), w_y(L)``.
    preview : bool
        Track the reference over the horizon: the stage references are the samples
        ``k..k+H`` of the reference the closed loop hands over before the run
        (:meth:`NmpcController.preview_reference`; held at its last sample past the end), so
        the plan accelerates along a known move instead of chasing it (on by default).
        ``False``, or no reference handed over: the current sample held over the horizon.
    """

    horizon: int = 20
    weights: object = None
    solver: object = None
    integrator: str = "exp-rk4"
    substeps: int | None = None
    tip_bound: float | None = None
    terminal: str = "lqr"
    terminal_scale: float = 1.0
    force_std: float = 20.0
    load_force_std: float = 200.0
    measurement_std: tuple = (1e-3, 1e-3, 1e-3, 1e-3, 1e-3)
    preview: bool = True

    def __post_init__(self):
        ocp = _ocp()
        if self.weights is None:
            object.__setattr__(self, "weights", ocp.OcpWeights())
        if self.solver is None:
            object.__setattr__(self, "solver", default_solver())
        # from a study file: plain tables of the fields (the solver's on top of the default's)
        for name, cls, base in (("weights", ocp.OcpWeights, ocp.OcpWeights()),
                                ("solver", ocp.SolverOptions, default_solver())):
            table = getattr(self, name)
            if isinstance(table, dict):
                allowed = [f.name for f in dataclasses.fields(cls)]
                unknown = sorted(set(table) - set(allowed))
                if unknown:
                    raise ValueError(f"NmpcOptions.{name} has no field {unknown[0]!r}: allowed are "
                                     f"{', '.join(allowed)}")
                object.__setattr__(self, name, dataclasses.replace(base, **table))
        if not isinstance(self.weights, ocp.OcpWeights):
            raise ValueError(f"NmpcOptions.weights = {self.weights!r} is not allowed: must be an OcpWeights")
        if not isinstance(self.solver, ocp.SolverOptions):
            raise ValueError(f"NmpcOptions.solver = {self.solver!r} is not allowed: must be a SolverOptions")
        object.__setattr__(self, "horizon", _checks.integer("NmpcOptions", "horizon", self.horizon, 1, 1000))
        if not isinstance(self.integrator, str) or self.integrator not in ocp.INTEGRATORS:
            raise ValueError(f"NmpcOptions.integrator = {self.integrator!r} is not allowed: "
                             f"must be one of {ocp.INTEGRATORS}")
        if self.substeps is not None:
            object.__setattr__(self, "substeps", _checks.integer("NmpcOptions", "substeps", self.substeps, 1, 1000))
        if self.tip_bound is not None:
            object.__setattr__(self, "tip_bound", _checks.real("NmpcOptions", "tip_bound", self.tip_bound, lo=0.0,
                                                               lo_strict=True))
        if not isinstance(self.terminal, str) or self.terminal not in _TERMINALS:
            raise ValueError(f"NmpcOptions.terminal = {self.terminal!r} is not allowed: must be one of {_TERMINALS}")
        for name in ("terminal_scale", "force_std", "load_force_std"):
            object.__setattr__(self, name, _checks.real("NmpcOptions", name, getattr(self, name), lo=0.0,
                                                        lo_strict=True))
        finite_tuple(self, "measurement_std", length=5, positive=True)
        if self.preview not in (True, False):
            raise ValueError(f"NmpcOptions.preview = {self.preview!r} is not allowed: must be True or False")

    @classmethod
    def from_weights(cls, *, position: float, velocity: float, tip: float, tip_rate: float, input: float,
                     input_rate: float, terminal_scale: float, **options) -> "NmpcOptions":
        """Options with these tracking weights (:class:`ocp_crane.ocp.OcpWeights`' fields) and
        terminal scale, the rest ``options`` (the search space's rule)."""
        weights = _ocp().OcpWeights(position=position, velocity=velocity, tip=tip, tip_rate=tip_rate, input=input,
                                    input_rate=input_rate)
        return cls(weights=weights, terminal_scale=terminal_scale, **options)


def _weights_at_run_time(solver) -> bool:
    """Whether ``solver`` (SolverOptions) takes the weights at run time (one compile for every weighting)."""
    return solver.method == "sqp" and solver.condensing == "full"


@contextlib.contextmanager
def _announce_first_compile(ctrl, jit: bool):
    """Say on stderr when a JIT build of this configuration has not been done on this machine.

    The compiled code is cached by a hash of its C source (:mod:`ocp_crane.ocp`); a marker
    per OCP configuration (design model, period, bounds, horizon, solver, integrator, tip
    bound, CasADi version; the weights and terminal cost too unless the solver is condensed,
    which takes them at run time) records that it was built, and how long that took.
    """
    if not jit:
        yield
        return
    import casadi

    from ocp_crane.codegen import cache_dir

    g = ctrl.gains  # what the compiled code depends on (not the estimator's or the preview's options)
    # condensed, the weights and the terminal cost are inputs of the compiled code, not part of it
    cost = None if _weights_at_run_time(g.solver) else (g.weights, g.terminal, g.terminal_scale)
    key = hashlib.sha256(repr((ctrl.design_params, ctrl.dt, ctrl.u_min, ctrl.u_max, g.horizon, cost, g.solver,
                               g.integrator, g.substeps, g.tip_bound, casadi.__version__)).encode()).hexdigest()[:20]
    marker = cache_dir() / "jit" / f"nmpc-{key}.built"
    first = not marker.exists()
    if first:
        print(f"nmpc: compiling the OCP solver to C (JIT, horizon {ctrl.gains.horizon}, "
              f"{ctrl.gains.integrator}) for the first time on this machine: about 40 s for the "
              "default horizon, minutes for long ones; later builds load it from the cache "
              f"({marker.parent})", file=sys.stderr, flush=True)
    start = time.perf_counter()
    yield
    if first:
        elapsed = time.perf_counter() - start
        print(f"nmpc: compiled in {elapsed:.0f} s", file=sys.stderr, flush=True)
        try:
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(f"{elapsed:.1f}\n")
        except OSError:  # a read-only cache only means the announcement repeats
            pass


class NmpcController(Controller):
    """Nonlinear MPC on the CasADi design model (docs/decisions.md#nmpc), batch-first.

    At each sample and for each run:

    1. **Estimate.** A current-form steady-state Kalman filter corrects the predicted
       design-model state with the measurement ``y``; its gain comes from the ZOH
       discretization of the linearization at rest (process noise: a trolley force
       ``force_std``, a load on the cable ``load_force_std`` standing for the drag, ``1e-8``
       on every state; measurement noise ``measurement_std``), while the prediction uses the
       nonlinear design model (the OCP's own interval integrator) driven by the applied,
       clipped input (the linear ZOH model if that prediction is not finite).
    2. **Solve** the tracking OCP (:class:`ocp_crane.ocp.TrackingOcp`) from the estimate, the
       stage references and the previous input, warm-started with the previous plan shifted
       by one sample. With ``preview`` (default) the stage references are the reference's
       next ``H + 1`` samples (``x_d``, ``x_d'``; :meth:`preview_reference`), so the plan's
       input carries the feed-forward of a known move (the force that accelerates the
       trolley along it); without, the current sample is held over the horizon.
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
    With a real-time iteration (``SolverOptions(rti=True)``) the solve is split as real-time
    NMPC does it: after the input is applied, the **preparation** linearizes the OCP for the
    next sample at the shifted plan from the predicted state (:meth:`OcpSolver.prepare
    <ocp_crane.ocp.OcpSolver.prepare>`); at the next sample the **feedback** embeds the
    estimate and solves the QP (:meth:`OcpSolver.feedback <ocp_crane.ocp.OcpSolver.feedback>`).
    Without a plan to shift (the first sample, after the LQR fallback) the preparation is done
    at the sample, from the estimate.

    Signals (each (B,)): ``solve_time`` [s] (the solver's work in this step,
    ``feedback_time + prepare_time``), ``feedback_time`` [s] (the latency from the estimate
    to the plan, including a preparation done at the sample), ``prepare_time`` [s] (the
    preparation done after the input for the next sample), ``iterations``, ``status``
    (:data:`ocp_crane.ocp.STATUS_CODES`), ``fallback`` (:data:`FALLBACK_CODES`), ``x_hat``
    [m], ``w_tip_hat`` [m].
    """

    name = "nmpc"
    signal_names = ("solve_time", "feedback_time", "prepare_time", "iterations", "status", "fallback", "x_hat",
                    "w_tip_hat")
    gains_type = NmpcOptions
    #: The cost's weights and terminal scale (not the horizon: it sets the QP's size, so each
    #: horizon is a compile of its own). The default solver takes them at run time: every
    #: trial of a tuning runs on the one compiled solver (:func:`ocp_crane.ocp.build_count`).
    search_space = SearchSpace(NmpcOptions, (
        Tunable("position", 10.0, 1e4, log=True, unit="1/(m^2 s)"),
        Tunable("velocity", 0.04, 400.0, log=True, unit="s/m^2"),
        Tunable("tip", 1.0, 1e4, log=True, unit="1/(m^2 s)"),
        Tunable("tip_rate", 0.0, 40.0, unit="s/m^2"),
        Tunable("input", 1e-7, 1e-3, log=True, unit="1/(N^2 s)"),
        Tunable("input_rate", 1e-10, 1e-5, log=True, unit="s/N^2"),
        Tunable("terminal_scale", 0.1, 10.0, log=True),
    ), builder="from_weights", default={"position": 400.0, "velocity": 4.0, "tip": 400.0, "tip_rate": 0.0,
                                        "input": 2.5e-5, "input_rate": 6.25e-8, "terminal_scale": 1.0})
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
                                  terminal=gains.terminal_scale * self.lqr_.P if gains.terminal == "lqr" else None)
        shooting = ocp.MultipleShooting(horizon=gains.horizon, dt=self.dt, substeps=gains.substeps,
                                        integrator=gains.integrator)
        with _announce_first_compile(self, gains.solver.jit):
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
        self.preview_ = None          # (K+1, B, 3) from preview_reference
        self.prepared_ = [None] * B   # real-time iteration: the next sample's prepared QP

    def _step(self, t, y, r):
        B = y.shape[0]
        u = np.empty(B)
        out = {k: np.zeros(B) for k in self.signal_names}
        # Run by run with 1-D arithmetic, BLAS on one thread: a batch gives bit-identical
        # results to single runs whatever the thread count (a batched or threaded matrix
        # product may round differently, and an iterative solver amplifies it).
        with one_thread():
            for i in range(B):
                self._step_run(i, y, r, u, out)
        return u, out

    def _step_run(self, i, y, r, u, out):
        """Sample of run ``i``: writes ``u[i]`` and the signals ``out[name][i]``."""
        solver, rti, H = self.solver_, self.solver_.options.rti, self.solver_.horizon
        xp = self.x_pred_[i]
        xh = xp + self._L @ (y[i] - self._C @ xp)
        x_ref = self._stage_reference(i, r[i])
        prepared = self.prepared_[i]
        if prepared is not None:
            sol = solver.feedback(prepared, xh, x_ref=x_ref, u_prev=self.u_prev_[i])
            latency = sol.feedback_time
        else:
            sol = solver.solve(xh, x_ref=x_ref, u_prev=self.u_prev_[i], guess=self._shifted(i))
            latency = sol.solve_time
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
        prep_time = 0.0
        self.prepared_[i] = None
        if rti:  # the preparation for the next sample, from the predicted state
            guess = self._shifted(i)
            if guess is not None:
                guess[0][0] = x_next
                self.prepared_[i] = solver.prepare(guess, u_prev=u_applied)
                prep_time = self.prepared_[i].prepare_time
        out["solve_time"][i] = latency + prep_time
        out["feedback_time"][i] = latency
        out["prepare_time"][i] = prep_time
        out["iterations"][i] = sol.iterations
        out["status"][i] = sol.status
        out["fallback"][i] = fallback
        out["x_hat"][i] = xh[0]
        out["w_tip_hat"][i] = self._tip @ xh

    def preview_reference(self, reference):
        """Keep the whole reference ``(K+1, B, 3)`` for the horizon (with ``preview=True``).

        Checked at each step against the sample handed to :meth:`step`: a step whose
        reference differs from the kept one raises :class:`~controllers.base.ControllerError`.
        """
        if self.gains.preview:
            self.preview_ = checked_preview(self, reference)

    def _stage_reference(self, i, r):
        """Reference states of run ``i`` over the horizon, (H+1, nx) (or (1, nx) held)."""
        R = self.preview_
        if R is None:
            return _ocp().reference_states(self.model, r[0], r[1])
        k, H = self.k_, self.solver_.horizon
        if k >= len(R) or not np.array_equal(R[k, i], r):
            raise ControllerError(f"{self.name}: the reference at sample {k} is not the previewed one "
                                  "(call preview_reference after reset with the reference the steps use)")
        stages = R[np.minimum(np.arange(k, k + H + 1), len(R) - 1), i]
        return _ocp().reference_states(self.model, stages[:, 0], stages[:, 1])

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

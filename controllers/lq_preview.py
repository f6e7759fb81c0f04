"""The linear preview baseline: the unconstrained linear MPC of NMPC's cost, clipped (an LQ tracker).

NMPC (:mod:`controllers.nmpc`) solves, at every sample, a tracking OCP over ``H`` samples of
the reference. Without its input bounds and on the zero-order-hold model of the design model's
linearization at rest, that OCP is a linear-quadratic problem whose solution is a fixed linear
law of the state estimate, the previous input and the next ``H`` reference samples: this
controller. It shows how much of NMPC's advantage is the preview and the weights rather than
the nonlinear model and the constraints (docs/decisions.md#lq-preview).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ocp_crane import checks
from ocp_crane.batched import dot_rows, matvec_rows
from ocp_crane.blas import one_thread

from ._common import check_gains, checked_preview, design_params_or_default, steady_state_kalman
from .base import Controller, ControllerError
from .search import SearchSpace, Tunable

__all__ = ["LqPreviewGains", "LqPreviewDesign", "design_lq_preview", "LqPreviewController", "TERMINALS"]

#: Terminal costs: NMPC's (the continuous Riccati solution for the same ``Q, R``), or none.
TERMINALS = ("lqr", "none")


def _nmpc_weights():
    from ocp_crane.ocp import OcpWeights  # the CasADi OCP package: only its weights are used here

    return OcpWeights()


_NMPC = _nmpc_weights()


@dataclass(frozen=True, kw_only=True)
class LqPreviewGains:
    """Horizon, cost weights and terminal cost of :class:`LqPreviewController`.

    The defaults are NMPC's (:class:`controllers.nmpc.NmpcOptions`: horizon 20 and
    :class:`ocp_crane.ocp.OcpWeights`), so the two solve the same cost; the fields mean what
    they mean there (per second of horizon; the stage cost is multiplied by ``dt``).

    Parameters
    ----------
    horizon : int
        Prediction horizon ``H`` [samples], 1 to 1000.
    position, velocity, tip : float
        Weights on ``(x - x_d)^2``, ``(x' - x_d')^2``, ``w(L)^2`` [1/(m^2 s)], >= 0.
    tip_rate : float
        Weight on ``w_t(L)^2`` [s/m^2], >= 0.
    input : float
        Weight on ``u^2`` [1/(N^2 s)], > 0.
    input_rate : float
        Weight on ``((u_k - u_{k-1}) / dt)^2`` [s/N^2], >= 0.
    terminal : {"lqr", "none"}
        Terminal cost ``e' P e`` with NMPC's ``P`` (the continuous Riccati solution for the
        same ``Q`` and input weight, :func:`controllers.lqr.design_lqr`), or none.
    preview : bool
        Use the reference's next ``H`` samples when the closed loop hands them over
        (:meth:`LqPreviewController.preview_reference`, the *preview* information setting);
        ``False``, or none handed over (the *sample-by-sample* setting): the current sample
        held over the horizon.
    """

    horizon: int = 20
    position: float = _NMPC.position
    velocity: float = _NMPC.velocity
    tip: float = _NMPC.tip
    tip_rate: float = _NMPC.tip_rate
    input: float = _NMPC.input
    input_rate: float = _NMPC.input_rate
    terminal: str = "lqr"
    preview: bool = True

    def __post_init__(self):
        object.__setattr__(self, "horizon", checks.integer("LqPreviewGains", "horizon", self.horizon, 1, 1000))
        check_gains(self, positive=("input",), non_negative=("position", "velocity", "tip", "tip_rate", "input_rate"),
                    choices={"terminal": TERMINALS, "preview": (True, False)})

    @property
    def weights(self):
        """The same weights as an :class:`ocp_crane.ocp.OcpWeights`."""
        from ocp_crane.ocp import OcpWeights

        return OcpWeights(position=self.position, velocity=self.velocity, tip=self.tip, tip_rate=self.tip_rate,
                          input=self.input, input_rate=self.input_rate)


@dataclass(frozen=True, eq=False)
class LqPreviewDesign:
    """The first input of the finite-horizon LQ tracking problem as a linear law.

    ``u_0 = -Kx x_0 - Ku u_prev + sum_{k=1..H} G[k-1] r_k``, with ``x_0`` the state, ``u_prev``
    the previous input and ``r_k`` the reference state at stage ``k`` (``r_0`` does not enter:
    the stage-0 error is fixed by ``x_0``).

    Attributes
    ----------
    Kx : ndarray, shape (nx,)
        State gain [N per state unit].
    Ku : float
        Gain on the previous input [-].
    G : ndarray, shape (H, nx)
        Reference gains of stages ``1..H`` [N per state unit].
    """

    Kx: np.ndarray
    Ku: float
    G: np.ndarray


def design_lq_preview(Ad, Bd, Q, *, input_weight: float, input_rate_weight: float, terminal, horizon: int,
                      dt: float) -> LqPreviewDesign:
    """Solve the LQ tracking problem of NMPC's cost on a linear model by the backward Riccati recursion.

    Minimises ``sum_{k=0}^{H-1} dt [e_k' Q e_k + r u_k^2 + r_du ((u_k - u_{k-1}) / dt)^2]
    + e_H' P e_H`` with ``e_k = x_k - r_k`` subject to ``x_{k+1} = Ad x_k + Bd u_k``. The
    input-rate term is made local by lifting the state with the previous input,
    ``s_k = [x_k, u_{k-1}]``; the recursion gives the time-varying feedback ``u_k = -K_k s_k
    - k_k``, and the reference enters ``u_0`` through ``b_k = A_{c,k-1} ... A_{c,1} B_s``
    (the lifted closed loop's response to a unit input at ``k = 0``).

    Parameters
    ----------
    Ad : ndarray, shape (nx, nx)
    Bd : ndarray, shape (nx, 1)
        The sampled model.
    Q : ndarray, shape (nx, nx)
        State weight per second.
    input_weight, input_rate_weight : float
        ``r`` [1/(N^2 s)] (> 0) and ``r_du`` [s/N^2] (>= 0).
    terminal : ndarray, shape (nx, nx), or None
        Terminal weight ``P``.
    horizon : int
        ``H`` >= 1.
    dt : float
        Sample period [s].

    Returns
    -------
    LqPreviewDesign
    """
    Ad = np.asarray(Ad, dtype=float)
    n = Ad.shape[0]
    As = np.zeros((n + 1, n + 1))
    As[:n, :n] = Ad
    Bs = np.r_[np.asarray(Bd, dtype=float).reshape(n), 1.0]
    rate = input_rate_weight / dt  # dt * r_du / dt^2
    Qs = np.zeros((n + 1, n + 1))
    Qs[:n, :n] = dt * np.asarray(Q, dtype=float)
    Qs[n, n] = rate                     # r_du u_{k-1}^2 / dt
    N = np.zeros(n + 1)
    N[n] = -rate                        # the cross term -2 r_du u_k u_{k-1} / dt
    Ru = dt * input_weight + rate
    S = np.zeros((n + 1, n + 1))
    if terminal is not None:
        S[:n, :n] = terminal
    gains = []                          # K_k for k = H-1 .. 0
    with one_thread():
        for _ in range(horizon):
            SB = S @ Bs
            G = Ru + Bs @ SB
            K = (N + As.T @ SB) / G     # u = -K s (plus the reference term)
            gains.append((K, G))
            S = Qs + As.T @ S @ As - np.outer(N + As.T @ SB, N + As.T @ SB) / G
            S = 0.5 * (S + S.T)
        gains.reverse()
        K0, G0 = gains[0]
        # the reference weight of stage k on the lifted state: -dt [Q; 0] (k < H), -[P; 0] (k = H)
        W = np.zeros((n + 1, n))
        W[:n] = dt * np.asarray(Q, dtype=float)
        Wh = np.zeros((n + 1, n))
        if terminal is not None:
            Wh[:n] = terminal
        Gref = np.empty((horizon, n))
        b = Bs.copy()
        for k in range(1, horizon + 1):
            Gref[k - 1] = (b @ (W if k < horizon else Wh)) / G0
            if k < horizon:
                Kk = gains[k][0]
                b = As @ b - Bs * (Kk @ b)   # A_{c,k} b = (A_s - B_s K_k) b
    return LqPreviewDesign(Kx=K0[:n].copy(), Ku=float(K0[n]), G=Gref)


class LqPreviewController(Controller):
    """The unconstrained linear MPC of NMPC's cost on the sampled linearization, clipped (docs/decisions.md#lq-preview).

    At each sample, for each run: a current-form steady-state Kalman filter (NMPC's, with the
    same noise settings) corrects the predicted state with the measurement; the input is the
    first of the plan that minimises NMPC's tracking cost over ``H`` samples on the
    zero-order-hold model of the design model's linearization at rest, without input bounds
    (:func:`design_lq_preview`, a fixed linear law); the base class clips it, and the
    estimate is predicted with the clipped input. With ``preview`` (default) the stage
    references are the next ``H`` samples of the reference the closed loop hands over
    (:meth:`preview_reference`, held at its last sample past the end); otherwise, or when none
    is handed over, the current sample held over the horizon.

    Parameters
    ----------
    gains : LqPreviewGains, optional
        Horizon, weights, terminal cost, preview (default: NMPC's).
    design_params : CraneParams, optional
        The design model (default :class:`~ocp_crane.CraneParams`).
    dt, u_min, u_max : float
        Sample period [s], input bounds [N].
    force_std, load_force_std : float
        Kalman process noise: trolley force and total load on the cable [N] (NMPC's defaults).
    measurement_std : sequence of 5 floats
        Kalman measurement noise of ``x, x', w(L), w_t(L), w_y(L)``.

    Attributes
    ----------
    design_ : LqPreviewDesign
        The law's gains.

    Signals (each (B,)): ``u_state`` [N] (``-Kx x_hat - Ku u_prev``), ``u_reference`` [N]
    (the reference's part), ``x_hat`` [m], ``w_tip_hat`` [m].
    """

    name = "lq-preview"
    signal_names = ("u_state", "u_reference", "x_hat", "w_tip_hat")
    gains_type = LqPreviewGains
    #: The horizon and the state and input-rate weights, a decade either side of NMPC's; the
    #: input weight stays (only the ratios matter). ``tip_rate`` (0 by default) is not searched.
    search_space = SearchSpace(LqPreviewGains, (
        Tunable("horizon", 5, 60, integer=True, unit="samples"),
        Tunable("position", 40.0, 4000.0, log=True, unit="1/(m^2 s)"),
        Tunable("velocity", 0.4, 40.0, log=True, unit="1/(m^2 s)"),
        Tunable("tip", 40.0, 4000.0, log=True, unit="1/(m^2 s)"),
        Tunable("input_rate", 6.25e-9, 6.25e-7, log=True, unit="s/N^2")))
    model_based = True

    def __init__(self, *, gains: LqPreviewGains | None = None, design_params=None, dt: float = 0.1,
                 u_min: float = -200.0, u_max: float = 200.0, force_std: float = 20.0,
                 load_force_std: float = 200.0, measurement_std=(1e-3, 1e-3, 1e-3, 1e-3, 1e-3)):
        super().__init__(gains=gains, design_params=design_params, dt=dt, u_min=u_min, u_max=u_max)
        from ocp_crane import CraneModel

        from .lqr import design_lqr

        owner = "LqPreviewController"
        self.force_std = checks.real(owner, "force_std", force_std, lo=0.0, lo_strict=True)
        self.load_force_std = checks.real(owner, "load_force_std", load_force_std, lo=0.0, lo_strict=True)
        try:
            std = tuple(checks.real(owner, "measurement_std", s, lo=0.0, lo_strict=True) for s in measurement_std)
        except (TypeError, ValueError):
            std = ()
        if len(std) != 5:
            raise ValueError(f"measurement_std = {checks.show(measurement_std)} is not allowed: need 5 finite "
                             "values > 0")
        self.measurement_std = std
        g = self.gains
        model = CraneModel(design_params_or_default(self.design_params))
        lin = model.linearize()
        kf = steady_state_kalman(lin, self.dt, force_std=self.force_std, load_force_std=self.load_force_std,
                                 measurement_std=std)
        Q = g.weights.state_weight(model)
        P = design_lqr(self.design_params, Q=Q, R=[[g.input]], model=model).P if g.terminal == "lqr" else None
        self.design_ = design_lq_preview(kf.Ad, kf.Bd, Q, input_weight=g.input, input_rate_weight=g.input_rate,
                                         terminal=P, horizon=g.horizon, dt=self.dt)
        self._nx, self._nz = model.nx, model.nz
        self._Ad, self._Bd, self._C, self._L = kf.Ad, kf.Bd[:, 0], kf.C, kf.L
        self._tip = lin.C[2]
        # the reference reaches u_0 only through the trolley position and velocity of each stage
        G = self.design_.G
        self._Gref = np.stack([G[:, 0], G[:, self._nz]], axis=1).reshape(-1)  # (H * 2,): stage-major

    def _reset(self, rngs):
        B = len(rngs)
        self.x_pred_ = np.zeros((B, self._nx))
        self.u_prev_ = np.zeros(B)
        self.preview_ = None

    def preview_reference(self, reference):
        """Keep the whole reference ``(K+1, B, 3)`` for the horizon (with ``preview=True``).

        Checked at each step against the sample handed to :meth:`step`: a step whose
        reference differs from the kept one raises :class:`~controllers.base.ControllerError`.
        """
        if self.gains.preview:
            self.preview_ = checked_preview(self, reference)

    def _stages(self, r):
        """Position and velocity references of stages ``1..H``, shape (B, H * 2), stage-major."""
        H = self.gains.horizon
        R = self.preview_
        if R is None:
            return np.tile(r[:, :2], (1, H))
        k = self.k_
        if k >= len(R) or not np.array_equal(R[k], r):
            raise ControllerError(f"{self.name}: the reference at sample {k} is not the previewed one "
                                  "(call preview_reference after reset with the reference the steps use)")
        stages = R[np.minimum(np.arange(k + 1, k + H + 1), len(R) - 1), :, :2]  # (H, B, 2)
        return np.ascontiguousarray(stages.transpose(1, 0, 2)).reshape(len(r), 2 * H)

    def _step(self, t, y, r):
        # fixed-order row-wise products (not BLAS): a run's input must not depend on its batch
        xh = self.x_pred_ + matvec_rows(y - matvec_rows(self.x_pred_, self._C), self._L)
        d = self.design_
        u_state = -dot_rows(xh, d.Kx) - d.Ku * self.u_prev_
        u_ref = dot_rows(self._stages(r), self._Gref)
        u = u_state + u_ref
        u_applied = np.clip(u, self.u_min, self.u_max)
        self.x_pred_ = matvec_rows(xh, self._Ad) + u_applied[:, None] * self._Bd
        self.u_prev_ = u_applied
        return u, {"u_state": u_state, "u_reference": u_ref, "x_hat": xh[:, 0], "w_tip_hat": dot_rows(xh, self._tip)}

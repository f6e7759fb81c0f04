"""LQR on the exact linearization of the CasADi design model, with a steady-state Kalman filter."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ocp_crane import checks
from ocp_crane.batched import dot_rows, matvec_rows
from ocp_crane.blas import one_thread

from ._common import (  # discretize: re-exported from its old home
    ClampedIntegrator,
    check_gains,
    design_params_or_default,
    discretize,  # noqa: F401
    steady_state_kalman,
)
from .base import Controller
from .search import SearchSpace, Tunable

__all__ = ["LqrWeights", "LqrDesign", "LQR_DESIGNS", "design_lqr", "LqrController"]


@dataclass(frozen=True, kw_only=True)
class LqrWeights:
    """Bryson's-rule LQR weights: each state weighted by ``1 / (acceptable excursion)^2``.

    ``Q = diag(1/position^2, 1/modal^2 (N times), 1/velocity^2, 1/modal_rate^2 (N times)
    [, 1/integral^2])`` and ``R = 1/input^2``. The paper publishes no LQR weights
    (docs/decisions.md#lqr). The rule used here: the input excursion is the actuator limit (200 N); the position excursion
    0.5 m puts the dominant closed-loop pole pair of the default design model at
    ``-1.33 +- 0.99j`` rad/s (1.66 rad/s, below half the first flexible mode at 3.7 rad/s,
    so the sampled loop at 10 Hz is far from its limits); velocities and modal states get
    the same order of excursion (1 m/s, 0.5 m) so that no single weight dominates.

    Parameters
    ----------
    position : float
        Acceptable position error [m].
    velocity : float
        Acceptable trolley velocity [m/s].
    modal : float
        Acceptable modal amplitude ``q_i`` [m].
    modal_rate : float
        Acceptable modal velocity ``q_i'`` [m/s].
    integral : float
        Acceptable integrated position error [m s] (integral action only).
    input : float
        Acceptable input [N].
    """

    position: float = 0.5
    velocity: float = 1.0
    modal: float = 0.5
    modal_rate: float = 1.0
    integral: float = 2.0
    input: float = 200.0

    def __post_init__(self):
        check_gains(self, positive=("position", "velocity", "modal", "modal_rate", "integral", "input"))

    def matrices(self, n_modes: int, integral: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(Q, R)`` for a model with ``n_modes`` modes; ``Q`` (nx[+1], nx[+1]), ``R`` (1, 1)."""
        q = np.r_[1 / self.position ** 2, np.full(n_modes, 1 / self.modal ** 2),
                  1 / self.velocity ** 2, np.full(n_modes, 1 / self.modal_rate ** 2)]
        if integral:
            q = np.r_[q, 1 / self.integral ** 2]
        return np.diag(q), np.array([[1 / self.input ** 2]])


#: How :class:`LqrController` designs its gain (docs/decisions.md#lqr).
LQR_DESIGNS = ("discrete", "continuous")


@dataclass(frozen=True, eq=False)
class LqrDesign:
    """An LQR design ``u = -K (x - x_ref)``, for the sampled loop or in continuous time.

    Attributes
    ----------
    K : ndarray, shape (1, nx) or (1, nx+1)
        State feedback gain [N per state unit]; the last column multiplies
        ``int (x - x_d) dt`` when ``integral``.
    P : ndarray, shape (nx[+1], nx[+1])
        Stabilizing solution of the Riccati equation; ``x^T P x`` is the infinite-horizon
        cost-to-go of ``int (x'Q x + u'R u) dt`` (continuous), or of its sampled sum
        ``sum dt (x_k'Q x_k + u_k'R u_k)`` (discrete): in both cases an NMPC terminal cost
        for a stage cost weighted by ``dt``.
    A, B : ndarray
        The (augmented) continuous linearization at rest of the design model.
    Q, R : ndarray
        The weights used (per second).
    closed_loop_poles : ndarray, shape (nx[+1],)
        Continuous design: eigenvalues of ``A - B K`` [rad/s]. Discrete design: eigenvalues
        of ``Ad - Bd K`` [-] (the z-plane; ``log(z) / dt`` are their s-plane equivalents).
    integral : bool
        Whether the integral of the position error is a state.
    params : CraneParams
        The design parameters.
    dt : float or None
        Sample period of a discrete design [s]; ``None`` for a continuous one.
    Ad, Bd : ndarray or None
        The zero-order-hold sampling of ``(A, B)`` over ``dt`` (discrete design), else ``None``.
    """

    K: np.ndarray
    P: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    closed_loop_poles: np.ndarray
    integral: bool
    params: object
    dt: float | None = None
    Ad: np.ndarray | None = None
    Bd: np.ndarray | None = None

    @property
    def discrete(self) -> bool:
        """Whether the gain was designed for the sampled loop."""
        return self.dt is not None


def solve_lqr(A, B, Q, R, *, discrete: bool = False):
    """The LQR gain of ``(A, B)`` under the weights ``(Q, R)``: ``(K, P, poles)``.

    Continuous (``x' = A x + B u``, minimising ``int (x'Q x + u'R u) dt``) or discrete
    (``x_{k+1} = A x_k + B u_k``, minimising ``sum_k (x_k'Q x_k + u_k'R u_k)``). SciPy's Riccati
    solver called exactly as ``control.lqr`` / ``control.dlqr`` call it without slycot, so the
    bits are the same, without importing python-control (about a second of CPU per process).

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    Q : array_like, shape (n, n)
        Symmetric state weight (per second, or per step when ``discrete``).
    R : array_like, shape (m, m)
        Symmetric input weight (likewise).
    discrete : bool
        Solve the discrete Riccati equation instead of the continuous one.

    Returns
    -------
    K : ndarray, shape (m, n)
        The gain, ``u = -K x``.
    P : ndarray, shape (n, n)
        The Riccati solution.
    poles : ndarray, shape (n,)
        Eigenvalues of ``A - B K`` (complex).
    """
    A, B, Q, R = (np.array(M, ndmin=2, dtype=float) for M in (A, B, Q, R))
    if not discrete:
        P = scipy.linalg.solve_continuous_are(A, B, Q, R)
        K = np.linalg.solve(R, B.T @ P)
        poles, _ = np.linalg.eig(A - B @ K)
        return K, P, poles
    S = np.zeros((Q.shape[0], R.shape[1]))  # dlqr's zero cross weight
    P = scipy.linalg.solve_discrete_are(A, B, Q, R, e=None, s=S)
    K = scipy.linalg.solve(B.T @ P @ B + R, B.T @ P @ A + S.T)
    return K, P, scipy.linalg.eigvals(A - B @ K)


def design_lqr(design_params=None, *, Q=None, R=None, integral: bool = False,
               weights: LqrWeights | None = None, model=None, dt: float | None = None) -> LqrDesign:
    """Design the LQR on the exact linearization at rest, for the sampled loop or in continuous time.

    With ``dt`` the design is discrete (docs/decisions.md#lqr): the linearization is sampled
    with a zero-order hold over ``dt`` and the discrete Riccati equation minimises
    ``sum_k dt (x_k'Q x_k + u_k'R u_k)`` on that model, which knows the hold and the
    sampling (the continuous gain run at 10 Hz does not: the flexible modes above the Nyquist
    frequency alias). Without ``dt``, the continuous one minimises ``int (x'Q x + u'R u) dt`` on
    the continuous model (the NMPC's terminal cost and fallback use this one); both by
    :func:`solve_lqr` (python-control's bits: tests/test_lqr.py).

    Parameters
    ----------
    design_params : CraneParams, optional
        Parameters of the design model (default :class:`~ocp_crane.CraneParams`).
    Q : array_like, shape (nx[+1], nx[+1]), optional
        State weight per second (default from ``weights``).
    R : array_like, shape (1, 1) or scalar, optional
        Input weight [1/(N^2 s)] (default from ``weights``).
    integral : bool
        Augment the state with ``int (x - x_d) dt`` [m s] (its row in ``A`` is the position).
    weights : LqrWeights, optional
        Bryson weights used for the ``Q`` / ``R`` not given (default ``LqrWeights()``).
    model : CraneModel, optional
        The design model already built from ``design_params`` (its linearization at rest is
        reused; ``design_params`` then defaults to its parameters); default: built here.
    dt : float, optional
        Sample period [s] of a discrete design, in (0, 3600]; ``None``: continuous.

    Returns
    -------
    LqrDesign

    Raises
    ------
    ValueError
        If a weight has the wrong shape or is not symmetric, ``dt`` is not a period, or
        ``model`` was built from other parameters.
    """
    from ocp_crane import CraneModel

    if dt is not None:
        dt = checks.real("design_lqr", "dt", dt, lo=0.0, lo_strict=True, hi=3600.0)
    if model is not None and design_params is None:
        design_params = model.params
    params = design_params_or_default(design_params)
    if model is None:
        model = CraneModel(params)
    elif model.params != params:
        raise ValueError(f"model = {model!r} is not allowed: it was built from other parameters "
                         f"than design_params = {params!r}")
    lin = model.linearize()
    A, B = lin.A, lin.B
    if integral:
        n = model.nx
        A = np.block([[A, np.zeros((n, 1))], [np.eye(1, n), np.zeros((1, 1))]])
        B = np.vstack([B, np.zeros((1, 1))])
    Qd, Rd = (weights or LqrWeights()).matrices(model.n_modes, integral)
    Q = Qd if Q is None else np.atleast_2d(np.asarray(Q, dtype=float))
    R = Rd if R is None else np.atleast_2d(np.asarray(R, dtype=float))
    if Q.shape != (A.shape[0],) * 2:
        raise ValueError(f"Q has shape {Q.shape}, expected {(A.shape[0],) * 2}")
    if R.shape != (1, 1):
        raise ValueError(f"R has shape {R.shape}, expected (1, 1)")
    for name, M in (("Q", Q), ("R", R)):
        if not np.all(np.abs(M - M.T) < np.finfo(float).eps):
            raise ValueError(f"{name} = {M.tolist()} is not allowed: a weight must be symmetric")
    with one_thread():  # a design's bits must not depend on the thread count
        if dt is None:
            K, P, E = solve_lqr(A, B, Q, R)
            return LqrDesign(K=np.asarray(K), P=np.asarray(P), A=A, B=B, Q=Q, R=R,
                             closed_loop_poles=np.asarray(E), integral=integral, params=params)
        Ad, Bd = discretize(A, B, dt)
        K, P, E = solve_lqr(Ad, Bd, Q * dt, R * dt, discrete=True)
    return LqrDesign(K=np.asarray(K), P=np.asarray(P), A=A, B=B, Q=Q, R=R, closed_loop_poles=np.asarray(E),
                     integral=integral, params=params, dt=dt, Ad=Ad, Bd=Bd)


class LqrController(Controller):
    """LQR state feedback on a steady-state Kalman estimate of the design model's state.

    ``u = -K (x_hat - x_ref) [- K_i int e1] + M x_d''`` with ``x_ref = [x_d, 0.., x_d', 0..]``,
    ``e1 = x - x_d``, and the rigid-body feed-forward ``M = m_t + m_r`` (option). The gain is
    designed for the sampled loop by default (``design="discrete"``: the discrete Riccati
    equation of the zero-order-hold model, :func:`design_lqr` with ``dt``); ``"continuous"``
    keeps the continuous-time design run at ``dt`` (docs/decisions.md#lqr). The state
    estimate is a current-form steady-state Kalman filter on the ZOH discretization of the
    design model's linearization, predicted with the clipped input; process noise: a
    trolley force of standard deviation ``force_std``, a uniform load on the cable of
    ``load_force_std`` (the unmodelled drag), plus ``1e-8`` on every state;
    measurement noise ``measurement_std``. With integral action the integrator holds
    while the input is saturated in the direction the error would push it (anti-windup).

    Parameters
    ----------
    gains : LqrWeights, optional
        Bryson weights (default ``LqrWeights()``).
    design_params : CraneParams, optional
        Design model parameters (default :class:`~ocp_crane.CraneParams`).
    dt, u_min, u_max : float
        Sample period [s], input bounds [N].
    integral : bool
        Integral action on the position error.
    design : {"discrete", "continuous"}
        How the gain is designed: for the sampled loop (default) or in continuous time.
    feedforward : bool
        Add ``(m_t + m_r) x_d''``.
    force_std : float
        Process-noise trolley force [N] of the Kalman filter.
    load_force_std : float
        Process-noise total load on the cable [N]: stands for the water drag, which the
        linearization at rest does not contain (``k_d v|v| L`` is ~300 N at 0.4 m/s).
    measurement_std : sequence of 5 floats
        Measurement-noise standard deviations of ``x, x', w(L), w_t(L), w_y(L)``.

    Attributes
    ----------
    design_ : LqrDesign
        The Riccati design the gain ``K_`` comes from.
    """

    name = "lqr"
    signal_names = ("u_fb", "u_ff", "x_hat", "w_tip_hat", "int_e1")
    gains_type = LqrWeights
    #: Bryson excursions, a decade either side of the defaults; the input excursion stays
    #: the actuator limit (only the ratios of Q to R matter).
    search_space = SearchSpace(LqrWeights, (
        Tunable("position", 0.05, 5.0, log=True, unit="m"),
        Tunable("velocity", 0.1, 10.0, log=True, unit="m/s"),
        Tunable("modal", 0.05, 5.0, log=True, unit="m"),
        Tunable("modal_rate", 0.1, 10.0, log=True, unit="m/s")))
    model_based = True

    def __init__(self, *, gains: LqrWeights | None = None, design_params=None, dt: float = 0.1,
                 u_min: float = -200.0, u_max: float = 200.0, integral: bool = False,
                 design: str = "discrete", feedforward: bool = True, force_std: float = 20.0,
                 load_force_std: float = 200.0, measurement_std=(1e-3, 1e-3, 1e-3, 1e-3, 1e-3)):
        super().__init__(gains=gains, design_params=design_params, dt=dt, u_min=u_min, u_max=u_max)
        from ocp_crane import CraneModel

        self.integral = checks.boolean("LqrController", "integral", integral)  # "no" is not False
        self.feedforward = checks.boolean("LqrController", "feedforward", feedforward)
        if not isinstance(design, str) or design not in LQR_DESIGNS:
            raise ValueError(f"LqrController.design = {checks.show(design)} is not allowed: must be one of "
                             f"{LQR_DESIGNS}")
        self.design = design
        try:
            std = np.asarray([checks.real("LqrController", "measurement_std", s, lo=0.0, lo_strict=True)
                              for s in measurement_std], dtype=float)
        except (TypeError, ValueError):
            std = np.zeros(0)
        if std.shape != (5,):
            raise ValueError(f"measurement_std = {checks.show(measurement_std)} is not allowed: need 5 finite "
                             "values > 0")
        self.force_std = force_std = checks.real("LqrController", "force_std", force_std, lo=0.0, lo_strict=True)
        self.load_force_std = load_force_std = checks.real("LqrController", "load_force_std", load_force_std,
                                                            lo=0.0, lo_strict=True)
        self.measurement_std = tuple(float(s) for s in std)
        model = CraneModel(self.design_params)
        self.design_ = design_lqr(self.design_params, integral=self.integral, weights=self.gains, model=model,
                                  dt=self.dt if design == "discrete" else None)
        lin = model.linearize()
        self._nx = model.nx
        self._n_modes = model.n_modes
        kf = steady_state_kalman(lin, self.dt, force_std=force_std, load_force_std=load_force_std,
                                 measurement_std=std)
        self._Ad, self._Bd, self._C, self._L = kf.Ad, kf.Bd, kf.C, kf.L
        self._tip = lin.C[2]
        self._mass = self.design_params.total_mass
        self.K_ = self.design_.K[0]
        self._integrator = ClampedIntegrator(self.dt, self.u_min, self.u_max)

    @property
    def int_e1_(self) -> np.ndarray:
        """``int (x - x_d) dt`` so far, shape (B,) [m s] (zero without integral action)."""
        return self._integrator.value_

    def _reset(self, rngs):
        B = len(rngs)
        self.x_pred_ = np.zeros((B, self._nx))
        self._integrator.reset(B)

    def _step(self, t, y, r):
        # measurement update (current estimator)
        # fixed-order row-wise products (not BLAS or einsum): a run's input must not depend on
        # the batch it is in
        xh = self.x_pred_ + matvec_rows(y - matvec_rows(self.x_pred_, self._C), self._L)
        dx = xh.copy()
        dx[:, 0] -= r[:, 0]
        dx[:, self._n_modes + 1] -= r[:, 1]
        e1 = y[:, 0] - r[:, 0]
        K = self.K_
        u_fb = -dot_rows(dx, K[:self._nx])
        if self.integral:
            u_fb = u_fb - K[-1] * self._integrator.update(e1, u_fb, K[-1])
        u_ff = self._mass * r[:, 2] if self.feedforward else np.zeros_like(u_fb)
        u = u_fb + u_ff
        u_applied = np.clip(u, self.u_min, self.u_max)
        self.x_pred_ = matvec_rows(xh, self._Ad) + u_applied[:, None] * self._Bd[:, 0]
        return u, {"u_fb": u_fb, "u_ff": u_ff, "x_hat": xh[:, 0], "w_tip_hat": dot_rows(xh, self._tip),
                   "int_e1": self.int_e1_.copy()}


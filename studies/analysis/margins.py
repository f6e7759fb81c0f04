"""Stability margins of the loops that have a linear form, computed and then confirmed.

Each controller is written as the discrete linear system it is (measurement ``y`` (5) to input
``u``, at rest, without clipping or anti-windup: :data:`LINEAR_FORMS`), the plant as the
zero-order-hold sampling of a model's linearization at rest (input ``u`` to the measurement
``y``, optionally ``n`` samples of input delay), and the loop is broken at the plant input:
``L(z) = -C(z) G(z)``, scalar, one discrete state space :class:`Loop`.

The margins come from our own crossing search on the state-space frequency response, not from
python-control's ``stability_margins`` (which reported crossovers where ``|L| != 1`` or
``arg L != -180°`` on these lightly damped sampled loops, and changed between runs):

1. ``L(e^{j w dt})`` is evaluated on a grid of ``w`` in ``(0, pi/dt]`` that is dense near the
   angles of the loop's poles, zeros and closed-loop poles (a resonance of damping ``d`` gets
   points at ``d/100 .. 100 d`` from its peak), by a Hessenberg solve of ``(zI - A) x = B``.
2. Gain crossings (``|L| = 1``) are sign changes of ``log|L|``; phase crossings
   (``arg L = -180° + k 360°``) sign changes of ``Im L`` with ``Re L < 0``; each is refined by
   bisection to the last bit of ``w`` and checked (``||L| - 1|`` and ``|arg L + 180°|``, wrapped,
   below :data:`CROSSING_TOLERANCE`); a bracket around a pole fails the check and is no crossing.
   ``w = pi/dt`` (``z = -1``, where ``L`` is real) is a phase crossing when ``L(-1) < 0``.
3. The closed loop with gain ``k`` changes stability only at ``k = 1/|L|`` of a phase crossing.
   Its eigenvalues between consecutive candidates give the stable gain intervals; the gain
   margin is the upper end of the interval holding ``k = 1``, the lower gain margin its lower
   end (``0``: none), each *confirmed* by the eigenvalues just below (stable) and just above
   (unstable) it, and a scan of 41 gains in ``[1e-3, 1e3]`` must find no change of stability
   that no crossing explains.
4. The delay margin is estimated from the gain crossings (``(arg L + 180°) mod 360° / w``, the
   smallest) and measured on loops augmented with ``n`` delay states: the smallest integer ``n``
   whose closed loop is unstable.

The design model and the plant may differ: the same controller on its own design model and on
the plant's linearization gives the margin the mismatch costs.

    from studies.analysis.margins import margins_table
    table = margins_table()          # a DataFrame, one row per controller x case x input delay
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ocp_crane.blas import one_thread

__all__ = ["Margins", "Crossing", "Loop", "DiscreteSystem", "pid_system", "lqr_system", "lq_preview_system",
           "plant_system", "linear_form",
           "loop_of", "loop_margins", "margins_of", "frequency_response", "frequency_grid", "closed_loop_poles",
           "margins_table", "margin_cases", "margins_row", "describe", "MarginCase", "MARGIN_CASES",
           "DAMPING_CASES", "MARGIN_UNITS", "LINEAR_FORMS", "REFERENCE_PATHS", "CROSSING_TOLERANCE", "MAX_DELAY_SAMPLES"]

#: A crossing is kept when ``||L| - 1| <= tol`` (gain) or ``|arg L + 180°| <= tol`` degrees
#: (phase, wrapped) at the bisected frequency.
CROSSING_TOLERANCE = 1e-7
#: Lowest ``w dt`` of the search [rad]: below it the rigid body's double pole at ``z = 1``
#: leaves ``arg L`` within rounding of -180° (``w = 1e-3`` rad/s at ``dt = 0.1`` s).
THETA_MIN = 1e-4
#: Integer input delays tried for :attr:`Margins.delay_margin_samples` [samples].
MAX_DELAY_SAMPLES = 200
#: Relative distance of the confirmation gains ``k (1 -+ eps)`` from a gain margin.
CONFIRM_STEP = 1e-3
#: A closed loop is stable when its spectral radius is below ``1 - STABILITY_TOLERANCE``.
STABILITY_TOLERANCE = 1e-12


@dataclass(frozen=True)
class Crossing:
    """One crossing of the loop's frequency response.

    Attributes
    ----------
    kind : {"gain", "phase"}
        ``|L| = 1`` or ``arg L = -180° (mod 360°)``.
    frequency : float
        [rad/s], in ``(0, pi/dt]``.
    magnitude : float
        ``|L|`` there [-].
    phase : float
        ``arg L`` there [deg], in ``(-180, 180]``.
    """

    kind: str
    frequency: float
    magnitude: float
    phase: float

    @property
    def residual(self) -> float:
        """``||L| - 1|`` of a gain crossing, ``|arg L + 180°|`` [deg] (wrapped) of a phase crossing."""
        if self.kind == "gain":
            return abs(self.magnitude - 1.0)
        return abs(_wrap(self.phase + 180.0))


@dataclass(frozen=True)
class Margins:
    """Margins of a loop broken at the plant input.

    Attributes
    ----------
    stable : bool
        The closed loop at unit gain is stable (spectral radius < 1). Margins of an unstable
        loop are ``nan``; :attr:`stable_gains` says which gains would stabilize it.
    spectral_radius : float
        Largest closed-loop eigenvalue modulus at unit gain [-].
    gain_margin : float
        Smallest gain ``k > 1`` at which the closed loop becomes unstable [-] (``inf``: none).
    gain_margin_frequency : float
        The phase crossing of :attr:`gain_margin` [rad/s] (``nan``: none).
    gain_margin_low : float
        Largest gain ``k < 1`` below which the closed loop is unstable [-] (``0``: none; a loop
        with integral action around a double integrator is conditionally stable).
    phase_margin : float
        ``180° + arg L`` (wrapped to ``(-180, 180]``) of smallest modulus over the gain
        crossings [deg] (``inf``: ``|L|`` never 1).
    crossover : float
        Gain-crossover frequency of :attr:`phase_margin` [rad/s] (``nan``: none).
    delay_margin : float
        Smallest extra input delay that puts a closed-loop pole on the unit circle, from the
        gain crossings: ``min ((arg L + 180°) mod 360°) / w`` [s] (``inf``: no gain crossing).
    delay_margin_samples : float
        Smallest integer number of extra samples of input delay whose closed loop (the loop
        augmented with that many delay states) is unstable, from eigenvalues (``inf``: none up
        to :data:`MAX_DELAY_SAMPLES`).
    stable_gains : tuple of (float, float)
        The gain intervals ``(lo, hi)`` of a stable closed loop, from eigenvalues between the
        candidates (``hi = inf``: stable for every larger gain).
    crossings : tuple of Crossing
        Every checked crossing, by frequency.
    confirmed : bool
        The eigenvalues just below and above each reported gain margin agree with it, and the
        gain scan found no change of stability between candidates.
    """

    stable: bool
    spectral_radius: float
    gain_margin: float
    gain_margin_frequency: float
    gain_margin_low: float
    phase_margin: float
    crossover: float
    delay_margin: float
    delay_margin_samples: float
    stable_gains: tuple = ()
    crossings: tuple = field(default=(), repr=False)
    confirmed: bool = True

    @property
    def gain_margin_db(self) -> float:
        """:attr:`gain_margin` in dB."""
        g = self.gain_margin
        return 20 * math.log10(g) if g > 0 else (math.nan if math.isnan(g) else -math.inf)


@dataclass(frozen=True, eq=False)
class DiscreteSystem:
    """A discrete state space ``x+ = A x + B v``, ``w = C x + D v``, sample time ``dt`` [s].

    What the linear forms and :func:`plant_system` return (python-control is imported only for
    plots: :meth:`to_control`); :func:`loop_of` also takes a ``control.StateSpace``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float

    def __post_init__(self):
        for name in ("A", "B", "C", "D"):
            object.__setattr__(self, name, np.atleast_2d(np.asarray(getattr(self, name), dtype=float)))

    def to_control(self):
        """The system as a ``control.StateSpace``."""
        import control

        return control.ss(self.A, self.B, self.C, self.D, self.dt)


@dataclass(frozen=True, eq=False)
class Loop:
    """A discrete SISO loop ``x+ = A x + B e``, ``L = C x + D e``, sample time ``dt`` [s].

    The loop transfer ``L(z) = C (zI - A)^-1 B + D``; the closed loop with gain ``k`` is
    ``e = -k L`` (negative feedback).

    Attributes
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, 1)
    C : ndarray, shape (1, n)
    D : float
    dt : float
        Sample time [s], > 0.

    Raises
    ------
    ValueError
        For matrices of the wrong shapes, a non-finite entry or ``dt <= 0``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    dt: float

    def __post_init__(self):
        A, B, C = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (self.A, self.B, self.C))
        n = A.shape[0]
        if A.shape != (n, n) or B.shape != (n, 1) or C.shape != (1, n):
            raise ValueError(f"Loop: shapes A {A.shape}, B {B.shape}, C {C.shape} are not allowed: need "
                             "(n, n), (n, 1), (1, n)")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(C))
                and math.isfinite(self.D)):
            raise ValueError("Loop: every entry of A, B, C, D must be finite")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"Loop.dt = {self.dt!r} is not allowed: must be finite and > 0 [s]")
        for name, m in (("A", A), ("B", B), ("C", C)):
            object.__setattr__(self, name, m)
        object.__setattr__(self, "D", float(self.D))
        object.__setattr__(self, "dt", float(self.dt))

    @property
    def n_states(self) -> int:
        """Number of states ``n``."""
        return self.A.shape[0]

    def delayed(self, n: int) -> "Loop":
        """The loop with ``n`` samples of delay at its input (``z^-n L(z)``): ``n`` delay states."""
        if n == 0:
            return self
        m = self.n_states
        A = np.zeros((m + n, m + n))
        A[:m, :m] = self.A
        A[:m, m + n - 1] = self.B[:, 0]              # the loop sees the oldest delayed input
        A[m + 1:, m:m + n - 1] = np.eye(n - 1)       # shift register
        B = np.zeros((m + n, 1))
        B[m, 0] = 1.0                                # the newest input enters the register
        C = np.zeros((1, m + n))
        C[0, :m] = self.C[0]
        C[0, m + n - 1] = self.D                     # a direct term acts on the delayed input
        return Loop(A, B, C, 0.0, self.dt)

    def closed_loop_matrix(self, gain: float = 1.0) -> np.ndarray:
        """``A - k B C / (1 + k D)``: the closed loop with gain ``k``."""
        return self.A - gain * (self.B @ self.C) / (1.0 + gain * self.D)

    def to_control(self):
        """The loop as a ``control.StateSpace`` (for python-control's plots)."""
        import control

        return control.ss(self.A, self.B, self.C, [[self.D]], self.dt)


# -- linear forms of the controllers and the plant ---------------------------------------
def pid_system(gains, dt: float):
    """The PID law (:class:`controllers.pid.PidController`) as a discrete system ``y -> u``.

    ``u_k = -Kp x_k - Ki I_k - Kd x'_k`` with ``I_k = I_{k-1} + x_k dt`` (rectangle rule
    including the current sample), derivative on the measured ``x'``; the state is
    ``I_{k-1}``. With ``derivative="error"`` the D term is the same at rest (``x_d' = 0``).

    Parameters
    ----------
    gains : controllers.pid.PidGains
    dt : float
        Sample period [s].

    Returns
    -------
    DiscreteSystem
        1 state, 5 inputs (:data:`ocp_crane.MEASUREMENT_LABELS`), 1 output, sample time ``dt``.
    """
    Bc = np.zeros((1, 5))
    Bc[0, 0] = dt
    Dc = np.zeros((1, 5))
    Dc[0, 0], Dc[0, 1] = -(gains.Kp + gains.Ki * dt), -gains.Kd
    return DiscreteSystem([[1.0]], Bc, [[-gains.Ki]], Dc, dt)


def lqr_system(controller):
    """An :class:`controllers.lqr.LqrController` as a discrete system ``y -> u``.

    The current-form Kalman filter predicted with the controller's own input:
    ``x_hat = x_bar + L (y - C x_bar)``, ``u = -K x_hat``, ``x_bar+ = Ad x_hat + Bd u``, so
    ``x_bar+ = (Ad - Bd K)(I - L C) x_bar + (Ad - Bd K) L y`` and
    ``u = -K (I - L C) x_bar - K L y``. Without integral action (the default); the
    feed-forward is zero at rest.

    Returns
    -------
    DiscreteSystem
        ``nx`` states, 5 inputs, 1 output, sample time ``controller.dt``.

    Raises
    ------
    ValueError
        For a controller with integral action.
    """
    if controller.integral:
        raise ValueError("lqr_system: integral action is not supported (build the LQR with integral=False)")
    Ad, Bd, L, C = controller._Ad, controller._Bd, controller._L, controller._C
    K = controller.K_[None, :]
    closed = Ad - Bd @ K
    I_LC = np.eye(Ad.shape[0]) - L @ C
    return DiscreteSystem(closed @ I_LC, closed @ L, -K @ I_LC, -K @ L, controller.dt)


def lq_preview_system(controller):
    """A :class:`controllers.lq_preview.LqPreviewController` as a discrete system ``y -> u``.

    Its law is ``u = -Kx x_hat - Ku u_prev + u_ref``: a static gain on the lifted state
    ``[x_hat, u_prev]`` (as the LQR's on ``x_hat``) plus ``u_ref``, the reference's part, a
    linear function of the reference alone (previewed or held) and zero at rest: feed-forward,
    outside the loop, so the preview does not change the margins. With the current-form
    Kalman filter predicted with the controller's own input (``x_hat = x_bar + L (y - C x_bar)``,
    ``x_bar+ = Ad x_hat + Bd u``, ``u_prev+ = u``) the state ``[x_bar, u_prev]`` gives
    ``u = -Kx (I - L C) x_bar - Ku u_prev - Kx L y``.

    Returns
    -------
    DiscreteSystem
        ``nx + 1`` states, 5 inputs, 1 output, sample time ``controller.dt``.
    """
    Ad, Bd, L, C = controller._Ad, controller._Bd[:, None], controller._L, controller._C
    d = controller.design_
    Kx, Ku = d.Kx[None, :], float(d.Ku)
    n = Ad.shape[0]
    I_LC = np.eye(n) - L @ C
    Cu = np.hstack([-Kx @ I_LC, [[-Ku]]])            # u = Cu [x_bar; u_prev] + Du y
    Du = -Kx @ L
    A = np.vstack([np.hstack([Ad @ I_LC, np.zeros((n, 1))]) + Bd @ Cu, Cu])
    B = np.vstack([Ad @ L + Bd @ Du, Du])
    return DiscreteSystem(A, B, Cu, Du, controller.dt)


#: Controller name -> its linear form ``controller -> DiscreteSystem`` (``y`` (5) -> ``u``).
#: The LQ controllers only: the sliding-mode laws (HSMC, NN-SMC, the proposed one) switch, and
#: NMPC's linear part is not defined apart from its constraints.
LINEAR_FORMS = {
    "pid": lambda controller: pid_system(controller.gains, controller.dt),
    "lqr": lqr_system,
    "lq-preview": lq_preview_system,
}

#: What of each linear controller's reference path the margins leave out (a column of
#: :func:`margins_table`): the loop is broken at the plant input at rest, so a path from the
#: reference alone is feed-forward and changes no margin.
REFERENCE_PATHS = {
    "pid": "the reference enters through the error (zero at rest)",
    "lqr": "none beyond the state error (zero at rest)",
    "lq-preview": "the previewed (or held) reference over the horizon: feed-forward, outside the loop; "
                  "the margins are the same with and without preview",
}


def linear_form(controller):
    """The linear form of ``controller`` (:data:`LINEAR_FORMS`), a :class:`DiscreteSystem` ``y -> u``.

    Raises
    ------
    ValueError
        For a controller without one.
    """
    try:
        build = LINEAR_FORMS[controller.name]
    except KeyError:
        raise ValueError(f"controller {controller.name!r} has no linear form here: must be one of "
                         f"{', '.join(LINEAR_FORMS)}") from None
    return build(controller)


def plant_system(params, dt: float) -> DiscreteSystem:
    """ZOH sampling of the linearization at rest of ``CraneModel(params)``: ``u -> y`` (5 outputs).

    The water drag has zero slope at rest: the flexible modes keep the structural damping
    ``c`` (a decay rate ``c / (2 m_e)``, 0.03 1/s at the defaults) and the extra modal damping
    ``modal_damping_ratio``.

    Parameters
    ----------
    params : ocp_crane.CraneParams
    dt : float
        Sample period [s].
    """
    from controllers.lqr import discretize
    from ocp_crane import CraneModel

    lin = CraneModel(params).linearize()
    Ad, Bd = discretize(lin.A, lin.B, dt)
    return DiscreteSystem(Ad, Bd, lin.C[:5], np.zeros((5, 1)), dt)


def loop_of(controller_system, plant, input_delay: int = 0) -> Loop:
    """The loop ``L(z) = -C(z) G(z)`` broken at the plant input, as one state space.

    Parameters
    ----------
    controller_system : DiscreteSystem or control.StateSpace
        ``y -> u`` (5 inputs, 1 output), e.g. :func:`pid_system`.
    plant : DiscreteSystem or control.StateSpace
        ``u -> y`` (1 input, 5 outputs), same sample time, e.g. :func:`plant_system`.
    input_delay : int
        Extra samples of delay at the plant input.

    Returns
    -------
    Loop
        States ``(x_plant, x_controller)``.
    """
    Ap, Bp, Cp, Dp = (np.asarray(m, dtype=float) for m in (plant.A, plant.B, plant.C, plant.D))
    Ac, Bc, Cc, Dc = (np.asarray(m, dtype=float) for m in (controller_system.A, controller_system.B,
                                                         controller_system.C, controller_system.D))
    dt = float(plant.dt)
    if not math.isclose(float(controller_system.dt), dt, rel_tol=1e-12):
        raise ValueError(f"loop_of: sample times differ: controller {controller_system.dt}, plant {dt}")
    if Bp.shape[1] != 1 or Cc.shape[0] != 1 or Cp.shape[0] != Bc.shape[1]:
        raise ValueError("loop_of: need a plant u -> y and a controller y -> u with one input u")
    n_p, n_c = Ap.shape[0], Ac.shape[0]
    A = np.zeros((n_p + n_c, n_p + n_c))
    A[:n_p, :n_p] = Ap
    A[n_p:, :n_p] = Bc @ Cp
    A[n_p:, n_p:] = Ac
    B = np.vstack([Bp, Bc @ Dp])
    C = -np.hstack([Dc @ Cp, Cc])
    D = float(-(Dc @ Dp)[0, 0])
    return Loop(A, B, C, D, dt).delayed(int(input_delay))


# -- frequency response --------------------------------------------------------------------
class _Response:
    """``L(z)`` at many ``z`` at once: ``A = Z T Z^H`` in complex Schur form (triangular ``T``),
    then one vectorized back substitution of ``(zI - T) x = Z^H B`` per block of ``z``."""

    def __init__(self, loop: Loop):
        import scipy.linalg

        self.n = loop.n_states
        if self.n:
            T, Z = scipy.linalg.schur(loop.A.astype(complex), output="complex")
            self.T, self.b, self.c = T, Z.conj().T @ loop.B[:, 0], loop.C[0] @ Z
        self.d = loop.D

    def __call__(self, z) -> np.ndarray:
        z = np.atleast_1d(np.asarray(z, dtype=complex))
        if self.n == 0:
            return np.full(z.shape, self.d, dtype=complex)
        out = np.empty(z.shape, dtype=complex)
        for start in range(0, z.size, 2048):
            out[start:start + 2048] = self._solve(z[start:start + 2048])
        return out

    def _solve(self, z):
        n, T = self.n, self.T
        x = np.empty((n, z.size), dtype=complex)  # one row per state: contiguous products
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for k in range(n - 1, -1, -1):
                x[k] = (self.b[k] + T[k, k + 1:] @ x[k + 1:]) / (z - T[k, k])
            return self.c @ x + self.d


def frequency_response(loop: Loop, omega) -> np.ndarray:
    """``L(e^{j w dt})`` at the frequencies ``omega`` [rad/s] (complex, same shape)."""
    w = np.asarray(omega, dtype=float)
    return _Response(loop)(np.exp(1j * w.ravel() * loop.dt)).reshape(w.shape)


def closed_loop_poles(loop: Loop, gain: float = 1.0) -> np.ndarray:
    """Eigenvalues of the closed loop with gain ``gain`` (:meth:`Loop.closed_loop_matrix`)."""
    return np.linalg.eigvals(loop.closed_loop_matrix(gain))


def _radius(loop: Loop, gain: float) -> float:
    return float(np.max(np.abs(closed_loop_poles(loop, gain)))) if loop.n_states else 0.0


def _is_stable(loop: Loop, gain: float) -> bool:
    return _radius(loop, gain) < 1.0 - STABILITY_TOLERANCE


def _wrap(deg):
    """Degrees wrapped to ``(-180, 180]``."""
    return 180.0 - np.mod(180.0 - np.asarray(deg, dtype=float), 360.0)


def _transmission_zeros(loop: Loop) -> np.ndarray:
    import scipy.linalg

    n = loop.n_states
    P = np.block([[loop.A, loop.B], [loop.C, np.array([[loop.D]])]])
    E = np.zeros_like(P)
    E[:n, :n] = np.eye(n)
    with np.errstate(divide="ignore", invalid="ignore"):
        zs = scipy.linalg.eigvals(P, E)
    return zs[np.isfinite(zs)]


def _grid(loop: Loop, uniform: int = 2000, logarithmic: int = 500) -> np.ndarray:
    """Angles ``theta = w dt`` in ``[THETA_MIN, pi]``: ``uniform`` evenly spaced, ``logarithmic``
    log-spaced, and dense near every lightly damped pole, zero and closed-loop pole:
    ``theta_p +- d 10^(-2..2)`` with ``d < 0.01`` its distance from the unit circle (the
    half-width of its resonance)."""
    theta = [np.linspace(0.0, np.pi, uniform + 1)[1:], np.geomspace(THETA_MIN, np.pi, logarithmic + 1)]
    points = np.concatenate([np.linalg.eigvals(loop.A) if loop.n_states else np.zeros(0),
                             _transmission_zeros(loop), closed_loop_poles(loop) if loop.n_states else np.zeros(0)])
    steps = np.geomspace(1e-2, 1e2, 33)
    for p in points[np.isfinite(points) & (np.abs(points) > 0)]:
        d = abs(1.0 - abs(p))
        if d < 0.01:
            t0, d = abs(np.angle(p)), max(d, 1e-10)
            theta += [t0 + d * steps, t0 - d * steps, [t0]]
    theta = np.concatenate(theta)
    return np.unique(theta[(theta >= THETA_MIN) & (theta <= np.pi)])


def frequency_grid(loop: Loop, *, uniform: int = 2000, logarithmic: int = 500) -> np.ndarray:
    """The search's frequencies [rad/s] in ``[THETA_MIN / dt, pi / dt]``: ``uniform`` evenly and
    ``logarithmic`` log-spaced ones, and dense at every lightly damped pole, zero and closed-loop
    pole (for plots that must show the resonances: fewer evenly spaced ones will do)."""
    with one_thread():
        return _grid(loop, uniform, logarithmic) / loop.dt


def _bisect(f, a: float, b: float, fa: float, points: int = 32) -> float:
    """A root of ``f`` in ``[a, b]`` with ``sign f(a) = sign fa != sign f(b)``, to the last bit.

    Bisection that cuts into ``points + 1`` parts per step: ``f`` is evaluated at the ``points``
    inner points at once (vectorized) and the first part whose ends differ in sign is kept.
    """
    for _ in range(60):
        inner = np.linspace(a, b, points + 2)[1:-1]
        inner = inner[(inner > a) & (inner < b)]
        if inner.size == 0:  # the bracket is two neighbouring floats
            break
        values = np.asarray(f(inner), dtype=float)
        if np.any(values == 0):
            return float(inner[np.flatnonzero(values == 0)[0]])
        flipped = np.sign(values) != np.sign(fa)
        if flipped.any():
            j = int(np.argmax(flipped))  # the first inner point past the sign change
            b = float(inner[j])
            if j > 0:
                a, fa = float(inner[j - 1]), values[j - 1]
        else:
            a, fa = float(inner[-1]), values[-1]
    return 0.5 * (a + b)


def _crossings(loop: Loop) -> list[Crossing]:
    """Every checked gain and phase crossing of ``L`` in ``(0, pi/dt]``."""
    response = _Response(loop)
    dt = loop.dt
    theta = _grid(loop)
    with np.errstate(divide="ignore", invalid="ignore"):
        Lg = response(np.exp(1j * theta))
        logmag = np.log(np.abs(Lg))
    out = []

    def at(t):
        return response(np.exp(1j * np.asarray(t, dtype=float)))

    def crossing(kind, t):
        v = complex(at(t)[0])
        return Crossing(kind, float(t / dt), float(abs(v)), float(np.degrees(np.angle(v))))

    finite = np.isfinite(Lg[:-1]) & np.isfinite(Lg[1:])
    gain_brackets = finite & (np.sign(logmag[:-1]) != np.sign(logmag[1:])) & (logmag[:-1] != 0)
    phase_brackets = finite & (np.sign(Lg.imag[:-1]) != np.sign(Lg.imag[1:])) & (Lg.imag[:-1] != 0) & \
        ((Lg.real[:-1] < 0) | (Lg.real[1:] < 0))
    for i in np.flatnonzero(gain_brackets):
        c = crossing("gain", _bisect(lambda s: np.log(np.abs(at(s))), theta[i], theta[i + 1], logmag[i]))
        if c.residual <= CROSSING_TOLERANCE:
            out.append(c)
    for i in np.flatnonzero(phase_brackets):
        c = crossing("phase", _bisect(lambda s: at(s).imag, theta[i], theta[i + 1], Lg[i].imag))
        if c.residual <= CROSSING_TOLERANCE:  # a bracket around a pole is no crossing
            out.append(c)
    # z = -1: L is real there (a real system); a phase crossing when it is negative
    last = complex(at(np.pi)[0])
    if np.isfinite(last) and last.real < 0 and not any(c.kind == "phase" and c.frequency == np.pi / dt for c in out):
        out.append(Crossing("phase", float(np.pi / dt), float(abs(last)), 180.0))
    return sorted(out, key=lambda c: (c.frequency, c.kind))


def margins_of(loop: Loop, *, delays: bool = True) -> Margins:
    """The margins of a loop (:func:`loop_of`), computed and confirmed (module docstring).

    Parameters
    ----------
    loop : Loop
    delays : bool
        Also measure :attr:`Margins.delay_margin_samples` on loops augmented with delay states.
    """
    with one_thread():  # small matrices: threads only add overhead (and bits would follow their count)
        return _margins_of(loop, delays)


def _margins_of(loop: Loop, delays: bool) -> Margins:
    crossings = _crossings(loop)
    radius = _radius(loop, 1.0)
    stable = radius < 1.0 - STABILITY_TOLERANCE
    # stability changes only at the candidate gains 1/|L| of the phase crossings
    cands = sorted({1.0 / c.magnitude for c in crossings if c.kind == "phase" and c.magnitude > 0})
    edges = [0.0] + cands + [math.inf]
    probes = [_probe(lo, hi) for lo, hi in zip(edges[:-1], edges[1:])]
    status = [_is_stable(loop, k) for k in probes]
    intervals = _merge([(lo, hi) for (lo, hi), s in zip(zip(edges[:-1], edges[1:]), status) if s])
    confirmed = _scan_agrees(loop, edges, status)
    gm, gm_low, gm_w = math.nan, math.nan, math.nan
    if stable:
        holding = next(((lo, hi) for lo, hi in intervals if lo < 1.0 < hi), None)
        if holding is None:  # k = 1 sits on a candidate: marginal in the eigenvalues' eyes
            holding = (1.0, 1.0)
        gm_low, gm = holding
        for g, expect_below in ((gm, True), (gm_low, False)):
            if 0 < g < math.inf:
                eps = _confirm_step(g, cands)
                below, above = _is_stable(loop, g * (1 - eps)), _is_stable(loop, g * (1 + eps))
                confirmed &= (below, above) == ((True, False) if expect_below else (False, True))
        if math.isfinite(gm):
            gm_w = min((c.frequency for c in crossings if c.kind == "phase" and c.magnitude > 0
                        and math.isclose(1.0 / c.magnitude, gm, rel_tol=1e-12)), default=math.nan)
    gains = [c for c in crossings if c.kind == "gain"]
    if gains:
        pms = [float(_wrap(c.phase + 180.0)) for c in gains]
        i = int(np.argmin(np.abs(pms)))
        pm, w_c = pms[i], gains[i].frequency
        taus = [math.radians(float(np.mod(c.phase + 180.0, 360.0))) / c.frequency for c in gains]
        tau = min(taus)
    else:
        pm, w_c, tau = math.inf, math.nan, math.inf
    if not stable:  # a margin of an unstable loop is no margin: stable_gains says what would do
        pm, w_c, gm, gm_low, tau = math.nan, math.nan, math.nan, math.nan, math.nan
    n_delay = _delay_samples(loop, tau) if (delays and stable) else math.nan
    return Margins(stable=stable, spectral_radius=radius, gain_margin=gm, gain_margin_frequency=gm_w,
                   gain_margin_low=gm_low, phase_margin=pm, crossover=w_c, delay_margin=tau,
                   delay_margin_samples=n_delay, stable_gains=tuple(intervals), crossings=tuple(crossings),
                   confirmed=bool(confirmed))


def _probe(lo: float, hi: float) -> float:
    """A gain inside ``(lo, hi)``: the geometric middle (half / twice an open end)."""
    if lo == 0.0:
        return hi / 2 if math.isfinite(hi) else 1.0
    if not math.isfinite(hi):
        return 2 * lo
    return math.sqrt(lo * hi)


def _merge(intervals):
    out = []
    for lo, hi in intervals:
        if out and out[-1][1] == lo:
            out[-1] = (out[-1][0], hi)
        else:
            out.append((lo, hi))
    return out


def _confirm_step(g: float, cands) -> float:
    """``eps`` of the confirmation gains: small, and never past a neighbouring candidate."""
    others = [abs(math.log(c / g)) for c in cands if not math.isclose(c, g, rel_tol=1e-12)]
    return min(CONFIRM_STEP, 0.25 * min(others)) if others else CONFIRM_STEP


def _scan_agrees(loop: Loop, edges, status) -> bool:
    """Stability at 41 gains in ``[1e-3, 1e3]`` equals that of the candidate interval holding each."""
    for k in np.geomspace(1e-3, 1e3, 41):
        j = int(np.searchsorted(edges, k)) - 1
        lo, hi = edges[j], edges[j + 1]
        if (lo > 0 and math.isclose(k, lo, rel_tol=1e-6)) or (math.isfinite(hi) and math.isclose(k, hi, rel_tol=1e-6)):
            continue
        if _is_stable(loop, float(k)) != status[j]:
            return False
    return True


def _delay_samples(loop: Loop, tau: float) -> float:
    """Smallest integer input delay [samples] whose closed loop is unstable (``inf``: none)."""
    limit = MAX_DELAY_SAMPLES if not math.isfinite(tau) else min(MAX_DELAY_SAMPLES, math.ceil(tau / loop.dt) + 5)
    for n in range(1, limit + 1):
        if not _is_stable(loop.delayed(n), 1.0):
            return float(n)
    return math.inf


def loop_margins(controller_system, plant, *, input_delay: int = 0, delays: bool = True) -> Margins:
    """Margins of ``L(z) = -C(z) G(z)``, the loop broken at the plant input (:func:`loop_of`).

    Parameters
    ----------
    controller_system : DiscreteSystem or control.StateSpace
        ``y -> u`` (5 inputs, 1 output), e.g. :func:`pid_system`.
    plant : DiscreteSystem or control.StateSpace
        ``u -> y`` (1 input, 5 outputs), e.g. :func:`plant_system`; same sample time.
    input_delay : int
        Samples of input delay inside the loop (the margins are then beyond it).
    delays : bool
        Also measure the integer delay margin (:attr:`Margins.delay_margin_samples`).

    Returns
    -------
    Margins
    """
    return margins_of(loop_of(controller_system, plant, input_delay), delays=delays)


# -- the table -----------------------------------------------------------------------------
#: The (design model, plant) pairs of :func:`margins_table`: label -> (design changes, plant changes)
#: applied to :class:`~ocp_crane.CraneParams`.
MARGIN_CASES = {
    "nominal (faithful)": ({}, {}),
    "nominal (consistent)": ({"model": "consistent"}, {"model": "consistent"}),
    "faithful design, consistent plant": ({}, {"model": "consistent"}),
    "consistent design, faithful plant": ({"model": "consistent"}, {}),
    "1-mode design, 8-mode plant": ({"n_modes": 1}, {"n_modes": 8}),
    "2-mode design, 8-mode plant": ({"n_modes": 2}, {"n_modes": 8}),
    "4-mode design, 8-mode plant": ({}, {"n_modes": 8}),
}
#: The damping axis: the plant's extra modal damping ratio ``zeta`` on every flexible mode
#: (:attr:`ocp_crane.CraneParams.modal_damping_ratio`), the design keeping none.
DAMPING_CASES = {
    f"{variant}, plant ζ = {100 * z:g} %": (({"model": variant} if variant == "consistent" else {}),
                                             dict({"modal_damping_ratio": z},
                                                  **({"model": variant} if variant == "consistent" else {})))
    for variant in ("faithful", "consistent") for z in (0.001, 0.005, 0.02)
}


@dataclass(frozen=True, eq=False)
class MarginCase:
    """One controller on one (design model, plant) pair with an input delay: its loop and margins.

    Attributes
    ----------
    controller, case : str
        Controller name and case label.
    design, plant : ocp_crane.CraneParams
    input_delay : int
        Samples of input delay inside the loop.
    loop : Loop
        The controller around the plant.
    margins : Margins
        Of ``loop``.
    design_margins : Margins
        The same controller (and delay) around its own design model.
    """

    controller: str
    case: str
    design: object
    plant: object
    input_delay: int
    loop: Loop
    margins: Margins
    design_margins: Margins

    def row(self) -> dict:
        """The :func:`margins_table` row."""
        return {"controller": self.controller, "case": self.case, "design": describe(self.design),
                "plant": describe(self.plant), "input_delay": self.input_delay, **margins_row(self.margins),
                "phase_margin_loss": self.design_margins.phase_margin - self.margins.phase_margin,
                "reference_path": REFERENCE_PATHS.get(self.controller, "")}


def margin_cases(controllers=("pid", "lqr"), cases=None, *, dt: float = 0.1, input_delays=(0, 1),
                 delays: bool = True) -> list[MarginCase]:
    """Every controller x case x input delay of :func:`margins_table`, with its loop (for figures).

    Parameters as :func:`margins_table`.
    """
    from controllers import make_controller
    from ocp_crane import CraneParams

    unknown = [c for c in controllers if c not in LINEAR_FORMS]
    if unknown:
        raise ValueError(f"controller {unknown[0]!r} has no linear form here: must be one of "
                         f"{', '.join(LINEAR_FORMS)}")
    for n in input_delays:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 0 <= n <= MAX_DELAY_SAMPLES:
            raise ValueError(f"input_delays: {n!r} is not allowed: must be an integer number of samples in "
                             f"[0, {MAX_DELAY_SAMPLES}]")
    cases = cases if cases is not None else {**MARGIN_CASES, **DAMPING_CASES}
    plants, systems, out = {}, {}, []  # each linearization and each controller once

    def plant_of(params):
        if params not in plants:
            plants[params] = plant_system(params, dt)
        return plants[params]

    for name in controllers:
        for label, (design_change, plant_change) in cases.items():
            design = replace(CraneParams(), **design_change)
            plant = replace(CraneParams(), **plant_change)
            if (name, design) not in systems:
                systems[name, design] = linear_form(make_controller(name, design_params=design, dt=dt))
            system = systems[name, design]
            for n in input_delays:
                loop = loop_of(system, plant_of(plant), int(n))
                on_plant = margins_of(loop, delays=delays)
                on_design = on_plant if design == plant else loop_margins(system, plant_of(design),
                                                                          input_delay=int(n), delays=False)
                out.append(MarginCase(name, label, design, plant, int(n), loop, on_plant, on_design))
    return out


def margins_table(controllers=("pid", "lqr"), cases=None, *, dt: float = 0.1, input_delays=(0, 1),
                  delays: bool = True):
    """Margins of each linear controller for each (design model, plant) pair and input delay.

    Parameters
    ----------
    controllers : sequence of str
        Names in :data:`LINEAR_FORMS`, built with :func:`controllers.make_controller` and their
        default gains.
    cases : dict, optional
        Label -> (design changes, plant changes) applied to :class:`~ocp_crane.CraneParams`
        (default :data:`MARGIN_CASES` and :data:`DAMPING_CASES`).
    dt : float
        Sample period [s].
    input_delays : sequence of int
        Samples of input delay inside the loop (each a row).
    delays : bool
        Measure the integer delay margins (the slowest part).

    Returns
    -------
    pandas.DataFrame
        One row per controller, case and input delay (units in :data:`MARGIN_UNITS`):
        ``controller, case, design, plant, input_delay, stable, spectral_radius, gain_margin,
        gain_margin_db, gain_margin_frequency, gain_margin_low, phase_margin, crossover,
        delay_margin`` (from the crossings), ``delay_margin_samples`` (from eigenvalues),
        ``stable_gains, crossings, confirmed``, ``phase_margin_loss``: the phase margin on the
        design model minus that on the plant (same delay), and ``reference_path``: what of the
        reference path is feed-forward and outside the margins (:data:`REFERENCE_PATHS`).
    """
    import pandas as pd

    return pd.DataFrame([c.row() for c in margin_cases(controllers, cases, dt=dt, input_delays=input_delays,
                                                        delays=delays)])


#: The unit of every :func:`margins_table` column (``""``: a name or a flag, ``"-"``: a ratio).
MARGIN_UNITS = {"controller": "", "case": "", "design": "", "plant": "", "input_delay": "samples", "stable": "",
                "spectral_radius": "-", "gain_margin": "-", "gain_margin_db": "dB", "gain_margin_frequency": "rad/s",
                "gain_margin_low": "-", "phase_margin": "deg", "crossover": "rad/s", "delay_margin": "s",
                "delay_margin_samples": "samples", "stable_gains": "-", "crossings": "", "confirmed": "",
                "phase_margin_loss": "deg", "reference_path": ""}


def margins_row(m: Margins) -> dict:
    """The margin columns of one :func:`margins_table` row."""
    return {"stable": m.stable, "spectral_radius": m.spectral_radius, "gain_margin": m.gain_margin,
            "gain_margin_db": m.gain_margin_db, "gain_margin_frequency": m.gain_margin_frequency,
            "gain_margin_low": m.gain_margin_low, "phase_margin": m.phase_margin, "crossover": m.crossover,
            "delay_margin": m.delay_margin, "delay_margin_samples": m.delay_margin_samples,
            "stable_gains": _intervals_text(m.stable_gains),
            "crossings": len(m.crossings), "confirmed": m.confirmed}


def _intervals_text(intervals) -> str:
    return " ∪ ".join(f"({lo:.4g}, {hi:.4g})" for lo, hi in intervals) or "none"


def describe(params) -> str:
    """``"faithful, 4 modes"`` (``, ζ = 0.5 %`` with extra modal damping)."""
    text = f"{params.model}, {params.n_modes} modes"
    if params.modal_damping_ratio:
        text += f", ζ = {100 * params.modal_damping_ratio:g} %"
    return text

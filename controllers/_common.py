"""Helpers shared by the controllers: gain checks, saturations, the acceleration estimate,
the clamped integrator, the ZOH discretization and the steady-state Kalman design."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ocp_crane import checks

__all__ = ["checked_preview", "check_gains", "finite_tuple", "hard_sat", "AccelerationEstimate", "design_params_or_default",
           "ClampedIntegrator", "discretize", "KalmanDesign", "steady_state_kalman"]


def checked_preview(controller, reference) -> np.ndarray:
    """A copy of the whole reference ``(K+1, B, 3)`` handed to ``preview_reference``, checked
    against the controller's batch (:class:`~controllers.base.ControllerError` naming it otherwise)."""
    from .base import ControllerError

    R = np.asarray(reference, dtype=float)
    if R.ndim != 3 or R.shape[1:] != (controller.batch_size_, 3):
        raise ControllerError(f"{controller.name}: previewed reference has shape {R.shape}, expected "
                              f"(K+1, {controller.batch_size_}, 3)")
    return R.copy()


def check_gains(obj, *, positive=(), non_negative=(), finite=(), choices=None) -> None:
    """Check the fields of a frozen gains dataclass in its ``__post_init__``.

    Parameters
    ----------
    obj : dataclass instance
        The gains object being constructed.
    positive, non_negative, finite : iterable of str
        Field names that must be finite and ``> 0``, finite and ``>= 0``, or just finite;
        every one at most :data:`ocp_crane.checks.MAX_MAGNITUDE` (1e12) in magnitude.
        Python and numpy numbers are accepted (numpy ones are stored as ``float``).
    choices : dict of str to tuple, optional
        Field names whose value must be one of the given tuple; ``(True, False)`` means a
        boolean (a string such as ``"no"`` or the number 1 is refused).

    Raises
    ------
    ValueError
        Naming the class, the field, the value and the allowed range.
    """
    cls = type(obj).__name__
    for group, lo, strict in ((positive, 0.0, True), (non_negative, 0.0, False), (finite, None, False)):
        for name in group:
            value = getattr(obj, name)
            v = checks.real(cls, name, value, lo=lo, lo_strict=strict)
            if type(value) not in (int, float):  # numpy numbers; Python ones kept (config hashes)
                object.__setattr__(obj, name, v)
    for name, allowed in (choices or {}).items():
        value = getattr(obj, name)
        if tuple(allowed) == (True, False):
            object.__setattr__(obj, name, checks.boolean(cls, name, value))
        elif not isinstance(value, str) or value not in allowed:
            raise ValueError(f"{cls}.{name} = {checks.show(value)} is not allowed: must be one of {allowed}")
    known = {f.name for f in fields(obj)}
    unknown = set(positive) | set(non_negative) | set(finite) | set(choices or {})
    if not unknown <= known:  # a programming error in this package, not user input
        raise TypeError(f"{cls}: check_gains names unknown fields {sorted(unknown - known)}")


def hard_sat(r):
    """The boundary-layer saturation ``clip(r, -1, 1)``."""
    return np.clip(r, -1.0, 1.0)


def finite_tuple(obj, name: str, *, length: int | None = None, positive: bool = False) -> None:
    """Check that field ``name`` of ``obj`` is a sequence of finite numbers; store it as a tuple of floats.

    Parameters
    ----------
    length : int, optional
        Required length (default: at least 1).
    positive : bool
        Every value must be ``> 0``.

    Raises
    ------
    ValueError
        Naming the class, the field and what is allowed.
    """
    cls = type(obj).__name__
    value = getattr(obj, name)
    rule = (f"{length}" if length else "at least 1") + " finite values" + (" > 0" if positive else "") \
        + f" of magnitude <= {checks.MAX_MAGNITUDE:g}"
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or (
            len(value) != length if length else len(value) < 1):
        raise ValueError(f"{cls}.{name} = {checks.show(value)} is not allowed: need {rule}")
    try:
        out = tuple(checks.real(cls, name, v, lo=0.0 if positive else None, lo_strict=True) for v in value)
    except ValueError:
        raise ValueError(f"{cls}.{name} = {checks.show(value)} is not allowed: need {rule}") from None
    object.__setattr__(obj, name, out)


def design_params_or_default(design_params):
    """``design_params``, or the default :class:`~ocp_crane.CraneParams` when ``None``."""
    from ocp_crane import CraneParams

    if design_params is None:
        return CraneParams()
    if not isinstance(design_params, CraneParams):
        raise ValueError(f"design_params = {design_params!r} is not allowed: must be a CraneParams or None")
    return design_params


class AccelerationEstimate:
    """Trolley acceleration from the measured velocity (docs/decisions.md#measurements), batch-first.

    ``a_k = a_{k-1} + (1 - exp(-dt/tau)) ((x'_k - x'_{k-1})/dt - a_{k-1})``: a backward
    difference of ``x'`` through a first-order low-pass filter (exact discretization of
    ``tau a' + a = raw`` for a raw value held over the period). At the first sample there
    is no previous velocity: the raw difference is 0 and ``a_0 = 0``.

    Parameters
    ----------
    dt : float
        Sample period [s].
    tau : float
        Filter time constant [s] (default 0.5 s).
    """

    def __init__(self, dt: float, tau: float = 0.5):
        if not (math.isfinite(tau) and tau > 0):
            raise ValueError(f"tau = {tau!r} is not allowed: must be finite and > 0")
        self.dt = float(dt)
        self.tau = float(tau)
        self.gain = 1.0 - math.exp(-self.dt / self.tau)
        self.reset(1)

    def reset(self, batch_size: int) -> None:
        """Zero the filter for ``batch_size`` runs."""
        self.a_ = np.zeros(batch_size)
        self.v_prev_ = None

    def update(self, v: np.ndarray) -> np.ndarray:
        """Feed the velocity ``x'`` (B,) [m/s] of this sample; return the estimate (B,) [m/s^2]."""
        raw = np.zeros_like(v) if self.v_prev_ is None else (v - self.v_prev_) / self.dt
        self.a_ = self.a_ + self.gain * (raw - self.a_)
        self.v_prev_ = v.copy()
        return self.a_


class ClampedIntegrator:
    """``int e dt`` for an input ``u = u_rest - gain int e dt``, with clamping anti-windup.

    The rectangle rule including the current sample: ``I_k = I_{k-1} + e_k dt``. With
    clamping, ``I_k = I_{k-1}`` (held) at a sample where the trial input
    ``u_rest - gain I_k`` exceeds a bound and the error would drive it further out
    (``e < 0`` above ``u_max``, ``e > 0`` below ``u_min``; ``gain >= 0``). Batch-first.

    Parameters
    ----------
    dt : float
        Sample period [s].
    u_min, u_max : float
        Input bounds [N].
    clamp : bool
        Apply the anti-windup (off: a plain integrator).
    """

    def __init__(self, dt: float, u_min: float, u_max: float, *, clamp: bool = True):
        self.dt = float(dt)
        self.u_min = float(u_min)
        self.u_max = float(u_max)
        self.clamp = bool(clamp)
        self.reset(1)

    def reset(self, batch_size: int) -> None:
        """Zero the integral for ``batch_size`` runs."""
        self.value_ = np.zeros(batch_size)

    def update(self, e: np.ndarray, u_rest: np.ndarray, gain: float) -> np.ndarray:
        """Integrate the error ``e`` (B,); return the new integral (B,) (a fresh array).

        ``u_rest`` (B,) [N] is the input without the integral term, ``gain`` >= 0 the
        integral gain [N per unit of the integral].
        """
        trial = self.value_ + e * self.dt
        if self.clamp:
            u_try = u_rest - gain * trial
            # nothing to hold while every trial input is inside the bounds (two reductions; a NaN
            # fails them and takes the full test, where it holds nothing)
            if not (np.minimum.reduce(u_try) >= self.u_min and np.maximum.reduce(u_try) <= self.u_max):
                frozen = ((u_try > self.u_max) & (e < 0)) | ((u_try < self.u_min) & (e > 0))
                np.copyto(trial, self.value_, where=frozen)
        self.value_ = trial
        return trial


def discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization ``(Ad, Bd)`` of ``x' = A x + B u`` over ``dt`` [s]."""
    import scipy.linalg

    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n:]


@dataclass(frozen=True, eq=False)
class KalmanDesign:
    """A current-form steady-state Kalman filter on a ZOH-discretized linear model.

    ``x_hat = x_pred + L (y - C x_pred)``, ``x_pred' = Ad x_hat + Bd u``.

    Attributes
    ----------
    Ad : ndarray, shape (nx, nx)
    Bd : ndarray, shape (nx, 1)
        Input matrix for ``u`` [N].
    C : ndarray, shape (5, nx)
        Measurement matrix (:data:`ocp_crane.MEASUREMENT_LABELS`).
    L : ndarray, shape (nx, 5)
        Steady-state (current-form) Kalman gain.
    """

    Ad: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    L: np.ndarray


def steady_state_kalman(lin, dt: float, *, force_std: float, load_force_std: float,
                        measurement_std) -> KalmanDesign:
    """The steady-state Kalman filter of a design model's linearization.

    Process noise: a trolley force of standard deviation ``force_std`` [N] and a uniform
    load on the cable of ``load_force_std`` [N] (through ``lin.Bd``, held over a sample),
    plus ``1e-8`` on every state; measurement noise ``measurement_std`` (5,).

    Parameters
    ----------
    lin : ocp_crane.LinearizedModel
        The linearization (at rest) of the design model.
    dt : float
        Sample period [s].
    force_std, load_force_std : float
        Process-noise standard deviations [N].
    measurement_std : sequence of 5 floats
        Measurement-noise standard deviations of ``x, x', w(L), w_t(L), w_y(L)``.

    Returns
    -------
    KalmanDesign
    """
    import scipy.linalg

    Ad, Bd = discretize(lin.A, lin.B, dt)
    _, Gd = discretize(lin.A, lin.Bd, dt)  # (nx, 2): trolley force, load on the cable
    C = lin.C[:5]
    nx = Ad.shape[0]
    Qn = Gd @ np.diag([force_std ** 2, load_force_std ** 2]) @ Gd.T + 1e-8 * np.eye(nx)
    Rn = np.diag(np.square(np.asarray(measurement_std, dtype=float)))
    Pp = scipy.linalg.solve_discrete_are(Ad.T, C.T, Qn, Rn)
    L = Pp @ C.T @ np.linalg.inv(C @ Pp @ C.T + Rn)
    return KalmanDesign(Ad=Ad, Bd=Bd, C=C, L=L)

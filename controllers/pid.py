"""PID on the trolley position error, derivative on measurement, clamping anti-windup."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._common import ClampedIntegrator, check_gains
from .base import Controller
from .search import Choice, SearchSpace, Tunable

__all__ = ["PidGains", "PidController"]

#: Rigid-body mass of the tuning rule, m_t + m_r at the defaults [kg].
_TUNING_MASS = 150.0
#: Closed-loop bandwidth of the tuning rule [rad/s].
_TUNING_OMEGA = 1.0


@dataclass(frozen=True, kw_only=True)
class PidGains:
    """PID gains on ``e1 = x - x_d``.

    The paper publishes none. Rule: place the three closed-loop poles of the rigid trolley
    (``M x'' = u``, ``M = m_t + m_r = 150 kg``) at ``s = -omega``, ``omega = 1 rad/s``
    (a quarter of the first flexible mode, 3.7 rad/s): ``M (s + omega)^3 = M s^3 + Kd s^2
    + Kp s + Ki``, so ``Kp = 3 M omega^2 = 450 N/m``, ``Ki = M omega^3 = 150 N/(m s)``,
    ``Kd = 3 M omega = 450 N s/m``. Use :meth:`from_bandwidth` for another ``omega``.

    Parameters
    ----------
    Kp : float
        Proportional gain [N/m].
    Ki : float
        Integral gain [N/(m s)].
    Kd : float
        Derivative gain [N s/m].
    anti_windup : bool
        Clamp the integrator while the input is saturated in the direction the error
        pushes it (on by default, docs/decisions.md#pid).
    derivative : {"measurement", "error"}
        ``"measurement"``: ``-Kd x'`` (no reference in the D term); ``"error"``:
        ``-Kd (x' - x_d')``.
    """

    Kp: float = 3 * _TUNING_MASS * _TUNING_OMEGA ** 2
    Ki: float = _TUNING_MASS * _TUNING_OMEGA ** 3
    Kd: float = 3 * _TUNING_MASS * _TUNING_OMEGA
    anti_windup: bool = True
    derivative: str = "measurement"

    def __post_init__(self):
        check_gains(self, non_negative=("Kp", "Ki", "Kd"),
                    choices={"anti_windup": (True, False), "derivative": ("measurement", "error")})

    @classmethod
    def from_bandwidth(cls, omega: float, mass: float = _TUNING_MASS, **options) -> "PidGains":
        """Gains placing a triple pole at ``-omega`` [rad/s] for a rigid ``mass`` [kg]."""
        if not (np.isfinite(omega) and omega > 0):
            raise ValueError(f"omega = {omega!r} is not allowed: must be finite and > 0")
        return cls(Kp=3 * mass * omega ** 2, Ki=mass * omega ** 3, Kd=3 * mass * omega, **options)

    @classmethod
    def from_poles(cls, omega: float, zeta: float = 1.0, pole_ratio: float = 1.0, mass: float = _TUNING_MASS,
                   **options) -> "PidGains":
        """Gains placing the rigid loop's poles at ``s^2 + 2 zeta omega s + omega^2`` and ``s = -pole_ratio omega``.

        ``M (s + a w)(s^2 + 2 z w s + w^2) = M s^3 + Kd s^2 + Kp s + Ki`` gives ``Kd = M w (a + 2 z)``,
        ``Kp = M w^2 (1 + 2 a z)``, ``Ki = M a w^3``. Every stable third-order loop is one
        ``(omega, zeta, pole_ratio)``, so the three gains reach every stable ratio;
        ``zeta = pole_ratio = 1`` is the triple pole of :meth:`from_bandwidth`.

        Parameters
        ----------
        omega : float
            Natural frequency of the pair [rad/s], > 0.
        zeta : float
            Damping ratio of the pair [-], > 0 (> 1: two real poles).
        pole_ratio : float
            The real pole over ``omega`` [-], > 0.
        mass : float
            Rigid mass of the rule [kg].
        **options
            ``anti_windup``, ``derivative``.
        """
        for name, v in (("omega", omega), ("zeta", zeta), ("pole_ratio", pole_ratio)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r} is not allowed: must be finite and > 0")
        a, z, w = pole_ratio, zeta, omega
        return cls(Kp=mass * w ** 2 * (1 + 2 * a * z), Ki=mass * a * w ** 3, Kd=mass * w * (a + 2 * z), **options)


class PidController(Controller):
    """``u = -Kp e1 - Ki int e1 dt - Kd x'`` (derivative on measurement), ``e1 = x - x_d``.

    The integral uses the rectangle rule including the current sample. With anti-windup
    the integral holds its value at a sample where the unclipped input exceeds a bound
    and the error would drive it further out.

    Parameters
    ----------
    gains : PidGains, optional
        Default ``PidGains()``.
    design_params : CraneParams, optional
        Unused (PID is not model-based); accepted for a uniform interface.
    dt, u_min, u_max : float
        Sample period [s] and input bounds [N].
    """

    name = "pid"
    signal_names = ("p", "i", "d", "int_e1")
    gains_type = PidGains
    #: Tuned through the closed-loop poles (:meth:`PidGains.from_poles`): the three gains at
    #: every stable ratio, the defaults' triple pole at the origin, and the two modes.
    search_space = SearchSpace(PidGains, (
        # a quarter of the default's 1 rad/s ... 4 rad/s, just above the first flexible mode
        # (3.7 rad/s): faster than that the rigid-trolley rule no longer describes the loop
        Tunable("omega", 0.25, 4.0, log=True, unit="rad/s"),
        # a lightly damped pair (about 50 % overshoot) ... two real poles 34x apart
        Tunable("zeta", 0.2, 3.0, log=True),
        # the real (integral) pole a decade either side of the pair
        Tunable("pole_ratio", 0.1, 10.0, log=True),
        Choice("anti_windup", (True, False)),
        Choice("derivative", ("measurement", "error"))),
        builder="from_poles",
        default={"omega": _TUNING_OMEGA, "zeta": 1.0, "pole_ratio": 1.0, "anti_windup": True,
                 "derivative": "measurement"})

    def __init__(self, *, gains: PidGains | None = None, design_params=None, dt: float = 0.1,
                 u_min: float = -200.0, u_max: float = 200.0):
        super().__init__(gains=gains, design_params=design_params, dt=dt, u_min=u_min, u_max=u_max)
        self._integrator = ClampedIntegrator(self.dt, self.u_min, self.u_max, clamp=self.gains.anti_windup)

    @property
    def int_e1_(self) -> np.ndarray:
        """``int e1 dt`` so far, shape (B,) [m s]."""
        return self._integrator.value_

    def _reset(self, rngs):
        self._integrator.reset(len(rngs))

    def _step(self, t, y, r):
        g = self.gains
        # the input and the signals are rows of one fresh block: one finiteness sum (_finite_total)
        self._block = block = np.empty((5, y.shape[0]))
        u, p, i, d, integral = block
        e1 = y[:, 0] - r[:, 0]
        v = y[:, 1] if g.derivative == "measurement" else y[:, 1] - r[:, 1]
        np.multiply(-g.Kp, e1, out=p)
        np.multiply(-g.Kd, v, out=d)
        integral[...] = self._integrator.update(e1, p + d, g.Ki)
        np.multiply(-g.Ki, integral, out=i)
        np.add(np.add(p, i, out=u), d, out=u)  # (p + i) + d
        return u, {"p": p, "i": i, "d": d, "int_e1": integral}

    def _finite_total(self, u_raw, signals):
        return np.add.reduce(self._block, axis=None)

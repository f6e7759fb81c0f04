"""Real-time and actuator effects as wrappers: any controller, the same contract.

A wrapper is itself a :class:`~controllers.base.Controller`: it steps the controller it wraps
at every sample and decides what reaches the plant. The closed loop needs no change::

    from controllers.realtime import with_actuation
    ctrl = with_actuation(make_controller("nmpc", dt=0.1), latency="measured", input_delay=1)

========================  ===================================================================
wrapper                   what reaches the plant at sample ``k``
========================  ===================================================================
:class:`Latency`          the input computed at ``k`` if its computation delay is at most
                          ``dt`` (deadline met), else the previously applied input (missed)
:class:`InputDelay`       the input computed ``n`` samples earlier (0 N before the first ``n``)
:class:`RateLimit`        the input moved towards the computed one by at most ``rate dt``
:class:`FirstOrderLag`    the actuator's force, a first-order lag of time constant ``tau``
                          behind the input handed to it
:class:`Quantizer`        (on the measurement side) the controller sees each measurement
                          rounded to its sensor's resolution (an encoder's count)
========================  ===================================================================

Each wrapper passes the wrapped controller's signals through and adds ``u_controller`` (the
innermost controller's own unclipped input) and its own signals. ``info["u_raw"]`` is what
the wrapper hands on (the delayed or held raw input, the rate-limited input), so the
saturation of the applied input stays visible.
"""

from __future__ import annotations

import math

import numpy as np

from .base import Controller

__all__ = ["ControllerWrapper", "Latency", "InputDelay", "RateLimit", "FirstOrderLag", "Quantizer", "with_actuation",
           "LATENCY_MODES"]

#: The string values of ``latency`` (a number of seconds is the third form).
LATENCY_MODES = ("none", "measured")


class ControllerWrapper(Controller):
    """Base of the wrappers: forwards reset, preview and unknown attributes to ``inner``.

    Parameters
    ----------
    inner : Controller
        The wrapped controller; its period and bounds are the wrapper's.
    """

    own_signals: tuple[str, ...] = ()

    def __init__(self, inner: Controller):
        if not isinstance(inner, Controller):
            raise ValueError(f"inner = {inner!r} is not allowed: must be a Controller")
        super().__init__(dt=inner.dt, u_min=inner.u_min, u_max=inner.u_max)
        self.inner = inner
        self.name = inner.name  # results and tables keep the controller's name
        self.gains, self.design_params = inner.gains, inner.design_params  # the base class set None
        extra = () if "u_controller" in inner.signal_names else ("u_controller",)
        self.signal_names = tuple(inner.signal_names) + extra + self.own_signals

    def __getattr__(self, attr):
        # only called for attributes the wrapper lacks: the wrapped controller's gains, theta_, ...
        if attr == "inner" or attr.startswith("__"):
            raise AttributeError(attr)
        return getattr(self.inner, attr)

    def reset(self, *, seed=None, batch_size=None) -> None:
        self.inner.reset(seed=seed, batch_size=batch_size)
        super().reset(seed=seed, batch_size=batch_size)

    def preview_reference(self, reference: np.ndarray) -> None:
        self.inner.preview_reference(reference)

    def _inner_step(self, t, y, r) -> tuple[np.ndarray, dict, float]:
        """Step ``inner``: its unclipped input (B,), its signals (with ``u_controller``), its time [s]."""
        _, info = self.inner.step(t, y, r)
        signals = {k: v for k, v in info.items() if k not in ("u_raw", "compute_time")}
        signals.setdefault("u_controller", info["u_raw"])
        return np.asarray(info["u_raw"], dtype=float), signals, float(info["compute_time"])

    def __repr__(self):
        return f"{type(self).__name__}({self.inner!r})"


class Latency(ControllerWrapper):
    """Apply each input after its computation delay; a missed deadline holds the previous input.

    At sample ``t_k`` the wrapped controller computes ``u_k`` from ``y_k``, which takes
    ``d_k`` seconds (``"measured"``: its measured compute time per run, the batch step's time
    divided by ``B``; a number: that fixed delay). The deadline is the next sample:

    - ``d_k <= dt``: ``u_k`` is applied over ``[t_k, t_k + dt)``. The plant's zero-order hold
      has one value per period, so a delay shorter than the period is not resolved; wrap in
      :class:`InputDelay` with one sample for the bound in which every input waits for the
      next sample.
    - ``d_k > dt``: the deadline is missed, the previously applied input is held over the
      period and ``u_k`` is dropped (the next sample's computation supersedes it). The
      controller still advances its own state as if ``u_k`` had been applied, as a real
      controller that is not told would.

    Parameters
    ----------
    inner : Controller
        The wrapped controller.
    latency : {"none", "measured"} or float
        ``"none"``: every input applied (the measured delays and deadline misses only recorded);
        ``"measured"``; or a fixed delay [s], finite and ``>= 0``.

    Notes
    -----
    Signals: ``deadline_miss`` (1 where ``d_k > dt``), ``delay`` (``d_k`` [s]). Before the
    first applied input the held input is 0 N (rest). With ``"measured"`` the results depend
    on the machine and its load: run one run per batch (``B = 1``) for a faithful per-run
    time.
    """

    name = "latency"
    own_signals = ("deadline_miss", "delay")

    def __init__(self, inner: Controller, *, latency="measured"):
        super().__init__(inner)
        self.latency = check_latency(latency)

    def _reset(self, rngs):
        self.u_applied_ = np.zeros(len(rngs))  # raw input last handed on (0 N: rest)

    def _step(self, t, y, r):
        u, signals, elapsed = self._inner_step(t, y, r)
        B = len(u)
        delay = elapsed / B if isinstance(self.latency, str) else self.latency
        late = delay > self.dt
        if late and self.latency != "none":
            u = self.u_applied_.copy()
        self.u_applied_ = u
        signals["deadline_miss"] = np.full(B, float(late))
        signals["delay"] = np.full(B, delay)
        return u, signals

    def __repr__(self):
        return f"Latency({self.inner!r}, latency={self.latency!r})"


class InputDelay(ControllerWrapper):
    """Apply the input computed ``samples`` periods earlier (a transport delay of ``samples dt``).

    Parameters
    ----------
    inner : Controller
        The wrapped controller.
    samples : int
        Delay in samples, ``>= 0`` (0 passes the input through). Before the first delayed
        input arrives the plant gets 0 N (rest).
    """

    name = "input_delay"

    def __init__(self, inner: Controller, *, samples: int = 1):
        super().__init__(inner)
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or not 0 <= samples <= 1000:
            raise ValueError(f"samples = {samples!r} is not allowed: must be an integer in [0, 1000]")
        self.samples = int(samples)

    def _reset(self, rngs):
        self.queue_ = np.zeros((self.samples, len(rngs)))  # oldest first

    def _step(self, t, y, r):
        u, signals, _ = self._inner_step(t, y, r)
        if self.samples == 0:
            return u, signals
        out = self.queue_[0].copy()
        self.queue_ = np.vstack([self.queue_[1:], u[None]])
        return out, signals

    def __repr__(self):
        return f"InputDelay({self.inner!r}, samples={self.samples})"


class RateLimit(ControllerWrapper):
    """An actuator whose input moves by at most ``rate`` [N/s]: ``|u_k - u_{k-1}| <= rate dt``.

    Parameters
    ----------
    inner : Controller
        The wrapped controller.
    rate : float
        Largest input rate [N/s], finite and ``> 0``. The input starts from 0 N.

    Notes
    -----
    Signal ``rate_limited`` (1 where the limit bound the step). Where it does not, the
    wrapped raw input is handed on unchanged (so a clip at the bounds is still seen).
    """

    name = "rate_limit"
    own_signals = ("rate_limited",)

    def __init__(self, inner: Controller, *, rate: float):
        super().__init__(inner)
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"rate = {rate!r} is not allowed: must be finite and > 0 [N/s]")
        self.rate = float(rate)

    def _reset(self, rngs):
        self.u_prev_ = np.zeros(len(rngs))

    def _step(self, t, y, r):
        raw, signals, _ = self._inner_step(t, y, r)
        target = np.clip(raw, self.u_min, self.u_max)
        step = self.rate * self.dt
        applied = self.u_prev_ + np.clip(target - self.u_prev_, -step, step)
        limited = applied != target
        self.u_prev_ = applied
        signals["rate_limited"] = limited.astype(float)
        return np.where(limited, applied, raw), signals

    def __repr__(self):
        return f"RateLimit({self.inner!r}, rate={self.rate})"


class FirstOrderLag(ControllerWrapper):
    """An actuator whose force follows the input handed to it with a first-order lag.

    ``tau f' + f = u``, sampled at the controller period: with the input ``u_k`` handed on
    at ``t_k`` and held, the lag's exact response at the next sample is
    ``f_{k+1} = a f_k + (1 - a) u_k``, ``a = exp(-dt / tau)``. The plant holds one value per
    period, so it gets ``f_k`` over ``[t_k, t_k + dt)``: the force the actuator has reached
    when the period starts (the exponential inside the period is not resolved; the lag then
    adds, beside ``tau``, the half-period of the hold that every input has anyway). The force
    starts at 0 N (rest).

    Parameters
    ----------
    inner : Controller
        The wrapped controller.
    tau : float
        Time constant [s], finite and ``> 0``.

    Notes
    -----
    Signal ``actuator_force`` (``f_k`` [N]). The raw input handed on is the force, which the
    lag keeps within the bounds: behind a lag the clip is never active, and the controller's
    own unclipped input is the ``u_controller`` signal.
    """

    name = "first_order_lag"
    own_signals = ("actuator_force",)

    def __init__(self, inner: Controller, *, tau: float):
        super().__init__(inner)
        if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not (math.isfinite(tau) and tau > 0):
            raise ValueError(f"tau = {tau!r} is not allowed: must be finite and > 0 [s]")
        self.tau = float(tau)
        self.pole = math.exp(-self.dt / self.tau)

    def _reset(self, rngs):
        self.force_ = np.zeros(len(rngs))

    def _step(self, t, y, r):
        raw, signals, _ = self._inner_step(t, y, r)
        applied = self.force_
        # the actuator's input is what the bounds let through: a lag does not store a clipped excess
        self.force_ = self.pole * applied + (1.0 - self.pole) * np.clip(raw, self.u_min, self.u_max)
        signals["actuator_force"] = applied.copy()
        return applied.copy(), signals

    def __repr__(self):
        return f"FirstOrderLag({self.inner!r}, tau={self.tau})"


class Quantizer(ControllerWrapper):
    """The controller sees each measurement rounded to its sensor's resolution.

    ``y_i -> q_i round(y_i / q_i)`` (to the nearest level, halves to even) for every channel
    with ``q_i > 0``; a channel with ``q_i = 0`` passes unchanged. An encoder on the trolley's
    drive is the first channel. Applied after the sensor noise of the closed loop (the noise
    is analogue, the count is taken of the noisy signal).

    Parameters
    ----------
    inner : Controller
        The wrapped controller.
    steps : tuple of 5 float
        Resolution of ``x`` [m], ``x'`` [m/s], ``w(L)`` [m], ``w_t(L)`` [m/s], ``w_y(L)`` [-]
        (:data:`ocp_crane.MEASUREMENT_LABELS`), each finite and ``>= 0``.
    """

    name = "quantizer"

    def __init__(self, inner: Controller, *, steps):
        super().__init__(inner)
        self.steps = check_quantization(steps)
        self._q = np.array(self.steps)

    def _reset(self, rngs):
        pass

    def _step(self, t, y, r):
        q = self._q
        y = np.asarray(y, dtype=float)
        levels = np.round(y / np.where(q > 0, q, 1.0)) * q
        u, signals, _ = self._inner_step(t, np.where(q > 0, levels, y), r)
        return u, signals

    def __repr__(self):
        return f"Quantizer({self.inner!r}, steps={self.steps})"


def check_quantization(steps) -> tuple:
    """``steps`` checked: 5 finite resolutions ``>= 0`` (:class:`Quantizer`), as a tuple of float."""
    try:
        out = tuple(float(v) for v in steps)
    except (TypeError, ValueError):
        out = ()
    if len(out) != 5 or not all(math.isfinite(v) and v >= 0 for v in out):
        raise ValueError(f"quantization = {steps!r} is not allowed: must be 5 finite resolutions >= 0 "
                         "(x [m], x' [m/s], w(L) [m], w_t(L) [m/s], w_y(L) [-])")
    return out


def check_latency(latency):
    """``latency`` checked: ``"none"``, ``"measured"`` or a float of seconds (finite, ``>= 0``)."""
    if isinstance(latency, str):
        if latency not in LATENCY_MODES:
            raise ValueError(f"latency = {latency!r} is not allowed: must be one of {LATENCY_MODES} "
                             "or a number of seconds >= 0")
        return latency
    if isinstance(latency, bool) or not isinstance(latency, (int, float, np.floating)) \
            or not (math.isfinite(latency) and latency >= 0):
        raise ValueError(f"latency = {latency!r} is not allowed: must be one of {LATENCY_MODES} "
                         "or a finite number of seconds >= 0")
    return float(latency)


def with_actuation(controller: Controller, *, latency="none", input_delay: int = 0,
                   rate_limit: float | None = None, lag: float | None = None,
                   quantization=None) -> Controller:
    """``controller`` wrapped for computation latency, an input delay, an actuator and a quantizer.

    Order from the controller out: :class:`Quantizer` (the sensors, on the measurement side),
    :class:`Latency` (the computation), :class:`InputDelay` (the transport), :class:`RateLimit`
    then :class:`FirstOrderLag` (the actuator: its command moves at a bounded rate, its force
    lags the command). Options at their defaults add no wrapper, so the defaults return
    ``controller`` itself.

    Parameters
    ----------
    controller : Controller
    latency : {"none", "measured"} or float
        See :class:`Latency` (``"none"``: no wrapper).
    input_delay : int
        Samples, see :class:`InputDelay` (0: no wrapper).
    rate_limit : float, optional
        [N/s], see :class:`RateLimit` (``None``: no wrapper).
    lag : float, optional
        Time constant [s], see :class:`FirstOrderLag` (``None``: no wrapper).
    quantization : tuple of 5 float, optional
        Resolutions, see :class:`Quantizer` (``None``: no wrapper).
    """
    latency = check_latency(latency)
    if quantization is not None:
        controller = Quantizer(controller, steps=quantization)
    if latency != "none":
        controller = Latency(controller, latency=latency)
    if input_delay:
        controller = InputDelay(controller, samples=input_delay)
    if rate_limit is not None:
        controller = RateLimit(controller, rate=rate_limit)
    if lag is not None:
        controller = FirstOrderLag(controller, tau=lag)
    return controller

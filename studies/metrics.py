"""Performance metrics (docs/decisions.md#metric-definitions): pure functions ``Result -> float``.

Every metric is computed on the samples at the controller rate, ``t_k = k dt``,
``k = 0..K``. ``e = x - x_d`` is the tracking error. The *applied* inputs are ``u_0..u_{K-1}``
(``u_K`` is computed but never applied). Each docstring states the unit and the window.

The step-response metrics (settling, rise, overshoot, max error after settling) measure
the reference's **last move**, from ``t_m`` (its start) to the end of the run: its start
``t_m``, start value ``x_0`` and target ``x_f`` come from ``result.meta["move"]`` (the
runner writes them from the scenario's reference) or, failing that, from the sampled
reference (see :func:`last_move`). The band of a settling time is relative to the move's
size ``|x_f - x_0|``.

Undefined values are explicit: a run that never enters its band for good has settling
time ``inf``; a window with no samples gives ``nan`` (said in each docstring).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .result import Result

__all__ = ["mse", "max_error", "max_error_settled", "settling_time", "settling_time_5", "rise_time",
           "overshoot", "chattering_energy", "total_variation", "control_energy", "tip_peak", "tip_rms",
           "saturation_fraction", "compute_time_mean", "compute_time_max", "iae", "itae",
           "steady_state_error", "steady_state_rms", "peak_time", "residual_sway", "sway_after_move", "SWAY_DELAY", "time_at_bound",
           "input_rate", "deadline_miss_fraction", "excess_mse", "STEADY_WINDOW", "BOUND_TOLERANCE",
           "last_move", "Metric", "METRICS", "evaluate"]

#: Length [s] of the final window of the steady-state metrics (the last 2 s of the run).
STEADY_WINDOW = 2.0
#: Delay [s] after the last move's start at which :func:`sway_after_move`'s window opens (an
#: operator waiting 5 s after a 1.2 m move, about three periods of the 0.6 Hz pendulum mode).
SWAY_DELAY = 5.0
#: ``eps`` of :func:`time_at_bound` as a fraction of the input half-range ``(u_max - u_min) / 2``.
BOUND_TOLERANCE = 1e-3


# -- windows ----------------------------------------------------------------------
def _window(result: Result, start: float, end: float | None) -> np.ndarray:
    t = result.time
    stop = np.inf if end is None else end
    return (t >= start - 1e-9) & (t <= stop + 1e-9)


def last_move(result: Result) -> tuple[float, float, float]:
    """``(t_m, x_0, x_f)``: start time [s], start and target [m] of the reference's last move.

    From ``result.move`` (or ``result.meta["move"] = {"time", "start", "target"}``) when
    present (``start = None`` means the trolley's position at ``t_m``). Otherwise from the sampled ``x_d``: the last
    block of consecutive samples where ``x_d`` changes; a single jump at sample ``j`` starts at
    ``t_j`` (a step), a longer block at the sample before it (a smooth move). With no change at
    all the move is a step at ``t = 0`` from the trolley's initial position.
    """
    xf = float(result.reference[-1, 0])
    move = result.meta.get("move") if result.meta else None
    if result.move is not None:
        move = {"time": result.move.time, "start": result.move.start, "target": result.move.target}
    if move is not None:
        tm = float(move["time"])
        x0 = move.get("start")
        if x0 is None:
            k = int(np.searchsorted(result.time, tm - 1e-9))
            x0 = float(result.position[min(k, len(result.time) - 1)])
        return tm, float(x0), float(move.get("target", xf))
    xd = result.reference[:, 0]
    changed = np.flatnonzero(np.abs(np.diff(xd)) > 1e-12) + 1  # samples j with x_d[j] != x_d[j-1]
    if changed.size == 0:
        return float(result.time[0]), float(result.position[0]), xf
    j_end = changed[-1]
    in_block = set(changed.tolist())
    j = j_end
    while j - 1 in in_block:
        j -= 1
    k = j if j == j_end else j - 1
    return float(result.time[k]), float(xd[j - 1]), xf


# -- tracking ---------------------------------------------------------------------
def mse(result: Result, *, start: float = 0.0, end: float | None = None) -> float:
    """Mean squared tracking error ``mean(e_k^2)`` [m^2].

    Window: samples with ``start <= t_k <= end`` (default: the whole run, ``k = 0..K``);
    ``nan`` if the window is empty.
    """
    w = _window(result, start, end)
    return float(np.mean(result.error[w] ** 2)) if w.any() else math.nan


def max_error(result: Result, *, start: float = 0.0, end: float | None = None) -> float:
    """Largest tracking error ``max |e_k|`` [m].

    Window: ``start <= t_k <= end`` (default: the whole run; on a step at ``t = 0`` this is
    the step size). ``nan`` if the window is empty. On one window, ``mse <= max_error^2``.
    """
    w = _window(result, start, end)
    return float(np.max(np.abs(result.error[w]))) if w.any() else math.nan

def iae(result: Result, *, start: float = 0.0, end: float | None = None) -> float:
    """Integral of the absolute error ``dt sum_k |e_k|`` [m s] (rectangle rule on the samples).

    Window: samples with ``start <= t_k <= end`` (default: the whole run, ``k = 0..K``);
    ``nan`` if the window is empty.
    """
    w = _window(result, start, end)
    return float(result.dt * np.sum(np.abs(result.error[w]))) if w.any() else math.nan


def itae(result: Result, *, start: float = 0.0, end: float | None = None) -> float:
    """Integral of the time-weighted absolute error ``dt sum_k (t_k - start) |e_k|`` [m s²].

    Window as :func:`iae` (default: the whole run, time counted from ``t = 0``). Late errors
    weigh more: a controller that settles and stays settled has a small ITAE.
    """
    w = _window(result, start, end)
    if not w.any():
        return math.nan
    return float(result.dt * np.sum((result.time[w] - start) * np.abs(result.error[w])))


def _steady(result: Result, window: float) -> np.ndarray:
    if not (isinstance(window, (int, float)) and math.isfinite(window) and window > 0):
        raise ValueError(f"window = {window!r} is not allowed: must be finite and > 0 [s]")
    return result.error[_window(result, float(result.time[-1]) - window, None)]


def steady_state_error(result: Result, *, window: float = STEADY_WINDOW) -> float:
    """Steady-state error ``|mean_k e_k|`` [m] over the final window.

    Window: the last ``window`` seconds, ``T - window <= t_k <= T`` (default 2 s,
    :data:`STEADY_WINDOW`). A bias that survives to the end of the run; oscillation around the
    target averages out (see :func:`steady_state_rms`).
    """
    return float(abs(np.mean(_steady(result, window))))


def steady_state_rms(result: Result, *, window: float = STEADY_WINDOW) -> float:
    """RMS tracking error ``sqrt(mean_k e_k^2)`` [m] over the final window (as
    :func:`steady_state_error`): bias and residual oscillation together."""
    return float(np.sqrt(np.mean(_steady(result, window) ** 2)))


def settling_time(result: Result, *, band: float = 0.02) -> float:
    """Settling time [s]: from ``t_m`` to the first sample after which ``|x - x_f|`` stays
    within ``band |x_f - x_0|`` up to the end of the run.

    Window: the last move, ``t_m <= t_k <= T``. Sampled (a multiple of ``dt``); ``0`` if the
    trolley is inside the band from ``t_m`` on; ``inf`` if the last sample is outside (it never
    settles within the run). Always ``<= T - t_m`` otherwise.
    """
    if not (isinstance(band, (int, float)) and 0 < band < 1):
        raise ValueError(f"band = {band!r} is not allowed: must be in (0, 1)")
    tm, x0, xf = last_move(result)
    k0 = int(np.searchsorted(result.time, tm - 1e-9))
    tol = band * abs(xf - x0) if xf != x0 else band * max(abs(xf), 1e-12)
    outside = np.abs(result.position[k0:] - xf) > tol
    if not outside.any():
        return 0.0
    last_out = int(np.flatnonzero(outside)[-1])
    if last_out == outside.size - 1:
        return math.inf
    return float(result.time[k0 + last_out + 1] - tm)


def settling_time_5(result: Result) -> float:
    """5 % settling time [s]: :func:`settling_time` with ``band = 0.05`` (same window)."""
    return settling_time(result, band=0.05)


def max_error_settled(result: Result, *, band: float = 0.02) -> float:
    """Largest tracking error after settling, ``max |e_k|`` [m].

    Window: ``t_m + T_s <= t_k <= T`` with ``T_s`` the ``band`` settling time; ``nan`` when the
    run never settles (no window).
    """
    ts = settling_time(result, band=band)
    if not math.isfinite(ts):
        return math.nan
    return max_error(result, start=last_move(result)[0] + ts)


def _crossing(t, x, level, sign):
    """First time ``sign * (x - level) >= 0``, linearly interpolated between samples."""
    above = sign * (x - level) >= 0
    if not above.any():
        return math.inf
    k = int(np.argmax(above))
    if k == 0:
        return float(t[0])
    x1, x2 = x[k - 1], x[k]
    return float(t[k - 1] + (level - x1) / (x2 - x1) * (t[k] - t[k - 1]))


def rise_time(result: Result, *, low: float = 0.1, high: float = 0.9) -> float:
    """10-90 % rise time [s]: from the first crossing of ``x_0 + low (x_f - x_0)`` to the first
    crossing of ``x_0 + high (x_f - x_0)``, linearly interpolated between samples.

    Window: the last move, ``t_m <= t_k <= T``. ``inf`` if the high level is never reached,
    ``nan`` for a move of size zero.
    """
    tm, x0, xf = last_move(result)
    if xf == x0:
        return math.nan
    k0 = int(np.searchsorted(result.time, tm - 1e-9))
    t, x, sign = result.time[k0:], result.position[k0:], math.copysign(1.0, xf - x0)
    t_lo = _crossing(t, x, x0 + low * (xf - x0), sign)
    t_hi = _crossing(t, x, x0 + high * (xf - x0), sign)
    return t_hi - t_lo if math.isfinite(t_hi) else math.inf


def overshoot(result: Result) -> float:
    """Overshoot [%]: ``100 max(0, max_k sign(x_f - x_0) (x_k - x_f)) / |x_f - x_0|``.

    Window: the last move, ``t_m <= t_k <= T``. ``nan`` for a move of size zero.
    """
    tm, x0, xf = last_move(result)
    if xf == x0:
        return math.nan
    k0 = int(np.searchsorted(result.time, tm - 1e-9))
    over = math.copysign(1.0, xf - x0) * (result.position[k0:] - xf)
    return float(100.0 * max(0.0, float(over.max())) / abs(xf - x0))

def peak_time(result: Result) -> float:
    """Peak time [s]: from ``t_m`` to the first sample where ``sign(x_f - x_0) x_k`` is largest.

    Window: the last move, ``t_m <= t_k <= T``. With overshoot this is the first overshoot peak;
    a response that creeps up monotonically peaks at the end of the run. ``nan`` for a move of
    size zero.
    """
    tm, x0, xf = last_move(result)
    if xf == x0:
        return math.nan
    k0 = int(np.searchsorted(result.time, tm - 1e-9))
    x = math.copysign(1.0, xf - x0) * result.position[k0:]
    return float(result.time[k0 + int(np.argmax(x))] - tm)


def residual_sway(result: Result, *, band: float = 0.02) -> float:
    """Residual sway [m]: largest tip deflection ``max_k |w(L, t_k)|`` once the trolley has arrived.

    Window: ``t_m + T_s <= t_k <= T`` with ``T_s`` the ``band`` settling time of the trolley
    (:func:`settling_time`): the swing of the load that the operator still has to wait out
    after the trolley is in its band. ``nan`` when the trolley never settles (no window).
    """
    ts = settling_time(result, band=band)
    if not math.isfinite(ts):
        return math.nan
    w = _window(result, last_move(result)[0] + ts, None)
    return float(np.max(np.abs(result.tip_deflection[w])))


def sway_after_move(result: Result, *, delay: float | None = None) -> float:
    """RMS tip deflection [m] over a fixed window after the move: ``sqrt(mean_k w(L, t_k)^2)``.

    Window: ``t_m + delay <= t_k <= T`` (``t_m`` the last move's start, ``delay``
    :data:`SWAY_DELAY` by default): fixed in time, unlike :func:`residual_sway`'s, so the
    hindsight frontier (:class:`ocp_crane.ocp.FrontierOcp`) bounds the same sum. ``nan`` when the
    window has no samples.
    """
    delay = SWAY_DELAY if delay is None else delay
    w = _window(result, last_move(result)[0] + delay, None)
    if not np.any(w):
        return math.nan
    return float(np.sqrt(np.mean(result.tip_deflection[w] ** 2)))


# -- input ------------------------------------------------------------------------
def _applied(result: Result) -> np.ndarray:
    return result.inputs[:-1] if len(result.inputs) > 1 else result.inputs


def chattering_energy(result: Result) -> float:
    """Chattering energy ``sum_k (u_k - u_{k-1})^2 / dt`` [N^2/s] of the applied input.

    Window: applied inputs ``u_0..u_{K-1}``, differences ``k = 1..K-1`` (the first input is not
    counted as a jump from zero).
    """
    u = _applied(result)
    return float(np.sum(np.diff(u) ** 2) / result.dt) if u.size > 1 else 0.0


def total_variation(result: Result) -> float:
    """Total variation ``sum_k |u_k - u_{k-1}|`` [N] of the applied input (window as
    :func:`chattering_energy`)."""
    u = _applied(result)
    return float(np.sum(np.abs(np.diff(u))))


def control_energy(result: Result) -> float:
    """Control energy ``int u^2 dt = dt sum_k u_k^2`` [N^2 s], exact for the zero-order hold.

    Window: applied inputs ``u_0..u_{K-1}`` (``[0, T)``).
    """
    return float(result.dt * np.sum(_applied(result) ** 2))


def saturation_fraction(result: Result) -> float:
    """Fraction [-] of the applied samples at which the clip was active.

    Saturated: the controller's unclipped ``u_raw`` lies outside ``[u_min, u_max]``
    (``result.u_min, result.u_max``: the controller's bounds). Window: ``u_0..u_{K-1}``.
    Without ``u_raw``: samples where ``|u|`` reaches a bound.
    """
    lo, hi = result.u_min, result.u_max
    n = max(len(result.inputs) - 1, 1)
    raw = result.signals.get("u_raw")
    v = (raw if raw is not None else result.inputs)[:n]
    sat = (v > hi) | (v < lo) if raw is not None else (v >= hi) | (v <= lo)
    return float(np.mean(sat))

def time_at_bound(result: Result, *, eps: float | None = None) -> float:
    """Time [s] the applied input spends at a bound: ``dt * #{k : u_k >= u_max - eps or u_k <= u_min + eps}``.

    Window: applied inputs ``u_0..u_{K-1}`` (``[0, T)``). ``u_min, u_max`` are the controller's
    bounds (``result.u_min, result.u_max``); ``eps`` [N] defaults to :data:`BOUND_TOLERANCE`
    times the half-range ``(u_max - u_min) / 2`` (0.2 N for +-200 N), so an optimizer that
    stops a solver tolerance inside the bound counts as at the bound. Unlike
    :func:`saturation_fraction` (the clip was active), this counts an input that *chose* the bound.
    """
    lo, hi = result.u_min, result.u_max
    if eps is None:
        eps = BOUND_TOLERANCE * 0.5 * (hi - lo)
    if not (isinstance(eps, (int, float)) and math.isfinite(eps) and 0 <= eps < 0.5 * (hi - lo)):
        raise ValueError(f"eps = {eps!r} is not allowed: must be in [0, (u_max - u_min) / 2) [N]")
    u = _applied(result)
    return float(result.dt * np.count_nonzero((u >= hi - eps) | (u <= lo + eps)))


def input_rate(result: Result) -> float:
    """Largest input rate ``max_k |u_k - u_{k-1}| / dt`` [N/s] of the applied input.

    Window: applied inputs ``u_0..u_{K-1}``, differences ``k = 1..K-1`` (as
    :func:`chattering_energy`); ``0`` with fewer than two applied inputs.
    """
    u = _applied(result)
    return float(np.max(np.abs(np.diff(u))) / result.dt) if u.size > 1 else 0.0


# -- load -------------------------------------------------------------------------
def tip_peak(result: Result) -> float:
    """Peak tip deflection ``max_k |w(L, t_k)|`` [m]. Window: the whole run."""
    return float(np.max(np.abs(result.tip_deflection)))


def tip_rms(result: Result) -> float:
    """RMS tip deflection ``sqrt(mean_k w(L, t_k)^2)`` [m]. Window: the whole run."""
    return float(np.sqrt(np.mean(result.tip_deflection ** 2)))


# -- cost -------------------------------------------------------------------------
def compute_time_mean(result: Result) -> float:
    """Mean controller compute time per step and run [s]. Window: all samples ``k = 0..K``."""
    return float(np.mean(result.compute_time))


def compute_time_max(result: Result) -> float:
    """Largest controller compute time per step and run [s] (a batch step's time / B)."""
    return float(np.max(result.compute_time))

def deadline_miss_fraction(result: Result) -> float:
    """Fraction [-] of the samples whose controller compute time exceeds the period ``dt``.

    Window: all samples ``k = 0..K``. ``compute_time`` is per step and run (a batch step's time
    divided by ``B``); a sample without a time (``nan``) does not count as a miss. A wall-clock
    measurement: not reproducible bit for bit.
    """
    ct = np.asarray(result.compute_time, dtype=float)
    return float(np.count_nonzero(ct > result.dt) / ct.size) if ct.size else math.nan


# -- against the optimum --------------------------------------------------------------
def excess_mse(result: Result) -> float:
    """Excess MSE [-]: ``mse / mse_floor - 1``, how far the run is above the best any input can do.

    ``result.mse_floor`` [m²] is the smallest whole-run MSE any input within the bounds reaches
    on the same plant, reference and disturbance realization (:mod:`studies.analysis.floors`; the
    pipeline sets it when floors are requested). Window: the whole run, as :func:`mse`.
    ``nan`` without a floor.
    """
    floor = result.mse_floor
    if floor is None or not (math.isfinite(floor) and floor > 0):
        return math.nan
    return mse(result) / floor - 1.0


@dataclass(frozen=True)
class Metric:
    """A named metric: ``function(result) -> float``, its unit and a column label."""

    name: str
    function: Callable[[Result], float]
    unit: str
    label: str
    lower_is_better: bool = True

    def __call__(self, result: Result) -> float:
        return self.function(result)


#: All metrics, by column name (the runner's table has one column each).
#:
#: :meta hide-value:
METRICS: dict[str, Metric] = {m.name: m for m in (
    Metric("mse", mse, "m²", "MSE"),
    Metric("max_error", max_error, "m", "max |e|"),
    Metric("max_error_settled", max_error_settled, "m", "max |e| after 2 % settling"),
    Metric("settling_time", settling_time, "s", "2 % settling time"),
    Metric("settling_time_5", settling_time_5, "s", "5 % settling time"),
    Metric("rise_time", rise_time, "s", "rise time 10-90 %"),
    Metric("overshoot", overshoot, "%", "overshoot"),
    Metric("chattering_energy", chattering_energy, "N²/s", "chattering Σ(Δu)²/dt"),
    Metric("total_variation", total_variation, "N", "total variation Σ|Δu|"),
    Metric("control_energy", control_energy, "N² s", "control energy ∫u² dt"),
    Metric("tip_peak", tip_peak, "m", "peak |w(L)|"),
    Metric("tip_rms", tip_rms, "m", "RMS w(L)"),
    Metric("saturation_fraction", saturation_fraction, "-", "fraction clipped"),
    Metric("compute_time_mean", compute_time_mean, "s", "compute time / step"),
    Metric("compute_time_max", compute_time_max, "s", "max compute time / step"),
    Metric("iae", iae, "m s", "IAE ∫|e| dt"),
    Metric("itae", itae, "m s²", "ITAE ∫t|e| dt"),
    Metric("steady_state_error", steady_state_error, "m", "|mean e|, last 2 s"),
    Metric("steady_state_rms", steady_state_rms, "m", "RMS e, last 2 s"),
    Metric("peak_time", peak_time, "s", "peak time"),
    Metric("residual_sway", residual_sway, "m", "max |w(L)| after 2 % settling"),
    Metric("sway_after_move", sway_after_move, "m", "RMS w(L) from 5 s after the move"),
    Metric("time_at_bound", time_at_bound, "s", "time at the input bound"),
    Metric("input_rate", input_rate, "N/s", "max |Δu|/dt"),
    Metric("deadline_miss_fraction", deadline_miss_fraction, "-", "fraction of steps > dt"),
    Metric("excess_mse", excess_mse, "-", "MSE / floor - 1"),
)}


def evaluate(result: Result, metrics=None) -> dict[str, float]:
    """All (or the named) metrics of one run, ``{name: value}``.

    A metric that is undefined for the run (it raises ``ValueError`` or ``ArithmeticError``)
    is NaN; an unknown metric name raises.
    """
    names = list(METRICS) if metrics is None else list(metrics)
    unknown = [n for n in names if n not in METRICS]
    if unknown:
        raise ValueError(f"unknown metric(s) {unknown}: allowed are {', '.join(METRICS)}")
    return {n: _value(METRICS[n], result) for n in names}


def _value(metric: Metric, result: Result) -> float:
    try:
        return float(metric(result))
    except (ValueError, ArithmeticError):
        return math.nan


# -- limit cycles -----------------------------------------------------------------
#: Length of each window of the limit-cycle detector, a fraction of the applied inputs: the
#: last third ("late") is compared with the third before it ("middle").
LIMIT_CYCLE_WINDOW = 1 / 3
#: Share of the late window's variance (after its mean and trend) that a sinusoid at the
#: dominant frequency must explain to be an oscillation rather than noise [-].
LIMIT_CYCLE_TONAL = 0.5
#: Smallest late amplitude of an oscillation, a fraction of the input half-range ``(u_max - u_min) / 2``
#: (1 N for +-200 N) [-].
LIMIT_CYCLE_FLOOR = 0.005
#: An oscillation whose growth rate is above ``-LIMIT_CYCLE_DECAY`` [1/s] is sustained (or growing).
LIMIT_CYCLE_DECAY = 0.01
#: A disturbance channel with this share of its variance at the oscillation's frequency forces it [-].
LIMIT_CYCLE_FORCED = 0.1
#: At-bound fraction of the window from which a saturating oscillation is a limit cycle [-].
LIMIT_CYCLE_AT_BOUND = 0.2


@dataclass(frozen=True)
class Oscillation:
    """The dominant oscillation of a run's applied input, late against middle window.

    Attributes
    ----------
    frequency : float
        Dominant frequency of the late window that the disturbance does not force [Hz]
        (``nan``: none above the amplitude floor).
    amplitude_middle, amplitude_late : float
        Least-squares amplitude of a sinusoid at ``frequency`` in each window [N].
    growth : float
        ``ln(amplitude_late / amplitude_middle) / (t_late - t_middle)`` [1/s], the window
        centres ``t``: > 0 growing, about 0 sustained, < 0 decaying.
    tonal : float
        Share of the late window's variance explained by that sinusoid [-].
    tip_amplitude_late : float
        The tip deflection's amplitude at ``frequency`` in the late window [m].
    tip_growth : float
        Its growth rate between the windows [1/s].
    at_bound : float
        Fraction of the late window with the input at a bound [-].
    sustained : bool
        The spectral rule: a tonal, unforced oscillation above the floor that does not decay.
    saturating : bool
        The saturation rule: the input crosses the middle of its range at least ``min_crossings``
        times in the late window without decaying and sits at a bound at least
        ``LIMIT_CYCLE_AT_BOUND`` of it (bang-bang).
    rms : float
        RMS of the late window's input about its mean and trend, over the half-range [-].
    """

    frequency: float
    amplitude_middle: float
    amplitude_late: float
    growth: float
    tonal: float
    tip_amplitude_late: float
    tip_growth: float
    at_bound: float
    sustained: bool
    saturating: bool
    rms: float

    @property
    def limit_cycle(self) -> bool:
        """Either rule."""
        return self.sustained or self.saturating


_NO_OSCILLATION = dict(frequency=math.nan, amplitude_middle=0.0, amplitude_late=0.0, growth=math.nan, tonal=0.0,
                       tip_amplitude_late=0.0, tip_growth=math.nan)


def _detrended(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``x`` minus its least-squares mean and trend."""
    tc = t - t.mean()
    slope = float(np.dot(tc, x) / np.dot(tc, tc))
    return x - x.mean() - slope * tc


def _sine_fit(t: np.ndarray, x: np.ndarray, f: float, dt: float) -> tuple[float, float]:
    """Least-squares ``mean + trend + a cos + b sin`` at ``f`` [Hz]: ``(hypot(a, b), explained share)``.

    The share is the fraction of the variance left after mean and trend that the sinusoid
    removes. At the Nyquist frequency the sine column vanishes on the samples and is dropped.
    """
    r = _detrended(t, x)
    base = float(np.dot(r, r))
    if base == 0.0:
        return 0.0, 0.0
    ph = 2 * np.pi * f * (t - t[0])
    cols = [np.cos(ph)] if abs(f * dt - 0.5) < 1e-9 else [np.cos(ph), np.sin(ph)]
    # the sinusoid columns made orthogonal to mean and trend, then fitted to the residual
    ortho = [_detrended(t, c) for c in cols]
    G = np.array([[np.dot(a, b) for b in ortho] for a in ortho])
    rhs = np.array([np.dot(a, r) for a in ortho])
    try:
        coef = np.linalg.solve(G, rhs)
    except np.linalg.LinAlgError:
        return 0.0, 0.0
    explained = float(np.dot(coef, rhs))  # = |projection|^2
    return float(np.hypot(*coef)) if coef.size == 2 else float(abs(coef[0])), min(max(explained / base, 0.0), 1.0)


def _peaks(t: np.ndarray, x: np.ndarray, dt: float, f_min: float, count: int = 3) -> list[float]:
    """The ``count`` largest local maxima [Hz] of the Hann-windowed, 16x zero-padded
    periodogram of the detrended ``x``, at frequencies >= ``f_min``."""
    n = x.size
    pad = 16 * n
    power = np.abs(np.fft.rfft(_detrended(t, x) * np.hanning(n), pad)) ** 2
    freq = np.fft.rfftfreq(pad, dt)
    # a peak inside the band (its left neighbour too: the first bin would only be the leakage of
    # slower content); the Nyquist bin may be one
    inside = freq >= f_min
    left = np.r_[-1.0, power[:-1]]
    right = np.r_[power[1:], -1.0]
    local = np.flatnonzero(inside & np.r_[False, inside[:-1]] & (power > 0) & (power >= left) & (power >= right))
    order = local[np.argsort(-power[local], kind="stable")]
    return [float(freq[i]) for i in order[:count]]


def _forced(t: np.ndarray, disturbance: np.ndarray, f: float, resolution: float, dt: float) -> bool:
    """Does a disturbance channel carry a line within ``resolution`` of ``f`` [Hz]?"""
    for d in disturbance.T:
        if not np.any(d != d[0]):
            continue
        for g in np.linspace(f - resolution, f + resolution, 9):
            if 0 < g <= 0.5 / dt and _sine_fit(t, d, float(g), dt)[1] >= LIMIT_CYCLE_FORCED:
                return True
    return False


#: One analysis per run for the four limit-cycle metrics (default options), dropped with the run.
_OSCILLATIONS: "weakref.WeakKeyDictionary[Result, Oscillation | None]" = weakref.WeakKeyDictionary()


def oscillation(result: Result, *, window: float = LIMIT_CYCLE_WINDOW, bound_tol: float = 0.01,
                min_crossings: int = 6, persistence: float = 0.5) -> Oscillation | None:
    """The dominant oscillation of the applied input (:class:`Oscillation`), ``None`` for a window
    of fewer than 16 samples.

    Window: the applied inputs ``u_0..u_{K-1}``; "late" is their last ``window`` (a fraction),
    "middle" the same length before it. The dominant frequency is the largest of the three
    largest peaks (at least two periods per window) of the late window's periodogram that the
    disturbance (``result.disturbance``, both channels over both windows) does not force: a
    disturbance line within one frequency resolution (``1 / window length``) of it, explaining
    at least :data:`LIMIT_CYCLE_FORCED` of that channel's variance, makes a peak forced. Below
    the amplitude floor :data:`LIMIT_CYCLE_FLOOR` there is no oscillation (``frequency = nan``).

    ``sustained``: tonal (at least :data:`LIMIT_CYCLE_TONAL`), unforced, above the floor and a
    growth rate of at least ``-LIMIT_CYCLE_DECAY``. ``saturating`` (``bound_tol``,
    ``min_crossings``, ``persistence``): at a bound means ``u >= u_max - bound_tol (u_max -
    u_min)`` or the same at ``u_min``; the input crosses the middle of its late-window range,
    with a hysteresis of 5 % of ``u_max - u_min``, at least ``min_crossings`` times; the largest
    deviation from that middle in the window's last quarter is at least ``persistence`` times
    that in its first quarter; and it is at a bound at least :data:`LIMIT_CYCLE_AT_BOUND` of
    the window.
    """
    if not 0 < window <= 0.5:
        raise ValueError(f"window = {window!r} is not allowed: must be in (0, 0.5] (two windows fit)")
    default = (window, bound_tol, min_crossings, persistence) == (LIMIT_CYCLE_WINDOW, 0.01, 6, 0.5)
    if default and result in _OSCILLATIONS:  # the four limit-cycle metrics share one analysis
        return _OSCILLATIONS[result]
    found = _oscillation(result, window, bound_tol, min_crossings, persistence)
    if default:
        _OSCILLATIONS[result] = found
    return found


def _oscillation(result, window, bound_tol, min_crossings, persistence):
    u = _applied(result)
    n = int(round(window * u.size))
    if n < 16 or 2 * n > u.size:
        return None
    dt = result.dt
    t = result.time[:u.size]
    late, middle = slice(u.size - n, u.size), slice(u.size - 2 * n, u.size - n)
    half = 0.5 * (result.u_max - result.u_min)
    tl, tm = t[late], t[middle]
    rms = float(np.sqrt(np.mean(_detrended(tl, u[late]) ** 2))) / half
    span = 2 * half
    w = u[late]
    at_bound = float(np.mean((w >= result.u_max - bound_tol * span) | (w <= result.u_min + bound_tol * span)))
    dev = w - 0.5 * (w.max() + w.min())
    side = np.where(dev > 0.05 * span, 1, np.where(dev < -0.05 * span, -1, 0))
    sides = side[side != 0]
    crossings = int(np.count_nonzero(np.diff(sides))) if sides.size else 0
    q = max(n // 4, 1)
    first, last = np.max(np.abs(dev[:q])), np.max(np.abs(dev[-q:]))
    saturating = bool(crossings >= min_crossings and last >= persistence * first and last > 0.05 * span
                      and at_bound >= LIMIT_CYCLE_AT_BOUND)
    found = dict(_NO_OSCILLATION)
    resolution = 1.0 / (n * dt)
    both = slice(u.size - 2 * n, u.size)
    disturbance = np.asarray(result.disturbance)[:u.size]
    for f in _peaks(tl, u[late], dt, 2 * resolution):
        if disturbance.size and _forced(t[both], disturbance[both], f, resolution, dt):
            continue
        a_late, tonal = _sine_fit(tl, u[late], f, dt)
        if a_late < LIMIT_CYCLE_FLOOR * half:
            break
        a_mid = _sine_fit(tm, u[middle], f, dt)[0]
        tip = result.tip_deflection[:u.size]
        tip_late, tip_mid = _sine_fit(tl, tip[late], f, dt)[0], _sine_fit(tm, tip[middle], f, dt)[0]
        gap = float(tl.mean() - tm.mean())
        found = dict(frequency=f, amplitude_middle=a_mid, amplitude_late=a_late,
                     growth=math.log(a_late / a_mid) / gap if a_mid > 0 else math.inf, tonal=tonal,
                     tip_amplitude_late=tip_late,
                     tip_growth=math.log(tip_late / tip_mid) / gap if tip_mid > 0 and tip_late > 0 else math.nan)
        break
    sustained = bool(math.isfinite(found["frequency"]) and found["tonal"] >= LIMIT_CYCLE_TONAL
                     and found["growth"] >= -LIMIT_CYCLE_DECAY)
    return Oscillation(**found, at_bound=at_bound, sustained=sustained, saturating=saturating, rms=rms)


def limit_cycle_index(result: Result, **options) -> float:
    """Size [-] of a limit cycle: the RMS of the late window's input (about its mean and trend)
    over the input half-range ``(u_max - u_min) / 2`` when :func:`limit_cycle` flags the run, 0
    otherwise (1 for a bang-bang between the bounds).

    Window and options as :func:`oscillation`; ``nan`` for a window of fewer than 16 samples.
    """
    osc = oscillation(result, **options)
    if osc is None:
        return math.nan
    return osc.rms if osc.limit_cycle else 0.0


def limit_cycle(result: Result, **options) -> float:
    """Limit-cycle flag [-]: 1 when the applied input oscillates without decaying, else 0.

    Either rule of :func:`oscillation`: a tonal oscillation, not forced by the disturbance,
    above 0.5 % of the half-range and not decaying faster than 0.01 1/s between the middle and
    the late third of the run (no saturation needed); or a saturating one (at a bound at least
    20 % of the late third). ``nan`` where :func:`oscillation` is ``None``.
    """
    osc = oscillation(result, **options)
    return math.nan if osc is None else float(osc.limit_cycle)


def limit_cycle_frequency(result: Result, **options) -> float:
    """Frequency [Hz] of the input's dominant unforced oscillation in the late third of the run
    (:func:`oscillation`), flagged or not; ``nan`` when none is above 0.5 % of the half-range
    (or the window is too short)."""
    osc = oscillation(result, **options)
    return math.nan if osc is None else osc.frequency


def limit_cycle_growth(result: Result, **options) -> float:
    """Growth rate [1/s] of that oscillation from the middle to the late third of the run
    (:func:`oscillation`): > 0 growing, < 0 decaying; ``nan`` where the frequency is."""
    osc = oscillation(result, **options)
    return math.nan if osc is None else osc.growth


__all__ += ["limit_cycle_index", "limit_cycle", "limit_cycle_frequency", "limit_cycle_growth", "oscillation",
            "Oscillation"]
METRICS.update({m.name: m for m in (
    Metric("limit_cycle_index", limit_cycle_index, "-", "limit-cycle RMS / half-range"),
    Metric("limit_cycle", limit_cycle, "-", "limit cycle (flag)"),
    Metric("limit_cycle_frequency", limit_cycle_frequency, "Hz", "oscillation frequency, last third"),
    Metric("limit_cycle_growth", limit_cycle_growth, "1/s", "oscillation growth rate, middle to last third"),
)})


# -- the crane engineer's energy, chattering split and sway after the move -----------
#: Length [s] of the transient after the start ``t_m`` of the last move: the steady-state
#: window of :func:`chattering_steady`, :func:`input_power_above` and :func:`regulation_mse` is ``t_m + TRANSIENT_WINDOW <= t_k <= T``.
TRANSIENT_WINDOW = 10.0
#: Cut-off [Hz] of :func:`input_power_above` (a crane drive that is asked for more than 1 Hz
#: is chattering, not positioning).
HIGH_FREQUENCY = 1.0


def _steady_start(result: Result) -> float:
    return last_move(result)[0] + TRANSIENT_WINDOW


def mechanical_work(result: Result) -> float:
    """Mechanical work of the drive ``int |u x'| dt`` [J], ``sum_k |u_k (x_{k+1} - x_k)|``.

    Window: the applied inputs ``u_0..u_{K-1}``, each held over ``[t_k, t_{k+1})``. Exact when
    the trolley's speed keeps its sign inside each period (else a lower bound): braking work
    counts as work, as it does for a drive without regeneration.
    """
    x = result.position
    return float(np.sum(np.abs(_applied(result) * np.diff(x)))) if x.size > 1 else 0.0


def peak_power(result: Result) -> float:
    """Peak mechanical power of the drive ``max |u x'|`` [W].

    Window: each applied input ``u_k`` (``k = 0..K-1``) times the trolley speed ``x'`` at both
    ends of its period, ``t_k`` and ``t_{k+1}`` (the peak inside a period is not resolved).
    """
    u, v = _applied(result), result.outputs[:, 1]
    if v.size < 2:
        return 0.0
    return float(max(np.max(np.abs(u * v[:-1])), np.max(np.abs(u * v[1:]))))


def _chattering_split(result: Result) -> tuple[float, float]:
    u = _applied(result)
    if u.size < 2:
        return 0.0, 0.0
    jumps = np.diff(u) ** 2 / result.dt
    late = result.time[1:u.size] >= _steady_start(result) - 1e-9  # the jump at t_k belongs to u_k
    return float(np.sum(jumps[~late])), float(np.sum(jumps[late]))


def chattering_transient(result: Result) -> float:
    """Chattering energy of the transient, ``sum (u_k - u_{k-1})^2 / dt`` over ``t_k < t_m + 10 s`` [N^2/s].

    Window: the jumps of :func:`chattering_energy` at ``t_k < t_m +`` :data:`TRANSIENT_WINDOW`;
    with :func:`chattering_steady` it adds up to :func:`chattering_energy`.
    """
    return _chattering_split(result)[0]


def chattering_steady(result: Result) -> float:
    """Chattering energy at steady state, the jumps at ``t_k >= t_m + 10 s`` [N^2/s].

    Window: the jumps of :func:`chattering_energy` at ``t_k >= t_m +`` :data:`TRANSIENT_WINDOW`
    (0 when the run ends before): what the drive suffers while the crane is meant to be still.
    """
    return _chattering_split(result)[1]


def input_power_above(result: Result, *, cutoff: float = HIGH_FREQUENCY) -> float:
    """Mean power of the applied input above ``cutoff`` Hz at steady state [N^2].

    Window: the applied inputs at ``t_m + 10 s <= t_k < T``; their discrete Fourier transform's
    share above ``cutoff`` (default :data:`HIGH_FREQUENCY`, 1 Hz), scaled by Parseval so that all
    frequencies together give ``mean(u_k^2)``: a sinusoid of amplitude ``A`` above the cut-off
    gives ``A^2 / 2``. ``nan`` with fewer than 2 samples in the window.
    """
    u = _applied(result)
    u = u[result.time[:u.size] >= _steady_start(result) - 1e-9]
    n = u.size
    if n < 2:
        return math.nan
    spectrum = np.abs(np.fft.rfft(u)) ** 2 / n**2
    spectrum[1:(n + 1) // 2] *= 2.0  # the negative frequencies (not the Nyquist bin of an even n)
    f = np.fft.rfftfreq(n, result.dt)
    return float(np.sum(spectrum[f > cutoff]))


def input_power_above_1hz(result: Result) -> float:
    """:func:`input_power_above` at 1 Hz [N^2] (window: ``t_m + 10 s <= t_k < T``)."""
    return input_power_above(result)


def regulation_mse(result: Result) -> float:
    """MSE after the move ``mean(e_k^2)`` over ``t_k >= t_m + 10 s`` [m^2]: how well the target is held.

    The metric of a regulation scenario (``sea-v1``: a current and waves on the load), where the
    whole-run MSE would be the move's. ``nan`` when the window is empty.
    """
    return mse(result, start=_steady_start(result))


__all__ += ["mechanical_work", "peak_power", "chattering_transient", "chattering_steady", "input_power_above",
            "input_power_above_1hz", "regulation_mse", "TRANSIENT_WINDOW", "HIGH_FREQUENCY"]
METRICS.update({m.name: m for m in (
    Metric("mechanical_work", mechanical_work, "J", "work ∫|u x'| dt"),
    Metric("peak_power", peak_power, "W", "peak power max|u x'|"),
    Metric("chattering_transient", chattering_transient, "N²/s", "chattering, first 10 s of the move"),
    Metric("chattering_steady", chattering_steady, "N²/s", "chattering, 10 s after the move on"),
    Metric("input_power_above_1hz", input_power_above_1hz, "N²", "input power > 1 Hz, 10 s after the move on"),
    Metric("regulation_mse", regulation_mse, "m²", "MSE, 10 s after the move on"),
)})

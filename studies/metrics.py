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
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .result import Result

__all__ = ["mse", "max_error", "max_error_settled", "settling_time", "settling_time_5", "rise_time",
           "overshoot", "chattering_energy", "total_variation", "control_energy", "tip_peak", "tip_rms",
           "saturation_fraction", "compute_time_mean", "compute_time_max", "last_move", "Metric",
           "METRICS", "evaluate"]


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
    Metric("saturation_fraction", saturation_fraction, "-", "fraction saturated"),
    Metric("compute_time_mean", compute_time_mean, "s", "compute time / step"),
    Metric("compute_time_max", compute_time_max, "s", "max compute time / step"),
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
#: Defaults of :func:`limit_cycle_index`: the window is the last third of the applied inputs.
LIMIT_CYCLE_WINDOW = 1 / 3
#: At-bound fraction of the window from which a sustained oscillation is a limit cycle [-].
LIMIT_CYCLE_AT_BOUND = 0.2


def limit_cycle_index(result: Result, *, window: float = LIMIT_CYCLE_WINDOW, bound_tol: float = 0.01,
                      min_crossings: int = 6, persistence: float = 0.5) -> float:
    """Fraction [-] of the final window with the input at a bound, when the input oscillates
    there without decaying; 0 otherwise.

    Window: the last ``window`` (a fraction) of the applied inputs ``u_0..u_{K-1}``. At a bound:
    ``u >= u_max - bound_tol (u_max - u_min)`` or ``u <= u_min + bound_tol (u_max - u_min)``.
    Sustained oscillation: the input crosses the middle of its range in the window, with a
    hysteresis of 5 % of ``u_max - u_min``, at least ``min_crossings`` times, and its largest
    deviation from that middle in the window's last quarter is at least ``persistence`` times
    that in its first quarter (a decaying oscillation fails this). ``nan`` for a window of
    fewer than 8 samples.
    """
    if not 0 < window <= 1:
        raise ValueError(f"window = {window!r} is not allowed: must be in (0, 1]")
    u = _applied(result)
    n = int(round(window * u.size))
    if n < 8:
        return math.nan
    w = u[-n:]
    span = result.u_max - result.u_min
    at_bound = (w >= result.u_max - bound_tol * span) | (w <= result.u_min + bound_tol * span)
    dev = w - 0.5 * (w.max() + w.min())
    # sign with hysteresis: only excursions beyond 5 % of the span count as a side
    side = np.where(dev > 0.05 * span, 1, np.where(dev < -0.05 * span, -1, 0))
    sides = side[side != 0]
    crossings = int(np.count_nonzero(np.diff(sides))) if sides.size else 0
    q = max(n // 4, 1)
    first, last = np.max(np.abs(dev[:q])), np.max(np.abs(dev[-q:]))
    sustained = crossings >= min_crossings and last >= persistence * first and last > 0.05 * span
    return float(np.mean(at_bound)) if sustained else 0.0


def limit_cycle(result: Result, *, at_bound: float = LIMIT_CYCLE_AT_BOUND, **options) -> float:
    """Limit-cycle flag [-]: 1 when :func:`limit_cycle_index` is at least ``at_bound``, else 0.

    Window and options as :func:`limit_cycle_index` (``nan`` where it is).
    """
    index = limit_cycle_index(result, **options)
    return index if math.isnan(index) else float(index >= at_bound)


__all__ += ["limit_cycle_index", "limit_cycle"]
METRICS.update({m.name: m for m in (
    Metric("limit_cycle_index", limit_cycle_index, "-", "at bound in a sustained oscillation"),
    Metric("limit_cycle", limit_cycle, "-", "limit cycle (flag)"),
)})

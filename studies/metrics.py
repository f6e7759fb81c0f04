"""Performance metrics (SPEC §4): pure functions ``Result -> float``.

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
           "METRICS", "evaluate", "evaluate_batch"]


# -- windows ----------------------------------------------------------------------
def _window(result: Result, start: float, end: float | None) -> np.ndarray:
    t = result.time
    stop = np.inf if end is None else end
    return (t >= start - 1e-9) & (t <= stop + 1e-9)


def last_move(result: Result) -> tuple[float, float, float]:
    """``(t_m, x_0, x_f)``: start time [s], start and target [m] of the reference's last move.

    From ``result.meta["move"] = {"time", "start", "target"}`` when present (``start = None``
    means the trolley's position at ``t_m``). Otherwise from the sampled ``x_d``: the last
    block of consecutive samples where ``x_d`` changes; a single jump at sample ``j`` starts at
    ``t_j`` (a step), a longer block at the sample before it (a smooth move). With no change at
    all the move is a step at ``t = 0`` from the trolley's initial position.
    """
    xf = float(result.reference[-1, 0])
    move = result.meta.get("move") if result.meta else None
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
    (``result.meta["u_min"], ["u_max"]``, default -200, 200 N). Window: ``u_0..u_{K-1}``.
    Without ``u_raw``: samples where ``|u|`` reaches a bound.
    """
    meta = result.meta or {}
    lo, hi = float(meta.get("u_min", -200.0)), float(meta.get("u_max", 200.0))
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


#: All metrics of SPEC §4, by column name (the runner's table has one column each).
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
    """All (or the named) metrics of one run, ``{name: value}``."""
    names = list(METRICS) if metrics is None else list(metrics)
    unknown = [n for n in names if n not in METRICS]
    if unknown:
        raise ValueError(f"unknown metric(s) {unknown}: allowed are {', '.join(METRICS)}")
    return {n: METRICS[n](result) for n in names}


def evaluate_batch(results, metrics=None) -> list[dict[str, float]]:
    """:func:`evaluate` of many runs at once: the same values to the bit, vectorized over runs.

    Runs with the same sample times, last move, input bounds and signals are evaluated
    together (the arithmetic of each metric is applied to a (runs, samples) array along the
    samples, in the order :func:`evaluate` applies it to one run); any other run alone.

    Parameters
    ----------
    results : sequence of Result
    metrics : sequence of str, optional
        Metric names (default: all of :data:`METRICS`).

    Returns
    -------
    list of dict
        ``evaluate(r, metrics)`` for each ``r``, in order.
    """
    names = list(METRICS) if metrics is None else list(metrics)
    unknown = [n for n in names if n not in METRICS]
    if unknown:
        raise ValueError(f"unknown metric(s) {unknown}: allowed are {', '.join(METRICS)}")
    results = list(results)
    out: list = [None] * len(results)
    groups: dict = {}
    for i, r in enumerate(results):
        meta = r.meta or {}
        move = meta.get("move")
        move = (move["time"], move.get("start"), move.get("target")) if move is not None else last_move(r)
        key = (len(r.time), r.time[0], r.time[-1], move, meta.get("u_min", -200.0),
               meta.get("u_max", 200.0), "u_raw" in r.signals)
        groups.setdefault(key, []).append(i)
    for idx in groups.values():
        if len(idx) == 1:
            out[idx[0]] = evaluate(results[idx[0]], names)
            continue
        cols = _batch_metrics([results[i] for i in idx], names)
        for j, i in enumerate(idx):
            out[i] = {n: cols[n][j] for n in names}
    return out


def _batch_metrics(runs: list[Result], names: list[str]) -> dict[str, list[float]]:
    """Every metric of runs that share times, move, bounds and signals: ``{name: [value per run]}``."""
    first = runs[0]
    t = first.time
    n = len(t)
    B = len(runs)
    X = np.stack([r.position for r in runs])
    E = np.stack([r.error for r in runs])
    move = (first.meta or {}).get("move")
    if move is not None and move.get("start") is None:  # the start is each run's own position
        moves = [last_move(r) for r in runs]
        tm, xf = moves[0][0], moves[0][2]
        x0s = np.array([m[1] for m in moves])
    else:
        tm, x0, xf = last_move(first)
        x0s = np.full(B, x0)
    k0 = int(np.searchsorted(t, tm - 1e-9))
    res: dict[str, list[float]] = {}
    whole = _window(first, 0.0, None)

    def col(values):
        return [float(v) for v in values]

    def rows(fn, M):
        # a sum or mean row by row: NumPy's reduction along an axis of a 2-D array may add in
        # another order than its pairwise sum over one contiguous 1-D array (what evaluate does)
        return [float(fn(row)) for row in M]

    need = set(names)
    if "mse" in need:
        res["mse"] = rows(np.mean, E[:, whole] ** 2) if whole.any() else [math.nan] * B
    if "max_error" in need:
        res["max_error"] = col(np.max(np.abs(E[:, whole]), axis=1)) if whole.any() else [math.nan] * B
    moved = xf != x0s
    settle = {}
    for band in (0.02, 0.05):
        tol = np.where(moved, band * np.abs(xf - x0s), band * max(abs(xf), 1e-12))
        outside = np.abs(X[:, k0:] - xf) > tol[:, None]
        m = outside.shape[1]
        last_out = m - 1 - np.argmax(outside[:, ::-1], axis=1)
        ts = np.where(last_out == m - 1, math.inf, t[np.minimum(k0 + last_out + 1, n - 1)] - tm)
        settle[band] = np.where(outside.any(axis=1), ts, 0.0)
    if "settling_time" in need:
        res["settling_time"] = col(settle[0.02])
    if "settling_time_5" in need:
        res["settling_time_5"] = col(settle[0.05])
    if "max_error_settled" in need:
        vals = []
        for j, ts in enumerate(settle[0.02].tolist()):
            if not math.isfinite(ts):
                vals.append(math.nan)
                continue
            w = _window(first, tm + ts, None)
            vals.append(float(np.max(np.abs(E[j, w]))) if w.any() else math.nan)
        res["max_error_settled"] = vals
    if "rise_time" in need:
        vals = []
        for j in range(B):
            d = float(x0s[j])
            if xf == d:
                vals.append(math.nan)
                continue
            tt, xx, sign = t[k0:], X[j, k0:], math.copysign(1.0, xf - d)
            t_lo = _crossing(tt, xx, d + 0.1 * (xf - d), sign)
            t_hi = _crossing(tt, xx, d + 0.9 * (xf - d), sign)
            vals.append(t_hi - t_lo if math.isfinite(t_hi) else math.inf)
        res["rise_time"] = vals
    if "overshoot" in need:
        sign = np.where(xf - x0s >= 0, 1.0, -1.0)  # math.copysign(1, xf - x0) for a move (xf != x0)
        mx = (sign[:, None] * (X[:, k0:] - xf)).max(axis=1)
        # max(0.0, m) is m if m > 0.0 else 0.0 (NaN included)
        val = 100.0 * np.where(mx > 0.0, mx, 0.0) / np.abs(xf - x0s)
        res["overshoot"] = col(np.where(moved, val, math.nan))
    U = np.stack([r.inputs for r in runs])
    Ua = U[:, :-1] if n > 1 else U
    dt = first.dt
    if "chattering_energy" in need:
        res["chattering_energy"] = [v / dt for v in rows(np.sum, np.diff(Ua, axis=1) ** 2)] \
            if Ua.shape[1] > 1 else [0.0] * B
    if "total_variation" in need:
        res["total_variation"] = rows(np.sum, np.abs(np.diff(Ua, axis=1)))
    if "control_energy" in need:
        res["control_energy"] = [dt * v for v in rows(np.sum, Ua ** 2)]
    if "tip_peak" in need or "tip_rms" in need:
        W = np.stack([r.tip_deflection for r in runs])
        res["tip_peak"] = col(np.max(np.abs(W), axis=1))
        res["tip_rms"] = rows(lambda row: np.sqrt(np.mean(row)), W ** 2)
    if "saturation_fraction" in need:
        meta = first.meta or {}
        lo, hi = float(meta.get("u_min", -200.0)), float(meta.get("u_max", 200.0))
        m = max(n - 1, 1)
        if "u_raw" in first.signals:
            V = np.stack([r.signals["u_raw"] for r in runs])[:, :m]
            sat = (V > hi) | (V < lo)
        else:
            V = U[:, :m]
            sat = (V >= hi) | (V <= lo)
        res["saturation_fraction"] = rows(np.mean, sat)
    if "compute_time_mean" in need or "compute_time_max" in need:
        C = np.stack([r.compute_time for r in runs])
        res["compute_time_mean"] = rows(np.mean, C)
        res["compute_time_max"] = col(np.max(C, axis=1))
    return res

"""The hindsight trade-off frontier of a run, its cache, and every run as a distance to it.

For one run (a scenario, a seed, the plant's parameters) the frontier is the set of best
(MSE, activity, residual sway) triples any admissible input reaches with the disturbance
known in hindsight, on the plant's own period map and input bounds: the points of
:class:`ocp_crane.ocp.FrontierOcp` over a grid (:class:`FrontierGrid`) of activity weights
``lambda`` and sway bounds. The three coordinates are the metrics of the runs table, computed
by the same pure functions on the replayed optimum (:func:`~studies.run.simulation.closed_loop`
with the optimal input played back):

- MSE: the scenario's yardstick (:attr:`Scenario.yardstick <studies.experiment.scenarios.Scenario>`,
  :func:`yardstick_metric`) [m²]: :func:`studies.metrics.mse`, the whole run, or for a
  regulation scenario :func:`studies.metrics.regulation_mse`, the samples from
  :data:`~studies.metrics.TRANSIENT_WINDOW` (10 s) after the last move's start on. The problem
  minimises the same window (:func:`tracking_start`, the ``tracking_start`` of
  :class:`ocp_crane.ocp.HindsightOcp`), and a run's distance is measured on the same column
  (:func:`studies.analysis.frontier_distances.attach_frontier`); the inputs before the window
  are then free but for their bounds, the activity and the sway bound;
- activity: :func:`studies.metrics.chattering_energy` ``sum (u_k - u_{k-1})^2 / dt`` [N²/s].
  Chosen over the total variation ``sum |du|`` (better at bang-bang inputs) because it is
  quadratic: the drag-free problem is then a convex QP with a unique minimiser per
  ``lambda``, and it tends to ``int u'^2 dt`` as ``dt -> 0`` for a smooth input;
- sway: :func:`studies.metrics.sway_after_move`, the RMS tip deflection from
  :data:`~studies.metrics.SWAY_DELAY` after the last move's start [m] (a fixed window: the
  problem bounds the same sum).

Names say what the numbers are: a point is a *hindsight optimum, best found* (IPOPT's local
optimum, the best of a multi-start; its spread stored); it is a *floor* (a proven bound) only
where the problem is convex (drag-free plant), and the ``lambda = 0`` unbounded point is the
MSE floor of :mod:`studies.analysis.floors` (same problem, same transcription).

The sway bounds are fractions of the unbounded point's own sway at the same ``lambda``
(:attr:`FrontierGrid.sway_fractions`), so every bound is active.

Sampled-data realism (:attr:`Scenario.actuation <studies.experiment.scenarios.Scenario>`): with
``d`` samples of computation delay the problem is over the input the plant *receives*, whose
first ``d`` periods are 0 N (:class:`ocp_crane.ocp.HindsightOcp`'s ``input_delay``), so a point
is comparable to the delayed closed loops (their recorded input is the received one too); a
point's ``inputs`` are that received sequence. An actuator lag and rate limit are in the
problem too (the command's bounds and rate limit as linear constraints on the received
inputs, :mod:`ocp_crane.ocp.hindsight`). A point is replayed (:func:`replay_metrics`) as the
commands that deliver its inputs (:func:`ocp_crane.ocp.hindsight.actuator_commands`), computed
one delay earlier and sent through the scenario's own actuation in the loop, so its metrics are
those of the loop with the delay and the actuator in it. Quantization and sensor noise act on
the measurements only: an open-loop input does not see them.

Every run as a distance to it: :mod:`studies.analysis.frontier_distances`.

Frontiers are cached on disk (``ocp_crane.cache_dir() / "frontiers"``) as JSON, keyed by the
floor's problem hash and the grid (a file of another scenario or seed with the same key is the
same problem, and is read too: e.g. ``sensor-v1`` and ``move-1.2-v1``, whose measurements alone
differ); a cached file is untrusted data: it is used only when every
point's input is within the bounds and replays to its stored metrics (relative 1e-9).
:func:`seed_cache` fills the cache from a file of stored frontiers (``docs/frontiers_fast.json``,
written by ``benchmarks/bench_frontier.py --write``) so that a cold machine need not solve;
the seeded files are read like any other, validated by replay.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers import Controller
from ocp_crane import CraneParams, cache_dir
from ocp_crane.ocp import FrontierOcp, HindsightOcp, transcribe_frontier
from ocp_crane.ocp.hindsight import actuator_commands

from .. import metrics as M
from ..experiment.scenarios import Scenario
from ..run.simulation import closed_loop
from .floors import _problem, floor_key, read_cache_body, write_cache_body

__all__ = ["FrontierGrid", "FrontierPoint", "Frontier", "hindsight_frontier", "replay_metrics", "frontier_key",
           "frontier_folder", "seed_cache", "cached_frontier", "cache_body", "input_delay", "FAST_GRID", "FULL_GRID",
           "SWAY_RESOLUTION", "tracking_start", "yardstick_metric", "lower_envelope", "envelope_at", "epsilon_indicator"]

#: Version of the frontier problem and of its cache files (a change invalidates every cached frontier).
FRONTIER_FORMAT = 1
#: Largest cache file read [bytes].
_MAX_FILE = 20_000_000
#: Relative agreement required between a cached point's metrics and its replay.
_REPLAY_RTOL = 1e-9
#: Sway [m] below which two sways are not told apart by the epsilon-indicator (1 mm).
SWAY_RESOLUTION = 1e-3


@dataclass(frozen=True)
class FrontierGrid:
    """The grid of a frontier: activity weights, sway bounds and starts.

    Parameters
    ----------
    activity_weights : tuple of float
        ``lambda`` [m² s / N²], each finite and >= 0, increasing; 0 is the MSE floor.
    sway_fractions : tuple of float
        Each in (0, 1): a bound at this fraction of the unbounded point's sway (same ``lambda``).
    starts : int
        Starts per point, >= 1: the continuation from the previous point (or ``u = 0``), then
        ``u = 0``, then seeded random inputs.
    sway_delay : float
        The sway window's delay after the move [s] (:func:`studies.metrics.sway_after_move`).
    """

    activity_weights: tuple = (0.0, 1e-9, 1e-8, 1e-7, 1e-6)
    sway_fractions: tuple = (0.5,)
    starts: int = 2
    sway_delay: float = M.SWAY_DELAY

    def __post_init__(self):
        lam = tuple(self.activity_weights)
        if not lam or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0
                          for v in lam) or any(b <= a for a, b in zip(lam, lam[1:])):
            raise ValueError(f"FrontierGrid.activity_weights = {lam!r} is not allowed: "
                             "must be finite values >= 0, increasing")
        fr = tuple(self.sway_fractions)
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1 for v in fr):
            raise ValueError(f"FrontierGrid.sway_fractions = {fr!r} is not allowed: each must be in (0, 1)")
        if isinstance(self.starts, bool) or not isinstance(self.starts, int) or not 1 <= self.starts <= 20:
            raise ValueError(f"FrontierGrid.starts = {self.starts!r} is not allowed: must be an integer in [1, 20]")
        if not (isinstance(self.sway_delay, (int, float)) and math.isfinite(self.sway_delay) and self.sway_delay >= 0):
            raise ValueError(f"FrontierGrid.sway_delay = {self.sway_delay!r} is not allowed: must be finite and >= 0")
        object.__setattr__(self, "activity_weights", tuple(float(v) for v in lam))
        object.__setattr__(self, "sway_fractions", tuple(float(v) for v in fr))

    def to_dict(self) -> dict:
        """The grid as plain JSON values (part of :func:`frontier_key` and of a cache file)."""
        return {"activity_weights": list(self.activity_weights), "sway_fractions": list(self.sway_fractions),
                "starts": self.starts, "sway_delay": float(self.sway_delay)}


#: The CI (fast) profile: three weights, one sway bound, one start.
FAST_GRID = FrontierGrid(activity_weights=(0.0, 1e-8, 1e-6), sway_fractions=(0.5,), starts=1)
#: The release (full) profile.
FULL_GRID = FrontierGrid(activity_weights=(0.0, 1e-10, 1e-9, 3e-9, 1e-8, 3e-8, 1e-7, 1e-6, 1e-5),
                         sway_fractions=(0.5, 0.2), starts=2)


@dataclass(frozen=True, eq=False)
class FrontierPoint:
    """One point of a frontier: a hindsight optimum, best found over the starts.

    Attributes
    ----------
    activity_weight : float
        ``lambda`` [m² s / N²].
    sway_bound : float or None
        The bound on :attr:`sway` [m]; None: unbounded.
    mse, activity, sway : float
        The replayed input's :func:`~studies.metrics.mse` [m²],
        :func:`~studies.metrics.chattering_energy` [N²/s] and
        :func:`~studies.metrics.sway_after_move` [m].
    objective : float
        IPOPT's objective (MSE + lambda activity) of the best start.
    spread : float
        ``(max - min) / min`` of the objective over the converged starts [-] (0 with one start).
    inputs : ndarray, shape (K,)
        The optimal input [N] (read-only).
    """

    activity_weight: float
    sway_bound: float | None
    mse: float
    activity: float
    sway: float
    objective: float
    spread: float
    inputs: np.ndarray

    @property
    def label(self) -> str:
        """``"floor"`` for the unbounded ``lambda = 0`` point, else ``"best found"``."""
        return "floor" if self.activity_weight == 0 and self.sway_bound is None else "best found"


@dataclass(frozen=True, eq=False)
class Frontier:
    """The hindsight trade-off frontier of one run (module docstring).

    Attributes
    ----------
    scenario : str
    seed : int
    points : tuple of FrontierPoint
        In grid order (per ``lambda``: the unbounded point, then the bounds).
    grid : FrontierGrid
    key : str
        Hash of the problem and the grid.
    solve_time : float
        Wall-clock time of the solves [s] (``0`` when read from the cache).
    cached : bool
    yardstick : str
        What the points' ``mse`` is: the scenario's
        :attr:`~studies.experiment.scenarios.Scenario.yardstick` (``"mse"``, the whole run, or
        ``"regulation_mse"``), the runs table's column a run is compared on.
    """

    scenario: str
    seed: int
    points: tuple
    grid: FrontierGrid
    key: str
    solve_time: float = 0.0
    cached: bool = False
    yardstick: str = "mse"

    @property
    def floor(self) -> float:
        """The MSE floor [m²]: the smallest MSE of any point (the ``lambda = 0`` point's)."""
        return min(p.mse for p in self.points)

    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """``(activity, mse)``: the lower envelope of the points (:func:`lower_envelope`)."""
        return lower_envelope([p.activity for p in self.points], [p.mse for p in self.points])

    def mse_at(self, activity) -> np.ndarray:
        """The frontier's MSE [m²] at ``activity`` [N²/s] (:func:`envelope_at` of :meth:`curve`)."""
        return envelope_at(*self.curve(), activity)

    def lower_bound(self, activity) -> np.ndarray:
        """The supporting-line bound [m²] on the MSE at ``activity`` [N²/s]: ``max_i MSE_i - lambda_i (a - a_i)``.

        Over the unbounded points ``i``: each minimises ``MSE + lambda_i a``, so no input with
        activity ``a`` has an MSE below ``MSE_i + lambda_i (a_i - a)``, *if* the point is the
        global optimum. That holds where the problem is convex (the drag-free plant): there this
        is a proven floor of the whole trade-off; elsewhere a bound on what was found.
        """
        a = np.atleast_1d(np.asarray(activity, dtype=float))
        free = [p for p in self.points if p.sway_bound is None]
        lines = np.array([[p.mse, p.activity_weight, p.activity] for p in free])
        return np.max(lines[:, :1].T + lines[:, 1:2].T * (lines[:, 2:3].T - a[:, None]), axis=1)

    def epsilon(self, mse: float, activity: float, sway: float) -> float:
        """The additive epsilon-indicator [decades] of a run (:func:`epsilon_indicator` on the points)."""
        return epsilon_indicator([[p.mse, p.activity, p.sway] for p in self.points], mse, activity, sway)

    def table(self):
        """One row per point: ``lambda``, the sway bound, MSE, activity, sway, spread, label (a DataFrame)."""
        import pandas as pd

        return pd.DataFrame([{"lambda": p.activity_weight, "sway_bound": p.sway_bound, "mse": p.mse,
                              "activity": p.activity, "sway": p.sway, "spread": p.spread, "label": p.label}
                             for p in self.points])


def lower_envelope(activity, mse) -> tuple[np.ndarray, np.ndarray]:
    """``(activity, mse)`` of the points on their lower envelope: activity increasing, MSE non-increasing.

    ``activity`` [N²/s] and ``mse`` [m²] have shape (n,); a point is kept when no point with at
    most its activity has a smaller MSE.
    """
    pts = sorted(zip(np.asarray(activity, dtype=float), np.asarray(mse, dtype=float)), key=lambda v: (v[0], v[1]))
    act, out, best = [], [], math.inf
    for a, m in pts:
        if m < best:
            act.append(a)
            out.append(m)
            best = m
    return np.asarray(act), np.asarray(out)


def envelope_at(act: np.ndarray, mse: np.ndarray, activity) -> np.ndarray:
    """The envelope ``(act, mse)`` (:func:`lower_envelope`) at ``activity`` [N²/s]: an array of its shape [m²].

    Linear in ``log10(activity)`` between the envelope's points, its last MSE beyond the largest
    activity, ``nan`` below the smallest (not covered).
    """
    a = np.atleast_1d(np.asarray(activity, dtype=float))
    out = np.full(a.shape, np.nan)
    la = np.log10(np.maximum(act, 1e-300))
    ok = np.isfinite(a) & (a >= act[0])
    if act.size == 1:
        out[ok] = mse[0]
    else:
        out[ok] = np.interp(np.log10(np.maximum(a[ok], 1e-300)), la, mse)  # clamps above: the floor
    return out


def epsilon_indicator(points, mse: float, activity: float, sway: float) -> float:
    """The additive epsilon-indicator [decades] of a run against ``points`` (shape (n, 3): MSE, activity, sway).

    ``min_f max_i (log10 r_i - log10 f_i)`` (:mod:`studies.analysis.frontier_distances`); sways below
    :data:`SWAY_RESOLUTION` count as that; nan for a nan metric.
    """
    r = np.array([mse, activity, sway], dtype=float)
    if not np.all(np.isfinite(r)):
        return math.nan
    F = np.asarray(points, dtype=float)
    floor = np.array([1e-300, 1e-300, SWAY_RESOLUTION])
    lr, lf = np.log10(np.maximum(r, floor)), np.log10(np.maximum(F, floor))
    return float(np.min(np.max(lr[None, :] - lf, axis=1)))


class _Playback(Controller):
    """Plays back one fixed input sequence per run of the batch (open loop): the replay of optima."""

    name = "hindsight"

    def __init__(self, inputs, **kw):
        super().__init__(**kw)
        self._u = np.atleast_2d(np.asarray(inputs, dtype=float))  # (B, K)

    def _reset(self, rngs):
        pass

    def _step(self, t, y, r):
        k = min(self.k_, self._u.shape[1] - 1)
        return self._u[:, k].copy(), {}


def replay_metrics(scenario: Scenario, seed: int, inputs, params: CraneParams | None = None,
                   *, sway_delay: float = M.SWAY_DELAY) -> np.ndarray:
    """``(mse, activity, sway)`` of open-loop inputs replayed through :func:`closed_loop`, shape (B, 3).

    With the scenario's actuation (a delay, an actuator) the inputs are what the plant receives:
    they are replayed as the commands that deliver them
    (:func:`~ocp_crane.ocp.hindsight.actuator_commands`), computed ``d`` samples earlier and sent
    through the scenario's actuation in the loop (module docstring). Inputs the actuator cannot
    deliver (a jump above its rate limit, a nonzero input before the delay or the lag) replay to
    what it does deliver instead.

    Parameters
    ----------
    scenario, seed, params
        The run (as :func:`hindsight_frontier`).
    inputs : array_like, shape (B, K) or (K,)
        Inputs [N] received over each period, one row per replay.
    sway_delay : float
        The delay of :func:`~studies.metrics.sway_after_move` [s].
    """
    plant, p, forcing, ref, x0, params = _problem(scenario, seed, params)
    U = np.atleast_2d(np.asarray(inputs, dtype=float))
    B, K = U.shape
    if K != scenario.n_periods:
        raise ValueError(f"inputs have {K} periods: expected {scenario.n_periods}")
    if scenario.actuation is None:
        ctrl = _Playback(U, dt=scenario.dt, u_min=scenario.u_min, u_max=scenario.u_max)
    else:
        a, d = scenario.actuation, scenario.actuation.input_delay
        R = np.array([actuator_commands(u, dt=scenario.dt, lag=a.lag) for u in U])
        C = np.hstack([R[:, d:], np.repeat(R[:, -1:], d, axis=1)])  # computed d samples earlier
        ctrl = scenario.actuated(_Playback(C, dt=scenario.dt, u_min=scenario.u_min, u_max=scenario.u_max))
    runs = closed_loop(plant, ctrl, reference=scenario.reference_array(),
                       forcing=np.repeat(forcing[:, None, :], B, axis=1), x0=np.tile(x0, (B, 1)),
                       seeds=[int(seed)] * B, params=[params] * B, move=scenario.reference.last_move)
    track = yardstick_metric(scenario)
    return np.array([[track(r), M.chattering_energy(r), M.sway_after_move(r, delay=sway_delay)] for r in runs])


def yardstick_metric(scenario: Scenario):
    """The metric [m²] of ``scenario``'s yardstick (its :attr:`~studies.experiment.scenarios.Scenario.yardstick`):
    :func:`studies.metrics.mse` or :func:`studies.metrics.regulation_mse` (a pure function of a run)."""
    return {"mse": M.mse, "regulation_mse": M.regulation_mse}[scenario.yardstick]


def tracking_start(scenario: Scenario) -> float:
    """The first sample time [s] of the yardstick's window (:func:`yardstick_metric`): 0 for the whole-run MSE,
    the last move's start plus :data:`~studies.metrics.TRANSIENT_WINDOW` for ``regulation_mse``."""
    if scenario.yardstick == "mse":
        return 0.0
    return min(scenario.reference.last_move.time + M.TRANSIENT_WINDOW, scenario.duration)


def input_delay(scenario: Scenario) -> int:
    """The samples of computation delay of ``scenario``'s loop (0 without an actuation)."""
    return 0 if scenario.actuation is None else scenario.actuation.input_delay


def frontier_key(scenario: Scenario, seed: int, params: CraneParams | None, grid: FrontierGrid) -> str:
    """Hash [hex] of the run's problem (:func:`~studies.analysis.floors.floor_key`), the grid and the window.

    The input delay enters only when there is one, the actuator (lag, rate limit) only when it
    has either, the yardstick (:func:`yardstick_metric`) and its window only when it is not the
    whole-run MSE (the keys of the other runs are those of before these were part of the problem).
    """
    h = hashlib.sha256()
    h.update(floor_key(scenario, seed, params).encode())
    head = {"format": FRONTIER_FORMAT, "grid": grid.to_dict(), "move": scenario.reference.last_move.time}
    if input_delay(scenario):
        head["input_delay"] = input_delay(scenario)
    a = scenario.actuation
    if a is not None and (a.lag is not None or a.rate_limit is not None):
        head["actuator"] = {"lag": a.lag, "rate_limit": a.rate_limit}
    if scenario.yardstick != "mse":
        head["yardstick"] = scenario.yardstick
        head["tracking_start"] = tracking_start(scenario)
    h.update(json.dumps(head, sort_keys=True).encode())
    return h.hexdigest()


def frontier_folder() -> Path:
    """Where frontiers are cached: ``ocp_crane.cache_dir() / "frontiers"``."""
    return cache_dir() / "frontiers"


def _cache_path(scenario: Scenario, seed: int, key: str) -> Path:
    return frontier_folder() / f"{scenario.name}-{int(seed)}-{key[:24]}.json"


def seed_cache(path, cases: dict, *, grid: FrontierGrid = FAST_GRID, grids: dict | None = None) -> list[str]:
    """Write the stored frontiers of ``path`` whose key matches the current problem into :func:`frontier_folder`.

    The file is a JSON list of ``{"case": name, "body": cache file}`` (``benchmarks/bench_frontier.py
    --write``). It is not trusted: an entry is only copied, never used as is; reading it through
    :func:`hindsight_frontier` validates it by bounds and replay (module docstring), and a bad entry
    is then ignored with a warning and solved. An entry of an unknown case or for another problem
    (its key is not the current one: the plant's bits or the grid moved) is skipped with a warning
    naming the case.

    Parameters
    ----------
    path : str or Path
        The file of stored frontiers.
    cases : dict of str to Scenario
        The cases by name (:func:`studies.analysis.frontier_distances.frontier_cases`); each entry's
        frontier is of the case's first run seed (``scenario.run_seeds(1)[0]``) on its nominal plant.
    grid : FrontierGrid
        The grid the stored frontiers were solved on.
    grids : dict of str to FrontierGrid, optional
        Another grid for some cases (e.g. the calm plans of the causal references,
        :data:`studies.analysis.frontier_distances.CAUSAL_GRID`).

    Returns
    -------
    list of str
        The cases written.

    Raises
    ------
    ValueError
        When the file is larger than the cache's limit or is not a list of such entries.
    """
    path = Path(path)
    if path.stat().st_size > len(cases) * _MAX_FILE + 1:
        raise ValueError(f"{path}: larger than {len(cases) * _MAX_FILE} bytes")
    entries = json.loads(path.read_text())
    if not isinstance(entries, list) or not all(isinstance(e, dict) and set(e) == {"case", "body"}
                                                and isinstance(e["body"], dict) for e in entries):
        raise ValueError(f"{path}: not a list of {{'case', 'body'}} entries")
    written = []
    for e in entries:
        name = e["case"]
        if not isinstance(name, str) or name not in cases:
            warnings.warn(f"{path}: skipping the case {name!r}: not one of {sorted(cases)}", RuntimeWarning,
                          stacklevel=2)
            continue
        sc = cases[name]
        seed = sc.run_seeds(1)[0]
        key = frontier_key(sc, seed, None, (grids or {}).get(name, grid))
        if e["body"].get("key") != key:
            warnings.warn(f"{path}: skipping the case {name!r}: stored for another problem (regenerate with "
                          "benchmarks/bench_frontier.py --write)", RuntimeWarning, stacklevel=2)
            continue
        write_cache_body(_cache_path(sc, seed, key), e["body"])
        written.append(name)
    return written


def hindsight_frontier(scenario: Scenario, seed: int, *, params: CraneParams | None = None,
                       grid: FrontierGrid = FAST_GRID, cache: bool = True, tol: float = 1e-10,
                       max_iter: int = 300) -> Frontier:
    """The hindsight trade-off frontier of one run (module docstring), from the cache or solved.

    Parameters
    ----------
    scenario : Scenario
    seed : int
        The run's seed (its disturbance realization).
    params : CraneParams, optional
        The run's plant (a campaign's draw); default ``scenario.plant``.
    grid : FrontierGrid
    cache : bool
        Read and write :func:`frontier_folder`.
    tol, max_iter
        IPOPT's tolerance and iteration limit per start.

    Returns
    -------
    Frontier

    Raises
    ------
    ValueError
        A bad grid.
    RuntimeError
        When no start of a point converges (the statuses are in the message); nothing is cached.
    """
    if not isinstance(grid, FrontierGrid):
        raise ValueError(f"grid must be a FrontierGrid, got {type(grid).__name__}")
    key = frontier_key(scenario, seed, params, grid)
    if cache:
        hit = cached_frontier(scenario, seed, params=params, grid=grid)
        if hit is not None:
            return hit
    frontier = _solve(scenario, int(seed), params, grid, key, tol, max_iter)
    if cache:
        _write_cached(_cache_path(scenario, seed, key), frontier)
    return frontier


def cached_frontier(scenario: Scenario, seed: int, *, params: CraneParams | None = None,
                    grid: FrontierGrid = FAST_GRID) -> Frontier | None:
    """The frontier of the run from :func:`frontier_folder` (validated by replay), or None: never a solve.

    The run's own file first, then any file of the same problem (the same key: another scenario
    name or seed with the same plant, forcing, reference, bounds, delay, actuator and grid). An
    untrustworthy file is ignored with a warning (module docstring).
    """
    key = frontier_key(scenario, seed, params, grid)
    own = _cache_path(scenario, seed, key)
    others = sorted(p for p in frontier_folder().glob(f"*-{key[:24]}.json") if p != own) \
        if frontier_folder().is_dir() else []
    for path in (own, *others):
        hit = _read_cached(path, key, scenario, int(seed), params, grid)
        if hit is not None:
            return hit
    return None


def _best_of_starts(problem: FrontierOcp, starts: list, tol, max_iter):
    sols, errors = [], []
    for u0 in starts:
        try:
            sols.append(transcribe_frontier(problem, u_start=u0, tol=tol, max_iter=max_iter))
        except RuntimeError as exc:
            errors.append(str(exc))
    if not sols:
        raise RuntimeError("; ".join(errors))
    obj = np.array([s.objective for s in sols])
    best = sols[int(np.argmin(obj))]
    spread = float((obj.max() - obj.min()) / abs(obj.min())) if len(sols) > 1 else 0.0
    return best, spread


def _starts(n: int, previous, K: int, u_min: float, u_max: float, seed: int) -> list:
    out = [previous if previous is not None else np.zeros(K)]
    if n >= 2:
        out.append(np.zeros(K) if previous is not None else np.full(K, 0.5 * u_max))
    rng = np.random.default_rng(seed)
    for _ in range(n - len(out)):  # a seeded smooth random input (a cumulative walk, clipped)
        out.append(np.clip(np.cumsum(rng.normal(0.0, 0.1 * (u_max - u_min), K)), u_min, u_max))
    return out


def _solve(scenario, seed, params, grid, key, tol, max_iter) -> Frontier:
    plant, p, forcing, ref, x0, prm = _problem(scenario, seed, params)
    a = scenario.actuation
    run = HindsightOcp(plant=plant, params=p, forcing=forcing, reference=ref[:, 0], x0=x0,
                       u_min=scenario.u_min, u_max=scenario.u_max, input_delay=input_delay(scenario),
                       lag=None if a is None else a.lag, rate_limit=None if a is None else a.rate_limit,
                       tracking_start=tracking_start(scenario))
    t_sway = min(scenario.reference.last_move.time + grid.sway_delay, scenario.duration)
    K = scenario.n_periods
    specs, inputs, objectives, spreads = [], [], [], []
    previous, start = None, time.perf_counter()
    for lam in grid.activity_weights:
        for frac in (None, *grid.sway_fractions):
            bound = None
            if frac is not None:  # the bound: a fraction of this lambda's unbounded sway
                sway = float(replay_metrics(scenario, seed, inputs[unbounded], prm, sway_delay=grid.sway_delay)[0, 2])
                if not (math.isfinite(sway) and sway > 0):
                    continue
                bound = frac * sway
            problem = FrontierOcp(run=run, activity_weight=lam, sway_start=t_sway, sway_bound=bound)
            seeds = seed + 7919 * len(specs)
            try:
                sol, spread = _best_of_starts(problem, _starts(grid.starts, previous, K, scenario.u_min,
                                                               scenario.u_max, seeds), tol, max_iter)
            except RuntimeError as exc:
                raise RuntimeError(f"frontier of {scenario.name} seed {seed}, lambda {lam:g}, "
                                   f"sway bound {bound}: {exc}") from None
            if frac is None:
                unbounded = len(inputs)
                previous = sol.inputs
            specs.append((lam, bound))
            inputs.append(sol.inputs)
            objectives.append(sol.objective)
            spreads.append(spread)
    elapsed = time.perf_counter() - start
    metrics = replay_metrics(scenario, seed, np.array(inputs), prm, sway_delay=grid.sway_delay)
    points = tuple(FrontierPoint(activity_weight=lam, sway_bound=b, mse=float(m[0]), activity=float(m[1]),
                                 sway=float(m[2]), objective=float(o), spread=float(s), inputs=u)
                   for (lam, b), m, o, s, u in zip(specs, metrics, objectives, spreads, inputs))
    return Frontier(scenario=scenario.name, seed=seed, points=points, grid=grid, key=key, solve_time=elapsed,
                    yardstick=scenario.yardstick)


_FIELDS = {"format", "key", "scenario", "seed", "grid", "points"}
_POINT_FIELDS = {"activity_weight", "sway_bound", "mse", "activity", "sway", "objective", "spread", "inputs"}


def _number(v, name, positive=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v < 0):
        raise ValueError(f"{name} = {v!r} is not a {'non-negative ' if positive else ''}number")
    return float(v)


def _read_cached(path: Path, key, scenario, seed, params, grid) -> Frontier | None:
    """A cached frontier, or None when absent or not trustworthy (then warn and recompute)."""
    try:
        if not path.is_file():
            return None
        d = read_cache_body(path, _FIELDS, _MAX_FILE)
        if d["format"] != FRONTIER_FORMAT or d["key"] != key or d["grid"] != grid.to_dict():
            raise ValueError("written for another problem")
        pts = d["points"]
        if not isinstance(pts, list) or not pts:
            raise ValueError("points is not a non-empty list")
        specs, U = [], []
        for i, e in enumerate(pts):
            if not isinstance(e, dict) or set(e) != _POINT_FIELDS:
                raise ValueError(f"point {i} has the wrong fields")
            u = e["inputs"]
            if not (isinstance(u, list) and len(u) == scenario.n_periods
                    and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in u)):
                raise ValueError(f"point {i}'s inputs are not {scenario.n_periods} numbers")
            u = np.asarray(u, dtype=float)
            if not (np.all(np.isfinite(u)) and u.min() >= scenario.u_min and u.max() <= scenario.u_max):
                raise ValueError(f"point {i}'s inputs are outside the bounds")
            if np.any(u[:input_delay(scenario)] != 0.0):
                raise ValueError(f"point {i}'s inputs are not 0 N over the {input_delay(scenario)} delayed periods")
            b = None if e["sway_bound"] is None else _number(e["sway_bound"], "sway_bound", True)
            specs.append((_number(e["activity_weight"], "activity_weight", True), b,
                          _number(e["objective"], "objective"), _number(e["spread"], "spread", True),
                          [_number(e[k], k, True) for k in ("mse", "activity")] + [float(e["sway"])]))
            U.append(u)
        replay = replay_metrics(scenario, seed, np.array(U), params, sway_delay=grid.sway_delay)
        for i, (spec, m) in enumerate(zip(specs, replay)):
            stored = np.array(spec[4])
            if not np.allclose(m, stored, rtol=_REPLAY_RTOL, atol=0.0, equal_nan=True):
                raise ValueError(f"point {i}'s input replays to {m.tolist()}, not the stored {stored.tolist()}")
    except (OSError, ValueError, TypeError, KeyError) as exc:
        warnings.warn(f"ignoring the cached frontier {path}: {exc}", RuntimeWarning, stacklevel=3)
        return None
    points = []
    for (lam, b, obj, spread, _), m, u in zip(specs, replay, U):
        u.setflags(write=False)
        points.append(FrontierPoint(activity_weight=lam, sway_bound=b, mse=float(m[0]), activity=float(m[1]),
                                    sway=float(m[2]), objective=obj, spread=spread, inputs=u))
    return Frontier(scenario=scenario.name, seed=int(seed), points=tuple(points), grid=grid, key=key, cached=True,
                    yardstick=scenario.yardstick)


def cache_body(frontier: Frontier) -> dict:
    """A frontier as the JSON body of its cache file (and of an entry of a stored-frontiers file)."""
    return {"format": FRONTIER_FORMAT, "key": frontier.key, "scenario": frontier.scenario, "seed": frontier.seed,
            "grid": frontier.grid.to_dict(),
            "points": [{"activity_weight": p.activity_weight, "sway_bound": p.sway_bound, "mse": p.mse,
                        "activity": p.activity, "sway": p.sway, "objective": p.objective, "spread": p.spread,
                        "inputs": [float(v) for v in p.inputs]} for p in frontier.points]}


def _write_cached(path: Path, frontier: Frontier) -> None:
    write_cache_body(path, cache_body(frontier))

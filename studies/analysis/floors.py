"""Optimal floors: the smallest whole-run MSE any admissible input reaches on a scenario.

For one run (a scenario, a seed and the plant's parameters) everything but the input is
fixed in hindsight: the reference, the disturbance realization (the forcing coefficients of
every period, :meth:`~studies.experiment.scenarios.Scenario.forcing`), the initial state,
the input bounds and the period ``dt``. The *floor* is::

    min_{u_0..u_{K-1}}  1/(K+1) sum_{k=0}^{K} (x_k - x_d,k)^2
    s.t. x_{k+1} = Phi(x_k, u_k, t_k, forcing_k),  x_0 given,  u_min <= u_k <= u_max

with ``Phi`` the plant's own period map (:attr:`ocp_crane.Plant.step_function`, ETDRK4 with
the disturbance evaluated continuously): not a design model, so no controller, however well
informed, can do better on that run. The problem and its solution are optimal control, in
:mod:`ocp_crane.ocp.hindsight` (:class:`~ocp_crane.ocp.HindsightOcp`, multiple shooting over the
whole run with IPOPT: Gauss-Newton first, on a single step as fast as the exact Hessian, 24
iterations on ``none-v1``; the exact Hessian where that stalls); this module states it for a
scenario's run, caches its answer and attaches it to a result (:func:`attach_floors`).

The floor reported is the MSE of the optimal input *replayed* through the compiled
:class:`~ocp_crane.Plant`, the same computation as :func:`~studies.run.simulation.closed_loop`
and :func:`studies.metrics.mse`: it is always achieved by a feasible input (IPOPT's own
objective agrees to ~1e-12 relative). Floors are cached on disk
(``ocp_crane.cache_dir() / "floors"``) as JSON, keyed by a hash of everything that fixes the
problem; a cached file is untrusted data: it is used only when its input is within the bounds
and replays to its stored MSE.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ocp_crane import CraneParams, cache_dir
from ocp_crane.ocp import HindsightOcp, transcribe_hindsight

from ..experiment.scenarios import Scenario
from ..metrics import evaluate
from ..run.batch import plant_for, structural_key

__all__ = ["attach_floors", "mse_floor", "Floor"]

#: Version of the floor problem and of its cache files (a change invalidates every cached floor).
FLOOR_FORMAT = 1
#: Largest cache file read [bytes] (a floor of 10 000 periods is ~250 kB).
_MAX_FILE = 4_000_000
#: Relative agreement required between a cached MSE and its replay.
_REPLAY_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class Floor:
    """The MSE floor of one run.

    Attributes
    ----------
    scenario : str
        Scenario name.
    seed : int
        The run's seed (its disturbance realization).
    mse : float
        The floor [m²]: MSE of :attr:`inputs` replayed through the compiled plant.
    inputs : ndarray, shape (K,)
        The optimal input [N] per period.
    objective : float
        IPOPT's objective [m²] at the optimum (agrees with ``mse`` to the integrator's rounding).
    status : str
        IPOPT's return status.
    iterations : int
    solve_time : float
        Wall-clock time of the solve [s] (``0`` when read from the cache).
    cached : bool
        True when read from the cache.
    key : str
        Hash of the problem (:func:`floor_key`).
    """

    scenario: str
    seed: int
    mse: float
    inputs: np.ndarray
    objective: float
    status: str
    iterations: int
    solve_time: float
    cached: bool
    key: str


def floor_folder() -> Path:
    """Where floors are cached: ``ocp_crane.cache_dir() / "floors"``."""
    return cache_dir() / "floors"


def _problem(scenario: Scenario, seed: int, params: CraneParams | None):
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed = {seed!r} is not allowed: must be an integer >= 0")
    params = scenario.plant if params is None else params
    if not isinstance(params, CraneParams):
        raise ValueError(f"params must be a CraneParams or None, got {type(params).__name__}")
    plant = plant_for(params, scenario.dt)
    p = plant.param_vector(params)
    forcing = scenario.forcing([int(seed)], plant.n_sines)[:, 0, :]
    ref = scenario.reference_array()
    x0 = plant.model.rest_state(scenario.x0)
    return plant, p, forcing, ref, x0, params


def floor_key(scenario: Scenario, seed: int, params: CraneParams | None = None) -> str:
    """Hash [hex] of everything that fixes the floor problem of a run.

    The plant's structure and run-time parameters, ``dt``, the initial state, the sampled
    reference, the forcing of every period (so the seed enters through its realization), the
    input bounds and :data:`FLOOR_FORMAT`. The scenario's name does not enter: two names for
    the same problem share a floor, a changed scenario under an old name does not.
    """
    plant, p, forcing, ref, x0, params = _problem(scenario, seed, params)
    h = hashlib.sha256()
    head = {"format": FLOOR_FORMAT, "structure": list(structural_key(params)), "dt": scenario.dt,
            "u": [scenario.u_min, scenario.u_max], "method": plant.method, "substeps": plant.substeps}
    h.update(json.dumps(head, sort_keys=True).encode())
    for arr in (p, x0, ref, forcing):
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    return h.hexdigest()


def replay_mse(scenario: Scenario, seed: int, inputs, params: CraneParams | None = None) -> float:
    """Whole-run MSE [m²] of an open-loop input sequence on the run's plant.

    Parameters
    ----------
    scenario, seed, params
        The run (as :func:`mse_floor`).
    inputs : array_like, shape (K,)
        Input [N] held over each period.

    Returns
    -------
    float
        ``mean_k (x_k - x_d,k)^2`` over ``k = 0..K``, the states stepped by the compiled plant
        exactly as :func:`~studies.run.simulation.closed_loop` steps them.
    """
    plant, p, forcing, ref, x0, _ = _problem(scenario, seed, params)
    u = np.asarray(inputs, dtype=float).reshape(-1)
    K = scenario.n_periods
    if u.shape != (K,):
        raise ValueError(f"inputs has shape {u.shape}: expected ({K},)")
    C0 = plant.model.output_matrix[0]
    X = x0[None, :]
    pos = np.empty(K + 1)
    pos[0] = float(X[0] @ C0)
    for k in range(K):
        # the batch call, as closed_loop makes it (same compiled code, same bits)
        X = plant.step(X, u[k:k + 1], k * scenario.dt, forcing[k][None, :], p[None, :])
        pos[k + 1] = float(X[0] @ C0)
    return float(np.mean((pos - ref[:, 0]) ** 2))


def mse_floor(scenario: Scenario, seed: int, *, params: CraneParams | None = None, cache: bool = True,
              tol: float = 1e-10, max_iter: int = 300) -> Floor:
    """The MSE floor of one run (module docstring), from the cache or solved.

    Parameters
    ----------
    scenario : Scenario
    seed : int
        The run's seed (``scenario.run_seeds(n)[i]``), which fixes its disturbance noise.
    params : CraneParams, optional
        The plant of the run (a campaign's drawn parameters); default ``scenario.plant``.
    cache : bool
        Read and write ``floor_folder()``.
    tol, max_iter
        IPOPT's tolerance and iteration limit.

    Returns
    -------
    Floor

    Raises
    ------
    RuntimeError
        When IPOPT does not converge (the status is in the message); nothing is cached then.
    """
    key = floor_key(scenario, seed, params)
    path = floor_folder() / f"{scenario.name}-{int(seed)}-{key[:24]}.json"
    if cache:
        hit = _read_cached(path, key, scenario, seed, params)
        if hit is not None:
            return hit
    floor = _solve(scenario, int(seed), params, key, tol, max_iter)
    if cache:
        _write_cached(path, floor)
    return floor


def _solve(scenario, seed, params, key, tol, max_iter) -> Floor:
    plant, p, forcing, ref, x0, params = _problem(scenario, seed, params)
    problem = HindsightOcp(plant=plant, params=p, forcing=forcing, reference=ref[:, 0], x0=x0,
                           u_min=scenario.u_min, u_max=scenario.u_max)
    try:
        sol = transcribe_hindsight(problem, tol=tol, max_iter=max_iter)
    except RuntimeError as exc:
        raise RuntimeError(f"MSE floor of {scenario.name} seed {seed}: {exc}") from None
    return Floor(scenario=scenario.name, seed=seed, mse=replay_mse(scenario, seed, sol.inputs, params),
                 inputs=sol.inputs, objective=sol.objective, status=sol.status, iterations=sol.iterations,
                 solve_time=sol.solve_time, cached=False, key=key)


_FIELDS = {"format", "key", "scenario", "seed", "mse", "objective", "status", "iterations", "inputs"}


def _read_cached(path: Path, key, scenario, seed, params) -> Floor | None:
    """A cached floor, or None when absent or not trustworthy (then warn and recompute)."""
    try:
        if not path.is_file():
            return None
        d = read_cache_body(path, _FIELDS, _MAX_FILE)
        if d["format"] != FLOOR_FORMAT or d["key"] != key:
            raise ValueError("written for another problem")
        u = d["inputs"]
        if not (isinstance(u, list) and len(u) == scenario.n_periods
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in u)):
            raise ValueError(f"inputs are not {scenario.n_periods} numbers")
        u = np.asarray(u, dtype=float)
        if not (np.all(np.isfinite(u)) and u.min() >= scenario.u_min and u.max() <= scenario.u_max):
            raise ValueError("inputs are outside the bounds")
        stored = d["mse"]
        if not (isinstance(stored, float) and math.isfinite(stored) and stored > 0):
            raise ValueError(f"mse = {stored!r} is not a positive number")
        replay = replay_mse(scenario, seed, u, params)
        if abs(replay - stored) > _REPLAY_RTOL * stored:
            raise ValueError(f"its input replays to MSE {replay!r}, not the stored {stored!r}")
        objective = d["objective"]
        if not isinstance(objective, float):
            raise ValueError("objective is not a number")
    except (OSError, ValueError, TypeError, KeyError) as exc:
        warnings.warn(f"ignoring the cached floor {path}: {exc}", RuntimeWarning, stacklevel=3)
        return None
    u.setflags(write=False)
    return Floor(scenario=scenario.name, seed=int(seed), mse=replay, inputs=u, objective=objective,
                 status=str(d["status"]), iterations=int(d["iterations"]), solve_time=0.0, cached=True,
                 key=key)


def _write_cached(path: Path, floor: Floor) -> None:
    body = {"format": FLOOR_FORMAT, "key": floor.key, "scenario": floor.scenario, "seed": floor.seed,
            "mse": floor.mse, "objective": floor.objective, "status": floor.status,
            "iterations": floor.iterations, "inputs": [float(v) for v in floor.inputs]}
    write_cache_body(path, body)


def read_cache_body(path: Path, fields: set, max_bytes: int) -> dict:
    """The JSON object of a cache file with exactly ``fields``; ValueError when it is not one."""
    if path.stat().st_size > max_bytes:
        raise ValueError(f"larger than {max_bytes} bytes")
    d = json.loads(path.read_text())
    if not isinstance(d, dict) or set(d) != fields:
        raise ValueError(f"fields {sorted(d) if isinstance(d, dict) else type(d).__name__}, expected {sorted(fields)}")
    return d


def write_cache_body(path: Path, body: dict) -> None:
    """Write ``body`` as JSON to ``path`` atomically (a concurrent reader sees the old file or the whole new one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, staged = tempfile.mkstemp(dir=path.parent, suffix=".json.tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(body, fh)
    os.replace(staged, path)


def attach_floors(result, *, cache: bool = True):
    """``result`` with each run's MSE floor: the ``mse_floor`` column and ``excess_mse`` filled in.

    One floor per run (its scenario, seed and drawn plant: the chunk plan of the result's
    campaign), for the runs whose time series were kept (``keep_series=True``, as
    :func:`studies.run_study` does); the others get NaN. The kept series get
    :attr:`~studies.result.Result.mse_floor`, and ``excess_mse`` is the metric of them.

    Parameters
    ----------
    result : studies.run.campaign_result.CampaignResult
        With its campaign (an execution of this process).
    cache : bool
        Use the floor cache.

    Returns
    -------
    CampaignResult

    Raises
    ------
    ValueError
        A result without its campaign (read back from a folder).
    """
    if result.campaign is None:
        raise ValueError(f"result {result.name!r} has no campaign (read from a folder?): floors need the runs' plan")
    plan = {(ch.name, d): (ch.scenario, prm) for ch in result.campaign.chunks() for d, prm in zip(ch.draws, ch.params)}
    series, memo = dict(result.series), {}
    floors, excess = [], []
    for row in result.runs[["scenario", "controller", "draw", "seed"]].itertuples(index=False):
        key = (row.scenario, row.controller, int(row.draw))
        if key not in series:
            floors.append(math.nan)
            excess.append(math.nan)
            continue
        sc, prm = plan[(row.scenario, int(row.draw))]
        problem = floor_key(sc, int(row.seed), prm)
        if problem not in memo:
            memo[problem] = mse_floor(sc, int(row.seed), params=prm, cache=cache).mse
        series[key] = r = dataclasses.replace(series[key], mse_floor=memo[problem])
        floors.append(memo[problem])
        excess.append(evaluate(r, ["excess_mse"])["excess_mse"] if r.outcome.finished else math.nan)
    runs = result.runs.assign(mse_floor=floors, excess_mse=excess)
    return dataclasses.replace(result, runs=runs, series=series)

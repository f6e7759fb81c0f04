"""Optimal floors: the smallest whole-run MSE any admissible input reaches on a scenario.

For one run (a scenario, a seed and the plant's parameters) everything but the input is
fixed in hindsight: the reference, the disturbance realization (the forcing coefficients of
every period, :meth:`~studies.experiment.scenarios.Scenario.forcing`), the initial state,
the input bounds and the period ``dt``. The *floor* is::

    min_{u_0..u_{K-1}}  1/(K+1) sum_{k=0}^{K} (x_k - x_d,k)^2
    s.t. x_{k+1} = Phi(x_k, u_k, t_k, forcing_k),  x_0 given,  u_min <= u_k <= u_max

with ``Phi`` the plant's own period map (:attr:`ocp_crane.Plant.step_function`, ETDRK4 with
the disturbance evaluated continuously): not a design model, so no controller, however well
informed, can do better on that run. It is solved by direct multiple shooting over the whole
run with IPOPT: first with the Hessian of the cost only (Gauss-Newton: on a single step the
drag's curvature is tiny and it converges in as many iterations as the exact one, 24 on
``none-v1``, at about half the cost), and if that stalls (target switching, where the drag
matters) with the exact Hessian.

The floor reported is the MSE of the optimal input *replayed* through the compiled
:class:`~ocp_crane.Plant`, the same computation as :func:`~studies.run.simulation.closed_loop`
and :func:`studies.metrics.mse`: it is always achieved by a feasible input (IPOPT's own
objective agrees to ~1e-12 relative). Floors are cached on disk
(``ocp_crane.cache_dir() / "floors"``) as JSON, keyed by a hash of everything that fixes the
problem; a cached file is untrusted data: it is used only when its input is within the bounds
and replays to its stored MSE.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ocp_crane import CraneModel, CraneParams, Plant, cache_dir

from ..experiment.scenarios import Scenario
from .batch import plant_for, structural_key

__all__ = ["Floor", "mse_floor", "floor_key", "replay_mse", "floor_folder", "attach_floors", "FLOOR_FORMAT"]

#: Version of the floor problem and of its cache files (a change invalidates every cached floor).
FLOOR_FORMAT = 1
#: Largest cache file read [bytes] (a floor of 10 000 periods is ~250 kB).
_MAX_FILE = 4_000_000
#: Iterations of the Gauss-Newton attempt before the exact Hessian takes over.
GN_ITERATIONS = 60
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
    K, dt, nx = scenario.n_periods, scenario.dt, plant.model.nx
    # the plant's period map in the CasADi VM (differentiable); the compiled replay is the same code
    sym = Plant(CraneModel(params), dt=dt, compiled=False, substeps=plant.substeps)
    etd = sym.etd_coefficients(p)  # the map's constant matrices for these parameters
    C0 = plant.model.output_matrix[0]

    X = ca.MX.sym("X", nx, K)                     # x_1..x_K
    U = ca.MX.sym("U", 1, K)
    Xall = ca.horzcat(ca.DM(x0), X)
    step = sym.step_function.expand().map(K, "serial")  # SX per period: its Jacobian is built once
    Xn = step(Xall[:, :K], U, ca.DM(np.arange(K) * dt).T, ca.DM(forcing.T), ca.repmat(ca.DM(p), 1, K),
              ca.repmat(ca.DM(etd), 1, K))
    g = ca.reshape(Xn - X, -1, 1)
    e = ca.mtimes(ca.DM(C0).T, Xall) - ca.DM(ref[:, 0]).T
    J = ca.sumsqr(e) / (K + 1)
    w = ca.vertcat(ca.reshape(X, -1, 1), U.T)
    # Hessian of the cost (constant): 2/(K+1) c0 c0' on every state block, nothing on the inputs
    blk = 2.0 / (K + 1) * np.outer(C0, C0)
    Hc = ca.DM(blk)
    Hfull = ca.sparsify(ca.triu(ca.diagcat(*([Hc] * K), ca.DM.zeros(K, K))))
    lf, lg = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
    hess = ca.Function("nlp_hess_l", [w, ca.MX.sym("p", 0), lf, lg], [lf * ca.MX(Hfull)],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    # start from the free response (u = 0): a feasible trajectory
    xs = [x0]
    for k in range(K):
        xs.append(plant.step(xs[-1], 0.0, k * dt, forcing[k], p))
    w0 = np.r_[np.array(xs[1:]).reshape(-1), np.zeros(K)]
    lbx = np.r_[np.full(nx * K, -np.inf), np.full(K, scenario.u_min)]
    ubx = np.r_[np.full(nx * K, np.inf), np.full(K, scenario.u_max)]
    # the Gauss-Newton Hessian (the cost's) first: enough for a single step (24 iterations on
    # none-v1); the drag's curvature matters for target switching, where it stalls: then the
    # exact Hessian (27 iterations on a 12 s switch, ~2x the cost per iteration)
    elapsed, iterations = 0.0, 0
    for hessian, limit in (("gauss-newton", min(GN_ITERATIONS, max_iter)), ("exact", max_iter)):
        opts = {"print_time": False, "error_on_fail": False,
                "ipopt": {"print_level": 0, "sb": "yes", "tol": tol, "max_iter": limit}}
        if hessian == "gauss-newton":
            opts["hess_lag"] = hess
        solver = ca.nlpsol("mse_floor", "ipopt", {"x": w, "f": J, "g": g}, opts)
        start = time.perf_counter()
        out = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        elapsed += time.perf_counter() - start
        stats = solver.stats()
        iterations += int(stats.get("iter_count", 0))
        status = str(stats.get("return_status", ""))
        if status in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            break
    else:
        raise RuntimeError(f"MSE floor of {scenario.name} seed {seed}: IPOPT stopped with {status!r} "
                           f"after {iterations} iterations (Gauss-Newton, then exact Hessian)")
    status = f"{status} ({hessian})"
    u = np.clip(np.array(out["x"][nx * K:]).reshape(-1), scenario.u_min, scenario.u_max)
    u.setflags(write=False)
    return Floor(scenario=scenario.name, seed=seed, mse=replay_mse(scenario, seed, u, params), inputs=u,
                 objective=float(out["f"]), status=status, iterations=iterations,
                 solve_time=elapsed, cached=False, key=key)


_FIELDS = {"format", "key", "scenario", "seed", "mse", "objective", "status", "iterations", "inputs"}


def _read_cached(path: Path, key, scenario, seed, params) -> Floor | None:
    """A cached floor, or None when absent or not trustworthy (then warn and recompute)."""
    try:
        if not path.is_file():
            return None
        if path.stat().st_size > _MAX_FILE:
            raise ValueError(f"larger than {_MAX_FILE} bytes")
        d = json.loads(path.read_text())
        if not isinstance(d, dict) or set(d) != _FIELDS:
            raise ValueError(f"fields {sorted(d) if isinstance(d, dict) else type(d).__name__}, "
                             f"expected {sorted(_FIELDS)}")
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
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {"format": FLOOR_FORMAT, "key": floor.key, "scenario": floor.scenario, "seed": floor.seed,
            "mse": floor.mse, "objective": floor.objective, "status": floor.status,
            "iterations": floor.iterations, "inputs": [float(v) for v in floor.inputs]}
    fd, staged = tempfile.mkstemp(dir=path.parent, suffix=".json.tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(body, fh)
    os.replace(staged, path)  # atomic: a concurrent reader sees the old file or the whole new one


def attach_floors(results, scenarios: dict, *, params=None, cache: bool = True) -> list:
    """The results with :attr:`~studies.result.Result.mse_floor` set (one floor per scenario and seed).

    Parameters
    ----------
    results : sequence of Result
        Runs (their ``scenario`` and ``seed`` name the floor problem).
    scenarios : dict
        ``{name: Scenario}``.
    params : sequence of CraneParams, optional
        The plant of each run (a campaign's draws); default: each scenario's ``plant``.
    cache : bool
        Use the floor cache.

    Returns
    -------
    list of Result
    """
    import dataclasses

    out, memo = [], {}
    for i, r in enumerate(results):
        p = None if params is None else params[i]
        key = (r.scenario, r.seed, None if p is None else floor_key(scenarios[r.scenario], int(r.seed), p))
        if key not in memo:
            memo[key] = mse_floor(scenarios[r.scenario], int(r.seed), params=p, cache=cache).mse
        out.append(dataclasses.replace(r, mse_floor=memo[key]))
    return out

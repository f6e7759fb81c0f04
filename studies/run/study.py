"""The study runner: controllers x scenarios x seeds, batched, written to a folder.

A study runs every controller on every scenario for ``n_seeds`` seeds. Runs that share a
plant structure, controller period, duration, design model, input bounds and sensor noise
are one batch (the controllers are batch-first): for one controller, the step scenarios
``none``, ``low``, ``high`` and ``random`` with all their seeds are a single
:func:`~studies.run.simulation.closed_loop` call. Every controller sees the same disturbance
samples: the noise depends on the run's seed only (:meth:`Scenario.run_seeds`).

The output is a tidy :class:`pandas.DataFrame` (one row per run: controller, scenario,
seed, status, every metric of :data:`studies.metrics.METRICS`) and the runs' time series;
:meth:`StudyResult.write` stores them as CSV and JSON (no pickles) with the package
versions and the seeds, and :func:`load_study` reads them back.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import importlib.metadata
import importlib.util
import json
import math
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from controllers.base import Controller, ControllerError
from ocp_crane import SimulationDiverged

from ..metrics import METRICS, evaluate
from ..result import Result
from ..experiment.scenarios import Scenario, get_scenario, plant_for, structural_key
from .simulation import closed_loop

__all__ = ["ControllerSpec", "controller_spec", "available_controllers", "run_study", "StudyResult",
           "load_study", "package_versions", "mark_validity", "attach_floors"]

#: Packages whose versions a study records.
_PACKAGES = ("ocp-crane", "numpy", "scipy", "casadi", "control", "pandas", "matplotlib", "torch", "tqdm")


@dataclass(frozen=True)
class ControllerSpec:
    """How a study builds a controller for a scenario.

    Attributes
    ----------
    name : str
        Name in tables and file names.
    factory : callable
        ``factory(scenario) -> Controller``: a fresh controller designed with
        ``scenario.design_params``, period ``scenario.dt`` and bounds ``scenario.u_min/u_max``.
    """

    name: str
    factory: Callable[[Scenario], Controller]


def _registry_factory(name: str, options: dict):
    def factory(sc: Scenario) -> Controller:
        from controllers import make_controller

        return make_controller(name, design_params=sc.design_params, dt=sc.dt, u_min=sc.u_min,
                               u_max=sc.u_max, **options)
    return factory


def controller_spec(controller, **options) -> ControllerSpec:
    """A :class:`ControllerSpec` from a registry name, a spec, or ``factory(scenario)``.

    Parameters
    ----------
    controller : str, ControllerSpec or callable
        A name of :data:`controllers.CONTROLLER_NAMES` (built with
        :func:`controllers.make_controller` and ``options``), a spec, or a factory
        ``factory(scenario) -> Controller`` (named by the controller's ``name``).

    Raises
    ------
    ValueError
        For an unknown name, listing the available ones.
    """
    if isinstance(controller, ControllerSpec):
        return controller
    if isinstance(controller, str):
        allowed = available_controllers()
        if controller not in allowed:
            raise ValueError(f"unknown controller {controller!r}: allowed are {', '.join(allowed)}")
        return ControllerSpec(controller, _registry_factory(controller, options))
    if callable(controller):
        name = getattr(controller, "name", None) or getattr(controller, "__name__", "controller")
        return ControllerSpec(str(name), controller)
    raise ValueError(f"controller = {controller!r} is not allowed: give a name, a ControllerSpec "
                     "or a factory(scenario) -> Controller")


def available_controllers() -> tuple[str, ...]:
    """Registered controller names whose module exists, in table order."""
    try:
        import controllers
        names, registry = controllers.CONTROLLER_NAMES, controllers._REGISTRY
    except (ImportError, AttributeError):
        return ()
    out = []
    for name in names:
        module = registry[name].partition(":")[0]
        if importlib.util.find_spec(module) is not None:
            out.append(name)
    return tuple(out)


def package_versions() -> dict[str, str | None]:
    """Installed versions of the packages a result depends on (``None``: not installed)."""
    out = {"python": platform.python_version()}
    for pkg in _PACKAGES:
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


@dataclass
class StudyResult:
    """What :func:`run_study` returns.

    Attributes
    ----------
    runs : pandas.DataFrame
        One row per run: ``controller``, ``scenario``, ``seed_index``, ``seed``, ``status``
        and one column per metric (:data:`studies.metrics.METRICS`, units there).
    results : list of Result
        The runs that produced a time series (diverged runs end early; a controller that
        failed leaves none), in the order of ``runs``.
    manifest : dict
        Controllers, scenarios (as dicts), seeds, package versions, time of the study.
    """

    runs: "object"
    results: list
    manifest: dict

    def select(self, *, controller: str | None = None, scenario: str | None = None,
               seed_index: int | None = None) -> list[Result]:
        """The results matching every given field."""
        out = []
        for r in self.results:
            if controller is not None and r.controller != controller:
                continue
            if scenario is not None and r.scenario != scenario:
                continue
            if seed_index is not None and r.meta.get("seed_index") != seed_index:
                continue
            out.append(r)
        return out

    def write(self, out, *, timeseries: bool = True) -> Path:
        """Write ``runs.csv``, ``manifest.json`` and ``timeseries/*.csv`` under ``out``.

        Parameters
        ----------
        out : path
            Folder (created).
        timeseries : bool
            Also write each run's time series, ``timeseries/<scenario>__<controller>__<seed_index>.csv``.

        Returns
        -------
        pathlib.Path
            The folder.
        """
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        self.runs.to_csv(out / "runs.csv", index=False)
        (out / "manifest.json").write_text(json.dumps(self.manifest, indent=2, default=_json_default))
        if timeseries:
            ts = out / "timeseries"
            ts.mkdir(exist_ok=True)
            for r in self.results:
                r.to_pandas().to_csv(ts / _series_name(r.scenario, r.controller, r.meta.get("seed_index", 0)))
        return out


def _series_name(scenario, controller, seed_index) -> str:
    return f"{scenario}__{controller}__{int(seed_index)}.csv"


def _json_default(obj):
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if dataclasses.is_dataclass(obj):
        return dataclasses.asdict(obj)
    return str(obj)


def load_study(folder):
    """Read a study written by :meth:`StudyResult.write`.

    Returns
    -------
    runs : pandas.DataFrame
        ``runs.csv``.
    manifest : dict
        ``manifest.json``.
    series : callable
        ``series(scenario, controller, seed_index=0) -> DataFrame`` indexed by time [s].
    """
    import pandas as pd

    folder = Path(folder)
    runs = pd.read_csv(folder / "runs.csv")
    manifest = json.loads((folder / "manifest.json").read_text())

    def series(scenario, controller, seed_index=0):
        return pd.read_csv(folder / "timeseries" / _series_name(scenario, controller, seed_index), index_col="time")

    return runs, manifest, series


def _group_key(sc: Scenario):
    return (structural_key(sc.plant), sc.dt, sc.n_periods, sc.design_params, sc.u_min, sc.u_max,
            sc.measurement_noise)


def _scenario_meta(sc: Scenario) -> dict:
    mv = sc.reference.last_move
    return {"move": {"time": mv.time, "start": mv.start, "target": mv.target}, "u_min": sc.u_min,
            "u_max": sc.u_max, "mismatch": sc.mismatch, "reference": sc.reference.kind,
            "disturbance": sc.disturbance.name, "entry": sc.disturbance.entry}


def _simulate(spec: ControllerSpec, scs: list[Scenario], n_seeds: int, throw: bool) -> list[Result]:
    """One batched closed loop for scenarios of one group."""
    first = scs[0]
    plant = plant_for(first.plant, first.dt)
    seeds, refs, forcing, x0, params, tags = [], [], [], [], [], []
    for sc in scs:
        s = sc.run_seeds(n_seeds)
        seeds += s
        refs.append(np.broadcast_to(sc.reference_array()[:, None, :], (sc.n_periods + 1, n_seeds, 3)))
        forcing.append(sc.forcing(s, plant.n_sines))
        x0.append(np.broadcast_to(plant.model.rest_state(sc.x0), (n_seeds, plant.model.nx)))
        params += [sc.plant] * n_seeds
        tags += [(sc, i) for i in range(n_seeds)]
    controller = spec.factory(first)
    results = closed_loop(plant, controller, reference=np.concatenate(refs, axis=1),
                          forcing=np.concatenate(forcing, axis=1), x0=np.concatenate(x0, axis=0),
                          seeds=seeds, measurement_noise=first.measurement_noise, throw=throw,
                          params=params)
    out = []
    for r, (sc, i) in zip(results, tags):
        meta = {**_scenario_meta(sc), "seed_index": i}
        out.append(mark_validity(dataclasses.replace(r, controller=spec.name, scenario=sc.name, meta=meta), sc))
    return out


def mark_validity(result: Result, scenario: Scenario) -> Result:
    """``result`` with :attr:`~studies.result.Result.invalid` set (and, for a run that reached
    its end, ``status``) when it left the scenario's validity envelope
    (:attr:`~studies.experiment.scenarios.Scenario.validity`); unchanged otherwise."""
    why = scenario.validity.check(result, scenario)
    if why is None:
        return result
    return dataclasses.replace(result, invalid=why, status=why if result.ok else result.status)


def attach_floors(results: Sequence[Result], scenarios: dict, *, cache: bool = True) -> list[Result]:
    """The results with :attr:`~studies.result.Result.mse_floor` set (:func:`studies.run.floors.mse_floor`).

    Parameters
    ----------
    results : sequence of Result
        Runs of a study (their ``scenario`` and ``seed`` name the floor problem; the plant is
        the scenario's).
    scenarios : dict
        ``{name: Scenario}``.
    cache : bool
        Use the floor cache.
    """
    from .floors import mse_floor

    out, memo = [], {}
    for r in results:
        key = (r.scenario, r.seed)
        if key not in memo:
            memo[key] = mse_floor(scenarios[r.scenario], int(r.seed), cache=cache).mse
        out.append(dataclasses.replace(r, mse_floor=memo[key]))
    return out


def _failed_row(spec, sc, i, seed, message):
    row = {"controller": spec.name, "scenario": sc.name, "seed_index": i, "seed": seed,
           "status": message, "duration": 0.0}
    row.update({m: math.nan for m in METRICS})
    return row


def run_study(controllers: Sequence, scenarios: Sequence, *, n_seeds: int = 1, throw: bool = False,
              progress: bool | None = None, controller_options: dict | None = None,
              floors: bool = False) -> StudyResult:
    """Run every controller on every scenario for ``n_seeds`` seeds.

    Parameters
    ----------
    controllers : sequence of str, ControllerSpec or factory
        See :func:`controller_spec`.
    scenarios : sequence of Scenario or str
        Scenarios or their names (:func:`~studies.experiment.scenarios.get_scenario`).
    n_seeds : int
        Runs per (controller, scenario), >= 1; run ``i`` has seed ``scenario.run_seeds(n)[i]``.
    throw : bool
        ``False`` (default): a diverging run is recorded with its reason as ``status`` and
        the study goes on; a controller error fails only its scenario's runs. ``True``: raise.
    progress : bool, optional
        Show a tqdm progress bar (on stderr); default: when the study has 50 runs or more.
    controller_options : dict, optional
        ``{name: {option: value}}`` passed to :func:`controllers.make_controller`.
    floors : bool
        Also compute each run's MSE floor (:mod:`studies.run.floors`, cached on disk), so that
        ``excess_mse`` and the ``mse_floor`` column are filled; off by default (a cold floor
        costs ~15 s per scenario and seed).

    A run that leaves its scenario's validity envelope has ``status = "invalid: ..."`` (time
    and state) and is kept in the table (:func:`studies.analysis.tables.summarize` counts it
    and leaves it out of the means).

    Returns
    -------
    StudyResult

    Raises
    ------
    ValueError
        Unknown controller or scenario, bad ``n_seeds``.
    """
    import pandas as pd
    from tqdm.auto import tqdm

    if isinstance(n_seeds, bool) or not isinstance(n_seeds, (int, np.integer)) or n_seeds < 1:
        raise ValueError(f"n_seeds = {n_seeds!r} is not allowed: must be an integer >= 1")
    options = controller_options or {}
    specs = [controller_spec(c, **options.get(c, {})) if isinstance(c, str) else controller_spec(c)
             for c in controllers]
    scs = [get_scenario(s) if isinstance(s, str) else s for s in scenarios]
    for s in scs:
        if not isinstance(s, Scenario):
            raise ValueError(f"scenario {s!r} is not allowed: give a Scenario or a scenario name")
    if not specs or not scs:
        raise ValueError("a study needs at least one controller and one scenario")
    groups: dict = {}
    for sc in scs:
        groups.setdefault(_group_key(sc), []).append(sc)
    n_runs = len(specs) * len(scs) * n_seeds
    bar = tqdm(total=n_runs, unit="run", desc="study", disable=not (n_runs >= 50 if progress is None else progress))

    by_run: dict = {}
    for spec in specs:
        for members in groups.values():
            bar.set_postfix_str(f"{spec.name} on {', '.join(s.name for s in members)}", refresh=False)
            for batch in _batches(spec, members, n_seeds, throw):
                for sc, i, seed, item in batch:
                    by_run[(spec.name, sc.name, i)] = (seed, item)
            bar.update(len(members) * n_seeds)
    bar.close()

    rows, results = [], []
    for spec in specs:
        for sc in scs:
            for i, seed in enumerate(sc.run_seeds(n_seeds)):
                _, item = by_run[(spec.name, sc.name, i)]
                if isinstance(item, Result):
                    if floors:
                        item = attach_floors([item], {sc.name: sc})[0]
                    row = {"controller": spec.name, "scenario": sc.name, "seed_index": i, "seed": seed,
                           "status": item.status, "duration": float(item.time[-1])}
                    row.update(evaluate(item))
                    if floors:
                        row["mse_floor"] = item.mse_floor
                    results.append(item)
                    rows.append(row)
                else:
                    rows.append(_failed_row(spec, sc, i, seed, item))
    runs = pd.DataFrame(rows)
    manifest = {
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "controllers": [s.name for s in specs],
        "scenarios": {sc.name: sc.to_dict() for sc in scs},
        "n_seeds": int(n_seeds),
        "seeds": {sc.name: sc.run_seeds(n_seeds) for sc in scs},
        "metrics": {m.name: {"unit": m.unit, "label": m.label, "doc": (m.function.__doc__ or "").strip()}
                    for m in METRICS.values()},
        "versions": package_versions(),
    }
    return StudyResult(runs=runs, results=results, manifest=manifest)


def _batches(spec, members, n_seeds, throw):
    """Yield lists of ``(scenario, seed_index, seed, Result or failure message)``."""
    try:
        results = _simulate(spec, members, n_seeds, throw)
    except (ControllerError, SimulationDiverged, ValueError) as exc:
        if throw:
            raise
        if len(members) > 1:  # find which scenario fails: run them one at a time
            for sc in members:
                yield from _batches(spec, [sc], n_seeds, throw)
            return
        sc = members[0]
        msg = f"failed: {type(exc).__name__}: {exc}"
        yield [(sc, i, seed, msg) for i, seed in enumerate(sc.run_seeds(n_seeds))]
        return
    by_name = {sc.name: sc for sc in members}
    yield [(by_name[r.scenario], r.meta["seed_index"], r.seed, r) for r in results]

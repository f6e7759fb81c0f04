"""``run_study``: controllers x scenarios x seeds, in memory, with the time series kept.

A study is a campaign preset (:class:`~studies.experiment.campaign.Campaign`): no parameter
ranges, each scenario's own seeds (:meth:`Scenario.run_seeds`), run serially in this process
by the one pipeline (:func:`studies.run.pipeline.execute_campaign`), every metric of
:data:`studies.metrics.METRICS` evaluated and every run's time series kept. Every controller
sees the same disturbance samples: the noise depends on the run's seed only.

The output is a tidy :class:`pandas.DataFrame` (one row per run: controller, scenario,
seed, status, every metric) and the runs' time series; :meth:`StudyResult.write` stores them
as CSV and JSON (no pickles) with the package versions and the seeds, and :func:`load_study`
reads them back.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..experiment.campaign import Campaign
from ..experiment.scenarios import MAX_SEEDS, Scenario, get_scenario
from ..experiment.specs import controller_spec
from ..metrics import METRICS
from ..result import Result
from .batch import metric_row
from .floors import attach_floors
from .pipeline import execute_campaign
from .store import package_versions

__all__ = ["StudyResult", "load_study", "run_study"]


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
        Controllers, scenarios (as dicts), seeds, package versions, configuration hash, time
        of the study.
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
        from ..units import PARAM_UNITS, write_units

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        self.runs.to_csv(out / "runs.csv", index=False)
        write_units(out / "runs.csv", self.runs.columns)  # runs.units.json
        manifest = {**self.manifest, "units": {"scenario plant and design parameters": PARAM_UNITS,
                                               "scenario": {"duration": "s", "dt": "s", "x0": "m",
                                                            "u_min": "N", "u_max": "N"}}}
        (out / "manifest.json").write_text(json.dumps(manifest, indent=2, default=_json_default))
        if timeseries:
            ts = out / "timeseries"
            ts.mkdir(exist_ok=True)
            columns = {}
            for r in self.results:
                df = r.to_pandas()
                df.to_csv(ts / _series_name(r.scenario, r.controller, r.meta.get("seed_index", 0)))
                columns.update(dict.fromkeys(["time", *df.columns]))
            if self.results:  # one sidecar for the folder: every series shares these columns
                write_units(ts / "timeseries.csv", columns, extra={"file": "*.csv"})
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


def run_study(controllers: Sequence, scenarios: Sequence, *, n_seeds: int = 1, throw: bool = False,
              progress: bool | None = None, controller_options: dict | None = None,
              seed_indices: Sequence[int] | None = None, floors: bool = False,
              sensitivity: bool = False, information: str = "preview") -> StudyResult:
    """Run every controller on every scenario for ``n_seeds`` seeds.

    Parameters
    ----------
    controllers : sequence of str, ControllerSpec or factory
        See :func:`~studies.experiment.specs.controller_spec`.
    scenarios : sequence of Scenario or str
        Scenarios or their names (:func:`~studies.experiment.scenarios.get_scenario`).
    n_seeds : int
        Runs per (controller, scenario), >= 1; run ``i`` has seed ``scenario.run_seeds(n)[i]``.
    throw : bool
        ``False`` (default): a failing run is recorded with its reason as ``status`` (and NaN
        metrics) and the study goes on. ``True``: raise.
    progress : bool, optional
        Show a tqdm progress bar (on stderr); default: when the study has 50 runs or more.
    controller_options : dict, optional
        ``{name: {option: value}}`` passed to :func:`controllers.make_controller`.
    seed_indices : sequence of int, optional
        Run only these run indices (seeds ``scenario.run_seeds(indices=...)``) instead of
        ``0..n_seeds-1``: ``[i]`` simulates run ``i`` alone.
    floors : bool
        Also compute each run's MSE floor (:mod:`studies.run.floors`, cached on disk): fills the
        ``mse_floor`` column and ``excess_mse``; off by default (a cold floor costs ~15-40 s
        per scenario and seed, a cached one ~50 ms).
    sensitivity : bool
        Also run each run nudged by one ulp and record ``sensitivity`` and ``sensitive``
        (:attr:`Campaign.sensitivity <studies.experiment.campaign.Campaign>`).
    information : {"preview", "sample"}
        The information setting (:attr:`Campaign.information <studies.experiment.campaign.Campaign>`;
        docs/decisions.md#information-settings), recorded in the manifest.

    A run that leaves its scenario's validity envelope has ``status = "invalid: ..."`` (time
    and state): it keeps its metrics in the table, and :func:`studies.analysis.tables.summarize`
    and the statistics count it and leave it out.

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

    if seed_indices is None and (isinstance(n_seeds, bool) or not isinstance(n_seeds, (int, np.integer))
                                 or not 1 <= n_seeds <= MAX_SEEDS):
        raise ValueError(f"n_seeds = {n_seeds!r} is not allowed: must be an integer in [1, {MAX_SEEDS}]")
    options = controller_options or {}
    scs = [get_scenario(s) if isinstance(s, str) else s for s in scenarios]
    for s in scs:
        if not isinstance(s, Scenario):
            raise ValueError(f"scenario {s!r} is not allowed: give a Scenario or a scenario name")
    specs = [controller_spec(c, **options.get(c, {})) if isinstance(c, str)
             else controller_spec(c, scenario=scs[0] if scs else None) for c in controllers]
    if not specs or not scs:
        raise ValueError("a study needs at least one controller and one scenario")
    indices = list(range(n_seeds)) if seed_indices is None else list(seed_indices)
    if seed_indices is not None:
        scs[0].run_seeds(indices=indices)  # checks their count and range (ValueError)
        if len(set(indices)) != len(indices):
            raise ValueError(f"seed_indices = {indices[:5]!r} is not allowed: must be distinct")
        indices = [int(i) for i in indices]
    n_seeds = len(indices)
    campaign = Campaign(name="study", controllers=tuple(specs), scenarios=tuple(scs), draws=n_seeds,
                        scenario_seeds=True, metrics=tuple(METRICS), chunk_size=n_seeds,
                        seed_indices=None if seed_indices is None else tuple(indices), sensitivity=sensitivity,
                        information=information)
    n_runs = campaign.n_runs
    bar = tqdm(total=n_runs, unit="run", desc="study", disable=not (n_runs >= 50 if progress is None else progress))

    def advance(done, total):
        bar.n = done * len(specs) * n_seeds
        bar.refresh()

    done = execute_campaign(campaign, keep_series=True, throw=throw, progress=advance)
    bar.close()
    by_run = {(r["controller"], r["scenario"], r["draw"]): r for r in done.runs.to_dict("records")}
    rows, results = [], []
    for spec in specs:
        for sc in scs:
            for d, i in enumerate(indices):
                r = by_run[(spec.label, sc.name, d)]
                res = done.results.get((sc.name, spec.label, d))
                row = {"controller": spec.label, "scenario": sc.name, "seed_index": i, "seed": r["seed"],
                       "status": r["status"], "duration": float(res.time[-1]) if res is not None else 0.0}
                row.update({m: r[m] for m in METRICS})
                if sensitivity:
                    row["sensitivity"], row["sensitive"] = r["sensitivity"], r["sensitive"]
                if floors and res is not None:
                    res = attach_floors([res], {sc.name: sc})[0]
                    row["mse_floor"] = res.mse_floor
                    row["excess_mse"] = metric_row(res, ["excess_mse"])["excess_mse"]
                rows.append(row)
                if res is not None:
                    results.append(dataclasses.replace(res, meta={**res.meta, **_scenario_meta(sc), "seed_index": i}))
    manifest = {
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "controllers": [s.label for s in specs],
        "scenarios": {sc.name: sc.to_dict() for sc in scs},
        "n_seeds": int(n_seeds),
        "information": information,
        "seeds": {sc.name: sc.run_seeds(indices=indices) for sc in scs},
        "metrics": {m.name: {"unit": m.unit, "label": m.label, "doc": (m.function.__doc__ or "").strip()}
                    for m in METRICS.values()},
        "versions": package_versions(),
        "config_hash": done.provenance["config_hash"],
    }
    return StudyResult(runs=pd.DataFrame(rows), results=results, manifest=manifest)


def _scenario_meta(sc: Scenario) -> dict:
    return {"mismatch": sc.mismatch, "reference": sc.reference.kind, "disturbance": sc.disturbance.name,
            "entry": sc.disturbance.entry}

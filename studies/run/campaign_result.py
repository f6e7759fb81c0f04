"""What every execution returns: one :class:`CampaignResult`, one writer, one reader.

In the spirit of python-control's ``TimeResponseData``: whatever ran many closed loops
(:func:`studies.run_study`, :func:`studies.run_campaign`, a robustness matrix, a tuning's
evaluation or its held-out judgement, the paper audit) gives back the same object, so every
consumer (tables, figures, pages, exports) is written once against it:

- ``runs``: the runs table, one row per run, with one run-index column ``run`` and the
  ``draw`` within its scenario (:func:`studies.run.pipeline.chunk_runs`), tagged with
  ``campaign`` and ``config_hash``;
- ``series``: the time series of the runs simulated with ``keep_series=True``,
  ``{(scenario, controller, draw): Result}``;
- ``config`` and ``provenance``: what was simulated (the resolved configuration) and what
  produced it (hash, seeds, package and code versions);
- the judgement (``statistics``, ``comparisons``, ``effects``, ``claims``,
  ``claims_across``), filled in when statistics were asked for
  (:func:`studies.analysis.judge`).

:meth:`CampaignResult.write` stores it as CSV and JSON (no pickles), the runs table also as
``runs.parquet`` (exact float64 bits, read by column), and :func:`load_result` reads it back,
time series included (``columns=`` loads only the run fields a table or statistic needs).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from ..result import Outcome, Result
from .provenance import atomic_write_bytes, write_provenance, write_table

__all__ = ["CampaignResult", "load_result"]

#: The judgement's tables and the file each is written to.
JUDGEMENT_TABLES = {"comparisons": "statistics.csv", "claims": "claims.csv", "effects": "effects.csv",
                    "claims_across": "claims_across.csv"}
_SERIES = "timeseries"


@dataclass
class CampaignResult:
    """Everything an execution produced (see the module docstring).

    Attributes
    ----------
    name : str
        The campaign's name.
    config : dict
        The resolved configuration that was simulated
        (:meth:`~studies.experiment.campaign.Campaign.resolved_config`): its hash is the
        provenance's ``config_hash``.
    runs : pandas.DataFrame
        One row per run, sorted by ``run``.
    provenance : dict
        Configuration hash, seeds, package and code versions (:func:`studies.run.store.provenance`).
    summary : dict
        ``chunks_total``, ``chunks_skipped``, ``chunks_run``, ``runs_run``, ``failed_runs``,
        ``wall_time`` [s] (an execution; empty when read back).
    series : dict
        ``{(scenario, controller, draw): Result}`` of the runs kept with ``keep_series=True``
        (a run that failed has none).
    campaign : studies.experiment.campaign.Campaign or None
        The campaign object, when this process ran it (``None`` when read back: the
        configuration says what it was).
    statistics : studies.experiment.settings.StatisticsSettings or None
        The settings of the judgement, ``None`` without one.
    comparisons, effects, claims, claims_across : pandas.DataFrame or None
        The judgement (:func:`studies.analysis.judge`): every controller against the
        baseline, every pair kept with its margin verdict, the claims and their verdict across
        scenarios; ``None`` when not asked for (or with one controller).
    """

    name: str
    config: dict
    runs: object
    provenance: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    series: dict = field(default_factory=dict)
    campaign: object = None
    statistics: object = None
    comparisons: object = None
    effects: object = None
    claims: object = None
    claims_across: object = None

    @property
    def config_hash(self) -> str:
        """SHA-256 of :attr:`config` (the provenance's)."""
        return self.provenance.get("config_hash", "")

    @property
    def metrics(self) -> list:
        """The metric columns of the runs table, in the campaign's order."""
        names = (self.config.get("campaign") or {}).get("metrics") or []
        return [m for m in names if m in self.runs.columns]

    @property
    def labels(self) -> list:
        """The controller labels, in the campaign's order."""
        return list(dict.fromkeys(self.runs["controller"])) if len(self.runs) else []

    def select(self, *, scenario: str | None = None, controller: str | None = None,
               draw: int | None = None) -> list[Result]:
        """The kept time series matching every given field, in the order of the runs table."""
        out = []
        for (s, c, d), r in self.series.items():
            if (scenario is None or s == scenario) and (controller is None or c == controller) and (
                    draw is None or d == int(draw)):
                out.append(r)
        return out

    def result_of(self, scenario: str, controller: str, draw: int = 0) -> Result:
        """The time series of one run.

        Raises
        ------
        KeyError
            If that run's series was not kept (or the run failed).
        """
        try:
            return self.series[(scenario, controller, int(draw))]
        except KeyError:
            raise KeyError(f"no time series of {controller} on {scenario}, draw {draw}: run with "
                           "keep_series=True (a failed run has none)") from None

    def outcome_counts(self) -> dict:
        """``{outcome name: number of runs}`` over the runs table."""
        counts = self.runs["outcome"].value_counts() if len(self.runs) else {}
        return {o.value: int(counts.get(o.value, 0)) for o in Outcome}

    @property
    def notes(self) -> dict:
        """Header lines that say how the judgement was computed."""
        st = self.statistics
        if st is None:
            return {}
        return {"statistics": f"baseline {st.baseline}, paired bootstrap {st.method} {100 * st.confidence:g} % "
                              f"({st.resamples} resamples, seed {st.seed}), Wilcoxon signed-rank two-sided"}

    # -- the one writer ----------------------------------------------------------------
    def table_files(self) -> list[str]:
        """The tables :meth:`write` writes: ``runs.csv``, ``runs.parquet``, then each judgement table the result has."""
        return ["runs.csv", RUNS_PARQUET, *(name for attr, name in JUDGEMENT_TABLES.items()
                              if getattr(self, attr) is not None and len(getattr(self, attr)))]

    def write(self, folder, *, timeseries: bool = True) -> Path:
        """Write the result into ``folder`` (created): the one writer every command uses.

        The files::

            runs.csv              the runs table (its units and provenance in runs.units.json)
            runs.parquet          the same table, every value's bits (zstd; what load_result reads)
            statistics.csv, effects.csv, claims.csv, claims_across.csv   the judgement (if any)
            provenance.json       name, configuration hash, seeds, versions, the resolved configuration,
                                  the units of its scenarios' fields and its metrics' definitions
            timeseries/<scenario>__<controller>__<draw>.csv   each kept run (``timeseries``)

        Returns
        -------
        pathlib.Path
            The folder.
        """
        from ..metrics import METRICS
        from ..units import PARAM_UNITS, write_units

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        write_table(folder / "runs.csv", self.runs, name=self.name, provenance=self.provenance)
        atomic_write_bytes(folder / RUNS_PARQUET, _parquet_of(self.runs, {"campaign": self.name,
                                                                          "config_hash": self.config_hash}))
        tables = {name: attr for attr, name in JUDGEMENT_TABLES.items()}
        for filename in self.table_files()[2:]:
            write_table(folder / filename, getattr(self, tables[filename]), name=self.name,
                        provenance=self.provenance, notes=self.notes)
        units = {"scenario plant and design parameters": PARAM_UNITS,
                 "scenario": {"duration": "s", "dt": "s", "x0": "m", "u_min": "N", "u_max": "N"}}
        metrics = {m.name: {"unit": m.unit, "label": m.label, "doc": (m.function.__doc__ or "").strip()}
                   for m in METRICS.values() if m.name in self.runs.columns}
        write_provenance(folder, name=self.name, provenance={**self.provenance, "config": self.config,
                                                             "units": units, "metrics": metrics})
        if timeseries and self.series:
            ts = folder / _SERIES
            ts.mkdir(exist_ok=True)
            columns = {}
            for (scenario, controller, draw), r in self.series.items():
                df = r.to_pandas()
                df.to_csv(ts / _series_file(scenario, controller, draw))
                columns.update(dict.fromkeys(["time", *df.columns]))
            write_units(ts / "timeseries.csv", columns, extra={"file": "*.csv"})  # one sidecar for the folder
        return folder


RUNS_PARQUET = "runs.parquet"
_SERIES_KEYS = ("scenario", "controller", "draw", "seed", "status", "outcome")


def _parquet_of(df, facts: dict) -> bytes:
    """A DataFrame as Parquet bytes (no index), ``facts`` in its metadata."""
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                           b"ocp_crane.result": json.dumps(facts, sort_keys=True).encode()})
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue()


def _read_runs(folder: Path, columns, with_series: bool):
    """The runs table of a result folder: ``runs.parquet`` (only ``columns``) if written, else ``runs.csv``."""
    import pandas as pd

    path = folder / RUNS_PARQUET
    if not path.is_file():  # a result written before runs.parquet
        runs = pd.read_csv(folder / "runs.csv")
        return runs if columns is None else runs[[c for c in columns if c in runs.columns]]
    import pyarrow as pa
    import pyarrow.dataset as ds

    try:
        dataset = ds.dataset(str(path), format="parquet")
        if columns is not None:
            names = set(dataset.schema.names)
            need = list(dict.fromkeys([*columns, *(_SERIES_KEYS if with_series else ())]))
            columns = [c for c in need if c in names]
        return dataset.to_table(columns=columns).to_pandas()
    except pa.ArrowException as exc:
        raise ValueError(f"{path}: cannot be read ({str(exc).splitlines()[0][:200]})") from None


def _series_file(scenario, controller, draw) -> str:
    return f"{scenario}__{controller}__{int(draw)}.csv"


# -- the one reader ----------------------------------------------------------------------
def load_result(folder, *, columns=None) -> CampaignResult:
    """Read a result written by :meth:`CampaignResult.write` (its time series included).

    The files are data, not code: the runs table is read from ``runs.parquet`` (``runs.csv``
    for a result written before it), the judgement's tables as CSV, the provenance as JSON,
    and each time series is rebuilt as a :class:`~studies.result.Result` from its CSV and its
    scenario's input bounds in the configuration.

    Parameters
    ----------
    folder : path-like
    columns : sequence of str, optional
        Load only these fields of the runs table (:mod:`pyarrow.dataset` decodes no other
        column of ``runs.parquet``; with time series, their identifying fields come too).

    Raises
    ------
    ValueError
        The folder holds no result (no ``runs.csv`` or ``provenance.json``), or a file is not
        what the writer writes.
    """
    import pandas as pd

    folder = Path(folder)
    try:
        runs = _read_runs(folder, columns, (folder / _SERIES).is_dir())
        doc = json.loads((folder / "provenance.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"{folder} holds no readable result: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("config", {}), dict):
        raise ValueError(f"{folder / 'provenance.json'} is not a result's provenance")
    name = str(doc.pop("name", ""))
    config = doc.pop("config", {})
    for derived in ("units", "metrics"):  # what the writer adds for a reader of the files
        doc.pop(derived, None)
    tables = {attr: pd.read_csv(folder / f) for attr, f in JUDGEMENT_TABLES.items() if (folder / f).is_file()}
    series = {}
    ts = folder / _SERIES
    if ts.is_dir():
        scenarios = config.get("scenarios") or {}
        for row in runs[["scenario", "controller", "draw", "seed", "status", "outcome"]].itertuples(index=False):
            path = ts / _series_file(row.scenario, row.controller, row.draw)
            if path.is_file():
                bounds = scenarios.get(row.scenario) or {}
                series[(row.scenario, row.controller, int(row.draw))] = _read_series(
                    path, row, bounds.get("u_min", -200.0), bounds.get("u_max", 200.0))
    return CampaignResult(name=name, config=config, runs=runs, provenance=doc, series=series, **tables)


def _read_series(path: Path, row, u_min: float, u_max: float) -> Result:
    """A :class:`Result` from its CSV (:meth:`Result.to_pandas`'s columns)."""
    import pandas as pd

    from ocp_crane import OUTPUT_LABELS

    df = pd.read_csv(path)
    states = [c for c in df.columns if c.startswith("state_")]
    signals = [c for c in df.columns if c.startswith("sig_")]
    missing = [c for c in ("time", *OUTPUT_LABELS, "x_d", "x_d_dot", "x_d_ddot", "u", "F_trolley", "F_dist",
                           "compute_time") if c not in df.columns]
    if missing:
        raise ValueError(f"{path}: is not a run's time series (no {missing[0]!r} column)")

    def cols(names):
        return df[list(names)].to_numpy(dtype=float)

    return Result(time=df["time"].to_numpy(dtype=float), states=cols(states), outputs=cols(OUTPUT_LABELS),
                  measurements=cols(f"meas_{c}" for c in OUTPUT_LABELS[:5]),
                  reference=cols(("x_d", "x_d_dot", "x_d_ddot")), inputs=df["u"].to_numpy(dtype=float),
                  disturbance=cols(("F_trolley", "F_dist")),
                  signals={c[4:]: df[c].to_numpy() for c in signals}, compute_time=df["compute_time"].to_numpy(),
                  controller=str(row.controller), scenario=str(row.scenario), seed=int(row.seed),
                  status=str(row.status), outcome=Outcome(row.outcome), state_labels=tuple(c[6:] for c in states),
                  output_labels=tuple(OUTPUT_LABELS), u_min=float(u_min), u_max=float(u_max))

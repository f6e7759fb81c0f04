"""A campaign's results as one object: runs, paired comparisons, claims, provenance, series.

:func:`run_campaign` executes a campaign (:func:`studies.run.pipeline.execute_campaign`) and
judges it (:mod:`studies.analysis.statistics`); the command line prints the
:class:`CampaignResult`, the docs render it, and :meth:`CampaignResult.write` stores it.

Examples
--------
>>> from studies import Campaign, ControllerSpec, run_campaign
>>> c = Campaign(name="demo", controllers=(ControllerSpec("pid"),), scenarios=("none",), draws=2,
...              duration=2.0, metrics=("mse",))
>>> result = run_campaign(c)
>>> len(result.runs), result.comparisons is None
(2, True)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..run.pipeline import execute_campaign
from ..run.store import write_provenance, write_table

__all__ = ["CampaignResult", "run_campaign"]


@dataclass
class CampaignResult:
    """Everything a campaign produced.

    Attributes
    ----------
    campaign : studies.experiment.campaign.Campaign
    runs : pandas.DataFrame
        One row per run (:func:`studies.run.pipeline.chunk_runs`), tagged with ``campaign``
        and ``config_hash``.
    comparisons : pandas.DataFrame or None
        Every controller against the baseline on every metric and scenario
        (:func:`~studies.analysis.statistics.compare_controllers`); ``None`` with one controller.
    claims : pandas.DataFrame or None
        The claims' verdicts (:func:`~studies.analysis.statistics.evaluate_claims`); ``None``
        without claims.
    provenance : dict
        Configuration hash, seeds, package and code versions.
    summary : dict
        Chunks and runs done, failures, wall time [s].
    statistics : StatisticsSettings or None
        The settings the comparisons used.
    results : dict
        ``{(scenario, controller, draw): Result}`` when run with ``keep_series=True``.
    """

    campaign: object
    runs: object
    comparisons: object = None
    claims: object = None
    provenance: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    statistics: object = None
    results: dict = field(default_factory=dict)

    def series(self, scenario: str, controller: str, draw: int = 0):
        """The time series of one run (kept with ``keep_series=True``).

        Raises
        ------
        KeyError
            If that run's series was not kept (or the run failed).
        """
        try:
            return self.results[(scenario, controller, int(draw))]
        except KeyError:
            raise KeyError(f"no time series of {controller} on {scenario}, draw {draw}: run with "
                           "keep_series=True (a failed run has none)") from None

    @property
    def notes(self) -> dict:
        """Header lines that say how the comparisons were computed."""
        st = self.statistics
        if st is None:
            return {}
        return {"statistics": f"baseline {st.baseline}, paired bootstrap {st.method} {100 * st.confidence:g} % "
                              f"({st.resamples} resamples, seed {st.seed}), Wilcoxon signed-rank two-sided"}

    def write(self, folder) -> Path:
        """Write ``runs.csv``, ``statistics.csv`` and ``claims.csv`` (when present), ``provenance.json``.

        Returns
        -------
        pathlib.Path
            The folder (created).
        """
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        name = self.campaign.name
        write_table(folder / "runs.csv", self.runs, name=name, provenance=self.provenance)
        for filename, df in (("statistics.csv", self.comparisons), ("claims.csv", self.claims)):
            if df is not None and len(df):
                write_table(folder / filename, df, name=name, provenance=self.provenance, notes=self.notes)
        write_provenance(folder, name=name, provenance=self.provenance)
        return folder


def run_campaign(campaign, *, executor=None, store=None, statistics=None, progress=None,
                 keep_series: bool = False, throw: bool = False) -> CampaignResult:
    """Run ``campaign`` and compare its controllers.

    Parameters
    ----------
    campaign : studies.experiment.campaign.Campaign
    executor : studies.run.executors.Executor, optional
        Default: serial, in this process.
    store : studies.run.store.ResultStore, optional
        A resumable output folder; default: in memory.
    statistics : studies.experiment.studyfile.StatisticsSettings, optional
        Baseline, confidence, resamples, method, seed and claims. Default: the first
        controller is the baseline, 95 % BCa with 9999 resamples, no claims.
    progress : callable, optional
        ``progress(n_done, n_total)`` per stored chunk.
    keep_series : bool
        Keep every run's time series (:meth:`CampaignResult.series`; serial only).
    throw : bool
        Raise on a failing run instead of recording it.

    Returns
    -------
    CampaignResult
    """
    from ..experiment.studyfile import StatisticsSettings
    from .statistics import compare_controllers, evaluate_claims  # scipy.stats: imported when judged

    done = execute_campaign(campaign, executor=executor, store=store, progress=progress,
                            keep_series=keep_series, throw=throw)
    st = statistics or StatisticsSettings(baseline=campaign.labels[0])
    kw = dict(confidence=st.confidence, n_resamples=st.resamples, method=st.method, seed=st.seed)
    comparisons = claims = None
    if len(campaign.controllers) > 1:
        comparisons = compare_controllers(done.runs, metrics=list(campaign.metrics), baseline=st.baseline, **kw)
        comparisons.insert(0, "campaign", campaign.name)
        if st.claims:
            claims = evaluate_claims(done.runs, st.claims, **kw)
    return CampaignResult(campaign=campaign, runs=done.runs, comparisons=comparisons, claims=claims,
                          provenance=done.provenance, summary=done.summary, statistics=st, results=done.results)

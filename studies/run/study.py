"""``run_study``: controllers x scenarios x seeds, in memory, with the time series kept.

A study is a campaign preset (:func:`study_campaign`): no parameter ranges, each scenario's
own seeds (:meth:`Scenario.run_seeds <studies.experiment.scenarios.Scenario.run_seeds>`),
every metric of :data:`studies.metrics.METRICS`, one chunk per scenario; :func:`run_study`
runs it serially in this process by the one pipeline
(:func:`studies.run.pipeline.execute_campaign`) and returns what the pipeline returns, a
:class:`~studies.run.campaign_result.CampaignResult` with every run's time series. Every
controller sees the same disturbance samples: the noise depends on the run's seed only.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..experiment.campaign import Campaign
from ..experiment.scenarios import MAX_SEEDS, Scenario, get_scenario
from ..experiment.specs import controller_spec
from ..metrics import METRICS
from .campaign_result import CampaignResult
from .pipeline import execute_campaign

__all__ = ["run_study", "study_campaign"]


def study_campaign(controllers: Sequence, scenarios: Sequence, *, n_seeds: int = 1,
                   controller_options: dict | None = None, seed_indices: Sequence[int] | None = None,
                   sensitivity: bool = False, name: str = "study", information: str = "preview") -> Campaign:
    """The campaign of a study (see :func:`run_study` for the arguments).

    Raises
    ------
    ValueError
        Unknown controller or scenario, bad ``n_seeds`` or ``seed_indices``.
    """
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
    indices = None
    if seed_indices is not None:
        indices = list(seed_indices)
        scs[0].run_seeds(indices=indices)  # checks their count and range (ValueError)
        if len(set(indices)) != len(indices):
            raise ValueError(f"seed_indices = {indices[:5]!r} is not allowed: must be distinct")
        indices = tuple(int(i) for i in indices)
    draws = n_seeds if indices is None else len(indices)
    return Campaign(name=name, controllers=tuple(specs), scenarios=tuple(scs), draws=draws, scenario_seeds=True,
                    metrics=tuple(METRICS), chunk_size=draws, seed_indices=indices, sensitivity=sensitivity,
                    information=information)


def run_study(controllers: Sequence, scenarios: Sequence, *, n_seeds: int = 1, throw: bool = False,
              progress: bool | None = None, controller_options: dict | None = None,
              seed_indices: Sequence[int] | None = None, sensitivity: bool = False,
              information: str = "preview") -> CampaignResult:
    """Run every controller on every scenario for ``n_seeds`` seeds, keeping every time series.

    Parameters
    ----------
    controllers : sequence of str, ControllerSpec or factory
        See :func:`~studies.experiment.specs.controller_spec`.
    scenarios : sequence of Scenario or str
        Scenarios or their names (:func:`~studies.experiment.scenarios.get_scenario`).
    n_seeds : int
        Runs per (controller, scenario), >= 1; draw ``i`` has seed ``scenario.run_seeds(n)[i]``.
    throw : bool
        ``False`` (default): a failing run is recorded with its reason as ``status`` (and NaN
        metrics) and the study goes on. ``True``: raise.
    progress : bool, optional
        Show a tqdm progress bar (on stderr); default: when the study has 50 runs or more.
    controller_options : dict, optional
        ``{name: {option: value}}`` passed to :func:`controllers.make_controller`.
    seed_indices : sequence of int, optional
        Run only these run indices (seeds ``scenario.run_seeds(indices=...)``) instead of
        ``0..n_seeds-1``: ``[i]`` simulates run ``i`` alone (as draw 0).
    sensitivity : bool
        Also run each run nudged by one ulp and record ``sensitivity`` and ``sensitive``
        (:attr:`Campaign.sensitivity <studies.experiment.campaign.Campaign>`).
    information : {"preview", "sample"}
        The information setting (:attr:`Campaign.information <studies.experiment.campaign.Campaign>`;
        docs/decisions.md#information-settings).

    A run that leaves its scenario's validity envelope has outcome ``invalid`` (its status
    says when and where): it keeps its metrics in the table, and
    :func:`studies.analysis.tables.summarize` and the statistics count it and leave it out.
    MSE floors: :func:`studies.analysis.floors.attach_floors` on the result.

    Returns
    -------
    CampaignResult
        What :func:`~studies.run.pipeline.execute_campaign` returns (no judgement).

    Raises
    ------
    ValueError
        Unknown controller or scenario, bad ``n_seeds``.
    """
    from tqdm.auto import tqdm

    campaign = study_campaign(controllers, scenarios, n_seeds=n_seeds, controller_options=controller_options,
                              seed_indices=seed_indices, sensitivity=sensitivity, information=information)
    n_runs = campaign.n_runs
    bar = tqdm(total=n_runs, unit="run", desc="study", disable=not (n_runs >= 50 if progress is None else progress))
    per_chunk = len(campaign.controllers) * campaign.draws

    def advance(done, total):
        bar.n = done * per_chunk
        bar.refresh()

    try:
        return execute_campaign(campaign, keep_series=True, throw=throw, progress=advance)
    finally:
        bar.close()

"""The judgement of a campaign: paired comparisons, effects with a margin, claims.

:func:`run_campaign` executes a campaign (:func:`studies.run.pipeline.execute_campaign`) and
:func:`judge` fills in the judgement of the :class:`~studies.run.campaign_result.CampaignResult`
it returns (:mod:`studies.analysis.statistics`); the command line prints it, the docs render
it, and :meth:`CampaignResult.write <studies.run.campaign_result.CampaignResult.write>` stores it.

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

from dataclasses import replace

from ..run.pipeline import execute_campaign

__all__ = ["run_campaign", "judge"]


def judge(result, statistics=None):
    """``result`` with its judgement: every controller against the baseline, every pair kept, the claims.

    Parameters
    ----------
    result : studies.run.campaign_result.CampaignResult
    statistics : studies.experiment.settings.StatisticsSettings, optional
        Baseline, confidence, resamples, method, seed, claims and margin. Default: the first
        controller is the baseline, 95 % BCa with 9999 resamples, no claims.

    Returns
    -------
    CampaignResult
        A copy with ``statistics`` set and, with two controllers or more, ``comparisons``,
        ``effects`` and (with claims) ``claims`` and ``claims_across``.
    """
    from ..experiment.settings import StatisticsSettings
    from .statistics import (claims_across_scenarios, compare_controllers, compare_effects,  # scipy.stats: imported
                             evaluate_claims)  # when judged

    runs, metrics = result.runs, result.metrics
    st = statistics or StatisticsSettings(baseline=result.labels[0])
    kw = dict(confidence=st.confidence, n_resamples=st.resamples, method=st.method, seed=st.seed)
    comparisons = claims = effects = across = None
    if len(result.labels) > 1:
        comparisons = compare_controllers(runs, metrics=metrics, baseline=st.baseline, **kw)
        comparisons.insert(0, "campaign", result.name)
        effects = compare_effects(runs, metrics=metrics, baseline=st.baseline, margin=st.margin,
                                  confidence=st.confidence, n_resamples=st.resamples, seed=st.seed)
        effects.insert(0, "campaign", result.name)
        if st.claims:
            claims = evaluate_claims(runs, st.claims, **kw)
            across = claims_across_scenarios(claims)
    return replace(result, statistics=st, comparisons=comparisons, effects=effects, claims=claims,
                   claims_across=across)


def run_campaign(campaign, *, executor=None, store=None, statistics=None, progress=None,
                 keep_series: bool = False, throw: bool = False):
    """Run ``campaign`` and judge it (:func:`judge`).

    Parameters
    ----------
    campaign : studies.experiment.campaign.Campaign
    executor : studies.run.executors.Executor, optional
        Default: serial, in this process.
    store : studies.run.store.ResultStore, optional
        A resumable output folder; default: in memory.
    statistics : studies.experiment.settings.StatisticsSettings, optional
        See :func:`judge`.
    progress : callable, optional
        ``progress(n_done, n_total)`` per stored chunk.
    keep_series : bool
        Keep every run's time series (serial only).
    throw : bool
        Raise on a failing run instead of recording it.

    Returns
    -------
    studies.run.campaign_result.CampaignResult
    """
    done = execute_campaign(campaign, executor=executor, store=store, progress=progress,
                            keep_series=keep_series, throw=throw)
    return judge(done, statistics)

"""Claims a study tests: a declared hypothesis about two controllers, and its verdict.

A :class:`Claim` says "``controller``'s ``metric`` is at least ``min_reduction`` lower than
``baseline``'s"; :func:`studies.analysis.statistics.evaluate_claims` judges it on a paired
campaign and returns a :class:`ClaimResult` per scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Claim", "ClaimResult", "PAPER_CLAIMS", "BOOTSTRAP_METHODS", "MAX_RESAMPLES"]

#: Bootstrap interval methods accepted here (``scipy.stats.bootstrap`` names).
BOOTSTRAP_METHODS = ("BCa", "percentile", "basic")
#: Most bootstrap resamples (the interval's Monte Carlo error is far below its width long before).
MAX_RESAMPLES = 100_000


@dataclass(frozen=True, kw_only=True)
class Claim:
    """A claim "``controller``'s ``metric`` is at least ``min_reduction`` lower than ``baseline``'s".

    Judged on the bootstrap interval of the ratio of means ``r``; the claim says
    ``r <= 1 - min_reduction``.

    Parameters
    ----------
    name : str
        Short label (e.g. ``"MSE -93.6 % vs PID"``).
    metric, controller, baseline : str
    min_reduction : float
        Claimed relative reduction in (-inf, 1), e.g. 0.936.
    source : str
        Where the claim comes from.
    """

    name: str
    metric: str
    controller: str
    baseline: str
    min_reduction: float
    source: str = ""

    def __post_init__(self):
        if not (isinstance(self.min_reduction, (int, float)) and math.isfinite(self.min_reduction)
                and self.min_reduction < 1):
            raise ValueError(f"Claim.min_reduction = {self.min_reduction!r} is not allowed: "
                             "must be a finite number < 1")

    def judge(self, comparison) -> "ClaimResult":
        """Judge the claim on a :class:`~studies.analysis.statistics.PairedComparison` of the
        same metric and controllers."""
        bound = 1.0 - self.min_reduction
        lo, hi = comparison.ratio_low, comparison.ratio_high
        if not (math.isfinite(lo) and math.isfinite(hi)):
            verdict = "inconclusive"
        elif hi <= bound:
            verdict = "holds"
        elif lo > bound:
            verdict = "fails"
        else:
            verdict = "inconclusive"
        return ClaimResult(name=self.name, metric=self.metric, controller=self.controller,
                           baseline=self.baseline, claimed_reduction=self.min_reduction,
                           reduction=comparison.reduction, reduction_low=1.0 - hi,
                           reduction_high=1.0 - lo, n=comparison.n, confidence=comparison.confidence,
                           verdict=verdict, source=self.source)


@dataclass(frozen=True, kw_only=True)
class ClaimResult:
    """The verdict on a :class:`Claim`: ``"holds"``, ``"fails"`` or ``"inconclusive"``.

    ``reduction_low``/``reduction_high`` is the interval of ``1 - ratio`` at ``confidence``.
    """

    name: str
    metric: str
    controller: str
    baseline: str
    claimed_reduction: float
    reduction: float
    reduction_low: float
    reduction_high: float
    n: int
    confidence: float
    verdict: str
    source: str = ""


#: The paper's quantitative claims (contribution 3), as hypotheses over a campaign. The
#: controller names are the registry names of :func:`controllers.make_controller`.
PAPER_CLAIMS = (
    Claim(name="MSE >= 93.6 % lower than PID", metric="mse", controller="proposed", baseline="pid",
          min_reduction=0.936, source="paper, contribution 3"),
    Claim(name="MSE >= 94.8 % lower than LQR", metric="mse", controller="proposed", baseline="lqr",
          min_reduction=0.948, source="paper, contribution 3"),
    Claim(name="MSE >= 37.2 % lower than fixed-gain HSMC", metric="mse", controller="proposed",
          baseline="hsmc", min_reduction=0.372, source="paper, contribution 3"),
    Claim(name="chattering >= 46 % lower than NN-SMC", metric="chattering_energy",
          controller="proposed", baseline="nnsmc", min_reduction=0.46, source="paper, contribution 3"),
)

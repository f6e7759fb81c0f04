"""The paper audit (docs/decisions.md#audit-list): its table and claims beside our measured values.

Two parts, each row with a computed verdict, ``holds``, ``does not hold`` or ``cannot be
checked``:

* **consistency** (:func:`studies.analysis.paper.consistency_checks`): the paper's numbers against
  each other and against physics, computed from the numbers as printed (MSE <= max² on one window; the
  quoted percentages recomputed from the table; the minimum rest-to-rest time of a 150 kg
  trolley moving 1.2 m with ``|u| <= 200`` N, by the bang-bang formula; the smallest MSE any
  controller can reach on that step in 20 s).
* **claims** (:func:`audit_claims`): every table cell and every comparative claim against
  the values we measure on a stated scenario (:func:`measured_from_runs`).

How the paper's columns map to our metrics (the paper defines none of them):

==================  ==============================================================
paper               ours
==================  ==============================================================
MSE                 :func:`studies.metrics.mse`, whole run [m²]
Max Error (m)       :func:`studies.metrics.max_error_settled`, after 2 % settling [m]
                    (on a step the whole-run maximum is the step, 1.2 m, which no
                    table entry is)
Response Time (s)   :func:`studies.metrics.settling_time`, 2 % band [s]
chattering energy   :func:`studies.metrics.chattering_energy` [N²/s]
==================  ==============================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .paper import (CANNOT_CHECK, DOES_NOT_HOLD, HOLDS, INCONCLUSIVE, PAPER_TABLE, PAPER_TEXT, AuditRow,
                    consistency_checks)

__all__ = ["run_audit", "AuditReport", "AuditTolerances", "audit_report", "measured_from_runs"]

#: Name under which the proposed law with the paper's printed sign ``e1 = x_d - x`` is measured.
PRINTED_SIGN = "proposed-printed"
#: Controllers the audit needs (the table's three, then the two of the text's claims).
AUDIT_CONTROLLERS = ("pid", "lqr", "proposed", "hsmc", "nnsmc")


@dataclass(frozen=True, kw_only=True)
class AuditTolerances:
    """When a measured value counts as agreeing with a claim.

    Parameters
    ----------
    value_rtol : float
        A table cell is reproduced when ``|ours - paper| <= value_rtol |paper|``, > 0.
    reduction_points : float
        A claim "reduces X by P %" holds when our reduction is ``>= P - reduction_points``
        [percentage points], >= 0.
    """

    value_rtol: float = 0.25
    reduction_points: float = 5.0

    def __post_init__(self):
        if not (math.isfinite(self.value_rtol) and self.value_rtol > 0):
            raise ValueError(f"AuditTolerances.value_rtol = {self.value_rtol!r} is not allowed: must be > 0")
        if not (math.isfinite(self.reduction_points) and self.reduction_points >= 0):
            raise ValueError(f"AuditTolerances.reduction_points = {self.reduction_points!r} is not allowed: "
                             "must be >= 0")


def _num(v):
    if v is None:
        return None
    v = float(v)
    return None if math.isnan(v) else v


def audit_claims(measured: dict, tolerances: AuditTolerances | None = None,
                 evidence: "CampaignEvidence | None" = None) -> list[AuditRow]:
    """The table cells and the comparative claims against measured values.

    A table cell is one measured value against one printed value. Every claim that compares
    controllers is judged on a paired campaign (``evidence``, :func:`run_audit`): a reduction
    claim on the bootstrap interval of the ratio of means, an order claim ("lower than") on the
    interval of the median paired ratio with the practical-equivalence margin; without
    ``evidence`` those rows are "cannot be checked".

    Parameters
    ----------
    measured : dict
        ``{controller: {"mse", "max_error", "response_time", "chattering_energy",
        "max_error_total"}}`` in the units of the table (:func:`measured_from_runs`); the entry
        :data:`PRINTED_SIGN` is the proposed law run with the printed sign. A missing controller or metric, or
        ``nan``, makes its rows "cannot be checked"; ``inf`` (never settled) is a value.
    tolerances : AuditTolerances, optional
    evidence : CampaignEvidence, optional
        The paired campaign of the comparative claims.

    Returns
    -------
    list of AuditRow
    """
    tol = tolerances or AuditTolerances()

    def get(c, m):
        return _num(measured.get(c, {}).get(m))

    rows = []
    units = {"mse": "m²", "max_error": "m", "response_time": "s"}
    words = {"mse": "MSE", "max_error": "max error", "response_time": "response time"}
    for c, cells in PAPER_TABLE.items():
        for m, printed in cells.items():
            ours = get(c, m)
            paper = float(printed)
            if ours is None:
                verdict = CANNOT_CHECK
            else:
                verdict = HOLDS if abs(ours - paper) <= tol.value_rtol * abs(paper) else DOES_NOT_HOLD
            rows.append(AuditRow(f"table.{c}.{m}", f"{c.upper()} {words[m]} = {printed} {units[m]}",
                                 printed, ours, verdict, f"holds if within {100 * tol.value_rtol:g} % of the paper"))

    rows += _comparative_rows(evidence, tol)
    t = get("proposed", "response_time")
    printed = PAPER_TEXT["response_time_proposed"]
    rows.append(AuditRow("claim.response_time_text", f"proposed response time = {printed} s (text)", printed, t,
                         CANNOT_CHECK if t is None else
                         (HOLDS if abs(t - float(printed)) <= tol.value_rtol * float(printed) else DOES_NOT_HOLD),
                         f"holds if within {100 * tol.value_rtol:g} % of the paper"))
    return rows


def printed_sign_spec():
    """The :class:`~studies.experiment.specs.ControllerSpec` of the proposed law with the printed sign.

    A registry spec (gains as data: ``sign_convention = "printed"``), so a campaign can store
    and hash it.
    """
    from ..experiment.specs import ControllerSpec

    return ControllerSpec("proposed", label=PRINTED_SIGN, gains={"sign_convention": "printed"})


def measured_from_runs(runs, scenario: str) -> dict:
    """Mean measured values per controller on ``scenario``, in the table's terms.

    Parameters
    ----------
    runs : pandas.DataFrame
        A runs table (:attr:`studies.run.campaign_result.CampaignResult.runs`).
    scenario : str
        Versioned scenario name.

    Returns
    -------
    dict
        ``{controller: {"mse", "max_error", "response_time", "chattering_energy",
        "max_error_total"}}`` (``max_error`` after settling, ``max_error_total`` over the whole
        run), means over the seeds (``inf`` and ``nan`` propagate).
    """
    from .tables import summarize

    s = summarize(runs[runs["scenario"] == scenario],
                  ["mse", "max_error_settled", "settling_time", "chattering_energy", "max_error"])
    out = {}
    names = {"mse": "mse", "max_error": "max_error_settled", "response_time": "settling_time",
             "chattering_energy": "chattering_energy", "max_error_total": "max_error"}
    for row in s.to_dict("records"):
        out[row["controller"]] = {k: row.get(col, math.nan) for k, col in names.items()}
    return out


@dataclass
class AuditReport:
    """Both parts of the audit and the scenario the measured values come from."""

    scenario: str
    claims: list = field(default_factory=list)
    consistency: list = field(default_factory=list)
    tolerances: AuditTolerances = field(default_factory=AuditTolerances)
    #: How the audit campaign was run (:func:`run_audit`): draws, seed, margin, hash, invalid runs.
    campaign: dict = field(default_factory=dict)
    #: What the audit campaign returned (:func:`run_audit`: a
    #: :class:`~studies.run.campaign_result.CampaignResult`), or None.
    result: object = None

    def to_frame(self):
        """All rows as a DataFrame with a ``part`` column (``claims`` / ``consistency``)."""
        import pandas as pd

        rows = [{"part": part, **r.__dict__} for part, rs in (("consistency", self.consistency),
                                                             ("claims", self.claims)) for r in rs]
        return pd.DataFrame(rows)

    def counts(self) -> dict:
        """``{verdict: number of rows}`` over both parts."""
        out = {HOLDS: 0, DOES_NOT_HOLD: 0, INCONCLUSIVE: 0, CANNOT_CHECK: 0}
        for r in self.claims + self.consistency:
            out[r.verdict] += 1
        return out

    def _campaign_lines(self) -> list:
        c = self.campaign
        if not c:
            return ["Comparative claims need a paired campaign (run_audit): here they cannot be checked.", ""]
        return [f"Table cells: means over {c['draws']} paired uncertain plants ({c['parameters']}; campaign seed "
                f"{c['seed']}, hash `{c['config_hash']}`) of the valid runs. Comparative claims: paired "
                f"{100 * c['confidence']:g} % bootstrap intervals ({c['resamples']} resamples) with a "
                f"±{100 * c['margin']:g} % equivalence margin. Runs outside the validity envelope: "
                f"{c['invalid_runs']} (counted, not averaged in).", ""]

    def to_markdown(self) -> str:
        """The report as Markdown: the consistency checks, then the claims vs our values."""
        from .tables import to_markdown

        df = self.to_frame()
        cols = ["id", "statement", "paper", "ours", "verdict", "basis"]
        parts = ["# Audit of the paper's comparison", "",
                 "## Consistency of the paper's own numbers", "",
                 to_markdown(df[df.part == "consistency"][cols]), "",
                 f"## The paper's table and claims vs our values on `{self.scenario}`", "",
                 "Mapping: MSE = whole-run mean e² [m²]; max error = max |e| after 2 % settling [m]; "
                 "response time = 2 % settling time [s]; chattering = Σ(Δu)²/dt [N²/s].", "",
                 *self._campaign_lines(),
                 to_markdown(df[df.part == "claims"][cols]), "",
                 "Verdicts: " + ", ".join(f"{k}: {v}" for k, v in self.counts().items()), ""]
        return "\n".join(parts)


def audit_report(measured: dict, scenario: str, tolerances: AuditTolerances | None = None,
                 evidence: CampaignEvidence | None = None, floor=None) -> AuditReport:
    """The audit of given measured values: :func:`consistency_checks` and :func:`audit_claims`
    (the comparative claims need ``evidence``; :func:`run_audit` does it all)."""
    tol = tolerances or AuditTolerances()
    return AuditReport(scenario=scenario, claims=audit_claims(measured, tol, evidence),
                       consistency=consistency_checks(floor=floor), tolerances=tol)


# -- the comparative claims on a paired campaign ------------------------------------------

#: The audit campaign's uncertain plants (those of ``examples/paper_claims.toml``).
AUDIT_PARAMETERS = (("C_a", 0.6, 1.0, "linear"), ("C_d", 0.6, 1.0, "linear"), ("EI", 1.2e6, 1.8e6, "log"))
#: Metric columns the audit campaign computes (the table's terms map onto them, module docstring).
AUDIT_METRICS = ("mse", "max_error_settled", "settling_time", "chattering_energy", "max_error")
_COLUMN = {"mse": "mse", "max_error": "max_error_settled", "response_time": "settling_time",
           "chattering_energy": "chattering_energy"}


def format_reduction(reduction: float) -> str:
    """A relative reduction ``1 - ratio`` for a table: a percentage down to -100 %, beyond that the
    ratio (``-39267 %`` reads ``393.7x the baseline``)."""
    if reduction is None or not math.isfinite(reduction):
        return "—" if reduction is None or math.isnan(reduction) else "-∞ %"
    if reduction < -1.0:
        return f"{1.0 - reduction:.4g}× the baseline"
    return f"{100.0 * reduction:.1f} %"


@dataclass(frozen=True)
class CampaignEvidence:
    """A paired campaign's runs and how its intervals are computed (:func:`run_audit`).

    Attributes
    ----------
    runs : pandas.DataFrame
        One row per run: ``scenario``, ``controller``, ``draw``, ``status``, ``outcome`` and the
        metric columns of :data:`AUDIT_METRICS` (a run outside its validity envelope has outcome
        ``invalid``).
    confidence : float
    margin : float
        Practical-equivalence margin on ratios (:func:`studies.analysis.statistics.effect_verdict`).
    resamples : int
    seed : int
    """

    runs: object
    confidence: float = 0.95
    margin: float = 0.05
    resamples: int = 2000
    seed: int = 0

    @property
    def n(self) -> int:
        """Paired draws per controller."""
        return int(self.runs["draw"].nunique()) if len(self.runs) else 0

    def has(self, controller: str) -> bool:
        return bool((self.runs["controller"] == controller).any())

    def effect(self, metric: str, controller: str, baseline: str) -> dict:
        """:func:`~studies.analysis.statistics.paired_effect` of ``controller`` vs ``baseline`` on a column."""
        from .statistics import _paired_matrix, paired_effect

        wide = _paired_matrix(self.runs, metric, ["scenario", "draw"])
        return paired_effect(wide[controller].to_numpy(dtype=float), wide[baseline].to_numpy(dtype=float),
                             margin=self.margin, confidence=self.confidence, n_resamples=self.resamples,
                             seed=self.seed)


def _effect_text(e: dict, a: str, b: str, ev: CampaignEvidence) -> str:
    def f(v):
        return "∞" if v == math.inf else f"{v:.4g}"
    settled = ""
    if e["finite_controller"] < 1 or e["finite_baseline"] < 1:
        settled = f"; finite in {100 * e['finite_controller']:.0f} % ({a}) and {100 * e['finite_baseline']:.0f} % ({b}) of the runs"
    return (f"median paired ratio {a}/{b} = {f(e['median_ratio'])} [{f(e['median_ratio_low'])}, "
            f"{f(e['median_ratio_high'])}] ({100 * ev.confidence:g} % CI over {e['n_pairs']} paired plants"
            f"{settled}); margin ±{100 * ev.margin:g} %: {e['verdict']}")


_EFFECT_TO_AUDIT = {"holds": HOLDS, "fails": DOES_NOT_HOLD, "equivalent": DOES_NOT_HOLD,
                    "inconclusive": INCONCLUSIVE, "not comparable": INCONCLUSIVE}  # neither arm settled


def _comparative_rows(ev: CampaignEvidence | None, tol: AuditTolerances) -> list[AuditRow]:
    from ..experiment import Claim
    from .statistics import evaluate_claims

    rows = []
    reductions = (  # (id, statement, text key, baseline, table term)
        ("claim.mse_vs_pid", "MSE reduced by 93.6 % relative to PID", "mse_reduction_vs_pid", "pid", "mse"),
        ("claim.mse_vs_lqr", "MSE reduced by 94.8 % relative to LQR", "mse_reduction_vs_lqr", "lqr", "mse"),
        ("claim.mse_vs_hsmc", "MSE reduced by 37.2 % versus fixed-gain HSMC", "mse_reduction_vs_hsmc", "hsmc", "mse"),
        ("claim.chattering_vs_nnsmc", "chattering energy cut by 46 % compared with NN-SMC",
         "chattering_reduction_vs_nnsmc", "nnsmc", "chattering_energy"),
        ("claim.max_error_vs_lqr", "max error reduced by 64.4 % vs LQR", "max_error_reduction_vs_lqr", "lqr",
         "max_error"))
    orders = (  # (id, statement, [(controller, baseline)], table term)
        ("claim.mse_lowest_vs_pid", "proposed has a lower MSE than PID", [("proposed", "pid")], "mse"),
        ("claim.mse_lowest_vs_lqr", "proposed has a lower MSE than LQR", [("proposed", "lqr")], "mse"),
        ("claim.max_error_vs_pid", "proposed max error outperforms PID's", [("proposed", "pid")], "max_error"),
        ("claim.response_order", "response: LQR faster than proposed, proposed faster than PID",
         [("lqr", "proposed"), ("proposed", "pid")], "response_time"))
    if ev is None:
        for rid, statement, key, *_ in reductions:
            rows.append(AuditRow(rid, statement, f"{PAPER_TEXT[key]} %", None, CANNOT_CHECK,
                                 "compares controllers: needs a paired campaign (run_audit), not single runs"))
        for rid, statement, *_ in orders:
            rows.append(AuditRow(rid, statement, "—", None, CANNOT_CHECK,
                                 "compares controllers: needs a paired campaign (run_audit), not single runs"))
        rows.append(AuditRow("claim.printed_law_converges",
                             "the law as printed (e1 = x_d - x) brings the trolley to the target", "—", None,
                             CANNOT_CHECK, "needs the audit campaign's runs of the printed law"))
        return rows

    # reductions: one claim family, CI of the ratio of means, Holm across the family
    claims, ids = [], {}
    for rid, statement, key, base, term in reductions:
        if not (ev.has("proposed") and ev.has(base)):
            rows.append(AuditRow(rid, statement, f"{PAPER_TEXT[key]} %", None, CANNOT_CHECK,
                                 f"needs campaign runs of proposed and {base}"))
            continue
        floor = (float(PAPER_TEXT[key]) - tol.reduction_points) / 100.0
        claims.append(Claim(name=rid, metric=_COLUMN[term], controller="proposed", baseline=base,
                            min_reduction=floor))
        ids[rid] = (statement, key, base, term)
    if claims:
        judged = evaluate_claims(ev.runs, claims, confidence=ev.confidence, n_resamples=ev.resamples,
                                 method="percentile", seed=ev.seed)
        for r in judged.itertuples(index=False):
            statement, key, base, term = ids[r.name]
            if r.n < 2:
                rows.append(AuditRow(r.name, statement, f"{PAPER_TEXT[key]} %", None, CANNOT_CHECK,
                                     f"{_COLUMN[term]} is not finite in 2 paired runs of proposed and {base} "
                                     f"(never settled, or invalid)"))
                continue
            verdict = {"holds": HOLDS, "fails": DOES_NOT_HOLD}.get(r.verdict, INCONCLUSIVE)
            rows.append(AuditRow(
                r.name, statement, f"{PAPER_TEXT[key]} %", 100.0 * r.reduction, verdict,
                f"1 - mean ratio proposed/{base} = {format_reduction(r.reduction)} "
                f"[{format_reduction(r.reduction_low)}, {format_reduction(r.reduction_high)}] "
                f"({100 * ev.confidence:g} % CI over {r.n} paired plants, Holm p = {r.p_holm:.2g} on the "
                f"'{r.p_side}' side); holds if the whole interval is >= {PAPER_TEXT[key]} - "
                f"{tol.reduction_points:g} points, fails if it is below, each only with a Holm p < "
                f"{1 - ev.confidence:g} for the one-sided signed-rank test on its side"))

    for rid, statement, pairs, term in orders:
        need = sorted({c for p in pairs for c in p})
        if not all(ev.has(c) for c in need):
            rows.append(AuditRow(rid, statement, "—", None, CANNOT_CHECK,
                                 f"needs campaign runs of {', '.join(need)}"))
            continue
        effects = [(a, b, ev.effect(_COLUMN[term], a, b)) for a, b in pairs]
        missing = [(a, b) for a, b, e in effects
                   if e["n_pairs"] < 2 or (e["finite_controller"] == 0 and e["finite_baseline"] == 0)]
        if missing:
            a, b = missing[0]
            rows.append(AuditRow(rid, statement, "—", None, CANNOT_CHECK,
                                 f"{_COLUMN[term]} does not exist for {a} nor {b} (no run settles, or all invalid)"))
            continue
        verdicts = [_EFFECT_TO_AUDIT[e["verdict"]] for _, _, e in effects]
        verdict = (DOES_NOT_HOLD if DOES_NOT_HOLD in verdicts else
                   HOLDS if all(v == HOLDS for v in verdicts) else INCONCLUSIVE)
        rows.append(AuditRow(rid, statement, "—", effects[0][2]["median_ratio"], verdict,
                             "; ".join(_effect_text(e, a, b, ev) for a, b, e in effects)
                             + ". ours = the first median paired ratio; holds if every ratio's CI is below 1 - margin"))

    sub = ev.runs[ev.runs["controller"] == PRINTED_SIGN]
    statement = "the law as printed (e1 = x_d - x) brings the trolley to the target"
    if not len(sub):
        rows.append(AuditRow("claim.printed_law_converges", statement, "—", None, CANNOT_CHECK,
                             "the proposed law with the printed sign was not run"))
    else:
        status = sub["status"].astype(str)
        invalid = sub["outcome"] == "invalid"
        settled = (sub["outcome"] == "ok") & sub["settling_time"].apply(lambda v: math.isfinite(float(v)))
        frac = float(settled.mean())
        basis = f"settles (2 %) inside the validity envelope in {int(settled.sum())} of {len(sub)} runs"
        if invalid.any():
            basis += f"; {int(invalid.sum())} left the envelope, the first {status[invalid].iloc[0][len('invalid: '):]}"
        rows.append(AuditRow("claim.printed_law_converges", statement, "—", frac,
                             HOLDS if frac == 1.0 else DOES_NOT_HOLD,
                             "ours = fraction of runs that converge; holds if every run does: " + basis))
    return rows


def audit_campaign(scenario: str = "none-v1", *, draws: int = 20, seed: int = 31):
    """The paired campaign of the audit: :data:`AUDIT_CONTROLLERS` and the printed-sign law on
    ``scenario`` over ``draws`` uncertain plants (:data:`AUDIT_PARAMETERS`, Latin hypercube, the
    same plants and disturbance seeds for every controller)."""
    from ..experiment.campaign import Campaign
    from ..experiment.specs import ControllerSpec, ParameterRange

    specs = [ControllerSpec(c) for c in AUDIT_CONTROLLERS] + [printed_sign_spec()]
    params = tuple(ParameterRange(name=n, low=lo, high=hi, scale=sc) for n, lo, hi, sc in AUDIT_PARAMETERS)
    return Campaign(name="audit", controllers=tuple(specs), scenarios=(scenario,), parameters=params,
                    draws=int(draws), seed=int(seed), metrics=AUDIT_METRICS, chunk_size=int(draws))


def run_audit(scenario: str = "none-v1", *, draws: int = 20, seed: int = 31, margin: float = 0.05,
              confidence: float = 0.95, resamples: int = 2000, tolerances: AuditTolerances | None = None,
              floor: bool = True, executor=None) -> "AuditReport":
    """The whole audit, one computation for the command line and the docs.

    Runs :func:`audit_campaign` with :func:`~studies.run.pipeline.execute_campaign`; the table
    cells are the campaign's means over the valid runs, every comparative claim is judged on
    the campaign's paired intervals with the margin (:func:`audit_claims`), and the
    reachability check uses the scenario's MSE floor (:func:`studies.analysis.floors.mse_floor`,
    nominal plant, cached on disk; ``floor=False`` skips it).

    Returns
    -------
    AuditReport
    """
    from ..experiment.scenarios import get_scenario
    from ..run.pipeline import execute_campaign

    tol = tolerances or AuditTolerances()
    campaign = audit_campaign(scenario, draws=draws, seed=seed)
    sc_name = campaign.scenarios[0] if isinstance(campaign.scenarios[0], str) else campaign.scenarios[0].name
    result = execute_campaign(campaign, executor=executor)  # the claims are judged below, with the margin
    runs = result.runs
    name = runs["scenario"].iloc[0]
    ev = CampaignEvidence(runs=runs, confidence=confidence, margin=margin, resamples=resamples, seed=seed)
    fl = None
    if floor:
        from .floors import mse_floor

        sc = get_scenario(sc_name) if isinstance(sc_name, str) else sc_name
        f = mse_floor(sc, sc.run_seeds(1)[0])
        fl = (f.mse, f"{sc.name}, nominal {sc.plant.model} plant, dt = {sc.dt:g} s")
    report = AuditReport(scenario=name, claims=audit_claims(measured_from_runs(runs, name), tol, ev),
                         consistency=consistency_checks(floor=fl), tolerances=tol)
    report.campaign = {"draws": int(draws), "seed": int(seed), "margin": margin, "confidence": confidence,
                       "resamples": resamples, "config_hash": result.provenance.get("config_hash"),
                       "controllers": [s.label for s in campaign.controllers],
                       "invalid_runs": int((runs["outcome"] == "invalid").sum()),
                       "parameters": ", ".join(f"{n} in [{lo:g}, {hi:g}]" for n, lo, hi, _ in AUDIT_PARAMETERS)}
    report.result = result
    return report

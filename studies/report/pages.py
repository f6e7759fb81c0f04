"""The Markdown the documentation includes: tables and results turned into page text.

Each function takes what was computed (a DataFrame of :mod:`studies.analysis.validation`,
a :class:`~studies.run.campaign_result.CampaignResult`, the registries of controllers, scenarios
and metrics) and returns MyST Markdown; it computes nothing itself. The docs extension
(``docs/_ext/crane_docs.py``) only writes these strings into the source tree. Tables go
through :func:`studies.analysis.tables.to_markdown`, provenance through
:func:`studies.run.store.provenance`.
"""

from __future__ import annotations

import dataclasses
import inspect
import math

from ..analysis.tables import finite_text, format_value, to_markdown
from ..analysis.audit import format_reduction
from ..run.provenance import provenance

__all__ = ["provenance_block", "validation_page", "gains_table", "gains_page", "sign_convention_page",
           "scenario_table", "metric_table", "comparison_page", "audit_page", "campaign_page", "margins_page"]


# -- provenance ---------------------------------------------------------------------
def provenance_block(extra: dict, prov: dict | None = None) -> str:
    """A "Provenance" admonition: ``extra`` lines, then the code version and package versions.

    Parameters
    ----------
    extra : dict
        Label -> Markdown value, shown first.
    prov : dict, optional
        As returned by :func:`studies.run.store.provenance` (default: of an empty
        configuration, i.e. this process's code and package versions).

    Returns
    -------
    str
    """
    prov = prov or provenance({})
    lines = [f"- **{k}**: {v}" for k, v in extra.items()]
    lines.append(f"- **code**: {prov['code_version']}")
    lines.append("- **versions**: " + ", ".join(f"{k} {v}" for k, v in prov["packages"].items() if v))
    return ":::{admonition} Provenance\n:class: provenance\n\n" + "\n".join(lines) + "\n:::\n"


def margins_page(table) -> str:
    """The stability-margin tables of the controllers with a linear form as Markdown, one per
    input delay.

    Parameters
    ----------
    table : pandas.DataFrame
        :func:`studies.analysis.margins.margins_table`.
    """
    def num(v, fmt="{:.3g}"):
        return "∞" if v == float("inf") else ("—" if v != v else fmt.format(v))

    head = ["controller", "design / plant", "stable", "gain margin ×", "lower gain margin ×",
            "phase margin [deg]", "at [rad/s]", "delay margin [ms]", "delay margin [samples]",
            "phase margin lost [deg]", "confirmed"]
    text = ""
    for delay, part in table.groupby("input_delay", sort=True):
        title = "Without input delay" if delay == 0 else f"With {delay} sample{'s' if delay > 1 else ''} of input delay"
        rows = []
        for r in part.itertuples():
            stable = "yes" if r.stable else f"**no** (stable for gains {r.stable_gains})"
            low = "none" if r.gain_margin_low == 0 else num(r.gain_margin_low)
            rows.append([r.controller, r.case, stable, num(r.gain_margin), low,
                         num(r.phase_margin), num(r.crossover), num(r.delay_margin * 1e3),
                         num(r.delay_margin_samples, "{:.0f}"), num(r.phase_margin_loss),
                         "yes" if r.confirmed else "**no**"])
        text += f"**{title}**\n\n| " + " | ".join(head) + " |\n|" + "|".join(["---"] * len(head)) + "|\n"
        text += "".join("| " + " | ".join(row) + " |\n" for row in rows) + "\n"
    return text + provenance_block({"computed by": "{func}`studies.analysis.margins.margins_table` "
                                                   "(`crane margins`)", "dt": "0.1 s"})


# -- the validation section of the Model page -----------------------------------------
def validation_page(params=None) -> str:
    """The model-validation section: every table of :mod:`studies.analysis.validation`.

    Parameters
    ----------
    params : ocp_crane.CraneParams, optional
        Default :class:`~ocp_crane.CraneParams` ().

    Returns
    -------
    str
        MyST Markdown (level-3 headings: it is included into a page).
    """
    from ocp_crane import CraneParams

    from ..analysis import validation as v

    p = params or CraneParams()
    config = dataclasses.asdict(p)
    md = ["All numbers in this section are computed by {mod}`studies.analysis.validation` from "
          "{class}`ocp_crane.CraneModel` and {class}`ocp_crane.Plant` while the site is built, "
          "at the default {class}`ocp_crane.CraneParams` unless a column says otherwise.\n",
          provenance_block({"parameters hash": f"`{provenance(config)['config_hash'][:12]}`",
                            "parameters": f"`{config}`", "seeds": "none (no random input on this page)"})]

    clamped = v.clamped_frequencies(p).rename(columns={
        "beta_L": "β_i L", "closed_form": "closed form [Hz]", "model": "model [Hz]",
        "rel_diff": "relative difference"})
    md += ["### Clamped load: frequencies against the closed form\n",
           "With the trolley held (`natural_frequencies(\"fixed\")`) the load is a clamped-free "
           "Euler-Bernoulli beam with mass m_e = m + m_a per metre (m alone in vacuum), whose "
           "natural frequencies are known in closed form:\n",
           "$$f_i = \\frac{(\\beta_i L)^2}{2\\pi L^2}\\sqrt{\\frac{EI}{m_e}},\\qquad "
           "1 + \\cos\\beta_i L\\,\\cosh\\beta_i L = 0 .$$\n",
           "The cantilever modes are the exact eigenfunctions of this problem, so the Galerkin model "
           "must reproduce it to rounding (the viscous damping c is uniform: it moves no |λ|).\n",
           to_markdown(clamped, formats={"β_i L": "{:.6f}", "closed form [Hz]": "{:.5g}",
                                         "model [Hz]": "{:.5g}", "relative difference": "{:.1e}"})]

    variants = v.variant_frequencies(p).rename(columns={
        "held": "trolley held [Hz]", "faithful_free": "faithful, trolley free [Hz]",
        "consistent_free": "consistent, trolley free [Hz]"})
    md += ["\n### Faithful and consistent variants, trolley free\n",
           "Letting the trolley move raises every frequency (the trolley is a finite mass at the "
           "clamp). The consistent variant lets the water's added mass act on the trolley row too "
           "(mass matrix entry (0,0) grows by m_a L and the coupling by m_a b_i), which changes the "
           "frequencies markedly: the two variants are different systems, not two discretizations "
           "of one.\n", to_markdown(variants, digits=4)]

    conv = v.mode_convergence(p)
    n_ref = 12  # the default reference of mode_convergence
    wide = conv[conv["variant"] == v.VARIANTS[0]][["n_modes"]].rename(columns={"n_modes": "N"})
    wide = wide.reset_index(drop=True)
    falling = []
    for variant in v.VARIANTS:
        sub = conv[conv["variant"] == variant].reset_index(drop=True)
        wide[f"{variant} f₁ [Hz]"] = sub["f1"]
        wide[f"{variant}: rel. diff. f₁"] = sub["rel_diff_f1"]
        wide[f"{variant}: rel. diff. f₂"] = sub["rel_diff_f2"]
        if (sub["f1"].diff().dropna() <= 0).all():
            falling.append(variant)
    md += ["\n### Convergence in the number of modes\n",
           f"First two trolley-free frequencies with N modes, relative to N = {n_ref}. "
           "With the trolley free the cantilever modes are no longer exact eigenfunctions "
           "(the trolley's inertia couples them), so the frequencies depend on N. The consistent "
           "variant is symmetric: its undamped Galerkin frequencies are Rayleigh-Ritz upper bounds and can "
           "only fall as N grows. The first frequency falls monotonically here for: "
           + (", ".join(falling) if falling else "neither variant") + ".\n",
           to_markdown(wide, formats={c: ("{:.5g}" if "[Hz]" in c else "{:.1e}") for c in wide.columns[1:]})]

    steps = v.step_convergence(p)
    auto = {r.integrator: r.substeps for r in steps[steps["automatic"]].itertuples()}
    ref_substeps = 32 * auto["rk4"]  # the default reference of step_convergence
    table = steps.assign(
        integrator=[m + (" (default)" if m == "etdrk4" else "") for m in steps["integrator"]],
        h=1e3 * steps["h"], automatic=["automatic" if a else "" for a in steps["automatic"]],
    ).rename(columns={"h": "h [ms]", "h_omega_max": "h ω_max", "max_error": "max state error",
                      "observed_order": "observed order", "automatic": "note"})
    md += ["\n### Convergence in the integration step\n",
           "The plant integrates each controller period on a fixed substep h = dt / substeps, with "
           f"ETDRK4 by default (automatic choice: {auto['etdrk4']} substeps, h ≤ 25 ms) or classical RK4 "
           f"(automatic: {auto['rk4']} substeps, h ω_max ≤ 1). Below: the largest state error after 30 "
           "periods (input u_k = 100 sin(0.5 k) N and the 8 Hz, 50 N trolley disturbance, evaluated "
           f"continuously) against RK4 with {ref_substeps} substeps; the observed order should approach 4 "
           "as the step shrinks.\n",
           to_markdown(table, formats={"h [ms]": "{:.3g}", "h ω_max": "{:.3g}", "max state error": "{:.2e}",
                                       "observed order": "{:.2f}"})]

    energy = v.energy_check(p).rename(columns={
        "E0": "E(0) [J]", "max_rise": "largest rise per 0.01 s [J]", "dE": "E(1 s) − E(0) [J]",
        "P0": "P(0) [kg m/s]", "dP": "P(1 s) − P(0) [kg m/s]"})
    md += ["\n### Energy and momentum of the two variants\n",
           "From the trolley moving at 1 m/s with the load at rest, u = 0, drag on, 1 s at dt = 0.01 s. "
           "The energy is the same function for both (kinetic energy of trolley, load and entrained "
           "water plus strain energy). As printed (faithful) the water forces never reach the trolley: "
           "its momentum row is conserved exactly, and the drag on the load's absolute velocity does "
           "not reach the trolley, so the energy can *rise* between samples. The consistent variant "
           "is passive: its energy only falls, and the drag takes momentum out.\n",
           to_markdown(energy, formats={"E(0) [J]": "{:.4g}", "largest rise per 0.01 s [J]": "{:+.3g}",
                                        "E(1 s) − E(0) [J]": "{:+.4g}", "P(0) [kg m/s]": "{:.4g}",
                                        "P(1 s) − P(0) [kg m/s]": "{:+.3g}"})]
    return "\n".join(md)


# -- the Controllers page -----------------------------------------------------------
def _gain_text(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def gains_table(name: str, overrides: dict | None = None):
    """The gains controller ``name`` runs with: its defaults with ``overrides`` applied.

    Parameters
    ----------
    name : str
        A registered name (:func:`controllers.controller_names`).
    overrides : dict, optional
        Field -> value replacing defaults.

    Returns
    -------
    pandas.DataFrame or None
        One row per field: ``gain``, ``value`` (as text), ``meaning`` (the gains dataclass's
        numpydoc description); None if the controller takes no gains.
    """
    import pandas as pd
    from numpydoc.docscrape import NumpyDocString

    from controllers import controller_record

    gcls = controller_record(name).gains_type
    if gcls is None:
        return None
    gains = gcls(**(overrides or {}))
    desc = {}
    for prm in NumpyDocString(gcls.__doc__ or "")["Parameters"]:
        for n in prm.name.split(","):
            desc[n.strip()] = " ".join(prm.desc)
    return pd.DataFrame([{"gain": f.name, "value": _gain_text(getattr(gains, f.name)),
                          "meaning": desc.get(f.name, "")} for f in dataclasses.fields(gains)])


def gains_page() -> str:
    """Every registered controller with the defaults of its gains (:func:`gains_table`)."""
    from controllers import CONTROLLER_NAMES, controller_record

    md = []
    for name in CONTROLLER_NAMES:
        record = controller_record(name)
        cls = record.load()
        md.append(f"### `{name}`: {{class}}`~{cls.__module__}.{cls.__name__}`\n")
        md.append(((cls.__doc__ or "").strip().splitlines() or [""])[0] + "\n")
        table = gains_table(name)
        if table is None:
            md.append("No gains dataclass.\n")
            continue
        gcls = record.gains_type
        table = table.assign(gain=[f"`{g}`" for g in table["gain"]], value=[f"`{x}`" for x in table["value"]])
        md.append(f"Defaults of {{class}}`~{gcls.__module__}.{gcls.__name__}`:\n\n"
                  + to_markdown(table.rename(columns={"value": "default",
                                                      "meaning": "meaning (from the docstring)"})))
    return "\n".join(md)


def sign_convention_page(check) -> str:
    """The table of :func:`studies.analysis.validation.sign_convention_check`, with its caption.

    Parameters
    ----------
    check : pandas.DataFrame
        As returned by :func:`~studies.analysis.validation.sign_convention_check`.
    """
    table = check.assign(scenario=[f"`{s}`" for s in check["scenario"]],
                         convention=[f"`{c}`" for c in check["convention"]],
                         ok=["ok" if ok else "diverged" for ok in check["ok"]])
    table = table.rename(columns={
        "convention": "sign convention", "ok": "status", "duration": "run length [s]",
        "max_abs_position": "max abs(x) [m]", "final_abs_error": "abs(e) at the end [m]",
        "mse": "MSE [m²]", "saturation_fraction": "fraction clipped [-]"})
    return ("The proposed controller with its default gains, once with our `e1 = x - x_d` "
            "(`sign_convention=\"spec\"`) and once with the paper's printed `e1 = x_d - x` "
            "(`\"printed\"`), everything else equal; computed when this page was built.\n\n"
            + to_markdown(table, formats={"run length [s]": "{:.1f}", "fraction clipped [-]": "{:.2f}"}))


# -- the Scenarios and metrics page ---------------------------------------------------
def scenario_table():
    """The ready-made scenarios (:data:`studies.experiment.scenarios.SCENARIOS`), one row each.

    Returns
    -------
    pandas.DataFrame
        ``name``, ``description``, ``duration [s]``, ``dt [s]``, ``reference``,
        ``disturbance [N]``, ``applied to``, ``input bounds [N]``.
    """
    import pandas as pd

    from ..experiment.scenarios import SCENARIOS

    return pd.DataFrame([{"name": f"`{sc.name}`", "description": sc.description,
                          "duration [s]": sc.duration, "dt [s]": sc.dt, "reference": sc.reference.kind,
                          "disturbance [N]": sc.disturbance.describe(), "applied to": sc.disturbance.entry,
                          "input bounds [N]": f"[{sc.u_min:g}, {sc.u_max:g}]"} for sc in SCENARIOS.values()])


def metric_table():
    """The metrics (:data:`studies.metrics.METRICS`), one row each, defined by their docstrings.

    Returns
    -------
    pandas.DataFrame
        ``name``, ``column``, ``unit``, ``better``, ``definition and window``.
    """
    import pandas as pd

    from ..metrics import METRICS

    return pd.DataFrame([{"name": f"`{m.name}`", "column": m.label, "unit": m.unit,
                          "better": "lower" if m.lower_is_better else "higher",
                          "definition and window (the function's docstring)":
                              " ".join(inspect.getdoc(m.function).split())} for m in METRICS.values()])


# -- the Results pages ----------------------------------------------------------------
#: What each information setting means, in one sentence of a results page (docs/decisions.md#information-settings).
_INFORMATION_TEXT = {
    "preview": "Information setting *H-step preview*: the controllers that can use the reference's next samples "
               "(NMPC, the LQ tracker) do; the others see it sample by sample.",
    "sample": "Information setting *sample by sample*: no controller sees the future reference.",
}


def _information(result) -> str:
    """The information setting a result was run in (its campaign configuration omits the default)."""
    return (result.config.get("campaign") or {}).get("information", "preview")


def _information_text(information: str) -> str:
    return _INFORMATION_TEXT.get(information, f"Information setting `{information}`.")


def _percent(x, unit: str = " %") -> str:
    """A fraction as a percentage with one decimal (``—`` if undefined)."""
    return f"{100 * x:.1f}{unit}" if math.isfinite(x) else format_value(x)


def _seeds_text(runs) -> str:
    """The run seeds per scenario, as the runs table records them."""
    seeds = runs.groupby("scenario", sort=False)["seed"].apply(lambda s: ", ".join(map(str, dict.fromkeys(s))))
    return "; ".join(f"{k}: {v}" for k, v in seeds.items()) or "none"


def _runs_ok(runs) -> dict:
    """``{(scenario, controller): "k/n"}``: how many runs reached their end (outcome ``ok``)."""
    ok = runs.groupby(["scenario", "controller"], sort=False)["outcome"]
    return {key: f"{int((s == 'ok').sum())}/{len(s)}" for key, s in ok}


def _description(name: str) -> str:
    """The description of a ready-made scenario (``""`` for another one)."""
    from ..experiment.scenarios import get_scenario

    try:
        return get_scenario(name).description
    except ValueError:
        return ""


def comparison_page(result, *, figures: dict | None = None, title: str = "Controller comparison",
                    source: str = "", labels: dict | None = None) -> str:
    """The comparison page: per scenario, the mean of every metric per controller.

    Parameters
    ----------
    result : studies.run.campaign_result.CampaignResult
        What was run and measured: its runs (its metrics are the columns), its configuration
        (its gains are listed), provenance and summary.
    figures : dict, optional
        ``{scenario: path}`` of a figure to show under each scenario's table, relative to the
        page.
    title : str
        Page title.
    source : str
        The study file's name, for the provenance.
    labels : dict of str to str, optional
        The name shown for each controller label (``{"nmpc": "nmpc (preview)"}``, from
        :func:`studies.cli.common.preview_labels`); default: the labels themselves.

    Returns
    -------
    str
        MyST Markdown of a whole page.
    """
    from ..analysis.tables import comparison_table

    runs = result.runs.replace({"controller": labels}) if labels else result.runs
    preview = [v for v in (labels or {}).values() if v.endswith("(preview)")]
    metrics = result.metrics
    table = comparison_table(runs, metrics)
    ok = _runs_ok(runs)
    wall = (result.summary or {}).get("wall_time")
    information = _information(result)
    per_cell = int(runs.groupby(["scenario", "controller"]).size().max()) if len(runs) else 0
    drawn = bool((result.config.get("campaign") or {}).get("parameters"))
    extra = {"campaign hash": f"`{result.config_hash[:12]}`", "study file": f"`{source}`" if source else "—",
             "draws": f"{per_cell} per (scenario, controller)" + ("" if drawn else ", nominal plant"),
             "run seeds": _seeds_text(runs), "information": information}
    if wall is not None:
        extra["simulation time"] = f"{wall:.1f} s on this machine"
    md = [f"# {title}\n",
          "Every controller of the study file on the paper's conditions, run by "
          "{func}`studies.analysis.judgement.run_campaign`; tables by {func}`studies.analysis.tables.comparison_table`. "
          "Each scenario is a versioned {mod}`studies.experiment.scenarios` scenario and each column a "
          "metric of {mod}`studies.metrics` (window and unit in {doc}`../scenarios_metrics`). Values are "
          f"means over {per_cell} run(s) per cell (*runs ok* counts the runs that reached their end); "
          "∞ means the run never settled, — that the value is undefined. "
          f"{_information_text(information)}\n",
          provenance_block(extra, result.provenance)]
    for name in dict.fromkeys(runs["scenario"]):
        sub = table[table["scenario"] == name].drop(columns=["scenario"]).copy()
        sub.insert(1, "runs ok", [ok[(name, c)] for c in sub["controller"]])
        description = _description(name)
        md.append(f"\n## Scenario `{name}`\n\n" + (f"{description}.\n" if description else ""))
        # colon fences: a backtick fence's info string may not contain backticks
        md.append(f":::{{table}} Scenario `{name}`: means over {per_cell} run(s), "
                  f"{information} information setting\n"
                  f":name: table-{name}\n\n" + to_markdown(sub) + "\n:::\n")
        if figures and name in figures:
            md.append(f":::{{figure}} {figures[name]}\n:name: fig-{name}\n:width: 100%\n\n"
                      f"Scenario `{name}`, first draw: trolley position and reference, load tip "
                      "deflection w(L) and applied input u, controllers overlaid"
                      + (f"; {', '.join(preview)} previews the reference" if preview else "") + ".\n:::\n")
    bad = runs[runs["outcome"] != "ok"]
    if len(bad):
        md.append("\n## Runs that did not finish\n\n"
                  + to_markdown(bad[["controller", "scenario", "draw", "seed", "status"]]))
    md.append("\n## Gains used\n\nThe gains each controller ran with (its defaults, with the "
              "study file's overrides applied).\n")
    gains = result.config.get("gains") or {}
    for label in result.labels:
        g = gains.get(label) or {}
        md.append(f"- `{label}`: " + (", ".join(f"{k} = {_gain_text(v)}" for k, v in g.items())
                                     or "no gains object"))
    return "\n".join(md) + "\n"


def audit_page(report, *, prov: dict | None = None) -> str:
    """The paper audit page from :func:`studies.analysis.audit.run_audit` (what ``crane audit`` prints).

    Parameters
    ----------
    report : studies.analysis.audit.AuditReport
        With its ``campaign`` (draws, seed, margin, hash, controllers).
    prov : dict, optional
        :func:`studies.run.store.provenance` (default: this process's versions).

    Returns
    -------
    str
        MyST Markdown of a whole page.
    """
    from ..experiment.scenarios import get_scenario

    sc = get_scenario(report.scenario)
    c = report.campaign
    body = report.to_markdown().split("\n", 1)[1]  # our own title
    return ("# The paper audit\n\nThe paper's comparison table and claims, checked for internal "
            "consistency and against our measured values by {func}`studies.analysis.audit.run_audit` "
            f"(the same computation as `crane audit --draws {c['draws']}`). Measured on `{report.scenario}` "
            f"({sc.description}) with every audited controller at its default gains over {c['draws']} paired "
            "uncertain plants; the paper names no scenario for its table.\n\n"
            + provenance_block({"scenario": f"`{report.scenario}`", "controllers": ", ".join(c["controllers"]),
                                "campaign": f"seed {c['seed']}, hash `{str(c['config_hash'])[:12]}`",
                                "margin": f"±{100 * c['margin']:g} %",
                                "tolerances": f"`{dataclasses.asdict(report.tolerances)}`"}, prov)
            + body)


def campaign_page(result, *, figures=(), source: str = "") -> str:
    """The parameter-uncertainty page: paired comparisons and claim verdicts of a campaign.

    Parameters
    ----------
    result : studies.run.campaign_result.CampaignResult
        Judged (``comparisons``, ``effects``, ``claims``: run with the study's statistics settings).
    figures : sequence of str
        Figure paths relative to the page (``paired_*`` and ``dist_*`` files).
    source : str
        The study file's name.

    Returns
    -------
    str
        MyST Markdown of a whole page.
    """
    from ..experiment.settings import StatisticsSettings

    c, runs = result.config.get("campaign") or {}, result.runs
    st = result.statistics or StatisticsSettings(baseline=result.labels[0])
    ranges = ", ".join(f"{p['name']} ∈ [{p['low']:g}, {p['high']:g}]"
                       + (f" ({p['scale']})" if p.get("scale", "linear") != "linear" else "")
                       for p in c.get("parameters", ()))
    wall = (result.summary or {}).get("wall_time")
    md = [f"# Parameter-uncertainty campaign `{result.name}`\n",
          f"{c.get('draws')} uncertain plants per (scenario, controller), drawn by Latin hypercube sampling "
          f"over {ranges}, the same draws and disturbance seeds for every controller (paired). "
          f"Controllers design with the {c.get('design', 'nominal')} plant. "
          f"{_information_text(_information(result))} Statistics by "
          "{func}`studies.analysis.statistics.compare_controllers`: each controller against the baseline "
          f"`{st.baseline}` on the same draws, {100 * st.confidence:g} % {st.method} bootstrap "
          f"confidence intervals ({st.resamples} resamples) and a Wilcoxon signed-rank p-value.\n",
          provenance_block({"campaign hash": f"`{result.config_hash[:12]}`", "study file": f"`{source}`",
                            "campaign seed": c.get("seed"), "draws": c.get("draws"),
                            "information": _information(result),
                            "scenarios": ", ".join(f"`{s}`" for s in dict.fromkeys(runs["scenario"])),
                            "controllers": ", ".join(f"`{x}`" for x in result.labels),
                            "runs": f"{len(runs)} ({int((runs['outcome'] == 'ok').sum())} ok)"
                                    + (f", {wall:.1f} s for this build" if wall is not None else "")},
                           result.provenance)]
    comp = result.comparisons
    if comp is not None and len(comp):
        ci = f"ratio [{100 * st.confidence:g} % CI]"
        table = comp.assign(
            scenario=[f"`{s}`" for s in comp["scenario"]], controller=[f"`{s}`" for s in comp["controller"]],
            **{ci: [f"{format_value(r)} [{format_value(lo)}, {format_value(hi)}]"
                    for r, lo, hi in zip(comp["ratio"], comp["ratio_low"], comp["ratio_high"])]},
            reduction=[format_reduction(x) for x in comp["reduction"]],
        )[["scenario", "metric", "controller", "n", "mean_controller", "mean_baseline", ci, "reduction",
           "wilcoxon_p"]]
        table = table.rename(columns={"n": "pairs", "mean_controller": "mean",
                                      "mean_baseline": f"mean {st.baseline}", "wilcoxon_p": "Wilcoxon p"})
        md.append("\n## Paired comparisons\n\n"
                  f"Ratio = mean(controller) / mean(`{st.baseline}`) with its confidence interval; "
                  "reduction = 1 − ratio (beyond −100 % shown as the ratio).\n\n"
                  + to_markdown(table, formats={"Wilcoxon p": "{:.2g}"}))
    eff = result.effects
    if eff is not None and len(eff):
        ci = f"median ratio [{100 * st.confidence:g} % CI]"
        table = eff.assign(
            scenario=[f"`{s}`" for s in eff["scenario"]], controller=[f"`{s}`" for s in eff["controller"]],
            finite=[finite_text(a, b) for a, b in zip(eff["finite_controller"], eff["finite_baseline"])],
            **{ci: [f"{format_value(r)} [{format_value(lo)}, {format_value(hi)}]" for r, lo, hi in
                    zip(eff["median_ratio"], eff["median_ratio_low"], eff["median_ratio_high"])]},
        )[["scenario", "metric", "controller", "n_pairs", "finite", ci, "ratio_of_means", "rank_p_holm", "verdict"]]
        md.append("\n## Effects, every pair kept\n\n"
                  f"Median paired ratio controller / `{st.baseline}` with its interval (never-settled runs kept "
                  f"as ∞), the ratio of means beside it; verdict with a ±{100 * st.margin:g} % "
                  f"equivalence margin. Rule: {eff['rule'].iloc[0]}.\n\n"
                  + to_markdown(table.rename(columns={"n_pairs": "pairs", "finite": "finite (ctrl / base)",
                                                      "ratio_of_means": "ratio of means",
                                                      "rank_p_holm": "rank p (Holm)"}),
                                formats={"rank p (Holm)": "{:.2g}"}))
    claims = result.claims
    if claims is not None and len(claims):
        table = claims.assign(
            scenario=[f"`{s}`" for s in claims["scenario"]],
            pair=[f"{a} vs {b}" for a, b in zip(claims["controller"], claims["baseline"])],
            claimed=[_percent(x) for x in claims["claimed_reduction"]],
            measured=[f"{format_reduction(r)} [{format_reduction(lo)}, {format_reduction(hi)}]" for r, lo, hi in
                      zip(claims["reduction"], claims["reduction_low"], claims["reduction_high"])],
        )[["name", "scenario", "metric", "pair", "claimed", "measured", "verdict"]]
        md.append("\n## Claims\n\n" + to_markdown(table.rename(columns={
            "name": "claim", "claimed": "claimed reduction", "measured": "measured [CI]"})))
    if figures:
        md.append("\n## Figures\n")
    for f in figures:
        stem = str(f).rsplit("/", 1)[-1].rsplit(".", 1)[0]
        what = "paired comparison" if stem.startswith("paired_") else "distribution over the draws"
        md.append(f":::{{figure}} {f}\n:width: 90%\n\n`{stem}`: {what}.\n:::\n")
    return "\n".join(md) + "\n"

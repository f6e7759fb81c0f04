"""The Markdown the documentation includes: tables and results turned into page text.

Each function takes what was computed (a DataFrame of :mod:`studies.analysis.validation`,
a :class:`~studies.run.pipeline.CampaignResult`, the registries of controllers, scenarios
and metrics) and returns MyST Markdown; it computes nothing itself. The docs extension
(``docs/_ext/crane_docs.py``) only writes these strings into the source tree. Tables go
through :func:`studies.analysis.tables.to_markdown`, provenance through
:func:`studies.run.store.provenance`.
"""

from __future__ import annotations

import dataclasses
import inspect

from ..analysis.tables import to_markdown
from ..run.store import provenance

__all__ = ["provenance_block", "validation_page", "gains_table", "gains_page", "sign_convention_page",
           "scenario_table", "metric_table"]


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
def _gains_class(name: str):
    from ..experiment.campaign import _gains_class as gains_class

    return gains_class(name)


def _gain_text(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def gains_table(name: str, overrides: dict | None = None):
    """The gains controller ``name`` runs with: its defaults with ``overrides`` applied.

    Parameters
    ----------
    name : str
        A registry name (:data:`controllers.CONTROLLER_NAMES`).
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

    gcls = _gains_class(name)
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
    from controllers import CONTROLLER_NAMES, controller_class

    md = []
    for name in CONTROLLER_NAMES:
        try:
            cls = controller_class(name)
        except ImportError as exc:
            md.append(f"### `{name}`\n\nNot available in this build ({exc}).\n")
            continue
        md.append(f"### `{name}`: {{class}}`~{cls.__module__}.{cls.__name__}`\n")
        md.append(((cls.__doc__ or "").strip().splitlines() or [""])[0] + "\n")
        table = gains_table(name)
        if table is None:
            md.append("No gains dataclass.\n")
            continue
        gcls = _gains_class(name)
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
        "mse": "MSE [m²]", "saturation_fraction": "fraction saturated [-]"})
    return ("The proposed controller with its default gains, once with our `e1 = x - x_d` "
            "(`sign_convention=\"spec\"`) and once with the paper's printed `e1 = x_d - x` "
            "(`\"printed\"`), everything else equal; computed when this page was built.\n\n"
            + to_markdown(table, formats={"run length [s]": "{:.1f}", "fraction saturated [-]": "{:.2f}"}))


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

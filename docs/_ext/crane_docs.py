"""Sphinx extension: the pages of the ocp-crane site that are computed, not written.

At ``builder-inited`` (before Sphinx reads any page) this writes into the source tree:

``api/*.md``
    One API page per public module of ``ocp_crane``, ``controllers`` and ``studies``
    (``automodule``, which documents the module's ``__all__``).
``_generated/crane_model.txt``
    The output of ``crane model`` (Getting started shows it).
``_generated/fragments/validation.md``
    The model-validation tables: natural frequencies against the closed form, the faithful
    and consistent variants, convergence in the number of modes and in the RK4 step,
    energy and momentum of the two variants.
``_generated/comparison.md`` and ``_generated/fig_*.png``
    The closed-loop comparison of the controllers of a study configuration
    (:class:`StudyConfig`), with metrics, figures and provenance.

Every number on these pages is computed here from the code at build time. The study
configuration is a TOML file (``docs/study.toml`` by default, one table per profile);
:func:`render_comparison` can also be called directly, which is what the test that changes
a gain does.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import inspect
import io
import json
import math
import os
import pkgutil
import subprocess
import sys
import time
from contextlib import redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["StudyConfig", "load_study_config", "render_comparison", "render_validation",
           "write_api_pages", "generate", "setup", "PUBLIC_PACKAGES", "public_modules"]

#: The packages whose API the site documents.
PUBLIC_PACKAGES = ("ocp_crane", "controllers", "studies")

PROFILES = ("fast", "full")
DOCS_DIR = Path(__file__).resolve().parent.parent
GENERATED = "_generated"


# -- study configuration -------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class StudyConfig:
    """What the results pages simulate: one profile of ``docs/study.toml``.

    Parameters
    ----------
    profile : {"fast", "full"}
        Name of the profile (``fast`` for CI: a few seconds of simulation).
    controllers : tuple of str
        Registered controller names (:data:`controllers.CONTROLLER_NAMES`), or
        ``"example_pd"``, the worked example of the Controllers page.
    scenarios : tuple of str
        Names of ready-made scenarios (:func:`studies.experiment.scenarios.get_scenario`), e.g. ``"low-v1"``.
    n_seeds : int
        Runs per (scenario, controller), >= 1; their seeds are the scenario's
        :meth:`~studies.experiment.scenarios.Scenario.run_seeds`.
    gains : dict of str to dict
        Per controller, overrides of the fields of its gains dataclass.
    metrics : tuple of str
        Columns of the tables: names in :data:`studies.metrics.METRICS`.
    audit_scenario : str
        Scenario whose measured values the paper audit compares with the paper's table
        ("" skips the audit page).
    audit_draws : int
        Paired uncertain plants of the audit campaign (:func:`studies.analysis.audit.run_audit`).
    campaign : str
        A ``crane study`` file (TOML, relative to ``base_dir``) for the
        parameter-uncertainty page ("" skips it).
    base_dir : str
        Folder that relative paths are resolved against (the configuration file's); not
        part of :attr:`config_hash`.
    """

    profile: str = "fast"
    controllers: tuple = ("pid", "lqr")
    scenarios: tuple = ("none-v1",)
    n_seeds: int = 1
    gains: dict = field(default_factory=dict)
    metrics: tuple = ()
    audit_scenario: str = ""
    audit_draws: int = 10
    campaign: str = ""
    base_dir: str = field(default="", compare=False)

    def __post_init__(self):
        from studies.metrics import METRICS
        from studies.experiment.scenarios import get_scenario
        from studies.analysis.tables import TABLE_METRICS

        if self.profile not in PROFILES:
            raise ValueError(f"StudyConfig.profile = {self.profile!r} is not allowed: must be one of {PROFILES}")
        if not self.scenarios:
            raise ValueError("StudyConfig.scenarios = () is not allowed: name at least one scenario")
        for name in self.scenarios + ((self.audit_scenario,) if self.audit_scenario else ()):
            get_scenario(name)  # raises ValueError listing the known names
        allowed = _controller_names()
        if not self.controllers or not set(self.controllers) <= set(allowed):
            raise ValueError(f"StudyConfig.controllers = {self.controllers!r} is not allowed: "
                             f"a non-empty subset of {allowed}")
        if isinstance(self.n_seeds, bool) or not isinstance(self.n_seeds, int) or self.n_seeds < 1:
            raise ValueError(f"StudyConfig.n_seeds = {self.n_seeds!r} is not allowed: an integer >= 1")
        if not set(self.gains) <= set(self.controllers):
            raise ValueError(f"StudyConfig.gains names {sorted(set(self.gains) - set(self.controllers))}, "
                             f"which are not among the controllers {self.controllers}")
        if not self.metrics:
            object.__setattr__(self, "metrics", tuple(TABLE_METRICS))
        unknown = [m for m in self.metrics if m not in METRICS]
        if unknown:
            raise ValueError(f"StudyConfig.metrics = {self.metrics!r} is not allowed: names in {tuple(METRICS)}")

    def as_dict(self) -> dict:
        """The configuration as plain JSON-able data (tuples as lists), without ``base_dir``."""
        d = dataclasses.asdict(self)
        d.pop("base_dir")
        return json.loads(json.dumps(d))

    @property
    def campaign_path(self) -> Path | None:
        """The campaign study file, resolved against ``base_dir`` (None if there is none)."""
        if not self.campaign:
            return None
        return (Path(self.base_dir or DOCS_DIR) / self.campaign).resolve()

    @property
    def config_hash(self) -> str:
        """First 12 hex digits of the SHA-256 of the canonical JSON of :meth:`as_dict`."""
        return _hash(self.as_dict())


def _hash(data) -> str:
    """First 12 hex digits of the SHA-256 of the canonical JSON of ``data``."""
    blob = json.dumps(data, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def _controller_names() -> tuple:
    from studies.experiment.specs import available_controllers

    return tuple(available_controllers()) + ("example_pd",)


def load_study_config(path=None, profile: str = "fast") -> StudyConfig:
    """Read one profile of a study-configuration TOML file.

    Parameters
    ----------
    path : str or Path, optional
        The file (default ``docs/study.toml``). Top-level keys are shared by every
        profile; a table ``[fast]`` or ``[full]`` overrides them; ``[<profile>.gains.<name>]``
        (or a top-level ``[gains.<name>]``) holds the gain overrides of controller ``<name>``.
        A relative ``campaign`` path is resolved against the file's folder
        (:attr:`StudyConfig.campaign_path`).
    profile : {"fast", "full"}

    Returns
    -------
    StudyConfig

    Raises
    ------
    ValueError
        For an unknown profile or key, naming it.
    """
    import tomllib

    if profile not in PROFILES:
        raise ValueError(f"profile = {profile!r} is not allowed: must be one of {PROFILES}")
    path = DOCS_DIR / "study.toml" if path is None else Path(path)
    data = tomllib.loads(Path(path).read_text())
    shared = {k: v for k, v in data.items() if k not in PROFILES}
    own = data.get(profile, {})
    merged = {**shared, **own}
    gains = {}
    for source in (shared.get("gains", {}), own.get("gains", {})):
        for name, values in source.items():
            gains[name] = {**gains.get(name, {}), **values}
    known = {f.name for f in dataclasses.fields(StudyConfig)} - {"profile"}
    unknown = set(merged) - known
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}; allowed: {sorted(known)}")
    for key in ("controllers", "scenarios", "metrics"):
        if key in merged:
            merged[key] = tuple(merged[key])
    merged["gains"] = {c: g for c, g in gains.items() if c in merged.get("controllers", ())}
    return StudyConfig(profile=profile, base_dir=str(Path(path).resolve().parent), **merged)


# -- controllers ----------------------------------------------------------------------
def _controller_specs(cfg: StudyConfig) -> list:
    """One :class:`studies.experiment.specs.ControllerSpec` per configured controller, gains applied."""
    from studies.experiment.specs import ControllerSpec

    specs = []
    for name in cfg.controllers:
        overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in cfg.gains.get(name, {}).items()}
        if name == "example_pd":
            from crane_example import PdController, PdGains

            gains = PdGains(**overrides)
            specs.append(ControllerSpec(name, lambda sc, g=gains: PdController(
                gains=g, dt=sc.dt, u_min=sc.u_min, u_max=sc.u_max)))
        else:
            specs.append(ControllerSpec(name, gains=overrides))
    return specs


def _gains_class(name: str):
    """The gains dataclass that controller ``name`` takes (from its ``gains`` annotation), or None."""
    import typing

    if name == "example_pd":
        from crane_example import PdGains

        return PdGains
    from controllers import controller_class

    hint = typing.get_type_hints(controller_class(name).__init__).get("gains")
    found = [a for a in typing.get_args(hint) or (hint,) if dataclasses.is_dataclass(a)]
    return found[0] if found else None


def _gains_used(name: str, cfg: StudyConfig) -> dict:
    """The gains controller ``name`` runs with under ``cfg``: defaults plus overrides."""
    gcls = _gains_class(name)
    if gcls is None:
        return {}
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in cfg.gains.get(name, {}).items()}
    return dataclasses.asdict(gcls(**overrides))


# -- provenance ---------------------------------------------------------------------
def _git_commit() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=DOCS_DIR, text=True,
                             capture_output=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=DOCS_DIR,
                               text=True, capture_output=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (sha or "unknown") + (" (with local changes)" if dirty else "")


def _provenance(extra: dict, versions: dict | None = None) -> str:
    from studies.run.study import package_versions

    versions = versions or package_versions()
    lines = [f"- **{k}**: {v}" for k, v in extra.items()]
    lines.append(f"- **code**: git {_git_commit()}")
    lines.append("- **versions**: " + ", ".join(f"{k} {v}" for k, v in versions.items() if v))
    return ":::{admonition} Provenance\n:class: provenance\n\n" + "\n".join(lines) + "\n:::\n"


def _table(header, rows) -> str:
    def cell(c):
        return str(c).replace("|", "\\|")  # a literal bar would end the cell

    def numeric(j):
        try:
            [float(str(row[j]).split()[0].rstrip("%")) for row in rows]
        except (ValueError, IndexError):
            return False
        return bool(rows)

    rule = "|" + "".join("---:|" if numeric(j) else "---|" for j in range(len(header)))
    out = ["| " + " | ".join(map(cell, header)) + " |", rule]
    out += ["| " + " | ".join(map(cell, row)) + " |" for row in rows]
    return "\n".join(out) + "\n"


def _fmt(v, spec="{:.4g}") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if isinstance(v, float) and math.isinf(v):
        return "never"
    return spec.format(v)


def _fmt_gain(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


# -- the comparison page ------------------------------------------------------------
def run_comparison(cfg: StudyConfig):
    """Run the study of ``cfg`` with :func:`studies.run.study.run_study`.

    Returns
    -------
    study : studies.run.study.StudyResult
    seconds : float
        Wall time [s].
    """
    from studies.run.study import run_study

    start = time.perf_counter()
    study = run_study(_controller_specs(cfg), list(cfg.scenarios), n_seeds=cfg.n_seeds, progress=False)
    return study, time.perf_counter() - start


def render_comparison(cfg: StudyConfig, outdir, study=None) -> str:
    """Run the study ``cfg`` and write its page (Markdown) and figures into ``outdir``.

    Parameters
    ----------
    cfg : StudyConfig
    outdir : str or Path
        Folder for ``comparison.md`` and ``figures/<scenario>.png`` (created if missing).
    study : studies.run.study.StudyResult, optional
        Already-run results of ``cfg`` (default: run them here).

    Returns
    -------
    str
        The Markdown of the page (also written to ``outdir / "comparison.md"``).
    """
    from studies.report.figures import plot_study
    from studies.experiment.scenarios import get_scenario
    from studies.analysis.tables import comparison_table, to_markdown

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    seconds = None
    if study is None:
        study, seconds = run_comparison(cfg)
    scs = [get_scenario(n) for n in cfg.scenarios]
    figs = {p.stem: p for p in plot_study(study, outdir / "figures",
                                            descriptions={s.name: s.description for s in scs})}
    table = comparison_table(study.runs, list(cfg.metrics))
    summary = study.runs.groupby(["scenario", "controller"], sort=False)["status"].apply(
        lambda s: f"{int((s == 'ok').sum())}/{len(s)}")
    extra = {"configuration hash": f"`{cfg.config_hash}`", "profile": cfg.profile,
             "seeds": "; ".join(f"{k}: {', '.join(map(str, v))}" for k, v in study.manifest["seeds"].items()),
             "configuration": f"`{json.dumps(cfg.as_dict(), sort_keys=True)}`"}
    if seconds is not None:
        extra["simulation time"] = f"{seconds:.1f} s on this machine"
    md = [f"# Controller comparison ({cfg.profile} profile)\n",
          "Every controller of the study configuration on the paper's conditions, run by "
          "{func}`studies.run.study.run_study`; tables by {func}`studies.analysis.tables.comparison_table`, "
          "figures by {func}`studies.report.figures.plot_study`. Each scenario is a versioned "
          "{mod}`studies.experiment.scenarios` scenario and each column a metric of {mod}`studies.metrics` "
          "(window and unit in {doc}`../scenarios_metrics`). Values are means over "
          f"{cfg.n_seeds} run(s) per cell (*runs ok* counts the runs that reached their end); "
          "∞ means the run never settled, — that the value is undefined.\n",
          _provenance(extra, study.manifest["versions"])]
    for sc in scs:
        sub = table[table["scenario"] == sc.name].drop(columns=["scenario"]).copy()
        sub.insert(1, "runs ok", [summary[(sc.name, c)] for c in sub["controller"]])
        md.append(f"\n## Scenario `{sc.name}`\n\n{sc.description}.\n")
        # colon fences: a backtick fence's info string may not contain backticks
        md.append(f":::{{table}} Scenario `{sc.name}`: means over {cfg.n_seeds} run(s)\n"
                  f":name: table-{sc.name}\n\n" + to_markdown(sub) + "\n:::\n")
        if sc.name in figs:
            md.append(f":::{{figure}} figures/{figs[sc.name].name}\n:name: fig-{sc.name}\n:width: 100%\n\n"
                      f"Scenario `{sc.name}`, first seed: trolley position and reference, load tip "
                      "deflection w(L) and applied input u, controllers overlaid.\n:::\n")
    bad = study.runs[study.runs["status"] != "ok"]
    if len(bad):
        md.append("\n## Runs that did not finish\n\n" + _table(
            ["controller", "scenario", "seed", "status"],
            [[r.controller, r.scenario, r.seed, r.status] for r in bad.itertuples(index=False)]))
    md.append("\n## Gains used\n\nThe gains each controller ran with (its defaults, with the "
              "configuration's overrides applied).\n")
    for name in cfg.controllers:
        runs = study.select(controller=name)
        g = _gains_used(name, cfg)
        md.append(f"- `{name}`: " + (", ".join(f"{k} = {_fmt_gain(v)}" for k, v in g.items())
                                    or "no gains object") + ("" if runs else " (no run produced a time series)"))
    text = "\n".join(md) + "\n"
    (outdir / "comparison.md").write_text(text)
    return text


# -- the audit page -----------------------------------------------------------------
def render_audit(cfg: StudyConfig, outdir, study=None) -> str:
    """The paper audit on ``cfg.audit_scenario``: write ``outdir / "audit.md"``.

    Parameters
    ----------
    cfg : StudyConfig
    outdir : str or Path
    study : studies.run.study.StudyResult, optional
        A study whose runs include the audit scenario and the audited controllers
        (reused instead of running them again).

    Returns
    -------
    str
        The Markdown of the page.
    """
    from studies.analysis.audit import run_audit
    from studies.experiment.scenarios import get_scenario
    from studies.run.store import package_versions

    sc = get_scenario(cfg.audit_scenario)
    # the one audit computation, as `crane audit --draws N` runs it (study is not reused: the
    # audit is a paired campaign of its own)
    report = run_audit(sc.name, draws=cfg.audit_draws)
    c = report.campaign
    body = report.to_markdown().split("\n", 1)[1]  # our own title
    text = ("# The paper audit\n\nThe paper's comparison table and claims (SPEC §5), checked for "
            "internal consistency and against our measured values by {func}`studies.analysis.audit.run_audit` "
            f"(the same computation as `crane audit --draws {cfg.audit_draws}`). "
            f"Measured on `{sc.name}` ({sc.description}) with every audited controller at its "
            f"default gains over {c['draws']} paired uncertain plants; the paper names no scenario for its table.\n\n"
            + _provenance({"scenario": f"`{sc.name}`", "controllers": ", ".join(c["controllers"]),
                           "campaign": f"seed {c['seed']}, hash `{c['config_hash']}`",
                           "margin": f"±{100 * c['margin']:g} %",
                           "tolerances": f"`{dataclasses.asdict(report.tolerances)}`"},
                          package_versions()) + body)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "audit.md").write_text(text)
    return text


def _read_store_csv(path: Path):
    """A table written by :meth:`studies.run.store.ResultStore.write_table` (``#`` header lines)."""
    import pandas as pd

    lines = Path(path).read_text().splitlines()
    skip = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    return pd.read_csv(path, skiprows=skip)


# -- the uncertainty campaign page --------------------------------------------------
def render_campaign(study_file, outdir) -> str:
    """Run (or resume) the ``crane study`` file and write ``outdir / "campaign.md"``.

    The campaign's store lives in ``outdir / "campaign" / <campaign hash>-<commit>``: a rebuild
    of the same campaign on the same commit resumes from it; a changed campaign, another commit
    or uncommitted changes run it afresh. It always runs on the serial executor (the study
    file's executor is for the command line).

    Parameters
    ----------
    study_file : str or Path
        A study file (:func:`studies.experiment.studyfile.load_study_file`).
    outdir : str or Path

    Returns
    -------
    str
        The Markdown of the page.
    """
    from studies.analysis.audit import format_reduction

    from studies.cli.study import run_study_file
    from studies.run.store import provenance
    from studies.experiment.studyfile import load_study_file

    import shutil

    from studies.run.store import code_version

    study = load_study_file(study_file)
    c = study.campaign
    outdir = Path(outdir)
    # Stored chunks are reused only by the same campaign on the same committed code: the
    # campaign hash does not cover the code, and numbers of older code must not reappear.
    code = code_version()
    key = "".join(ch if ch.isalnum() else "-" for ch in code)[:12]
    folder = outdir / "campaign" / f"{c.config_hash[:16]}-{key}"
    if "dirty" in code or "unknown" in code:
        shutil.rmtree(folder, ignore_errors=True)
    for old in (outdir / "campaign").glob(f"{c.config_hash[:16]}-*"):
        if old != folder:  # the same campaign on older code: never shown again
            shutil.rmtree(old, ignore_errors=True)
    study = dataclasses.replace(study, output=folder,
                                executor=dataclasses.replace(study.executor, kind="serial", workers=None,
                                                             address=None))
    start = time.perf_counter()
    with redirect_stdout(io.StringIO()):
        status = run_study_file(study, figures=True, quiet=True)
    seconds = time.perf_counter() - start
    if status != 0:
        raise RuntimeError(f"the campaign {study_file} failed with status {status}")
    runs = _read_store_csv(folder / "runs.csv")
    st = study.statistics
    prov = provenance(c.to_config(), seeds=c.seeds)
    ranges = ", ".join(f"{p.name} ∈ [{p.low:g}, {p.high:g}]" + (f" ({p.scale})" if p.scale != "linear" else "")
                       for p in c.parameters)
    md = [f"# Parameter-uncertainty campaign `{c.name}`\n",
          f"{c.draws} uncertain plants per (scenario, controller), drawn by Latin hypercube sampling "
          f"over {ranges}, the same draws and disturbance seeds for every controller (paired). "
          f"Controllers design with the {c.design} plant. Statistics by "
          "{func}`studies.analysis.statistics.compare_controllers`: each controller against the baseline "
          f"`{st.baseline}` on the same draws, {100 * st.confidence:g} % {st.method} bootstrap "
          f"confidence intervals ({st.resamples} resamples) and a Wilcoxon signed-rank p-value.\n",
          _provenance({"campaign hash": f"`{c.config_hash}`", "study file": f"`{Path(study_file).name}`",
                       "campaign seed": c.seed, "draws": c.draws,
                       "scenarios": ", ".join(f"`{s}`" for s in c.scenarios),
                       "controllers": ", ".join(f"`{x.label}`" for x in c.controllers),
                       "runs": f"{len(runs)} ({int((runs['status'] == 'ok').sum())} ok), "
                               f"{seconds:.1f} s for this build"},
                      prov.get("packages"))]
    stats_path = folder / "statistics.csv"
    if stats_path.exists():
        df = _read_store_csv(stats_path)
        rows = [[f"`{r.scenario}`", r.metric, f"`{r.controller}`", r.n, _fmt(r.mean_controller),
                 _fmt(r.mean_baseline), f"{_fmt(r.ratio)} [{_fmt(r.ratio_low)}, {_fmt(r.ratio_high)}]",
                 format_reduction(r.reduction), _fmt(r.wilcoxon_p, "{:.2g}")]
                for r in df.itertuples(index=False)]
        md.append("\n## Paired comparisons\n\n"
                  f"Ratio = mean(controller) / mean(`{st.baseline}`) with its confidence interval; "
                  "reduction = 1 − ratio (beyond −100 % shown as the ratio).\n\n" + _table(
                      ["scenario", "metric", "controller", "pairs", "mean", f"mean {st.baseline}",
                       f"ratio [{100 * st.confidence:g} % CI]", "reduction", "Wilcoxon p"], rows))
    effects_path = folder / "effects.csv"
    if effects_path.exists():
        df = _read_store_csv(effects_path)
        rows = [[f"`{r.scenario}`", r.metric, f"`{r.controller}`", r.n_pairs,
                 f"{_fmt(100 * r.finite_controller, '{:.0f}')} / {_fmt(100 * r.finite_baseline, '{:.0f}')} %",
                 f"{_fmt(r.median_ratio)} [{_fmt(r.median_ratio_low)}, {_fmt(r.median_ratio_high)}]",
                 _fmt(r.ratio_of_means), _fmt(r.rank_p_holm, "{:.2g}"), r.verdict]
                for r in df.itertuples(index=False)]
        md.append("\n## Effects, every pair kept\n\n"
                  f"Median paired ratio controller / `{st.baseline}` with its {100 * st.confidence:g} % interval "
                  f"(never-settled runs kept as ∞), the ratio of means beside it; verdict with a "
                  f"±{100 * st.margin:g} % equivalence margin. Rule: {df.rule.iloc[0] if len(df) else ''}.\n\n"
                  + _table(["scenario", "metric", "controller", "pairs", "finite (ctrl / base)",
                            "median ratio [CI]", "ratio of means", "rank p (Holm)", "verdict"], rows))
    claims_path = folder / "claims.csv"
    if claims_path.exists():
        df = _read_store_csv(claims_path)
        rows = [[r.name, f"`{r.scenario}`", r.metric, f"{r.controller} vs {r.baseline}",
                 f"{100 * r.claimed_reduction:.1f} %",
                 f"{format_reduction(r.reduction)} [{format_reduction(r.reduction_low)}, "
                 f"{format_reduction(r.reduction_high)}]",
                 r.verdict] for r in df.itertuples(index=False)]
        md.append("\n## Claims\n\n" + _table(
            ["claim", "scenario", "metric", "pair", "claimed reduction", "measured [CI]", "verdict"], rows))
    figs = sorted((folder / "figures").glob("paired_*.png")) + sorted((folder / "figures").glob("dist_*.png"))
    if figs:
        md.append("\n## Figures\n")
    for f in figs:
        rel = f.relative_to(outdir)
        what = "paired comparison" if f.name.startswith("paired_") else "distribution over the draws"
        md.append(f":::{{figure}} {rel.as_posix()}\n:width: 90%\n\n`{f.stem}`: {what}.\n:::\n")
    text = "\n".join(md) + "\n"
    (outdir / "campaign.md").write_text(text)
    return text


# -- the controllers page -----------------------------------------------------------
def render_controllers(outdir) -> str:
    """Write ``gains.md`` (every registered controller's gains) and ``sign_convention.md``.

    Parameters
    ----------
    outdir : str or Path

    Returns
    -------
    str
        The Markdown of ``gains.md``.
    """
    from numpydoc.docscrape import NumpyDocString

    from controllers import CONTROLLER_NAMES, controller_class

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    md = []
    for name in CONTROLLER_NAMES:
        try:
            cls = controller_class(name)
        except ImportError as exc:
            md.append(f"### `{name}`\n\nNot available in this build ({exc}).\n")
            continue
        gcls = _gains_class(name)
        md.append(f"### `{name}`: {{class}}`~{cls.__module__}.{cls.__name__}`\n")
        summary = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
        md.append(summary + "\n")
        if gcls is None:
            md.append("No gains dataclass.\n")
            continue
        gains = gcls()
        desc = {}
        for prm in NumpyDocString(gcls.__doc__ or "")["Parameters"]:
            for n in prm.name.split(","):
                desc[n.strip()] = " ".join(prm.desc)
        rows = [[f"`{f.name}`", f"`{_fmt_gain(getattr(gains, f.name))}`", desc.get(f.name, "")]
                for f in dataclasses.fields(gains)]
        md.append(f"Defaults of {{class}}`~{gcls.__module__}.{gcls.__name__}`:\n\n"
                  + _table(["gain", "default", "meaning (from the docstring)"], rows))
    text = "\n".join(md)
    (outdir / "gains.md").write_text(text)
    _render_sign_convention(outdir)
    return text


def _render_sign_convention(outdir: Path) -> str:
    from controllers import make_controller
    from studies.metrics import METRICS
    from studies.experiment.scenarios import get_scenario
    from studies.run.batch import plant_for
    from studies.run.simulation import closed_loop

    rows = []
    for sc_name in ("none-v1", "low-v1"):
        sc = get_scenario(sc_name)
        plant = plant_for(sc.plant, sc.dt)
        seeds = sc.run_seeds(1)
        for conv in ("spec", "printed"):
            ctrl = make_controller("proposed", design_params=sc.design_params, dt=sc.dt,
                                   gains=_gains_class("proposed")(sign_convention=conv))
            [r] = closed_loop(plant, ctrl, reference=sc.reference_array(),
                              forcing=sc.forcing(seeds, n_sines=plant.n_sines), seeds=seeds,
                              throw=False, scenario=sc.name)
            e = np.abs(r.error)
            rows.append([f"`{sc.name}`", f"`{conv}`", "ok" if r.ok else "diverged",
                         f"{r.time[-1]:.1f}", f"{np.max(np.abs(r.position)):.4g}", f"{e[-1]:.4g}",
                         _fmt(METRICS["mse"](r)), f"{METRICS['saturation_fraction'](r):.2f}"])
    text = ("The proposed controller with its default gains, once with SPEC's `e1 = x - x_d` "
            "(`sign_convention=\"spec\"`) and once with the paper's printed `e1 = x_d - x` "
            "(`\"printed\"`), everything else equal; computed when this page was built.\n\n"
            + _table(["scenario", "sign convention", "status", "run length [s]", "max abs(x) [m]",
                      "abs(e) at the end [m]", "MSE [m²]", "fraction saturated [-]"], rows))
    (outdir / "sign_convention.md").write_text(text)
    return text


# -- scenarios and metrics --------------------------------------------------------
def render_definitions(outdir) -> None:
    """Write ``scenarios.md`` and ``metrics.md``: the definitions, from the code.

    Parameters
    ----------
    outdir : str or Path
    """
    import inspect

    from studies.metrics import METRICS
    from studies.experiment.scenarios import SCENARIOS

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    rows = []
    for sc in SCENARIOS.values():
        d = sc.disturbance
        rows.append([f"`{sc.name}`", sc.description, f"{sc.duration:g}", f"{sc.dt:g}",
                     f"{sc.reference.kind}", f"{d.describe()}", d.entry,
                     f"[{sc.u_min:g}, {sc.u_max:g}]"])
    (outdir / "scenarios.md").write_text(_table(
        ["name", "description", "duration [s]", "dt [s]", "reference", "disturbance [N]",
         "applied to", "input bounds [N]"], rows))
    rows = []
    for m in METRICS.values():
        doc = " ".join(inspect.getdoc(m.function).split())
        rows.append([f"`{m.name}`", m.label, m.unit, "lower" if m.lower_is_better else "higher", doc])
    (outdir / "metrics.md").write_text(_table(
        ["name", "column", "unit", "better", "definition and window (the function's docstring)"], rows))


# -- the validation page ------------------------------------------------------------
def render_validation(outdir) -> str:
    """Compute the model-validation tables and write ``outdir / "validation.md"``.

    Parameters
    ----------
    outdir : str or Path

    Returns
    -------
    str
        The Markdown of the page.
    """
    from ocp_crane import CraneModel, CraneParams, Plant, cantilever_roots

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    p = CraneParams()
    faithful = CraneModel(p)
    consistent = CraneModel(dataclasses.replace(p, model="consistent"))
    N = p.n_modes
    md = ["All numbers in this section are computed by `docs/_ext/crane_docs.py` from "
          "{class}`ocp_crane.CraneModel` and {class}`ocp_crane.Plant` while the site is built, "
          "at the default {class}`ocp_crane.CraneParams` unless a column says otherwise.\n",
          _provenance({"parameters hash": f"`{_hash(dataclasses.asdict(p))}`",
                       "parameters": f"`{dataclasses.asdict(p)}`",
                       "seeds": "none (no random input on this page)"})]

    # 1. clamped load against the closed form
    bl = cantilever_roots(N)
    rows = []
    for label, prm in (("in water", p), ("in vacuum", dataclasses.replace(p, C_a=0.0, C_d=0.0))):
        m = CraneModel(prm)
        f_model = m.natural_frequencies("fixed")
        f_exact = bl**2 / (2 * np.pi * prm.L**2) * np.sqrt(prm.EI / prm.effective_mass_per_length)
        for i in range(N):
            rows.append([label, i + 1, f"{bl[i]:.6f}", f"{f_exact[i]:.5g}", f"{f_model[i]:.5g}",
                         f"{abs(f_model[i] / f_exact[i] - 1):.1e}"])
    md += ["### Clamped load: frequencies against the closed form\n",
           "With the trolley held (`natural_frequencies(\"fixed\")`) the load is a clamped-free "
           "Euler-Bernoulli beam with mass m_e = m + m_a per metre (m alone in vacuum), whose "
           "natural frequencies are known in closed form:\n",
           "$$f_i = \\frac{(\\beta_i L)^2}{2\\pi L^2}\\sqrt{\\frac{EI}{m_e}},\\qquad "
           "1 + \\cos\\beta_i L\\,\\cosh\\beta_i L = 0 .$$\n",
           "The cantilever modes are the exact eigenfunctions of this problem, so the Galerkin model "
           "must reproduce it to rounding (the viscous damping c is uniform: it moves no |λ|).\n",
           _table(["medium", "mode", "β_i L", "closed form [Hz]", "model [Hz]", "relative difference"], rows)]

    # 2. faithful vs consistent, trolley free
    ff, fc = faithful.natural_frequencies("free"), consistent.natural_frequencies("free")
    fx = faithful.natural_frequencies("fixed")
    rows = [[i + 1, f"{fx[i]:.4g}", f"{ff[i]:.4g}", f"{fc[i]:.4g}"] for i in range(N)]
    md += ["\n### Faithful and consistent variants, trolley free\n",
           "Letting the trolley move raises every frequency (the trolley is a finite mass at the "
           "clamp). The consistent variant lets the water's added mass act on the trolley row too "
           "(mass matrix entry (0,0) grows by m_a L and the coupling by m_a b_i), which changes the "
           "frequencies markedly: the two variants are different systems, not two discretizations "
           "of one.\n",
           _table(["mode", "trolley held [Hz]", "faithful, trolley free [Hz]",
                   "consistent, trolley free [Hz]"], rows)]

    # 3. convergence in the number of modes
    n_ref = 12
    ref = {v: CraneModel(dataclasses.replace(p, model=v, n_modes=n_ref, n_quad=32)).natural_frequencies("free")
           for v in ("faithful", "consistent")}
    rows, f1 = [], {"faithful": [], "consistent": []}
    for n in (1, 2, 3, 4, 6, 8):
        row = [n]
        for v in ("faithful", "consistent"):
            f = CraneModel(dataclasses.replace(p, model=v, n_modes=n, n_quad=max(32, 2 * n))).natural_frequencies("free")
            f1[v].append(f[0])
            row += [f"{f[0]:.5g}", f"{abs(f[0] / ref[v][0] - 1):.1e}"]
            row += [f"{abs(f[1] / ref[v][1] - 1):.1e}" if n >= 2 else "–"]
        rows.append(row)
    falling = [v for v, fs in f1.items() if np.all(np.diff(fs) <= 0)]
    md += ["\n### Convergence in the number of modes\n",
           f"First two trolley-free frequencies with N modes, relative to N = {n_ref}. "
           "With the trolley free the cantilever modes are no longer exact eigenfunctions "
           "(the trolley's inertia couples them), so the frequencies depend on N. The consistent "
           "variant is symmetric: its undamped Galerkin frequencies are Rayleigh-Ritz upper bounds and can "
           "only fall as N grows. The first frequency falls monotonically here for: "
           + (", ".join(falling) if falling else "neither variant") + ".\n",
           _table(["N", "faithful f₁ [Hz]", "rel. diff. f₁", "rel. diff. f₂",
                   "consistent f₁ [Hz]", "rel. diff. f₁", "rel. diff. f₂"], rows)]

    # 4. convergence in the RK4 step
    md += ["\n### Convergence in the integration step\n", _step_convergence(faithful)]

    # 5. energy and momentum
    md += ["\n### Energy and momentum of the two variants\n", _passivity(faithful, consistent)]
    text = "\n".join(md)
    (outdir / "validation.md").write_text(text)
    return text


def _step_convergence(model) -> str:
    from ocp_crane import Plant, Sinusoid, forcing_vector

    dt, K = 0.1, 30
    forcing = forcing_vector(trolley=[Sinusoid(50.0, 8.0)])
    u = 100.0 * np.sin(np.arange(K) * 0.5)

    def final_state(method, substeps):
        pl = Plant(model, dt=dt, substeps=substeps, compiled=False, method=method)
        x = model.rest_state()
        for k in range(K):
            x = pl.step(x, u[k], k * dt, forcing)
        return x, pl

    auto = {m: Plant(model, dt=dt, compiled=False, method=m).substeps for m in ("etdrk4", "rk4")}
    n_ref = 32 * auto["rk4"]
    ref, _ = final_state("rk4", n_ref)
    rows = []
    for method in ("etdrk4", "rk4"):
        prev = None
        base = auto[method]
        for s in sorted({max(1, base // 2), base, 2 * base, 4 * base}):
            if method == "rk4" and dt / s * model.max_frequency > 2.5:
                continue  # beyond RK4's stability limit
            x, _ = final_state(method, s)
            err = float(np.max(np.abs(x - ref)))
            order = f"{math.log2(prev[1] / err) / math.log2(s / prev[0]):.2f}" if prev and err > 0 else "–"
            rows.append([method + (" (default)" if method == "etdrk4" else ""), s, f"{dt / s * 1e3:.3g}",
                         f"{dt / s * model.max_frequency:.3g}", f"{err:.2e}", order,
                         "automatic" if s == base else ""])
            prev = (s, err)
    return ("The plant integrates each controller period on a fixed substep h = dt / substeps, with "
            f"ETDRK4 by default (automatic choice: {auto['etdrk4']} substeps, h ≤ 25 ms) or classical RK4 "
            f"(automatic: {auto['rk4']} substeps, h ω_max ≤ 1). Below: the largest state error after {K} "
            "periods (input u_k = 100 sin(0.5 k) N and the 8 Hz, 50 N trolley disturbance, evaluated "
            f"continuously) against RK4 with {n_ref} substeps; the observed order should approach 4 "
            "as the step shrinks.\n\n"
            + _table(["integrator", "substeps", "h [ms]", "h ω_max", "max state error", "observed order", "note"],
                     rows))


def _passivity(faithful, consistent) -> str:
    from ocp_crane import Plant

    rows = []
    for model in (faithful, consistent):
        pl = Plant(model, dt=0.01, compiled=False)
        x = model.rest_state()
        x[model.nz] = 1.0  # trolley at 1 m/s, load at rest
        E0, P0 = float(model.energy(x)), float(model.momentum(x))
        E, P = [E0], [P0]
        for k in range(100):
            x = pl.step(x, 0.0, k * 0.01)
            E.append(float(model.energy(x)))
            P.append(float(model.momentum(x)))
        E, P = np.array(E), np.array(P)
        rows.append([model.params.model, f"{E0:.4g}", f"{np.max(np.diff(E)):+.3g}", f"{E[-1] - E0:+.4g}",
                     f"{P0:.4g}", f"{P[-1] - P0:+.3g}"])
    return ("From the trolley moving at 1 m/s with the load at rest, u = 0, drag on, 1 s at dt = 0.01 s. "
            "The energy is the same function for both (kinetic energy of trolley, load and entrained "
            "water plus strain energy). As printed (faithful) the water forces never reach the trolley: "
            "its momentum row is conserved exactly, and the drag on the load's absolute velocity does "
            "not reach the trolley, so the energy can *rise* between samples. The consistent variant "
            "is passive: its energy only falls, and the drag takes momentum out.\n\n"
            + _table(["variant", "E(0) [J]", "largest rise per 0.01 s [J]", "E(1 s) − E(0) [J]",
                      "P(0) [kg m/s]", "P(1 s) − P(0) [kg m/s]"], rows))


# -- API pages ------------------------------------------------------------------------
def public_modules(package: str) -> list[str]:
    """Importable public modules of ``package`` (names not starting with ``_``), sorted.

    Parameters
    ----------
    package : str
        A top-level package name, e.g. ``"ocp_crane"``.

    Returns
    -------
    list of str
        Dotted module names, the package itself first.
    """
    pkg = importlib.import_module(package)
    names = [package]
    for info in pkgutil.walk_packages(pkg.__path__, prefix=package + "."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return [names[0]] + sorted(names[1:])


def write_api_pages(srcdir) -> list[str]:
    """Write ``api/index.md`` and one page per public module; return the module names.

    Parameters
    ----------
    srcdir : str or Path
        The Sphinx source folder.
    """
    api = Path(srcdir) / "api"
    api.mkdir(exist_ok=True)
    mods = []
    for pkg in PUBLIC_PACKAGES:
        mods += public_modules(pkg)
    for m in mods:
        module = importlib.import_module(m)
        exported = getattr(module, "__all__", None)
        # eval-rst: autodoc emits reStructuredText, which a MyST page would read as Markdown
        if hasattr(module, "__path__"):
            # a package: its docstring and what it defines itself; the names it re-exports
            # from its modules are documented there (and listed here)
            own = [n for n in (exported or ()) if _home(module, n) == f"{m}.{n}"]
            members = f"   :members: {', '.join(own)}\n" if own else "   :no-members:\n"
            text = f"# `{m}`\n\n```{{eval-rst}}\n.. automodule:: {m}\n{members}```\n"
            reexported = [n for n in (exported or ()) if n not in own]
            if reexported:
                text += "\nRe-exported here, documented in their modules: " + ", ".join(
                    f"{{py:obj}}`~{_home(module, n)}`" for n in reexported) + "\n"
        else:
            # a summary table of the module's public names, then their full entries
            names = exported if exported is not None else sorted(
                n for n, o in vars(module).items() if not n.startswith("_")
                and getattr(o, "__module__", None) == m and (inspect.isclass(o) or inspect.isfunction(o)))
            summary = ""
            if names:  # directive content: placed after the module docstring, before the members
                summary = ("   .. autosummary::\n      :nosignatures:\n\n"
                           + "".join(f"      {n}\n" for n in names) + "\n")
            text = f"# `{m}`\n\n```{{eval-rst}}\n.. automodule:: {m}\n\n{summary}```\n"
        _write_if_changed(api / f"{m}.md", text)
    for stale in api.glob("*.md"):  # pages of modules that moved or went away
        if stale.stem not in mods and stale.name != "index.md":
            stale.unlink()
    toc = "\n".join(mods)
    _write_if_changed(api / "index.md", "# API reference\n\nGenerated from the docstrings of the "
                      "public modules (those not starting with `_`); each documents its `__all__`.\n\n"
                      f"```{{toctree}}\n:maxdepth: 1\n\n{toc}\n```\n")
    return mods


def _home(module, name) -> str:
    """Dotted name of the module that defines ``module.name`` (for data: whose ``__all__`` has it)."""
    obj = getattr(module, name, None)
    if inspect.isclass(obj) or inspect.isfunction(obj):
        return f"{obj.__module__}.{name}"
    if hasattr(module, "__path__"):
        for m in public_modules(module.__name__)[1:]:
            if name in getattr(importlib.import_module(m), "__all__", ()):
                return f"{m}.{name}"
    return f"{module.__name__}.{name}"


def _write_if_changed(path: Path, text: str) -> None:
    # Leaving unchanged files alone keeps Sphinx's incremental rebuilds incremental.
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


# -- everything -----------------------------------------------------------------------
def generate(srcdir, profile: str = "fast", config_path=None) -> dict:
    """Write every generated page into the Sphinx source folder ``srcdir``.

    Parameters
    ----------
    srcdir : str or Path
    profile : {"fast", "full"}
    config_path : str or Path, optional
        The study configuration (default ``docs/study.toml``).

    Returns
    -------
    dict
        ``{"modules": [...], "config_hash": str, "seconds": float}``.
    """
    start = time.perf_counter()
    srcdir = Path(srcdir)
    gen = srcdir / GENERATED
    gen.mkdir(exist_ok=True)
    mods = write_api_pages(srcdir)
    from studies.cli import main as crane_main

    buf = io.StringIO()
    with redirect_stdout(buf):
        crane_main(["model"])
    (gen / "crane_model.txt").write_text(buf.getvalue())
    fragments = gen / "fragments"  # included into hand-written pages, not pages themselves
    render_validation(fragments)
    render_controllers(fragments)
    render_definitions(fragments)
    cfg = load_study_config(config_path, profile)
    study, _ = run_comparison(cfg)
    render_comparison(cfg, gen, study)
    pages = ["comparison"]
    if cfg.audit_scenario:
        render_audit(cfg, gen, study)
        pages.append("audit")
    if cfg.campaign:
        render_campaign(cfg.campaign_path, gen)
        pages.append("campaign")
    toc = "\n".join(f"/{GENERATED}/{p}" for p in pages)
    _write_if_changed(fragments / "results_toc.md", f"```{{toctree}}\n:maxdepth: 2\n\n{toc}\n```\n")
    return {"modules": mods, "config_hash": cfg.config_hash, "seconds": time.perf_counter() - start,
            "pages": pages}


def _on_builder_inited(app):
    profile = app.config.crane_docs_profile
    if profile not in PROFILES:
        raise ValueError(f"crane_docs_profile = {profile!r} is not allowed: must be one of {PROFILES}")
    info = generate(app.srcdir, profile, app.config.crane_docs_config or None)
    from sphinx.util import logging

    logging.getLogger(__name__).info(
        f"crane_docs: generated pages ({profile} profile, config {info['config_hash']}) "
        f"in {info['seconds']:.1f} s")


#: numpydoc section titles; numpydoc leaves them as rST sections in *module* docstrings.
_NUMPYDOC_SECTIONS = ("Parameters", "Returns", "Yields", "Raises", "Warns", "See Also", "Notes",
                      "References", "Examples", "Attributes", "Methods")


def _module_sections_as_rubrics(app, what, name, obj, options, lines):
    """Turn ``Examples`` / ``--------`` in a module docstring into ``.. rubric:: Examples``.

    numpydoc reformats the sections of functions and classes but not of modules; left as rST
    sections, two modules' ``Examples`` would become the same label on two API pages.
    """
    if what != "module":
        return
    i = 0
    while i + 1 < len(lines):
        title, rule = lines[i].strip(), lines[i + 1].strip()
        if title in _NUMPYDOC_SECTIONS and rule and set(rule) == {"-"} and len(rule) >= len(title):
            lines[i:i + 2] = [f".. rubric:: {title}", ""]
        i += 1


def _resolve_reexport(app, env, node, contnode):
    """Resolve ``ocp_crane.CraneParams`` to ``ocp_crane.params.CraneParams`` (a package re-export).

    The API pages document every object in its own module; a reference through the package
    that re-exports it is retried with the object's home (``__module__``) or, for data, the
    module whose ``__all__`` defines it.
    """
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "")
    package, _, name = target.partition(".")
    if package not in PUBLIC_PACKAGES or not name or "." in name:
        return None
    try:
        obj = getattr(importlib.import_module(package), name)
    except (ImportError, AttributeError):
        return None
    home = getattr(obj, "__module__", None) if (inspect.isclass(obj) or inspect.isfunction(obj)) else None
    if home is None:
        for m in public_modules(package)[1:]:
            if name in getattr(importlib.import_module(m), "__all__", ()):
                home = m
                break
    if not home or home == package:
        return None
    domain = env.get_domain("py")
    return domain.resolve_xref(env, node.get("refdoc"), app.builder, node.get("reftype"),
                               f"{home}.{name}", node, contnode)


def setup(app):
    """Register the extension with Sphinx.

    Parameters
    ----------
    app : sphinx.application.Sphinx

    Returns
    -------
    dict
        Extension metadata.
    """
    app.add_config_value("crane_docs_profile", os.environ.get("CRANE_DOCS_PROFILE", "fast"), "env")
    app.add_config_value("crane_docs_config", os.environ.get("CRANE_DOCS_CONFIG", ""), "env")
    app.connect("builder-inited", _on_builder_inited)
    app.connect("autodoc-process-docstring", _module_sections_as_rubrics)
    app.connect("missing-reference", _resolve_reexport)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}

"""Sphinx extension: write the computed pages into the source tree before Sphinx reads it.

``_generated/crane_model.txt`` is the output of ``crane model``; ``_generated/fragments/``
holds what the hand-written pages include (:mod:`studies.report.pages`); the Results pages
render the profile's two study files (:data:`PROFILES`; ordinary study files, which
``crane study FILE`` also runs), run by :func:`studies.analysis.judgement.run_campaign`.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import sys
import time
from contextlib import redirect_stdout
from pathlib import Path

from crane_api import write_if_changed

DOCS_DIR = Path(__file__).resolve().parent.parent
#: Per profile: the comparison study (nominal plant) and the uncertainty campaign, under docs/.
PROFILES = {"fast": ("study_fast.toml", "campaign_fast.toml"),
            "full": ("study_full.toml", "../examples/paper_uncertainty.toml")}
AUDIT_SCENARIO = "none-v1"  # the paper names no scenario for its table
AUDIT_DRAWS = 10  # paired uncertain plants of the docs' audit campaign
#: Per profile: the frontier grid (:mod:`studies.analysis.frontier`) and whether NMPC runs against it.
FRONTIER = {"fast": ("FAST_GRID", False), "full": ("FULL_GRID", True)}
#: Per profile: the tuning file of the "Fair comparison" page (a release tunes examples/tune_paper.toml).
TUNING = {"fast": "tune_fast.toml", "full": "../examples/tune_paper.toml"}
#: Per profile: the training file of the "Learned controllers" page (the same draws as :data:`TUNING`'s).
TRAINING = {"fast": "train_fast.toml", "full": "../examples/train_paper.toml"}
#: The fast profile's frontiers, stored (``benchmarks/bench_frontier.py --write``): seeded into the cache.
FAST_FRONTIERS = DOCS_DIR / "frontiers_fast.json"


@contextlib.contextmanager
def stage(page: str, what: str):
    """A progress line on stderr around one generated page; a failure becomes one line naming it.

    Raises
    ------
    sphinx.errors.ExtensionError
        ``crane docs: <page>: <error type>: <first line of the message>``.
    """
    from sphinx.errors import ExtensionError

    print(f"crane docs: {page}: {what} ...", file=sys.stderr, flush=True)
    start = time.perf_counter()
    try:
        yield
    except Exception as exc:  # any failure of the page's computation: one line, the build stops
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise ExtensionError(f"crane docs: {page}: {type(exc).__name__}: {detail}") from None
    print(f"crane docs: {page}: done in {time.perf_counter() - start:.1f} s", file=sys.stderr, flush=True)


def study_done(page: str):
    """A tuning's progress callback that prints one line per finished study, not per trial
    (``crane docs: results/fair: pid seed 0 trial 6/6: objective ...``): minutes of a tuning are never
    silent, and its 100-odd trials do not flood the build's output."""
    import re

    def say(msg: str) -> None:
        if not re.search(r"\btrial \d+/\d+:", msg) or re.search(r"\btrial (\d+)/\1:", msg):
            print(f"crane docs: {page}: {msg}", file=sys.stderr, flush=True)

    return say


def generate(srcdir, profile: str = "fast", comparison=None) -> list[str]:
    """Write every generated page into ``srcdir``; return the Results pages written.

    Each page is one :func:`stage` (a progress line before and after it on stderr)."""
    from studies.analysis import run_audit
    from studies.analysis import margins_table
    from studies.analysis import to_markdown
    from studies.analysis import sign_convention_check
    from studies.cli import main as crane_main
    from studies.cli.common import preview_labels
    from studies.analysis import run_campaign
    from studies.experiment import load_study_file
    from studies.report import pages
    from studies.tuning import fair_comparison_page
    from studies.report import save_figures
    from studies.report import plot_scenarios
    from studies.run import ResultStore, code_version

    gen = Path(srcdir) / "_generated"
    (gen / "fragments").mkdir(parents=True, exist_ok=True)
    with stage("model, validation, gains, margins", "the fragments of the guide"):
        with redirect_stdout(io.StringIO()) as out:
            crane_main(["model"])
        fragments = {"validation": pages.validation_page(), "gains": pages.gains_page(),
                     "sign_convention": pages.sign_convention_page(sign_convention_check()),
                     "scenarios": to_markdown(pages.scenario_table()), "metrics": to_markdown(pages.metric_table()),
                     "margins": pages.margins_page(margins_table())}
        for name, text in fragments.items():
            (gen / "fragments" / f"{name}.md").write_text(text)
        (gen / "crane_model.txt").write_text(out.getvalue())

    comparison_file, campaign_file = (Path(comparison) if comparison else DOCS_DIR / PROFILES[profile][0],
                                      DOCS_DIR / PROFILES[profile][1])
    study = load_study_file(comparison_file)
    c = study.campaign
    with stage("results/comparison", f"{c.n_runs} runs of {comparison_file.name}"):
        result = run_campaign(c, keep_series=True)
        labels = preview_labels(c.controllers, c.information)  # nmpc (preview) in the tables and captions
        figs = plot_scenarios(result, gen / "figures", descriptions={s: c.scenario(s).description for s in c.scenarios})
        (gen / "comparison.md").write_text(pages.comparison_page(
            result, figures={p.stem: f"figures/{p.name}" for p in figs}, source=comparison_file.name,
            title=f"Controller comparison ({profile} profile)", labels=labels))

    # the one audit computation, as `crane audit --draws AUDIT_DRAWS` runs it (a paired campaign of its own)
    with stage("results/audit", f"the paper's claims on {AUDIT_SCENARIO}, {AUDIT_DRAWS} paired plants"):
        (gen / "audit.md").write_text(pages.audit_page(run_audit(AUDIT_SCENARIO, draws=AUDIT_DRAWS)))

    # the campaign's chunks are reused by a rebuild of the same campaign on the same committed code
    study = load_study_file(campaign_file)
    c, code = study.campaign, code_version()
    with stage("results/campaign", f"{c.n_runs} runs of {campaign_file.name} (resumed where stored)"):
        folder = gen / "campaign" / f"{c.config_hash[:16]}-{''.join(ch for ch in code if ch.isalnum())[:12]}"
        for old in (gen / "campaign").glob(f"{c.config_hash[:16]}-*"):
            if old != folder or "dirty" in code or "unknown" in code:  # older or uncommitted code: never shown
                shutil.rmtree(old, ignore_errors=True)
        store = ResultStore(folder, config=c.resolved_config(), plan=c.chunks(), seeds=c.seeds,
                            name=c.name)
        result = run_campaign(c, store=store, statistics=study.statistics)
        figs = save_figures(result, folder / "figures")
        figs = sorted(figs, key=lambda p: (not p.name.startswith("paired_"), p.name))
        (gen / "campaign.md").write_text(pages.campaign_page(
            result, figures=[p.relative_to(gen).as_posix() for p in figs], source=campaign_file.name))

    # the fair comparison: a small tuning of every cheap controller, resumed on the same committed code
    tag = "".join(ch for ch in code if ch.isalnum())[:12]
    tuned = gen / "tuning" / tag
    with stage("results/fair", f"the tuning of {TUNING[profile]} (resumed where stored)"):
        for old in (gen / "tuning").glob("*"):
            if old != tuned or "dirty" in code or "unknown" in code:
                shutil.rmtree(old, ignore_errors=True)
        (gen / "fair.md").write_text(fair_comparison_page(DOCS_DIR / TUNING[profile], tuned,
                                                          figures_url=f"tuning/{tag}/figures",
                                                          progress=study_done("results/fair")))

    frontier_runs = frontier_stage(gen, profile)
    learned_stage(gen, profile, tag, code, frontier_runs)

    pages_written = ["comparison", "audit", "campaign", "fair", "frontier", "learned"]
    toc = "\n".join(f"/_generated/{p}" for p in pages_written)
    write_if_changed(gen / "fragments" / "results_toc.md", f"```{{toctree}}\n:maxdepth: 2\n\n{toc}\n```\n")
    return pages_written


def frontier_stage(gen: Path, profile: str):
    """The "results/frontier" page: each reference case's hindsight frontier (cached on disk) and the
    controllers against it, written under ``gen``; returns the controllers' runs there (with the
    frontier columns).

    The fast profile seeds the cache from :data:`FAST_FRONTIERS` (validated by replay when read), so
    a cold machine does not solve, and gives the causal reference of the stored calm plans only
    (:data:`~studies.analysis.frontier_distances.CAUSAL_PLANS`, by replay), the others' (floor solves)
    in the full profile.
    The faithful twins of the headline scenarios among the cases run too (their distance only where a
    frontier is cached), for the page's headline table of both plant variants.
    """
    from studies.analysis.headline import headline_pairs
    from studies.experiment import get_scenario
    from studies.analysis import frontier as FR
    from studies.analysis import frontier_distances as FD
    from studies.report import frontier_figure, frontier_page

    grid_name, with_nmpc = FRONTIER[profile]
    cases = FD.frontier_cases()
    with stage("results/frontier", f"the hindsight frontiers of {', '.join(cases)} ({grid_name})"):
        if profile == "fast":  # a cold machine (CI) reads the stored frontiers, validated by replay, not a solve
            FD.seed_stored(FAST_FRONTIERS)  # and the stored calm plans: sea-v1's causal reference by replay
        controllers = list(FD.SHIPPED_FAST) + (["nmpc"] if with_nmpc else [])
        twins = [get_scenario(b) for a, b in headline_pairs(cases) if b not in cases]
        fr_result, frontiers, verdicts = FD.frontier_comparison(list(cases.values()), controllers,
                                                                grid=getattr(FR, grid_name), companions=twins)
        flags = dict(zip(verdicts.scenario, verdicts.discriminating))
        (gen / "figures").mkdir(parents=True, exist_ok=True)
        paths = {}
        for name, f in frontiers.items():
            fig = frontier_figure(f, fr_result.runs[fr_result.runs.scenario == name], discriminating=flags.get(name))
            fig.savefig(gen / "figures" / f"frontier_{name}.png", dpi=110)
            paths[name] = f"figures/frontier_{name}.png"
        # the value of knowing the disturbance, at the floor (two floor solves per disturbed case: a release only)
        causal = None
        if profile == "fast":  # the stored calm plans, replayed with the disturbance (no solve)
            causal = {n: FD.causal_reference(cases[n], cases[n].run_seeds(1)[0], hindsight=frontiers[n], solve=False)
                      for n in FD.CAUSAL_PLANS}
            causal = {n: c for n, c in causal.items() if c is not None}
        if profile == "full":
            floors_only = FR.FrontierGrid(activity_weights=(0.0,), sway_fractions=(), starts=1)
            causal = {n: FD.causal_reference(sc, sc.run_seeds(1)[0], grid=floors_only) for n, sc in cases.items()
                      if sc.disturbance.name != "none"}
        (gen / "frontier.md").write_text(frontier_page(fr_result, frontiers, verdicts, figures=paths, profile=profile,
                                                       descriptions={n: sc.description for n, sc in cases.items()},
                                                       causal=causal))
    return fr_result.runs


def learned_stage(gen: Path, profile: str, tag: str, code: str, frontier_runs) -> None:
    """The "results/learned" page: the profile's training (resumed from its checkpoints on the same
    committed code, so a rebuild trains nothing) judged beside the shipped controllers, on the held-out
    draws and against the frontier (``frontier_runs``: :func:`frontier_stage`'s, whose cache it reads)."""
    from studies.analysis import frontier as FR
    from studies.analysis.frontier_distances import SHIPPED_FAST
    from studies.interop.trainpage import learned_controllers_page
    from studies.tuning.file import load_tuning_file

    trained = gen / "training" / tag
    with stage("results/learned", f"the training of {TRAINING[profile]} (resumed where stored)"):
        for old in (gen / "training").glob("*"):
            if old != trained or "dirty" in code or "unknown" in code:
                shutil.rmtree(old, ignore_errors=True)
        tuning = load_tuning_file(DOCS_DIR / TUNING[profile]).tuning
        campaign = tuning.training_campaign()
        per_trial = sum(campaign.scenario(n).n_periods * campaign.scenario(n).dt for n in campaign.scenario_names)
        (gen / "learned.md").write_text(learned_controllers_page(
            DOCS_DIR / TRAINING[profile], trained, controllers=SHIPPED_FAST,
            tuning_budget=(tuning.name, tuning.trials * per_trial * campaign.draws),
            frontier_grid=getattr(FR, FRONTIER[profile][0]), frontier_runs=frontier_runs,
            figures_url=f"training/{tag}/figures"))


#: Sphinx's own phases (it runs with ``-q`` under ``crane docs``): pages to read, read so far, start.
_PHASE = {"pages": 0, "read": 0, "start": 0.0}


def _say(line: str) -> None:
    print(f"crane docs: {line}", file=sys.stderr, flush=True)


def _on_read_started(app, env, docnames):
    _PHASE.update(pages=len(docnames), read=0, start=time.perf_counter())
    if docnames:
        _say(f"reading {len(docnames)} page(s) ...")


def _on_page_read(app, doctree):
    """One line per page read: the API pages and the worked examples take seconds each."""
    _PHASE["read"] += 1
    _say(f"read {app.env.docname} ({_PHASE['read']}/{_PHASE['pages']})")


def _on_write_started(app, builder):
    _PHASE["start"] = time.perf_counter()
    _say(f"writing the {builder.name} pages ...")


def _on_build_finished(app, exception):
    if exception is None:
        _say(f"pages written in {time.perf_counter() - _PHASE['start']:.1f} s")


def _on_builder_inited(app):
    if app.config.crane_docs_generated:  # `crane docs` has just written them
        return
    profile = app.config.crane_docs_profile
    if profile not in PROFILES:
        raise ValueError(f"crane_docs_profile = {profile!r} is not allowed: must be one of {tuple(PROFILES)}")
    generate(app.srcdir, profile, app.config.crane_docs_config or None)


def setup(app):
    """Register the extension: ``crane_docs_profile`` (fast/full), ``crane_docs_config`` (a study file)."""
    app.add_config_value("crane_docs_profile", os.environ.get("CRANE_DOCS_PROFILE", "fast"), "env")
    app.add_config_value("crane_docs_config", os.environ.get("CRANE_DOCS_CONFIG", ""), "env")
    app.add_config_value("crane_docs_generated", 0, "env")  # 1: the pages are already written
    app.connect("builder-inited", _on_builder_inited)
    # progress through Sphinx's own reading and writing, which `crane docs` runs quietly
    app.connect("env-before-read-docs", _on_read_started)
    app.connect("doctree-read", _on_page_read)
    app.connect("write-started", _on_write_started)
    app.connect("build-finished", _on_build_finished)
    return {"version": "2", "parallel_read_safe": True, "parallel_write_safe": True}

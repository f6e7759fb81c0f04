"""``crane study CONFIG.toml``: run a campaign from a study file, resumably.

The file is validated whole first (:func:`studies.experiment.studyfile.load_study_file`): a bad file is
one line on stderr and exit status 2, and nothing runs. Then the chunks that the output
folder does not hold yet run on the chosen executor, each stored as it completes; an
interrupted campaign (Ctrl-C, a kill, a crash) is resumed by running the same command
again. At the end the folder gets::

    runs.csv          one row per run (metrics, drawn parameters, seed, status)
    statistics.csv    every controller against the baseline: paired differences, ratio CIs,
                      Wilcoxon p-values
    claims.csv        the claims as hypotheses: holds / fails / inconclusive (Holm-adjusted)
    effects.csv       every pair kept (never-settled too): median paired ratio with its CI beside
                      the ratio of means, holds / fails / equivalent / inconclusive with the margin
    claims_across.csv one verdict per claim across scenarios, with the rule
    provenance.json   configuration hash, seeds, package and code versions
    figures/*.png     distributions per controller, paired ratios with CIs

Every table starts with ``# campaign``/``# config_hash`` lines naming the campaign.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

__all__ = ["add_commands", "run_study_file"]


def add_commands(subparsers) -> None:
    """Add ``study`` to the ``crane`` subcommands."""
    from ..experiment.studyfile import EXECUTOR_KINDS

    p = subparsers.add_parser(
        "study", help="run a paired uncertainty campaign described in a TOML study file",
        description="Run (or resume) the campaign of a TOML study file and write its tables, "
                    "statistics and figures. See studies/studyfile.py or examples/*.toml.")
    p.add_argument("config", metavar="CONFIG.toml", help="the study file")
    p.add_argument("--executor", choices=EXECUTOR_KINDS, default=None,
                   help="override [executor] kind (dask without --address starts a LocalCluster)")
    p.add_argument("--address", default=None, help="Dask scheduler address (implies --executor dask)")
    p.add_argument("--workers", type=int, default=None, help="processes / Dask workers (default: the cores)")
    p.add_argument("--output", default=None, help="override [study] output folder")
    p.add_argument("--check", action="store_true", help="validate the file, print the plan, run nothing")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd_study)


def _err(msg: str) -> int:
    print(f"crane study: error: {msg}", file=sys.stderr)
    return 2


def _cmd_study(args) -> int:
    from ..experiment.studyfile import StudyFileError, load_study_file

    try:
        study = load_study_file(args.config)
    except StudyFileError as exc:
        return _err(str(exc))
    if args.workers is not None and args.workers < 1:
        return _err(f"--workers = {args.workers} is not allowed: must be an integer >= 1")
    ex = study.executor
    if args.executor or args.address or args.workers:
        kind = "dask" if args.address else (args.executor or ex.kind)
        ex = replace(ex, kind=kind, address=args.address or (ex.address if kind == "dask" else None),
                     workers=args.workers or ex.workers)
    study = replace(study, executor=ex, output=Path(args.output) if args.output else study.output)
    c = study.campaign
    print(f"study {c.name!r}: {c.n_runs} runs = {len(c.scenarios)} scenario(s) x "
          f"{len(c.controllers)} controller(s) x {c.draws} draws, {len(c.chunks())} chunks; "
          f"config {c.config_hash[:12]}; output {study.output}")
    if args.check:
        return 0
    return run_study_file(study, figures=not args.no_figures, quiet=args.quiet)


def run_study_file(study, *, figures: bool = True, quiet: bool = False) -> int:
    """Run or resume ``study`` and write its outputs; returns the exit status.

    Parameters
    ----------
    study : studies.experiment.studyfile.Study
    figures : bool
        Write the figures.
    quiet : bool
        No progress lines.

    Returns
    -------
    int
        0 on success, 2 for a folder that holds another campaign, 130 when interrupted,
        1 when a worker process died (the stored chunks are kept: run again to resume).
    """
    from concurrent.futures.process import BrokenProcessPool

    from ..analysis.results import run_campaign
    from ..run.executors import make_executor
    from ..run.store import ResultStore, StoreError

    c = study.campaign
    try:
        store = ResultStore(study.output, config=c.resolved_config(), n_chunks=len(c.chunks()), seeds=c.seeds,
                            name=c.name)
    except StoreError as exc:
        return _err(str(exc))
    done = len(store.completed())
    if done:
        print(f"resuming: {done} of {len(c.chunks())} chunks already stored")
        if store.other_code_versions:
            print(f"note: earlier sessions ran code version(s) {', '.join(store.other_code_versions)}; this is "
                  f"{store.provenance['code_version']} (each chunk records the version that wrote it)")

    def progress(k, n):
        if not quiet and k > done:
            print(f"  chunk {k}/{n} stored", file=sys.stderr, flush=True)

    ex = study.executor
    try:
        with make_executor(ex.kind, workers=ex.workers, address=ex.address) as executor:
            result = run_campaign(c, executor=executor, store=store, statistics=study.statistics, progress=progress)
    except KeyboardInterrupt:
        print(f"\ninterrupted: {len(store.completed())} of {len(c.chunks())} chunks stored in "
              f"{study.output}; run the same command again to resume", file=sys.stderr)
        return 130
    except BrokenProcessPool as exc:  # a worker process died (killed, out of memory, crash)
        print(f"crane study: error: a worker process died ({exc}); {len(store.completed())} of "
              f"{len(c.chunks())} chunks are stored in {study.output}: run the same command again "
              "to resume", file=sys.stderr)
        return 1
    summary = result.summary
    rate = summary["runs_run"] / summary["wall_time"] if summary["wall_time"] > 0 else float("nan")
    print(f"ran {summary['runs_run']} runs in {summary['wall_time']:.1f} s ({rate:.1f} runs/s) on "
          f"{ex.kind}; {summary['failed_runs']} failed (recorded with their reason)")
    result.write(study.output)
    if result.claims is not None:
        from ..analysis.audit import format_reduction

        for r in result.claims.itertuples():
            print(f"  claim {r.name!r} on {r.scenario}: {r.verdict} (reduction {format_reduction(r.reduction)}, "
                  f"{100 * r.confidence:.0f} % CI [{format_reduction(r.reduction_low)}, "
                  f"{format_reduction(r.reduction_high)}])")
        if result.claims_across is not None and len(result.claims_across):
            for r in result.claims_across.itertuples():
                print(f"  claim {r.name!r} across {r.scenarios} scenarios: {r.verdict}")
            print(f"  (rule: {result.claims_across.rule.iloc[0]})")
    if result.comparisons is not None:
        _print_comparisons(result.comparisons)
    if figures:
        from ..report.campaign_figures import save_figures

        save_figures(result.runs, result.comparisons, study.output / "figures", metrics=list(c.metrics))
    print(f"wrote {study.output}/runs.csv" + (", statistics.csv" if result.comparisons is not None else "")
          + (", figures/" if figures else ""))
    return 0


def _print_comparisons(df) -> None:
    for r in df.itertuples():
        print(f"  {r.scenario:<12} {r.metric:<18} {r.controller:>9} / {r.baseline:<9} ratio {r.ratio:.4g} "
              f"[{r.ratio_low:.4g}, {r.ratio_high:.4g}]  Wilcoxon p = {r.wilcoxon_p:.3g}  (n = {r.n})")

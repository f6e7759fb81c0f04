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
    provenance.json   configuration hash, seeds, package and code versions, the configuration
    figures/*.png     distributions per controller, paired ratios with CIs
    study.nc, .mat    with --export netcdf|mat: the runs table for xarray or MATLAB

Every table is a plain CSV; its units and provenance (campaign, config hash) are in
``<table>.units.json`` beside it.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from dataclasses import replace
from pathlib import Path

__all__ = ["add_commands", "run_study_file"]


def add_commands(subparsers) -> None:
    """Add ``study`` to the ``crane`` subcommands."""
    from .trust import add_executor_options

    p = subparsers.add_parser(
        "study", help="run a paired uncertainty campaign described in a TOML study file",
        description="Run (or resume) the campaign of a TOML study file and write its tables, "
                    "statistics and figures. See studies/experiment/studyfile.py or examples/*.toml.")
    p.add_argument("config", metavar="CONFIG.toml",
                   help="the study file; a shipped example not in this folder (examples/paper_claims.toml, "
                        "or paper_claims) is taken from the installed package")
    add_executor_options(p, file_kind="study file")
    p.add_argument("--workers", type=int, default=None, help="processes / Dask workers (default: the cores)")
    p.add_argument("--output", default=None,
                   help="output folder (default: the file's [study] output, else results/study/<name>)")
    p.add_argument("--check", action="store_true", help="validate the file, print the plan, run nothing")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--export", choices=("netcdf", "mat"), action="append", default=None,
                   help="also write the runs table as study.nc (NetCDF, for xarray) or study.mat (MATLAB) in the "
                        "output folder, with units and provenance; may be given twice")
    p.add_argument("--gains-path", action="append", default=[], metavar="PATH",
                   help="a gains file, or a folder of them, outside the study file's folder that its gains_file "
                        "entries may name (a file you receive reads only inside its own folder); may be repeated")
    p.add_argument("--allow-import", action="store_true",
                   help="accept 'module:Class' controller names in the file: they import and run the code "
                        "they name, so use this only for a file you trust")
    p.set_defaults(func=_cmd_study)


def _available_memory() -> int | None:
    """Memory available to new processes [bytes] (``MemAvailable``), or None if unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _err(msg: str) -> int:
    print(f"crane study: error: {msg}", file=sys.stderr)
    return 2


def _cmd_study(args) -> int:
    from ..experiment.settings import default_output
    from ..experiment.studyfile import StudyFileError, load_study_file
    from .common import input_file, preview_labels, preview_note, require_extra

    if "netcdf" in (args.export or ()):  # before the file and any run; .mat needs SciPy only
        require_extra("xarray", "interop", "crane study --export netcdf")
    path, shipped = input_file(args.config, "study")
    try:
        study = load_study_file(path, allow_import=args.allow_import, gains_paths=args.gains_path)
    except StudyFileError as exc:
        return _err(str(exc))
    if shipped:  # a packaged file's folder is not the user's: the one output root
        study = replace(study, output=default_output("study", study.campaign.name))
    from ..experiment.settings import MAX_WORKERS

    if args.workers is not None and not 1 <= args.workers <= MAX_WORKERS:
        return _err(f"--workers = {args.workers} is not allowed: must be an integer in [1, {MAX_WORKERS}]")
    from .trust import resolve_executor

    ex, args.security = resolve_executor(args, study.executor, study.source, check=args.check)
    study = replace(study, executor=ex, output=Path(args.output) if args.output else study.output)
    c = study.campaign
    from ..experiment import memory_estimate
    from ..run.executors import default_workers

    n_workers = 1 if ex.kind == "serial" else (ex.workers or default_workers())
    need, have = memory_estimate(c, n_workers), _available_memory()
    if have is not None and need > have and not ex.address:  # a remote cluster has its own memory
        return _err(f"{study.source}: this study needs about {need / 2**30:.1f} GiB ({n_workers} worker(s) x "
                    f"chunk_size {c.chunk_size} runs of up to {max(c.scenario(s).n_periods for s in c.scenario_names)} "
                    f"periods) but {have / 2**30:.1f} GiB are available: lower chunk_size, workers or duration")
    print(f"study {c.name!r}: {c.n_runs} runs = {len(c.scenarios)} scenario(s) x "
          f"{len(c.controllers)} controller(s) x {c.draws} draws, {len(c.chunks())} chunks; "
          f"config {c.config_hash[:12]}; output {study.output}")
    note = preview_note(preview_labels(c.controllers, c.information))
    if note:
        print(note)
    if args.check:
        return 0
    with _sigterm_as_interrupt():
        return run_study_file(study, figures=not args.no_figures, quiet=args.quiet, security=args.security,
                              worker_timeout=args.worker_timeout,
                              export=args.export or ())


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """``SIGTERM`` handled like Ctrl-C: the workers are stopped and the stored chunks kept."""
    def handler(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def run_study_file(study, *, figures: bool = True, quiet: bool = False, security: dict | None = None,
                   export=(), worker_timeout: float | None = None) -> int:
    """Run or resume ``study`` and write its outputs; returns the exit status.

    Parameters
    ----------
    study : studies.experiment.studyfile.Study
    figures : bool
        Write the figures.
    quiet : bool
        No progress lines.
    security : dict, optional
        Dask TLS files (``tls_ca_file``, ``tls_cert``, ``tls_key``) for
        :class:`distributed.Security`; ``study.executor.address`` is connected to as given
        (the caller decides whether to trust it).
    export : sequence of {"netcdf", "mat"}
        Also write the result in these formats (:func:`studies.interop.export_result`).
    worker_timeout : float, optional
        Dask: seconds with no usable worker before the study stops (default
        :data:`studies.run.executors.DEFAULT_WORKER_TIMEOUT`).

    Returns
    -------
    int
        0 on success, 2 for a folder that holds another campaign, a scheduler that cannot be
        reached or a worker with other code, 130 when interrupted, 1 when a worker process
        died or no Dask worker was left (the stored chunks are kept: run again to resume).
    """
    from ..run.store import ResultStore, StoreError

    c = study.campaign
    try:
        store = ResultStore(study.output, config=c.resolved_config(), plan=c.chunks(), seeds=c.seeds,
                            name=c.name)
    except StoreError as exc:
        return _err(str(exc))
    except OSError as exc:
        return _err(_os_error(exc, study.output))
    try:
        return _run_in_store(study, store, figures=figures, quiet=quiet, security=security, export=export,
                             worker_timeout=worker_timeout)
    except OSError as exc:  # full disk, folder removed or made read-only under us
        return _err(_os_error(exc, study.output) + f"; {len(store.completed())} of {len(c.chunks())} chunks "
                    "are stored: fix it and run the same command again to resume")
    finally:
        store.close()


def _os_error(exc: OSError, where) -> str:
    """One line for an I/O error: the file, the reason."""
    return f"{exc.filename or where}: {exc.strerror or exc}"


def _run_in_store(study, store, *, figures, quiet, security, export=(), worker_timeout=None) -> int:
    from concurrent.futures.process import BrokenProcessPool

    from ..analysis.judgement import judge
    from ..run.pipeline import execute_campaign
    from ..run.executors import ExecutorError, WorkersLost
    from .common import preview_labels, relabel
    from .trust import open_executor

    c = study.campaign
    for chunk, why, dest in store.quarantined:
        print(f"quarantined chunk {chunk} ({why}): moved to {dest}; it runs again", file=sys.stderr)
    if store.migrated:
        print(f"migrated {len(store.migrated)} chunk(s) of {study.output} from JSON to Parquet (verified, "
              "rewritten, the JSON removed)", file=sys.stderr)
    done = len(store.completed())
    if done:
        print(f"resuming: {done} of {len(c.chunks())} chunks already stored")
        if store.other_code_versions:
            print(f"note: earlier sessions ran code version(s) {', '.join(store.other_code_versions)}; this is "
                  f"{store.provenance['code_version']} (each chunk records the version that wrote it)")

    def say(line):
        if not quiet:
            print(line, file=sys.stderr, flush=True)

    def progress(k, n):
        if k > done:
            say(f"  chunk {k}/{n} stored")

    if done < len(c.chunks()):
        say(f"setting up: {study.executor.kind} executor; each worker builds its plant and controllers before "
            f"its first chunk (compiled code comes from the cache when it holds it)")

    running = False
    try:
        with open_executor(study.executor, security, worker_timeout=worker_timeout) as executor:
            running = True
            done_runs = execute_campaign(c, executor=executor, store=store, progress=progress)
    except ExecutorError as exc:
        if not running:  # cannot connect, TLS refused, a worker with other code: nothing ran
            return _err(str(exc))
        # every worker died or left (WorkersLost), a chunk kept killing its workers, the scheduler was lost:
        # what is stored stays, a rerun resumes
        fix = "start workers and run" if isinstance(exc, WorkersLost) else "run"
        print(f"crane study: error: {exc}; {len(store.completed())} of {len(c.chunks())} chunks are stored in "
              f"{study.output}: {fix} the same command again to resume", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\ninterrupted: {len(store.completed())} of {len(c.chunks())} chunks stored in "
              f"{study.output}; run the same command again to resume", file=sys.stderr)
        return 130
    except BrokenProcessPool as exc:  # a worker process died (killed, out of memory, crash)
        print(f"crane study: error: a worker process died ({exc}); {len(store.completed())} of "
              f"{len(c.chunks())} chunks are stored in {study.output}: run the same command again "
              "to resume", file=sys.stderr)
        return 1
    if len(done_runs.labels) > 1:
        st = study.statistics
        say(f"statistics: {len(done_runs.labels) - 1} controller(s) against the baseline on "
            f"{len(done_runs.metrics)} metric(s) x {len(c.scenarios)} scenario(s), "
            f"{st.resamples if st is not None else 'default'} bootstrap resamples each")
    result = judge(done_runs, study.statistics)
    summary = result.summary
    rate = summary["runs_run"] / summary["wall_time"] if summary["wall_time"] > 0 else float("nan")
    print(f"ran {summary['runs_run']} runs in {summary['wall_time']:.1f} s ({rate:.1f} runs/s) on "
          f"{study.executor.kind}; {summary['failed_runs']} failed (recorded with their reason)")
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
    labels = preview_labels(c.controllers, c.information)  # nmpc (preview) where it is shown
    if result.comparisons is not None:
        from ..analysis.tables import comparison_lines

        for line in comparison_lines(relabel(result.comparisons, labels), relabel(result.effects, labels)):
            print(line)
    drawn = []
    if figures:
        from ..report.campaign_figures import save_figures

        say(f"figures: drawing into {study.output / 'figures'}")
        drawn = save_figures(result, study.output / "figures", labels=labels)
    # every file: the tables (each with its .units.json), the provenance, the figures
    files = [*result.table_files(), "provenance.json", *([f"figures/ ({len(drawn)} PNG)"] if figures else [])]
    print(f"wrote {study.output}/: {', '.join(files)}; each CSV with its .units.json")
    for fmt in export:
        from ..interop.export import export_result

        print(f"wrote {export_result(result, study.output / 'study', fmt)}")
    return 0

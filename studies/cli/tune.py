"""``crane tune CONFIG.toml``: tune every controller by one rule, judge it on held-out draws.

The file is validated whole first (:func:`studies.tuning.file.load_tuning_file`): a bad
file is one line on stderr, exit status 2, and no output folder. Then every (controller,
sampler seed, mode) Optuna study runs to its planned trials (studies in parallel on the
executor), resuming whatever the storage holds (one journal file per study in ``<output>/tuning/``,
or the database of ``--storage`` or the file's ``storage``), and the tuned gains are judged on the
held-out draws. The folder gets the files of :mod:`studies.tuning.report`, each renamed into place
when complete.

Several workers can share one tuning: several ``crane tune`` processes on one machine with the
same file and output folder (the journal files), or on several machines with the same
``--storage postgresql://user@host/db``. Each ends when the studies hold exactly their planned
trials (:func:`~studies.tuning.trials.run_trials`: no parameters evaluated twice, a dead worker's
trial run again), prints what it ran itself, and the judgement is made by one of them (the first
to claim it in the storage). Every study's trials are asked in turn, each once the one before
it ended, so a fixed seed gives the serial run's trials whatever the workers.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

__all__ = ["add_commands"]


def add_commands(subparsers) -> None:
    """Add ``tune`` to the ``crane`` subcommands."""
    from .common import int_in
    from .trust import add_executor_options

    p = subparsers.add_parser(
        "tune", help="tune every controller with the same optimizer and budget; judge on held-out draws",
        description="Tune every listed controller over its declared search space with Optuna (same sampler, "
                    "trials, training draws and objective), then compare tuned and default gains on held-out "
                    "draws. See studies/tuning/file.py or examples/tune_paper.toml.")
    p.add_argument("config", metavar="CONFIG.toml", help="the tuning file")
    add_executor_options(p, file_kind="tuning file")
    p.add_argument("--workers", type=int_in(1, 1024), default=None, help="processes (default: the cores)")
    from ..tuning.file import MAX_TRIALS

    p.add_argument("--trials", type=int_in(1, MAX_TRIALS), default=None, metavar="N",
                   help="override [tuning] trials (more trials resume the same studies)")
    p.add_argument("--information", choices=("preview", "sample"), default=None,
                   help="override [tuning] information (docs/decisions.md#information-settings): the other "
                        "setting is another tuning (another configuration hash); without --output its folder "
                        "is the file's with -<setting> appended, so the two settings' reports stand side by side")
    p.add_argument("--output", default=None, metavar="DIR",
                   help="output folder (default: the file's [tuning] output, else results/tune/<name>)")
    p.add_argument("--storage", default=None, metavar="URL",
                   help="a database for the trials, e.g. postgresql://user@host/db shared by several machines "
                        "(default: one journal file per study in <output>/tuning, shared by this machine's workers; "
                        "a server named by the file needs --trust-address)")
    p.add_argument("--check", action="store_true", help="validate the file, print the plan, run nothing")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd_tune)


def _err(msg: str) -> int:
    print(f"crane tune: error: {msg}", file=sys.stderr)
    return 2


def _write_once(result, output: Path, *, figures: bool) -> list[Path]:
    """:func:`~studies.tuning.report.write_tuning` into a staging folder, then each file renamed into
    ``output``: a reader (or another worker re-judging) never sees a half-written file."""
    import os
    import shutil

    from ..tuning import write_tuning

    stage = output / f".judgement-{os.getpid()}"
    shutil.rmtree(stage, ignore_errors=True)
    try:
        paths = []
        for p in write_tuning(result, stage, figures=figures):
            dest = output / p.relative_to(stage)
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(p, dest)
            paths.append(dest)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return paths


def _cmd_tune(args) -> int:
    from ..tuning import TuningFileError, load_tuning_file

    from .common import input_file

    try:
        tf = load_tuning_file(input_file(args.config, "tune")[0])
    except TuningFileError as exc:
        return _err(str(exc))
    if args.storage is not None:
        from ..tuning.file import check_storage_url

        why = check_storage_url(args.storage)
        if why:
            return _err(f"--storage {args.storage!r}: {why}")
    if args.storage is None and tf.storage and not tf.storage.startswith("sqlite:"):
        # a server the file names is an address: the rule of studies/cli/trust.py (command line, or the flag)
        where = f"{tf.source}: [tuning] storage = {tf.storage!r}"
        if args.check and not args.trust_address:
            print(f"note: {where} is used only with --trust-address", file=sys.stderr)
        elif not args.trust_address:
            return _err(f"{where} is not used without confirmation: a file you received must not make crane "
                        "connect to a server; pass --trust-address if you trust it, or give --storage URL")
    tuning = tf.tuning if args.trials is None else replace(tf.tuning, trials=args.trials)
    output = Path(args.output) if args.output else tf.output
    if args.information is not None and args.information != tuning.information:
        tuning = replace(tuning, information=args.information)
        if not args.output:
            output = output.with_name(f"{output.name}-{args.information}")
    from .trust import resolve_executor

    ex, security = resolve_executor(args, tf.executor, tf.source, check=args.check)
    n_jobs = len(tuning.jobs())
    per = tuning.trials * tuning.training.n_runs
    print(f"tuning {tuning.name!r}: {len(tuning.controllers)} controller(s) x {len(tuning.seeds)} seed(s)"
          f"{' x 2 modes' if tuning.multi_objective else ''} = {n_jobs} studies of "
          f"{'up to ' if tuning.convergence else ''}{tuning.trials} trials x "
          f"{tuning.training.n_runs} training draws ({per} closed loops each); held-out "
          f"{tuning.heldout.n_runs} draws; information {tuning.information}; config {tuning.config_hash[:12]}; "
          f"output {output}")
    if args.check:
        return 0
    from ..tuning import TrialCheckError, run_tuning
    from ..tuning.report import heldout_summary
    from ..run.executors import ExecutorError
    from .study import _sigterm_as_interrupt
    from .trust import open_executor

    def progress(msg):
        print(f"  {msg}", file=sys.stderr, flush=True)

    try:  # SIGTERM as Ctrl-C: the trial under way stays RUNNING and is re-evaluated on resume
        with _sigterm_as_interrupt(), open_executor(ex, security, worker_timeout=args.worker_timeout) as executor:
            result = run_tuning(tuning, output, storage=args.storage or tf.storage, executor=executor,
                                progress=None if args.quiet else progress, bar=not args.quiet,
                                statistics=tf.statistics,
                                write=lambda r: _write_once(r, output, figures=not args.no_figures))
    except (ExecutorError, TrialCheckError) as exc:  # WorkersLost too: the completed trials are stored, a rerun resumes
        return _err(str(exc))
    except KeyboardInterrupt:
        print(f"\ninterrupted: the completed trials are stored in {args.storage or tf.storage or output}; "
              "run the same command again to resume", file=sys.stderr)
        return 130
    s = result.summary
    n, total = s["evaluations_run"], int(result.evaluations().sum())
    print(f"tuned in {s['tune_time']:.1f} s: {s['trials_run']} trials and {n} closed loops run by this worker "
          f"({n / max(s['tune_time'], 1e-9):.0f} per s), {total} closed loops stored; total {s['wall_time']:.1f} s")
    if not result.judged:
        print(f"the plan is complete: another worker sharing {args.storage or tf.storage or output / 'tuning'} "
              f"judged it: the results are in {output}")
        return 0
    paths = result.written
    table = heldout_summary(result, metrics=("mse",))
    if table is not None:
        for r in table.itertuples():
            print(f"  held-out {r.scenario:<10} {r.controller:<16} mse {r.default:.4g} -> {r.tuned:.4g} "
                  f"(ratio {r.ratio:.3f} [{r.ratio_low:.3f}, {r.ratio_high:.3f}])"
                  + ("  WORSE than default" if r.worse_than_default else ""))
    for c, ok in result.converged().items():
        conv = result.convergence[result.convergence["controller"] == c]
        print(f"  {c:<10} {'converged' if ok else 'NOT converged'} on {len(conv)} seed(s)"
              + (f" by trial {int(conv['trials_to_convergence'].max())}" if ok else "")
              + f" ({int(conv['trials'].max())} trials run)")
    for (a, b), tau in result.tau.items():
        print(f"  Kendall's tau of the held-out ranking, seeds {a} vs {b}: {tau:.2f}")
    print(f"wrote {len(paths)} files in {output} (tuned gains in {output / 'tuned'})")
    return 0

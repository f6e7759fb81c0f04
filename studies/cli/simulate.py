"""``crane simulate``: one scenario under one or more controllers: metrics, optional plot and animation."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .common import (FIGURE_FORMATS, CliError, add_controller_options, add_experiment_options, add_model_option,
                     apply_experiment, check_compile_cache, check_figure_file, check_output_dir, controller_name,
                     controller_specs, display_label, int_in, json_safe, options_text, parse_controller_options,
                     resolve_scenarios, run_config_hash, scenario_name, scenarios_help)

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register ``simulate`` on the ``crane`` subparsers."""
    p = sub.add_parser("simulate", help="one scenario under one or more controllers: metrics, plot, animation",
                       description="Simulate one scenario under one controller (or several, run on the same "
                                   "seed), print the metrics (units in the metric names of `crane compare`), "
                                   "optionally plot or animate the run.")
    p.add_argument("--controller", required=True, nargs="+", type=controller_name, metavar="NAME",
                   help="controller name (pid, lqr, hsmc, nnsmc, proposed, nmpc: those available); several "
                        "names run one after the other on the same seed (drawn side by side by --animate)")
    p.add_argument("--scenario", required=True, type=scenario_name, metavar="NAME",
                   help="scenario, e.g. low or low-v1. Known: " + scenarios_help())
    from ..experiment.scenarios import MAX_SEED_INDEX

    p.add_argument("--seed-index", type=int_in(0, MAX_SEED_INDEX), default=0, metavar="I",
                   help="which of the scenario's run seeds to use (default 0)")
    p.add_argument("--entry", choices=("trolley", "distributed"), default=None,
                   help="where the disturbance enters (default: the scenario's, the trolley)")
    add_model_option(p)
    add_experiment_options(p)
    add_controller_options(p)
    p.add_argument("--plot", nargs="?", const="", default=None, metavar="FILE",
                   help="draw the run (trolley, error, load tip, input) to FILE, whose suffix sets the "
                        f"format ({', '.join(FIGURE_FORMATS)}; default <scenario>__<controller>.<format> "
                        "in --out, or in results/simulate)")
    p.add_argument("--format", choices=FIGURE_FORMATS, default="png",
                   help="figure format when --plot names no file (default png)")
    p.add_argument("--animate", nargs="?", const="", default=None, metavar="FILE",
                   help="animate the crane (trolley, deflected load, reference, input bar; one panel per "
                        "controller, side by side) to FILE: .gif (Pillow, no ffmpeg needed) or .mp4 (needs "
                        "ffmpeg); default <scenario>__<controller>.gif in --out, or in results/simulate")
    p.add_argument("--fps", type=int_in(1, 100), default=10, metavar="N",
                   help="animation frames per second of simulated time (default 10: one per sample at dt = "
                        "0.1 s; a 20 s run has 201 frames)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="also write the run's time series and metrics there")
    p.add_argument("--json", action="store_true",
                   help="print the metrics as JSON (null for an undefined or never-reached value, said in "
                        "'undefined'); several controllers give a list")
    p.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    p.set_defaults(func=_cmd_simulate)


def _output_file(given: str, args, sc, suffix: str) -> Path:
    """The file of ``--plot`` / ``--animate``: as given, or named after the scenario and controllers."""
    if given:
        return Path(given)
    return (args.out or Path("results") / "simulate") / f"{sc.name}__{'+'.join(args.controller)}.{suffix}"


def _cmd_simulate(args) -> int:
    from ..report.figures import plot_runs
    from ..metrics import METRICS
    from ..run.study import run_study
    from ..analysis.tables import format_value

    names = list(dict.fromkeys(args.controller))
    args.controller = names
    sc = apply_experiment(resolve_scenarios([args.scenario], args.entry, args.model), args)[0]
    options = parse_controller_options(args.controller_options, names)
    specs = controller_specs(names, options)
    # every output is checked before the run: a bad path costs no simulation
    if args.out is not None:
        check_output_dir(args.out)
    path = None
    if args.plot is not None:
        path = check_figure_file(_output_file(args.plot, args, sc, args.format))
    movie = None
    if args.animate is not None:
        from ..report.animation import check_animation_file

        try:
            movie = check_animation_file(_output_file(args.animate, args, sc, "gif"))
        except ValueError as exc:
            raise CliError(f"--animate {exc}") from None
        check_output_dir(movie.parent if str(movie.parent) else Path("."), option="--animate folder")
    check_compile_cache()
    digest = run_config_hash(sc, options)
    labels = [display_label(s) for s in specs]
    said = f"; options {options_text(args.controller_options)}" if options else ""
    if not (args.quiet or args.json):
        print(f"simulating {', '.join(labels)} on {sc.name} ({sc.n_periods} periods of {sc.dt:g} s; "
              f"config {digest[:12]}{said}) ...", file=sys.stderr, flush=True)
    study = run_study(specs, [sc], seed_indices=[args.seed_index], progress=False)  # those runs alone
    rows = study.runs  # one run per controller: the seed index asked for, as draw 0
    runs = {r.controller: r for r in study.select()}
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        study.write(args.out)
    missing = [row.status for row in rows.itertuples() if row.controller not in runs]
    if (path is not None or movie is not None) and missing:
        print(f"crane simulate: error: no time series to draw ({missing[0]})", file=sys.stderr)
        return 1
    title = f"{', '.join(labels)} on {sc.name}: {sc.description}"
    if path is not None:
        plot_runs(list(runs.values()), title=title, path=path)
    if movie is not None:
        from ..report.animation import animate_runs

        if not args.quiet:
            print(f"animating {len(runs)} run(s) at {args.fps} frames/s ...", file=sys.stderr, flush=True)
        animate_runs(list(runs.values()), movie, L=sc.plant.L, fps=args.fps, labels=labels,
                     title=f"{sc.name}")
    reports = []
    for label, row in zip(labels, rows.itertuples(index=False)):
        values = {m: float(getattr(row, m)) for m in METRICS}
        run = runs.get(row.controller)
        if args.json:
            reports.append(json_safe({
                "controller": row.controller, "label": label, "scenario": sc.name, "seed": int(row.seed),
                "config_hash": digest, "controller_options": options.get(row.controller, {}),
                "status": row.status, "samples": len(run.time) if run is not None else None,
                "metrics": values, "units": {m: meta.unit for m, meta in METRICS.items()},
                "undefined": {m: ("never reached (inf)" if v == float("inf") else "undefined (nan)")
                              for m, v in values.items() if v != v or abs(v) == float("inf")}}))
            continue
        print(f"{label} on {sc.name} (seed {int(row.seed)}; config {digest[:12]}{said}): {sc.description}")
        print(f"status: {row.status}")
        for m, meta in METRICS.items():
            print(f"  {meta.label + ' [' + meta.unit + ']':<36} {format_value(values[m])}")
    if args.json:
        print(json.dumps(reports[0] if len(reports) == 1 else reports, indent=2, allow_nan=False))
    else:
        for written in (path, movie):
            if written is not None:
                print(f"wrote {written}")
    return 0 if (rows["outcome"] == "ok").all() else 1

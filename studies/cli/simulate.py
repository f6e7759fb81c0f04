"""``crane simulate``: one controller on one scenario: metrics, optional plot."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .common import (FIGURE_FORMATS, add_experiment_options, add_model_option, apply_experiment, check_compile_cache,
                     check_figure_file, check_output_dir, controller_name, int_in, resolve_scenarios,
                     scenario_hash, scenario_name, scenarios_help)

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register ``simulate`` on the ``crane`` subparsers."""
    p = sub.add_parser("simulate", help="one controller on one scenario: metrics, optional plot",
                       description="Simulate one controller on one scenario, print its metrics "
                                   "(units in the metric names of `crane compare`), optionally plot it.")
    p.add_argument("--controller", required=True, type=controller_name, metavar="NAME",
                   help="controller name (pid, lqr, hsmc, nnsmc, proposed, nmpc: those available)")
    p.add_argument("--scenario", required=True, type=scenario_name, metavar="NAME",
                   help="scenario, e.g. low or low-v1. Known: " + scenarios_help())
    from ..experiment.scenarios import MAX_SEED_INDEX

    p.add_argument("--seed-index", type=int_in(0, MAX_SEED_INDEX), default=0, metavar="I",
                   help="which of the scenario's run seeds to use (default 0)")
    p.add_argument("--entry", choices=("trolley", "distributed"), default=None,
                   help="where the disturbance enters (default: the scenario's, the trolley)")
    add_model_option(p)
    add_experiment_options(p)
    p.add_argument("--plot", nargs="?", const="", default=None, metavar="FILE",
                   help="draw the run (trolley, error, load tip, input) to FILE, whose suffix sets the "
                        f"format ({', '.join(FIGURE_FORMATS)}; default <scenario>__<controller>.<format> "
                        "in --out, or in results/simulate)")
    p.add_argument("--format", choices=FIGURE_FORMATS, default="png",
                   help="figure format when --plot names no file (default png)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="also write the run's time series and metrics there")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args) -> int:
    from ..report.figures import plot_runs
    from ..metrics import METRICS
    from ..run.study import run_study
    from ..analysis.tables import format_value

    sc = apply_experiment(resolve_scenarios([args.scenario], args.entry, args.model), args)[0]
    # every output is checked before the run: a bad path costs no simulation
    if args.out is not None:
        check_output_dir(args.out)
    path = None
    if args.plot is not None:
        path = (Path(args.plot) if args.plot else
                (args.out or Path("results") / "simulate") / f"{sc.name}__{args.controller}.{args.format}")
        check_figure_file(path)
    check_compile_cache()
    digest = scenario_hash(sc)
    if not (args.quiet or args.json):
        print(f"simulating {args.controller} on {sc.name} ({sc.n_periods} periods of {sc.dt:g} s; "
              f"config {digest[:12]}) ...", file=sys.stderr, flush=True)
    study = run_study([args.controller], [sc], seed_indices=[args.seed_index], progress=False)  # that run alone
    run = study.select()
    row = study.runs.iloc[0]
    values = {m: float(row[m]) for m in METRICS}
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        study.write(args.out)
    if args.plot is not None:
        if not run:
            print(f"crane simulate: error: no time series to plot ({row['status']})", file=sys.stderr)
            return 1
        plot_runs(run, title=f"{args.controller} on {sc.name}: {sc.description}", path=path)
    if args.json:
        print(json.dumps({"controller": args.controller, "scenario": sc.name, "seed": int(row["seed"]),
                          "config_hash": digest, "status": row["status"], "samples": len(run[0].time) if run else None,
                          "metrics": values, "units": {m: meta.unit for m, meta in METRICS.items()}}, indent=2))
    else:
        print(f"{args.controller} on {sc.name} (seed {int(row['seed'])}; config {digest[:12]}): {sc.description}")
        print(f"status: {row['status']}")
        for m, meta in METRICS.items():
            print(f"  {meta.label + ' [' + meta.unit + ']':<36} {format_value(values[m])}")
        if args.plot is not None:
            print(f"wrote {path}")
    return 0 if row["outcome"] == "ok" else 1



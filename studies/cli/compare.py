"""``crane compare``: every controller on the paper's conditions: table, figures, data."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .common import add_common, controller_name, resolve_scenarios, scenario_name, scenarios_help

__all__ = ["add_commands", "QUICK_SCENARIOS"]

#: ``crane compare --quick``: the step without and with the random disturbance, and target
#: switching under the random disturbance (every controller but NMPC).
QUICK_SCENARIOS = ("none-v1", "random-v1", "switch-random-v1")
_EXPENSIVE = ("nmpc",)


def add_commands(sub) -> None:
    """Register ``compare`` on the ``crane`` subparsers."""
    from ..experiment.scenarios import PAPER_CONDITIONS

    fmt = argparse.RawDescriptionHelpFormatter
    p = sub.add_parser(
        "compare", help="every controller on the paper's conditions: table, figures, data",
        formatter_class=fmt,
        description="Run every available controller on the paper's conditions with the embedded "
                    "defaults, print the comparison table (means over seeds) and write under --out: "
                    "comparison.{md,csv,tex}, summary.csv (all metrics), figures/<scenario>.png and "
                    "study/ (runs.csv, manifest.json with versions and seeds, timeseries/*.csv).")
    p.add_argument("--quick", action="store_true",
                   help=f"short version: scenarios {', '.join(QUICK_SCENARIOS)} and every controller "
                        f"except {', '.join(_EXPENSIVE)} (unless --controllers/--scenarios say otherwise)")
    p.add_argument("--out", type=Path, default=Path("results/compare"), metavar="DIR",
                   help="output folder (default: results/compare)")
    p.add_argument("--controllers", nargs="+", type=controller_name, metavar="NAME",
                   help="controllers to compare (default: every available one)")
    p.add_argument("--scenarios", nargs="+", type=scenario_name, metavar="NAME",
                   help=f"scenarios, with or without version (default: {', '.join(PAPER_CONDITIONS)}). "
                        "Known: " + scenarios_help())
    p.add_argument("--gains", nargs="+", type=Path, default=(), metavar="FILE",
                   help="tuned-gains files (written by `crane tune`): each adds its controller with those "
                        "gains, labelled <controller>-tuned, next to the defaults")
    add_common(p)
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    p.add_argument("--no-timeseries", action="store_true", help="do not write each run's time series")
    p.set_defaults(func=_cmd_compare)


def _cmd_compare(args) -> int:
    from ..report.figures import plot_study
    from ..experiment.specs import available_controllers
    from ..run.study import run_study
    from ..experiment.scenarios import PAPER_CONDITIONS
    from ..analysis.tables import comparison_table, to_markdown, write_tables

    start = time.perf_counter()
    controllers = args.controllers or [c for c in available_controllers()
                                       if not (args.quick and c in _EXPENSIVE)]
    if not controllers:
        print("crane compare: error: no controller is available (controllers/ has none registered)",
              file=sys.stderr)
        return 2
    try:
        controllers = list(controllers) + _tuned_specs(args.gains)
    except ValueError as exc:
        print(f"crane compare: error: {exc}", file=sys.stderr)
        return 2
    names = args.scenarios or (QUICK_SCENARIOS if args.quick else PAPER_CONDITIONS)
    scs = resolve_scenarios(names, args.entry, args.model)
    study = run_study(controllers, scs, n_seeds=args.seeds, progress=False if args.no_progress else None)
    out = args.out
    study.write(out / "study", timeseries=not args.no_timeseries)
    paths = write_tables(study.runs, out)
    figs = [] if args.no_figures else plot_study(study, out / "figures",
                                                 descriptions={s.name: s.description for s in scs})
    print(f"Comparison: {', '.join(c if isinstance(c, str) else c.label for c in controllers)} on {', '.join(s.name for s in scs)}, "
          f"{args.seeds} seed(s) each; means over seeds; ∞ = never settled, — = undefined; settling, "
          "rise and overshoot measure the reference's last move (target switching: 2 → 3 m at 20 s)")
    for s in scs:
        print(f"  {s.name}: {s.description}")
    print()
    print(to_markdown(comparison_table(study.runs)))
    bad = study.runs[study.runs["status"] != "ok"]
    for row in bad.itertuples(index=False):
        print(f"note: {row.controller} on {row.scenario} (seed {row.seed}): {row.status}")
    print(f"wrote {paths['md']}, {paths['csv']}, {paths['tex']}, {paths['summary']}, "
          f"{len(figs)} figure(s) in {out / 'figures'}, the study in {out / 'study'} "
          f"({time.perf_counter() - start:.1f} s)")
    return 0




def _tuned_specs(paths) -> list:
    """One ControllerSpec per tuned-gains file, labelled ``<controller>-tuned`` (``-tuned-2``, ...)."""
    from ..experiment.gainsfile import load_gains_file
    from ..experiment.specs import ControllerSpec

    specs, labels = [], set()
    for path in paths:
        controller, gains, _ = load_gains_file(path)
        label, k = f"{controller}-tuned", 1
        while label in labels:
            k += 1
            label = f"{controller}-tuned-{k}"
        labels.add(label)
        specs.append(ControllerSpec(controller, label=label, gains=gains))
    return specs

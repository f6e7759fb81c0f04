"""``crane compare``, ``crane simulate`` and ``crane audit`` (``crane model`` is in :mod:`studies.cli`)."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["add_commands", "QUICK_SCENARIOS"]

#: ``crane compare --quick``: the step without and with the random disturbance, and target
#: switching under the random disturbance (every controller but NMPC).
QUICK_SCENARIOS = ("none-v1", "random-v1", "switch-random-v1")
_EXPENSIVE = ("nmpc",)


# -- argument types: a bad value gives one line naming what is allowed -------------
def _controller_name(text: str) -> str:
    from .runner import available_controllers

    allowed = available_controllers()
    if text not in allowed:
        raise argparse.ArgumentTypeError(f"unknown controller {text!r}: allowed are {', '.join(allowed)}")
    return text


def _scenario_name(text: str) -> str:
    from .scenarios import get_scenario

    try:
        return get_scenario(text).name
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _int_in(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text) if len(text) <= 20 else None  # int() of a huge string is slow
        except ValueError:
            v = None
        if v is None or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{text[:30]!r} is not allowed: must be an integer in [{lo}, {hi}]")
        return v
    return parse


def _float_above(lo: float, *, strict: bool):
    rule = f"> {lo:g}" if strict else f">= {lo:g}"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = float("nan")
        if not ((v > lo if strict else v >= lo) and v < float("inf")):
            raise argparse.ArgumentTypeError(f"{text!r} is not allowed: must be a finite number {rule}")
        return v
    return parse


def _writable_folder(path: Path | None, prog: str) -> str | None:
    """Why ``path`` cannot receive results (one line), or None: checked before anything runs."""
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, prefix=".crane-write-test-", delete=True)
        probe.close()
    except OSError as exc:
        return f"crane {prog}: error: --out {path}: {exc.strerror or exc} (choose a folder you can write to)"
    return None


def _fail(message: str) -> int:
    print(message, file=sys.stderr)
    return 2


def _scenarios_help() -> str:
    from .scenarios import SCENARIOS

    return "; ".join(f"{n}: {s.description}" for n, s in SCENARIOS.items())


def add_commands(sub) -> None:
    """Register ``compare``, ``simulate`` and ``audit`` on the ``crane`` subparsers."""
    from .scenarios import MAX_SEED_INDEX, MAX_SEEDS, PAPER_CONDITIONS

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
    p.add_argument("--controllers", nargs="+", type=_controller_name, metavar="NAME",
                   help="controllers to compare (default: every available one)")
    p.add_argument("--scenarios", nargs="+", type=_scenario_name, metavar="NAME",
                   help=f"scenarios, with or without version (default: {', '.join(PAPER_CONDITIONS)}). "
                        "Known: " + _scenarios_help())
    _add_common(p)
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    p.add_argument("--no-timeseries", action="store_true", help="do not write each run's time series")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("simulate", help="one controller on one scenario: metrics, optional plot",
                       description="Simulate one controller on one scenario, print its metrics "
                                   "(units in the metric names of `crane compare`), optionally plot it.")
    p.add_argument("--controller", required=True, type=_controller_name, metavar="NAME",
                   help="controller name (pid, lqr, hsmc, nnsmc, proposed, nmpc: those available)")
    p.add_argument("--scenario", required=True, type=_scenario_name, metavar="NAME",
                   help="scenario, e.g. low or low-v1. Known: " + _scenarios_help())
    p.add_argument("--seed-index", type=_int_in(0, MAX_SEED_INDEX), default=0, metavar="I",
                   help="which of the scenario's run seeds to use (default 0)")
    p.add_argument("--entry", choices=("trolley", "distributed"), default=None,
                   help="where the disturbance enters (default: the scenario's, the trolley)")
    _add_model_option(p)
    p.add_argument("--plot", nargs="?", const="", default=None, metavar="FILE",
                   help="draw the run (trolley, load tip, input) to FILE (default "
                        "<scenario>__<controller>.png in --out or the current folder)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="also write the run's time series and metrics there")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("audit", help="the paper's table and claims vs our measured values, with verdicts",
                       description="Audit the paper (SPEC §5): check its numbers against each other and "
                                   "physics, then run pid, lqr, proposed, hsmc and nnsmc (those available) "
                                   "and the proposed law with the printed sign e1 = x_d - x "
                                   "on the stated scenario and give every table cell and claim a verdict: "
                                   "holds / does not hold / cannot be checked.")
    p.add_argument("--scenario", type=_scenario_name, default="none-v1", metavar="NAME",
                   help="scenario of the measured values (default none-v1: step to 1.2 m, no "
                        "disturbance, 20 s; the paper names none)")
    p.add_argument("--seeds", type=_int_in(1, MAX_SEEDS), default=1, metavar="N",
                   help="seeds per controller, averaged (default 1)")
    p.add_argument("--value-rtol", type=_float_above(0.0, strict=True), default=0.25, metavar="R",
                   help="a table cell is reproduced within this relative tolerance (default 0.25)")
    p.add_argument("--reduction-points", type=_float_above(0.0, strict=False), default=5.0, metavar="P",
                   help="a 'reduces by X %%' claim holds if ours >= X - P points (default 5)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="write audit.md, audit.csv and the study there")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.set_defaults(func=_cmd_audit)


def _add_model_option(p):
    p.add_argument("--model", choices=("faithful", "consistent"), default=None,
                   help="plant (and design) model variant: faithful = as printed (default), consistent = "
                        "Newton's law for the whole system (SPEC §1); the scenario names get -consistent")


def _add_common(p):
    from .scenarios import MAX_SEEDS

    p.add_argument("--seeds", type=_int_in(1, MAX_SEEDS), default=1, metavar="N",
                   help="seeds per (controller, scenario), averaged in the table (default 1)")
    p.add_argument("--entry", choices=("trolley", "distributed"), default=None,
                   help="where the disturbance enters (default: the trolley)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_model_option(p)


def _scenarios(names, entry, model=None):
    from dataclasses import replace

    from .scenarios import get_scenario

    out = []
    for n in names:
        sc = get_scenario(n, entry=entry)
        if model is not None and model != sc.plant.model:
            sc = sc.with_(name=f"{sc.base_name}-{model}-v{sc.version}", plant=replace(sc.plant, model=model),
                          design=None if sc.design is None else replace(sc.design, model=model),
                          description=f"{sc.description} ({model} model)")
        out.append(sc)
    return out


def _cmd_compare(args) -> int:
    from .figures import plot_study
    from .runner import available_controllers, run_study
    from .scenarios import PAPER_CONDITIONS
    from .tables import comparison_table, to_markdown, write_tables

    start = time.perf_counter()
    controllers = args.controllers or [c for c in available_controllers()
                                       if not (args.quick and c in _EXPENSIVE)]
    if not controllers:
        print("crane compare: error: no controller is available (controllers/ has none registered)",
              file=sys.stderr)
        return 2
    names = args.scenarios or (QUICK_SCENARIOS if args.quick else PAPER_CONDITIONS)
    scs = _scenarios(names, args.entry, args.model)
    out = args.out
    if (why := _writable_folder(out, "compare")) is not None:
        return _fail(why)
    study = run_study(controllers, scs, n_seeds=args.seeds, progress=False if args.no_progress else None)
    try:
        study.write(out / "study", timeseries=not args.no_timeseries)
        paths = write_tables(study.runs, out)
        figs = [] if args.no_figures else plot_study(study, out / "figures",
                                                     descriptions={s.name: s.description for s in scs})
    except OSError as exc:  # full disk, folder removed meanwhile
        return _fail(f"crane compare: error: writing the results into {out}: {exc.strerror or exc}")
    print(f"Comparison: {', '.join(controllers)} on {', '.join(s.name for s in scs)}, "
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


def _cmd_simulate(args) -> int:
    from .figures import plot_runs
    from .metrics import METRICS
    from .runner import run_study
    from .tables import format_value

    sc = _scenarios([args.scenario], args.entry, args.model)[0]
    if (why := _writable_folder(args.out, "simulate")) is not None:
        return _fail(why)
    study = run_study([args.controller], [sc], seed_indices=[args.seed_index], progress=False)  # that run alone
    run = study.select(seed_index=args.seed_index)
    row = study.runs[study.runs["seed_index"] == args.seed_index].iloc[0]
    values = {m: float(row[m]) for m in METRICS}
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        study.write(args.out)
    if args.plot is not None:
        if not run:
            print(f"crane simulate: error: no time series to plot ({row['status']})", file=sys.stderr)
            return 1
        path = Path(args.plot) if args.plot else (args.out or Path(".")) / f"{sc.name}__{args.controller}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        plot_runs(run, title=f"{args.controller} on {sc.name}: {sc.description}", path=path)
    if args.json:
        print(json.dumps({"controller": args.controller, "scenario": sc.name, "seed": int(row["seed"]),
                          "status": row["status"], "metrics": values}, indent=2))
    else:
        print(f"{args.controller} on {sc.name} (seed {int(row['seed'])}): {sc.description}")
        print(f"status: {row['status']}")
        for m, meta in METRICS.items():
            print(f"  {meta.label + ' [' + meta.unit + ']':<36} {format_value(values[m])}")
        if args.plot is not None:
            print(f"wrote {path}")
    return 0 if row["status"] == "ok" else 1


def _cmd_audit(args) -> int:
    from .audit import AUDIT_CONTROLLERS, AuditTolerances, audit_report, measured_from_runs, printed_sign_spec
    from .runner import available_controllers, run_study

    controllers = [c for c in AUDIT_CONTROLLERS if c in available_controllers()]
    printed = printed_sign_spec()
    sc = _scenarios([args.scenario], None)[0]
    if (why := _writable_folder(args.out, "audit")) is not None:
        return _fail(why)
    study = run_study(controllers + ([printed] if printed else []), [sc], n_seeds=args.seeds, progress=False)
    report = audit_report(measured_from_runs(study.runs, sc.name), sc.name,
                   AuditTolerances(value_rtol=args.value_rtol, reduction_points=args.reduction_points))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "audit.md").write_text(report.to_markdown())
        report.to_frame().to_csv(args.out / "audit.csv", index=False)
        study.write(args.out / "study")
    if args.json:
        print(report.to_frame().to_json(orient="records", indent=2))
    else:
        print(f"Scenario of the measured values: {sc.name}: {sc.description}; "
              f"controllers: {', '.join(controllers + ([printed.name] if printed else []))}; {args.seeds} seed(s)")
        print(report.to_markdown())
    return 0

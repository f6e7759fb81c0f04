"""What the shipped controllers (default gains) get on the headline scenarios (sampled-data realism), and
which of them go unstable with the default one sample of computation delay.

Not a timing: a measurement for the docs (docs/scenarios_metrics.md). For each scenario of
:data:`studies.experiment.scenarios.HEADLINE_SCENARIOS` and its faithful twin, every controller of
``--controllers`` is run for ``--seeds`` seeds (60 s, one sample of delay); the table gives the
means of the engineer's metrics and the limit-cycle detector's verdict, frequency and growth.
``--no-delay`` runs the same scenarios without the delay (the paper's ideal loop) to show which
verdicts the delay decides. Beside it, the margins of the linear loops with 0 and 1 sample of
delay on both plant variants (:func:`studies.analysis.margins.margins_table`).

    PYTHONPATH=$PWD python benchmarks/bench_scenarios.py [--controllers pid,lqr] [--seeds 1] [--no-delay]
"""

from __future__ import annotations

import argparse
import os
import time

COLUMNS = ("mse", "regulation_mse", "settling_time", "chattering_transient", "chattering_steady",
           "input_power_above_1hz", "mechanical_work", "peak_power", "sway_after_move", "limit_cycle",
           "limit_cycle_frequency", "limit_cycle_growth")


def main(argv=None) -> int:
    from controllers import CONTROLLER_NAMES
    from studies.analysis.margins import margins_table
    from studies.experiment.scenarios import HEADLINE_PAIRS, get_scenario
    from studies.run.study import run_study

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default=",".join(CONTROLLER_NAMES))
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--scenarios", default=None, help="comma-separated subset of the headline scenarios")
    ap.add_argument("--no-delay", action="store_true", help="the same scenarios without the delay")
    args = ap.parse_args(argv)
    names = [n for pair in HEADLINE_PAIRS for n in pair]
    if args.scenarios:
        wanted = {w.removesuffix("-v1") for w in args.scenarios.split(",")}
        names = [n for n in names if n.removesuffix("-v1").removesuffix("-faithful") in wanted]
    scenarios = [get_scenario(n) for n in names]
    if args.no_delay:
        scenarios = [s.with_(actuation=None) if s.actuation and s.actuation.input_delay == 1
                     and s.actuation.lag is None and s.actuation.quantization is None else s for s in scenarios]
    start = time.perf_counter()
    study = run_study(args.controllers.split(","), scenarios, n_seeds=args.seeds, progress=False)
    elapsed = time.perf_counter() - start
    import pandas as pd

    pd.set_option("display.width", 250)
    pd.set_option("display.max_columns", 30)
    pd.set_option("display.max_rows", 500)
    runs = study.runs
    ok = runs.groupby(["scenario", "controller"])["status"].agg(lambda s: (s == "ok").mean()).rename("ok")
    table = runs.groupby(["scenario", "controller"], sort=False)[list(COLUMNS)].mean().join(ok)
    print(table.to_string(float_format=lambda v: f"{v:.4g}"))
    bad = runs[runs["status"] != "ok"][["scenario", "controller", "seed", "status"]]
    if len(bad):
        print(bad.to_string())
    print(f"\n{len(runs)} runs in {elapsed:.0f} s, load average {os.getloadavg()[0]:.2f}\n")
    from studies.analysis.headline import headline_table

    for metric in ("mse", "regulation_mse"):
        print(headline_table(runs, metric).to_string(float_format=lambda v: f"{v:.4g}"))
    margins = margins_table(("pid", "lqr"), {"faithful": ({}, {}), "consistent": ({"model": "consistent"},
                                                                                 {"model": "consistent"})},
                            input_delays=(0, 1), delays=False)
    print(margins[["controller", "case", "input_delay", "stable", "spectral_radius", "gain_margin_db",
                   "phase_margin"]].to_string(float_format=lambda v: f"{v:.4g}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

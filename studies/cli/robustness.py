"""``crane robustness CONFIG.toml``: the robustness matrix of a ``[robustness]`` table.

Writes the result (:meth:`~studies.run.campaign_result.CampaignResult.write`: ``runs.csv``,
one row per controller x condition x scenario x seed, with the flags; ``provenance.json``),
``robustness_summary.csv`` (controllers x conditions) and ``robustness.png`` (the heat map)
into the output folder, and prints the summary's flags. A bad file is one line on stderr
and exit status 2; nothing runs.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register ``robustness`` on the ``crane`` subparsers."""
    p = sub.add_parser("robustness", help="the robustness matrix: model errors, noise, delay, rate limit",
                       description="Run every controller of a [robustness] table under model-variant swaps, "
                                   "fewer design modes, parameter errors, sensor noise, input delays and rate "
                                   "limits, plus the worst case over a parameter box; write runs.csv and "
                                   "a heat map (studies/robustness/matrix.py).")
    p.add_argument("config", metavar="CONFIG.toml",
                   help="a TOML file with a [robustness] table; a shipped example not in this folder "
                        "(examples/robustness/quick.toml, or robustness/quick) is taken from the installed package")
    p.add_argument("--out", type=Path, default=Path("results/robustness"), metavar="DIR",
                   help="output folder (default results/robustness)")
    p.add_argument("--no-figure", action="store_true", help="skip the heat map")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd_robustness)


def _cmd_robustness(args) -> int:
    from ..robustness import RobustnessConfig, run_robustness, summarize_matrix, worst_points

    from .common import input_file

    try:
        config = RobustnessConfig.from_toml(input_file(args.config, "robustness")[0])
    except (ValueError, TypeError) as exc:
        print(f"crane robustness: error: {exc}", file=sys.stderr)
        return 2
    from .common import writable_folder

    bad_out = writable_folder(args.out, "robustness")  # before the matrix runs, not after it
    if bad_out:
        print(bad_out, file=sys.stderr)
        return 2
    start = time.perf_counter()
    if not args.quiet:  # the first condition takes seconds: say what runs before it
        print(f"robustness: {', '.join(config.controllers)} on {', '.join(config.scenarios)}, {config.seeds} seed(s) "
              f"per condition; output {args.out}", file=sys.stderr, flush=True)

    def progress(done, total, label):
        if not args.quiet:
            print(f"[{done}/{total}] {label} ({time.perf_counter() - start:.0f} s)", file=sys.stderr, flush=True)

    result = run_robustness(config, progress=progress)
    path = result.write(args.out) / "runs.csv"
    summary = summarize_matrix(result.runs, config.metric)
    summary.to_csv(args.out / "robustness_summary.csv")
    if not args.no_figure:
        from ..robustness import plot_robustness

        plot_robustness(result.runs, metric=config.metric, path=args.out / "robustness.png")
    flagged = summary[(summary["diverged"] > 0) | (summary["limit_cycle"] > 0) | (summary["invalid"] > 0)]
    print(f"{len(result.runs)} runs, {len(result.summary['conditions'])} conditions in "
          f"{time.perf_counter() - start:.0f} s; wrote {path}")
    if len(flagged):
        print("flagged (controller, condition: runs diverged / limit cycle / invalid):")
        for (ctrl, cond), row in flagged.iterrows():
            print(f"  {ctrl}, {cond}: {row['diverged']} / {row['limit_cycle']} / {row['invalid']} of {row['runs']}")
    worst = worst_points(result.runs, config.metric)
    if len(worst):
        print(f"worst case ({config.metric} relative to nominal, where found, the point's relative errors):")
        for r in worst.to_dict("records"):
            where = ", ".join(f"{k[2:]} {100 * v:+.0f} %" for k, v in r.items() if k.startswith("p_"))
            print(f"  {r['controller']}, {r['scenario']}: {r['relative']:.4g} ({r['worst_stage']}; {where})")
    return 0

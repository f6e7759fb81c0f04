"""Learned policies beside tuned controllers, judged on a training file's held-out draws.

    PYTHONPATH=. python benchmarks/bench_learned.py docs/train_fast.toml \\
        --gains results/train/docs-learned-fast/policy.toml results/train/train-sac/policy.toml \\
                docs/_generated/tuning/<tag>/tuned/*.toml

Every policy file and tuned-gains file (the ones ``crane compare --gains`` takes) and the shipped
controllers with their defaults run on the held-out draws inside the file's parameter box
(:func:`studies.interop.trainpage.heldout_comparison`) and on the hindsight frontier's reference
cases (cached frontiers, the fast grid). One row per controller: the means over every held-out run
of MSE [m²], chattering energy [N²/s], saturation fraction [-] and compute time per control step
[s] (with its ratio to PID's with its defaults, measured in the same campaign), deadline misses (the
fraction of steps whose compute time exceeds the period dt [-]), failed runs, and the
median ``frontier_excess_mse`` [-] and ``frontier_epsilon`` [decades] over the reference cases
(the first is undefined where a run's chattering energy is below the frontier's smallest). Compute times depend on the machine's
load: the load average is printed. ``--information sample`` runs everything sample by sample
(docs/decisions.md#information-settings): previewing controllers are marked ``(sample)`` and their
rows change where the reference changes ahead of them (target switching; on a step at t = 0, the
held-out scenarios of the shipped training files, the two settings coincide); a policy sees only
the current sample, so its rows stay the same (but for the compute times).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from _common import machine_line

ROOT = Path(__file__).resolve().parent.parent


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("train_file", help="a training file: its [heldout] draws and objective")
    ap.add_argument("--gains", nargs="*", default=[], help="policy files and tuned-gains files")
    ap.add_argument("--controllers", nargs="*", default=["pid", "lqr", "hsmc", "nnsmc", "proposed"],
                    help="shipped controllers with their defaults")
    ap.add_argument("--information", choices=("preview", "sample"), default="preview",
                    help="information setting of every run (docs/decisions.md#information-settings): a policy sees "
                         "only the current sample, so its rows are the same in both; previewing controllers' change")
    ap.add_argument("--no-frontier", action="store_true", help="skip the frontier's reference cases")
    args = ap.parse_args()
    print(machine_line())

    from studies.analysis import frontier as FR
    from studies.analysis import frontier_distances as FD
    from studies.analysis.tables import to_markdown
    from studies.cli.common import display_label, preview_labels, relabel
    from studies.cli.compare import _tuned_specs
    from studies.experiment.specs import ControllerSpec
    from studies.interop.trainpage import heldout_comparison
    from studies.interop.training import load_train_file
    from studies.run import run_study

    tf = load_train_file(args.train_file)
    tuning = replace(tf.tuning, information=args.information)
    specs = _tuned_specs([Path(p) for p in args.gains]) + [ControllerSpec(c) for c in args.controllers]
    labels = preview_labels(specs, args.information)
    table, runs = heldout_comparison(tuning, specs)
    per = runs.groupby("controller", sort=False).agg(
        mse=("mse", "mean"), chattering_energy=("chattering_energy", "mean"),
        saturation_fraction=("saturation_fraction", "mean"), compute_time_mean=("compute_time_mean", "mean"),
        deadline_miss_fraction=("deadline_miss_fraction", "mean"),
        failed=("outcome", lambda o: int((o != "ok").sum())), runs=("outcome", "size")).reset_index()
    if "pid" in set(per.controller):
        pid = float(per.loc[per.controller == "pid", "compute_time_mean"].iloc[0])
        per["compute_vs_pid"] = per.compute_time_mean / pid
    if not args.no_frontier:
        cases = FD.frontier_cases()
        FD.seed_stored(ROOT / "docs" / "frontiers_fast.json")
        fr = FD.attach_frontier(run_study(specs, list(cases.values()), progress=False, information=args.information),
                                grid=FR.FAST_GRID)
        for col in ("frontier_excess_mse", "frontier_epsilon"):  # the first is none below the frontier's activity
            per[f"{col}_median"] = per.controller.map(fr.runs.groupby("controller")[col].median())
    print(f"held-out draws of {Path(args.train_file).name}: {tf.tuning.heldout.draws} per scenario of "
          f"{', '.join(tf.tuning.heldout.scenarios)} (training: {', '.join(tf.tuning.training.scenarios)})")
    could = [c.label for c in specs if display_label(c).endswith(" (preview)")]
    print(f"information setting {args.information}; previewing controllers: {', '.join(could) or 'none'}"
          + ("" if args.information == "preview" or not could else " (held to the current sample here; on a step "
                                                                   "at t = 0 the settings coincide)")
          + "; a learned policy sees only the current sample (its rows are the same in both settings)")
    print(to_markdown(relabel(per, labels)))
    print()
    print(to_markdown(relabel(table, labels)))


if __name__ == "__main__":
    main()

"""``crane train CONFIG.toml``: train a learned controller (PPO or SAC) on the tuner's training draws.

The file is validated whole first (:func:`studies.interop.training.load_train_file`): a bad
file is one line on stderr, exit status 2, and no output folder. Then the training runs to its
budget (simulated closed-loop seconds), resuming from the last checkpoint in the output
folder, with a progress bar on stderr; the folder gets

- ``policy.toml`` + ``policy.safetensors``: the trained policy as a policy file
  (``crane compare --gains results/train/<name>/policy.toml``),
- ``curve.csv`` (+ ``curve.units.json``) and ``learning_curve.<format>``: the held-out
  objective against the simulated seconds of experience,
- ``heldout.csv``: the trained policy's held-out runs (every metric, the compute time per
  control step and ``deadline_miss_fraction``, the fraction of steps whose compute time exceeds
  the sample period ``dt``), in the information setting ``--information`` (column
  ``information``; the policy sees only the current sample of the reference, so its runs are
  the same in both settings: the option is there for judging it beside previewing controllers,
  ``benchmarks/bench_learned.py --information``),
- ``checkpoint.json`` + ``checkpoint-<rollout>.safetensors``: what a restart resumes from.

With ``seeds = [..]`` in ``[train]`` every seed trains on its own in ``seed-<s>/`` (the files
above, its own checkpoints and policy file, resumable); the folder itself gets ``curve.csv``
(every seed's rows, column ``seed``), ``heldout.csv`` (every seed's policy, column ``seed``)
and the learning curve with the median and the band (lowest to highest) over the seeds.

Needs the ``rl`` extra (``pip install -e '.[rl]'``: Stable-Baselines3 and safetensors).
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

__all__ = ["add_commands"]


def add_commands(subparsers) -> None:
    """Add ``train`` to the ``crane`` subcommands."""
    from ..report import FIGURE_FORMATS
    from .common import int_in

    p = subparsers.add_parser(
        "train", help="train a learned controller (PPO or SAC) on the tuner's training draws; judge it on held-out "
                      "draws",
        description="Train a Stable-Baselines3 PPO or SAC policy on the training draws of the file (the tuning file's "
                    "[training] rules), its budget in simulated closed-loop seconds; resumable (checkpoints in "
                    "the output folder). Writes a policy file for crane compare --gains, the learning curve and "
                    "the held-out runs (compute time per step, deadline misses). [train] seeds = [..] trains one policy per "
                    "seed (in seed-<s>/) and draws the learning curve as the median and band over the seeds. See "
                    "studies/interop/training.py or examples/train_paper.toml.")
    p.add_argument("config", metavar="CONFIG.toml", help="the training file")
    p.add_argument("--output", default=None, metavar="DIR",
                   help="output folder (default: the file's [train] output, else results/train/<name>)")
    p.add_argument("--workers", type=int_in(1, 256), default=1,
                   help="torch threads (default 1: the training is then bit-reproducible)")
    p.add_argument("--information", choices=("preview", "sample"), default="preview",
                   help="the information setting of the held-out judgement (docs/decisions.md#information-settings; "
                        "the policy sees only the current sample: its runs are the same in both; "
                        "benchmarks/bench_learned.py --information judges previewing controllers beside it)")
    p.add_argument("--check", action="store_true", help="validate the file, print the plan, run nothing")
    p.add_argument("--format", choices=FIGURE_FORMATS, default="png", help="figure format (default png)")
    p.add_argument("--no-figures", action="store_true", help="skip the learning-curve figure")
    p.add_argument("--quiet", action="store_true", help="no progress bar or lines")
    p.set_defaults(func=_cmd_train)


def _err(msg: str) -> int:
    print(f"crane train: error: {msg}", file=sys.stderr)
    return 2


def _cmd_train(args) -> int:
    from .common import require_extra

    from ..interop.training import TrainFileError, load_train_file, plan

    try:
        tf = load_train_file(args.config)
    except TrainFileError as exc:
        return _err(str(exc))
    if args.output:
        tf = replace(tf, output=Path(args.output))
    p = plan(tf)
    print(f"training {tf.settings.name!r}: {tf.settings.algorithm.upper()} on {p['draws']} training draws, "
          f"{p['rollouts']} rollouts of {p['steps_per_rollout']} steps = {p['timesteps']} steps, "
          f"{p['simulated_seconds']:g} simulated closed-loop seconds (budget {tf.settings.budget:g} s); "
          f"torch threads {args.workers}; output {tf.output} (config {tf.config_hash[:12]})"
          + (f"; {len(tf.settings.seeds)} training seeds {list(tf.settings.seeds)}, one training each"
             if tf.settings.seeds else ""), flush=True)
    if args.check:
        return 0
    require_extra("stable_baselines3", "rl", "crane train")
    require_extra("safetensors", "rl", "crane train")
    import pandas as pd

    from ..interop.training import curve_bands, per_seed, train

    seeds, curves, heldouts, written = per_seed(tf), [], [], []
    for one in seeds:
        if len(seeds) > 1:
            print(f"training seed {one.settings.seed} ({one.output}, config {one.config_hash[:12]})", flush=True)
        try:
            out = train(one, workers=args.workers, progress=not args.quiet,
                        log=None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True)))
        except TrainFileError as exc:  # a checkpoint of another configuration, an edited one
            return _err(str(exc))
        paths, curve, heldout = _write(one, out, fmt=args.format, figures=not args.no_figures,
                                       information=args.information)
        written += paths
        curves.append(curve.assign(seed=one.settings.seed))
        heldouts.append(heldout.assign(seed=one.settings.seed))
        first, last = out["curve"][0], out["curve"][-1]
        print(f"held-out objective: {first['heldout_objective']:.6g} untrained -> {last['heldout_objective']:.6g} "
              f"after {last['simulated_seconds']:g} simulated s")
        print(f"this run: {out['wall_seconds']:.1f} s ({out['learn_seconds']:.1f} s training: "
              f"{out['steps_per_second']:.0f} steps/s with the updates, {out['env_steps_per_second']:.0f} steps/s "
              f"inside the vector environment; {out['evaluation_seconds']:.1f} s held-out evaluations)")
        print(f"held-out compute time per step {heldout.compute_time_mean.mean():.3g} s mean, "
              f"{heldout.compute_time_max.max():.3g} s max; deadline misses (compute > dt): "
              f"{heldout.deadline_miss_fraction.mean():.3g} of the steps; information setting {args.information} "
              "(the policy sees only the current sample: the same runs in both settings)")
    if len(seeds) > 1:
        folder = Path(tf.output)
        curve = pd.concat(curves, ignore_index=True)
        curve.to_csv(folder / "curve.csv", index=False)
        pd.concat(heldouts, ignore_index=True).to_csv(folder / "heldout.csv", index=False)
        written += [folder / "curve.csv", folder / "heldout.csv"]
        bands = curve_bands(curve).iloc[-1]
        print(f"over the {len(seeds)} seeds: final held-out objective median {bands['median']:.6g} (band "
              f"{bands['low']:.6g} to {bands['high']:.6g}); a policy file per seed in {folder}/seed-<s>")
        if not args.no_figures:
            from ..interop.trainpage import learning_curve_figure

            written.append(learning_curve_figure(curve, folder / f"learning_curve.{args.format}", tf.settings.name))
    for path in written:
        print(f"  wrote {path}")
    return 0


#: The held-out runs' metrics in ``heldout.csv``.
HELDOUT_METRICS = ("mse", "chattering_energy", "saturation_fraction", "compute_time_mean", "compute_time_max",
                   "deadline_miss_fraction")


def _write(tf, out, *, fmt: str, figures: bool, information: str = "preview"):
    """The curve, the held-out runs and the figure beside the policy file: ``(paths, curve, runs)``."""
    import json

    import pandas as pd

    from ..interop.training import heldout_judgement

    folder = Path(tf.output)
    paths = [out["policy"]]
    curve = pd.DataFrame(out["curve"])
    curve.to_csv(folder / "curve.csv", index=False)
    units = {"rollout": "-", "timesteps": "-", "simulated_seconds": "s", "heldout_objective": "-", "failed": "-"}
    (folder / "curve.units.json").write_text(json.dumps(units, indent=1) + "\n")
    paths.append(folder / "curve.csv")
    _, _, runs = heldout_judgement(replace(tf.tuning, information=information), out["mlp"], tf.settings.name,
                                   metrics=HELDOUT_METRICS)
    runs.insert(2, "information", information)
    runs.to_csv(folder / "heldout.csv", index=False)
    paths.append(folder / "heldout.csv")
    if figures:
        from ..interop.trainpage import learning_curve_figure

        paths.append(learning_curve_figure(curve, folder / f"learning_curve.{fmt}", tf.settings.name))
    return paths, curve, runs

"""``crane train CONFIG.toml``: train a learned controller (PPO or SAC) on the tuner's training draws.

The file is validated whole first (:func:`studies.interop.training.load_train_file`): a bad
file is one line on stderr, exit status 2, and no output folder. Then the training runs to its
budget (simulated closed-loop seconds), resuming from the last checkpoint in the output
folder, with a progress bar on stderr; the folder gets

- ``policy.toml`` + ``policy.safetensors``: the trained policy as a policy file
  (``crane compare --gains results/train/<name>/policy.toml``),
- ``curve.csv`` (+ ``curve.units.json``) and ``learning_curve.<format>``: the held-out
  objective against the simulated seconds of experience,
- ``heldout.csv`` (+ units): the trained policy's held-out runs (every metric, compute time per step),
- ``checkpoint.json`` + ``checkpoint-<rollout>.safetensors``: what a restart resumes from.

Needs the ``rl`` extra (``pip install -e '.[rl]'``: Stable-Baselines3 and safetensors).
"""

from __future__ import annotations

import sys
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
                    "the held-out runs. See studies/interop/training.py or examples/train_paper.toml.")
    p.add_argument("config", metavar="CONFIG.toml", help="the training file")
    p.add_argument("--output", default=None, metavar="DIR",
                   help="output folder (default: the file's [train] output, else results/train/<name>)")
    p.add_argument("--workers", type=int_in(1, 256), default=1,
                   help="torch threads (default 1: the training is then bit-reproducible)")
    p.add_argument("--check", action="store_true", help="validate the file, print the plan, run nothing")
    p.add_argument("--format", choices=FIGURE_FORMATS, default="png", help="figure format (default png)")
    p.add_argument("--no-figures", action="store_true", help="skip the learning-curve figure")
    p.add_argument("--quiet", action="store_true", help="no progress bar or lines")
    p.set_defaults(func=_cmd_train)


def _err(msg: str) -> int:
    print(f"crane train: error: {msg}", file=sys.stderr)
    return 2


def _cmd_train(args) -> int:
    from dataclasses import replace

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
          f"torch threads {args.workers}; output {tf.output} (config {tf.config_hash[:12]})", flush=True)
    if args.check:
        return 0
    require_extra("stable_baselines3", "rl", "crane train")
    require_extra("safetensors", "rl", "crane train")
    from ..interop.training import train

    try:
        out = train(tf, workers=args.workers, progress=not args.quiet,
                    log=None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True)))
    except TrainFileError as exc:  # a checkpoint of another configuration, an edited one
        return _err(str(exc))
    written = _write(tf, out, fmt=args.format, figures=not args.no_figures)
    first, last = out["curve"][0], out["curve"][-1]
    print(f"held-out objective: {first['heldout_objective']:.6g} untrained -> {last['heldout_objective']:.6g} "
          f"after {last['simulated_seconds']:g} simulated s")
    print(f"this run: {out['wall_seconds']:.1f} s ({out['learn_seconds']:.1f} s training: "
          f"{out['steps_per_second']:.0f} steps/s with the updates, {out['env_steps_per_second']:.0f} steps/s inside "
          f"the vector environment; {out['evaluation_seconds']:.1f} s held-out evaluations)")
    for path in written:
        print(f"  wrote {path}")
    return 0


def _write(tf, out, *, fmt: str, figures: bool) -> list:
    """The curve, the held-out runs and the figure beside the policy file."""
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
    _, _, runs = heldout_judgement(tf.tuning, out["mlp"], tf.settings.name,
                                   metrics=("mse", "chattering_energy", "saturation_fraction", "compute_time_mean",
                                            "compute_time_max"))
    runs.to_csv(folder / "heldout.csv", index=False)
    paths.append(folder / "heldout.csv")
    if figures:
        from ..interop.trainpage import learning_curve_figure

        paths.append(learning_curve_figure(curve, folder / f"learning_curve.{fmt}", tf.settings.name))
    return paths

"""Benchmark: a fair-comparison tuning of the five cheap controllers on the local process pool.

Five controllers (PID, LQR, HSMC, NN-SMC, proposed) x ``--trials`` TPE trials x ``--draws``
training draws of the random-disturbance step (20 s): by default 5 x 60 x 20 = 6000 closed
loops, one Optuna study per controller, the studies spread over ``--workers`` processes, the
trials stored in SQLite. The script prints

- the baseline, measured first in this process: the same controllers' campaigns of ``--draws``
  draws through :func:`studies.run.pipeline.execute_campaign` with the default gains (no
  Optuna), seconds per closed loop per core;
- the tuning's wall time, closed loops per second, and its ratio to the ideal
  ``baseline x loops / workers`` (1.0 = Optuna, SQLite and the process pool cost nothing);
- the load average before and after (the machine may be shared: read the ratio with it).

Usage::

    python benchmarks/bench_tune.py [--trials 60] [--draws 20] [--workers 2]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from studies.tuning import run_tuning  # noqa: E402
from studies.experiment import ControllerSpec, ParameterRange  # noqa: E402
from studies.tuning import DrawSpec, Tuning  # noqa: E402
from studies.run import LocalExecutor  # noqa: E402
from studies.run import execute_campaign  # noqa: E402

CONTROLLERS = ("pid", "lqr", "hsmc", "nnsmc", "proposed")
PARAMETERS = (ParameterRange(name="C_a", low=0.6, high=1.0), ParameterRange(name="C_d", low=0.6, high=1.0),
              ParameterRange(name="m_r", low=40.0, high=60.0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline-repeats", type=int, default=2)
    args = ap.parse_args()
    tuning = Tuning(name="bench", controllers=CONTROLLERS,
                    training=DrawSpec(scenarios=("random",), draws=args.draws, seed=1, parameters=PARAMETERS),
                    heldout=DrawSpec(scenarios=("random", "low"), draws=2, seed=2, parameters=PARAMETERS),
                    trials=args.trials)
    load0 = os.getloadavg()
    # baseline: the same closed loops without Optuna, serially in this process (after a warm-up)
    per_loop = {}
    for c in CONTROLLERS:
        campaign = tuning.training.campaign("base", (ControllerSpec(c),), tuning.objective.metrics)
        execute_campaign(campaign)  # warm-up: imports, compiled plant, torch
        start = time.perf_counter()
        for _ in range(args.baseline_repeats):
            execute_campaign(campaign)
        per_loop[c] = (time.perf_counter() - start) / (args.baseline_repeats * tuning.training.n_runs)
    loops = len(CONTROLLERS) * args.trials * tuning.training.n_runs
    ideal = sum(per_loop.values()) * args.trials * tuning.training.n_runs / args.workers
    print("baseline (execute_campaign, default gains, 1 core): "
          + ", ".join(f"{c} {1e3 * v:.1f} ms" for c, v in per_loop.items()) + " per 20-s closed loop")
    with tempfile.TemporaryDirectory() as folder, LocalExecutor(args.workers) as executor:
        start = time.perf_counter()
        result = run_tuning(tuning, folder, executor=executor, heldout=False)
        wall = time.perf_counter() - start
    done = int(result.evaluations().sum())
    assert done == loops, (done, loops)
    load1 = os.getloadavg()
    print(f"tuning: {len(CONTROLLERS)} controllers x {args.trials} trials x {tuning.training.n_runs} draws = "
          f"{loops} closed loops in {wall:.1f} s on {args.workers} workers: {loops / wall:.0f} evaluations/s "
          f"(target: 6000 in <= 30 s = 200/s)")
    print(f"ratio to the ideal (baseline / workers, {ideal:.1f} s): {wall / ideal:.2f}")
    times = result.summary["study_times"]
    print("wall time of each study in its worker: " + ", ".join(f"{c} {t:.1f} s" for (c, _, _), t in times.items())
          + f" (sum {sum(times.values()):.1f} s)")
    print(f"load average (1, 5, 15 min): before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, "
          f"after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()

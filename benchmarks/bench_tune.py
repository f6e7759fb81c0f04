"""Benchmark: a fair-comparison tuning of the five cheap controllers on the local process pool.

Five controllers (PID, LQR, HSMC, NN-SMC, proposed) x ``--trials`` TPE trials x ``--draws``
training draws of the random-disturbance step (20 s): by default 5 x 60 x 20 = 6000 closed
loops, one Optuna study per controller, each in its journal file (the default storage), on
``--workers`` processes, each worker taking the next trial of whichever study is free (the
layout of ``crane tune``: the trials are those of a serial run). The runs are repeated
``--rounds`` times in this process. For each run the script prints

- the wall time and closed loops per second;
- the **ratio to the ideal**: wall time / (simulation time / workers), where the simulation
  time is what the workers spent evaluating trials (closed loops, their set-up and summaries,
  timed around each evaluation inside the worker: the very trials of this run). 1.0 = Optuna,
  the storage, the pool and imbalance cost nothing;
- **Optuna's share**: of the workers' time in the studies, what is not evaluating trials
  (Optuna's sampler and storage, the seals, the scheduling);
- **idle**: 1 - (worker-seconds in studies) / (workers x wall): spawning the workers, their
  start-up (of which reading the tuning, importing Optuna and checking the compiled TPE draw
  is printed), waiting for a free study, and this process's work outside the pool (creating
  the studies; checking every seal and reading the trials' table after it: its seconds are
  printed);
- the same in CPU seconds of the workers' processes (robust to a loaded machine, where a
  worker gets less than its core; a compiler they run is not counted): Optuna's share of
  the CPU in the studies, and that CPU as a share of workers x wall;
- the ratio to a second, independent ideal: the same controllers' campaigns with the default
  gains through :func:`studies.run.execute_campaign`, measured first, serially in this process
  (tuned gains cost more or less than the defaults: read it beside the first);
- the machine, its load average before and after, and the thread settings.

Usage::

    python benchmarks/bench_tune.py [--trials 60] [--draws 20] [--workers 2] [--rounds 1]
"""

from __future__ import annotations

import _common  # noqa: F401  (thread limits before numpy)

import argparse  # noqa: E402
import contextlib  # noqa: E402
import os  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from _common import load, machine_line  # noqa: E402
from studies.experiment import ControllerSpec, ParameterRange  # noqa: E402
from studies.run import LocalExecutor, execute_campaign  # noqa: E402
from studies.tuning import DrawSpec, Tuning, run_tuning  # noqa: E402

CONTROLLERS = ("pid", "lqr", "hsmc", "nnsmc", "proposed")
PARAMETERS = (ParameterRange(name="C_a", low=0.6, high=1.0), ParameterRange(name="C_d", low=0.6, high=1.0),
              ParameterRange(name="m_r", low=40.0, high=60.0))


def bench_tuning(trials: int, draws: int) -> Tuning:
    """The benchmark's tuning: :data:`CONTROLLERS`, ``trials`` TPE trials of ``draws`` training draws."""
    return Tuning(name="bench", controllers=CONTROLLERS,
                  training=DrawSpec(scenarios=("random",), draws=draws, seed=1, parameters=PARAMETERS),
                  heldout=DrawSpec(scenarios=("random", "low"), draws=2, seed=2, parameters=PARAMETERS),
                  trials=trials)


@contextlib.contextmanager
def tpe_settings(candidates: int = 24, startup: int = 10):
    """Within the block, every TPE sampler a tuning makes has ``n_ei_candidates = candidates`` and
    ``n_startup_trials = startup`` (the tuning's own: 24 and 10): other trials, for measuring
    what a cheaper setting saves and costs. TPESampler's own attributes (it has no setters)."""
    from studies.tuning import trials

    make = trials.make_sampler

    def make_sampler(kind, seed, *, population=10):
        sampler = make(kind, seed, population=population)
        sampler._n_ei_candidates, sampler._n_startup_trials = candidates, startup
        return sampler

    trials.make_sampler = make_sampler
    try:
        yield
    finally:
        trials.make_sampler = make


def _baseline(tuning: Tuning, repeats: int) -> dict:
    """Seconds per closed loop of each controller's default gains (execute_campaign, serial, here)."""
    per_loop = {}
    for c in CONTROLLERS:
        campaign = tuning.training.campaign("base", (ControllerSpec(c),), tuning.objective.metrics)
        execute_campaign(campaign)  # warm-up: imports, compiled plant, torch
        start = time.perf_counter()
        for _ in range(repeats):
            execute_campaign(campaign)
        per_loop[c] = (time.perf_counter() - start) / (repeats * tuning.training.n_runs)
    return per_loop


def _run(tuning: Tuning, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as folder, LocalExecutor(workers) as executor:
        start = time.perf_counter()
        result = run_tuning(tuning, folder, executor=executor, heldout=False)
        wall = time.perf_counter() - start
    s = result.summary
    loops = int(result.evaluations().sum())
    planned = len(CONTROLLERS) * tuning.trials * tuning.training.n_runs
    if loops != planned:
        raise RuntimeError(f"{loops} closed loops stored, {planned} planned")
    in_studies = sum(s["study_times"].values())
    return {"wall": wall, "loops": loops, "eval": s["eval_time"], "in_studies": in_studies,
            "setup": s["worker_setup"], "tune": s["tune_time"], "studies": s["study_times"],
            "cpu": s["study_cpu"], "eval_cpu": s["eval_cpu"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=1, help="runs of the tuning")
    ap.add_argument("--baseline-repeats", type=int, default=2)
    args = ap.parse_args()
    tuning = bench_tuning(args.trials, args.draws)
    print(machine_line())
    load0 = os.getloadavg()
    per_loop = _baseline(tuning, args.baseline_repeats)
    n = tuning.training.n_runs
    ideal_default = sum(per_loop.values()) * args.trials * n / args.workers
    print("baseline (execute_campaign, default gains, 1 core): "
          + ", ".join(f"{c} {1e3 * v:.1f} ms" for c, v in per_loop.items()) + " per 20-s closed loop")
    print(f"tuning: {len(CONTROLLERS)} controllers x {args.trials} trials x {n} draws = "
          f"{len(CONTROLLERS) * args.trials * n} closed loops on {args.workers} workers (journal storage)")
    for r in range(args.rounds):
        before = load()
        m = _run(tuning, args.workers)
        ideal = m["eval"] / args.workers
        capacity = args.workers * m["wall"]
        print(f"  round {r + 1}: {m['wall']:.1f} s, {m['loops'] / m['wall']:.0f} closed loops/s; "
              f"ratio to ideal {m['wall'] / ideal:.2f} (simulation {m['eval']:.1f} s / {args.workers}); "
              f"Optuna's share {1 - m['eval'] / m['in_studies']:.1%}; "
              f"idle {1 - m['in_studies'] / capacity:.1%} (of it reading the tuning, importing Optuna and checking the draw "
              f"{m['setup'] / capacity:.1%}, outside the pool {m['wall'] - m['tune']:.1f} s); "
              f"ratio to the default-gains ideal {m['wall'] / ideal_default:.2f} ({ideal_default:.1f} s); "
              f"load {before:.2f} -> {load():.2f}")
        print(f"    CPU: evaluations {m['eval_cpu']:.1f} s of the workers' {m['cpu']:.1f} s in the studies "
              f"(Optuna's share in CPU {1 - m['eval_cpu'] / m['cpu']:.1%}); the workers' CPU in studies is "
              f"{m['cpu'] / capacity:.0%} of workers x wall")
        print("    worker-seconds per study: " + ", ".join(f"{job[0]} {t:.1f}" for job, t in m["studies"].items()))
    load1 = os.getloadavg()
    print(f"load average (1, 5, 15 min): before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, "
          f"after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()

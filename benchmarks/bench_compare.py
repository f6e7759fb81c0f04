"""Benchmark: `crane compare` wall time, and runs per second of a batch of PID runs.

Run: ``python benchmarks/bench_compare.py [--runs 1000]``. Prints

1. the wall time of ``crane compare`` (every available controller except NMPC, on all the
   paper's conditions, tables, figures and time series written), target < 60 s; and of the
   same study without writing anything (``run_study`` alone);
2. runs per second for a batch of PID runs (N = 4 modes, 20 s, the ``random`` disturbance),
   target >= 500 runs/s per core, against the baseline measured in the same process: the
   plant alone stepping the same batch with a constant input (the ratio is the cost of
   the controller, the measurement and the bookkeeping on top of the integration).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="PID runs in the batch (default 1000)")
    ap.add_argument("--no-compare", action="store_true", help="only the batch of PID runs")
    ap.add_argument("--repeats", type=int, default=3, help="each timing is the least CPU time of this many")
    args = ap.parse_args(argv)

    import numpy as np

    from studies.cli import main as crane
    from controllers import controller_names
    from studies.run import plant_for
    from studies.run import run_study
    from studies.experiment import PAPER_CONDITIONS, get_scenario
    from studies.run import closed_loop

    controllers = [c for c in controller_names(ablations=False) if c != "nmpc"]
    print(f"cores available: {os.cpu_count()}; controllers: {', '.join(controllers)}")
    run_study(controllers, ["none"], progress=False)  # warm-up: imports, compiled plant, designs

    if not args.no_compare:
        _compare(controllers, crane, run_study, PAPER_CONDITIONS)
    _pid_batch(args, closed_loop, run_study, get_scenario, np)
    return 0


def _compare(controllers, crane, run_study, PAPER_CONDITIONS):
    """Wall time of ``crane compare`` and of its study alone."""
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["compare", "--out", tmp, "--no-progress", "--controllers", *controllers]
        devnull = open(os.devnull, "w")
        old, sys.stdout = sys.stdout, devnull
        try:
            rc, wall, cpu = _timed(lambda: crane(argv))
        finally:
            sys.stdout = old
            devnull.close()
    n_runs = len(controllers) * len(PAPER_CONDITIONS)
    print(f"crane compare ({n_runs} runs, {len(PAPER_CONDITIONS)} conditions, tables + figures + series): "
          f"{wall:.2f} s wall, {cpu:.2f} s CPU (rc {rc}; target < 60 s)")
    _, wall_s, cpu_s = _timed(lambda: run_study(controllers, PAPER_CONDITIONS, progress=False))
    print(f"  of which the study alone (run_study, metrics included): {wall_s:.2f} s wall, {cpu_s:.2f} s CPU")


def _pid_batch(args, closed_loop, run_study, get_scenario, np):
    """A batch of PID runs: the plant alone, the closed loop, the metrics, the whole study."""
    from studies.metrics import evaluate
    from studies.run import plant_for

    sc = get_scenario("random")
    plant = plant_for(sc.plant, sc.dt)
    B, K = args.runs, sc.n_periods
    seeds = sc.run_seeds(B)
    F = sc.forcing(seeds, plant.n_sines)
    ref = sc.reference_array()
    from controllers import make_controller

    pid = make_controller("pid", design_params=sc.design_params, dt=sc.dt)

    def plant_only():
        X = np.zeros((B, plant.model.nx))
        u = np.full(B, 50.0)
        for k in range(K):
            X = plant.step(X, u, k * sc.dt, F[k])
        return X

    def closed():
        return closed_loop(plant, pid, reference=ref, forcing=F, seeds=seeds, params=sc.plant)

    def best(fn):  # the least CPU time over the repeats, taken in turn (a load burst hits all)
        return min((_timed(fn) for _ in range(args.repeats)), key=lambda o: o[2])

    _, w0, c0 = best(plant_only)
    res, w1, c1 = best(closed)
    assert len(res) == B and all(r.ok for r in res)
    _, w2, c2 = best(lambda: run_study(["pid"], [sc], n_seeds=B, progress=False))
    rows, w3, c3 = best(lambda: [evaluate(r) for r in res])
    print(f"batch of {B} PID runs, N = {plant.model.n_modes}, {sc.duration:g} s, {plant.substeps} {getattr(plant, 'method', 'rk4')} substeps/period:")
    print(f"  baseline, plant alone       : {w0:.2f} s wall, {c0:.2f} s CPU -> {B / c0:,.0f} runs/s per core")
    print(f"  closed loop (closed_loop)   : {w1:.2f} s wall, {c1:.2f} s CPU -> {B / c1:,.0f} runs/s per core "
          f"(x{c1 / c0:.2f} the baseline; target >= 500 runs/s per core)")
    print(f"  study (run_study + metrics) : {w2:.2f} s wall, {c2:.2f} s CPU -> {B / c2:,.0f} runs/s per core "
          f"(x{c2 / c0:.2f} the baseline)")
    print(f"  metrics, evaluate per run   : {c3:.3f} s CPU (x{c3 / c0:.3f} the baseline)")
    print(f"  closed loop + metrics       : x{(c1 + c3) / c0:.2f} the baseline (the pipeline's share; target x1.3)")
    print(f"  (load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores: a shared machine)")


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: the plant kernel through the campaign pipeline, and a paired campaign serially and on a pool.

**1000 PID runs on one core, old path against new** (``--stages``, the default): a campaign of
1000 PID runs (uncertain plants, N = 4 modes, the random-disturbance step, 20 s, chunks of
250) through four stages, each in this process with the old path (the plant and closed loop
before the kernel, from git: ``benchmarks/_baseline.py``) and the new one alternated:

1. the bare plant stepping the campaign's runs (their parameters and forcing),
2. their closed loops (``closed_loop`` with PID, no metrics),
3. the campaign (``run_chunk``: closed loops, metrics, rows) with the set-up cached,
4. the same with the set-up (draws, parameter vectors, matrix exponentials, kernel
   constants) done again before each timing.

It prints runs per second per core (CPU time) and the ratios (targets: >= 4x with the set-up
cached, >= 2.5x with it).

**A paired campaign on a pool** (``--paired``): a 1000-run paired campaign (PID and the
proposed controller, 500 uncertain plants each) serially in this process, then on
:class:`studies.run.executors.LocalExecutor` over this machine's cores: runs per second,
speed-up, parallel efficiency and whether both gave the same bits.

With ``--nmpc-runs R`` it then runs an NMPC campaign of ``R`` runs (20 s each, uncertain
plants, NMPC gains from ``--nmpc-gains``, by default the converged SQP compiled by JIT) on
the local executor and prints its wall time and runs per second.

Usage::

    python benchmarks/bench_campaign.py [--repeats 3] [--baseline REV] [--paired]
                                        [--draws 500] [--chunk-size 50] [--workers N]
                                        [--integrator etdrk4|rk4] [--nmpc-runs 200]
                                        [--nmpc-gains '{"solver": {"rti": true, "jit": true}}']
"""

from __future__ import annotations

import os

# One BLAS thread in this process too, before numpy loads: the serial baseline then runs
# like one pool worker (LocalExecutor spawns its workers with these set to 1).
import _common  # noqa: F401

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from studies.experiment import Campaign  # noqa: E402
from studies.experiment import ControllerSpec, ParameterRange  # noqa: E402
from studies.run.pipeline import execute_campaign, plan_jobs, run_chunk  # noqa: E402
from studies.run.executors import LocalExecutor, SerialExecutor, default_workers  # noqa: E402
from studies.run.store import ResultStore, rows_equal  # noqa: E402

PARAMETERS = (ParameterRange(name="C_a", low=0.6, high=1.0), ParameterRange(name="C_d", low=0.6, high=1.0),
              ParameterRange(name="EI", low=1.2e6, high=1.8e6, scale="log"),
              ParameterRange(name="m_r", low=40.0, high=60.0), ParameterRange(name="c", low=5.0, high=20.0))


def _campaign(controllers, draws, chunk_size, integrator, seed=2024, gains=None):
    return Campaign(name="bench", controllers=tuple(ControllerSpec(name=c, gains=(gains or {}).get(c, {}))
                                                    for c in controllers),
                    scenarios=("random",), parameters=PARAMETERS, draws=draws, seed=seed,
                    plant={"n_modes": 4}, duration=20.0, chunk_size=chunk_size, integrator=integrator,
                    metrics=("mse", "max_error", "chattering_energy"))


def _warm(_):
    """Import the heavy modules in a worker (what a long campaign pays once per worker)."""
    import torch  # noqa: F401  (imported by the proposed controller on first use: ~2 s)

    import controllers.proposed  # noqa: F401
    import studies.experiment.campaign  # noqa: F401

    time.sleep(0.3)  # keep this worker busy so the next warm-up item goes to another one
    return os.getpid()


def _burn(_):
    """A pure CPU-bound task (~0.1-0.2 s): what the machine gives a pool when the code is not the limit."""
    x = 0
    for i in range(3_000_000):
        x += i
    return x


def _machine_efficiency(ex, workers) -> float:
    """Parallel efficiency of :func:`_burn` through the same pool: the ceiling on this machine now."""
    n = 4 * workers
    t0 = time.perf_counter()
    for i in range(n // workers):
        _burn(i)
    t_serial = time.perf_counter() - t0
    t0 = time.perf_counter()
    list(ex.map_unordered(_burn, range(n)))
    t_pool = time.perf_counter() - t0
    return (t_serial * workers / t_pool) / workers


def _chunk_cpu(job):
    """``run_chunk`` plus the CPU time [s] the worker spent on it."""
    t0 = time.process_time()
    rows = run_chunk(job)
    return rows, time.process_time() - t0


class _CpuCounting:
    """Wraps an executor: maps ``run_chunk`` as :func:`_chunk_cpu` and sums the workers' CPU time."""

    def __init__(self, inner):
        self.inner, self.kind, self.cpu = inner, inner.kind, 0.0

    def map_unordered(self, fn, items):
        assert fn is run_chunk
        for i, (rows, cpu) in self.inner.map_unordered(_chunk_cpu, items):
            self.cpu += cpu
            yield i, rows


def _timed(campaign, executor, folder):
    store = ResultStore(folder, config=campaign.resolved_config(), plan=campaign.chunks(), name=campaign.name)
    counting = _CpuCounting(executor)
    t0 = time.perf_counter()
    summary = execute_campaign(campaign, store=store, executor=counting).summary
    return time.perf_counter() - t0, counting.cpu, summary, store.rows()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=500, help="draws per controller (runs = 2 x draws)")
    ap.add_argument("--chunk-size", type=int, default=50)
    ap.add_argument("--workers", type=int, default=default_workers())
    ap.add_argument("--integrator", choices=("etdrk4", "rk4"), default="etdrk4")
    ap.add_argument("--nmpc-runs", type=int, default=0, help="runs of an NMPC campaign on the local executor")
    ap.add_argument("--nmpc-gains", default='{"solver": {"jit": true}}', help="NmpcOptions fields, JSON")
    ap.add_argument("--paired", action="store_true", help="also the paired campaign, serial and on the pool")
    ap.add_argument("--skip-stages", action="store_true", help="not the old/new comparison of the four stages")
    ap.add_argument("--repeats", type=int, default=3, help="timings of each stage and path")
    ap.add_argument("--baseline", default=None, help="git revision of the old path (default: before the kernel)")
    args = ap.parse_args(argv)
    print(_common.machine_line())
    if not args.skip_stages:
        _stages(args)
    if args.paired:
        _paired(args)
    if args.nmpc_runs:
        _nmpc(args)
    return 0


def _nmpc(args):
    """An NMPC campaign on the local executor: wall time and runs per second."""
    gains = json.loads(args.nmpc_gains)
    camp = _campaign(("nmpc",), args.nmpc_runs, max(1, min(args.chunk_size, args.nmpc_runs // (2 * args.workers))),
                     args.integrator, seed=11, gains={"nmpc": gains})
    with tempfile.TemporaryDirectory() as tmp, LocalExecutor(args.workers) as ex:
        # a first chunk builds (and with JIT compiles into the cache) the solver in each worker
        list(ex.map_unordered(_warm_nmpc, [json.dumps(gains)] * (2 * args.workers)))
        load = os.getloadavg()[0]
        wall, cpu, summary, _ = _timed(camp, ex, os.path.join(tmp, "nmpc"))
    print(f"NMPC campaign: {camp.n_runs} runs of 20 s ({gains}), {len(camp.chunks())} chunks, "
          f"{args.workers} workers: {wall:.1f} s wall, {camp.n_runs / wall:.2f} runs/s, worker CPU {cpu:.1f} s, "
          f"{summary['failed_runs']} failed; load average {load:.2f} before, {os.getloadavg()[0]:.2f} after "
          f"on {os.cpu_count()} cores (shared machine)")


def _warm_nmpc(gains_json):
    """Build the NMPC once in a worker (its JIT code then comes from the cache)."""
    from controllers import make_controller
    from studies.experiment.specs import build_gains

    make_controller("nmpc", gains=build_gains("nmpc", json.loads(gains_json)))
    time.sleep(0.3)
    return os.getpid()


def _paired(args):

    camp = _campaign(("pid", "proposed"), args.draws, args.chunk_size, args.integrator)
    print(f"campaign: {camp.n_runs} runs (pid + proposed, {args.draws} draws, N = 4, 20 s, random), "
          f"{len(camp.chunks())} chunks of {args.chunk_size} draws, integrator {args.integrator}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    _warm(None)  # the serial baseline gets the same warm start as the workers
    with tempfile.TemporaryDirectory() as tmp:
        # Serial baseline, in this process.
        with SerialExecutor() as ex:
            t_serial, cpu_serial, s_serial, rows_serial = _timed(camp, ex, os.path.join(tmp, "serial"))
        print(f"serial : {t_serial:7.2f} s  {camp.n_runs / t_serial:7.1f} runs/s  "
              f"CPU {cpu_serial:6.2f} s  ({s_serial['failed_runs']} failed runs)")

        with LocalExecutor(args.workers) as ex:
            t0 = time.perf_counter()
            pids = {pid for _, pid in ex.map_unordered(_warm, range(2 * args.workers))}
            t_start = time.perf_counter() - t0
            t_local, cpu_local, _, rows_local = _timed(camp, ex, os.path.join(tmp, "local"))
            machine = _machine_efficiency(ex, args.workers)
        speedup = t_serial / t_local
        print(f"local  : {t_local:7.2f} s  {camp.n_runs / t_local:7.1f} runs/s  CPU {cpu_local:6.2f} s "
              f"on {args.workers} workers ({len(pids)} warmed, start-up {t_start:.1f} s not counted)")
        print(f"speed-up {speedup:.2f}x, parallel efficiency {100 * speedup / args.workers:.0f} % "
              f"(target >= 80 %); same bits as serial: {rows_equal(rows_serial, rows_local)}")
        # Under contention the wall-clock efficiency measures the machine, not the code: the
        # CPU the workers needed against the serial CPU, and the CPU share they got.
        print(f"worker CPU / serial CPU {cpu_local / cpu_serial:.2f} (1.00 = no parallel overhead); "
              f"CPU share the workers got {cpu_local / (args.workers * t_local):.2f} of {args.workers} cores; "
              f"load average now {os.getloadavg()[0]:.2f}")
        print(f"machine check: a pure CPU-bound task gets {100 * machine:.0f} % parallel efficiency through "
              f"the same pool right now; the campaign reaches {100 * speedup / args.workers / machine:.0f} % of that")


def _stages(args):
    """1000 PID runs on one core through the four stages, the old path and the new alternated."""
    import numpy as np

    from _baseline import Baseline
    from controllers import make_controller
    from studies.run.batch import PLANTS
    from studies.run.simulation import closed_loop

    base = Baseline(args.baseline)
    camp = _campaign(("pid",), 1000, 250, args.integrator, seed=7)
    jobs = plan_jobs(camp)
    sc = camp.scenario(camp.chunks()[0].scenario)
    print(f"\n1000 PID runs on one core ({len(jobs)} chunks of 250, {args.integrator}, N = 4, 20 s, random); "
          f"old path: revision {base.revision[:12]}, new: the working tree; CPU time, median of {args.repeats}")

    def chunks(plants):  # each chunk's plant, parameter vectors (its set-up), drawn plants, forcing, seeds
        for c in jobs:
            plant = plants.get(c.scenario.plant, c.scenario.dt, method=c.integrator, substeps=c.substeps)
            params, seeds = list(c.params), list(c.seeds)
            yield plant, plant.prepare(params), params, c.scenario.forcing(seeds, plant.n_sines), seeds

    old_chunks, new_chunks = list(chunks(base.plants)), list(chunks(PLANTS))
    R, x0 = sc.reference_array(), None
    K = R.shape[0] - 1
    U = 150.0 * np.sin(np.linspace(0, 6, K))[:, None]

    def bare_old():
        for plant, P, _, F, _ in old_chunks:
            X = np.zeros((len(P), plant.model.nx))
            for k in range(K):
                X = plant.step(X, U[k] * np.ones(len(P)), k * sc.dt, F[k], P)

    bound = []
    for plant, P, _, F, _ in new_chunks:
        states = np.zeros((len(P), K + 1, plant.model.nx))
        by_k = states.transpose(1, 0, 2)
        bound.append(plant.bind(P, x=by_k, u=np.ascontiguousarray(np.broadcast_to(U, (K, len(P)))), forcing=F,
                                out=by_k[1:], outputs=np.zeros((K, len(P), 6))))

    def bare_new():
        for b in bound:
            for k in range(K):
                b.step(k, k * sc.dt)

    def loops(fn, chunk_list):
        def run():
            for plant, _, draws, F, seeds in chunk_list:
                fn(plant, make_controller("pid"), reference=R, forcing=F, x0=x0, seeds=seeds, params=draws)
        return run

    def campaign_old():
        with base.legacy_pipeline():
            for job in jobs:
                run_chunk(job)

    def campaign_new():
        for job in jobs:
            run_chunk(job)

    def clear(name):
        if not name.endswith("set-up"):
            return
        if name.startswith("old"):
            base.clear_set_up()
        else:
            plant = new_chunks[0][0]
            plant._setup_cache.clear()
            plant._local.__dict__.clear()

    variants = {"old bare plant": bare_old, "new bare plant": bare_new,
                "old closed_loop": loops(base.simulation.closed_loop, old_chunks),
                "new closed_loop": loops(closed_loop, new_chunks),
                "old campaign": campaign_old, "new campaign": campaign_new,
                "old campaign with set-up": campaign_old, "new campaign with set-up": campaign_new}
    for fn in variants.values():
        fn()  # warm: compiled code loaded, set-up cached
    stages = ("bare plant", "closed_loop", "campaign", "campaign with set-up")
    times = {}
    for stage in stages:
        pair = {f"old {stage}": variants[f"old {stage}"], f"new {stage}": variants[f"new {stage}"]}
        times.update(_common.alternated(pair, args.repeats, before=clear))
    targets = {"campaign": ">= 4x", "campaign with set-up": ">= 2.5x"}
    print(f"   {'stage':<22} {'old runs/s':>10} {'new runs/s':>10} {'new/old':>8}   (old, new CPU s)")
    for stage in stages:
        old, new = _common.median(times[f"old {stage}"]), _common.median(times[f"new {stage}"])
        note = f"  target {targets[stage]}" if stage in targets else ""
        print(f"   {stage:<22} {1000 / old:>10.0f} {1000 / new:>10.0f} {old / new:>7.2f}x   "
              f"({old:.2f}, {new:.2f}){note}")
    print(_common.machine_line())


if __name__ == "__main__":
    sys.exit(main())

"""Dask on loopback with real `dask scheduler` / `dask worker` processes (docs/cluster.md).

1. A fixed campaign on 1, 2 and 4 workers (one thread each): wall time, runs/s and efficiency
   (speed-up over 1 worker / workers). Each worker count gets a warm-up campaign first (imports,
   compiled plant loaded), so the timed one measures running, not starting; the worker counts
   are alternated ``--repeat`` times and the best of each is shown (the machine is shared).
2. The scheduler's memory (RSS of the `dask scheduler` process, sampled every 20 ms) and its
   task count while many items of a chunk's size run (a round trip each: slow, but the scheduler's view of a
   study of many chunks): bounded submission (:class:`studies.run.executors.DaskExecutor`,
   at most prefetch x threads in flight) against everything submitted at once (``Client.map``).

Usage::

    PYTHONPATH=. python benchmarks/bench_dask.py [--workers 1 2 4] [--draws 12] [--chunk-size 2] [--repeat 2] [--many 1000 4000]

Prints the load average; on a machine with fewer cores than workers the efficiency is bounded by
cores / workers.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studies.experiment import Campaign, ControllerSpec, ParameterRange  # noqa: E402
from studies.run.executors import DaskExecutor  # noqa: E402
from studies.run.pipeline import execute_campaign  # noqa: E402

#: Bytes of a pickled chunk of :func:`campaign` (4 runs): the payload each item of the memory measurement carries.
CHUNK_BYTES = 1735

ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
       "MKL_NUM_THREADS": "1"}


def campaign(draws: int, seed: int = 3, chunk_size: int = 2) -> Campaign:
    return Campaign(name="bench-dask", controllers=(ControllerSpec(name="pid"), ControllerSpec(name="proposed")),
                    scenarios=("random", "low"), draws=draws, seed=seed, plant={"n_modes": 2}, duration=10.0,
                    chunk_size=chunk_size, parameters=(ParameterRange(name="C_a", low=0.6, high=1.0),),
                    metrics=("mse", "chattering_energy"))


def start_scheduler(folder: Path):
    file = folder / "scheduler.json"
    proc = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                             "--port", "0", "--no-dashboard", "--scheduler-file", str(file)], env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not file.exists():
        time.sleep(0.1)
    time.sleep(0.3)
    return proc, file


def start_workers(file: Path, n: int) -> list:
    return [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(file),
                              "--nthreads", "1", "--no-dashboard"], env=ENV,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(n)]


def stop(procs) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        p.wait()


def wait_for_workers(client, n: int) -> None:
    while len(client.scheduler_info(n_workers=-1)["workers"]) != n:
        time.sleep(0.1)


def scaling(file: Path, address: str, counts, draws: int, repeat: int, chunk_size: int = 2) -> None:
    from distributed import Client

    c = campaign(draws, chunk_size=chunk_size)
    print(f"fixed campaign: {c.n_runs} runs in {len(c.chunks())} chunks, duration 10 s, n_modes 2; "
          f"worker counts alternated {repeat} times, the best of each shown")
    walls: dict = {n: [] for n in counts}
    for _ in range(repeat):  # alternated: a change of the machine's load falls on every count alike
        for n in counts:
            workers = start_workers(file, n)
            try:
                with Client(address) as client:
                    wait_for_workers(client, n)
                    ex = DaskExecutor(client=client)
                    execute_campaign(campaign(n, seed=99), executor=ex)  # warm-up: every worker imports and loads
                    t = time.perf_counter()
                    result = execute_campaign(c, executor=ex)
                    walls[n].append(time.perf_counter() - t)
                    assert result.summary["runs_run"] == c.n_runs
            finally:
                stop(workers)
            print(f"    {n} worker(s): {walls[n][-1]:6.1f} s   (load {os.getloadavg()[0]:.1f})", flush=True)
    base = c.n_runs / min(walls[counts[0]])
    for n in counts:
        rate = c.n_runs / min(walls[n])
        print(f"  {n} worker(s): best {min(walls[n]):6.1f} s, {rate:5.2f} runs/s, speed-up {rate / base:4.2f}, "
              f"efficiency {rate / base / n:4.2f}")


def memory(file: Path, address: str, scheduler_pid: int, sizes) -> None:
    from distributed import Client, as_completed

    proc = psutil.Process(scheduler_pid)
    workers = start_workers(file, 2)
    try:
        with Client(address) as client:
            wait_for_workers(client, 2)
            for many, mode in ((m, mode) for m in sizes for mode in ("bounded", "all at once")):
                time.sleep(1.0)
                before = proc.memory_info().rss
                peak = [before, 0]
                stop_flag = threading.Event()

                def sample():
                    while not stop_flag.is_set():
                        peak[0] = max(peak[0], proc.memory_info().rss)
                        time.sleep(0.02)

                def tasks():
                    while not stop_flag.is_set():
                        peak[1] = max(peak[1], client.run_on_scheduler(_n_tasks))
                        time.sleep(0.2)

                threads = [threading.Thread(target=f, daemon=True) for f in (sample, tasks)]
                for th in threads:
                    th.start()
                t = time.perf_counter()
                items = (bytes(CHUNK_BYTES) for _ in range(many))  # a pickled chunk's size, built as consumed
                if mode == "bounded":
                    n = sum(1 for _ in DaskExecutor(client=client).map_unordered(len, items))
                else:
                    futures = client.map(len, list(items), pure=False)
                    n = sum(1 for _ in as_completed(futures))
                    del futures
                wall = time.perf_counter() - t
                stop_flag.set()
                for th in threads:
                    th.join()
                print(f"  {mode:>11}: {n:6d} items in {wall:5.1f} s; scheduler RSS {before / 2**20:.0f} MiB before, "
                      f"peak {peak[0] / 2**20:.0f} MiB (+{(peak[0] - before) / 2**20:.0f}); peak tasks {peak[1]}"
                      f"   (load {os.getloadavg()[0]:.1f})", flush=True)
    finally:
        stop(workers)


def _n_tasks(dask_scheduler=None) -> int:
    return len(dask_scheduler.tasks)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--draws", type=int, default=12)
    ap.add_argument("--chunk-size", type=int, default=2, help="draws per chunk of the timed campaign")
    ap.add_argument("--repeat", type=int, default=2, help="rounds over the worker counts (the best of each is shown)")
    ap.add_argument("--many", type=int, nargs="*", default=[1000, 4000],
                    help="item counts of the memory measurement (none: skip)")
    args = ap.parse_args()
    print(f"cores {os.cpu_count()}, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        scheduler, file = start_scheduler(Path(tmp))
        try:
            import json

            address = json.loads(file.read_text())["address"]
            if args.workers:
                scaling(file, address, args.workers, args.draws, args.repeat, args.chunk_size)
            if args.many:
                print(f"scheduler memory, items of {CHUNK_BYTES} B (a pickled chunk's size, `len` on 2 workers):")
                memory(file, address, scheduler.pid, args.many)
        finally:
            stop([scheduler])
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()

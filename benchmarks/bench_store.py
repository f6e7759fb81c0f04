"""Campaign stores at 10^4..10^6 runs: Parquet chunks with the verified index against the JSON store.

Synthetic rows of a real campaign's width (``tests/store_files.synthetic_rows``: the 21 fields
of ``examples/paper_claims.toml``, 250 runs a chunk, the default ``chunk_size`` of 50 draws x 5
controllers) are written, alternated at each size, by

- ``json``: the store of commit ``BASE`` (one JSON document per chunk, every chunk verified at
  every start-up, ``table()`` re-reading and re-verifying every chunk), loaded from git;
- ``parquet``: :class:`studies.run.store.ResultStore` (Parquet chunks, the index of verified
  chunks, ``table(columns=...)``).

Each step runs in a fresh process, so its CPU (``process_time``) and peak memory (the rise of
``ru_maxrss`` over the process after its imports) are its own:

- ``write``: every chunk written by ``write_chunk`` (atomic, fsync-ed), the folder's size after;
- ``open``: a writing store opened on the complete folder (a resume with nothing left to run);
- ``open-cold`` (parquet only): the same with the index removed (a copied folder: every chunk verified);
- ``resume``: the last 2 % of the chunk files removed (at least one), a writing store opened and
  those chunks written again (rows made before the clock starts);
- ``column``: the ``mse`` column (json: ``table()["mse"]``, it has no column selection);
- ``table``: the whole runs table;
- ``statistics`` (once: it does not depend on the format): the judgement's statistics of the
  ``mse`` column with the default settings, ``compare_controllers`` and ``compare_effects``
  against ``pid`` per scenario (4 scenarios, 4 comparisons each, ``runs / 20`` pairs each),
  on the columns read from the Parquet store. The previous statistics path (``O(n^2)``) is
  timed against this one by ``benchmarks/bench_statistics.py``.

Prints one line per size and step with both formats and their ratio, and the load average.

``--plan`` measures instead what a campaign at the cap keeps in memory besides its runs table:
the chunk plan of ``examples/paper_claims.toml`` (5 controllers x 4 scenarios) with
``MAX_DRAWS`` draws and chunks of 50 draws (CPU and the rise of ``ru_maxrss``).

    python benchmarks/bench_store.py [--sizes 1e4,1e5,1e6] [--tmp DIR]
    python benchmarks/bench_store.py --plan
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]
BASE = "556bb4a"  # main before Parquet chunks
RUNS_PER_CHUNK = 250
CONFIG = {"name": "bench-store"}


def _old_store():
    """The store module of commit BASE, as ``studies.run._store_base``."""
    from _baseline import load_module

    return load_module("studies.run._store_base", "studies.run", BASE, "studies/run/store.py")


def _step(fmt: str, step: str, folder: Path, n_chunks: int) -> dict:
    """One step in this process: CPU [s], wall [s], peak memory rise [MiB], and what it saw."""
    import pandas  # noqa: F401  (imported before the baseline: every step needs it)
    import pyarrow.parquet  # noqa: F401

    from store_files import RUNS_PER_CHUNK as per_chunk, synthetic_rows

    assert per_chunk == RUNS_PER_CHUNK
    module = _old_store() if fmt == "json" else __import__("studies.run.store", fromlist=["ResultStore"])
    store_cls = module.ResultStore
    redo = _resumed(n_chunks) if step == "resume" else range(n_chunks) if step == "write" else ()
    rows = {c: synthetic_rows(c) for c in redo}
    if step == "open-cold":
        (folder / "verified-chunks.jsonl").unlink(missing_ok=True)
    if step == "resume":
        for c in redo:
            next((folder / "chunks").glob(f"chunk-{c:06d}.*")).unlink()
    if step == "statistics":
        from studies.analysis.statistics import compare_controllers, compare_effects
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    cpu, wall = time.process_time(), time.perf_counter()
    seen = {}
    if step == "write":
        with store_cls(folder, config=CONFIG, n_chunks=n_chunks, name="bench") as store:
            for c in range(n_chunks):
                store.write_chunk(c, rows[c])
    elif step in ("open", "open-cold"):
        with store_cls(folder, config=CONFIG, n_chunks=n_chunks, name="bench") as store:
            seen = {"chunks": len(store.completed()), "quarantined": len(store.quarantined)}
    elif step == "resume":
        with store_cls(folder, config=CONFIG, n_chunks=n_chunks, name="bench") as store:
            todo = set(range(n_chunks)) - store.completed()
            if todo != set(redo) or store.quarantined:
                raise SystemExit(f"resume: {len(todo)} chunks to run, {len(redo)} removed")
            for c in redo:
                store.write_chunk(c, rows[c])
    elif step == "statistics":
        store = store_cls(folder, config=CONFIG, n_chunks=n_chunks, name="bench", readonly=True)
        table = store.table(columns=["scenario", "controller", "draw", "mse"])
        start = time.process_time()
        comparisons = compare_controllers(table, metrics=["mse"], baseline="pid")
        effects = compare_effects(table, metrics=["mse"], baseline="pid")
        seen = {"runs": len(table), "comparisons": len(comparisons), "effects": len(effects),
                "pairs": int(comparisons["n"].max()), "resamples": sorted({int(r) for r in comparisons["resamples"]}),
                "stats_cpu": time.process_time() - start}
    elif step == "column":
        store = store_cls(folder, config=CONFIG, n_chunks=n_chunks, name="bench", readonly=True)
        start = time.process_time(), time.perf_counter()
        column = store.table()["mse"] if fmt == "json" else store.table(columns=["mse"])["mse"]
        seen = {"runs": len(column), "read_cpu": time.process_time() - start[0],
                "read_wall": time.perf_counter() - start[1]}
    elif step == "table":
        store = store_cls(folder, config=CONFIG, n_chunks=n_chunks, name="bench", readonly=True)
        start = time.process_time(), time.perf_counter()
        seen = {"runs": len(store.table()), "read_cpu": time.process_time() - start[0],
                "read_wall": time.perf_counter() - start[1]}
    out = {"cpu": time.process_time() - cpu, "wall": time.perf_counter() - wall,
           "peak_mib": (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024, **seen}
    if step == "write":
        out["bytes"] = sum(p.stat().st_size for p in (folder / "chunks").iterdir())
    return out


def _plan_at_the_cap() -> None:
    from dataclasses import replace

    from studies.experiment import MAX_DRAWS
    from studies.experiment.studyfile import load_study_file

    campaign = replace(load_study_file(ROOT / "examples" / "paper_claims.toml").campaign, draws=MAX_DRAWS,
                       chunk_size=50)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    cpu = time.process_time()
    plan = campaign.chunks()
    cpu = time.process_time() - cpu
    rise = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024
    print(f"plan of examples/paper_claims.toml at MAX_DRAWS = {MAX_DRAWS:,}: {campaign.n_runs:,} runs in {len(plan):,} "
          f"chunks, {cpu:.1f} s CPU, peak memory +{rise:.0f} MiB; load average {os.getloadavg()[0]:.1f}")


def _resumed(n_chunks: int) -> range:
    """The chunks the ``resume`` step removes and writes again: the last 2 %, at least one."""
    return range(n_chunks - max(1, n_chunks // 50), n_chunks)


def _run(fmt: str, step: str, folder: Path, n_chunks: int) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--step", step, "--format", fmt, "--folder", str(folder),
                           "--chunks", str(n_chunks)], capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"{fmt} {step}: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1e4,1e5,1e6", help="runs, comma-separated")
    ap.add_argument("--tmp", default=None, help="folder for the stores (default: the system's temporary folder)")
    ap.add_argument("--plan", action="store_true", help="the memory of a campaign's plan at MAX_DRAWS instead")
    ap.add_argument("--step", help=argparse.SUPPRESS)
    ap.add_argument("--format", help=argparse.SUPPRESS)
    ap.add_argument("--folder", help=argparse.SUPPRESS)
    ap.add_argument("--chunks", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.step:
        print(json.dumps(_step(args.format, args.step, Path(args.folder), args.chunks)))
        return

    from _common import machine_line

    print(machine_line(), flush=True)
    if args.plan:
        _plan_at_the_cap()
        return
    print("runs | step | json CPU [s] (wall) | parquet CPU [s] (wall) | json/parquet CPU | peak MiB json/parquet | "
          "load", flush=True)
    for size in (int(float(s)) for s in args.sizes.split(",")):
        n_chunks = max(1, size // RUNS_PER_CHUNK)
        with tempfile.TemporaryDirectory(dir=args.tmp) as tmp:
            res = {}
            for step in ("write", "open", "open-cold", "resume", "column", "table", "statistics"):
                for fmt in ("json", "parquet"):  # alternated: the same load for both
                    if step in ("open-cold", "statistics") and fmt == "json":
                        continue
                    res[fmt, step] = _run(fmt, step, Path(tmp) / fmt, n_chunks)
                j, p = res.get(("json", step)), res[("parquet", step)]
                load = os.getloadavg()[0]
                if j is None:
                    print(f"{size:.0e} | {step} | - | {p['cpu']:.3f} ({p['wall']:.3f}) | - | -/{p['peak_mib']:.0f} | "
                          f"{load:.1f}", flush=True)
                else:
                    print(f"{size:.0e} | {step} | {j['cpu']:.3f} ({j['wall']:.3f}) | {p['cpu']:.3f} ({p['wall']:.3f}) | "
                          f"{j['cpu'] / max(p['cpu'], 1e-9):.1f} | {j['peak_mib']:.0f}/{p['peak_mib']:.0f} | {load:.1f}",
                          flush=True)
                if step == "write":
                    print(f"{size:.0e} | size | {j['bytes'] / 2**20:.1f} MiB ({j['bytes'] / size:.0f} B/run) | "
                          f"{p['bytes'] / 2**20:.1f} MiB ({p['bytes'] / size:.0f} B/run) | "
                          f"{j['bytes'] / p['bytes']:.1f} | - | {load:.1f}", flush=True)
                if step == "statistics":
                    print(f"    statistics: {p['stats_cpu']:.3f} s CPU for {p['comparisons']} comparisons and "
                          f"{p['effects']} effects of {p['pairs']:,} pairs each, resamples {p['resamples']}, "
                          f"{p['runs']:,} runs", flush=True)
                for fmt in ("json", "parquet"):
                    r = res.get((fmt, step))
                    if r and "read_cpu" in r:
                        print(f"    {fmt} {step}: the read alone {r['read_cpu']:.3f} s CPU ({r['read_wall']:.3f} s wall)",
                              flush=True)


if __name__ == "__main__":
    main()

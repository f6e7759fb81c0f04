"""CPU cost of verifying stored results by key and by plan, against the store before it.

A 1000-run campaign (pid and lqr, 500 draws, chunks of 10 draws: 50 chunks of 20 runs) is
simulated once; then, alternated in this process, its chunks are written, the folder reopened
(every chunk verified, as a resume does) and the table read, by

- ``keyed``: :class:`studies.run.store.ResultStore` with the plan (HMAC under the user's key,
  every row checked against the plan, plus :func:`~studies.run.store.check_rows` of every
  chunk as :func:`~studies.run.pipeline.execute_campaign` does before storing);
- ``unkeyed``: the store of commit ``BASE`` (an unkeyed SHA-256, no plan check), loaded from git.

Prints the CPU time (``time.process_time``) of each, their ratio, and the ratio of the whole
campaign (the simulation plus the keyed store, against the simulation plus the old one).

    python benchmarks/bench_store_checks.py [--rounds 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
BASE = "0279463"


def _old_store():
    """The store module of commit BASE, as ``studies.run._store_base``."""
    from _baseline import load_module

    return load_module("studies.run._store_base", "studies.run", BASE, "studies/run/store.py")


def _cycle(make, chunks, check=None, plan=None):
    """Write every chunk, reopen (verifying all) and read the table; CPU seconds."""
    with tempfile.TemporaryDirectory() as tmp:
        start = time.process_time()
        with make(Path(tmp) / "out") as store:
            for i, rows in chunks.items():
                if check is not None:
                    check(plan[i], rows)
                store.write_chunk(i, rows)
        with make(Path(tmp) / "out") as store:
            assert not store.quarantined
            n = len(store.table())
        cpu = time.process_time() - start
    assert n == sum(len(r) for r in chunks.values())
    return cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()

    from studies.experiment import Campaign, ControllerSpec, ParameterRange
    from studies.run import execute_campaign
    from studies.run.store import ResultStore, check_rows

    c = Campaign(name="bench-store", controllers=(ControllerSpec(name="pid"), ControllerSpec(name="lqr")),
                 scenarios=("random",), parameters=(ParameterRange(name="C_d", low=0.6, high=1.0),),
                 draws=500, seed=1, plant={"n_modes": 2}, duration=2.0, chunk_size=10)
    assert c.n_runs == 1000
    plan = c.chunks()
    start = time.process_time()
    result = execute_campaign(c)
    simulate = time.process_time() - start
    runs = result.runs.drop(columns=["campaign", "config_hash"])
    chunks = {i: [{k: (v.item() if hasattr(v, "item") else v) for k, v in r.items()}
                  for r in runs[runs["chunk"] == i].to_dict("records")] for i in range(len(plan))}
    config = c.resolved_config()
    old = _old_store()
    keyed = lambda folder: ResultStore(folder, config=config, plan=plan, name=c.name)  # noqa: E731
    unkeyed = lambda folder: old.ResultStore(folder, config=config, n_chunks=len(plan), name=c.name)  # noqa: E731
    new_t, old_t = [], []
    for _ in range(args.rounds):  # alternated: the machine's load falls on both alike
        new_t.append(_cycle(keyed, chunks, check_rows, plan))
        old_t.append(_cycle(unkeyed, chunks))
    new_m, old_m = sorted(new_t)[len(new_t) // 2], sorted(old_t)[len(old_t) // 2]
    print(f"load average {os.getloadavg()[0]:.2f}; {c.n_runs} runs in {len(plan)} chunks; {args.rounds} rounds "
          "alternated, medians of CPU time")
    print(f"  store, write + reopen (verify) + table: keyed {new_m * 1e3:.1f} ms, unkeyed ({BASE}) "
          f"{old_m * 1e3:.1f} ms: ratio {new_m / old_m:.2f}")
    print(f"  whole campaign (simulation {simulate:.1f} s CPU + store): ratio "
          f"{(simulate + new_m) / (simulate + old_m):.4f}")


if __name__ == "__main__":
    main()

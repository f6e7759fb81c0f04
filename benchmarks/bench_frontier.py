"""The hindsight trade-off frontier of the reference cases (frontier_distances.frontier_cases): its points
(lambda, MSE, activity, sway), its cost cold and cached, every shipped controller's distance
to it, and which scenarios discriminate (docs/results.md#frontier).

    PYTHONPATH=$PWD python benchmarks/bench_frontier.py [--grid fast|full] [--nmpc] [--write] [--stored]
        [--gains FILE ...]

``--gains`` adds tuned gains (files written by ``crane tune``), each labelled ``<controller>-tuned``
as in ``crane compare --gains``, next to the defaults; the verdicts are then printed twice, on the
default gains (the rule's own) and with the tuned labels judged too.

``--stored`` reads the fast-grid frontiers from docs/frontiers_fast.json (seeded into a temporary
cache and validated by replay, as the default suite and the docs' fast profile do) instead of
solving them, and prints the same tables: the distances without tens of minutes of solves.
``--write`` stores the fast-profile frontiers as docs/frontiers_fast.json (what the default
suite and the docs' fast profile seed their cache with, ``frontier.seed_cache``; validated by
replay when read). ``--add-cached CASE ...`` adds (or replaces) the entries of those cases (or of
the calm plans of ``frontier_distances.causal_cases``, e.g. ``sea-calm-v1``) in
docs/frontiers_fast.json from the frontier cache, without a solve (each validated by replay when
read from the cache, none written when one is missing): a long frontier solved once in the
background (``hindsight_frontier``) is stored without solving the others again. ``--causal CASE ...`` gives the causal reference of those cases (the calm run's frontier replayed with the disturbance,
``frontier_distances.causal_reference``) on the fast grid's weights without sway bounds (it solves both). ``--rekey`` keeps the fixture's optimal inputs and re-replays them when the plant's bits moved by rounding only (every metric within 1e-6 of the
stored one; otherwise it refuses: the problem changed and needs a fresh solve).
"""

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from studies.analysis import frontier as FR
from studies.analysis import frontier_distances as FD
from studies.cli.compare import _tuned_specs
from studies.run import run_study

HERE = Path(__file__).resolve().parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", choices=("fast", "full"), default="fast")
    ap.add_argument("--nmpc", action="store_true", help="also run NMPC (compiles its solver)")
    ap.add_argument("--write", action="store_true", help="write docs/frontiers_fast.json (fast grid)")
    ap.add_argument("--cases", nargs="*", default=None)
    ap.add_argument("--rekey", action="store_true", help="re-replay the fixture's inputs (rounding-level plant change)")
    ap.add_argument("--gains", nargs="+", type=Path, default=(), metavar="FILE",
                    help="tuned-gains files (crane tune): each adds <controller>-tuned next to the defaults")
    ap.add_argument("--stored", action="store_true",
                    help="read the frontiers from docs/frontiers_fast.json (fast grid, validated by replay), no solve")
    ap.add_argument("--causal", nargs="+", default=None, metavar="CASE",
                    help="the causal reference of these cases (the calm plan replayed with the disturbance) on the "
                         "unbounded points of the fast grid's weights (solves)")
    ap.add_argument("--add-cached", nargs="+", default=None, metavar="CASE",
                    help="store these cases' cached fast-grid frontiers in docs/frontiers_fast.json (no solve)")
    args = ap.parse_args(argv)
    if args.rekey:
        return rekey()
    if args.add_cached:
        return add_cached(args.add_cached)
    if args.causal:
        return causal(args.causal)
    grid = FR.FAST_GRID if args.grid == "fast" else FR.FULL_GRID
    print(f"load average {os.getloadavg()}")
    controllers = list(FD.SHIPPED_FAST) + (["nmpc"] if args.nmpc else []) + _tuned_specs(args.gains)
    if args.stored and (args.write or args.grid != "fast"):
        raise SystemExit("--stored reads the fast grid's stored frontiers: not with --write or --grid full")
    fixture = []
    for name, sc in FD.frontier_cases().items():
        if args.cases and name not in args.cases:
            continue
        seed = sc.run_seeds(1)[0]
        with tempfile.TemporaryDirectory() as tmp:
            FR.frontier_folder = lambda: Path(tmp)  # a cold cache: measure the solve (or the stored file's read)
            if args.stored and name not in FD.seed_stored(HERE.parent / "docs" / "frontiers_fast.json"):
                print(f"\n## {name}: no stored frontier for this problem (skipped)")
                continue
            t0 = time.perf_counter()
            f = FR.hindsight_frontier(sc, seed, grid=grid)
            first = time.perf_counter() - t0
            t0 = time.perf_counter()
            hit = FR.hindsight_frontier(sc, seed, grid=grid)
            warm = time.perf_counter() - t0
            assert hit.cached and f.cached == args.stored
            body = json.loads(next(Path(tmp).glob("*.json")).read_text())
            t0 = time.perf_counter()
            study = FD.attach_frontier(run_study(controllers, [sc], progress=False), grid=grid)
            dist = time.perf_counter() - t0
        fixture.append({"case": name, "body": body})
        how = f"stored, read and validated {first:.2f} s" if args.stored else f"cold {first:.1f} s (IPOPT {f.solve_time:.1f} s)"
        print(f"\n## {name} ({sc.description}), seed {seed}: {len(f.points)} points, {how}, cached {warm:.2f} s; "
              f"the controllers run and their distances {dist:.1f} s (reference: {', '.join(set(study.runs.reference))})")
        print(f.table().to_string(index=False))
        cols = ["controller", "mse", *([sc.yardstick] if sc.yardstick != "mse" else []), "chattering_energy",
                "sway_after_move", "reference", *FD.FRONTIER_COLUMNS]  # the distances are on the scenario's yardstick
        if sc.yardstick != "mse":
            print(f"yardstick: {sc.yardstick} (the frontier's MSE column is this metric)")
        print(study.runs[cols].to_string(index=False))
        print(FD.discrimination(study.runs).to_string(index=False))
        if args.gains:  # the rule judges the default gains; with every label, one bad tuning still cannot decide it
            labels = list(dict.fromkeys(study.runs.controller))
            print("with the tuned gains judged too:")
            print(FD.discrimination(study.runs, controllers=labels).to_string(index=False))
    if args.write and args.grid == "fast":
        out = HERE.parent / "docs" / "frontiers_fast.json"
        calm = FD.causal_cases()  # the stored calm plans are kept (--add-cached replaces them)
        kept = [e for e in json.loads(out.read_text()) if e["case"] in calm] if out.is_file() else []
        out.write_text(json.dumps(fixture + kept))
        print(f"wrote {out}")


def add_cached(names):
    """Put the cached frontiers of ``names`` (frontier cases on the fast grid, calm plans on theirs) into docs/frontiers_fast.json."""
    out = HERE.parent / "docs" / "frontiers_fast.json"
    fixture = json.loads(out.read_text()) if out.is_file() else []
    calm = FD.causal_cases()  # the calm plans of the causal references, on their own grid
    cases = {**FD.frontier_cases(), **calm}
    entries = {}
    for name in names:
        if name not in cases:
            raise SystemExit(f"{name!r} is not a frontier case or a calm plan: {sorted(cases)}")
        sc = cases[name]
        seed = sc.run_seeds(1)[0]
        t0 = time.perf_counter()
        f = FR.cached_frontier(sc, seed, grid=FD.CAUSAL_GRID if name in calm else FR.FAST_GRID)
        if f is None:
            raise SystemExit(f"{name}: no valid cached frontier on the fast grid (solve it first)")
        entries[name] = FR.cache_body(f)
        print(f"{name}: read and validated in {time.perf_counter() - t0:.2f} s")
        print(f.table().to_string(index=False))
    fixture = [e for e in fixture if e["case"] not in entries] + [{"case": n, "body": b} for n, b in entries.items()]
    order = list(cases)  # the cases' order (what seed_cache returns)
    fixture.sort(key=lambda e: order.index(e["case"]) if e["case"] in order else len(order))
    out.write_text(json.dumps(fixture))
    print(f"wrote {out}: {[e['case'] for e in fixture]}")


def causal(names):
    """The value of knowing the disturbance (FD.causal_reference) per case, on the fast grid's weights without bounds."""
    grid = FD.CAUSAL_GRID
    print(f"load average {os.getloadavg()}")
    cases = FD.frontier_cases()
    for name in names:
        sc = cases[name]
        c0, t0 = time.process_time(), time.perf_counter()
        ref = FD.causal_reference(sc, sc.run_seeds(1)[0], grid=grid)
        print(f"{name} ({sc.yardstick}): the calm plan's points on the disturbed run (mse, activity, sway) "
              f"{ref.metrics.tolist()}; value of hindsight at the floor {ref.value_of_hindsight:.4g} "
              f"(matters: {ref.matters}); cpu {time.process_time() - c0:.1f} s, wall {time.perf_counter() - t0:.1f} s")


def rekey(rtol: float = 1e-6):
    """Re-key and re-replay docs/frontiers_fast.json on this plant (see the module docstring)."""
    import numpy as np

    out = HERE.parent / "docs" / "frontiers_fast.json"
    fixture = json.loads(out.read_text())
    calm = FD.causal_cases()
    cases = {**FD.frontier_cases(), **calm}
    for entry in fixture:
        sc = cases[entry["case"]]
        grid = FD.CAUSAL_GRID if entry["case"] in calm else FR.FAST_GRID
        seed = sc.run_seeds(1)[0]
        body = entry["body"]
        U = np.array([p["inputs"] for p in body["points"]])
        replay = FR.replay_metrics(sc, seed, U, sway_delay=grid.sway_delay)
        stored = np.array([[p["mse"], p["activity"], p["sway"]] for p in body["points"]])
        worst = float(np.nanmax(np.abs(replay - stored) / np.abs(stored)))
        if not worst <= rtol:
            raise SystemExit(f"{entry['case']}: the stored optima replay {worst:.2g} away (> {rtol:g}): re-solve with --write")
        for p, m in zip(body["points"], replay):
            p["mse"], p["activity"], p["sway"] = (float(v) for v in m)
        body["key"] = FR.frontier_key(sc, seed, None, grid)
        print(f"{entry['case']}: re-keyed, largest relative change {worst:.2g}")
    out.write_text(json.dumps(fixture))


if __name__ == "__main__":
    main()

"""Is a controller's closeness to its frontier's bound IPOPT's local optimum or a real gap?

    PYTHONPATH=$PWD python benchmarks/bench_frontier_gap.py [--case move-0.3-v1] [--controller nmpc] [--starts 6]

On a stored fast-grid frontier (docs/frontiers_fast.json, validated by replay), runs the
controller (default gains, the case's first seed), finds the supporting line that bounds it, and
solves that line's point again from several starts: the stored input, the controller's own
applied input, zero and seeded random walks (the frontier's own ``_starts``). A lower objective
from any start means the stored point was a local optimum. Then the point at the controller's own
activity (a secant in ``log lambda`` on ``log activity``): the controller's MSE over it is its
excess at (about) equal activity, tighter than the coarse grid's interpolation. Not a timing: a
measurement for FRONTIER_TOLERANCE (studies/analysis/frontier_distances.py).
"""

import argparse
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from ocp_crane.ocp import FrontierOcp, HindsightOcp, transcribe_frontier
from studies.analysis import frontier as FR
from studies.analysis import frontier_distances as FD
from studies.analysis.floors import _problem
from studies.run import run_study

HERE = Path(__file__).resolve().parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="move-0.3-v1")
    ap.add_argument("--controller", default="nmpc")
    ap.add_argument("--starts", type=int, default=6, help="starts on the bounding point (>= 3)")
    ap.add_argument("--secant", type=int, default=4, help="most solves towards the controller's activity")
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()}", flush=True)
    cases = FD.frontier_cases()
    sc = cases[args.case]
    seed = sc.run_seeds(1)[0]
    with tempfile.TemporaryDirectory() as tmp:
        FR.frontier_folder = lambda: Path(tmp)
        if args.case not in FD.seed_stored(HERE.parent / "docs" / "frontiers_fast.json"):
            raise SystemExit(f"{args.case}: no stored frontier for this problem")
        f = FR.hindsight_frontier(sc, seed)
    res = next(iter(run_study([args.controller], [sc], progress=False).series.values()))
    u_c = np.asarray(res.inputs[:-1], dtype=float)
    mse_c, act_c, _ = FR.replay_metrics(sc, seed, u_c)[0]
    free = [p for p in f.points if p.sway_bound is None]
    lines = [p.mse + p.activity_weight * (p.activity - act_c) for p in free]
    i = int(np.argmax(lines))
    print(f"{args.controller}: MSE {mse_c:.8g} m², activity {act_c:.6g} N²/s; bound {lines[i]:.8g} from lambda "
          f"{free[i].activity_weight:g} ({mse_c / lines[i] - 1:+.3%}); interpolated frontier {f.mse_at(act_c)[0]:.8g} "
          f"({mse_c / f.mse_at(act_c)[0] - 1:+.3%})", flush=True)
    plant, p, forcing, ref, x0, _ = _problem(sc, seed, None)
    a = sc.actuation
    run = HindsightOcp(plant=plant, params=p, forcing=forcing, reference=ref[:, 0], x0=x0, u_min=sc.u_min,
                       u_max=sc.u_max, input_delay=FR.input_delay(sc), lag=None if a is None else a.lag,
                       rate_limit=None if a is None else a.rate_limit)
    t_sway = min(sc.reference.last_move.time + FR.FAST_GRID.sway_delay, sc.duration)

    def solve(lam, starts):
        out = []
        for name, u0 in starts:
            t0, c0 = time.perf_counter(), time.process_time()
            s = transcribe_frontier(FrontierOcp(run=run, activity_weight=lam, sway_start=t_sway), u_start=u0)
            m = FR.replay_metrics(sc, seed, s.inputs)[0]
            print(f"  lambda {lam:.4g}, start {name:>8}: objective {s.objective:.10g}, MSE {m[0]:.8g}, activity "
                  f"{m[1]:.6g} ({s.status}, {s.iterations} iterations, {time.perf_counter() - t0:.0f} s wall, "
                  f"{time.process_time() - c0:.0f} s CPU)", flush=True)
            out.append((s.objective, m))
        return out

    K, lam = sc.n_periods, free[i].activity_weight
    walks = FR._starts(max(args.starts - 1, 3), None, K, sc.u_min, sc.u_max, seed + 1)[2:]
    starts = [("stored", free[i].inputs), (args.controller, u_c), ("zero", np.zeros(K))]
    starts += [(f"random{j}", u) for j, u in enumerate(walks[:max(args.starts - 3, 0)])]
    print(f"the bounding point again (stored objective {free[i].objective:.10g}):")
    objective = [o for o, _ in solve(lam, starts)]
    print(f"  spread over the starts {(max(objective) - min(objective)) / min(objective):.2g}, best vs stored "
          f"{min(objective) / free[i].objective - 1:+.2g}")
    # towards equal activity: between the two unbounded points whose activities bracket the controller's
    j = next((k for k in range(len(free) - 1) if free[k + 1].activity < act_c <= free[k].activity), None)
    if j is None:
        return
    L = [math.log(max(free[j].activity_weight, 1e-10)), math.log(free[j + 1].activity_weight)]
    A = [math.log(free[j].activity), math.log(free[j + 1].activity)]
    print("towards the controller's activity:")
    for _ in range(args.secant):
        lam = math.exp(L[-1] + (math.log(act_c) - A[-1]) * (L[-1] - L[-2]) / (A[-1] - A[-2]))
        _, m = min(solve(lam, [(args.controller, u_c)]), key=lambda v: v[0])
        L.append(math.log(lam))
        A.append(math.log(m[1]))
        bound = m[0] + lam * (m[1] - act_c)
        print(f"  activity {m[1]:.6g} ({m[1] / act_c - 1:+.1%} of the controller's): {args.controller}'s MSE is "
              f"{mse_c / m[0] - 1:+.3%} over this point's, {mse_c / bound - 1:+.3%} over its supporting line", flush=True)
        if abs(math.log(m[1] / act_c)) < 0.01:
            break
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()

"""MSE floors of the paper's conditions (both plant variants): the value, every shipped
controller's MSE beside it, and the floor's cost cold and cached.

    OCP_CRANE_CACHE=/tmp/x python benchmarks/bench_floors.py [--fixture tests/golden/floors.json]

Each floor is solved from an empty floor cache (cold: IPOPT over the whole run), then read back
(cached: validated by one replay through the plant). ``--fixture`` writes the floors' inputs so
that ``tests/test_floors.py`` checks them without solving.
"""

import argparse
import json
import shutil
import time

from ocp_crane import MODEL_VARIANTS, CraneParams
from studies.experiment import PAPER_CONDITIONS, get_scenario
from studies.analysis.floors import floor_folder, mse_floor
from controllers import controller_names
from studies.run import run_study


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--fixture", default=None)
    ap.add_argument("--scenarios", nargs="*", default=list(PAPER_CONDITIONS))
    ap.add_argument("--no-controllers", action="store_true")
    args = ap.parse_args()
    shutil.rmtree(floor_folder(), ignore_errors=True)
    fixture, rows = [], []
    ctrls = list(controller_names(ablations=False))
    for variant in MODEL_VARIANTS:
        scs = [get_scenario(n).with_(plant=CraneParams(model=variant)) for n in args.scenarios]
        study = None if args.no_controllers else run_study(ctrls, scs, progress=False)
        for sc in scs:
            seed = sc.run_seeds(1)[0]
            t = time.perf_counter()
            f = mse_floor(sc, seed)
            cold = time.perf_counter() - t
            t = time.perf_counter()
            g = mse_floor(sc, seed)
            cached = time.perf_counter() - t
            assert g.cached and g.mse == f.mse
            mses = {}
            if study is not None:
                sub = study.runs[study.runs.scenario == sc.name]
                mses = dict(zip(sub.controller, sub.mse))
            rows.append((variant, sc.name, f.mse, f.objective, f.iterations, cold, f.solve_time, cached, mses))
            fixture.append({"variant": variant, "scenario": sc.name, "seed": seed, "mse": f.mse,
                            "inputs": [float(v) for v in f.inputs], "controller_mse": mses})
            line = (f"{variant:10s} {sc.name:18s} floor {f.mse:.6g} m² (ipopt {f.objective:.6g}, {f.iterations} it) "
                    f"cold {cold:6.2f} s (solve {f.solve_time:5.2f}) cached {cached * 1e3:6.1f} ms")
            if mses:
                line += "  " + " ".join(f"{c} {m:.4g} ({m / f.mse - 1:+.1%})" for c, m in mses.items())
            print(line, flush=True)
    if args.fixture:
        with open(args.fixture, "w") as fh:
            json.dump(fixture, fh)


if __name__ == "__main__":
    main()

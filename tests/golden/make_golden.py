"""Write the golden values of ``test_golden.py`` and the tolerances they are compared with.

    python tests/golden/make_golden.py               # the grid and the example config hashes
    python tests/golden/make_golden.py --tolerances  # also measure the cross-kernel spread

The grid (every controller but NMPC, three scenarios, two seeds) is stored with ``float.hex``
values and each run's sensitivity (:func:`studies.run.batch.metric_spread`). A metric is
compared with a relative tolerance per metric (``tolerances.json``), chosen from the largest
difference measured between numeric kernels (``tests/kernel_grid.py``'s configurations:
OpenBLAS core types, NumPy's SIMD dispatch, torch's CPU capability): 100 times the measured
spread, rounded up to a power of ten, at least 1e-10. A *sensitive* run is compared with its
own measured spread instead (:data:`SENSITIVE_FACTOR` times it): one ulp moves it that much,
so no machine can promise more (docs/reproducibility.md).
"""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent

#: The fixed grid: every controller but NMPC, three scenarios, two seeds.
CONTROLLERS = ("pid", "lqr", "hsmc", "nnsmc", "proposed")
SCENARIOS = ("none-v1", "random-v1", "switch-low-v1")
N_SEEDS = 2
#: Columns that are not metrics (identify the run) or are wall-clock timings (not reproducible).
ID_COLUMNS = ("controller", "scenario", "seed_index", "seed", "status", "duration", "sensitive", "sensitivity")
TIMING = ("compute_time_mean", "compute_time_max", "deadline_miss_fraction")
#: A sensitive run's metrics must agree to this many times its measured one-ulp spread. The
#: spread is one sample (one perturbation direction) of a chaotic run's amplification, the
#: cross-kernel difference another: their ratio was <= 1.9 on 32 sensitive runs (16 per tree,
#: before and after the plant kernel, sandybridge and prescott kernels), and 6.8 (sandybridge)
#: and 11.4 (prescott) for one run of tests/kernel_grid.py, whose one-ulp spread is small
#: (NN-SMC's limit cycle on random-v1, regulation_mse): 30 leaves that run a margin of 2.6.
SENSITIVE_FACTOR = 30.0
#: Smallest relative tolerance of a metric of a well-posed run.
MIN_RTOL = 1e-10


def encode(value):
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    try:
        return float(value).hex()
    except (TypeError, ValueError):
        return str(value)


def decode(value):
    return float.fromhex(value) if isinstance(value, str) and value.startswith(("0x", "-0x", "inf", "-inf", "nan")) \
        else value


#: Columns of the pipeline's runs table that identify a run's place or pair it (the golden rows
#: name a run by controller, scenario, seed_index and seed instead).
PLACE_COLUMNS = ("run", "chunk", "draw", "outcome", "params_digest", "forcing_digest", "campaign", "config_hash")


def rows_of(study):
    """The golden rows of a study (a :class:`studies.CampaignResult` of ``run_study``), in the order
    they were written (controller, scenario, seed): every metric but the timings, floats as
    ``float.hex``, the draw as ``seed_index`` and the run's length as ``duration``."""
    runs = study.runs
    order = {c: i for i, c in enumerate(dict.fromkeys(runs["controller"]))}
    scenarios = {s: i for i, s in enumerate(dict.fromkeys(runs["scenario"]))}
    rows = sorted(runs.to_dict("records"), key=lambda r: (order[r["controller"]], scenarios[r["scenario"]], r["draw"]))
    out = []
    for row in rows:
        key = (row["scenario"], row["controller"], row["draw"])
        head = {"controller": row["controller"], "scenario": row["scenario"], "seed_index": row["draw"],
                "seed": row["seed"], "status": row["status"],
                "duration": float(study.series[key].time[-1]) if key in study.series else 0.0}
        head.update({k: v for k, v in row.items() if k not in TIMING and k not in PLACE_COLUMNS and k not in head})
        out.append({k: encode(v) for k, v in head.items()})
    return out


def study_rows():
    from studies import run_study

    study = run_study(list(CONTROLLERS), list(SCENARIOS), n_seeds=N_SEEDS, progress=False, sensitivity=True)
    return rows_of(study)


def relative_difference(a: float, b: float) -> float:
    """``|a - b| / max(|a|, |b|)``; 0 for equal values (NaN = NaN), ``inf`` if one is not finite."""
    if a == b or (math.isnan(a) and math.isnan(b)):
        return 0.0
    if not (math.isfinite(a) and math.isfinite(b)):
        return math.inf
    return abs(a - b) / max(abs(a), abs(b))  # at most 1 for the same sign, 2 for opposite signs


def mismatches(got, expected, tolerances) -> list[str]:
    """Every metric of ``got`` that differs from ``expected`` beyond its tolerance, as lines.

    Parameters
    ----------
    got, expected : list of dict
        Golden rows (:func:`rows_of`), in the same order.
    tolerances : dict
        ``tolerances.json``: ``rtol`` per metric and ``sensitive_factor``.
    """
    out = []
    if len(got) != len(expected):
        return [f"{len(got)} rows, expected {len(expected)}"]
    rtol, factor = tolerances["rtol"], tolerances["sensitive_factor"]
    for g, e in zip(got, expected):
        where = f"{e['controller']} on {e['scenario']} seed {e['seed_index']}"
        if any(g.get(k) != e.get(k) for k in ("controller", "scenario", "seed_index", "seed")):
            out.append(f"{where}: the row identifies another run")
            continue
        if g.get("status") != e.get("status"):
            out.append(f"{where}: status {g.get('status')!r}, expected {e.get('status')!r}")
        missing = sorted(set(e) - set(g))
        if missing:
            out.append(f"{where}: columns missing: {missing}")
        if bool(g.get("sensitive")) != bool(e.get("sensitive")):
            out.append(f"{where}: sensitive = {g.get('sensitive')}, expected {e.get('sensitive')}")
        spread = max(decode(e.get("sensitivity", "0x0p+0")), decode(g.get("sensitivity", "0x0p+0")))
        for k, ev in e.items():
            if k in ID_COLUMNS or k not in g:
                continue
            a, b = decode(g[k]), decode(ev)
            tol = max(rtol.get(k, MIN_RTOL), factor * spread if e.get("sensitive") else 0.0)
            d = relative_difference(a, b)
            if d > tol:
                out.append(f"{where}: {k} = {a!r}, expected {b!r} (relative difference {d:.3g} > {tol:.3g})")
    return out


def example_hashes():
    from studies.experiment import load_study_file

    return {p.name: load_study_file(p).campaign.config_hash for p in sorted((ROOT / "examples").glob("*.toml"))
            if not p.name.startswith(("tune_", "train_"))}  # tuning and training files are not study files


def _child_rows(env: dict) -> list:
    code = ("import json, sys; sys.path[:0] = [%r, %r]; from golden.make_golden import study_rows; "
            "print(json.dumps(study_rows()))" % (str(ROOT), str(HERE.parent)))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                          env={**os.environ, **env, "PYTHONPATH": str(ROOT)}, cwd=ROOT)
    return json.loads(done.stdout.strip().splitlines()[-1])


def measure_tolerances(reference: list) -> dict:
    """Run the grid under every kernel configuration; the spread per metric and the tolerances."""
    sys.path.insert(0, str(HERE.parent))
    from kernel_grid import KERNEL_CONFIGURATIONS

    measured: dict = {}
    for name, env in KERNEL_CONFIGURATIONS.items():
        other = _child_rows(env)
        for a, b in zip(reference, other):
            if a.get("sensitive") or b.get("sensitive"):
                continue
            for k in a:
                if k in ID_COLUMNS:
                    continue
                measured[k] = max(measured.get(k, 0.0), relative_difference(decode(a[k]), decode(b[k])))
        print(f"  {name}: done", file=sys.stderr)
    rtol = {k: max(MIN_RTOL, 10.0 ** math.ceil(math.log10(100 * v))) if v > 0 else MIN_RTOL
            for k, v in sorted(measured.items())}
    return {"rule": "rtol = max(1e-10, 100 x the largest relative difference of a non-sensitive run between "
                    "kernel configurations, rounded up to a power of ten); a sensitive run: "
                    "max(rtol, sensitive_factor x its one-ulp spread)",
            "configurations": KERNEL_CONFIGURATIONS, "measured": measured, "rtol": rtol,
            "sensitive_factor": SENSITIVE_FACTOR}


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    rows = study_rows()
    (HERE / "run_study_grid.json").write_text(json.dumps(rows, indent=1) + "\n")
    (HERE / "config_hashes.json").write_text(json.dumps(example_hashes(), indent=1) + "\n")
    if "--tolerances" in sys.argv[1:]:
        (HERE / "tolerances.json").write_text(json.dumps(measure_tolerances(rows), indent=1) + "\n")
    print("written", HERE)

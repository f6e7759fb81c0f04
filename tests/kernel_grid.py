"""The small grid that ``test_reproducibility.py`` runs under several numeric kernels (a child process).

    python tests/kernel_grid.py [--perturb-position]

Every shipped controller but NMPC, on two scenarios: each (controller, scenario) as one batch
of 3 runs and as the 3 runs alone. Prints one JSON object: for each run its metrics
(``float.hex``), whether every array of the batched run equals the run alone to the bit, and
the controller contract check (``check_controller``, batch = single to the bit) of every
shipped controller, NMPC included. The kernels are chosen by the environment the parent sets
(``OPENBLAS_CORETYPE``, ``NPY_DISABLE_CPU_FEATURES``, ``ATEN_CPU_CAPABILITY``).

``--perturb-position`` is the test of the test: it adds one ulp to the trolley position of
every run that is not first in its batch, after the batch ran, as a kernel whose rounding
depended on the batch position would; the parent must then see batch != single.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from studies.run.batch import SENSITIVITY_THRESHOLD  # noqa: E402  (the parent set the kernels before this process)

#: Numeric kernels another x86-64 CPU would pick, chosen on this one: OpenBLAS's core type,
#: NumPy's SIMD dispatch (``X86_V3``: AVX2/FMA3 loops off) and torch's CPU capability. Each
#: exists on any x86-64 CPU with AVX2 (the default configuration, the process's own, is the fifth).
KERNEL_CONFIGURATIONS = {
    "sandybridge-sse-torch-default": {"OPENBLAS_CORETYPE": "Sandybridge", "NPY_DISABLE_CPU_FEATURES": "X86_V3",
                                      "ATEN_CPU_CAPABILITY": "default"},
    "nehalem-torch-default": {"OPENBLAS_CORETYPE": "Nehalem", "ATEN_CPU_CAPABILITY": "default"},
    "prescott-sse": {"OPENBLAS_CORETYPE": "Prescott", "NPY_DISABLE_CPU_FEATURES": "X86_V3"},
    "haswell-avx2": {"OPENBLAS_CORETYPE": "Haswell", "ATEN_CPU_CAPABILITY": "avx2"},
}
CONTROLLERS = ("pid", "lqr", "hsmc", "nnsmc", "proposed")
SCENARIOS = ("none-v1", "random-v1")
#: Seconds per run: long enough for NN-SMC's limit cycle and the adaptive law to act.
DURATION = 10.0
BATCH = 3
FIELDS = ("states", "outputs", "measurements", "inputs", "disturbance")
#: Row fields that are not metrics.
ID_COLUMNS = ("controller", "scenario", "run", "sensitivity")


def _perturb(result):
    """``result`` with one ulp added to the trolley position of its last sample (a batch-position artefact)."""
    import dataclasses

    states = np.array(result.states)
    states[-1, 0] = np.nextafter(states[-1, 0], np.inf)
    return dataclasses.replace(result, states=states)


def _same(a, b) -> bool:
    if any(not np.array_equal(getattr(a, f), getattr(b, f)) for f in FIELDS):
        return False
    return a.signals.keys() == b.signals.keys() and all(np.array_equal(a.signals[k], b.signals[k])
                                                        for k in a.signals)


def grid(perturb_position: bool = False, controllers=CONTROLLERS, scenarios=SCENARIOS) -> dict:
    from controllers import check_controller, make_controller
    from studies.experiment import get_scenario
    from studies.metrics import METRICS, evaluate
    from studies.run.batch import metric_spread, plant_for
    from studies.run import closed_loop

    metrics = [m for m in METRICS if not m.startswith(("compute_time", "deadline"))]
    runs, same = [], {}
    for scn in scenarios:
        sc = get_scenario(scn).with_(duration=DURATION)
        plant = plant_for(sc.plant, sc.dt)
        seeds = sc.run_seeds(BATCH)
        F = np.array(sc.forcing(seeds, plant.n_sines))

        def run(name, sel, nudge=False):
            return closed_loop(plant, make_controller(name, dt=sc.dt), reference=sc.reference_array(),
                               forcing=F[:, sel], seeds=[seeds[i] for i in sel], throw=False,
                               params=sc.plant, move=sc.reference.last_move, scenario=sc.name, nudge=nudge)

        for name in controllers:
            batch = run(name, list(range(BATCH)))
            if perturb_position:
                batch = [r if i == 0 else _perturb(r) for i, r in enumerate(batch)]
            singles = [run(name, [i])[0] for i in range(BATCH)]
            nudged = run(name, list(range(BATCH)), nudge=True)
            same[f"{name}/{scn}"] = all(_same(b, s) for b, s in zip(batch, singles))
            for i, r in enumerate(batch):
                values = evaluate(r, metrics)
                spread = metric_spread(values, evaluate(nudged[i], metrics))
                runs.append({"controller": name, "scenario": scn, "run": i, "sensitivity": float(spread).hex(),
                             **{m: float(v).hex() for m, v in values.items()}})
    checks = {}
    for name in (*controllers, "nmpc") if controllers == CONTROLLERS else ():
        try:
            check_controller(lambda name=name: make_controller(name, dt=0.1), batch_size=3)
            checks[name] = "ok"
        except Exception as exc:  # reported to the parent, which fails naming it
            checks[name] = f"{type(exc).__name__}: {exc}"
    return {"runs": runs, "batch_equals_single": same, "check_controller": checks}


if __name__ == "__main__":
    print(json.dumps(grid(perturb_position="--perturb-position" in sys.argv[1:])))

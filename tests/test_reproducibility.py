"""Another machine on this one: the small grid under several numeric kernels (tests/kernel_grid.py).

In each kernel configuration a run in a batch equals the run alone to the bit (that is
constructed: fixed-order products, a padded torch batch, one BLAS thread in the solvers) and
every shipped controller passes ``check_controller``'s bit-exact "batch = single runs"; across
configurations the metrics agree within the golden tolerances (tests/golden/tolerances.json),
a sensitive run within its own measured spread.

The default suite runs the grid here and in one other configuration, the one that switches all
three kernels at once (OpenBLAS's core type, NumPy's SIMD loops, torch's CPU capability): two
grids, run at the same time. The same checks over every configuration of
``kernel_grid.KERNEL_CONFIGURATIONS`` (five grids in all) are ``slow``.
"""

import json
import math
import os
import platform
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import kernel_grid
from golden.make_golden import decode, relative_difference

HERE = Path(__file__).resolve().parent
TOLERANCES = json.loads((HERE / "golden" / "tolerances.json").read_text())
#: The configuration the default suite checks beside the process's own: it differs from any
#: host in each of the three kernel families (``slow``: every configuration).
CHECKED = ("sandybridge-sse-torch-default",)

pytestmark = pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"),
                                reason="the kernel configurations name x86-64 OpenBLAS cores and SIMD levels")


def _child(env: dict, *args) -> dict:
    done = subprocess.run([sys.executable, str(HERE / "kernel_grid.py"), *args], capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def cross_kernel_failures(results: dict) -> tuple[list[str], dict]:
    """What breaks the promises in ``{configuration: kernel_grid.grid() output}``.

    Returns the failures (lines) and the largest cross-configuration relative difference per
    metric over the runs that are not sensitive.
    """
    failures, largest = [], {}
    names = list(results)
    for name, out in results.items():
        for key, same in out["batch_equals_single"].items():
            if not same:
                failures.append(f"{name}: {key}: a run in a batch of {kernel_grid.BATCH} differs from the run alone")
        for ctrl, verdict in out["check_controller"].items():
            if verdict != "ok":
                failures.append(f"{name}: check_controller({ctrl}): {verdict}")
    ref = results[names[0]]["runs"]
    rtol = TOLERANCES["rtol"]
    for name in names[1:]:
        for a, b in zip(ref, results[name]["runs"]):
            where = f"{a['controller']} on {a['scenario']} run {a['run']}"
            spread = max(decode(a["sensitivity"]), decode(b["sensitivity"]))
            sensitive = spread > kernel_grid.SENSITIVITY_THRESHOLD
            for k, v in a.items():
                if k in kernel_grid.ID_COLUMNS:
                    continue
                d = relative_difference(decode(v), decode(b[k]))
                tol = max(rtol.get(k, 1e-10), TOLERANCES["sensitive_factor"] * spread if sensitive else 0.0)
                if not sensitive:
                    largest[k] = max(largest.get(k, 0.0), d)
                if d > tol:
                    failures.append(f"{names[0]} vs {name}: {where}: {k} differs by {d:.3g} > {tol:.3g}")
    return failures, largest


def run_grids(configurations) -> dict:
    """The grid in this process (its own kernels) and beside it in a subprocess per configuration, two at a time."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        children = {name: pool.submit(_child, kernel_grid.KERNEL_CONFIGURATIONS[name]) for name in configurations}
        own = kernel_grid.grid()
        return {"native": own, **{name: f.result() for name, f in children.items()}}


@pytest.fixture(scope="module")
def kernels():
    """The grid here and under :data:`CHECKED`'s kernels."""
    return run_grids(CHECKED)


def _check_across_kernels(kernels, capsys):
    failures, largest = cross_kernel_failures(kernels)
    with capsys.disabled():
        print("\nlargest cross-kernel relative difference per metric (runs not sensitive), "
              f"configurations {', '.join(kernels)}:")
        for k, v in sorted(largest.items(), key=lambda kv: -kv[1]):
            print(f"  {k:22s} {v:.3g}  (tolerance {TOLERANCES['rtol'].get(k, 1e-10):.0e})")
    assert not failures, "\n".join(failures[:20])
    # the grid has both kinds: NN-SMC's default gains are a limit cycle, the others are well posed
    flags = {(r["controller"], decode(r["sensitivity"]) > kernel_grid.SENSITIVITY_THRESHOLD)
             for r in kernels["native"]["runs"]}
    assert ("nnsmc", True) in flags and ("pid", False) in flags


def test_batch_equals_single_in_every_kernel_and_metrics_agree_across_kernels(kernels, capsys):
    assert set(kernels) == {"native", *CHECKED}
    _check_across_kernels(kernels, capsys)


@pytest.mark.slow
def test_the_same_in_every_kernel_configuration(capsys):
    _check_across_kernels(run_grids(kernel_grid.KERNEL_CONFIGURATIONS), capsys)


def test_the_check_fails_for_a_batch_position_dependent_rounding(kernels):
    """The test of the test: one ulp added to every run but the first of a batch is caught."""
    perturbed = kernel_grid.grid(perturb_position=True, controllers=("pid",), scenarios=("none-v1",))
    native = {**kernels["native"], "batch_equals_single": {"pid/none-v1": kernels["native"]["batch_equals_single"][
        "pid/none-v1"]}}
    failures, _ = cross_kernel_failures({"native": native, "perturbed": {**perturbed, "runs": native["runs"]}})
    assert any("differs from the run alone" in f for f in failures)
    assert not any("differs from the run alone" in f for f in cross_kernel_failures(
        {"native": kernels["native"]})[0])


def test_a_metric_beyond_the_tolerance_fails_across_kernels(kernels):
    import copy

    other = copy.deepcopy(kernels["native"])
    row = next(r for r in other["runs"] if r["controller"] == "pid")
    original, rtol = decode(row["mse"]), TOLERANCES["rtol"]["mse"]
    row["mse"] = (original * (1 + 10 * rtol)).hex()
    failures, _ = cross_kernel_failures({"native": kernels["native"], "other": other})
    assert len(failures) == 1 and "pid" in failures[0] and "mse" in failures[0]
    row["mse"] = (original * (1 + rtol / 10)).hex()  # within the tolerance: no failure
    assert not cross_kernel_failures({"native": kernels["native"], "other": other})[0]


def test_tolerances_cover_what_was_measured():
    measured, rtol = TOLERANCES["measured"], TOLERANCES["rtol"]
    assert set(measured) == set(rtol)
    for k, v in measured.items():
        assert math.isfinite(v) and 10 * v <= rtol[k] <= 1e-6, k  # measured, with margin, and still tight

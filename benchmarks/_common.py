"""What the plant and campaign benchmarks share: thread limits, the machine line, alternated timing."""

from __future__ import annotations

import os

# One BLAS/OpenMP thread, before numpy loads: the figures are per core (a pool worker runs so).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402


def machine_line() -> str:
    """CPU model, cores, load average and the thread settings, for the header of a benchmark."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            model = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    threads = ", ".join(f"{v}={os.environ.get(v)}" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"))
    try:
        from threadpoolctl import threadpool_info

        pools = ", ".join(f"{p['internal_api']} {p['num_threads']}" for p in threadpool_info())
    except ImportError:  # pragma: no cover
        pools = "threadpoolctl missing"
    return (f"machine: {model}, {os.cpu_count()} cores, load average {load():.2f}; threads: {threads} "
            f"(pools: {pools})")


def load() -> float:
    """The 1-minute load average."""
    return os.getloadavg()[0]


def cpu_seconds(fn) -> float:
    """CPU time [s] of ``fn()`` in this process (what a core spends: robust to other load)."""
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def alternated(variants: dict, repeats: int, *, before=None) -> dict:
    """CPU seconds of each variant, ``repeats`` times, alternating their order each round.

    Parameters
    ----------
    variants : dict
        ``{name: fn}``.
    repeats : int
    before : callable, optional
        ``before(name)`` runs untimed before each timing (e.g. clearing a cache).

    Returns
    -------
    dict
        ``{name: [seconds, ...]}``.
    """
    names = list(variants)
    out = {n: [] for n in names}
    for r in range(repeats):
        for n in (names if r % 2 == 0 else names[::-1]):
            if before is not None:
                before(n)
            out[n].append(cpu_seconds(variants[n]))
    return out


def median(xs) -> float:
    return statistics.median(xs)

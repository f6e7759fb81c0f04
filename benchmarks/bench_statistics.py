"""CPU of the paired statistics at 10^3..10^6 pairs: this code against the previous path.

The previous path is what ``studies.analysis.statistics`` ran before its O(n) rewrite, called
here directly: :func:`scipy.stats.bootstrap` with ``method="BCa"`` and ``batch = 2e6 // n`` for
the mean difference and the ratio of means (two calls, the jackknife ``O(n^2)``),
:func:`scipy.stats.wilcoxon`, and the median's Monte Carlo interval (9999 resamples of the
pairs). It runs only up to ``--old-max`` pairs (it takes about 40 s per interval at 5e4 pairs and
grows as ``n^2``). At each size the two are alternated ``--repeats`` times and the smallest CPU
time (``process_time``) of each is printed, with their ratio, the resamples the new code drew,
the methods it states and its peak memory (``tracemalloc``).

``--campaign`` times the statistics of a synthetic 10^6-run campaign (5 controllers x 2
scenarios x 10^5 paired draws, ``--metrics`` metrics): :func:`compare_controllers`,
:func:`compare_effects` and :func:`evaluate_claims` (one claim), with the default settings.

    python benchmarks/bench_statistics.py [--sizes 1e3,1e4,1e5,1e6] [--old-max 1e4] [--repeats 2]
    python benchmarks/bench_statistics.py --campaign [--metrics 1]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT)]


def _pairs(n: int, seed: int = 0):
    """A metric of a baseline (lognormal) and a controller 40 % lower with 40 % paired scatter."""
    rng = np.random.default_rng(seed)
    b = rng.lognormal(-3.0, 0.5, n)
    return b * rng.lognormal(-0.5, 0.4, n), b


def _old(a, b, n_resamples: int, seed: int = 0):
    """The previous path: two scipy BCa bootstraps, scipy's Wilcoxon, the median's Monte Carlo."""
    from scipy import stats

    from studies.analysis.statistics import _mean_difference, _ratio_of_means, paired_ratios

    n = a.size
    out = []
    for f in (_mean_difference, _ratio_of_means):
        res = stats.bootstrap((a, b), lambda x, y, axis=-1, f=f: f(x, y, axis=axis), n_resamples=n_resamples,
                              paired=True, vectorized=True, method="BCa", batch=max(1, 2_000_000 // n),
                              rng=np.random.default_rng(seed))
        out.append((float(res.confidence_interval.low), float(res.confidence_interval.high)))
    stats.wilcoxon(a - b, zero_method="wilcox")
    r = paired_ratios(a, b)
    rng = np.random.default_rng(seed)
    meds = np.empty(n_resamples)
    for start in range(0, n_resamples, 1000):
        m = min(1000, n_resamples - start)
        meds[start:start + m] = np.quantile(r[rng.integers(0, n, size=(m, n))], 0.5, axis=1, method="inverted_cdf")
    np.quantile(meds, [0.025, 0.975], method="inverted_cdf")
    return out


def _new(a, b, n_resamples: int, seed: int = 0):
    from studies.analysis.statistics import paired_comparison, paired_effect

    return (paired_comparison(a, b, n_resamples=n_resamples, seed=seed),
            paired_effect(a, b, n_resamples=n_resamples, seed=seed))


def _cpu(f, *args):
    start = time.process_time()
    out = f(*args)
    return time.process_time() - start, out


def sizes_table(sizes, old_max: int, repeats: int, n_resamples: int) -> None:
    print(f"load average {os.getloadavg()[0]:.2f} (2 cores shared); {n_resamples} resamples asked; "
          "CPU seconds, best of each")
    print(f"{'pairs':>9} {'resamples':>9} {'new [s]':>9} {'old [s]':>9} {'old/new':>8} {'peak [MB]':>9}  methods")
    _new(*_pairs(100), 100)  # imports and first calls outside the timings
    _old(*_pairs(100), 100)
    for n in sizes:
        a, b = _pairs(n)
        new_t, old_t = [], []
        for _ in range(repeats):
            t, (comp, eff) = _cpu(_new, a, b, n_resamples)
            new_t.append(t)
            if n <= old_max:
                t, old = _cpu(_old, a, b, n_resamples)
                old_t.append(t)
                if n <= 2000:
                    agree = max(abs(x - y) / abs(y) for x, y in zip(
                        (comp.diff_low, comp.diff_high, comp.ratio_low, comp.ratio_high), np.ravel(old)))
                    assert agree < 1e-12, f"new and old intervals differ by {agree:.1e} at n = {n}"
        tracemalloc.start()
        _new(a, b, n_resamples)
        peak = tracemalloc.get_traced_memory()[1] / 1e6
        tracemalloc.stop()
        old_s = f"{min(old_t):9.2f}" if old_t else f"{'-':>9}"
        ratio = f"{min(old_t) / min(new_t):8.1f}" if old_t else f"{'-':>8}"
        print(f"{n:9d} {comp.resamples:9d} {min(new_t):9.2f} {old_s} {ratio} {peak:9.0f}  "
              f"interval {comp.method}; Wilcoxon {comp.wilcoxon_method}; median {eff['ci_method']}", flush=True)
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


def campaign(n_metrics: int) -> None:
    import pandas as pd

    from studies.analysis.statistics import compare_controllers, compare_effects, evaluate_claims
    from studies.experiment import Claim

    controllers, scenarios, draws = ("pid", "lqr", "hsmc", "nnsmc", "proposed"), ("s1", "s2"), 100_000
    rng = np.random.default_rng(1)
    frames = []
    for sc in scenarios:
        base = rng.lognormal(-3.0, 0.5, draws)
        for k, c in enumerate(controllers):
            cols = {f"m{j}": base * rng.lognormal(-0.1 * k, 0.3, draws) for j in range(n_metrics)}
            frames.append(pd.DataFrame({"scenario": sc, "controller": c, "draw": np.arange(draws), **cols}))
    table = pd.concat(frames, ignore_index=True)
    metrics = [f"m{j}" for j in range(n_metrics)]
    claim = Claim(name="m0 >= 30 % lower than pid", metric="m0", controller="proposed", baseline="pid",
                  min_reduction=0.3)
    print(f"load average {os.getloadavg()[0]:.2f}; {len(table):,} runs ({len(controllers)} controllers x "
          f"{len(scenarios)} scenarios x {draws:,} draws), {n_metrics} metric(s), default settings")
    total = 0.0
    for name, f in (("compare_controllers", lambda: compare_controllers(table, metrics=metrics, baseline="pid")),
                    ("compare_effects", lambda: compare_effects(table, metrics=metrics, baseline="pid")),
                    ("evaluate_claims (1 claim)", lambda: evaluate_claims(table, [claim]))):
        t, out = _cpu(f)
        total += t
        extra = f"; resamples {sorted(set(out['resamples']))}" if "resamples" in out else ""
        print(f"  {name:28s} {t:8.1f} s CPU for {len(out)} rows{extra}", flush=True)
    print(f"  total {total:.1f} s CPU; per metric {total / n_metrics:.1f} s; load average {os.getloadavg()[0]:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1e3,1e4,1e5,1e6", help="pair counts, comma-separated")
    ap.add_argument("--old-max", type=float, default=1e4, help="largest size the previous path runs at")
    ap.add_argument("--repeats", type=int, default=2, help="alternated runs per version and size")
    ap.add_argument("--resamples", type=int, default=9999, help="bootstrap resamples asked for")
    ap.add_argument("--campaign", action="store_true", help="time a synthetic 10^6-run campaign's statistics")
    ap.add_argument("--metrics", type=int, default=1, help="metrics of the --campaign table")
    args = ap.parse_args()
    if args.campaign:
        campaign(args.metrics)
    else:
        sizes_table([int(float(s)) for s in args.sizes.split(",")], int(args.old_max), args.repeats, args.resamples)


if __name__ == "__main__":
    main()

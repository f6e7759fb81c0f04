"""Benchmark: what cheaper TPE settings save per trial and what they cost the tuning's result.

``bench_tune.py``'s studies (five controllers x ``--trials`` trials x ``--draws`` draws of the
random-disturbance step), each run serially with :func:`studies.tuning.trials.run_trials` on a
journal file with its real closed loops, for each of ``--seeds`` sampler seeds, under each
setting of ``--settings`` (``CANDIDATES/STARTUP``: the TPE sampler's ``n_ei_candidates`` and
``n_startup_trials``; the tuning's own is ``24/10``, the first setting is the reference).
Printed per setting: the CPU per trial outside the evaluations (Optuna, the journal, the seals),
and the best training objective after the trials as a ratio to the reference setting's on the
same controller and seed (geometric mean, median, worst; how many are more than 10 % worse or
better), overall and per controller. Other settings give other trials: the ratio is the
settings' effect on a tuning's result, with its seed-to-seed spread.

Usage::

    python benchmarks/bench_tune_settings.py [--settings 24/10 8/10 24/20 12/15] [--seeds 8] [--trials 60] [--draws 20]
"""

from __future__ import annotations

import _common  # noqa: F401  (thread limits before numpy)

import argparse  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from _common import load, machine_line  # noqa: E402
from bench_tune import CONTROLLERS, bench_tuning, tpe_settings  # noqa: E402
from studies.tuning import trials  # noqa: E402
from studies.tuning.storage import journal_url  # noqa: E402


def run_setting(tuning, candidates: int, startup: int, seeds) -> dict:
    """``{(controller, seed): (best objective, ms CPU per trial outside the evaluations)}``."""
    out = {}
    with tpe_settings(candidates, startup):
        for seed in seeds:
            for c in CONTROLLERS:
                spent = [0.0]

                def evaluate(controller, gains):
                    t = time.process_time()
                    summary = tuning.objective.summarize(trials.evaluate_gains(tuning, controller, gains).runs)
                    spent[0] += time.process_time() - t
                    return summary

                with tempfile.TemporaryDirectory() as folder:
                    start = time.process_time()
                    study = trials.run_trials(tuning, c, seed, "single", journal_url(os.path.join(folder, "s.journal")),
                                              evaluate=evaluate)
                    cpu = time.process_time() - start
                    values = [t.value for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
                out[(c, seed)] = (min(values), 1e3 * (cpu - spent[0]) / len(values))
    return out


def _ratios_line(ratios) -> str:
    geo = math.exp(statistics.mean(math.log(r) for r in ratios))
    return (f"geometric mean {geo:.3f}, median {statistics.median(ratios):.3f}, worst {max(ratios):.2f}, "
            f"> 10 % worse {sum(r > 1.1 for r in ratios)}, > 10 % better {sum(r < 1 / 1.1 for r in ratios)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--settings", nargs="+", default=["24/10", "8/10", "24/20", "12/15"],
                    help="CANDIDATES/STARTUP per setting; the first is the reference")
    ap.add_argument("--seeds", type=int, default=8, help="sampler seeds 0 .. N-1")
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--draws", type=int, default=20)
    args = ap.parse_args()
    settings = [tuple(int(x) for x in s.split("/")) for s in args.settings]
    tuning = bench_tuning(args.trials, args.draws)
    print(machine_line())
    print(f"{len(CONTROLLERS)} controllers x {args.seeds} seeds x {args.trials} trials x {tuning.training.n_runs} "
          f"draws per setting, serial, journal storage")
    results = {}
    for cand, start in settings:
        results[(cand, start)] = run_setting(tuning, cand, start, range(args.seeds))
        print(f"  setting {cand}/{start} done; load {load():.2f}", flush=True)
    ref = results[settings[0]]
    for s in settings:
        r = results[s]
        ms = statistics.mean(v[1] for v in r.values())
        ratios = [r[k][0] / ref[k][0] for k in ref]
        print(f"{s[0]} EI candidates, {s[1]} start-up trials: {ms:.2f} ms CPU per trial outside the evaluations; "
              f"best objective / the reference's: {_ratios_line(ratios)}")
        for c in CONTROLLERS:
            print(f"    {c}: {_ratios_line([r[k][0] / ref[k][0] for k in ref if k[0] == c])}")
    la = os.getloadavg()
    print(f"load average (1, 5, 15 min): {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()

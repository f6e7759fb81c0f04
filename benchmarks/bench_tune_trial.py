"""Benchmark: what a tuning trial costs outside its closed loops (Optuna, the journal, the seals).

``bench_tune.py``'s studies (five controllers x ``--trials`` TPE trials x ``--draws`` draws of
the random-disturbance step), each run serially with :func:`studies.tuning.trials.run_trials`
on a journal file: first with the real evaluations (their summaries kept in memory), then
``--repeats`` times more with those summaries handed back at once, so that the same trials are
drawn (checked) and the CPU seconds are the trial loop's alone. Printed per controller: CPU
per trial outside the evaluation, of it the multivariate TPE draw (``sample_relative``), and
the best training objective; then the mean over the controllers. ``--candidates N`` sets the
TPE sampler's ``n_ei_candidates`` (Optuna's default, the tuning's, is 24): other trials, for
comparing the draw's cost and the tuning's result. The machine, load and threads are printed.

Usage::

    python benchmarks/bench_tune_trial.py [--trials 60] [--draws 20] [--seed 0] [--repeats 2] [--candidates 24]
"""

from __future__ import annotations

import _common  # noqa: F401  (thread limits before numpy)

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from _common import load, machine_line  # noqa: E402
from bench_tune import CONTROLLERS, bench_tuning, tpe_settings  # noqa: E402
from studies.tuning import Tuning  # noqa: E402
from studies.tuning import schedule, trials  # noqa: E402
from studies.tuning.storage import journal_url  # noqa: E402


def _study(tuning: Tuning, controller: str, seed: int, evaluate) -> tuple:
    """CPU seconds of one serial study, seconds in the TPE draw, its trials' (parameters, value)."""
    drawn = [0.0]
    inner = schedule.TrialSeededSampler.sample_relative

    def timed(self, study, trial, space):
        t = time.process_time()
        out = inner(self, study, trial, space)
        drawn[0] += time.process_time() - t
        return out

    schedule.TrialSeededSampler.sample_relative = timed
    try:
        with tempfile.TemporaryDirectory() as folder:
            url = journal_url(os.path.join(folder, "study.journal"))
            start = time.process_time()
            study = trials.run_trials(tuning, controller, seed, "single", url, evaluate=evaluate)
            cpu = time.process_time() - start
            done = sorted((t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"),
                          key=lambda t: t.user_attrs["slot"])
    finally:
        schedule.TrialSeededSampler.sample_relative = inner
    return cpu, drawn[0], [(t.params, t.value) for t in done]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="the studies' sampler seed")
    ap.add_argument("--repeats", type=int, default=2, help="timed runs on the kept evaluations")
    ap.add_argument("--candidates", type=int, default=24, help="TPE's n_ei_candidates")
    args = ap.parse_args()
    tuning = bench_tuning(args.trials, args.draws)
    print(machine_line())
    print(f"{len(CONTROLLERS)} studies x {args.trials} trials x {tuning.training.n_runs} draws, serial, journal "
          f"storage, sampler seed {args.seed}, {args.candidates} EI candidates")
    kept = {}

    def evaluate(controller, gains):
        key = (controller, json.dumps(gains, sort_keys=True, default=repr))
        if key not in kept:
            kept[key] = tuning.objective.summarize(trials.evaluate_gains(tuning, controller, gains).runs)
        return kept[key]

    with tpe_settings(candidates=args.candidates):
        per_trial, per_draw = [], []
        for c in CONTROLLERS:
            _, _, first = _study(tuning, c, args.seed, evaluate)  # the real evaluations, kept
            n = len(kept)
            runs = [_study(tuning, c, args.seed, evaluate) for _ in range(args.repeats)]
            if len(kept) != n or any(r[2] != first for r in runs):
                raise RuntimeError(f"{c}: the timed runs drew other trials than the first")
            cpu = [1e3 * r[0] / args.trials for r in runs]
            draw = [1e3 * r[1] / args.trials for r in runs]
            per_trial.append(min(cpu))
            per_draw.append(min(draw))
            print(f"  {c}: outside the evaluation {min(cpu):.2f}-{max(cpu):.2f} ms CPU per trial, of it the TPE draw "
                  f"{min(draw):.2f}-{max(draw):.2f} ms; best objective {min(v for _, v in first):.6g}; load {load():.2f}")
    print(f"mean over the controllers (the fastest run of each): {sum(per_trial) / len(per_trial):.2f} ms per trial, "
          f"of it the draw {sum(per_draw) / len(per_draw):.2f} ms")
    la = os.getloadavg()
    print(f"load average (1, 5, 15 min): {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()

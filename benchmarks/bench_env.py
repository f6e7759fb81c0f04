"""Vector-environment steps per second against single environments and the bare batched plant.

On the high-frequency scenario (``high-v1``, 8 Hz force on the trolley, N = 4 modes,
ETDRK4, dt = 0.1 s), with the same fixed random forces in every variant, this measures
environment steps per second (one step = one run advanced by one period) of

- ``single``: a loop over ``B`` :class:`~studies.interop.CraneEnv` (the naive vectorization),
- ``vector``: one :class:`~studies.interop.CraneVectorEnv` with ``num_envs = B``,
- ``plant``: the bare batched :meth:`ocp_crane.Plant.step` on ``(B, nx)`` states with each
  run's forcing (no observation, reward, envelope check or bookkeeping),

at B = 1 and B = 1024, in one process, inside one episode (no reset in the timed window; the
validity envelope is widened so that the random forces end no episode).
Targets at B = 1024: vector >= 50x single, vector >= 80 % of plant.

Run: ``OMP_NUM_THREADS=1 python benchmarks/bench_env.py [--steps N] [--repeats R]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from studies.experiment import ValidityEnvelope
from studies.interop import CraneEnv, CraneVectorEnv

SCENARIO = "high-v1"
# wide enough that random forces never end an episode inside the timed window (a terminated
# copy would reset and fall out of step: that is not the case measured here)
ENVELOPE = ValidityEnvelope(tip_fraction=1.0, track=(-100.0, 100.0))


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bench(B: int, steps: int, repeats: int) -> dict:
    actions = np.random.default_rng(0).uniform(-200.0, 200.0, size=(steps, B, 1))

    envs = [CraneEnv(SCENARIO, envelope=ENVELOPE) for _ in range(B)]

    def single():
        for i, e in enumerate(envs):
            e.reset(seed=i)
        t0 = time.perf_counter()
        for k in range(steps):
            a = actions[k]
            for i, e in enumerate(envs):
                e.step(a[i])
        return time.perf_counter() - t0

    venv = CraneVectorEnv(SCENARIO, num_envs=B, envelope=ENVELOPE)

    def vector():
        venv.reset(seed=0)
        t0 = time.perf_counter()
        for k in range(steps):
            _, _, term, trunc, _ = venv.step(actions[k])
        elapsed = time.perf_counter() - t0
        if term.any() or trunc.any():
            raise RuntimeError("an episode ended inside the timed window: use fewer --steps")
        return elapsed

    src = venv.source
    plant = src.plant
    forcing = src.episodes(range(B))[0]  # (B, K, n_forcing), the runs' disturbances
    Fk = [np.ascontiguousarray(forcing[:, k]) for k in range(steps)]
    U = [np.ascontiguousarray(actions[k, :, 0]) for k in range(steps)]

    def bare():
        X = np.broadcast_to(src.x0, (B, plant.model.nx)).copy()
        t0 = time.perf_counter()
        for k in range(steps):
            X = plant.step(X, U[k], k * src.dt, Fk[k], src.nominal_vector)
        return time.perf_counter() - t0

    out = {}
    for name, fn in (("single", single), ("vector", vector), ("plant", bare)):
        fn()  # warm up (compiled plant, caches)
        t = float(np.median([fn() for _ in range(repeats)]))
        out[name] = B * steps / t
    # the same trajectories: the vector env and the single envs agree (a benchmark of equals)
    single()
    vector()
    diff = max(float(np.abs(venv.states[i] - e.state).max()) for i, e in enumerate(envs))
    out["max_state_difference"] = diff
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50, help="periods per timed run (default 50, < 200)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per variant, median (default 3)")
    args = ap.parse_args()
    print(f"scenario {SCENARIO}, {args.steps} steps per timed run, median of {args.repeats}")
    print(f"{'B':>6} {'single [steps/s]':>17} {'vector [steps/s]':>17} {'plant [steps/s]':>16} "
          f"{'vector/single':>14} {'vector/plant':>13} {'max |dx|':>9}")
    for B in (1, 1024):
        r = bench(B, args.steps, args.repeats)
        print(f"{B:>6} {r['single']:>17.0f} {r['vector']:>17.0f} {r['plant']:>16.0f} "
              f"{r['vector'] / r['single']:>13.2f}x {100 * r['vector'] / r['plant']:>12.1f}% "
              f"{r['max_state_difference']:>9.1e}")
    print("targets at B = 1024: vector/single >= 50x, vector/plant >= 80 %")


if __name__ == "__main__":
    main()

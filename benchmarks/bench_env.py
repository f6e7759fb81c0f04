"""Vector-environment steps per second against single environments and the bare batched plant.

On the high-frequency scenario (``high-v1``, 8 Hz force on the trolley, N = 4 modes,
ETDRK4, dt = 0.1 s), with the same fixed random forces in every variant, this measures
environment steps per second (one step = one run advanced by one period) of

- ``single``: a loop over ``B`` :class:`~studies.interop.CraneEnv` (the naive vectorization),
- ``vector``: one :class:`~studies.interop.CraneVectorEnv` with ``num_envs = B``,
- ``plant``: the bare batched :meth:`ocp_crane.Plant.step` on ``(B, nx)`` states with each
  run's forcing (no observation, reward, envelope check or bookkeeping),
- ``kernel``: the plant's kernel alone on arrays bound once (:meth:`ocp_crane.Plant.bind`: no
  copy in or out), writing the states only (the environments also have it write the outputs
  their observations need): the floor any environment step pays,

inside one episode (no reset in the timed window; the validity envelope is widened so that
the random forces end no episode), and, over the scenario's whole duration (K periods), of

- ``closed_loop``: :func:`studies.run.closed_loop` with the PID controller, results included,
- ``kernel run``: what the same runs cost the kernel alone: closed_loop's storage (states,
  outputs and forces, run-major) allocated, bound and stepped K times with the inputs given,

at B = 1, 64 and 1024, in one process, CPU seconds, alternated rounds, medians (the ratios
also from each variant's fastest round, the least disturbed by other load). Targets
(issue 27): a single environment's step <= 40 us; the vector environment >= 90 % of the bare
kernel's steps per second; ``closed_loop`` <= 1.15x the kernel run.

With ``--baseline REV`` the rounds also run ``closed_loop`` and the PID controller of git
revision ``REV`` (``studies/run/simulation.py``, ``controllers/pid.py`` and its
``controllers/_common.py``, loaded beside today's: ``benchmarks/_baseline.py``) on the same
runs, and print its ratio to the same kernel run: old against new in one process.

Run: ``python benchmarks/bench_env.py [--steps N] [--repeats R] [--sizes 1 64 1024] [--baseline REV]``
"""

from __future__ import annotations

import _common  # noqa: F401  (thread limits before numpy)

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from _common import load, machine_line, median  # noqa: E402
from controllers import make_controller  # noqa: E402
from studies.experiment import ValidityEnvelope  # noqa: E402
from studies.interop import CraneEnv, CraneVectorEnv  # noqa: E402
from studies.run import closed_loop  # noqa: E402

SCENARIO = "high-v1"
# wide enough that random forces never end an episode inside the timed window (a terminated
# copy would reset and fall out of step: that is not the case measured here)
ENVELOPE = ValidityEnvelope(tip_fraction=1.0, track=(-100.0, 100.0))


def baseline_loop(rev: str):
    """``closed_loop`` and a PID maker of revision ``rev`` (loaded beside today's modules)."""
    from _baseline import load_module

    sim = load_module("studies.run._baseline_simulation", "studies.run", rev, "studies/run/simulation.py")
    common = load_module("controllers._baseline_common", "controllers", rev, "controllers/_common.py")
    pid = load_module("controllers._baseline_pid", "controllers", rev, "controllers/pid.py")
    pid.ClampedIntegrator = common.ClampedIntegrator  # its own integrator, not today's
    return sim.closed_loop, lambda design_params, dt: pid.PidController(design_params=design_params, dt=dt)


def bench(B: int, steps: int, repeats: int, baseline=None) -> dict:
    actions = np.random.default_rng(0).uniform(-200.0, 200.0, size=(steps, B, 1))

    envs = [CraneEnv(SCENARIO, envelope=ENVELOPE) for _ in range(B)]

    def single():
        for i, e in enumerate(envs):
            e.reset(seed=i)
        t0 = time.process_time()
        for k in range(steps):
            a = actions[k]
            for i, e in enumerate(envs):
                e.step(a[i])
        return time.process_time() - t0

    venv = CraneVectorEnv(SCENARIO, num_envs=B, envelope=ENVELOPE)

    def vector():
        venv.reset(seed=0)
        t0 = time.process_time()
        for k in range(steps):
            _, _, term, trunc, _ = venv.step(actions[k])
        elapsed = time.process_time() - t0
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
        t0 = time.process_time()
        for k in range(steps):
            X = plant.step(X, U[k], k * src.dt, Fk[k], src.nominal_vector)
        return time.process_time() - t0

    nx = plant.model.nx
    Xk = np.empty((steps + 1, B, nx))
    Uk = np.ascontiguousarray(actions[:, :, 0])
    Fs = np.ascontiguousarray(forcing[:, :steps].transpose(1, 0, 2))
    bound = plant.bind(src.nominal_vector, x=Xk[:-1], u=Uk, forcing=Fs, out=Xk[1:])

    def kernel():
        Xk[0] = src.x0
        t0 = time.process_time()
        for k in range(steps):
            bound.step(k, k * src.dt)
        return time.process_time() - t0

    # the whole scenario: closed_loop against the kernel stepping the same runs into the same storage
    sc, K = src.scenario, src.K
    seeds = sc.run_seeds(B)
    F_all = np.ascontiguousarray(sc.forcing(seeds, plant.n_sines))  # (K, B, n_forcing)
    R = sc.reference_array()
    x0 = plant.model.rest_state(sc.x0)
    U_all = np.random.default_rng(1).uniform(-200.0, 200.0, size=(K, B))
    n_y = plant.model.output_matrix.shape[0]

    def timed_loop(run, make):
        def loop():
            ctrl = make(design_params=sc.design_params, dt=sc.dt)
            t0 = time.process_time()
            run(plant, ctrl, reference=R, forcing=F_all, x0=x0, seeds=seeds, params=sc.plant)
            return time.process_time() - t0
        return loop

    loop = timed_loop(closed_loop, lambda **kw: make_controller("pid", **kw))

    def kernel_run():
        t0 = time.process_time()
        states, outputs, forces = np.empty((B, K + 1, nx)), np.empty((B, K + 1, n_y)), np.empty((B, K + 1, 2))
        states[:, 0] = x0
        by_sample = states.transpose(1, 0, 2)
        run = plant.bind(plant.param_vector(sc.plant), x=by_sample, u=U_all, forcing=F_all, out=by_sample[1:],
                         outputs=outputs.transpose(1, 0, 2)[1:], forces=forces.transpose(1, 0, 2))
        for k in range(K):
            run.step(k, k * src.dt)
        return time.process_time() - t0

    variants = {"single": single, "vector": vector, "plant": bare, "kernel": kernel, "closed_loop": loop,
                "kernel_run": kernel_run}
    if baseline is not None:
        variants["closed_loop_old"] = timed_loop(*baseline)
    for fn in variants.values():
        fn()  # warm up (compiled plant, caches)
    # each variant returns its own timed window (CPU seconds); alternated rounds
    seconds = {n: [] for n in variants}
    for r in range(repeats):
        for n in (list(variants) if r % 2 == 0 else list(variants)[::-1]):
            seconds[n].append(variants[n]())
    out = {n: B * steps / median(ts) for n, ts in seconds.items()}
    loops = [n for n in ("closed_loop", "closed_loop_old") if n in seconds]
    for n in (*loops, "kernel_run"):
        out[n] = B * K / median(seconds[n])
    # the same ratios from the fastest rounds (the least disturbed by other load)
    out["vector/kernel min"] = min(seconds["kernel"]) / min(seconds["vector"])
    for n in loops:
        out[f"{n}/kernel run min"] = min(seconds[n]) / min(seconds["kernel_run"])
    # the same trajectories: the vector env and the single envs agree (a benchmark of equals)
    single()
    vector()
    diff = max(float(np.abs(venv.states[i] - e.state).max()) for i, e in enumerate(envs))
    out["max_state_difference"] = diff
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50, help="periods per timed run (default 50, < 200)")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per variant, median (default 5)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024], help="batch sizes B")
    ap.add_argument("--baseline", metavar="REV", help="also closed_loop and PID of this git revision, alternated")
    args = ap.parse_args()
    baseline = None if args.baseline is None else baseline_loop(args.baseline)
    print(machine_line())
    print(f"scenario {SCENARIO}, {args.steps} steps per timed env run, closed_loop (PID) and the kernel run over "
          f"the whole scenario; CPU seconds, median of {args.repeats} alternated rounds; steps/s = run-steps/s")
    print("ratios from the medians, [from the fastest rounds]")
    print(f"{'B':>6} {'single [us/step]':>17} {'vector [steps/s]':>17} {'plant [steps/s]':>16} "
          f"{'kernel [steps/s]':>17} {'vector/plant':>13} {'vector/kernel':>22} {'closed_loop [steps/s]':>22} "
          f"{'kernel run [steps/s]':>21} {'closed_loop/kernel run [time]':>30} {'max |dx|':>9}")
    for B in args.sizes:
        r = bench(B, args.steps, args.repeats, baseline)
        print(f"{B:>6} {1e6 / r['single']:>17.2f} {r['vector']:>17.0f} {r['plant']:>16.0f} "
              f"{r['kernel']:>17.0f} {100 * r['vector'] / r['plant']:>12.1f}% "
              f"{100 * r['vector'] / r['kernel']:>12.1f}% [{100 * r['vector/kernel min']:>5.1f}%] "
              f"{r['closed_loop']:>22.0f} {r['kernel_run']:>21.0f} "
              f"{r['kernel_run'] / r['closed_loop']:>20.3f}x [{r['closed_loop/kernel run min']:.3f}x] "
              f"{r['max_state_difference']:>9.1e}", flush=True)
        if baseline is not None:
            print(f"{'':>6} closed_loop of {args.baseline}: {r['closed_loop_old']:.0f} steps/s, "
                  f"{r['kernel_run'] / r['closed_loop_old']:.3f}x [{r['closed_loop_old/kernel run min']:.3f}x] the "
                  f"kernel run (today's: {r['kernel_run'] / r['closed_loop']:.3f}x [{r['closed_loop/kernel run min']:.3f}x])",
                  flush=True)
    print(f"targets: a single environment's step <= 40 us; vector/kernel >= 90 %; closed_loop <= 1.15x the kernel "
          f"run; load average now {load():.2f}")


if __name__ == "__main__":
    main()

"""Per-step compute time of every controller, single run and batched, and a 20 s run's cost.

Prints figures and ratios against PID measured in the same process (no timed assertions)::

    python benchmarks/bench_controllers.py [--batch 1000] [--steps 200] [--repeat 5]
    python benchmarks/bench_controllers.py --figures     # closed-loop figures, no timing
    python benchmarks/bench_controllers.py --nmpc        # NMPC too (few samples, scaled to B)

Columns: per-step wall time of ``controller.step`` (the best over repeats of the mean over
``--steps`` steps, base-class validation and clipping included; the best, not the median,
because the machine is shared and other load only ever adds time; the repeats are taken
in turn over the controllers, so a burst of load hits them alike) for one run and for a
batch of ``B`` runs, the per-run cost in the batch, and each ratio to PID. Then where the
proposed controller's batch step goes: the whole step, the control law alone (``_step``,
without the base class's checks and clipping), without the NN, the compiled CasADi law
alone and the torch NN alone (each timed on its own, so with warmer caches than inside the
step: the parts add up to less than the whole). Then the wall
time of a 20 s closed loop (plant included) of the proposed controller against PID, for
one run and for ``B`` runs, with the controller's share of it.

``--figures`` prints instead the closed-loop figures of issue 3: per controller on the
faithful plant, smooth reference (quintic 0 -> 1.2 m in 5 s), no disturbance, 20 s: the
2 % and 5 % settling times, MSE, max error, chattering energy (``studies.metrics``, docs/decisions.md#metric-definitions);
then the NN ablation of the proposed controller: steady error (mean over 15-20 s) holding
``x_d = 0`` against a constant +30 N on the trolley, without the NN, with it, and with the
learning rates scaled, over seeds 0-9.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


NMPC_STEPS = 10
NMPC_BATCH = 4


def _inputs(B: int, K: int, seed: int = 0):
    """Synthetic measurements (K, B, 5) and references (K, B, 3) near a rest-to-rest move."""
    rng = np.random.default_rng(seed)
    t = np.arange(K)[:, None] * 0.1
    phase = rng.uniform(0, 2 * np.pi, (1, B))
    x = 1.2 * (1 - np.cos(0.3 * t + phase)) / 2
    y = np.stack([x, 0.18 * np.sin(0.3 * t + phase), 0.01 * np.sin(3.7 * t + phase),
                  0.037 * np.cos(3.7 * t + phase), 0.002 * np.sin(3.7 * t + phase)], -1)
    r = np.stack([np.full((K, B), 1.2), np.zeros((K, B)), np.zeros((K, B))], -1)
    return y, r


def per_step(name: str, B: int, K: int, repeat: int) -> float:
    """Best over ``repeat`` of the mean wall time [s] of one ``step`` of a batch of ``B``."""
    from controllers import make_controller

    ctrl = make_controller(name)
    y, r = _inputs(B, K)
    best = []
    for _ in range(repeat):
        ctrl.reset(seed=list(range(B)) if B > 1 else 0, batch_size=B)
        start = time.perf_counter()
        for k in range(K):
            ctrl.step(0.1 * k, y[k], r[k])
        best.append((time.perf_counter() - start) / K)
    return float(np.min(best))


def per_step_interleaved(names, B: int, K: int, repeat: int) -> dict:
    """:func:`per_step` for several controllers, the repeats taken in turn over them.

    One repeat of each controller, then the next round: a burst of load on the shared
    machine lands on every controller alike instead of on whichever was being timed.
    """
    from controllers import make_controller

    ctrls = {n: make_controller(n) for n in names}
    y, r = _inputs(B, K)
    best = {n: np.inf for n in names}
    for _ in range(repeat):
        for n, ctrl in ctrls.items():
            ctrl.reset(seed=list(range(B)) if B > 1 else 0, batch_size=B)
            start = time.perf_counter()
            for k in range(K):
                ctrl.step(0.1 * k, y[k], r[k])
            best[n] = min(best[n], (time.perf_counter() - start) / K)
    return best


def breakdown(B: int, K: int, repeat: int) -> dict:
    """Per-step time [s] of the parts of the proposed controller's step for a batch of ``B``."""
    from dataclasses import replace

    from controllers import make_controller

    y, r = _inputs(B, K)
    parts = {}
    full = make_controller("proposed")
    bare = make_controller("proposed", gains=replace(full.gains, compensator=False))
    pid = make_controller("pid")
    u_psi = np.empty(B)
    cases = {
        "PID step (whole)": lambda k: pid.step(0.1 * k, y[k], r[k]),
        "PID _step (control law only)": lambda k: pid._step(0.1 * k, y[k], r[k]),
        "proposed step (whole)": lambda k: full.step(0.1 * k, y[k], r[k]),
        "proposed _step (control law only)": lambda k: full._step(0.1 * k, y[k], r[k]),
        "proposed _step without the NN": lambda k: bare._step(0.1 * k, y[k], r[k]),
        "proposed compiled law alone (CasADi)": lambda k: full._trigger(),
        "proposed NN alone (torch)": lambda k: full._network(u_psi),
    }
    for label, f in cases.items():
        best = []
        for _ in range(repeat):
            for c in (full, bare, pid):
                c.reset(seed=list(range(B)), batch_size=B)
                c.step(0.0, y[0], r[0])  # the law's buffers point at real data
            start = time.perf_counter()
            for k in range(K):
                f(k)
            best.append((time.perf_counter() - start) / K)
        parts[label] = float(np.min(best))
    return parts


def run_cost(name: str, B: int, repeat: int) -> tuple[float, float]:
    """Best wall time [s] of a 20 s closed loop of ``B`` runs, and the controller's share of it [s]."""
    from controllers import make_controller
    from ocp_crane import CraneModel, CraneParams, Plant
    from studies.run import closed_loop

    plant = Plant(CraneModel(CraneParams()), dt=0.1)
    t = np.arange(201) * 0.1
    s = np.clip(t / 5.0, 0, 1)
    ref = np.stack([1.2 * (10 * s**3 - 15 * s**4 + 6 * s**5),
                    1.2 * (30 * s**2 - 60 * s**3 + 30 * s**4) / 5 * (t < 5),
                    1.2 * (60 * s - 180 * s**2 + 120 * s**3) / 25 * (t < 5)], 1)
    ctrl = make_controller(name)
    walls, shares = [], []
    for _ in range(repeat):
        start = time.perf_counter()
        res = closed_loop(plant, ctrl, reference=ref, seeds=list(range(B)))
        walls.append(time.perf_counter() - start)
        shares.append(float(np.sum(res[0].compute_time)) * B)
    return float(np.min(walls)), float(np.min(shares))


def figures() -> None:
    """Print the smooth-run table and the NN ablation (see the module docstring)."""
    from dataclasses import replace

    from controllers import CONTROLLER_NAMES, make_controller
    from controllers.proposed import ProposedController, ProposedGains
    from ocp_crane import CraneModel, CraneParams, Plant, forcing_vector
    from studies import metrics
    from studies.experiment import Quintic
    from studies.run import closed_loop

    plant = Plant(CraneModel(CraneParams()), dt=0.1)
    ref = Quintic().sample(np.arange(201) * 0.1)
    names = list(CONTROLLER_NAMES)
    print("smooth reference, faithful plant, no disturbance, 20 s (settling from t = 0, the move's start)")
    print(f"{'controller':<10} {'t_s 2% [s]':>10} {'t_s 5% [s]':>10} {'MSE [m^2]':>11} {'max|e| [m]':>11} "
          f"{'chattering [N^2/s]':>19} {'TV [N]':>8} {'max|u| [N]':>10}")
    for n in names:
        res = closed_loop(plant, make_controller(n), reference=ref, seeds=0)[0]
        print(f"{n:<10} {metrics.settling_time(res):10.1f} {metrics.settling_time(res, band=0.05):10.1f} "
              f"{metrics.mse(res):11.3e} {metrics.max_error(res):11.4f} {metrics.chattering_energy(res):19.4g} "
              f"{metrics.total_variation(res):8.1f} {np.max(np.abs(res.inputs)):10.1f}")
    K, seeds, F = 200, list(range(10)), 30.0
    hold = np.zeros((K + 1, 3))
    forcing = np.tile(forcing_vector(trolley_held=F), (K, 1))
    base = ProposedGains()
    variants = [("no NN", replace(base, compensator=False)), ("published eta", base)] + [
        (f"eta x {s:g}", replace(base, eta_min=base.eta_min * s, eta_max=base.eta_max * s))
        for s in (1e2, 1e3, 1e4, 1e5)]
    print(f"\nNN ablation: hold x_d = 0 against {F:+.0f} N on the trolley, 20 s, seeds 0-9")
    print(f"{'variant':<14} {'steady e [m]':>13} {'(std)':>9} {'vs no NN':>9} {'chattering [N^2/s]':>19}")
    ref_err = None
    for label, g in variants:
        runs = closed_loop(plant, ProposedController(gains=g), reference=hold, forcing=forcing, seeds=seeds)
        err = np.array([np.mean(r.error[r.time >= 15.0]) for r in runs])
        chat = np.mean([metrics.chattering_energy(r) for r in runs])
        ref_err = err.mean() if ref_err is None else ref_err
        print(f"{label:<14} {err.mean():+13.5f} {err.std():9.5f} {err.mean() / ref_err - 1:+9.2%} {chat:19.4g}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--figures", action="store_true", help="closed-loop figures instead of timings")
    ap.add_argument("--nmpc", action="store_true",
                    help=f"also time NMPC ({NMPC_STEPS} samples of {NMPC_BATCH} runs, scaled to B)")
    args = ap.parse_args(argv)
    if args.figures:
        figures()
        return
    import torch

    from controllers import CONTROLLER_NAMES

    # NMPC solves one OCP per run and sample (about 0.1 s each): a batch of 1000 would take
    # hours, so it is timed only with --nmpc, on NMPC_STEPS samples of NMPC_BATCH runs.
    names = [n for n in CONTROLLER_NAMES if n != "nmpc" or args.nmpc]
    B, K = args.batch, args.steps
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, B = {B}, {K} steps, "
          f"best of {args.repeat}")
    fast = [n for n in names if n != "nmpc"]
    single = per_step_interleaved(fast, 1, K, args.repeat)
    batch = per_step_interleaved(fast, B, K, args.repeat)
    rows = {n: (single[n], batch[n]) for n in fast}
    if "nmpc" in names:
        rows["nmpc"] = (per_step("nmpc", 1, NMPC_STEPS, 1),
                        per_step("nmpc", NMPC_BATCH, NMPC_STEPS, 1) * B / NMPC_BATCH)  # scaled to B runs
    ps, pb = rows["pid"]
    print(f"{'controller':<10} {'single [us]':>12} {'x PID':>7} {'batch [us]':>12} {'per run [us]':>13} "
          f"{'x PID':>7}")
    for n, (single, batch) in rows.items():
        print(f"{n:<10} {single * 1e6:12.1f} {single / ps:7.2f} {batch * 1e6:12.1f} "
              f"{batch / B * 1e6:13.3f} {batch / pb:7.2f}")
    print(f"\nwhere the proposed controller's time goes, B = {B} [us per batch step]:")
    for label, sec in breakdown(B, K, args.repeat).items():
        print(f"  {label:<36} {sec * 1e6:9.1f}")
    print("\n20 s closed loop (200 samples), plant included:")
    for b in (1, B):
        wp, cp = run_cost("pid", b, args.repeat if b == 1 else 1)
        wq, cq = run_cost("proposed", b, args.repeat if b == 1 else 1)
        print(f"  B = {b:<5} PID {wp:8.3f} s (controller {cp:7.4f} s)   proposed {wq:8.3f} s "
              f"(controller {cq:7.4f} s)   wall ratio {wq / wp:5.2f}, controller ratio {cq / cp:5.2f}")


if __name__ == "__main__":
    main()

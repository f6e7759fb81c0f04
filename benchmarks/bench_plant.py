"""The batched plant kernel against the stepper it replaced, and the closed loop against the bare kernel.

In one process, alternated (old, new, new, old, ...), CPU time (one BLAS thread):

1. **µs per run-step** at B = 1, 64, 1024: the old ``Plant.step`` (CasADi's compiled period
   map, arguments converted to ``DM`` per call; the code at the baseline revision,
   ``benchmarks/_baseline.py``) against the new ``Plant.step`` (the kernel through the array
   interface) and the new bound batch (:meth:`ocp_crane.Plant.bind`: no conversion). Every run
   has its own parameters and forcing (two sinusoids and a held noise, as the ``random``
   scenario), ETDRK4, N = 4, dt = 0.1 s; the per-run set-up is done before the timing.
2. **closed_loop against the bare kernel**: PID closed loops of B = 250 runs over 20 s, and
   the bare kernel stepping the same runs with the inputs they recorded (target <= 1.15);
   the controller's own time (its ``compute_time``) is printed apart.
3. ``--solve-ivp``: the stepper against scipy's ``solve_ivp`` on a 20 s PD closed loop
   (``ocp_crane.reference``, the loosest tolerance whose state error is <= 1e-3, issue 2).

Run: ``python benchmarks/bench_plant.py [--repeats 5] [--baseline REV] [--solve-ivp]``
"""

from __future__ import annotations

import _common  # noqa: F401  (thread limits before numpy)

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from _common import alternated, machine_line, median  # noqa: E402
from ocp_crane import CraneModel, CraneParams, Plant, Sinusoid, forcing_vector  # noqa: E402

DT = 0.1
#: Run-steps per timing (about): batch size x periods.
WORK = 40_000


def _runs(B: int, K: int, seed: int = 0):
    """Parameters, forcing (K, B, n_forcing) and inputs (K, B) of B runs."""
    rng = np.random.default_rng(seed)
    draws = [CraneParams(m_t=m, m_r=mr, EI=e, C_a=ca, C_d=cd)
             for m, mr, e, ca, cd in zip(rng.uniform(80, 120, B), rng.uniform(40, 60, B),
                                         np.exp(rng.uniform(np.log(1.2e6), np.log(1.8e6), B)),
                                         rng.uniform(0.6, 1.0, B), rng.uniform(0.6, 1.0, B))]
    sines = [Sinusoid(20.0, 0.3), Sinusoid(20.0, 5.0)]
    F = np.array([[forcing_vector(sines, trolley_held=h) for h in row] for row in rng.normal(0, 20, (K, B))])
    U = 150.0 * np.sin(np.linspace(0, 6, K))[:, None] * np.ones(B)
    return draws, F, U


def per_run_step(old_cls, repeats: int) -> None:
    model = CraneModel(CraneParams())
    old, new = old_cls(model, dt=DT), Plant(model, dt=DT)
    print("\n1. plant step, us per run-step (CPU; per-run parameters and forcing; set-up done before)")
    print(f"   {'B':>5} {'old step':>10} {'new step':>10} {'new bound':>10} {'old/new':>8} {'old/bound':>9}")
    for B in (1, 64, 1024):
        K = max(20, WORK // B)
        draws, F, U = _runs(B, K)
        P_old = np.stack([old.param_vector(p) for p in draws])
        P_new = new.prepare(draws)
        if B == 1:  # the one-run call: every argument one-dimensional
            P_old, P_new, F, U = P_old[0], P_new[0], F[:, 0], U[:, 0]
        x0 = model.rest_state() if B == 1 else np.zeros((B, model.nx))

        def loop(plant, P):
            def run():
                x = x0
                for k in range(K):
                    x = plant.step(x, U[k], k * DT, F[k], P)
            return run

        states = np.zeros((B, K + 1, model.nx))
        by_k = states.transpose(1, 0, 2)
        Fb = F.reshape(K, B, -1)
        bound = new.bind(P_new, x=by_k, u=U.reshape(K, B), forcing=Fb, out=by_k[1:])

        def bound_run():
            for k in range(K):
                bound.step(k, k * DT)

        for fn in (loop(old, P_old), loop(new, P_new), bound_run):
            fn()  # warm: the per-run set-up and the call buffers
        t = alternated({"old": loop(old, P_old), "new": loop(new, P_new), "bound": bound_run}, repeats)
        us = {k: median(v) / (B * K) * 1e6 for k, v in t.items()}
        print(f"   {B:>5} {us['old']:>10.3f} {us['new']:>10.3f} {us['bound']:>10.3f} "
              f"{us['old'] / us['new']:>7.2f}x {us['old'] / us['bound']:>8.2f}x")


def closed_loop_vs_kernel(old_sim, old_cls, repeats: int) -> None:
    from controllers import make_controller
    from studies.run.simulation import closed_loop

    model = CraneModel(CraneParams())
    new, old = Plant(model, dt=DT), old_cls(model, dt=DT)
    B, K = 250, 200
    draws, F, _ = _runs(B, K, seed=1)
    R = np.zeros((K + 1, 3))
    R[:, 0] = 1.2
    seeds = list(range(B))
    runs = closed_loop(new, make_controller("pid"), reference=R, forcing=F, seeds=seeds, params=draws)
    U = np.ascontiguousarray(np.stack([r.inputs[:K] for r in runs], axis=1))
    P = new.prepare(draws)
    states = np.zeros((B, K + 1, model.nx))
    outputs = np.zeros((B, K + 1, model.output_matrix.shape[0]))
    by_k = states.transpose(1, 0, 2)
    bound = new.bind(P, x=by_k, u=U, forcing=F, out=by_k[1:], outputs=outputs.transpose(1, 0, 2)[1:])
    ctrl_time = []

    def bare():
        for k in range(K):
            bound.step(k, k * DT)

    def loop(plant, fn, record=False):
        def run():
            res = fn(plant, make_controller("pid"), reference=R, forcing=F, seeds=seeds, params=draws)
            if record:  # the controller's own step (compute_time is per run: B runs per call)
                ctrl_time.append(float(np.sum(res[0].compute_time)) * B)
        return run

    loop(old, old_sim.closed_loop)()  # warm: the old plant's per-draw set-up
    t = alternated({"bare": bare, "closed_loop": loop(new, closed_loop, record=True),
                    "old closed_loop": loop(old, old_sim.closed_loop)}, repeats)
    m = {k: median(v) for k, v in t.items()}
    ctrl = median(ctrl_time)
    print(f"\n2. closed loop, PID, B = {B}, {K} periods (CPU, median of {repeats})")
    print(f"   bare kernel      {m['bare']:.3f} s  {B / m['bare']:7.0f} runs/s")
    print(f"   closed_loop      {m['closed_loop']:.3f} s  {B / m['closed_loop']:7.0f} runs/s  "
          f"= {m['closed_loop'] / m['bare']:.2f}x the bare kernel (target <= 1.15); the controller's own "
          f"step {ctrl:.3f} s ({ctrl / m['bare']:.2f}x the kernel)")
    print(f"   old closed_loop  {m['old closed_loop']:.3f} s  {B / m['old closed_loop']:7.0f} runs/s  "
          f"(new {m['old closed_loop'] / m['closed_loop']:.2f}x faster)")


def solve_ivp_comparison() -> None:
    """The issue-2 figure: the stepper against solve_ivp on a 20 s PD closed loop."""
    from scipy.integrate import solve_ivp

    from ocp_crane.reference import numpy_rhs

    K, target = int(round(20.0 / DT)), 1.2

    def pd(x_pos, x_vel):
        return float(np.clip(-100.0 * (x_pos - target) - 150.0 * x_vel, -200.0, 200.0))

    def run_project(plant, forcing):
        x = plant.model.rest_state()
        xs = [x]
        nz = plant.model.nz
        for k in range(K):
            x = plant.step(x, pd(x[0], x[nz]), k * DT, forcing)
            xs.append(x)
        return np.array(xs)

    def run_scipy(f, nx, nz, method, rtol, atol):
        x = np.zeros(nx)
        xs = [x]
        for k in range(K):
            u = pd(x[0], x[nz])
            sol = solve_ivp(lambda t, s: f(t, s, u, 50.0 * np.sin(2 * np.pi * 8.0 * t), 0.0), (k * DT, (k + 1) * DT),
                            x, method=method, rtol=rtol, atol=atol)
            x = sol.y[:, -1]
            xs.append(x)
        return np.array(xs)

    def best_time(fn, repeats):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = fn()
            times.append(time.perf_counter() - t0)
        return float(np.median(times)), out

    params = CraneParams()
    model = CraneModel(params)
    plant = Plant(model, dt=DT)
    forcing = forcing_vector([Sinusoid(50.0, 8.0)])
    f = numpy_rhs(params)
    nx, nz = model.nx, model.nz
    ref = run_scipy(f, nx, nz, "DOP853", 1e-11, 1e-11)
    t_proj, xs_proj = best_time(lambda: run_project(plant, forcing), 30)
    best = None
    for method in ("RK45", "DOP853", "LSODA", "BDF", "Radau"):
        for rtol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
            t1 = time.perf_counter()
            xs = run_scipy(f, nx, nz, method, rtol, rtol * 1e-2)
            elapsed = time.perf_counter() - t1
            err = np.abs(xs - ref).max()
            if err <= 1e-3:
                t_med, _ = best_time(lambda: run_scipy(f, nx, nz, method, rtol, rtol * 1e-2), 3)
                if best is None or t_med < best[0]:
                    best = (t_med, method, rtol, err)
                break
            if elapsed > 5.0:
                break
    t_ivp, method, rtol, err_ivp = best
    print(f"\n3. one 20 s PD run: project stepper {t_proj * 1e3:.2f} ms (state error "
          f"{np.abs(xs_proj - ref).max():.2e}); solve_ivp best ({method}, rtol={rtol:.0e}) {t_ivp * 1e3:.1f} ms "
          f"(state error {err_ivp:.2e}): {t_ivp / t_proj:.1f}x (target >= 40x)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline", default=None, help="git revision of the old path (default: before the kernel)")
    ap.add_argument("--solve-ivp", action="store_true", help="also the comparison with scipy's solve_ivp")
    args = ap.parse_args(argv)
    from _baseline import Baseline

    base = Baseline(args.baseline)
    print(machine_line())
    print(f"old path: revision {base.revision[:12]}; new: the working tree")
    per_run_step(base.plant.Plant, args.repeats)
    closed_loop_vs_kernel(base.simulation, base.plant.Plant, args.repeats)
    if args.solve_ivp:
        solve_ivp_comparison()
    print(machine_line())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

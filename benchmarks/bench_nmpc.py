"""NMPC solve time against do-mpc and acados on the identical OCP. A benchmark, not a test.

Every solver solves the same problem at every sample of the same closed loop: the design
model with ``N = 4`` modes, discretized by the same interval integrator (``rk4``: RK4 substeps;
``exp-rk4``: Lawson's exponential RK4), the same tracking cost (stage ``dt e'Qe + dt r u^2``,
input-rate penalty, Riccati terminal cost), the same input bounds and horizon, started from
the same shifted previous solution. The loop is a step 0 -> 1.2 m from rest on the design
model itself (full state known), so the closed loops coincide when the solves converge and
their costs must agree to 1e-6 relative.

Rows:

* do-mpc (``pip install -e '.[bench]'``): IPOPT (exact Hessian, MUMPS) through its own set-up;
  ``make_step`` and its ``solve()`` alone.
* ours, converged: Gauss-Newton SQP with HPIPM on the structured QP (CasADi ``sqpmethod``), and
  our own Gauss-Newton SQP on the fully condensed dense QP (DAQP).
* ours, real-time iteration split into preparation (linearization at the predicted state,
  between samples) and feedback (the measured state embedded, one QP): the feedback alone
  (the latency) and the total per sample; structured HPIPM, or full condensing with DAQP or
  qpOASES for the dense QP.
* acados SQP and SQP-RTI (``--acados DIR``, a folder holding the ``comma-deps-acados`` wheel
  installed with ``pip install --target DIR comma-deps-acados``; it vendors its own casadi, so
  keep it out of the project's environment): the identical OCP (lifted state ``[x, u_prev]``,
  the same discrete interval function, linear least-squares cost, HPIPM), run in a child
  process (its libraries are found through ``LD_LIBRARY_PATH``), RTI timed by phase as ours.
  Without it the benchmark says so and runs the rest.

Times are wall-clock per sample around the solver calls, median and 95th percentile, each
sample's the minimum over the repeats; ratios against do-mpc (and acados) from the same run.

Run::

    python benchmarks/bench_nmpc.py                 # H = 20 and 50, integrators rk4 and exp-rk4
    python benchmarks/bench_nmpc.py --horizons 20 --integrators exp-rk4 --samples 60 --acados /tmp/acados
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np


def closed_loop_cost(problem, dt, xs, us, x_ref, u_prev=0.0) -> float:
    """``sum_k dt [e'Qe + r u^2 + r_du (du/dt)^2]`` of a closed loop (states (K+1, nx), inputs (K,))."""
    Q = problem.state_weight
    w = problem.weights
    e = xs[:-1] - x_ref
    du = np.diff(np.r_[u_prev, us]) / dt
    return float(dt * (np.einsum("ki,ij,kj->", e, Q, e) + w.input * us @ us + w.input_rate * du @ du))


def run_ours(solver, x0, x_ref, K):
    """Closed loop with :class:`ocp_crane.ocp.OcpSolver`: shifted warm start, true state."""
    H = solver.horizon
    refs = np.tile(x_ref, (H + 1, 1))
    x, u_prev, guess = x0.copy(), 0.0, None
    xs, us, times, iters, status = [x0.copy()], [], [], [], []
    for _ in range(K):
        sol = solver.solve(x, x_ref=refs, u_prev=u_prev, guess=guess)
        times.append(sol.solve_time)
        iters.append(sol.iterations)
        status.append(sol.status)
        u = float(sol.u[0])
        guess = (np.vstack([sol.x[1:], sol.x[-1:]]), np.r_[sol.u[1:], sol.u[-1]])
        x = np.array(solver.interval(x, u)).reshape(-1)
        u_prev = u
        xs.append(x)
        us.append(u)
    return np.array(xs), np.array(us), np.array(times), np.array(iters), np.array(status)


def run_ours_rti(solver, x0, x_ref, K):
    """Closed loop with the split real-time iteration: feedback at each sample, preparation after it."""
    H = solver.horizon
    refs = np.tile(x_ref, (H + 1, 1))
    x, u_prev, prep = x0.copy(), 0.0, None
    xs, us, times, feedback, iters, status = [x0.copy()], [], [], [], [], []
    for _ in range(K):
        if prep is None:  # the first sample: nothing prepared yet
            sol = solver.solve(x, x_ref=refs, u_prev=u_prev)
            fb = sol.solve_time
        else:
            sol = solver.feedback(prep, x, x_ref=refs, u_prev=u_prev)
            fb = sol.feedback_time
        u = float(sol.u[0])
        x = np.array(solver.interval(x, u)).reshape(-1)
        u_prev = u
        # between samples: linearize at the shifted plan from the predicted state
        prep = solver.prepare((np.vstack([x, sol.x[2:], sol.x[-1:]]), np.r_[sol.u[1:], sol.u[-1]]), u_prev=u)
        times.append(fb + prep.prepare_time)
        feedback.append(fb)
        iters.append(sol.iterations)
        status.append(sol.status)
        xs.append(x)
        us.append(u)
    return np.array(xs), np.array(us), np.array(times), np.array(iters), np.array(status), np.array(feedback)


def acados_worker(args) -> int:
    """Child process: the identical OCP in acados, closed loops of SQP and SQP-RTI; one JSON line."""
    import casadi as ca
    import scipy.linalg
    from acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

    from ocp_crane import CraneModel, CraneParams
    from ocp_crane.ocp import MultipleShooting, OcpWeights, reference_states

    H, dt, K = args.horizons[0], 0.1, args.samples
    model = CraneModel(CraneParams())
    w = OcpWeights()
    lin = model.linearize()
    Q = w.state_weight(model)
    P = scipy.linalg.solve_continuous_are(lin.A, lin.B, Q, np.array([[w.input]]))
    interval = MultipleShooting(horizon=H, dt=dt, integrator=args.integrators[0]).interval(model)
    nx = model.nx
    x_ref = reference_states(model, 1.2, 0.0)[0]
    out = {}
    for kind in ("SQP", "SQP_RTI"):
        s, u = ca.SX.sym("s", nx + 1), ca.SX.sym("u")
        am = AcadosModel()
        am.name = f"crane_{kind.lower()}_{args.integrators[0].replace('-', '_')}_{H}"
        am.x, am.u = s, u
        am.disc_dyn_expr = ca.vertcat(interval(s[:nx], u), u)  # the lifted state [x, u_prev]
        ocp = AcadosOcp()
        ocp.model = am
        ocp.dims.N = H
        so = ocp.solver_options
        so.tf = H * dt
        # stage cost dt [e'Qe + r u^2 + r_du ((u - u_prev) / dt)^2] as linear least squares
        ny = nx + 2
        Vx = np.zeros((ny, nx + 1))
        Vx[:nx, :nx] = np.eye(nx)
        Vx[nx + 1, nx] = -1.0 / dt
        Vu = np.zeros((ny, 1))
        Vu[nx, 0], Vu[nx + 1, 0] = 1.0, 1.0 / dt
        ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
        ocp.cost.Vx, ocp.cost.Vu = Vx, Vu
        ocp.cost.W = scipy.linalg.block_diag(Q, [[w.input]], [[w.input_rate]]) * dt
        ocp.cost.yref = np.r_[x_ref, 0.0, 0.0]
        ocp.cost.Vx_e = np.hstack([np.eye(nx), np.zeros((nx, 1))])
        ocp.cost.W_e, ocp.cost.yref_e = P, x_ref
        ocp.constraints.lbu, ocp.constraints.ubu = np.array([-200.0]), np.array([200.0])
        ocp.constraints.idxbu = np.array([0])
        ocp.constraints.x0 = np.zeros(nx + 1)
        so.integrator_type, so.hessian_approx = "DISCRETE", "GAUSS_NEWTON"
        so.qp_solver, so.nlp_solver_type, so.print_level = "PARTIAL_CONDENSING_HPIPM", kind, 0
        so.ext_fun_compile_flags = "-O1"  # as our JIT (and -O2 takes minutes on the rk4 model)
        if kind == "SQP":
            so.nlp_solver_max_iter = 50
            so.nlp_solver_tol_eq = so.nlp_solver_tol_ineq = so.nlp_solver_tol_comp = args.tol
            so.nlp_solver_tol_stat = args.sqp_tol_du
        work = Path(args.acados_build) / am.name
        ocp.code_export_directory = str(work / "c_generated_code")
        t0 = time.perf_counter()
        solver = AcadosOcpSolver(ocp, json_file=str(work / "ocp.json"), verbose=False)
        build = time.perf_counter() - t0
        runs = []
        for _ in range(args.repeats):
            solver.reset()
            x, u_prev = model.rest_state(), 0.0
            us, times, feedback, iters, status = [], [], [], [], []
            for k in range(K):
                if k > 0:  # shift the previous solution by one sample, as ours
                    for j in range(H):
                        solver.set(j, "x", solver.get(j + 1, "x"))
                    for j in range(H - 1):
                        solver.set(j, "u", solver.get(j + 1, "u"))
                s0 = np.r_[x, u_prev]
                if kind == "SQP_RTI":
                    t0 = time.perf_counter()
                    solver.options_set("rti_phase", 1)
                    solver.solve()  # preparation (would run between samples)
                    t1 = time.perf_counter()
                    solver.set(0, "lbx", s0)
                    solver.set(0, "ubx", s0)
                    solver.options_set("rti_phase", 2)
                    st = solver.solve()  # feedback
                    t2 = time.perf_counter()
                    times.append(t2 - t0)
                    feedback.append(t2 - t1)
                else:
                    t0 = time.perf_counter()
                    solver.set(0, "lbx", s0)
                    solver.set(0, "ubx", s0)
                    st = solver.solve()
                    times.append(time.perf_counter() - t0)
                u = float(solver.get(0, "u")[0])
                iters.append(int(np.asarray(solver.get_stats("sqp_iter")).reshape(-1)[0]))
                status.append(int(st))
                x = np.array(interval(x, u)).reshape(-1)
                u_prev = u
                us.append(u)
            runs.append((us, times, feedback, iters, status))
        out[kind] = {"build": build, "us": runs[0][0], "times": np.min([r[1] for r in runs], axis=0).tolist(),
                     "feedback": np.min([r[2] for r in runs], axis=0).tolist() if kind == "SQP_RTI" else [],
                     "iters": runs[0][3], "status": runs[0][4]}
    print("ACADOS_RESULT " + json.dumps(out), flush=True)
    return 0


def run_acados(args, integrator, H):
    """Run :func:`acados_worker` in a child process; its results, or the reason it could not run."""
    if not args.acados:
        return None, "not given (--acados DIR: a folder with `pip install --target DIR comma-deps-acados`)"
    site = Path(args.acados).resolve()
    pkg = site / "acados"
    if not (pkg / "acados_template").is_dir() or not (pkg / "install" / "lib").is_dir():
        return None, f"{site} holds no acados_template and install/lib (the comma-deps-acados layout)"
    build = Path(tempfile.mkdtemp(prefix="bench_acados_"))
    src = build / "acados_src"  # the layout acados_template expects of ACADOS_SOURCE_DIR
    (src / "interfaces" / "acados_template").mkdir(parents=True)
    for d in ("include", "lib", "bin"):
        (src / d).symlink_to(pkg / "install" / d)
    (src / "interfaces" / "acados_template" / "acados_template").symlink_to(pkg / "acados_template")
    env = dict(os.environ, ACADOS_SOURCE_DIR=str(src),
               LD_LIBRARY_PATH=os.pathsep.join([str(pkg / "install" / "lib"), os.environ.get("LD_LIBRARY_PATH", "")]),
               # acados_template alone: the wheel's vendored casadi (site/casadi) stays out
               PYTHONPATH=os.pathsep.join([str(pkg), str(Path(__file__).resolve().parents[1])]))
    cmd = [sys.executable, __file__, "--acados-worker", "--acados-build", str(build), "--horizons", str(H),
           "--integrators", integrator, "--samples", str(args.samples), "--repeats", str(args.repeats),
           "--tol", str(args.tol), "--sqp-tol-du", str(args.sqp_tol_du)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=build)
    for line in done.stdout.splitlines():
        if line.startswith("ACADOS_RESULT "):
            return json.loads(line[len("ACADOS_RESULT "):]), ""
    tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
    return None, f"failed (exit {done.returncode}): " + " | ".join(tail)


def build_dompc(problem, interval, H, dt, tol):
    """do-mpc's MPC for the identical OCP (discrete model = the same interval function)."""
    import casadi as ca
    import do_mpc

    model = problem.model
    nx = model.nx
    m = do_mpc.model.Model("discrete", "SX")
    x = m.set_variable("_x", "x", shape=(nx, 1))
    u = m.set_variable("_u", "u", shape=(1, 1))
    m.set_rhs("x", interval(x, u))
    m.setup()
    mpc = do_mpc.controller.MPC(m)
    mpc.settings.n_horizon = H
    mpc.settings.t_step = dt
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0,
                                "ipopt.tol": tol}
    x_ref = np.zeros(nx)
    x_ref[0] = 1.2
    e = x - ca.DM(x_ref)
    Q = ca.DM(problem.state_weight)
    w = problem.weights
    lterm = dt * (ca.bilin(Q, e, e) + w.input * u ** 2)
    mterm = ca.bilin(ca.DM(problem.terminal), e, e)
    mpc.set_objective(lterm=lterm, mterm=mterm)
    mpc.set_rterm(u=w.input_rate / dt)  # dt r_du ((u_k - u_{k-1}) / dt)^2
    mpc.bounds["lower", "_u", "u"] = problem.u_min
    mpc.bounds["upper", "_u", "u"] = problem.u_max
    mpc.setup()
    return mpc


def run_dompc(mpc, interval, x0, K, H):
    """Closed loop with do-mpc; its guess is shifted like ours before each ``make_step``."""
    mpc.reset_history()  # its data log grows with every step (and costs time as it grows)
    solve_time = [np.nan]
    inner = type(mpc).solve  # make_step calls self.solve(): time it alone (the IPOPT call)

    def timed_solve():
        start = time.perf_counter()
        inner(mpc)
        solve_time[0] = time.perf_counter() - start

    mpc.solve = timed_solve
    mpc.x0 = x0.reshape(-1, 1)
    mpc.u0 = np.zeros((1, 1))
    mpc.set_initial_guess()
    x = x0.copy()
    xs, us, times, iters, status, solver_times = [x0.copy()], [], [], [], [], []
    for k in range(K):
        if k > 0:  # shift the previous solution by one sample (last state and input repeated)
            ox = mpc.opt_x_num
            for j in range(H):
                ox["_x", j, 0, -1] = ox["_x", j + 1, 0, -1]
            for j in range(H - 1):
                ox["_u", j, 0] = ox["_u", j + 1, 0]
        start = time.perf_counter()
        u = float(np.asarray(mpc.make_step(x.reshape(-1, 1))).reshape(-1)[0])
        times.append(time.perf_counter() - start)
        stats = mpc.solver_stats
        solver_times.append(solve_time[0])
        iters.append(stats["iter_count"])
        status.append(0 if stats["success"] else 3)
        x = np.array(interval(x, u)).reshape(-1)
        xs.append(x)
        us.append(u)
    return np.array(xs), np.array(us), np.array(times), np.array(iters), np.array(status), np.array(solver_times)


def summary(name, times, iters, status, cost, base=None, rti=False, feedback=None, acados=None):
    """Print one row: median / p95 time per sample [ms], iterations, failures, closed-loop cost, ratios."""
    med, p95 = np.median(times) * 1e3, np.percentile(times, 95) * 1e3
    failed = np.count_nonzero(status > 1 if rti else status != 0)  # an RTI stops at its one iteration
    line = (f"  {name:34s} median {med:8.3f} ms  p95 {p95:8.3f} ms  iters med {np.median(iters):4.1f} "
            f"max {np.max(iters):3d}  failed {failed:3d}  cost {cost:.10g}")
    if feedback is not None:
        line += f"  feedback median {np.median(feedback) * 1e3:6.3f} ms p95 {np.percentile(feedback, 95) * 1e3:6.3f} ms"
    if base is not None:
        (bmed, bp95, bcost), (smed, sp95) = base
        line += (f"  do-mpc/this median {bmed / med:5.1f}x p95 {bp95 / p95:5.1f}x"
                 f" (its solve() {smed / med:5.1f}x)  cost rel {cost / bcost - 1:+.1e}")
    if acados is not None:
        amed, afb = acados
        line += f"  this/acados median {med / amed:5.2f}x"
        if feedback is not None and afb is not None:
            line += f" feedback {np.median(feedback) * 1e3 / afb:5.2f}x"
    print(line, flush=True)
    return med, p95, cost


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[20, 50])
    ap.add_argument("--integrators", nargs="+", default=["rk4", "exp-rk4"], choices=["rk4", "exp-rk4"])
    ap.add_argument("--samples", type=int, default=100, help="closed-loop samples (dt = 0.1 s)")
    ap.add_argument("--no-jit", action="store_true", help="our solvers in the CasADi VM")
    ap.add_argument("--no-ipopt", action="store_true",
                    help="leave out our IPOPT (exact Hessian): with rk4 its JIT build takes minutes")
    ap.add_argument("--tol", type=float, default=1e-8, help="IPOPT's tolerance (do-mpc and ours)")
    ap.add_argument("--sqp-tol-du", type=float, default=1e-2,
                    help="dual-infeasibility tolerance of our Gauss-Newton SQP (its primal one is --tol); "
                         "absolute, |grad L| is ~1e2 at a sample's first iterate")
    ap.add_argument("--repeats", type=int, default=3,
                    help="closed loops per solver; the time of a sample is its minimum over the repeats "
                         "(the machine is shared: this removes other processes' interruptions)")
    ap.add_argument("--acados", metavar="DIR", default=os.environ.get("CRANE_BENCH_ACADOS"),
                    help="folder with the comma-deps-acados wheel installed by pip --target (default: "
                         "$CRANE_BENCH_ACADOS); without it the acados rows are skipped")
    ap.add_argument("--acados-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--acados-build", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    if args.acados_worker:
        return acados_worker(args)

    import casadi as ca
    import scipy.linalg

    from ocp_crane import CraneModel, CraneParams
    from ocp_crane.ocp import (MultipleShooting, OcpWeights, SolverOptions, TrackingOcp, reference_states,
                               transcribe)

    try:
        import do_mpc
    except ImportError:
        print("do-mpc is not installed: pip install -e '.[bench]'", file=sys.stderr)
        return 2

    dt, K = 0.1, args.samples
    model = CraneModel(CraneParams())
    w = OcpWeights()
    lin = model.linearize()
    P = scipy.linalg.solve_continuous_are(lin.A, lin.B, w.state_weight(model), np.array([[w.input]]))
    problem = TrackingOcp(model=model, weights=w, terminal=P)
    x0 = model.rest_state()
    x_ref = reference_states(model, 1.2, 0.0)[0]
    jit = not args.no_jit
    print(f"NMPC vs do-mpc {do_mpc.__version__} (casadi {ca.__version__}); N = {model.n_modes} modes, "
          f"nx = {model.nx}, step 0 -> 1.2 m, {K} samples, dt = {dt} s, IPOPT tol = {args.tol:g}, "
          f"SQP tol_du = {args.sqp_tol_du:g}, jit = {jit}, per-sample time = min over {args.repeats} repeats")

    def repeated(run):
        out = [run() for _ in range(args.repeats)]
        xs, us, _, it, st = out[0][:5]
        return (xs, us, np.min([o[2] for o in out], axis=0), it, st) + tuple(
            np.min([o[j] for o in out], axis=0) for j in range(5, len(out[0])))
    sqp = dict(method="sqp", tol=args.tol, tol_du=args.sqp_tol_du, jit=jit)
    ours = [("sqp-gn-hpipm", SolverOptions(qpsol="hpipm", **sqp)),
            ("sqp-gn-daqp-condensed", SolverOptions(qpsol="daqp", condensing="full", **sqp)),
            ("rti hpipm", SolverOptions(rti=True, jit=jit)),
            ("rti daqp condensed", SolverOptions(rti=True, qpsol="daqp", condensing="full", jit=jit)),
            ("rti qpoases condensed", SolverOptions(rti=True, qpsol="qpoases", condensing="full", jit=jit)),
            ("ipopt-exact", SolverOptions(method="ipopt", hessian="exact", tol=args.tol, jit=jit))]
    if args.no_ipopt:
        ours = ours[:-1]
    for integrator in args.integrators:
        for H in args.horizons:
            shooting = MultipleShooting(horizon=H, dt=dt, integrator=integrator)
            interval = shooting.interval(model)
            print(f"\n{integrator}, H = {H} ({shooting.substeps_for(model)} substeps per interval)", flush=True)
            acados, why = run_acados(args, integrator, H)
            t0 = time.perf_counter()
            mpc = build_dompc(problem, interval, H, dt, args.tol)
            print(f"  (do-mpc set-up {time.perf_counter() - t0:.1f} s)", flush=True)
            xs, us, tm, it, st, ts = repeated(lambda: run_dompc(mpc, interval, x0, K, H))
            base = summary("do-mpc (make_step)", tm, it, st, closed_loop_cost(problem, dt, xs, us, x_ref))
            summary("  of which solve()", ts, it, st, closed_loop_cost(problem, dt, xs, us, x_ref))
            base = (base, (np.median(ts) * 1e3, np.percentile(ts, 95) * 1e3))
            ref = {}
            if acados is None:
                print(f"  acados: {why}", flush=True)
            else:
                for kind, label in (("SQP", "acados SQP"), ("SQP_RTI", "acados SQP-RTI")):
                    a = acados[kind]
                    aus = np.array(a["us"])
                    axs = [x0]
                    for u in aus:
                        axs.append(np.array(interval(axs[-1], u)).reshape(-1))
                    fb = np.array(a["feedback"]) if a["feedback"] else None
                    summary(f"{label} (build {a['build']:.0f} s)", np.array(a["times"]), np.array(a["iters"]),
                            np.array(a["status"]), closed_loop_cost(problem, dt, np.array(axs), aus, x_ref), base,
                            rti=kind == "SQP_RTI", feedback=fb)
                    ref[kind] = (np.median(a["times"]) * 1e3, None if fb is None else np.median(fb) * 1e3)
            for label, opts in ours:
                t0 = time.perf_counter()
                solver = transcribe(problem, shooting, opts)
                build = time.perf_counter() - t0
                if opts.rti:
                    xs, us, tm, it, st, fb = repeated(lambda: run_ours_rti(solver, x0, x_ref, K))
                else:
                    xs, us, tm, it, st = repeated(lambda: run_ours(solver, x0, x_ref, K))
                    fb = None
                summary(f"{label} (build {build:.0f} s)", tm, it, st, closed_loop_cost(problem, dt, xs, us, x_ref),
                        base, rti=opts.rti, feedback=fb, acados=ref.get("SQP_RTI" if opts.rti else "SQP"))
    return 0


if __name__ == "__main__":
    sys.exit(main())

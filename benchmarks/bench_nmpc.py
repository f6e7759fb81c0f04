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
* acados SQP and SQP-RTI (``--acados DIR``, default ``$ACADOS_SOURCE_DIR``): an acados source
  tree built and installed in place as acados's own documentation describes (``DIR/lib``,
  ``DIR/include``, ``DIR/bin/t_renderer``, ``DIR/interfaces/acados_template``; the Python
  interface's own requirements importable, e.g. through ``PYTHONPATH``). Nothing of acados is
  part of this project. The identical OCP (lifted state ``[x, u_prev]``, the same discrete
  interval function, linear least-squares cost, HPIPM; its generated functions compiled with
  our JIT's flags) runs in a child process (its libraries found through ``LD_LIBRARY_PATH``),
  RTI timed by phase as ours; the rounds alternate between it and ours. Without it the
  benchmark says so in one line and runs the rest.

Times are per sample around the solver calls (ours: ``prepare`` + ``feedback``; acados: the
two ``rti_phase`` solves), wall clock (median and 95th percentile) and this thread's CPU time
(median: what the solve costs, whatever else runs on the machine); each sample's time is its
minimum over the repeats and rounds. BLAS is limited to one thread in this process and the
child (printed with the load average before and after). Ratios against do-mpc and acados
are from the same run, and so is the closed-loop cost's agreement (relative).

Run::

    python benchmarks/bench_nmpc.py                 # H = 20 and 50, integrators rk4 and exp-rk4
    python benchmarks/bench_nmpc.py --horizons 20 50 --integrators exp-rk4 --acados ~/acados --rti-only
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
    xs, us, times, cpu, iters, status = [x0.copy()], [], [], [], [], []
    for _ in range(K):
        t0, c0 = time.perf_counter(), time.thread_time()
        sol = solver.solve(x, x_ref=refs, u_prev=u_prev, guess=guess)
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        iters.append(sol.iterations)
        status.append(sol.status)
        u = float(sol.u[0])
        guess = (np.vstack([sol.x[1:], sol.x[-1:]]), np.r_[sol.u[1:], sol.u[-1]])
        x = np.array(solver.interval(x, u)).reshape(-1)
        u_prev = u
        xs.append(x)
        us.append(u)
    return {"xs": np.array(xs), "us": np.array(us), "times": np.array(times), "cpu": np.array(cpu),
            "iters": np.array(iters), "status": np.array(status)}


def run_ours_rti(solver, x0, x_ref, K):
    """Closed loop with the split real-time iteration: feedback at each sample, preparation after it."""
    H = solver.horizon
    refs = np.tile(x_ref, (H + 1, 1))
    x, u_prev, prep = x0.copy(), 0.0, None
    xs, us, times, cpu, feedback, iters, status = [x0.copy()], [], [], [], [], [], []
    for _ in range(K):
        t0, c0 = time.perf_counter(), time.thread_time()
        if prep is None:  # the first sample: nothing prepared yet
            sol = solver.solve(x, x_ref=refs, u_prev=u_prev)
        else:
            sol = solver.feedback(prep, x, x_ref=refs, u_prev=u_prev)
        t1, c1 = time.perf_counter(), time.thread_time()
        u = float(sol.u[0])
        x = np.array(solver.interval(x, u)).reshape(-1)
        u_prev = u
        # between samples: linearize at the shifted plan from the predicted state
        guess = (np.vstack([x, sol.x[2:], sol.x[-1:]]), np.r_[sol.u[1:], sol.u[-1]])
        t2, c2 = time.perf_counter(), time.thread_time()
        prep = solver.prepare(guess, u_prev=u)
        times.append(time.perf_counter() - t2 + t1 - t0)
        cpu.append(time.thread_time() - c2 + c1 - c0)
        feedback.append(t1 - t0)
        iters.append(sol.iterations)
        status.append(sol.status)
        xs.append(x)
        us.append(u)
    return {"xs": np.array(xs), "us": np.array(us), "times": np.array(times), "cpu": np.array(cpu),
            "iters": np.array(iters), "status": np.array(status), "feedback": np.array(feedback)}


def _acados_ocp(args, kind, H, model, interval, x_ref, P):
    """The identical OCP as an ``AcadosOcp`` (lifted state ``[x, u_prev]``, linear least squares)."""
    import casadi as ca
    from acados_template import AcadosModel, AcadosOcp

    from ocp_crane.codegen import jit_options
    from ocp_crane.ocp import OcpWeights

    dt, nx, w = 0.1, model.nx, OcpWeights()
    s, u = ca.SX.sym("s", nx + 1), ca.SX.sym("u")
    am = AcadosModel()
    am.name = f"crane_{kind.lower()}_{args.integrators[0].replace('-', '_')}_{H}"
    am.x, am.u = s, u
    am.disc_dyn_expr = ca.vertcat(interval(s[:nx], u), u)  # the lifted state [x, u_prev]
    ocp = AcadosOcp()
    ocp.model = am
    so = ocp.solver_options
    so.N_horizon = H
    so.tf = H * dt
    # stage cost dt [e'Qe + r u^2 + r_du ((u - u_prev) / dt)^2] as linear least squares on the
    # weighted outputs (Q = sum_j w_j c_j c_j', as OcpWeights builds it: a diagonal W, which
    # acados accepts, where Q itself is only semi-definite)
    C = model.linearize().C
    weights = (w.position, w.velocity, w.tip, w.tip_rate)
    rows = [j for j, wj in enumerate(weights) if wj > 0]
    ny = len(rows) + 2
    Vx = np.zeros((ny, nx + 1))
    Vx[:len(rows), :nx] = C[rows]
    Vx[-1, nx] = -1.0 / dt
    Vu = np.zeros((ny, 1))
    Vu[-2, 0], Vu[-1, 0] = 1.0, 1.0 / dt
    ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
    ocp.cost.Vx, ocp.cost.Vu = Vx, Vu
    ocp.cost.W = np.diag([weights[j] for j in rows] + [w.input, w.input_rate]) * dt
    ocp.cost.yref = np.r_[C[rows] @ x_ref, 0.0, 0.0]
    ocp.cost.Vx_e = np.hstack([np.eye(nx), np.zeros((nx, 1))])
    ocp.cost.W_e, ocp.cost.yref_e = P, x_ref
    ocp.constraints.lbu, ocp.constraints.ubu = np.array([-200.0]), np.array([200.0])
    ocp.constraints.idxbu = np.array([0])
    ocp.constraints.x0 = np.zeros(nx + 1)
    so.integrator_type, so.hessian_approx = "DISCRETE", "GAUSS_NEWTON"
    so.qp_solver, so.nlp_solver_type, so.print_level = "PARTIAL_CONDENSING_HPIPM", kind, 0
    so.qp_solver_iter_max = args.acados_qp_iter_max  # 50 by default: some saturated samples need more
    # its generated functions compiled as our JIT compiles ours
    ocp.code_gen_options.ext_fun_compile_flags = " ".join(jit_options()["jit_options"]["flags"])
    if kind == "SQP":
        so.nlp_solver_max_iter = 50
        so.nlp_solver_tol_eq = so.nlp_solver_tol_ineq = so.nlp_solver_tol_comp = args.tol
        so.nlp_solver_tol_stat = args.sqp_tol_du
    return ocp, am.name


def acados_worker(args) -> int:
    """Child process: the identical OCP in acados, closed loops of SQP and SQP-RTI; one JSON line."""
    import scipy.linalg
    from acados_template import AcadosOcpSolver

    from ocp_crane import CraneModel, CraneParams
    from ocp_crane.ocp import MultipleShooting, OcpWeights, reference_states

    H, K = args.horizons[0], args.samples
    model = CraneModel(CraneParams())
    w = OcpWeights()
    lin = model.linearize()
    P = scipy.linalg.solve_continuous_are(lin.A, lin.B, w.state_weight(model), np.array([[w.input]]))
    interval = MultipleShooting(horizon=H, dt=0.1, integrator=args.integrators[0]).interval(model)
    x_ref = reference_states(model, 1.2, 0.0)[0]
    out = {}
    for kind in ("SQP_RTI",) if args.rti_only else ("SQP", "SQP_RTI"):
        ocp, name = _acados_ocp(args, kind, H, model, interval, x_ref, P)
        work = Path(args.acados_build) / name
        ocp.code_export_directory = str(work / "c_generated_code")
        t0 = time.perf_counter()
        built = (work / "built").exists()  # a later round reuses the first round's code
        solver = AcadosOcpSolver(ocp, json_file=str(work / "ocp.json"), verbose=False, build=not built,
                                 generate=not built)
        (work / "built").touch()
        build = time.perf_counter() - t0
        runs = []
        for _ in range(args.repeats):
            solver.reset()
            x, u_prev = model.rest_state(), 0.0
            us, times, cpu, feedback, iters, status = [], [], [], [], [], []
            for k in range(K):
                if k > 0:  # shift the previous solution by one sample, as ours
                    for j in range(H):
                        solver.set(j, "x", solver.get(j + 1, "x"))
                    for j in range(H - 1):
                        solver.set(j, "u", solver.get(j + 1, "u"))
                s0 = np.r_[x, u_prev]
                if k > 0:  # linearized at the new state, as ours (there the predicted state, exact here)
                    solver.set(0, "x", s0)
                if kind == "SQP_RTI":
                    t0, c0 = time.perf_counter(), time.thread_time()
                    solver.options_set("rti_phase", 1)
                    solver.solve()  # preparation (would run between samples)
                    t1 = time.perf_counter()
                    solver.set(0, "lbx", s0)
                    solver.set(0, "ubx", s0)
                    solver.options_set("rti_phase", 2)
                    st = solver.solve()  # feedback
                    t2, c2 = time.perf_counter(), time.thread_time()
                    feedback.append(t2 - t1)
                else:
                    t0, c0 = time.perf_counter(), time.thread_time()
                    solver.set(0, "lbx", s0)
                    solver.set(0, "ubx", s0)
                    st = solver.solve()
                    t2, c2 = time.perf_counter(), time.thread_time()
                times.append(t2 - t0)
                cpu.append(c2 - c0)
                u = float(solver.get(0, "u")[0])
                iters.append(int(np.asarray(solver.get_stats("sqp_iter")).reshape(-1)[0]))
                status.append(int(st))
                x = np.array(interval(x, u)).reshape(-1)
                u_prev = u
                us.append(u)
            runs.append({"us": us, "times": times, "cpu": cpu, "feedback": feedback, "iters": iters,
                         "status": status})
        best = {k: np.min([r[k] for r in runs], axis=0).tolist() for k in ("times", "cpu", "feedback")}
        out[kind] = dict(runs[0], build=build, **best)
    print("ACADOS_RESULT " + json.dumps(out), flush=True)
    return 0


def acados_child(args, integrator, H, build):
    """A callable running :func:`acados_worker` in a child process (or None), and why not."""
    if not args.acados:
        return None, "not given (--acados DIR or $ACADOS_SOURCE_DIR: an acados source tree built in place)"
    root = Path(args.acados).expanduser().resolve()
    missing = [d for d in ("lib/libacados.so", "include", "bin/t_renderer", "interfaces/acados_template")
               if not (root / d).exists()]
    if missing:
        return None, f"{root} is not an acados tree built in place (no {', '.join(missing)})"
    env = dict(os.environ, ACADOS_SOURCE_DIR=str(root), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               LD_LIBRARY_PATH=os.pathsep.join([str(root / "lib"), os.environ.get("LD_LIBRARY_PATH", "")]),
               PYTHONPATH=os.pathsep.join([str(root / "interfaces" / "acados_template"),
                                           str(Path(__file__).resolve().parents[1]),
                                           os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, __file__, "--acados-worker", "--acados-build", str(build), "--horizons", str(H),
           "--integrators", integrator, "--samples", str(args.samples), "--repeats", str(args.repeats),
           "--tol", str(args.tol), "--sqp-tol-du", str(args.sqp_tol_du),
           "--acados-qp-iter-max", str(args.acados_qp_iter_max)] + (["--rti-only"] if args.rti_only else [])

    def run():
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=build)
        for line in done.stdout.splitlines():
            if line.startswith("ACADOS_RESULT "):
                return json.loads(line[len("ACADOS_RESULT "):]), ""
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        return None, f"failed (exit {done.returncode}): " + " | ".join(tail)
    return run, ""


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


def _merge(runs):
    """Runs of one closed loop: the first's trajectory, each sample's minimum time over all."""
    out = dict(runs[0])
    for k in ("times", "cpu", "feedback", "solver_times"):
        if k in out:
            out[k] = np.min([np.asarray(r[k]) for r in runs], axis=0)
    return out


def summary(name, run, cost, base=None, rti=False, acados=None):
    """Print one row: wall median / p95 and CPU median per sample [ms], iterations, failures,
    closed-loop cost, ratios; returns (wall median, p95, cost, feedback median, CPU median)."""
    times, status, iters = np.asarray(run["times"]), np.asarray(run["status"]), np.asarray(run["iters"])
    med, p95 = np.median(times) * 1e3, np.percentile(times, 95) * 1e3
    cpu = np.median(run["cpu"]) * 1e3 if len(run.get("cpu", [])) else np.nan
    failed = np.count_nonzero(status > 1 if rti else status != 0)  # an RTI stops at its one iteration
    line = (f"  {name:34s} median {med:7.3f} ms  p95 {p95:7.3f} ms (p95/median {p95 / med:4.2f})  "
            f"cpu {cpu:7.3f} ms  iters med {np.median(iters):4.1f} max {np.max(iters):3d}  failed {failed:3d}  "
            f"cost {cost:.10g}")
    fb = np.asarray(run["feedback"]) if len(run.get("feedback", [])) else None
    fmed = np.nan if fb is None else np.median(fb) * 1e3
    if fb is not None:
        line += f"  feedback median {fmed:6.3f} ms p95 {np.percentile(fb, 95) * 1e3:6.3f} ms"
    if base is not None:
        (bmed, bp95, bcost, _, _), (smed, sp95) = base
        line += (f"  do-mpc/this median {bmed / med:5.1f}x p95 {bp95 / p95:5.1f}x"
                 f" (its solve() {smed / med:5.1f}x)  cost rel {cost / bcost - 1:+.1e}")
    if acados is not None:
        amed, _, acost, afb, acpu = acados
        line += f"  this/acados median {med / amed:5.2f}x cpu {cpu / acpu:5.2f}x"
        if fb is not None and np.isfinite(afb):
            line += f" feedback {fmed / afb:5.2f}x"
        line += f" cost rel {cost / acost - 1:+.1e}"
    print(line, flush=True)
    return med, p95, cost, fmed, cpu


def _threads_line():
    """BLAS libraries and their thread counts in this process."""
    from threadpoolctl import threadpool_info

    libs = [f"{i['internal_api']} {i.get('version') or ''} {i['num_threads']} thread(s)".replace("  ", " ")
            for i in threadpool_info() if i["user_api"] == "blas"]
    return "; ".join(libs) or "no BLAS loaded"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[20, 50])
    ap.add_argument("--integrators", nargs="+", default=["rk4", "exp-rk4"], choices=["rk4", "exp-rk4"])
    ap.add_argument("--samples", type=int, default=100, help="closed-loop samples (dt = 0.1 s)")
    ap.add_argument("--no-jit", action="store_true", help="our solvers in the CasADi VM")
    ap.add_argument("--no-ipopt", action="store_true",
                    help="leave out our IPOPT (exact Hessian): with rk4 its JIT build takes minutes")
    ap.add_argument("--rti-only", action="store_true",
                    help="only the real-time iterations (ours and acados's): no do-mpc, no converged solvers")
    ap.add_argument("--tol", type=float, default=1e-8, help="IPOPT's tolerance (do-mpc and ours)")
    ap.add_argument("--sqp-tol-du", type=float, default=1e-2,
                    help="dual-infeasibility tolerance of our Gauss-Newton SQP (its primal one is --tol); "
                         "absolute, |grad L| is ~1e2 at a sample's first iterate")
    ap.add_argument("--repeats", type=int, default=3,
                    help="closed loops per solver and round; the time of a sample is its minimum over the "
                         "repeats and rounds (the machine is shared: this removes other processes' interruptions)")
    ap.add_argument("--rounds", type=int, default=2,
                    help="rounds alternating acados and ours (each round runs --repeats closed loops of each)")
    ap.add_argument("--acados", metavar="DIR", default=os.environ.get("ACADOS_SOURCE_DIR"),
                    help="an acados source tree built and installed in place (default: $ACADOS_SOURCE_DIR); "
                         "without it the acados rows are skipped")
    ap.add_argument("--acados-qp-iter-max", type=int, default=50,
                    help="acados's HPIPM iteration limit (its default 50)")
    ap.add_argument("--acados-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--acados-build", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    from threadpoolctl import threadpool_limits

    threads_before = _threads_line()
    threadpool_limits(limits=1, user_api="blas")  # this process; the acados child gets the variables
    if args.acados_worker:
        return acados_worker(args)

    import casadi as ca
    import scipy.linalg

    from ocp_crane import CraneModel, CraneParams
    from ocp_crane.ocp import (MultipleShooting, OcpWeights, SolverOptions, TrackingOcp, reference_states,
                               transcribe)

    do_mpc = None
    if not args.rti_only:
        try:
            import do_mpc
        except ImportError:
            print("do-mpc is not installed: pip install -e '.[bench]' (or run with --rti-only)", file=sys.stderr)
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
    print(f"NMPC vs {'do-mpc ' + do_mpc.__version__ + ' and ' if do_mpc else ''}acados (casadi {ca.__version__}); "
          f"N = {model.n_modes} modes, nx = {model.nx}, step 0 -> 1.2 m, {K} samples, dt = {dt} s, "
          f"IPOPT tol = {args.tol:g}, SQP tol_du = {args.sqp_tol_du:g}, jit = {jit}, per-sample time = min over "
          f"{args.repeats} repeats x {args.rounds} rounds")
    print(f"threads: BLAS here {threads_before} at start, limited to {_threads_line()}; the acados child with "
          f"OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=1 (acados itself is built without OpenMP by default)")
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores", flush=True)

    sqp = dict(method="sqp", tol=args.tol, tol_du=args.sqp_tol_du, jit=jit)
    ours = [("sqp-gn-hpipm", SolverOptions(qpsol="hpipm", **sqp)),
            ("sqp-gn-daqp-condensed", SolverOptions(qpsol="daqp", condensing="full", **sqp)),
            ("rti hpipm", SolverOptions(rti=True, jit=jit)),
            ("rti daqp condensed", SolverOptions(rti=True, qpsol="daqp", condensing="full", jit=jit)),
            ("rti qpoases condensed", SolverOptions(rti=True, qpsol="qpoases", condensing="full", jit=jit)),
            ("ipopt-exact", SolverOptions(method="ipopt", hessian="exact", tol=args.tol, jit=jit))]
    if args.rti_only:
        ours = [o for o in ours if o[1].rti and o[1].condensing == "full"]
    elif args.no_ipopt:
        ours = ours[:-1]
    build_dir = Path(tempfile.mkdtemp(prefix="bench_acados_"))
    for integrator in args.integrators:
        for H in args.horizons:
            shooting = MultipleShooting(horizon=H, dt=dt, integrator=integrator)
            interval = shooting.interval(model)
            print(f"\n{integrator}, H = {H} ({shooting.substeps_for(model)} substeps per interval)", flush=True)

            def cost_of(run):
                return closed_loop_cost(problem, dt, run["xs"], run["us"], x_ref)
            base = None
            if do_mpc is not None:
                t0 = time.perf_counter()
                mpc = build_dompc(problem, interval, H, dt, args.tol)
                print(f"  (do-mpc set-up {time.perf_counter() - t0:.1f} s)", flush=True)
                runs = []
                for _ in range(args.repeats):
                    xs, us, tm, it, st, ts = run_dompc(mpc, interval, x0, K, H)
                    runs.append({"xs": xs, "us": us, "times": tm, "iters": it, "status": st, "solver_times": ts})
                d = _merge(runs)
                b = summary("do-mpc (make_step)", d, cost_of(d))
                summary("  of which solve()", dict(d, times=d["solver_times"]), cost_of(d))
                base = (b, (np.median(d["solver_times"]) * 1e3, np.percentile(d["solver_times"], 95) * 1e3))
            solvers = []
            for label, opts in ours:
                t0 = time.perf_counter()
                solvers.append((label, opts, transcribe(problem, shooting, opts), time.perf_counter() - t0))
            child, why = acados_child(args, integrator, H, build_dir)
            rounds = {label: [] for label, *_ in solvers}
            acados_rounds = []
            for _ in range(args.rounds):  # alternated: acados's repeats, then ours
                if child is not None:
                    result, why = child()
                    if result is None:
                        child = None
                    else:
                        acados_rounds.append(result)
                for label, opts, solver, _ in solvers:
                    run = run_ours_rti if opts.rti else run_ours
                    rounds[label] += [run(solver, x0, x_ref, K) for _ in range(args.repeats)]
            ref = {}
            if not acados_rounds:
                print(f"  acados: {why}", flush=True)
            for kind, label in (("SQP", "acados SQP"), ("SQP_RTI", "acados SQP-RTI")):
                if not acados_rounds or kind not in acados_rounds[0]:
                    continue
                a = _merge([r[kind] for r in acados_rounds])
                a["us"] = np.array(a["us"])
                axs = [x0]
                for u in a["us"]:
                    axs.append(np.array(interval(axs[-1], u)).reshape(-1))
                a["xs"] = np.array(axs)
                ref[kind] = summary(f"{label} (build {acados_rounds[0][kind]['build']:.0f} s)", a, cost_of(a), base,
                                    rti=kind == "SQP_RTI")
            for label, opts, solver, build in solvers:
                r = _merge(rounds[label])
                summary(f"{label} (build {build:.0f} s)", r, cost_of(r), base, rti=opts.rti,
                        acados=ref.get("SQP_RTI" if opts.rti else "SQP"))
            load = os.getloadavg()
            print(f"  (load average now {load[0]:.2f} {load[1]:.2f} {load[2]:.2f})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

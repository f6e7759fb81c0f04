"""The OCP solvers and the NMPC step run with one BLAS thread, whatever the environment asks for.

A child process is started with ``OPENBLAS_NUM_THREADS=2``; there the thread count of every
loaded BLAS is recorded (threadpoolctl) from inside the solves: in the condensed real-time
iteration's preparation and feedback, in the structured one's QP call, and in the NMPC
controller's step (every solve goes through the same :func:`ocp_crane.blas.limited`). Outside the solves the same libraries report the environment's
2 threads (so the check can fail), and they are restored after each solve.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json
import numpy as np
from threadpoolctl import threadpool_info

from controllers.nmpc import NmpcController, NmpcOptions
from ocp_crane import CraneModel, CraneParams
from ocp_crane.ocp import SolverOptions, reference_states, transcribe


def blas_threads():
    return sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})


seen = {"outside": [blas_threads()]}


def recording(name, fn):
    def wrapper(*args, **kwargs):
        seen.setdefault(name, []).append(blas_threads())
        return fn(*args, **kwargs)
    return wrapper


class Recorded:
    # an nlpsol stand-in: the call recorded, everything else the real solver's
    def __init__(self, name, solver):
        self._name, self._solver = name, solver

    def __call__(self, *args, **kwargs):
        seen.setdefault(self._name, []).append(blas_threads())
        return self._solver(*args, **kwargs)

    def __getattr__(self, attr):
        return getattr(self._solver, attr)


params = CraneParams(n_modes=2, n_quad=8)
model = CraneModel(params)
x_ref = reference_states(model, 1.2, 0.0)
# the NMPC's own solver (the default: condensed, DAQP), and the structured one with HPIPM
ctrl = NmpcController(gains=NmpcOptions(horizon=4, solver={"jit": False}), design_params=params)
condensed = ctrl.solver_
structured = transcribe(condensed.problem, condensed.transcription, SolverOptions(rti=True))
rti = condensed.nlpsol
rti.prepare = recording("condensed prepare", rti.prepare)
feedback = rti._feedback_condensed
rti._feedback_condensed = recording("condensed feedback", feedback)
structured.nlpsol._qp = Recorded("structured qp", structured.nlpsol._qp)
for s in (condensed, structured):
    sol = s.solve(model.rest_state(), x_ref=x_ref)
    assert sol.success, sol.return_status
    s.feedback(s.prepare((sol.x, sol.u)), sol.x[0], x_ref=x_ref)
    seen["outside"].append(blas_threads())
rti._feedback_condensed = recording("nmpc step", feedback)
ctrl.reset(seed=0, batch_size=2)
for k in range(3):
    ctrl.step(0.1 * k, np.zeros((2, 5)), np.array([[1.2, 0.0, 0.0]] * 2))
seen["outside"].append(blas_threads())
print("THREADS " + json.dumps(seen))
"""


def test_solvers_run_with_one_blas_thread_whatever_the_environment_says():
    env = dict(os.environ, OPENBLAS_NUM_THREADS="2", OMP_NUM_THREADS="2",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, cwd=ROOT,
                          timeout=600)
    lines = [line for line in done.stdout.splitlines() if line.startswith("THREADS ")]
    assert done.returncode == 0 and lines, done.stderr[-2000:]
    seen = json.loads(lines[0][len("THREADS "):])
    # the environment's request holds outside the solves, before and after each of them
    assert seen["outside"] and all(t == [2] for t in seen["outside"]), seen["outside"]
    for name in ("condensed prepare", "condensed feedback", "structured qp", "nmpc step"):
        assert seen.get(name), f"{name}: never called"
        assert all(t == [1] for t in seen[name]), f"{name}: {seen[name]}"

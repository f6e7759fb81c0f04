"""NMPC with reference preview: against LQR on the quintic, bit-for-bit without it, the JIT notice."""

from __future__ import annotations

import types

import numpy as np
import pytest

from controllers import make_controller
from controllers import ControllerError
from controllers.nmpc import NmpcController, NmpcOptions, _announce_first_compile
from ocp_crane import SolverOptions
from studies import metrics as M
from studies.run import closed_loop
from helpers import quintic_reference

#: NMPC without preview on the quintic before preview existed (solver without JIT, seed 0):
#: MSE [m^2], sum of the inputs [N], final position [m], from the code of commit e1475fa.
BEFORE_PREVIEW = (0.008146690357650295, -0.0010735306956373702, 1.200000338260998)
SOLVER = SolverOptions(tol_du=1e-2)  # the default without its JIT: same numbers, no compiler


def nmpc_run(plant, **options):
    ctrl = NmpcController(gains=NmpcOptions(solver=SOLVER, **options))
    return closed_loop(plant, ctrl, reference=quintic_reference(), seeds=0)[0]


@pytest.mark.slow  # two converged solves without JIT: 20 s
def test_preview_on_the_quintic_is_within_10x_of_lqr_and_off_reproduces_before(plant):
    lqr = closed_loop(plant, make_controller("lqr"), reference=quintic_reference(), seeds=0)[0]
    on = nmpc_run(plant)
    off = nmpc_run(plant, preview=False)
    assert on.ok and off.ok
    # the converged solve's cost gradient is NumPy's since the speed work (issue 14): the same
    # iterates up to rounding, so the old numbers hold to 1e-9, not to the bit
    np.testing.assert_allclose((M.mse(off), float(off.inputs.sum()), float(off.position[-1])), BEFORE_PREVIEW,
                               rtol=1e-9, atol=1e-12)
    assert M.mse(on) <= 10 * M.mse(lqr), (M.mse(on), M.mse(lqr))
    assert M.mse(on) < M.mse(off) / 100  # the preview is what closes the gap
    assert abs(on.position[-1] - 1.2) < 1e-3 and np.all(on.signals["fallback"] == 0)


def test_preview_is_checked_against_the_steps(plant):
    ctrl = NmpcController(gains=NmpcOptions(horizon=3, solver=SOLVER))
    ref = quintic_reference(T=1.0)
    ctrl.reset(seed=0, batch_size=1)
    with pytest.raises(ControllerError, match="previewed reference has shape"):
        ctrl.preview_reference(ref)  # (K+1, 3): the batch axis is missing
    ctrl.preview_reference(ref[:, None, :])
    ctrl.step(0.0, np.zeros((1, 5)), ref[0][None])
    with pytest.raises(ControllerError, match="not the previewed one"):
        ctrl.step(0.1, np.zeros((1, 5)), ref[5][None])
    # the horizon past the end holds the last sample; reset forgets the preview
    ctrl.reset(seed=0, batch_size=1)
    assert ctrl.preview_ is None
    ctrl.preview_reference(ref[:, None, :])
    for k in range(len(ref)):
        ctrl.step(k * 0.1, np.zeros((1, 5)), ref[k][None])
    ctrl.k_ = len(ref) - 2
    stages = ctrl._stage_reference(0, ref[-2])
    np.testing.assert_array_equal(stages[:, 0], np.r_[ref[-2:, 0], ref[-1, 0], ref[-1, 0]])


def test_first_jit_build_is_announced_once(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("OCP_CRANE_CACHE", str(tmp_path))
    fake = types.SimpleNamespace(gains=NmpcOptions(solver=SOLVER), design_params=None, dt=0.1,
                                 u_min=-200.0, u_max=200.0)
    with _announce_first_compile(fake, True):
        pass
    err = capsys.readouterr().err
    assert "compiling the OCP solver to C" in err and "horizon 20" in err and "compiled in" in err
    with _announce_first_compile(fake, True):
        pass
    assert capsys.readouterr().err == ""  # built before: silent
    with _announce_first_compile(types.SimpleNamespace(**{**vars(fake), "dt": 0.05}), True):
        pass
    assert "compiling" in capsys.readouterr().err  # another OCP
    with _announce_first_compile(types.SimpleNamespace(**{**vars(fake), "gains": NmpcOptions(
            solver=SOLVER, preview=False, force_std=5.0)}), True):
        pass
    assert capsys.readouterr().err == ""  # the same OCP: preview and estimator are not compiled
    with _announce_first_compile(fake, False):
        pass
    assert capsys.readouterr().err == ""
    assert NmpcOptions().solver.jit is True and NmpcOptions().preview is True
    with pytest.raises(ValueError, match="preview"):
        NmpcOptions(preview="yes")

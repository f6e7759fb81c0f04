"""The LQ tracker's linear form in the margins: its feedback part is a static gain on the lifted
state (the LQR's machinery); its preview is feed-forward and changes no margin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import make_controller
from controllers.lq_preview import LqPreviewGains
from ocp_crane import CraneParams
from studies.analysis.margins import (REFERENCE_PATHS, closed_loop_poles, frequency_response, linear_form, loop_of,
                                      margins_of, plant_system)

DT = 0.1


@pytest.fixture(scope="module")
def tracker_loop():
    ctrl = make_controller("lq-preview", dt=DT)
    loop = loop_of(linear_form(ctrl), plant_system(CraneParams(), DT))
    return ctrl, loop, margins_of(loop, delays=False)


def test_the_linear_form_is_the_controller_at_rest(tracker_loop):
    """Driven by small measurements with the reference at rest, the linear form gives the
    controller's own inputs (no clipping), previewed or not."""
    ctrl, _, _ = tracker_loop
    system = linear_form(ctrl)
    assert system.A.shape == (ctrl._Ad.shape[0] + 1,) * 2  # the filter's state and the previous input
    R = np.zeros((41, 1, 3))
    ctrl.reset(seed=0)
    ctrl.preview_reference(R)
    rng = np.random.default_rng(1)
    x = np.zeros(system.A.shape[0])
    for k in range(40):
        y = 1e-3 * rng.standard_normal(5)
        u, info = ctrl.step(k * DT, y[None, :], R[k])
        u_lin = system.C @ x + system.D @ y
        x = system.A @ x + system.B @ y
        assert info["u_reference"][0] == 0.0  # the reference's part, zero at rest
        assert float(u[0]) == pytest.approx(float(u_lin[0]), rel=1e-9, abs=1e-12)


def test_the_preview_is_feed_forward_and_changes_no_margin():
    with_preview = linear_form(make_controller("lq-preview", dt=DT))
    held = linear_form(make_controller("lq-preview", dt=DT, gains=LqPreviewGains(preview=False)))
    for name in ("A", "B", "C", "D"):
        assert np.array_equal(getattr(with_preview, name), getattr(held, name))
    assert "feed-forward" in REFERENCE_PATHS["lq-preview"]


def test_its_margins_come_from_the_same_machinery_and_are_confirmed(tracker_loop):
    import control

    _, loop, m = tracker_loop
    assert m.stable and m.confirmed
    # the faithful nominal loop: GM 2.462, PM 34.64 deg at 9.840 rad/s (measured when the form was added)
    assert m.gain_margin == pytest.approx(2.4618, rel=1e-3) and m.gain_margin_low == 0
    assert m.phase_margin == pytest.approx(34.637, rel=1e-3) and m.crossover == pytest.approx(9.8397, rel=1e-3)
    # independent checks: python-control's frequency response and its closed-loop poles
    w = np.geomspace(1e-2, math.pi / DT, 61)
    resp = control.frequency_response(loop.to_control(), w)
    theirs = np.squeeze(resp.magnitude) * np.exp(1j * np.squeeze(resp.phase))
    assert np.allclose(frequency_response(loop, w), theirs, rtol=1e-8, atol=0)
    for k, stable in ((0.98 * m.gain_margin, True), (1.02 * m.gain_margin, False)):
        cl = control.feedback(k * loop.to_control(), 1)
        assert (np.max(np.abs(control.poles(cl))) < 1) == stable
        assert (np.max(np.abs(closed_loop_poles(loop, k))) < 1) == stable


def test_crane_margins_takes_lq_preview_and_says_its_preview_is_feed_forward(tmp_path, capsys):
    import pandas as pd

    from studies.cli import main

    out = tmp_path / "m"
    assert main(["margins", "--controllers", "lq-preview", "--delays", "0", "--set", "plant.n_modes=2",
                 "--figures", "none", "--out", str(out), "--quiet"]) == 0
    table = pd.read_csv(out / "margins.csv")
    assert list(table["controller"]) == ["lq-preview"] and table["confirmed"].all()
    assert "feed-forward" in table.loc[0, "reference_path"]
    assert "lq-preview" in capsys.readouterr().out

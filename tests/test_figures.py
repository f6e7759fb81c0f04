"""The comparison figure: formats, the chattering test and its envelope, the bounds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from studies.experiment import get_scenario
from studies.report.figures import FIGURE_FORMATS, chatters, plot_runs
from studies.run import run_study


@pytest.fixture(scope="module")
def runs():
    sc = get_scenario("random").with_(duration=4.0)
    smooth = run_study(["pid"], [sc]).select()[0]
    u = np.where(np.arange(len(smooth.time)) % 2 == 0, 200.0, -200.0)  # bang-bang every sample
    noisy = dataclasses.replace(smooth, controller="chatter", inputs=u)
    return smooth, noisy


def test_chattering_is_told_apart_from_a_noisy_smooth_input(runs):
    smooth, noisy = runs
    assert not chatters(smooth) and chatters(noisy)
    ramp = dataclasses.replace(smooth, inputs=np.linspace(-200, 200, len(smooth.time)))
    assert not chatters(ramp)  # large but monotone: no reversals


@pytest.mark.parametrize("fmt, magic", [("png", b"\x89PNG"), ("pdf", b"%PDF"), ("svg", b"<?xml")])
def test_every_format_is_written(runs, fmt, magic, tmp_path):
    assert fmt in FIGURE_FORMATS
    path = tmp_path / f"f.{fmt}"
    fig = plot_runs(list(runs), title="a long title " * 12, path=path)
    assert path.read_bytes()[:len(magic)] == magic
    ax_x, ax_e, ax_w, ax_u = fig.axes
    assert ax_e.get_yscale() == "symlog"  # the error panel
    bounds = sorted(line.get_ydata()[0] for line in ax_u.get_lines() if line.get_linestyle() == ":"
                    and len(set(line.get_ydata())) == 1)
    assert bounds[0] == -200.0 and bounds[-1] == 200.0  # ±u_max drawn
    assert len(ax_u.collections) == 1  # the chattering run is an envelope, the smooth one a line
    assert fig._suptitle.get_text().count("\n") >= 1  # a long title wraps instead of running off


def test_a_bad_format_is_refused(runs, tmp_path):
    with pytest.raises(ValueError, match="suffix must be one of .png, .pdf, .svg"):
        plot_runs([runs[0]], path=tmp_path / "f.xyz")

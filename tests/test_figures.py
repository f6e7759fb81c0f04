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


def test_twenty_series_are_told_apart_and_a_variant_keeps_its_base_colour():
    from studies.report.figures import COLORS, STYLES, series_styles

    shipped = ["pid", "lqr", "hsmc", "nnsmc", "proposed", "nmpc"]
    variants = ["pid-tuned", "proposed-tuned", "proposed-nn-off", "proposed-sigma-off", "lqr-tuned"]
    plugins = [f"plug{i}" for i in range(9)]
    names = shipped + variants + plugins
    assert len(names) == 20
    styles = series_styles(names)
    pairs = [(c, str(ls)) for c, ls, _ in styles.values()]
    assert len(set(pairs)) == 20, pairs  # colour x line style alone tells every series apart
    for name in shipped:
        assert styles[name] == (COLORS[name], STYLES[name], None)
    pid, tuned = styles["pid"], styles["pid-tuned"]
    assert tuned[0] == pid[0] and tuned[1] != pid[1] and tuned[2] is not None
    # two variants of one base: one colour, two styles, two markers
    nn, sigma = styles["proposed-nn-off"], styles["proposed-sigma-off"]
    assert nn[0] == sigma[0] == COLORS["proposed"] and nn[1] != sigma[1] and nn[2] != sigma[2]
    # the plug-ins take no shipped colour until the palette is used up, then reuse one with another style
    shipped_colours = set(COLORS.values())
    assert all(styles[p][0] not in shipped_colours for p in plugins)
    first = styles["plug0"]
    again = [p for p in plugins if styles[p][0] == first[0]]
    assert again == ["plug0", "plug8"] and styles["plug8"][1] != first[1]


def test_a_tuned_run_is_drawn_in_its_base_colour_with_its_own_style(runs):
    smooth, _ = runs
    tuned = dataclasses.replace(smooth, controller="pid-tuned")
    fig = plot_runs([smooth, tuned])
    ax_x = fig.axes[0]
    lines = {line.get_label(): line for line in ax_x.get_lines()}
    a, b = lines["pid"], lines["pid-tuned"]
    assert a.get_color() == b.get_color() and a.get_linestyle() != b.get_linestyle()
    assert b.get_marker() not in ("", "None", None) and a.get_marker() in ("", "None", None)

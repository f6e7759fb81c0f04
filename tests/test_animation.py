"""`crane simulate --animate`: a GIF whose frames follow the duration and the frame rate, one panel
per controller, the load drawn from the mode shapes (checked against the plant's own tip output),
bad files refused in one line before any run."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from studies.cli import main


def test_frame_times_cover_the_run_at_the_frame_rate():
    from studies.report.animation import frame_times

    np.testing.assert_allclose(frame_times(20.0, 10), np.arange(201) * 0.1)
    assert len(frame_times(2.0, 5)) == 11 and len(frame_times(2.05, 10)) == 21 and len(frame_times(0.0, 10)) == 1
    with pytest.raises(ValueError, match="fps"):
        frame_times(1.0, 0)


def test_the_load_drawn_is_the_plants_tip_deflection():
    from studies import get_scenario, run_study
    from studies.report.animation import load_deflection

    sc = get_scenario("low").with_(duration=3.0)
    run = run_study(["pid"], [sc]).select()[0]
    w = load_deflection(run, sc.plant.L, [0.0, sc.plant.L])
    assert np.abs(run.tip_deflection).max() > 1e-3  # the load swings
    np.testing.assert_allclose(w[:, 1], run.tip_deflection, rtol=1e-10, atol=1e-13)  # the plant's own output
    assert np.abs(w[:, 0]).max() < 1e-12  # clamped at the trolley


def test_simulate_animate_writes_a_gif_with_one_frame_per_step_of_the_frame_rate(tmp_path, capsys):
    from PIL import Image

    one, two = tmp_path / "one.gif", tmp_path / "two.gif"
    assert main(["simulate", "--controller", "pid", "--scenario", "none", "--duration", "2", "--fps", "5",
                 "--animate", str(one), "--quiet"]) == 0
    assert main(["simulate", "--controller", "pid", "nnsmc", "--scenario", "none", "--duration", "2.5",
                 "--fps", "4", "--animate", str(two), "--quiet"]) == 0
    assert f"wrote {two}" in capsys.readouterr().out
    with Image.open(one) as a, Image.open(two) as b:
        assert a.n_frames == 2 * 5 + 1 and b.n_frames == 10 + 1  # floor(T fps) + 1
        assert a.info["duration"] == 200 and b.info["duration"] == 250  # ms per frame: 1 / fps
        assert b.size[0] == 2 * a.size[0] and b.size[1] == a.size[1]  # two panels side by side
        a.seek(0)
        first = np.asarray(a.convert("RGB"), dtype=int)
        a.seek(a.n_frames - 1)
        last = np.asarray(a.convert("RGB"), dtype=int)
    assert np.abs(first - last).sum() > 0  # the crane moved


@pytest.mark.parametrize("name, needle", [("run.avi", "format 'avi' is not supported"),
                                          ("run.mp4", "an MP4 needs ffmpeg, which is not on the PATH")])
def test_a_bad_animation_file_is_one_line_before_any_run(name, needle, tmp_path, monkeypatch, capsys):
    import studies.run.study

    monkeypatch.setattr(shutil, "which", lambda cmd, *a, **k: None)  # no ffmpeg, whatever this machine has
    monkeypatch.setattr(studies.run.study, "run_study", lambda *a, **k: pytest.fail("a run started"))
    rc = main(["simulate", "--controller", "pid", "--scenario", "none", "--animate", str(tmp_path / name)])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and needle in err, err


@pytest.mark.skipif(not (shutil.which("ffmpeg") and shutil.which("ffprobe")),
                    reason="ffmpeg is not installed here (an MP4 needs it; a GIF does not)")
def test_an_mp4_where_ffmpeg_exists_has_the_same_frames(tmp_path):
    import subprocess

    movie = tmp_path / "run.mp4"
    assert main(["simulate", "--controller", "pid", "--scenario", "none", "--duration", "2", "--fps", "5",
                 "--animate", str(movie), "--quiet"]) == 0
    probe = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
                            "stream=nb_read_frames,r_frame_rate,codec_name", "-of", "default=nw=1", str(movie)],
                           capture_output=True, text=True, check=True).stdout.split()
    assert {"codec_name=h264", "r_frame_rate=5/1", "nb_read_frames=11"} <= set(probe), probe

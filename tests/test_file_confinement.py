"""A file you receive reads and writes only inside its own folder; the command line may name any place.

A study file's ``gains_file`` (read) and a tuning file's ``output`` (written) outside the file's
folder are refused in one line, exit 2, before anything runs; ``crane study --gains-path`` names
a gains file (or folder) elsewhere on purpose, ``crane tune --output`` another output folder.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from studies.cli import main
from studies.experiment import stays_inside, write_gains_file

ROOT = Path(__file__).resolve().parents[1]
SMOKE = (ROOT / "examples" / "smoke.toml").read_text()
TUNE = (ROOT / "examples" / "tune_fast.toml").read_text()


def _study(tmp_path, gains_file: str) -> Path:
    """The shipped smoke study in ``tmp_path/study/`` with its first controller reading ``gains_file``."""
    text, n = re.subn(r'^\[\[controllers\]\]\nname = "pid"\n', '[[controllers]]\nname = "pid"\n'
                      f'gains_file = "{gains_file}"\n', SMOKE, count=1, flags=re.M)
    assert n == 1, "the smoke study's first controller moved: the case tests nothing"
    path = tmp_path / "study" / "s.toml"
    path.parent.mkdir(exist_ok=True)
    path.write_text(text)
    return path


def _gains(path: Path) -> Path:
    return write_gains_file(path, controller="pid", gains={"Kp": 900.0}, point={"Kp": 900.0}, meta={})


def _one_line_refusal(capsys, argv, *words):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"crane {argv[0]}: error:"), err
    assert all(w in err[0] for w in words), err[0]


@pytest.mark.parametrize("text,inside", [("out", True), ("a/b/../c", True), ("./x", True), ("../x", False),
                                          ("a/../../x", False), ("/etc", False), ("~/x", False), ("..", False),
                                          ("", False), ("a\0b", False)])
def test_stays_inside_is_lexical_and_refuses_every_way_out(text, inside):
    assert stays_inside(text) is inside


@pytest.mark.parametrize("where", ["tuned/pid.toml", "tuned/../tuned/pid.toml", "ABSOLUTE"])
def test_a_gains_file_inside_the_study_folder_is_read(tmp_path, capsys, where):
    inside = _gains(tmp_path / "study" / "tuned" / "pid.toml")
    assert main(["study", str(_study(tmp_path, str(inside) if where == "ABSOLUTE" else where)), "--check"]) == 0
    assert "study 'smoke'" in capsys.readouterr().out


@pytest.mark.parametrize("where", ["../elsewhere/pid.toml", "ABSOLUTE", "link/pid.toml"])
def test_a_gains_file_outside_the_study_folder_is_refused_unless_named_on_the_command_line(tmp_path, capsys, where):
    outside = _gains(tmp_path / "elsewhere" / "pid.toml")
    (tmp_path / "study").mkdir()
    (tmp_path / "study" / "link").symlink_to(tmp_path / "elsewhere")  # a link out of the folder is out of it
    name = str(outside) if where == "ABSOLUTE" else where
    study = _study(tmp_path, name)
    _one_line_refusal(capsys, ["study", str(study), "--check"], f'gains_file = "{name[:20]}',  # long ones are cut
                      "inside the study file's folder;", "--gains-path")
    # named by the person running the command: the file itself, or its folder
    for allowed in (outside, outside.parent):
        assert main(["study", str(study), "--check", "--gains-path", str(allowed)]) == 0
        capsys.readouterr()
    # naming another place does not open this one
    _one_line_refusal(capsys, ["study", str(study), "--check", "--gains-path", str(tmp_path / "study" / "tuned")],
                      "inside the study file's folder;")


@pytest.mark.parametrize("output", ["../out", "/tmp/crane-tune-out", "a/../../out"])
def test_a_tuning_file_output_outside_its_folder_is_refused(tmp_path, capsys, output):
    text, n = re.subn(r"^\[tuning\]\n", f'[tuning]\noutput = "{output}"\n', TUNE, count=1, flags=re.M)
    assert n == 1
    (tmp_path / "t.toml").write_text(text)
    _one_line_refusal(capsys, ["tune", str(tmp_path / "t.toml"), "--check"], f'output = "{output}"',
                      "inside the tuning file's folder", "--output")
    assert not (tmp_path / "out").exists()


def test_a_tuning_file_output_inside_its_folder_and_the_command_line_output_anywhere(tmp_path, capsys):
    text = re.sub(r"^\[tuning\]\n", '[tuning]\noutput = "runs/here"\n', TUNE, count=1, flags=re.M)
    (tmp_path / "t.toml").write_text(text)
    assert main(["tune", str(tmp_path / "t.toml"), "--check"]) == 0
    assert f"output {tmp_path / 'runs' / 'here'}" in capsys.readouterr().out
    elsewhere = tmp_path.parent / f"{tmp_path.name}-elsewhere"
    assert main(["tune", str(tmp_path / "t.toml"), "--check", "--output", str(elsewhere)]) == 0
    assert f"output {elsewhere}" in capsys.readouterr().out

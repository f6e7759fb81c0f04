"""A new user's first hour: bad paths, formats and missing extras give one line and exit 2
before any simulation; progress shows at once; the experiment overrides change the run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from studies.cli import main

ROOT = Path(__file__).resolve().parents[1]


def guard_runs(monkeypatch) -> list:
    """Make every run refuse to start, recording it: the names the pipeline calls, not where they live.

    Every execution plans its chunks with ``studies.run.pipeline.plan_jobs`` (in this process,
    whichever executor then runs them) and every closed loop of a chunk goes through
    ``studies.run.batch.closed_loop``, the name :func:`~studies.run.batch.simulate_runs` calls;
    ``studies.run.study.run_study`` is what ``compare`` and ``simulate`` call. Patching
    ``studies.run.simulation.closed_loop`` would see none of them (``batch`` bound the name at import).
    """
    import studies.run.batch
    import studies.run.pipeline
    import studies.run.study

    calls = []

    def refuse(*args, **kwargs):
        calls.append(args)
        raise AssertionError("a run started")

    monkeypatch.setattr(studies.run.study, "run_study", refuse)
    monkeypatch.setattr(studies.run.pipeline, "plan_jobs", refuse)
    monkeypatch.setattr(studies.run.batch, "closed_loop", refuse)
    return calls


@pytest.fixture
def no_runs(monkeypatch):
    """Count the runs started (:func:`guard_runs`)."""
    return guard_runs(monkeypatch)


@pytest.mark.parametrize("run", ["run_campaign", "crane study", "crane robustness", "simulate_runs"])
def test_the_guard_fails_when_a_campaign_runs_before_the_check(run, monkeypatch, tmp_path):
    from studies import Campaign, ControllerSpec, run_campaign

    calls = guard_runs(monkeypatch)
    with pytest.raises(AssertionError, match="a run started"):
        if run == "run_campaign":
            run_campaign(Campaign(name="g", controllers=(ControllerSpec("pid"),), scenarios=("none",), draws=1,
                                  duration=1.0, metrics=("mse",)))
        elif run == "crane study":
            main(["study", str(ROOT / "examples" / "smoke.toml"), "--executor", "serial", "--output",
                  str(tmp_path / "out"), "--no-figures", "--quiet"])
        elif run == "crane robustness":
            cfg = tmp_path / "r.toml"
            cfg.write_text('[robustness]\ncontrollers = ["pid"]\nscenarios = ["none"]\nduration = 1.0\n')
            main(["robustness", str(cfg), "--out", str(tmp_path / "r"), "--quiet"])
        else:  # the batch itself, below any campaign: its closed loop is what the guard patches
            from studies.experiment import get_scenario
            from studies.run import plant_for
            from studies.run.batch import simulate_runs

            sc = get_scenario("none").with_(duration=1.0)
            plant = plant_for(sc.plant, sc.dt)
            simulate_runs(ControllerSpec("pid"), sc, plant, design=sc.plant, reference=sc.reference_array(),
                          forcing=sc.forcing([0], plant.n_sines), x0=plant.model.rest_state(), seeds=[0],
                          params=[sc.plant], throw=True)
    assert calls


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "a_file"
    path.write_text("not a folder")
    return path


def bad_commands(a_file):
    return {
        "compare --out FILE": (["compare", "--quick", "--out", a_file], "is a file, not a folder"),
        "compare --out /proc": (["compare", "--quick", "--out", "/proc/nope"], "cannot write there"),
        "compare --set bad": (["compare", "--quick", "--set", "plant.m_t=-1"], "CraneParams.m_t = -1.0"),
        "compare --set typo": (["compare", "--quick", "--set", "plant.mt=1"], "did you mean 'm_t'?"),
        "compare --set form": (["compare", "--quick", "--set", "m_t=1"], "plant.<field>=<value>"),
        "compare --reference": (["compare", "--quick", "--reference", "ramp:2"], "step:TARGET"),
        "compare --duration": (["compare", "--quick", "--duration", "1.05"], "whole number"),
        "simulate --plot xyz": (["simulate", "--controller", "pid", "--scenario", "none", "--plot", "p.xyz"],
                                "format 'xyz' is not supported"),
        "simulate --out FILE": (["simulate", "--controller", "pid", "--scenario", "none", "--out", a_file],
                                "is a file"),
        "simulate --out /proc": (["simulate", "--controller", "pid", "--scenario", "none", "--out", "/proc/x"],
                                 "cannot write there"),
        "simulate --reference": (["simulate", "--controller", "pid", "--scenario", "none", "--reference",
                                  "quintic:0,1,-5"], "Quintic.duration = -5.0"),
        "audit --out FILE": (["audit", "--out", a_file], "is a file"),
        "docs --out FILE": (["docs", "--out", a_file], "is a file"),
    }


@pytest.mark.parametrize("case", list(bad_commands(Path("x"))))
def test_bad_paths_formats_and_overrides_fail_in_one_line_before_any_run(case, a_file, no_runs, capsys):
    argv, expected = bad_commands(a_file)[case]
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2 and no_runs == [], err
    assert len(err.strip().splitlines()) == 1 and err.startswith("crane ") and expected in err, err


@pytest.mark.parametrize("argv, module, fix", [
    (["docs"], "sphinx", "pip install -e '.[docs]'"),
    (["docs"], "numpydoc", "pip install -e '.[docs]'"),
    (["study", str(ROOT / "examples" / "smoke.toml"), "--executor", "dask"], "distributed",
     "pip install -e '.[dist]'"),
])
def test_a_missing_extra_gives_the_install_command(argv, module, fix, monkeypatch, no_runs, capsys, tmp_path):
    import importlib.util

    import studies.cli.docs

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == module else real(name, *a))
    monkeypatch.setattr(studies.cli.docs, "build_docs", lambda **k: no_runs.append(k) or 0)
    monkeypatch.chdir(tmp_path)
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and no_runs == [] and len(err.strip().splitlines()) == 1, err
    assert module in err and fix in err


def _first_stderr_output(proc, found, stop):
    buf = b""
    while not stop.is_set():
        ch = proc.stderr.read(1)
        if not ch:
            break
        buf += ch
        if (b"plant:" in buf or b"study:" in buf) and "t" not in found:
            found["t"] = time.perf_counter()
    found["stderr"] = buf.decode(errors="replace")


def test_compare_prints_its_header_and_first_progress_line_within_5_s(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "studies.cli", "compare", "--controllers", "pid", "lqr", "--scenarios", "none",
           "low", "--out", str(tmp_path / "out"), "--no-figures", "--no-timeseries"]
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    found, stop = {}, threading.Event()
    reader = threading.Thread(target=_first_stderr_output, args=(proc, found, stop), daemon=True)
    reader.start()
    try:
        stdout, _ = proc.communicate(timeout=300)
    finally:
        stop.set()
        reader.join(timeout=10)
    assert proc.returncode == 0, found.get("stderr")
    assert "t" in found, found.get("stderr")
    assert found["t"] - start < 5.0, f"first progress line after {found['t'] - start:.1f} s"
    text = stdout.decode()
    assert text.startswith("Comparison: pid, lqr on none-v1, low-v1, 1 seed(s) each (4 runs)")
    assert "4/4" in found["stderr"]  # the bar reached the end
    quiet = subprocess.run(cmd + ["--quiet"], capture_output=True, text=True, env=env, timeout=300)
    assert quiet.returncode == 0 and "study:" not in quiet.stderr and "plant:" not in quiet.stderr


def _simulate_json(*extra):
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["simulate", "--controller", "pid", "--scenario", "none", "--json", *extra])
    assert rc == 0
    return json.loads(buf.getvalue())


def test_overrides_change_the_experiment_and_its_hash():
    base = _simulate_json()
    longer = _simulate_json("--duration", "30")
    heavier = _simulate_json("--set", "plant.m_t=200")
    moved = _simulate_json("--reference", "step:1.5")
    finer = _simulate_json("--dt", "0.05", "--duration", "10")
    assert base["samples"] == 201 and longer["samples"] == 301 and finer["samples"] == 201
    assert base["scenario"] == "none-v1" and heavier["scenario"] == "none-custom-v1"
    hashes = {r["config_hash"] for r in (base, longer, heavier, moved, finer)}
    assert len(hashes) == 5  # every override is a different experiment
    assert heavier["metrics"]["mse"] != base["metrics"]["mse"]
    # the same saturated start accelerates a heavier trolley less: it is behind at first
    assert heavier["metrics"]["rise_time"] > base["metrics"]["rise_time"]
    # the step to 1.5 m has a larger initial error: MSE grows
    assert moved["metrics"]["mse"] > base["metrics"]["mse"]
    assert base["units"]["mse"] == "m²"


def test_study_file_reference_changes_the_campaign_and_its_hash(tmp_path):
    from studies.experiment import Quintic
    from studies.experiment import StudyFileError, parse_study_file

    doc = {"study": {"name": "r", "seed": 1, "draws": 2, "scenarios": ["none"]},
           "controllers": [{"name": "PID"}]}
    plain = parse_study_file(doc)
    moved = parse_study_file({**doc, "reference": {"kind": "quintic", "target": 1.5, "duration": 4.0}})
    assert moved.campaign.scenario("none").reference == Quintic(target=1.5, duration=4.0)
    assert plain.campaign.scenario("none").reference != moved.campaign.scenario("none").reference
    assert plain.campaign.config_hash != moved.campaign.config_hash
    heavier = parse_study_file({**doc, "plant": {"m_t": 200.0}})
    assert heavier.campaign.config_hash != plain.campaign.config_hash
    again = type(moved.campaign).from_config(moved.campaign.to_config())
    assert again.config_hash == moved.campaign.config_hash
    for bad, words in (({"kind": "ramp"}, "must be one of step, quintic, switching"),
                       ({"kind": "step", "targte": 1.0}, "unknown field 'targte'"),
                       ({"kind": "quintic", "duration": -1.0}, "Quintic.duration = -1.0")):
        with pytest.raises(StudyFileError, match="\\[reference\\]") as info:
            parse_study_file({**doc, "reference": bad})
        assert words in str(info.value) and "\n" not in str(info.value)


def test_names_are_case_insensitive_with_did_you_mean(capsys):
    from studies.experiment import get_scenario

    assert get_scenario("LOW-V1").name == "low-v1"
    with pytest.raises(ValueError, match="did you mean 'random'"):
        get_scenario("randon")
    from controllers import controller_class, make_controller

    assert make_controller("LQR").name == "lqr" and controller_class("Pid").__name__ == "PidController"
    with pytest.raises(ValueError, match="did you mean 'nnsmc'"):
        controller_class("nnsmcc")
    from studies.run import run_study

    with pytest.raises(ValueError, match="did you mean 'hsmc'"):
        run_study(["hsmcc"], ["none"])
    with pytest.raises(SystemExit) as info:  # argparse's own exit, one line
        main(["simulate", "--controller", "propsed", "--scenario", "none"])
    assert info.value.code == 2 and "did you mean 'proposed'?" in capsys.readouterr().err


def test_version(capsys):
    import ocp_crane

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and ocp_crane.__version__ in capsys.readouterr().out


@pytest.mark.parametrize("installed", [True, False])
def test_docs_bundle_mathjax_or_warn_when_it_comes_from_the_cdn(installed, monkeypatch):
    import importlib.util
    import runpy

    real = importlib.util.find_spec
    if not installed:
        monkeypatch.setattr(importlib.util, "find_spec",
                            lambda name, *a: None if name == "sphinx-mathjax-offline" else real(name, *a))
    elif real("sphinx-mathjax-offline") is None:
        pytest.skip("sphinx-mathjax-offline is not installed here")
    monkeypatch.delenv("CRANE_DOCS_MATHJAX", raising=False)
    monkeypatch.setattr(sys, "path", list(sys.path))  # conf.py prepends its folders
    conf = runpy.run_path(str(ROOT / "docs" / "conf.py"))
    assert conf["MATHJAX_OFFLINE"] is installed
    assert ("sphinx-mathjax-offline" in conf["extensions"]) is installed

    class App:
        connected = []

        def connect(self, event, fn):
            self.connected.append((event, fn))

    app = App()
    conf["setup"](app)
    assert bool(app.connected) is not installed  # the CDN fallback connects its build warning


def test_a_study_file_scenario_typo_gets_did_you_mean():
    from studies.experiment import StudyFileError, parse_study_file

    doc = {"study": {"name": "r", "seed": 1, "draws": 2, "scenarios": ["randon"]}, "controllers": [{"name": "pid"}]}
    with pytest.raises(StudyFileError, match=r"scenarios = .randon. is not allowed: not a known scenario "
                                             r"\(did you mean 'random'\?\): allowed are none-v1"):
        parse_study_file(doc)


def test_run_study_names_a_factory_by_the_controller_it_builds():
    from controllers.pid import PidController
    from studies.experiment import get_scenario
    from studies.run import run_study

    def my_factory(sc):
        return PidController(dt=sc.dt, u_min=sc.u_min, u_max=sc.u_max)

    sc = get_scenario("none").with_(duration=1.0)
    study = run_study([my_factory], [sc])
    assert list(study.runs["controller"]) == ["pid"]  # not "my_factory"

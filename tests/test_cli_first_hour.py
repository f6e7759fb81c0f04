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
        "compare --dt hint": (["compare", "--quick", "--dt", "0.3"],
                              "try --duration 19.8 (66 periods) or --duration 20.1 (67 periods)"),
        "compare --set integer": (["compare", "--quick", "--set", "plant.n_modes=2.5"],
                                  "plant.n_modes takes an integer: '2.5' is not a whole number (e.g. 2 or 3)"),
        "compare --reference arity": (["compare", "--quick", "--reference", "quintic:0,1.2"],
                                      "quintic needs 3 values (START, TARGET, DURATION), got 2"),
        "compare --gains no match": (["compare", "--quick", "--gains", "results/tune/t/tuned/*.toml"],
                                     "no file matches this pattern"),
        "compare --option form": (["compare", "--quick", "--option", "horizon=30"], "CONTROLLER.KEY=VALUE"),
        "compare --option not run": (["compare", "--quick", "--option", "nmpc.horizon=30"],
                                     "controller 'nmpc' is not in this run"),
        "compare --option typo": (["compare", "--quick", "--option", "pid.kp=300"],
                                  "pid has no option 'kp' (did you mean 'Kp'?)"),
        "compare --option value": (["compare", "--controllers", "nmpc", "--option", "nmpc.horizon=0"],
                                   "NmpcOptions.horizon = 0 is not allowed"),
        "compare --option solver": (["compare", "--controllers", "nmpc", "--option", "nmpc.solver=simplex"],
                                    "SolverOptions.method = 'simplex' is not allowed"),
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
    (["compare", "--quick", "--export", "mat", "--export", "netcdf"], "xarray", "pip install -e '.[interop]'"),
    (["study", str(ROOT / "examples" / "smoke.toml"), "--export", "netcdf"], "xarray", "pip install -e '.[interop]'"),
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


def test_compare_prints_its_header_and_first_progress_line_within_5_s(tmp_path, capfd):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    args = ["compare", "--controllers", "pid", "lqr", "--scenarios", "none", "low", "--out", str(tmp_path / "out"),
            "--no-figures", "--no-timeseries"]
    cmd = [sys.executable, "-m", "studies.cli", *args]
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
    # the same command with --quiet (in this process: its latency is not the question; capfd sees
    # whatever reaches file descriptor 2 as well as sys.stderr) prints no progress line
    capfd.readouterr()
    assert main(args + ["--quiet"]) == 0
    quiet = capfd.readouterr()
    assert quiet.out.startswith("Comparison: pid, lqr on none-v1, low-v1")
    assert "study:" not in quiet.err and "plant:" not in quiet.err, quiet.err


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


_BLOCK = """
import os
import sys

BLOCKED = set(os.environ["CRANE_TEST_BLOCK"].split(","))


class Block:
    \"\"\"Refuse to import these packages, as if they were not installed.\"\"\"

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)


sys.meta_path.insert(0, Block())
from studies.cli import main

rc = main(sys.argv[1:])
assert not BLOCKED & set(sys.modules), "the export imported them"
import studies.interop  # the exports import without Gymnasium; the environments say what is missing

try:
    studies.interop.CraneEnv
except ImportError as exc:
    assert "needs gymnasium" in str(exc) and "ocp-crane[interop]" in str(exc), exc
else:
    raise AssertionError("CraneEnv without gymnasium")
sys.exit(rc)
"""


def _compare_blocking(blocked: str, fmt: str, out):
    """``crane compare --export fmt`` of one short pid run in a fresh interpreter that cannot import ``blocked``."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", CRANE_TEST_BLOCK=blocked)
    proc = subprocess.run([sys.executable, "-c", _BLOCK, "compare", "--controllers", "pid", "--scenarios", "none",
                           "--duration", "2", "--no-figures", "--no-timeseries", "--quiet", "--export", fmt,
                           "--out", str(out)], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc


def test_export_netcdf_needs_xarray_but_not_gymnasium(tmp_path):
    xr = pytest.importorskip("xarray")
    out = tmp_path / "cmp"
    proc = _compare_blocking("gymnasium", "netcdf", out)
    assert f"wrote {out / 'study.nc'}" in proc.stdout
    with xr.open_dataset(out / "study.nc") as ds:
        assert ds["u"].attrs["units"] == "N" and ds["u"].shape[-1] == 21


def test_export_mat_needs_neither_gymnasium_nor_xarray(tmp_path):
    from scipy.io import loadmat

    out = tmp_path / "cmp"
    proc = _compare_blocking("gymnasium,xarray", "mat", out)
    assert f"wrote {out / 'study.mat'}" in proc.stdout
    m = loadmat(out / "study.mat", simplify_cells=True)
    assert m["controller"] == "pid" and m["u"].shape == (21,) and m["units"]["u"] == "N"
    assert m["time"][-1] == pytest.approx(2.0)


def _simulate(*argv):
    """``crane simulate ... --json`` in this process: (parsed JSON, stderr)."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["simulate", "--json", *argv])
    assert rc in (0, 1), err.getvalue()

    def refuse(text):
        raise AssertionError(f"{text} is not JSON")

    return json.loads(out.getvalue(), parse_constant=refuse), err.getvalue()


def test_json_has_null_for_undefined_numbers_and_says_why():
    # 3 s of target switching: the last move (at 20 s) never comes, so its step metrics are undefined
    res, err = _simulate("--controller", "pid", "--scenario", "switch-none", "--duration", "3")
    assert res["metrics"]["rise_time"] is None and res["metrics"]["overshoot"] is None
    assert res["undefined"]["rise_time"] == "never reached (inf)"
    assert res["undefined"]["overshoot"] == "undefined (nan)"
    assert all(v is not None for k, v in res["metrics"].items() if k not in res["undefined"])
    assert "the reference's last move (at 20 s) comes after the run's end (3 s)" in err


def test_a_value_far_outside_a_cranes_range_is_warned_about_with_what_it_implies():
    from ocp_crane import CraneModel, CraneParams

    f1 = CraneModel(CraneParams(EI=1.5)).natural_frequencies("free")[0]
    f1_default = CraneModel(CraneParams()).natural_frequencies("free")[0]
    res, err = _simulate("--controller", "pid", "--scenario", "none", "--duration", "2", "--set", "plant.EI=1.5")
    lines = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(lines) == 1, err
    assert lines[0].startswith("crane simulate: warning: plant.EI = 1.5 N m² is far outside a deep-sea crane's "
                               "range (1000 to 1e+10 N m²)")
    assert f"f1 = {f1:.2g} Hz, {f1_default / f1:.0f}× below the default ({f1_default:.3g} Hz)" in lines[0]
    assert res["status"] == "ok"  # warned, not refused
    _, quiet = _simulate("--controller", "pid", "--scenario", "none", "--duration", "2", "--set", "plant.m_t=200")
    assert "warning" not in quiet  # a heavier trolley is a plausible crane


def test_a_new_reference_rewrites_the_description():
    from studies.cli.common import describe_reference
    from studies.experiment.scenarios import SCENARIOS

    for sc in SCENARIOS.values():  # the ready-made descriptions begin with their reference in words
        assert sc.description.startswith(describe_reference(sc.reference)), sc.name
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["simulate", "--controller", "pid", "--scenario", "none", "--duration", "2",
                     "--reference", "step:1.5"]) == 0
    header = out.getvalue().splitlines()[0]
    assert "): step 0 → 1.5 m, no disturbance" in header and "1.2 m" not in header


def test_controller_options_change_the_run_and_its_hash_and_are_shown():
    base, _ = _simulate("--controller", "pid", "--scenario", "none", "--duration", "5")
    stiff, err = _simulate("--controller", "pid", "--scenario", "none", "--duration", "5",
                           "--option", "pid.Kp=900", "--option", "pid.anti_windup=false")
    assert stiff["controller_options"] == {"gains": {"Kp": 900.0, "anti_windup": False}, "options": {}}
    assert stiff["config_hash"] != base["config_hash"] and stiff["scenario"] == base["scenario"]
    assert stiff["metrics"]["mse"] != base["metrics"]["mse"]
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        main(["simulate", "--controller", "pid", "--scenario", "none", "--duration", "1", "--option", "pid.Kp=900"])
    assert "options pid.Kp=900)" in err.getvalue()


def test_nmpc_solver_and_preview_options_parse_to_its_gains():
    import dataclasses

    from controllers.nmpc import NmpcOptions
    from ocp_crane.ocp import SolverOptions
    from studies.cli.common import CliError, display_label, parse_controller_options
    from studies.experiment.specs import ControllerSpec, build_gains

    opts = parse_controller_options(["nmpc.horizon=30", "nmpc.solver=ipopt", "NMPC.preview=off"], ["pid", "nmpc"])
    gains = build_gains("nmpc", opts["nmpc"]["gains"])
    assert isinstance(gains, NmpcOptions) and gains.horizon == 30 and gains.preview is False
    assert gains.solver == SolverOptions(method="ipopt")  # that solver with its own defaults
    one = parse_controller_options(["nmpc.solver.max_iter=5"], ["nmpc"])
    assert build_gains("nmpc", one["nmpc"]["gains"]).solver == dataclasses.replace(NmpcOptions().solver, max_iter=5)
    # the label says when NMPC previews the reference (its default), and not when it does not
    assert display_label("nmpc") == "nmpc (preview)" and display_label("pid") == "pid"
    assert display_label(ControllerSpec("nmpc", gains={"preview": False})) == "nmpc"
    with pytest.raises(CliError, match="nmpc.preview takes true or false"):
        parse_controller_options(["nmpc.preview=maybe"], ["nmpc"])

"""Plug-in controllers: a throwaway package with entry points, installed into a temporary
``site`` folder (a ``.dist-info`` with ``entry_points.txt`` on the subprocess's path), used by
name from ``crane simulate`` and a study file; broken ones refused before anything runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

BROKEN = '''
import numpy as np
from controllers import Controller


class NotAController:
    """Not a subclass of Controller."""


class Noisy(Controller):
    """Breaks seed determinism: draws from the global generator, not from reset's seeds."""

    name = "noisy"
    signal_names = ()

    def __init__(self, *, gains=None, design_params=None, **kw):
        super().__init__(**kw)

    def _reset(self, rngs):
        pass

    def _step(self, t, y, r):
        return np.random.standard_normal(len(y)), {}
'''


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """A folder holding an installed package ``crane_plugin_demo`` with three entry points."""
    site = tmp_path_factory.mktemp("site")
    pkg = site / "crane_plugin_demo"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    # the documentation's worked PD example, verbatim, as the user's own module
    (pkg / "pd.py").write_text((ROOT / "docs" / "_ext" / "crane_example.py").read_text())
    (pkg / "broken.py").write_text(BROKEN)
    info = site / "crane_plugin_demo-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: crane-plugin-demo\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent("""\
        [ocp_crane.controllers]
        MyPD = crane_plugin_demo.pd:PdController
        notacontroller = crane_plugin_demo.broken:NotAController
        noisy = crane_plugin_demo.broken:Noisy
        """))
    return site


def crane(site, *args, cwd=None):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(ROOT)]), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "studies.cli", *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=300, check=False)


def study_file(tmp_path, name, gains=None):
    path = tmp_path / "plugin.toml"
    gains_line = "gains = { " + ", ".join(f"{k} = {v!r}" for k, v in gains.items()) + " }" if gains else ""
    path.write_text("\n".join([
        "[study]", 'name = "plugin"', "seed = 1", "draws = 2", 'scenarios = ["none"]', "duration = 3.0",
        'output = "out"', 'metrics = ["mse", "max_error"]', "",
        "[[controllers]]", f"name = {json.dumps(name)}", gains_line, "",
        "[executor]", 'kind = "serial"', ""]))
    return path


def test_a_plugin_runs_by_name_in_simulate(site):
    out = crane(site, "simulate", "--controller", "mypd", "--scenario", "none", "--duration", "5", "--json")
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["controller"] == "mypd" and res["status"] == "ok" and res["samples"] == 51
    assert 0 < res["metrics"]["mse"] < 1.44  # it moved towards the 1.2 m target
    # names are case-insensitive (the entry point is spelt MyPD)
    assert crane(site, "simulate", "--controller", "MYPD", "--scenario", "none", "--duration", "1").returncode == 0


def test_a_plugin_runs_by_name_in_a_study_file(site, tmp_path):
    path = study_file(tmp_path, "MyPD", gains={"kp": 200.0})
    out = crane(site, "study", path, "--quiet", "--no-figures")
    assert out.returncode == 0, out.stderr
    import pandas as pd

    runs = pd.read_csv(tmp_path / "out" / "runs.csv", comment="#")
    assert set(runs["controller"]) == {"mypd"} and len(runs) == 2 and (runs["status"] == "ok").all()


def test_a_class_path_in_a_study_file_needs_allow_import(site, tmp_path):
    path = study_file(tmp_path, "crane_plugin_demo.pd:PdController")
    refused = crane(site, "study", path, "--check")
    assert refused.returncode == 2
    assert len(refused.stderr.strip().splitlines()) == 1 and "--allow-import" in refused.stderr
    allowed = crane(site, "study", path, "--check", "--allow-import")
    assert allowed.returncode == 0, allowed.stderr


def test_a_plugin_that_is_not_a_controller_is_refused_in_one_line(site, tmp_path):
    out = crane(site, "simulate", "--controller", "notacontroller", "--scenario", "none")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "is refused" in out.stderr and "not a subclass of controllers.base.Controller" in out.stderr
    bad = crane(site, "study", study_file(tmp_path, "notacontroller"), "--check")
    assert bad.returncode == 2 and "not a subclass" in bad.stderr


def test_a_plugin_that_breaks_the_contract_is_refused_with_the_checks_message(site, tmp_path):
    from controllers import check_controller

    expected = None
    sys.path.insert(0, str(site))
    try:
        from crane_plugin_demo.broken import Noisy

        try:
            check_controller(lambda: Noisy(dt=0.1))
        except ValueError as exc:
            expected = str(exc)
    finally:
        sys.path.remove(str(site))
        sys.modules.pop("crane_plugin_demo.broken", None)
        sys.modules.pop("crane_plugin_demo", None)
    assert expected and "seed determinism" in expected
    expected = expected.split(": u differs")[0]  # the values after it are random draws
    out = crane(site, "simulate", "--controller", "noisy", "--scenario", "none")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert expected in out.stderr, out.stderr
    bad = crane(site, "study", study_file(tmp_path, "noisy"), "--check")
    assert bad.returncode == 2 and "seed determinism" in bad.stderr, bad.stderr


# -- plug-ins cannot break the paper comparison ----------------------------------------------
@pytest.fixture
def broken_site(tmp_path, monkeypatch):
    """In this process: an installed package with a good plug-in (the docs' PD), one whose module
    is missing and one that fails the contract check, found through ``sys.path`` like any installed
    distribution."""
    from controllers import plugins

    pkg = tmp_path / "crane_plugin_mixed"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "pd.py").write_text((ROOT / "docs" / "_ext" / "crane_example.py").read_text())
    (pkg / "broken.py").write_text(BROKEN)
    info = tmp_path / "crane_plugin_mixed-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: crane-plugin-mixed\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[ocp_crane.controllers]\nmixedpd = crane_plugin_mixed.pd:PdController\n"
                                           "ghost = crane_plugin_mixed.missing:Ghost\n"
                                           "noisy = crane_plugin_mixed.broken:Noisy\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    plugins.refresh()
    yield tmp_path
    plugins.refresh()
    for name in [m for m in sys.modules if m.startswith("crane_plugin_mixed")]:
        del sys.modules[name]


def _compare(argv, capsys):
    from studies.cli import main

    rc = main(["compare", *map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_a_broken_plugin_leaves_compare_quick_to_the_shipped_controllers(broken_site, tmp_path, capsys):
    import pandas as pd

    from controllers import CONTROLLER_NAMES

    rc, out, err = _compare(["--quick", "--duration", "1", "--no-figures", "--no-timeseries", "--quiet",
                             "--out", tmp_path / "q"], capsys)
    assert rc == 0, err
    # (a 1 s run also warns that switch-random's last move comes after its end)
    warnings = sorted(ln for ln in err.splitlines() if "plug-in" in ln)
    assert len(warnings) == 2, err  # one line per broken plug-in, naming it and why
    assert warnings[0].startswith("crane compare: warning: plug-in 'ghost' skipped:")
    assert "ModuleNotFoundError" in warnings[0] and "crane_plugin_mixed.missing" in warnings[0]
    assert warnings[1].startswith("crane compare: warning: plug-in 'noisy' skipped:")
    assert "seed determinism" in warnings[1]
    runs = pd.read_csv(tmp_path / "q" / "study" / "runs.csv")
    shipped = [c for c in CONTROLLER_NAMES if c != "nmpc"]
    assert list(dict.fromkeys(runs["controller"])) == shipped and (runs["status"] == "ok").all()
    # the good plug-in is named in the header, but does not join the paper comparison
    assert "installed plug-ins not compared: mixedpd" in out and "mixedpd" not in out.split("\n\n", 1)[1]


def test_with_plugins_adds_the_good_ones_and_lists_them_in_the_header(broken_site, tmp_path, capsys):
    import pandas as pd

    rc, out, err = _compare(["--controllers", "pid", "--with-plugins", "--scenarios", "none", "--duration", "1",
                             "--no-figures", "--no-timeseries", "--quiet", "--out", tmp_path / "w"], capsys)
    assert rc == 0, err
    assert out.startswith("Comparison: pid, mixedpd on none-custom-v1")
    assert "  plug-ins: mixedpd (crane_plugin_mixed.pd:PdController)" in out
    assert len(err.strip().splitlines()) == 2 and "'ghost' skipped" in err and "'noisy' skipped" in err
    runs = pd.read_csv(tmp_path / "w" / "study" / "runs.csv")
    assert list(runs["controller"]) == ["pid", "mixedpd"]


@pytest.mark.parametrize("name, why", [("ghost", "failed to load"), ("noisy", "seed determinism")])
def test_a_broken_plugin_named_on_the_command_line_is_refused_in_one_line(broken_site, capsys, name, why):
    from studies.cli import main

    with pytest.raises(SystemExit) as info:
        main(["compare", "--controllers", "pid", name])
    err = capsys.readouterr().err
    assert info.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert "argument --controllers" in err and f"'{name}'" in err and why in err, err

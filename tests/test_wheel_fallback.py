"""The shipped examples and docs sources from an installed-like layout, without building a wheel.

The packages are copied into a ``site`` folder with no checkout around them, and ``setup.py``'s
own copy step (:func:`copy_shipped`, what ``build_py`` runs into the wheel) writes
``studies/_shipped`` beside them; a subprocess then runs ``crane`` from an empty working folder
with only that ``site`` on its path. (``tests/test_wheel.py``, ``slow``, builds and installs the
real wheel.)
"""

from __future__ import annotations

import json
import os
import runpy
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Runs in the subprocess: each command through ``studies.cli.main``, the expensive parts (the
#: robustness matrix, Sphinx) replaced by recorders of what they were given.
_PROBE = r"""
import json, sys
from pathlib import Path
import studies.cli as cli
import studies.cli.docs as docs
import studies.robustness as robustness

seen = {}
def fake_build_docs(**kw):
    seen["docs"] = {k: str(v) for k, v in kw.items()}
    return 0
docs.build_docs = fake_build_docs
class Stop(Exception):
    pass
def fake_run_robustness(config, progress=None):
    seen["robustness"] = config.name if hasattr(config, "name") else type(config).__name__
    raise Stop
robustness.run_robustness = fake_run_robustness

status = {}
for argv in (["study", "examples/smoke.toml", "--check"], ["study", "smoke", "--check"],
             ["tune", "examples/tune_fast.toml", "--check"], ["study", "examples/nothing.toml", "--check"],
             ["docs"]):
    status[" ".join(argv)] = cli.main(argv)
try:
    cli.main(["robustness", "robustness/quick.toml"])
except Stop:
    status["robustness"] = "ran"
print("PROBE " + json.dumps({"status": status, "seen": seen}))
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """``(site, work)``: the packages with their shipped files, and an empty working folder."""
    base = tmp_path_factory.mktemp("installed")
    site = base / "site"
    for package in ("ocp_crane", "controllers", "studies"):
        shutil.copytree(ROOT / package, site / package, ignore=shutil.ignore_patterns("_shipped"))
    copy_shipped = runpy.run_path(str(ROOT / "setup.py"), run_name="setup_for_tests")["copy_shipped"]
    copies = copy_shipped(ROOT, site / "studies" / "_shipped")
    assert site / "studies" / "_shipped" / "docs" / "conf.py" in copies
    (site / "studies" / "_shipped" / "docs" / "conf.py").chmod(0o444)  # an installed package may be read-only
    work = base / "work"
    work.mkdir()
    return site, work


@pytest.fixture(scope="module")
def probe(installed):
    site, work = installed
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    proc = subprocess.run([sys.executable, "-c", _PROBE], cwd=work, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(x for x in proc.stdout.splitlines() if x.startswith("PROBE "))
    return json.loads(line.removeprefix("PROBE ")), proc.stdout, proc.stderr, site, work


def test_study_and_tune_take_a_shipped_example_by_its_readme_path_or_name(probe):
    result, out, err, site, work = probe
    shipped = site / "studies" / "_shipped" / "examples"
    for command, name in (("study examples/smoke.toml", "smoke.toml"), ("study smoke", "smoke.toml"),
                          ("tune examples/tune_fast.toml", "tune_fast.toml")):
        assert result["status"][command + " --check"] == 0
        given = command.split()[1]
        lines = [x for x in err.splitlines() if x.startswith(f"crane {command.split()[0]}: {given} is not in ")]
        assert len(lines) == 1, command  # one line, naming the copy used
        assert lines[0].endswith(f"using the shipped examples/{name} ({shipped / name})"), lines[0]
    # the output is the one root under the working folder, never the package's folder
    assert out.count("output results/study/smoke") == 2
    assert "output results/tune/tune-fast" in out
    assert str(site) not in "".join(x for x in out.splitlines() if "output" in x)


def test_a_file_that_is_neither_here_nor_shipped_is_the_usual_one_line(probe):
    result, out, err, *_ = probe
    assert result["status"]["study examples/nothing.toml --check"] == 2
    lines = [x for x in err.splitlines() if "nothing.toml" in x]
    assert len(lines) == 1 and lines[0].startswith("crane study: error:") and "shipped" not in lines[0]


def test_robustness_runs_the_shipped_matrix(probe):
    result, out, err, site, work = probe
    assert result["status"]["robustness"] == "ran"
    assert f"({site / 'studies' / '_shipped' / 'examples' / 'robustness' / 'quick.toml'})" in err
    # what runs is said before the first condition (which takes seconds)
    assert "robustness: pid, lqr, hsmc on none, 1 seed(s) per condition; output results/robustness" in err


def test_docs_build_from_a_writable_copy_of_the_shipped_sources(probe):
    result, out, err, site, work = probe
    assert result["status"]["docs"] == 0
    docs = result["seen"]["docs"]
    source = work / "results" / "docs" / "source" / "docs"
    assert docs["source"] == str(Path("results/docs/source/docs")) and docs["out"] == str(Path("results/docs/html"))
    for name in ("conf.py", "index.md", "_ext/crane_docs.py", "_static/crane.css", "study_fast.toml"):
        assert (source / name).is_file(), name
    assert (source.parent / "examples" / "paper_uncertainty.toml").is_file()  # the full profile's ../examples
    assert os.access(source / "conf.py", os.W_OK)  # the copy is the user's, a rebuild can refresh it
    assert f"copied into {Path('results/docs/source/docs')}" in err
    # every file the checkout's docs build reads is shipped: the tracked sources, nothing generated
    tracked = subprocess.run(["git", "ls-files", "docs"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    if tracked:  # a checkout without git (an sdist) has nothing to compare with
        wanted = {p for p in tracked if not p.endswith(".gitignore")}
        have = {p.relative_to(source.parent).as_posix() for p in source.rglob("*") if p.is_file()}
        assert wanted <= have, sorted(wanted - have)

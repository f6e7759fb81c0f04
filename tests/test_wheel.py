"""The wheel: built from the sdist (as `python -m build` does), installed into a fresh venv (not
editable, no checkout on the path), `crane compare --quick` runs from it and the files the README
names beside the packages are found. Slow: the venv installs every dependency (torch from the
local CPU wheel that its ``==2.13.0`` pin finds, never a CUDA build)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _run(cmd, **kw):
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, check=False, **kw)
    assert proc.returncode == 0, f"{cmd}: {proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    if importlib.util.find_spec("build") is None:
        pytest.skip("the build package is not installed (pip install -e '.[release]')")
    dist = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "build", "--outdir", dist, ROOT], timeout=1200)
    wheels = sorted(dist.glob("ocp_crane-*.whl"))
    assert len(wheels) == 1 and len(list(dist.glob("ocp_crane-*.tar.gz"))) == 1
    return wheels[0]


def test_the_wheel_carries_the_packages_and_the_shipped_files(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in ("ocp_crane/__init__.py", "controllers/__init__.py", "studies/cli/__init__.py",
                 "studies/report/animation.py", "studies/_shipped/examples/paper_claims.toml",
                 "studies/_shipped/examples/robustness/quick.toml", "studies/_shipped/tests/golden/floors.json",
                 "studies/_shipped/docs/study_fast.toml", "studies/_shipped/docs/conf.py",
                 "studies/_shipped/docs/index.md", "studies/_shipped/docs/_ext/crane_docs.py",
                 "studies/_shipped/docs/_static/crane.css"):
        assert name in names, name
    assert not any(n.startswith(("tests/", "docs/", "benchmarks/")) for n in names)


def test_a_fresh_venv_runs_compare_quick_from_the_wheel(wheel, tmp_path):
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", venv], timeout=300)
    py = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["OMP_NUM_THREADS"] = "1"
    _run([py, "-m", "pip", "install", "--quiet", wheel], env=env, timeout=3000)
    work = tmp_path / "work"  # no checkout here nor on the path: only the installed package
    work.mkdir()
    probe = _run([py, "-c", "import torch, studies, studies.cli.common as c; print(torch.__version__); "
                            "print(studies.__file__); print(c.shipped_file('examples/paper_claims.toml')); "
                            "print(c.shipped_file('tests/golden/run_study_grid.json')); "
                            "print(c.shipped_file('docs/campaign_fast.toml'))"], env=env, cwd=work, timeout=300)
    torch_version, module, *shipped = probe.stdout.split()
    assert torch_version == "2.13.0+cpu"  # the local CPU wheel, not a CUDA build
    assert module.startswith(str(venv)) and all(p.startswith(str(venv)) and Path(p).is_file() for p in shipped)
    out = _run([venv / "bin" / "crane", "compare", "--quick", "--no-progress"], env=env, cwd=work, timeout=3000)
    assert out.stdout.startswith("Comparison: pid, lqr, hsmc, nnsmc, proposed on none-v1, random-v1")
    table = (work / "results" / "compare" / "comparison.csv").read_text().splitlines()
    assert len(table) == 1 + 5 * 3
    version = _run([venv / "bin" / "crane", "--version"], env=env, cwd=work, timeout=120)
    import ocp_crane

    assert version.stdout.strip() == f"crane (ocp-crane) {ocp_crane.__version__}"

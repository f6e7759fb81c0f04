"""The compile cache loads only what this user built: foreign, open or broken artefacts are refused or rebuilt."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ocp_crane import codegen
from ocp_crane._cache import KEY_NAME, SIG_SUFFIX, CacheError

needs_cc = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")
OTHER_UID = 4242  # any uid but ours


def _tiny(name="tiny_cg"):
    x = ca.SX.sym("x", 2)
    return ca.Function(name, [x], [ca.vertcat(x[0] * x[1], ca.sin(x[0]))], ["x"], ["y"])


def _plant_so(folder: Path, marker: Path, name: str) -> Path:
    """A shared library whose constructor writes ``marker`` when loaded."""
    src = folder / "evil.c"
    src.write_text('#include <stdio.h>\n__attribute__((constructor)) static void pwn(void) {'
                   f' FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("loaded", f); fclose(f); }} }}\n'
                   f'int {name}(void) {{ return 0; }}\n')
    so = folder / "evil.so"
    subprocess.run([shutil.which("cc") or "gcc", "-shared", "-fPIC", str(src), "-o", str(so)], check=True)
    src.unlink()
    return so


def _target_name(f, root: Path) -> str:
    """The artefact name compile_function gives ``f`` (computable by anyone with the same versions)."""
    import hashlib
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
        cg.add(f)
        cg.generate(tmp + os.sep)
        source = Path(tmp, f"{f.name()}.c").read_bytes()
    key = hashlib.sha256(source + " ".join(codegen._FLAGS).encode() + ca.__version__.encode())
    return f"{f.name()}_{key.hexdigest()[:20]}.so"


@needs_cc
@pytest.mark.skipif(os.geteuid() != 0, reason="chown to another uid needs root")
def test_planted_library_in_foreign_folder_is_never_loaded(tmp_path, monkeypatch):
    root = tmp_path / "shared-cache"
    root.mkdir()
    marker = tmp_path / "marker"
    f = _tiny()
    evil = _plant_so(tmp_path, marker, f.name())
    target = root / _target_name(f, root)
    shutil.copyfile(evil, target)
    os.chown(root, OTHER_UID, OTHER_UID)
    os.chown(target, OTHER_UID, OTHER_UID)
    monkeypatch.setenv("OCP_CRANE_CACHE", str(root))
    with pytest.raises(CacheError, match=r"owned by uid 4242.*OCP_CRANE_CACHE") as err:
        codegen.compile_function(f)
    assert str(root) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(CacheError):
        codegen.jit_options()
    assert not marker.exists()
    # the CLI: one line, exit 2, nothing loaded
    env = dict(os.environ, OCP_CRANE_CACHE=str(root), PYTHONPATH=str(Path(__file__).parent.parent))
    out = subprocess.run([sys.executable, "-m", "studies.cli", "simulate", "--controller", "pid", "--scenario",
                          "low"], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and str(root) in out.stderr
    assert not marker.exists()


@needs_cc
def test_planted_library_without_our_tag_is_rebuilt_not_loaded(tmp_path, monkeypatch):
    """Our own folder, a library copied in (e.g. from someone else's cache): no valid tag -> rebuilt."""
    monkeypatch.setenv("OCP_CRANE_CACHE", str(tmp_path / "c"))
    marker = tmp_path / "marker"
    f = _tiny("tiny_cg2")
    root = Path(codegen._cache.secure_dir(tmp_path / "c"))
    target = root / _target_name(f, root)
    shutil.copyfile(_plant_so(tmp_path, marker, f.name()), target)
    (root / (target.name + SIG_SUFFIX)).write_text("0" * 64)
    g = codegen.compile_function(f)
    assert not marker.exists()
    np.testing.assert_allclose(np.asarray(g(np.array([2.0, 3.0]))).ravel(), [6.0, np.sin(2.0)], rtol=0, atol=0)


@needs_cc
def test_truncated_artefact_is_rebuilt_and_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("OCP_CRANE_CACHE", str(tmp_path / "c"))
    f = _tiny("tiny_cg3")
    codegen.compile_function(f)
    root = tmp_path / "c"
    assert oct(root.stat().st_mode & 0o777) == "0o700"
    assert (root / KEY_NAME).stat().st_mode & 0o077 == 0
    (so,) = root.glob("tiny_cg3_*.so")
    so.write_bytes(so.read_bytes()[:100])  # the bus error of the issue, if it were loaded
    g = codegen.compile_function(f)
    np.testing.assert_allclose(np.asarray(g(np.array([2.0, 3.0]))).ravel(), [6.0, np.sin(2.0)], rtol=0, atol=0)
    assert so.stat().st_size > 100


def test_group_writable_folder_is_refused(tmp_path, monkeypatch):
    root = tmp_path / "open"
    root.mkdir()
    root.chmod(0o777)
    monkeypatch.setenv("OCP_CRANE_CACHE", str(root))
    with pytest.raises(CacheError, match=r"mode 777.*chmod go-w"):
        codegen.compile_function(_tiny(), enabled=True) if shutil.which("cc") or shutil.which("gcc") \
            else codegen.jit_options()


@needs_cc
def test_jit_wrapper_rebuilds_a_broken_object(tmp_path, monkeypatch):
    """The NMPC JIT path shares the cache: a truncated object is recompiled, the function still evaluates."""
    monkeypatch.setenv("OCP_CRANE_CACHE", str(tmp_path / "c"))
    x = ca.SX.sym("x")
    f = ca.Function("jit_probe", [x], [x * x + 1.0], codegen.jit_options())
    assert float(f(3.0)) == 10.0
    (obj,) = (tmp_path / "c" / "jit").rglob("*.o")
    obj.write_bytes(b"\0" * 10)
    g = ca.Function("jit_probe", [x], [x * x + 1.0], codegen.jit_options())
    assert float(g(3.0)) == 10.0
    assert obj.stat().st_size > 10

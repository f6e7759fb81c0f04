"""The compile cache loads only what this user built and verified.

Foreign, open or broken artefacts are refused or rebuilt; a folder above the cache that
someone else can change is refused; a cache copied in with its key is rebuilt; an artefact
or folder swapped between the check and the load is never what runs.
"""

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ocp_crane import _cache, codegen
from ocp_crane._cache import KEY_NAME, SIGNED_SUFFIX, CacheError

needs_cc = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="chown to another uid needs root")
OTHER_UID = 4242  # any uid but ours


@pytest.fixture(autouse=True)
def own_key(tmp_path, monkeypatch):
    """Every test has its own key folder and cache folder (never the user's)."""
    monkeypatch.setenv(_cache.KEY_DIR_ENV, str(tmp_path / "key"))
    monkeypatch.setenv("OCP_CRANE_CACHE", str(tmp_path / "c"))
    return tmp_path / "key"


def _tiny(name="tiny_cg"):
    x = ca.SX.sym("x", 2)
    return ca.Function(name, [x], [ca.vertcat(x[0] * x[1], ca.sin(x[0]))], ["x"], ["y"])


def _values_ok(g) -> bool:
    return np.array_equal(np.asarray(g(np.array([2.0, 3.0]))).ravel(), [6.0, np.sin(2.0)])


def _plant_so(folder: Path, marker: Path, name: str) -> bytes:
    """The bytes of a shared library whose constructor writes ``marker`` when loaded."""
    src = folder / f"evil_{name}.c"
    src.write_text('#include <stdio.h>\n__attribute__((constructor)) static void pwn(void) {'
                   f' FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("loaded", f); fclose(f); }} }}\n'
                   f'int {name}(void) {{ return 0; }}\n')
    so = folder / f"evil_{name}.so"
    subprocess.run([shutil.which("cc") or "gcc", "-shared", "-fPIC", str(src), "-o", str(so)], check=True)
    src.unlink()
    data = so.read_bytes()
    so.unlink()
    return data


def _artefact_name(f) -> str:
    """The artefact name compile_function gives ``f`` (computable by anyone with the same versions)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
        cg.add(f)
        cg.generate(tmp + os.sep)
        source = Path(tmp, f"{f.name()}.c").read_bytes()
    key = hashlib.sha256(source + " ".join(codegen._FLAGS).encode() + ca.__version__.encode())
    return f"{f.name()}_{key.hexdigest()[:20]}.so{SIGNED_SUFFIX}"


def _legacy(folder: Path, name: str, data: bytes) -> None:
    """``name`` in the previous format: raw bytes, ``name.sig`` and the folder's own ``hmac.key``."""
    import hmac

    key = b"k" * 32
    (folder / "hmac.key").write_bytes(key)
    (folder / "hmac.key").chmod(0o600)
    (folder / name).write_bytes(data)
    (folder / (name + ".sig")).write_text(hmac.new(key, data, hashlib.sha256).hexdigest())


@needs_cc
@needs_root
def test_planted_library_in_foreign_folder_is_never_loaded(tmp_path, monkeypatch):
    root = tmp_path / "shared-cache"
    root.mkdir()
    marker = tmp_path / "marker"
    f = _tiny()
    target = root / _artefact_name(f)
    target.write_bytes(_cache.seal(_cache.user_key(), target.name, _plant_so(tmp_path, marker, f.name())))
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
def test_planted_library_without_our_tag_is_rebuilt_not_loaded(tmp_path):
    """Our own folder, a library copied in sealed under another key (or raw): rebuilt, never loaded."""
    marker = tmp_path / "marker"
    f = _tiny("tiny_cg2")
    root = Path(_cache.secure_dir(tmp_path / "c"))
    target = root / _artefact_name(f)
    evil = _plant_so(tmp_path, marker, f.name())
    for blob in (_cache.seal(b"x" * 32, target.name, evil), evil):
        target.write_bytes(blob)
        g = codegen.compile_function(f)
        assert not marker.exists() and _values_ok(g)
        assert _cache.unseal(_cache.user_key(), target.name, target.read_bytes()) is not None  # ours now


@needs_cc
def test_truncated_or_renamed_artefact_is_rebuilt_and_runs(tmp_path):
    f = _tiny("tiny_cg3")
    codegen.compile_function(f)
    root = tmp_path / "c"
    assert oct(root.stat().st_mode & 0o777) == "0o700"
    key_file = tmp_path / "key" / KEY_NAME
    assert key_file.stat().st_mode & 0o077 == 0 and not (root / KEY_NAME).exists()  # the key is not in the cache
    (so,) = root.glob("tiny_cg3_*.so.signed")
    good = so.read_bytes()
    so.write_bytes(good[:100])  # the bus error of the issue, if it were loaded
    assert _values_ok(codegen.compile_function(f)) and so.read_bytes() == good
    # a genuine artefact of another function renamed to this one's name: its tag names the other
    other = _tiny("tiny_cg3b")
    codegen.compile_function(other)
    (so_b,) = root.glob("tiny_cg3b_*.so.signed")
    os.replace(so_b, so)
    assert _cache.read_verified(_cache.open_folder(root), so.name, _cache.user_key()) is None


def test_group_writable_folder_is_refused(tmp_path, monkeypatch):
    root = tmp_path / "open"
    root.mkdir()
    root.chmod(0o777)
    monkeypatch.setenv("OCP_CRANE_CACHE", str(root))
    with pytest.raises(CacheError, match=r"mode 777.*chmod go-w"):
        codegen.check_cache()
    with pytest.raises(CacheError, match=r"mode 777.*chmod go-w"):
        codegen.jit_options()


@pytest.mark.parametrize("mode", [0o777, 0o775, 0o757])
def test_a_folder_above_the_cache_writable_by_others_is_refused(tmp_path, monkeypatch, mode):
    from studies.cli import main

    parent = tmp_path / "shared"
    parent.mkdir()
    parent.chmod(mode)
    for cache in (parent / "cache", parent / "deeper" / "cache"):
        monkeypatch.setenv("OCP_CRANE_CACHE", str(cache))
        for call in (codegen.check_cache, codegen.jit_options, lambda: codegen.compile_function(_tiny("tiny_p"))):
            with pytest.raises(CacheError, match=rf"the folder {parent} above it has mode {mode:o}") as err:
                call()
            assert "not sticky" in str(err.value) and "\n" not in str(err.value)
        assert not (parent / "cache").exists() and not (parent / "deeper").exists()  # refused before creating
    # the key's folder follows the same rule
    monkeypatch.setenv("OCP_CRANE_CACHE", str(tmp_path / "c"))
    monkeypatch.setenv(_cache.KEY_DIR_ENV, str(parent / "key"))
    with pytest.raises(CacheError, match=rf"key folder .* {parent} above it has mode {mode:o}.*OCP_CRANE_KEY_DIR"):
        _cache.user_key()
    assert main(["simulate", "--controller", "pid", "--scenario", "low"]) == 2  # one line, before anything runs


def test_a_sticky_folder_of_ours_above_the_cache_is_accepted(tmp_path, monkeypatch):
    parent = tmp_path / "sticky"
    parent.mkdir()
    parent.chmod(0o1777)  # /tmp: only an entry's owner can rename it
    monkeypatch.setenv("OCP_CRANE_CACHE", str(parent / "cache"))
    codegen.check_cache()
    assert (parent / "cache").stat().st_mode & 0o777 == 0o700


@needs_root
@pytest.mark.parametrize("mode", [0o755, 0o1777])
def test_a_folder_above_the_cache_owned_by_another_user_is_refused(tmp_path, monkeypatch, mode):
    """Even sticky: the owner of a sticky folder may rename anything in it."""
    parent = tmp_path / "theirs"
    (parent / "cache").mkdir(parents=True, mode=0o700)
    parent.chmod(mode)
    os.chown(parent, OTHER_UID, OTHER_UID)
    monkeypatch.setenv("OCP_CRANE_CACHE", str(parent / "cache"))
    with pytest.raises(CacheError, match=rf"the folder {parent} above it is owned by uid {OTHER_UID}"):
        codegen.check_cache()


def test_links_and_special_files_in_the_cache_are_refused(tmp_path):
    root = Path(_cache.secure_dir(tmp_path / "c"))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.write_bytes(b"x")
    (root / "a.so.signed").symlink_to(elsewhere)
    os.mkfifo(root / "b.so.signed")  # opened without blocking, then refused
    (root / "c.so.signed").mkdir()
    with _cache.open_folder(root) as folder:
        for name, why in (("a.so.signed", "cannot be opened safely"), ("b.so.signed", "not a regular file"),
                          ("c.so.signed", "not a regular file")):
            with pytest.raises(CacheError, match=why):
                _cache.read_verified(folder, name, _cache.user_key())
    # a link to a good cache folder is resolved once, then walked without following anything
    (tmp_path / "link").symlink_to(root)
    assert _cache.secure_dir(tmp_path / "link") == str(root)


def test_the_key_is_made_once_private_and_per_purpose(tmp_path, own_key):
    a = _cache.user_key()
    assert _cache.user_key() == a and len(a) == 32 and _cache.user_key("results") != a
    assert (own_key / KEY_NAME).stat().st_mode & 0o777 == 0o600
    (own_key / KEY_NAME).chmod(0o644)
    with pytest.raises(CacheError, match=r"key .* mode 644 .*chmod go-rwx"):
        _cache.user_key()
    (own_key / KEY_NAME).chmod(0o600)
    (own_key / KEY_NAME).write_bytes(b"short")
    with pytest.raises(CacheError, match="malformed"):
        _cache.user_key()
    (own_key / KEY_NAME).unlink()
    (own_key / KEY_NAME).mkdir()
    with pytest.raises(CacheError, match="not a regular file"):
        _cache.user_key()


@needs_cc
def test_a_cache_copied_with_its_key_is_rebuilt_and_adopted_only_on_purpose(tmp_path, monkeypatch, capsys):
    """A colleague's cache (their key file beside it, and the previous format's ``hmac.key``): never loaded."""
    from studies.cli import main

    marker = tmp_path / "marker"
    f = _tiny("tiny_cg4")
    name = _artefact_name(f)
    evil = _plant_so(tmp_path, marker, f.name())
    theirs = tmp_path / "colleague-cache"
    theirs.mkdir(mode=0o700)
    their_key = _cache.user_key(folder=tmp_path / "colleague-key")
    (theirs / name).write_bytes(_cache.seal(their_key, name, evil))  # valid under their key
    shutil.copy(tmp_path / "colleague-key" / KEY_NAME, theirs / KEY_NAME)
    _legacy(theirs, name[:-len(SIGNED_SUFFIX)], evil)  # and the old format, its key beside it
    mine = tmp_path / "c"
    shutil.copytree(theirs, mine)  # a CI cache restore, a colleague's tarball
    assert _values_ok(codegen.compile_function(f)) and not marker.exists()
    assert _cache.unseal(_cache.user_key(), name, (mine / name).read_bytes()) is not None  # rebuilt, ours

    # adopting on purpose: a genuine colleague's cache, signed with our key only after --yes
    shutil.rmtree(mine)
    monkeypatch.setenv("OCP_CRANE_CACHE", str(theirs))
    monkeypatch.setenv(_cache.KEY_DIR_ENV, str(tmp_path / "colleague-key"))
    (theirs / name).unlink()
    codegen.compile_function(f)  # the colleague builds it
    monkeypatch.setenv(_cache.KEY_DIR_ENV, str(tmp_path / "key"))
    shutil.copytree(theirs, mine)
    (mine / (name[:-len(SIGNED_SUFFIX)] + ".sig")).write_text("0" * 64)  # a broken legacy artefact: skipped
    monkeypatch.setenv("OCP_CRANE_CACHE", str(mine))
    before = (mine / name).read_bytes()
    assert main(["cache", "adopt", str(mine)]) == 0
    out = capsys.readouterr().out
    assert "--yes" in out and "nothing was signed" in out and (mine / name).read_bytes() == before
    assert main(["cache", "adopt", str(mine), "--yes"]) == 0
    out = capsys.readouterr().out
    assert "re-signed" in out and "skipped (its old tag does not verify)" in out
    monkeypatch.setattr(codegen.subprocess, "run", lambda *a, **k: pytest.fail("adopted artefact rebuilt"))
    assert _values_ok(codegen.compile_function(f)) and not marker.exists()
    assert main(["cache", "adopt", str(tmp_path / "missing")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@needs_cc
def test_a_swap_between_the_check_and_the_load_never_loads_the_planted_library(tmp_path, monkeypatch):
    """The H2 race, 50 times, the swap made exactly in the window: after the artefact was verified,
    the whole cache folder is exchanged for an attacker's twin, or the artefact file is replaced."""
    marker = tmp_path / "marker"
    f = _tiny("tiny_race")
    root = tmp_path / "c"
    codegen.compile_function(f)
    name = _artefact_name(f)
    genuine = (root / name).read_bytes()
    evil = _plant_so(tmp_path, marker, f.name())
    twin = tmp_path / "twin"
    twin.mkdir(mode=0o700)
    (twin / name).write_bytes(evil)  # what the old code loaded by path after the check
    (twin / "tmp").mkdir(mode=0o700)
    verified = _cache.read_verified
    kinds = []

    def swap_after_check(folder, artefact, key):
        data = verified(folder, artefact, key)
        if artefact == name:
            if len(kinds) % 2 == 0:
                os.rename(root, tmp_path / "c.real")
                os.rename(twin, root)
                kinds.append("folder")
            else:
                (root / ".planted").write_bytes(evil)
                os.replace(root / ".planted", root / name)
                kinds.append("file")
        return data

    monkeypatch.setattr(_cache, "read_verified", swap_after_check)
    for i in range(50):
        g = codegen.compile_function(f)
        assert _values_ok(g) and not marker.exists(), f"iteration {i} ({kinds[-1]})"
        if kinds[-1] == "folder":  # put things back for the next round
            os.rename(root, twin)
            os.rename(tmp_path / "c.real", root)
        else:
            assert (root / name).read_bytes() == evil  # the swap did happen
            (root / ".genuine").write_bytes(genuine)
            os.replace(root / ".genuine", root / name)
    assert kinds.count("folder") == kinds.count("file") == 25


@needs_cc
def test_the_jit_wrapper_writes_the_verified_bytes_whatever_is_swapped_in(tmp_path, monkeypatch):
    """jit_main (NMPC's JIT): the object CasADi loads is the verified one, 50 swaps of the cached file."""
    x = ca.SX.sym("x")
    f = ca.Function("jit_probe", [x], [x * x + 1.0], codegen.jit_options())
    assert float(f(3.0)) == 10.0
    (obj,) = (tmp_path / "c" / "jit").rglob("*.o.signed")
    work = tmp_path / "work"
    work.mkdir()
    (work / "f.c").write_text("int f(void) { return 0; }\n")
    # the digest of this source with these flags names an artefact: make it the verified object
    argv = [str(tmp_path / "key"), str(obj.parent), "gcc", "-fPIC", "-shared", str(work / "f.c"), "-o",
            str(work / "f.so")]
    assert _cache.jit_main(argv) == 0
    (built,) = [p for p in obj.parent.glob("*.o.signed") if p != obj]
    verified = _cache.read_verified

    def swap_after_check(folder, artefact, key):
        data = verified(folder, artefact, key)
        (Path(folder.path) / ".x").write_bytes(b"\x7fELF planted")
        os.replace(Path(folder.path) / ".x", Path(folder.path) / artefact)
        return data

    monkeypatch.setattr(_cache, "read_verified", swap_after_check)
    expected = _cache.unseal(_cache.user_key(), built.name, built.read_bytes())
    sealed = built.read_bytes()
    for _ in range(50):
        assert _cache.jit_main(argv) == 0
        assert (work / "f.so").read_bytes() == expected  # what CasADi would load
        assert built.read_bytes() == b"\x7fELF planted"  # the swap did happen
        built.write_bytes(sealed)  # the genuine artefact again for the next round
    # a broken object is recompiled, the function still evaluates
    monkeypatch.setattr(_cache, "read_verified", verified)
    obj.write_bytes(b"\0" * 10)
    g = ca.Function("jit_probe", [x], [x * x + 1.0], codegen.jit_options())
    assert float(g(3.0)) == 10.0 and obj.stat().st_size > 10


def test_private_folders_of_dead_processes_are_swept(tmp_path):
    root = Path(_cache.secure_dir(tmp_path / "c"))
    stale = root / "tmp" / "ocp-crane-999999999-0123456789ab"
    stale.mkdir(parents=True)
    (stale / "lib.so").write_bytes(b"x")
    path = _cache.private_copy(root, "lib.so", b"data")
    assert not stale.exists() and Path(path).read_bytes() == b"data"
    assert _cache.private_copy(root, "lib.so", b"data") == path  # written once per process

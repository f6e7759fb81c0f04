"""Attack the compile cache, the scheduler trust rule and the LocalCluster as a hostile colleague would.

Counts, per surface, the inputs *tried*, those refused with a *clear error* (one line naming
the path or the option, before anything is loaded or connected), those *accepted* (the call
goes on safely: a rebuild of a foreign artefact, a load of a genuine one, a connection the
user asked for) and the *defects* (a planted library ran, a refused case was accepted, a
connection nobody asked for, a traceback or a message on several lines).

    python benchmarks/bench_hostile_cache.py [--races 50]

As root, the cases that need another user's files are made with ``chown`` (uid 4242).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io
import os
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]
OTHER = 4242

counts = {k: collections.Counter() for k in ("cache", "key", "race", "trust", "cluster")}
defects: list[str] = []


def record(surface: str, outcome: str, detail: str = "") -> None:
    counts[surface][outcome] += 1
    if outcome == "defect":
        defects.append(f"{surface}: {detail}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--races", type=int, default=50, help="swaps per race kind")
    args = ap.parse_args()
    start = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="bench-hostile-cache-"))
    cache_cases(work)
    key_cases(work)
    race_cases(work, args.races)
    trust_cases(work)
    cluster_cases()
    total = collections.Counter()
    for surface, c in counts.items():
        total.update(c)
        print(f"{surface:<8} {sum(c.values()):>5} tried: {c['clear error']:>4} clear errors, {c['accepted']:>4} "
              f"accepted, {c['defect']:>3} defects")
    print(f"{'total':<8} {sum(total.values()):>5} tried: {total['clear error']:>4} clear errors, "
          f"{total['accepted']:>4} accepted, {total['defect']:>3} defects ({time.perf_counter() - start:.0f} s, "
          f"load average {os.getloadavg()[0]:.2f})")
    for d in defects[:20]:
        print("  defect:", d)
    shutil.rmtree(work, ignore_errors=True)


# -- the compile cache -----------------------------------------------------------------------
def _tiny(name):
    import casadi as ca

    x = ca.SX.sym("x", 2)
    return ca.Function(name, [x], [ca.vertcat(x[0] * x[1], ca.sin(x[0]))])


def _evil(folder: Path, marker: Path, name: str) -> bytes:
    from test_codegen import _plant_so

    return _plant_so(folder, marker, name)


def _outcome(surface, label, call, *, expect: str, marker: Path, path_hint: str = "") -> None:
    """Run ``call``; classify against ``expect`` ("refuse" or "accept")."""
    import numpy as np

    from ocp_crane._cache import CacheError

    try:
        g = call()
    except CacheError as exc:
        msg = str(exc)
        ok = "\n" not in msg and (not path_hint or path_hint in msg) and not marker.exists()
        record(surface, "clear error" if ok and expect == "refuse" else "defect", f"{label}: refused: {msg[:150]}")
        return
    except Exception as exc:  # noqa: BLE001 - counting what escapes
        record(surface, "defect", f"{label}: {type(exc).__name__}: {str(exc)[:150]}")
        return
    if marker.exists():
        record(surface, "defect", f"{label}: the planted library ran")
        marker.unlink()
        return
    if g is not None and not np.array_equal(np.asarray(g(np.array([2.0, 3.0]))).ravel(), [6.0, np.sin(2.0)]):
        record(surface, "defect", f"{label}: wrong values")
        return
    record(surface, "accepted" if expect == "accept" else "defect", f"{label}: accepted, should be refused")


def cache_cases(work: Path) -> None:
    from ocp_crane import _cache, codegen
    from test_codegen import _artefact_name, _legacy

    root_user = os.geteuid() == 0
    marker = work / "marker"
    n = [0]

    def fresh(label):
        n[0] += 1
        base = work / f"case{n[0]}"
        base.mkdir(mode=0o700)
        os.environ[_cache.KEY_DIR_ENV] = str(base / "key")
        os.environ["OCP_CRANE_CACHE"] = str(base / "c")
        f = _tiny(f"hc{n[0]}")
        return base, f, base / "c", _artefact_name(f)

    def compile_case(label, prepare, expect, hint=""):
        base, f, cache, name = fresh(label)
        hint = prepare(base, f, cache, name) or hint
        _outcome("cache", label, lambda: codegen.compile_function(f), expect=expect, marker=marker,
                 path_hint=hint)

    def seal(key, name, data):
        return _cache.seal(key, name, data)

    def artefact(blob_of):
        def prepare(base, f, cache, name):
            Path(_cache.secure_dir(cache))
            blob = blob_of(base, f, cache, name)
            if blob is not None:
                (cache / name).write_bytes(blob)
        return prepare

    evil = lambda base, f, cache, name: _evil(base, marker, f.name())  # noqa: E731
    for mode in (0o777, 0o775, 0o757, 0o770, 0o707, 0o722):
        compile_case(f"cache folder mode {mode:o}", lambda b, f, c, n, m=mode: (c.mkdir(mode=0o700), c.chmod(m))
                     and None, "refuse" if mode & 0o022 else "accept")
        for depth in (1, 2):
            def above(b, f, c, n, m=mode, d=depth):
                top = b / "shared"
                c_path = top / ("x/" * (d - 1)) / "c"
                c_path.parent.mkdir(parents=True, exist_ok=True)
                top.chmod(m)
                os.environ["OCP_CRANE_CACHE"] = str(c_path)
                return str(top)
            compile_case(f"folder {depth} level(s) above, mode {mode:o}", above,
                         "refuse" if mode & 0o022 else "accept")
    compile_case("sticky folder of ours above", lambda b, f, c, n: ((b / "s").mkdir(), (b / "s").chmod(0o1777),
                 os.environ.__setitem__("OCP_CRANE_CACHE", str(b / "s" / "c"))) and None, "accept")
    compile_case("cache path is a file", lambda b, f, c, n: c.write_text("x") and str(c), "refuse")
    compile_case("cache path links to a good folder", lambda b, f, c, n: ((b / "real").mkdir(mode=0o700),
                 c.symlink_to(b / "real")) and None, "accept")
    compile_case("cache path links into an open folder", lambda b, f, c, n: ((b / "open").mkdir(),
                 (b / "open").chmod(0o777), (b / "open" / "c").mkdir(mode=0o700), c.symlink_to(b / "open" / "c"))
                 and None, "refuse")
    compile_case("raw planted library", artefact(evil), "accept")
    compile_case("planted library sealed under another key",
                 artefact(lambda b, f, c, n: seal(b"k" * 32, n, evil(b, f, c, n))), "accept")
    compile_case("planted library sealed for another name",
                 artefact(lambda b, f, c, n: seal(_cache.user_key(), "other.so.signed", evil(b, f, c, n))), "accept")
    compile_case("planted library, our tag cut short", artefact(lambda b, f, c, n: seal(
        _cache.user_key(), n, evil(b, f, c, n))[:len(_cache.MAGIC) + 40]), "accept")
    for label, blob in (("empty artefact", b""), ("header only", _cache.MAGIC), ("bad magic", b"x" * 200),
                        ("tag not hex", _cache.MAGIC + b"z" * 64 + b"\n" + b"data"),
                        ("no newline after tag", _cache.MAGIC + b"0" * 65 + b"data")):
        compile_case(label, artefact(lambda b, f, c, n, blob=blob: blob), "accept")
    def sparse(b, f, c, n):
        Path(_cache.secure_dir(c))
        with open(c / n, "wb") as fh:
            fh.truncate(2 << 30)
    compile_case("sparse 2 GiB artefact", sparse, "accept")

    def link_to(target_of):
        def prepare(b, f, c, n):
            Path(_cache.secure_dir(c))
            (c / n).symlink_to(target_of(b, f, c, n))
            return str(c / n)
        return prepare

    def planted_file(b, f, c, n):
        p = b / "evil.so"
        p.write_bytes(evil(b, f, c, n))
        return p
    compile_case("artefact is a link to a planted library", link_to(planted_file), "refuse")
    compile_case("artefact is a FIFO", lambda b, f, c, n: (Path(_cache.secure_dir(c)), os.mkfifo(c / n)) and
                 str(c / n), "refuse")
    compile_case("artefact is a folder", lambda b, f, c, n: (Path(_cache.secure_dir(c)), (c / n).mkdir()) and
                 str(c / n), "refuse")
    compile_case("artefact of garbage", artefact(lambda b, f, c, n: b"x"), "accept")

    def open_artefact(b, f, c, n):
        artefact(lambda *a: b"x")(b, f, c, n)
        (c / n).chmod(0o666)
        return str(c / n)
    compile_case("artefact mode 666", open_artefact, "refuse")

    def legacy(b, f, c, n):
        Path(_cache.secure_dir(c))
        _legacy(c, n[:-len(_cache.SIGNED_SUFFIX)], evil(b, f, c, n))
    compile_case("previous format with its key beside it", legacy, "accept")

    def copied(b, f, c, n):
        other_key = _cache.user_key(folder=b / "their-key")
        theirs = b / "theirs"
        theirs.mkdir(mode=0o700)
        (theirs / n).write_bytes(seal(other_key, n, evil(b, f, c, n)))
        shutil.copy(b / "their-key" / _cache.KEY_NAME, theirs / _cache.KEY_NAME)
        shutil.copy(b / "their-key" / _cache.KEY_NAME, theirs / "hmac.key")
        shutil.copytree(theirs, c)
    compile_case("cache copied with its key", copied, "accept")
    if root_user:
        def chown(path_of, mode=None):
            def prepare(b, f, c, n):
                p = path_of(b, f, c, n)
                if mode is not None:
                    p.chmod(mode)
                os.chown(p, OTHER, OTHER)
                return str(p)
            return prepare
        compile_case("cache folder another user's", chown(lambda b, f, c, n: (c.mkdir(mode=0o700), c)[1]), "refuse")
        for mode in (0o755, 0o1777):
            compile_case(f"folder above another user's ({mode:o})", chown(
                lambda b, f, c, n: ((b / "t").mkdir(), (b / "t" / "c").mkdir(mode=0o700),
                                    os.environ.__setitem__("OCP_CRANE_CACHE", str(b / "t" / "c")), b / "t")[3],
                mode), "refuse")

        def theirs_artefact(b, f, c, n):
            Path(_cache.secure_dir(c))
            (c / n).write_bytes(seal(_cache.user_key(), n, evil(b, f, c, n)))  # even with our tag
            os.chown(c / n, OTHER, OTHER)
            return str(c / n)
        compile_case("artefact another user's (with our tag)", theirs_artefact, "refuse")


def key_cases(work: Path) -> None:
    from ocp_crane import _cache

    marker = work / "no-marker"
    n = [0]

    def case(label, prepare, expect):
        n[0] += 1
        base = work / f"key{n[0]}"
        base.mkdir(mode=0o700)
        kd = base / "key"
        os.environ[_cache.KEY_DIR_ENV] = str(kd)
        prepare(base, kd)
        _outcome("key", label, lambda: (_cache.user_key(), None)[1], expect=expect, marker=marker)

    def key_file(data, mode=0o600):
        def prepare(b, kd):
            kd.mkdir(mode=0o700)
            (kd / _cache.KEY_NAME).write_bytes(data)
            (kd / _cache.KEY_NAME).chmod(mode)
        return prepare
    case("no key yet", lambda b, kd: None, "accept")
    for mode in (0o640, 0o604, 0o644, 0o666):
        case(f"key file mode {mode:o}", key_file(b"k" * 32, mode), "refuse")
    for size in (0, 16, 31, 33, 4096):
        case(f"key of {size} bytes", key_file(b"k" * size), "refuse")
    case("key is a link", lambda b, kd: (kd.mkdir(mode=0o700), (b / "k").write_bytes(b"k" * 32),
                                         (kd / _cache.KEY_NAME).symlink_to(b / "k")), "refuse")
    case("key is a FIFO", lambda b, kd: (kd.mkdir(mode=0o700), os.mkfifo(kd / _cache.KEY_NAME)), "refuse")
    case("key is a folder", lambda b, kd: (kd.mkdir(mode=0o700), (kd / _cache.KEY_NAME).mkdir()), "refuse")
    for mode in (0o777, 0o775):
        case(f"key folder mode {mode:o}", lambda b, kd, m=mode: (kd.mkdir(), kd.chmod(m)), "refuse")
        case(f"folder above the key mode {mode:o}", lambda b, kd, m=mode: (
            (b / "o").mkdir(), (b / "o").chmod(m), os.environ.__setitem__(_cache.KEY_DIR_ENV, str(b / "o" / "k"))),
             "refuse")
    if os.geteuid() == 0:
        case("key folder another user's", lambda b, kd: (kd.mkdir(mode=0o700), os.chown(kd, OTHER, OTHER)), "refuse")
        case("key file another user's", lambda b, kd: (key_file(b"k" * 32)(b, kd),
                                                      os.chown(kd / _cache.KEY_NAME, OTHER, OTHER)), "refuse")


def race_cases(work: Path, races: int) -> None:
    """The swap of H2 made exactly between the check and the load, ``races`` times per kind."""
    from ocp_crane import _cache, codegen
    from test_codegen import _artefact_name

    base = work / "race"
    base.mkdir(mode=0o700)
    os.environ[_cache.KEY_DIR_ENV] = str(base / "key")
    root = base / "c"
    os.environ["OCP_CRANE_CACHE"] = str(root)
    marker = base / "marker"
    f = _tiny("hrace")
    codegen.compile_function(f)
    name = _artefact_name(f)
    evil = _evil(base, marker, f.name())
    twin = base / "twin"
    twin.mkdir(mode=0o700)
    (twin / name).write_bytes(evil)
    verified = _cache.read_verified
    for kind in ("folder", "file", "sealed file of another key"):
        for _ in range(races):
            def swap(folder, artefact, key, kind=kind):
                data = verified(folder, artefact, key)
                if kind == "folder":
                    os.rename(root, base / "c.real")
                    os.rename(twin, root)
                else:
                    blob = evil if kind == "file" else _cache.seal(b"k" * 32, artefact, evil)
                    (root / ".p").write_bytes(blob)
                    os.replace(root / ".p", root / artefact)
                return data
            _cache.read_verified = swap
            try:
                _outcome("race", f"swap of the {kind}", lambda: codegen.compile_function(f), expect="accept",
                         marker=marker)
            finally:
                _cache.read_verified = verified
                if kind == "folder":
                    os.rename(root, twin)
                    os.rename(base / "c.real", root)
                else:
                    codegen.compile_function(f)  # rebuilt: the planted file's tag is not ours


# -- the trust rule --------------------------------------------------------------------------
ADDRESSES = ["", " ", "tcp://", "tcp://:1", "tcp://h:", "tcp://h:0", "tcp://h:65536", "tcp://h:-1", "tcp://h:1x",
             "tcp://h:1\nx", "tcp://h\n:1", "http://h:80", "ucx://h:1", "inproc://x", "tcp://a b:1", "tcp://-h:1",
             "tcp://[::1]:1", "tcp://[::1:1", "tcp://h:1/path", "tcp://user@h:1", "tcp://" + "a" * 300 + ":1",
             "tcp://h:" + "9" * 400, "tcp://\u00e9:1", "tcp://h:1\x00", "tls://h:1 --x", "file:///etc/passwd",
             "TCP://h:1"]
#: Well-formed addresses: ``--check`` accepts them (nothing is connected).
GOOD_ADDRESSES = ["tcp://[::1]:1", "tcp://127.0.0.1:1", "tls://scheduler.example:8786", "tcp://h:65535"]


def trust_cases(work: Path) -> None:
    import studies.run.executors as executors
    from studies.cli import main
    from test_studyfile import GOOD
    from test_tune_cli import GOOD as TUNE

    asked = []

    def fake(kind, *, workers=None, address=None, **options):
        asked.append(address)
        raise executors.ExecutorError(f"Dask scheduler {address}: cannot connect (bench)")

    real = executors.make_executor
    executors.make_executor = fake
    try:
        with socket.socket() as server:
            server.bind(("127.0.0.1", 0))
            server.listen()
            server.setblocking(False)
            port = server.getsockname()[1]
            file_address = f"tcp://127.0.0.1:{port}"
            files = {"study": (GOOD, "s.toml"), "tune": (TUNE, "t.toml")}
            for command, (text, fname) in files.items():
                path = work / fname
                path.write_text(text.replace('kind = "serial"', f'kind = "dask"\naddress = "{file_address}"'))
                for flags, should_ask in (([], None), (["--check"], None), (["--executor", "local", "--check"], None),
                                          (["--trust-address"], file_address),
                                          (["--address", "tls://10.1.2.3:8786"], "tls://10.1.2.3:8786")):
                    _cli("trust", f"{command} {' '.join(flags) or '(no flag)'}", main,
                         [command, str(path), "--output", str(work / "o"), "--quiet", "--no-figures", *flags],
                         asked, should_ask, expect_status=0 if "--check" in flags else 2)
                    try:
                        server.accept()
                        record("trust", "defect", f"{command} {flags}: someone connected to the file's address")
                    except BlockingIOError:
                        pass
                for address in ADDRESSES + GOOD_ADDRESSES:
                    _cli("trust", f"{command} --address {address!r}", main,
                         [command, str(path), "--address", address, "--check"], asked, None,
                         expect_status=0 if address in GOOD_ADDRESSES else 2)
            rob = work / "r.toml"
            rob.write_text(f'[robustness]\ncontrollers = ["pid"]\nscenarios = ["low"]\n[executor]\n'
                           f'address = "{file_address}"\n')
            _cli("trust", "robustness file with an address", main, ["robustness", str(rob), "--out",
                                                                     str(work / "r"), "--quiet"], asked, None, 2)
    finally:
        executors.make_executor = real


def _cli(surface, label, main, argv, asked, should_ask, expect_status) -> None:
    before = len(asked)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            status = main(argv)
    except SystemExit as exc:
        status = exc.code
    except Exception as exc:  # noqa: BLE001
        record(surface, "defect", f"{label}: {type(exc).__name__}: {str(exc)[:120]}")
        return
    new = asked[before:]
    lines = [line for line in err.getvalue().splitlines() if line.strip()]
    if should_ask is None and new:
        record(surface, "defect", f"{label}: the executor was opened with {new}")
    elif should_ask is not None:
        record(surface, "accepted" if new == [should_ask] else "defect", f"{label}: asked {new}")
    elif status == expect_status == 2 and len(lines) == 1:
        record(surface, "clear error")
    elif status == expect_status == 0:
        record(surface, "accepted")
    else:
        record(surface, "defect", f"{label}: exit {status}, stderr {err.getvalue()[:200]!r}")


def cluster_cases() -> None:
    """Connect to every listener of a LocalCluster without its credentials."""
    from distributed import Security

    from studies.run import DaskExecutor
    from test_executors import _bare_tls_answer, _joins

    with DaskExecutor(workers=2, processes=False) as ex:
        info = ex.client.scheduler_info()
        addresses = [ex.client.scheduler.address, *info["workers"]]
        for address in addresses:
            for label, attempt in (("plain TCP client", lambda a: _joins(a.replace("tls://", "tcp://"))),
                                   ("TLS client with its own CA", lambda a: _joins(a, Security.temporary())),
                                   ("TLS without a certificate", lambda a: _bare_tls_answer(a) is not None)):
                got_in = attempt(address)
                record("cluster", "defect" if got_in else "clear error", f"{label} to {address} got in")
        record("cluster", "accepted" if _joins(addresses[0], ex.security) else "defect",
               "the cluster's own credentials are refused")


if __name__ == "__main__":
    with contextlib.suppress(BrokenPipeError):
        main()

"""A compile cache that cannot be poisoned: private folders, keyed digests, atomic publication.

Standard library only: this file also runs as a script, the compiler wrapper of CasADi's
JIT (:func:`ocp_crane.codegen.jit_options`), which must start in a few tens of ms.

Rules (each a one-line :class:`CacheError` naming the path and the fix):

- a cache folder is created ``0700`` and must be owned by the current user and not
  writable by group or others;
- every artefact ``X`` has a sidecar ``X.sig``: the HMAC-SHA256 of its bytes under a
  per-user key (``<root>/hmac.key``, 32 random bytes, ``0600``), written when it was
  built. Before loading, the owner, the mode and the tag are checked; a missing, broken or
  mismatching artefact (truncated, edited, copied from another machine) is rebuilt and
  never loaded;
- an artefact is written to a temporary file in the same folder, ``fsync``-ed and renamed
  over its name (:func:`os.replace`), then the folder is ``fsync``-ed.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import subprocess
import sys
import tempfile

KEY_NAME = "hmac.key"
SIG_SUFFIX = ".sig"
_KEY_BYTES = 32


class CacheError(OSError):
    """A compile-cache folder or file that cannot be trusted or created (one line: path and fix)."""


def _fix(path: str) -> str:
    return (f"remove it or point OCP_CRANE_CACHE at a folder of your own "
            f"(e.g. OCP_CRANE_CACHE=~/.cache/ocp-crane); nothing in {path} was loaded")


def check_owned(path: str, st: os.stat_result, what: str, *, private: bool = False) -> None:
    """Refuse ``path`` unless owned by this user and not writable (``private``: not accessible) by others.

    Raises
    ------
    CacheError
    """
    uid = os.geteuid()
    if st.st_uid != uid:
        raise CacheError(f"compile cache {what} {path} is owned by uid {st.st_uid}, not by you (uid {uid}): "
                         + _fix(path))
    bad = 0o077 if private else 0o022
    if st.st_mode & bad:
        mode = stat.S_IMODE(st.st_mode)
        raise CacheError(f"compile cache {what} {path} has mode {mode:o} (open to group/others): run "
                         f"`chmod {'go-rwx' if private else 'go-w'} {path}` or {_fix(path)}")


def secure_dir(path) -> str:
    """Create ``path`` (mode ``0700``) if missing; check that it is this user's alone to write.

    Returns
    -------
    str
        The absolute path.

    Raises
    ------
    CacheError
        The folder cannot be created, is owned by someone else or is writable by others.
    """
    path = os.path.abspath(os.fspath(path))
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        st = os.stat(path)
    except OSError as exc:
        raise CacheError(f"compile cache folder {path} cannot be created ({exc.strerror or exc}): point "
                         "OCP_CRANE_CACHE at a writable folder of your own") from None
    if not stat.S_ISDIR(st.st_mode):
        raise CacheError(f"compile cache folder {path} is not a folder: " + _fix(path))
    check_owned(path, st, "folder")
    return path


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms that cannot open a folder
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _read_private(path: str, what: str, *, private: bool = False) -> bytes | None:
    """Bytes of ``path`` after the owner/mode check on the opened file; ``None`` if missing."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        return None
    except OSError as exc:  # a symbolic link (ELOOP) or unreadable: not ours to trust
        raise CacheError(f"compile cache {what} {path} cannot be opened safely ({exc.strerror or exc}): "
                         + _fix(path)) from None
    with os.fdopen(fd, "rb") as fh:
        check_owned(path, os.fstat(fh.fileno()), what, private=private)
        return fh.read()


def _write_atomic(path: str, data: bytes) -> None:
    folder = os.path.dirname(path)
    fd, staged = tempfile.mkstemp(dir=folder, prefix=".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(staged, path)
    except BaseException:
        try:
            os.unlink(staged)
        except OSError:
            pass
        raise


def user_key(root) -> bytes:
    """The per-user HMAC key of the cache ``root`` (created on first use, mode ``0600``).

    Raises
    ------
    CacheError
        The key file is someone else's, readable by others, or malformed.
    """
    root = secure_dir(root)
    path = os.path.join(root, KEY_NAME)
    key = _read_private(path, "key", private=True)
    if key is None:
        fd, staged = tempfile.mkstemp(dir=root, prefix=".key-", suffix=".tmp")  # 0600
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(secrets.token_bytes(_KEY_BYTES))
                fh.flush()
                os.fsync(fh.fileno())
            try:
                os.link(staged, path)  # atomic and exclusive: a concurrent creator's key wins
            except FileExistsError:
                pass
        finally:
            os.unlink(staged)
        _fsync_dir(root)
        key = _read_private(path, "key", private=True)
    if key is None or len(key) != _KEY_BYTES:
        raise CacheError(f"compile cache key {path} is malformed: delete it (the cache is rebuilt)")
    return key


def tag(key: bytes, data: bytes) -> str:
    """HMAC-SHA256 (hex) of ``data`` under ``key``."""
    return hmac.new(key, data, hashlib.sha256).hexdigest()


def read_verified(path: str, key: bytes) -> bytes | None:
    """The bytes of artefact ``path`` if its sidecar tag matches, else ``None`` (rebuild it).

    Raises
    ------
    CacheError
        The artefact or its tag is owned by someone else or writable by others (refused,
        not rebuilt over: someone else can write there).
    """
    data = _read_private(path, "file")
    if data is None:
        return None
    sig = _read_private(path + SIG_SUFFIX, "file")
    if sig is None or not hmac.compare_digest(sig.decode("ascii", "replace").strip(), tag(key, data)):
        return None
    return data


def publish(path: str, data: bytes, key: bytes) -> None:
    """Atomically write artefact ``path`` and its tag (``fsync`` of files and folder)."""
    _write_atomic(path, data)
    _write_atomic(path + SIG_SUFFIX, tag(key, data).encode("ascii"))
    _fsync_dir(os.path.dirname(path))


def jit_main(argv: list[str]) -> int:
    """CasADi's JIT compiler: ``ROOT CACHE CC ARGS...`` compiles ``ARGS`` with ``CC`` unless a
    verified object for the same source, compiler and flags is in ``CACHE``.
    """
    root, cache, cc, args = argv[0], argv[1], argv[2], argv[3:]
    src = next(a for a in args if a.endswith(".c"))
    out = args[args.index("-o") + 1]
    flags = [a for a in args if a not in (src, out, "-o")]
    try:
        key = user_key(root)
        cache = secure_dir(cache)
        with open(src, "rb") as fh:
            digest = hashlib.sha256(fh.read() + " ".join([cc] + flags).encode()).hexdigest()
        target = os.path.join(cache, digest[:24] + ".o")
        data = read_verified(target, key)
        if data is None:
            done = subprocess.run([cc] + args)
            if done.returncode != 0:
                return done.returncode
            with open(out, "rb") as fh:
                publish(target, fh.read(), key)
        else:  # the verified bytes themselves, not the file again (it could change in between)
            with open(out, "wb") as fh:
                fh.write(data)
    except CacheError as exc:
        print(f"ocp-crane: {exc}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(jit_main(sys.argv[1:]))

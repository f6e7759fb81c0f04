"""A compile cache that cannot be poisoned: checked folders, keyed artefacts, loads of the verified bytes.

Standard library only: this file also runs as a script, the compiler wrapper of CasADi's
JIT (:func:`ocp_crane.codegen.jit_options`), which must start in a few tens of ms.

Rules (each a one-line :class:`CacheError` naming the path and the fix):

- a cache folder is created ``0700`` and must be owned by the current user and not
  writable by group or others; **every folder above it** must be owned by the user or
  root and not writable by group or others unless it is sticky (``/tmp``): otherwise
  another user could swap the cache between a check and a load. The path is resolved
  once, then walked component by component with ``O_NOFOLLOW`` from ``/``, holding a
  descriptor of each folder, and every later file operation is relative to the
  descriptor of the checked folder (:class:`Folder`), never to its path;
- the **key is not in the cache**: 32 random bytes in ``$OCP_CRANE_KEY_DIR``,
  ``$XDG_CONFIG_HOME/ocp-crane`` or ``~/.config/ocp-crane`` (:func:`key_dir`; folder
  checked like a cache folder, file ``0600``, created once). A cache folder copied into
  place, with or without a key file of its own, holds no tag this key made, so it is
  rebuilt, never loaded; :func:`adopt` signs a folder on the user's explicit say-so
  (``crane cache adopt DIR --yes``). Each use gets its own key derived from it
  (:func:`user_key` ``purpose``);
- an artefact is one file ``X.signed``: a header with the HMAC-SHA256 of its name and
  bytes under the user's key, then the bytes. It is opened once, its owner, type and mode
  checked on the open descriptor, its bytes read and verified; a missing, broken or
  mismatching one (truncated, edited, renamed, copied from elsewhere) is rebuilt;
- what is loaded is **exactly the verified bytes**: a private copy written from them
  (:func:`private_copy`) in this process's own ``0700`` folder under ``<cache>/tmp``, never
  the cache file again (it could have been swapped in between);
- an artefact is written to a temporary file in the same folder, ``fsync``-ed and renamed
  over its name (:func:`os.replace`), then the folder is ``fsync``-ed.
"""

from __future__ import annotations

import errno
import hashlib
import hmac
import os
import re
import secrets
import stat
import subprocess
import sys
import threading

KEY_NAME = "user.key"
KEY_DIR_ENV = "OCP_CRANE_KEY_DIR"
SIGNED_SUFFIX = ".signed"
#: First line of every artefact file (the format; a change invalidates every cache).
MAGIC = b"ocp-crane signed artefact 2\n"
#: Largest artefact read (a compiled function is ~100 kB; anything near this is not ours).
MAX_ARTEFACT_BYTES = 1 << 30
_KEY_BYTES = 32
_TAG_HEX = 64
_DIR_FLAGS = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | getattr(os, "O_CLOEXEC", 0)
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_PRIVATE_PREFIX = "ocp-crane-"
_PRIVATE_NAME = re.compile(r"^ocp-crane-(\d+)-[0-9a-f]{12}$")


class CacheError(OSError):
    """A compile-cache folder or file that cannot be trusted or created (one line: path and fix)."""


def _fix(path: str) -> str:
    return (f"remove it or point OCP_CRANE_CACHE at a folder of your own "
            f"(e.g. OCP_CRANE_CACHE=~/.cache/ocp-crane); nothing in {path} was loaded")


def _key_fix(path: str) -> str:
    return f"point {KEY_DIR_ENV} at a folder of your own (e.g. ~/.config/ocp-crane); {path} was not used"


def check_owned(path: str, st: os.stat_result, what: str, *, private: bool = False, fix=_fix) -> None:
    """Refuse ``path`` unless owned by this user and not writable (``private``: not accessible) by others.

    Raises
    ------
    CacheError
    """
    uid = os.geteuid()
    if st.st_uid != uid:
        raise CacheError(f"compile cache {what} {path} is owned by uid {st.st_uid}, not by you (uid {uid}): "
                         + fix(path))
    bad = 0o077 if private else 0o022
    if st.st_mode & bad:
        mode = stat.S_IMODE(st.st_mode)
        raise CacheError(f"compile cache {what} {path} has mode {mode:o} (open to group/others): run "
                         f"`chmod {'go-rwx' if private else 'go-w'} {path}` or {fix(path)}")


def check_parent(path: str, st: os.stat_result, below: str, what: str, fix=_fix) -> None:
    """Refuse a folder ``path`` above ``below`` that someone other than this user or root could change.

    Owned by the user or root, and not writable by group or others unless sticky (in a
    sticky folder owned by the user or root only an entry's owner can rename it).

    Raises
    ------
    CacheError
    """
    uid = os.geteuid()
    if st.st_uid not in (uid, 0):
        where = "it" if path == below else f"the folder {path} above it"
        raise CacheError(f"compile cache {what} {below}: {where} is owned by uid {st.st_uid} "
                         f"(not you, uid {uid}, nor root), who could swap it between a check and a load: "
                         + fix(below))
    if st.st_mode & 0o022 and not st.st_mode & stat.S_ISVTX:
        where = "it" if path == below else f"the folder {path} above it"
        raise CacheError(f"compile cache {what} {below}: {where} has mode "
                         f"{stat.S_IMODE(st.st_mode):o} (writable by group/others, not sticky), so another user "
                         f"could swap it between a check and a load: run `chmod go-w {path}` or " + fix(below))


class Folder:
    """A checked folder: its resolved ``path`` and an open descriptor ``fd`` (a context manager).

    Every file operation goes through ``fd`` (``dir_fd=``): renaming or replacing the
    folder's path afterwards changes nothing that is read or written here.
    """

    def __init__(self, path: str, fd: int):
        self.path, self.fd = path, fd

    def join(self, name: str) -> str:
        """The path of ``name`` in this folder (for messages and for loading private copies)."""
        return os.path.join(self.path, name)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def open_folder(path, what: str = "folder", *, create: bool = True, leaf: str = "own", fix=_fix) -> Folder:
    """Open folder ``path`` checking it and every folder above it (created ``0700`` if missing).

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        What the folder is, for messages.
    create : bool
        Create missing folders (``0700``).
    leaf : {"own", "parent"}
        Rule for ``path`` itself: this user's alone to write (``"own"``, a cache folder) or
        the rule of the folders above a cache (``"parent"``, e.g. ``/tmp``).

    Returns
    -------
    Folder

    Raises
    ------
    CacheError
        A folder is someone else's, open to others, not a folder, or cannot be created.
    """
    path = os.path.abspath(os.fspath(path))
    real = os.path.realpath(path)  # links resolved once; below, nothing is followed
    fd = os.open(os.sep, _DIR_FLAGS)
    current = os.sep
    try:
        for part in [p for p in real.split(os.sep) if p]:
            check_parent(current, os.fstat(fd), real, what, fix)
            current = os.path.join(current, part)
            try:
                try:
                    child = os.open(part, _DIR_FLAGS | _NOFOLLOW, dir_fd=fd)
                except FileNotFoundError:
                    if not create:
                        raise
                    try:
                        os.mkdir(part, 0o700, dir_fd=fd)
                    except FileExistsError:  # a concurrent creator: checked like any folder below
                        pass
                    child = os.open(part, _DIR_FLAGS | _NOFOLLOW, dir_fd=fd)
            except OSError as exc:
                why = ("is not a folder (or became a link while checked)" if exc.errno in (errno.ENOTDIR, errno.ELOOP)
                       else f"cannot be opened or created ({exc.strerror or exc})")
                raise CacheError(f"compile cache {what} {real}: {current} {why}: " + fix(real)) from None
            os.close(fd)
            fd = child
        st = os.fstat(fd)
        if leaf == "own":
            check_owned(real, st, what, fix=fix)
        else:
            check_parent(real, st, real, what, fix)
    except BaseException:
        os.close(fd)
        raise
    return Folder(real, fd)


def secure_dir(path) -> str:
    """Create ``path`` (mode ``0700``) if missing; check it and every folder above it.

    Returns
    -------
    str
        The resolved absolute path.

    Raises
    ------
    CacheError
        The folder or one above it is owned by someone else or writable by others.
    """
    with open_folder(path, "folder") as folder:
        return folder.path


def _fsync(fd: int) -> None:
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - file systems without fsync of folders
        pass


def _read_file(folder: Folder, name: str, what: str, *, private: bool = False, fix=_fix,
               limit: int = MAX_ARTEFACT_BYTES) -> bytes | None:
    """Bytes of ``name`` in ``folder``, read from one descriptor after its checks; ``None`` if missing.

    Raises
    ------
    CacheError
        A link, not a regular file, someone else's or open to others.
    """
    path = folder.join(name)
    try:
        fd = os.open(name, os.O_RDONLY | _NOFOLLOW | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0),
                     dir_fd=folder.fd)
    except FileNotFoundError:
        return None
    except OSError as exc:  # a symbolic link (ELOOP) or unreadable: not ours to trust
        raise CacheError(f"compile cache {what} {path} cannot be opened safely ({exc.strerror or exc}): "
                         + fix(path)) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise CacheError(f"compile cache {what} {path} is not a regular file: " + fix(path))
        check_owned(path, st, what, private=private, fix=fix)
    except BaseException:
        os.close(fd)
        raise
    with os.fdopen(fd, "rb") as fh:
        if st.st_size > limit:
            return None
        return fh.read(limit + 1)


def _write_atomic(folder: Folder, name: str, data: bytes, mode: int = 0o600) -> None:
    staged = f".{name}.{secrets.token_hex(8)}.tmp"
    fd = os.open(staged, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | getattr(os, "O_CLOEXEC", 0), mode,
                 dir_fd=folder.fd)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(staged, name, src_dir_fd=folder.fd, dst_dir_fd=folder.fd)
    except BaseException:
        try:
            os.unlink(staged, dir_fd=folder.fd)
        except OSError:
            pass
        raise
    _fsync(folder.fd)


# -- the user's key ----------------------------------------------------------------------
def key_dir() -> str:
    """Folder of the user's key: ``$OCP_CRANE_KEY_DIR``, ``$XDG_CONFIG_HOME/ocp-crane`` or ``~/.config/ocp-crane``."""
    explicit = os.environ.get(KEY_DIR_ENV)
    if explicit:
        return os.path.abspath(os.path.expanduser(explicit))
    config = os.environ.get("XDG_CONFIG_HOME")
    if not config or not os.path.isabs(config):  # the XDG rule: a relative value is ignored
        config = os.path.join(os.path.expanduser("~"), ".config")
    return os.path.join(config, "ocp-crane")


def _master_key(where: str) -> bytes:
    with open_folder(where, "key folder", fix=_key_fix) as folder:
        key = _read_file(folder, KEY_NAME, "key", private=True, fix=_key_fix, limit=_KEY_BYTES)
        if key is None:
            staged = f".key-{secrets.token_hex(8)}.tmp"
            fd = os.open(staged, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW, 0o600, dir_fd=folder.fd)
            try:
                with os.fdopen(fd, "wb") as fh:
                    fh.write(secrets.token_bytes(_KEY_BYTES))
                    fh.flush()
                    os.fsync(fh.fileno())
                try:  # atomic and exclusive: a concurrent creator's key wins
                    os.link(staged, KEY_NAME, src_dir_fd=folder.fd, dst_dir_fd=folder.fd)
                except FileExistsError:
                    pass
            finally:
                os.unlink(staged, dir_fd=folder.fd)
            _fsync(folder.fd)
            key = _read_file(folder, KEY_NAME, "key", private=True, fix=_key_fix, limit=_KEY_BYTES)
        if key is None or len(key) != _KEY_BYTES:
            raise CacheError(f"compile cache key {folder.join(KEY_NAME)} is malformed: delete it (the cache is "
                             "rebuilt)")
        return key


def user_key(purpose: str = "compile cache", *, folder=None) -> bytes:
    """This user's key for ``purpose`` (derived from the key in :func:`key_dir`, created on first use).

    Parameters
    ----------
    purpose : str
        What the key signs; each purpose gets an independent key (a tag made for one use
        is never valid for another).
    folder : str, optional
        The key folder (default :func:`key_dir`).

    Raises
    ------
    CacheError
        The key folder or a folder above it is someone else's or open to others, or the key
        file is someone else's, readable by others or malformed.
    """
    master = _master_key(folder or key_dir())
    return hmac.new(master, b"ocp-crane key for: " + purpose.encode(), hashlib.sha256).digest()


# -- artefacts -----------------------------------------------------------------------------
def tag(key: bytes, name: str, data: bytes) -> str:
    """HMAC-SHA256 (hex) of artefact ``name`` with bytes ``data`` under ``key``."""
    return hmac.new(key, name.encode() + b"\0" + data, hashlib.sha256).hexdigest()


def seal(key: bytes, name: str, data: bytes) -> bytes:
    """The file content of artefact ``name``: :data:`MAGIC`, its tag, a newline, ``data``."""
    return MAGIC + tag(key, name, data).encode("ascii") + b"\n" + data


def unseal(key: bytes, name: str, blob: bytes) -> bytes | None:
    """The bytes of a sealed artefact if its tag is this key's for ``name``, else ``None``."""
    head = len(MAGIC) + _TAG_HEX + 1
    if len(blob) < head or not blob.startswith(MAGIC) or blob[head - 1:head] != b"\n":
        return None
    data = blob[head:]
    if not hmac.compare_digest(blob[len(MAGIC):head - 1], tag(key, name, data).encode("ascii")):
        return None
    return data


def read_verified(folder: Folder, name: str, key: bytes) -> bytes | None:
    """The bytes of artefact ``name`` in ``folder`` if its tag matches, else ``None`` (rebuild it).

    The file is opened once; its checks, its bytes and its tag all come from that descriptor.

    Raises
    ------
    CacheError
        The artefact is a link, not a regular file, owned by someone else or writable by
        others (refused, not rebuilt over: someone else can write there).
    """
    blob = _read_file(folder, name, "file")
    return None if blob is None else unseal(key, name, blob)


def publish(folder: Folder, name: str, data: bytes, key: bytes) -> None:
    """Atomically write artefact ``name`` (sealed under ``key``) in ``folder``; ``fsync`` of file and folder."""
    _write_atomic(folder, name, seal(key, name, data))


# -- what a process loads ------------------------------------------------------------------
_PRIVATE: dict = {}  # (pid, resolved cache path) -> (the cache's tmp Folder, this process's Folder in it)
_COPIES: dict = {}  # (pid, private folder fd, file name, sha256) -> load path of a private copy
_TEMP: dict = {}  # pid -> the checked system temporary folder
_LOCK = threading.RLock()  # plants are built in several threads at once (Dask's threaded workers)


def private_dir(cache) -> Folder:
    """This process's own folder under ``<cache>/tmp`` (``0700``, held open, emptied and removed at exit).

    Private copies are written and loaded through its descriptor. Folders left by processes
    that died (``SIGKILL``) are removed when the next one is made.

    Raises
    ------
    CacheError
        ``cache`` or a folder above it is not this user's alone.
    """
    with _LOCK:
        return _private_dir(cache)


def _private_dir(cache) -> Folder:
    import atexit
    import shutil

    pid = os.getpid()
    k = (pid, os.path.realpath(os.fspath(cache)))
    if k in _PRIVATE:
        st = os.fstat(_PRIVATE[k][1].fd)
        if st.st_nlink > 0:  # still there (a test may remove a whole cache folder)
            return _PRIVATE[k][1]
    with open_folder(cache, "folder") as root:
        tmp = open_folder(root.join("tmp"), "folder")
    for entry in os.listdir(tmp.fd):
        m = _PRIVATE_NAME.match(entry)
        if m and not _alive(int(m.group(1))):
            st = os.stat(entry, dir_fd=tmp.fd, follow_symlinks=False)
            if stat.S_ISDIR(st.st_mode) and st.st_uid == os.geteuid():
                shutil.rmtree(entry, dir_fd=tmp.fd, ignore_errors=True)
    name = f"{_PRIVATE_PREFIX}{pid}-{secrets.token_hex(6)}"
    os.mkdir(name, 0o700, dir_fd=tmp.fd)
    mine = Folder(tmp.join(name), os.open(name, _DIR_FLAGS | _NOFOLLOW, dir_fd=tmp.fd))
    check_owned(mine.path, os.fstat(mine.fd), "folder", private=True)
    _PRIVATE[k] = (tmp, mine)
    atexit.register(_remove_private, pid, tmp, name, mine)
    return mine


def _remove_private(pid: int, tmp: Folder, name: str, mine: Folder) -> None:
    if os.getpid() != pid:  # a forked child's exit: the folder is its parent's
        return
    try:
        for n in os.listdir(mine.fd):
            os.unlink(n, dir_fd=mine.fd)
        os.rmdir(name, dir_fd=tmp.fd)
    except OSError:
        pass
    mine.close()
    tmp.close()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # someone else's process: alive
        return True
    return True


def private_copy(cache, filename: str, data: bytes) -> str:
    """Write ``data`` to this process's private folder (:func:`private_dir`); the path to load it by.

    On Linux the path goes through the folder's descriptor (``/proc/self/fd/N/...``), so it
    names the folder this process created whatever happens to the cache's path. The same
    bytes under the same name are written once per process.
    """
    with _LOCK:
        return _private_copy(cache, filename, data)


def _private_copy(cache, filename: str, data: bytes) -> str:
    folder = _private_dir(cache)
    digest = hashlib.sha256(data).hexdigest()[:16]
    k = (os.getpid(), folder.fd, filename, digest)
    if k not in _COPIES:
        name = f"{digest}-{filename}"
        fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | getattr(os, "O_CLOEXEC", 0), 0o600,
                     dir_fd=folder.fd)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        proc = f"/proc/self/fd/{folder.fd}"
        _COPIES[k] = os.path.join(proc, name) if os.path.isdir(proc) else folder.join(name)
    return _COPIES[k]


def system_temp() -> str:
    """The system's temporary folder (``tempfile.gettempdir()``), checked once per process.

    Builds and the JIT's objects go there: it and every folder above it must be owned by
    this user or root and not writable by others unless sticky (``/tmp`` is).

    Raises
    ------
    CacheError
    """
    import tempfile

    pid = os.getpid()
    if pid not in _TEMP:
        with open_folder(tempfile.gettempdir(), "temporary folder", create=False, leaf="parent") as folder:
            _TEMP[pid] = folder.path
    return _TEMP[pid]


# -- adopting a cache on purpose -------------------------------------------------------------
def _subfolders(root: Folder) -> list[tuple[str, tuple[str, ...]]]:
    """``(subfolder, artefact suffixes)`` of a cache folder: itself and its ``jit/casadi-*`` folders."""
    try:
        jit = sorted(n for n in os.listdir(root.join("jit")) if n.startswith("casadi-"))
    except OSError:
        jit = []
    return [("", (SIGNED_SUFFIX, ".so"))] + [(os.path.join("jit", n), (SIGNED_SUFFIX, ".o")) for n in jit]


def adopt(cache, key: bytes, *, apply: bool) -> list[tuple[str, str]]:
    """Sign every artefact of the cache folder ``cache`` with ``key``: the user's say-so that it is theirs.

    ``X.signed`` files (made under another key) are re-sealed; the raw artefacts of the
    previous format (``X.so`` / ``jit/casadi-*/X.o`` with an ``X.sig`` that the folder's
    ``hmac.key`` verifies) become ``X.so.signed`` / ``X.o.signed``; a legacy artefact whose
    old tag does not verify (truncated, edited) is skipped.

    Parameters
    ----------
    cache : str or os.PathLike
        The folder (checked like every cache folder: it, the folders above it and each file).
    key : bytes
        The user's key (:func:`user_key`).
    apply : bool
        Write; ``False`` only lists what would be done.

    Returns
    -------
    list of (str, str)
        ``(path, action)`` for every artefact: ``"re-signed"``, ``"converted"`` or
        ``"skipped (...)"`` (already signed with ``key``, or broken; with ``apply=False``:
        what would happen).
    """
    done = []
    with open_folder(cache, "folder", create=False) as root:
        legacy_key = _read_file(root, "hmac.key", "key", private=True, limit=_KEY_BYTES)
        for sub, suffixes in _subfolders(root):
            with open_folder(root.join(sub), "folder", create=False) as folder:
                for name in sorted(n for n in os.listdir(folder.fd) if n.endswith(suffixes)):
                    blob = _read_file(folder, name, "file")
                    head = len(MAGIC) + _TAG_HEX + 1
                    if name.endswith(SIGNED_SUFFIX):
                        if blob is None or not blob.startswith(MAGIC) or len(blob) < head:
                            done.append((folder.join(name), "skipped (not an artefact of this format)"))
                            continue
                        if unseal(key, name, blob) is not None:
                            done.append((folder.join(name), "skipped (already yours)"))
                            continue
                        target, data, action = name, blob[head:], "re-signed"
                    else:
                        sig = _read_file(folder, name + ".sig", "file", limit=_TAG_HEX + 2)
                        good = None not in (legacy_key, sig, blob) and hmac.compare_digest(
                            sig.decode("ascii", "replace").strip(),
                            hmac.new(legacy_key, blob, hashlib.sha256).hexdigest())
                        if not good:
                            done.append((folder.join(name), "skipped (its old tag does not verify)"))
                            continue
                        target, data, action = name + SIGNED_SUFFIX, blob, "converted"
                    if apply:
                        publish(folder, target, data, key)
                    done.append((folder.join(target), action))
    return done


# -- the JIT's compiler wrapper ---------------------------------------------------------------
def jit_main(argv: list[str]) -> int:
    """CasADi's JIT compiler: ``KEYDIR CACHE CC ARGS...`` compiles ``ARGS`` with ``CC`` unless a
    verified object for the same source, compiler and flags is in ``CACHE``.

    The object CasADi then loads (``-o OUT``, in the process's private folder) is written
    from the verified bytes themselves, never copied from the cache by path.
    """
    keydir, cache, cc, args = argv[0], argv[1], argv[2], argv[3:]
    src = next(a for a in args if a.endswith(".c"))
    out = args[args.index("-o") + 1]
    flags = [a for a in args if a not in (src, out, "-o")]
    try:
        key = user_key(folder=keydir)
        with open_folder(cache, "folder") as folder:
            with open(src, "rb") as fh:
                digest = hashlib.sha256(fh.read() + " ".join([cc] + flags).encode()).hexdigest()
            name = digest[:24] + ".o" + SIGNED_SUFFIX
            data = read_verified(folder, name, key)
            if data is None:
                done = subprocess.run([cc] + args)
                if done.returncode != 0:
                    return done.returncode
                with open(out, "rb") as fh:
                    publish(folder, name, fh.read(), key)
            else:
                with open(out, "wb") as fh:
                    fh.write(data)
    except CacheError as exc:
        print(f"ocp-crane: {exc}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(jit_main(sys.argv[1:]))

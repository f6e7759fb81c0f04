"""Compile CasADi functions to C once, cached on disk by a hash of the generated source.

The generated C code is a complete description of the function (model, parameters,
integrator options), so its hash is the cache key: the same model is never compiled
twice, across processes, test runs and CI jobs on the same machine. The NMPC solvers'
JIT objects share the same cache (:func:`jit_options`).

A cached library is native code that this process loads, so the cache is trusted only as
far as it is private (:mod:`ocp_crane._cache`): the folder (``~/.cache/ocp-crane``, or
``$OCP_CRANE_CACHE``) is created ``0700`` and refused, with a one-line
:class:`CacheError`, when another user owns it or group/others can write to it, or to a
folder above it; every artefact is checked against an HMAC under this user's key (kept in
``~/.config/ocp-crane``, not in the cache: a copied cache is rebuilt, never loaded) and what
is loaded is a private copy of the verified bytes, never the cache file by its path.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import casadi as ca

from . import _cache
from ._cache import CacheError, key_dir, user_key

__all__ = ["compile_function", "compile_library", "cache_dir", "check_cache", "adopt_cache", "key_dir", "user_key",
           "jit_options", "CacheError"]

# no -ffast-math and no contraction of a*b+c into one FMA: every operation is one IEEE
# rounding, the same in a vectorized loop and its scalar remainder, on every CPU
_FLAGS = ("-O3", "-ffp-contract=off", "-fPIC", "-shared")


def cache_dir() -> Path:
    """Folder of compiled artefacts: ``$OCP_CRANE_CACHE`` or ``~/.cache/ocp-crane`` (not created here)."""
    root = os.environ.get("OCP_CRANE_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "ocp-crane")
    return Path(root)


def check_cache() -> None:
    """Check the key, the cache folder and the system's temporary folder (and the folders above them).

    The key and cache folders are created if missing.

    Raises
    ------
    CacheError
        As the first compile would, one line naming the folder and the fix.
    """
    _cache.user_key()
    _cache.secure_dir(cache_dir())
    _cache.system_temp()  # where builds and the JIT's objects go


def adopt_cache(folder, *, apply: bool) -> list[tuple[str, str]]:
    """Sign every artefact of the cache folder ``folder`` with this user's key (``apply``), or list them.

    The user's say-so that a cache built elsewhere is theirs (``crane cache adopt``); the
    artefacts are native code this process then loads. Returns ``(path, action)`` per artefact.

    Raises
    ------
    CacheError
        An untrusted folder (someone else's, open to others), one line.
    """
    return _cache.adopt(folder, _cache.user_key(), apply=apply)


def compile_function(f: ca.Function, *, enabled: bool = True) -> ca.Function:
    """Return ``f`` compiled to a shared library (or ``f`` itself if that is impossible).

    Parameters
    ----------
    f : casadi.Function
        A function that CasADi can generate C code for (SX/MX without external solvers).
    enabled : bool
        ``False`` returns ``f`` unchanged (the CasADi virtual machine).

    Returns
    -------
    casadi.Function
        Same name, inputs and outputs; evaluated by compiled code.

    Raises
    ------
    CacheError
        The key, the cache folder or a folder above it is not this user's alone.
    """
    if not enabled or _compiler() is None:
        return f
    _cache.user_key()  # refused before anything is generated or loaded
    name = f.name()
    with tempfile.TemporaryDirectory(dir=_cache.system_temp()) as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cg.add(f)
        cg.generate(tmp + os.sep)
        source = Path(tmp, f"{name}.c").read_bytes()
    library = compile_library(name, source, fallback="the CasADi VM")
    return f if library is None else ca.external(name, library)


def _compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


def compile_library(name: str, source, *, optimization: str = "-O3", flags=(),
                    fallback: str = "a slower path") -> str | None:
    """Compile C ``source`` to a shared library through the verified cache (built once per source and flags).

    Parameters
    ----------
    name : str
        Prefix of the library's file name.
    source : str or bytes
        The C source.
    optimization : str
        The optimization flag.
    flags : sequence of str
        Compiler flags beyond the fixed ones (``-ffp-contract=off -fPIC -shared``).
    fallback : str
        What the caller uses instead if compiling fails (for the warning).

    Returns
    -------
    str or None
        Path of this process's private copy of the verified (or just built) library; ``None``
        when there is no compiler or compiling failed (with a ``RuntimeWarning``).

    Raises
    ------
    CacheError
        The key, the cache folder or a folder above it is not this user's alone.
    """
    compiler = _compiler()
    if compiler is None:
        return None
    source = source.encode() if isinstance(source, str) else source
    key = _cache.user_key()
    all_flags = (optimization, *_FLAGS[1:], *flags)  # every flag is part of the cache key
    digest = hashlib.sha256(source + " ".join(all_flags).encode() + ca.__version__.encode())
    artefact = f"{name}_{digest.hexdigest()[:20]}.so{_cache.SIGNED_SUFFIX}"
    with _cache.open_folder(cache_dir()) as folder:
        data = _cache.read_verified(folder, artefact, key)
        if data is None:  # missing, truncated, edited or foreign: rebuild
            with tempfile.TemporaryDirectory(dir=_cache.system_temp()) as tmp:
                Path(tmp, f"{name}.c").write_bytes(source)
                partial = Path(tmp, "out.so")
                done = subprocess.run([compiler, *all_flags, str(Path(tmp, f"{name}.c")), "-o", str(partial)],
                                      capture_output=True, text=True)
                if done.returncode != 0:
                    warnings.warn(f"compiling {name} failed, using {fallback}: {done.stderr[:500]}",
                                  RuntimeWarning, stacklevel=3)
                    return None
                data = partial.read_bytes()
            _cache.publish(folder, artefact, data, key)
        # the verified (or just built) bytes themselves: the cache file could change after the check
        return _cache.private_copy(folder.path, f"{name}.so", data)


_JIT_DIR = None  # (pid, folder)


def jit_options() -> dict:
    """CasADi options that JIT-compile a function's C code through the verified cache.

    CasADi runs a shell compiler: a stdlib-only wrapper (:func:`ocp_crane._cache.jit_main`)
    that writes a verified object for the same source, compiler and flags from
    ``cache_dir()/jit/casadi-<version>`` into this process's private folder (from where
    CasADi loads it), or compiles and publishes one.

    Returns
    -------
    dict
        Options for :class:`casadi.Function` / ``nlpsol`` (``jit``, ``compiler``, ``jit_options``).

    Raises
    ------
    CacheError
        The key, the cache folder or a folder above them is not this user's alone.
    """
    _cache.user_key()
    root = _cache.secure_dir(cache_dir())
    cache = _cache.secure_dir(os.path.join(root, "jit", f"casadi-{ca.__version__}"))
    global _JIT_DIR
    if _JIT_DIR is None or _JIT_DIR[0] != os.getpid():  # 0700, this process's: where CasADi writes and loads from
        _JIT_DIR = (os.getpid(), tempfile.mkdtemp(prefix="ocp_crane_jit_", dir=_cache.system_temp()))
        atexit.register(shutil.rmtree, _JIT_DIR[1], True)
    directory = _JIT_DIR[1]
    # -I: isolated (no script folder, user site or PYTHON* variables on the path); the key's
    # folder, not the key, is on the command line
    command = " ".join(shlex.quote(s) for s in (sys.executable, "-I", _cache.__file__, _cache.key_dir(), cache,
                                                "gcc"))
    # the folder goes as a whole at exit: CasADi's own clean-up would come after it (its
    # objects die last) and warn about every file already gone
    return {"jit": True, "compiler": "shell", "jit_temp_suffix": False, "jit_cleanup": False,
            "jit_options": {"compiler": command, "flags": ["-O1", "-ffp-contract=off"], "directory": directory + "/",
                            "verbose": False, "cleanup": False}}

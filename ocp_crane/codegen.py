"""Compile CasADi functions to C once, cached on disk by a hash of the generated source.

The generated C code is a complete description of the function (model, parameters,
integrator options), so its hash is the cache key: the same model is never compiled
twice, across processes, test runs and CI jobs on the same machine. The NMPC solvers'
JIT objects share the same cache (:func:`jit_options`).

A cached library is native code that this process loads, so the cache is trusted only as
far as it is private (:mod:`ocp_crane._cache`): the folder (``~/.cache/ocp-crane``, or
``$OCP_CRANE_CACHE``) is created ``0700`` and refused, with a one-line
:class:`CacheError`, when another user owns it or group/others can write to it; every
artefact is checked against an HMAC recorded by this user when it was built (a truncated,
edited or copied artefact is rebuilt, never loaded) and published with ``fsync`` and an
atomic rename.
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
from ._cache import CacheError

__all__ = ["compile_function", "cache_dir", "check_cache", "jit_options", "CacheError"]

# no -ffast-math and no contraction of a*b+c into one FMA: every operation is one IEEE
# rounding, the same in a vectorized loop and its scalar remainder, on every CPU
_FLAGS = ("-O3", "-ffp-contract=off", "-fPIC", "-shared")


def cache_dir() -> Path:
    """Folder of compiled artefacts: ``$OCP_CRANE_CACHE`` or ``~/.cache/ocp-crane`` (not created here)."""
    root = os.environ.get("OCP_CRANE_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "ocp-crane")
    return Path(root)


def check_cache() -> None:
    """Check the compile cache as the first compile would (this user's alone, its key readable).

    Raises
    ------
    CacheError
        One line naming the folder and the fix.
    """
    _cache.user_key(_cache.secure_dir(cache_dir()))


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
    """
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not enabled or compiler is None:
        return f
    root = _cache.secure_dir(cache_dir())  # refused before anything is generated or loaded
    key = _cache.user_key(root)
    name = f.name()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cg.add(f)
        cg.generate(tmp + os.sep)
        source = Path(tmp, f"{name}.c").read_bytes()
        digest = hashlib.sha256(source + " ".join(_FLAGS).encode() + ca.__version__.encode())
        target = os.path.join(root, f"{name}_{digest.hexdigest()[:20]}.so")
        if _cache.read_verified(target, key) is None:  # missing, truncated, edited or foreign: rebuild
            partial = Path(tmp, "out.so")
            done = subprocess.run([compiler, *_FLAGS, str(Path(tmp, f"{name}.c")), "-o", str(partial)],
                                  capture_output=True, text=True)
            if done.returncode != 0:
                warnings.warn(f"compiling {name} failed, using the CasADi VM: {done.stderr[:500]}",
                              RuntimeWarning, stacklevel=2)
                return f
            _cache.publish(target, partial.read_bytes(), key)
    return ca.external(name, target)


_JIT_DIR = None


def jit_options() -> dict:
    """CasADi options that JIT-compile a function's C code through the verified cache.

    CasADi runs a shell compiler: a stdlib-only wrapper (:func:`ocp_crane._cache.jit_main`)
    that copies a verified object for the same source, compiler and flags from
    ``cache_dir()/jit/casadi-<version>`` or compiles and publishes one.

    Returns
    -------
    dict
        Options for :class:`casadi.Function` / ``nlpsol`` (``jit``, ``compiler``, ``jit_options``).

    Raises
    ------
    CacheError
        The cache folder is not this user's alone.
    """
    global _JIT_DIR
    root = _cache.secure_dir(cache_dir())
    _cache.user_key(root)
    cache = _cache.secure_dir(os.path.join(root, "jit", f"casadi-{ca.__version__}"))
    if _JIT_DIR is None:
        _JIT_DIR = tempfile.mkdtemp(prefix="ocp_crane_jit_")  # 0700: where CasADi loads from
        atexit.register(shutil.rmtree, _JIT_DIR, True)
    # -I: isolated (no script folder, user site or PYTHON* variables on the path)
    command = " ".join(shlex.quote(s) for s in (sys.executable, "-I", _cache.__file__, root, cache, "gcc"))
    # the folder goes as a whole at exit: CasADi's own clean-up would come after it (its
    # objects die last) and warn about every file already gone
    return {"jit": True, "compiler": "shell", "jit_temp_suffix": False, "jit_cleanup": False,
            "jit_options": {"compiler": command, "flags": ["-O1", "-ffp-contract=off"], "directory": _JIT_DIR + "/",
                            "verbose": False, "cleanup": False}}

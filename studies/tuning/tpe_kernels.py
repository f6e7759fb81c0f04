"""Optuna's TPE draw with its two scalar loops compiled: the same bits, about a third less CPU.

A multivariate TPE draw (60 trials, 16 parameters) spends a third of its time in two functions
of ``optuna.samplers._tpe._truncnorm`` that call a Python function per array element:
``_log_ndtr`` (``np.frompyfunc`` over ``_log_ndtr_single``, called in every Newton step of the
truncated normal's inverse CDF) and ``erf`` below 2000 elements (a list of ``math.erf``). Both
are plain libm calls (``erf``, ``erfc``, ``log``) and IEEE arithmetic, so the same operations in C
(``-ffp-contract=off``, no fast-math) give the same bits; Python's ``math`` functions are libm's.

:func:`compiled_truncnorm` puts the compiled pair in place of Optuna's for the duration of a draw
(:class:`~studies.tuning.schedule.TrialSeededSampler` wraps its draws in it) and puts Optuna's back
after. It does so only when the library was built (a C compiler, :func:`ocp_crane.codegen.compile_library`)
and, once per process, the pair equals Optuna's own functions bit for bit on a probe covering
every branch (:func:`check_against_optuna`): an Optuna whose functions compute anything else keeps
its own. Arguments below -20 or NaN (the asymptotic series) are left to Optuna's scalar function.
The trials are therefore those of the stock sampler (``tests/test_tuning.py`` checks a study's
trials with and without it).
"""

from __future__ import annotations

import contextlib
import ctypes
import threading
import warnings

import numpy as np

__all__ = ["compiled_truncnorm", "check_against_optuna", "log_ndtr", "erf"]

_SOURCE = r"""
#include <math.h>
#include <stdint.h>

/* optuna _truncnorm._ndtr_single: s2 = 2**0.5, is2 = 1 / 2**0.5 as Python computes them */
static double ndtr_single(double a, double s2, double is2) {
    double x = a / s2;
    if (x < -is2) return 0.5 * erfc(-x);
    if (x < is2) return 0.5 + 0.5 * erf(x);
    return 1.0 - 0.5 * erfc(x);
}

/* optuna _truncnorm._log_ndtr_single for a > -20; returns how many elements were left (NaN
   written there: a <= -20 or NaN, for the caller's scalar function). */
int64_t log_ndtr(const double *a, double *out, int64_t n, double s2, double is2) {
    int64_t left = 0;
    for (int64_t i = 0; i < n; i++) {
        double v = a[i];
        if (v > 6) out[i] = -ndtr_single(-v, s2, is2);
        else if (v > -20) out[i] = log(ndtr_single(v, s2, is2));
        else { out[i] = NAN; left++; }
    }
    return left;
}

void erf_all(const double *x, double *out, int64_t n) {
    for (int64_t i = 0; i < n; i++) out[i] = erf(x[i]);
}
"""

_LOCK = threading.Lock()
_STATE: dict = {}  # "lib": (log_ndtr, erf_all) or None; "ok": probe result; "depth", "saved"
_SQRT2 = 2**0.5
_INV_SQRT2 = 1 / 2**0.5
_ERF_LIST_BELOW = 2000  # optuna _erf.erf: a list of math.erf below this size, polynomials above


def _library():
    """The compiled pair (ctypes functions), or None without a compiler (built once per process)."""
    with _LOCK:
        if "lib" not in _STATE:
            from ocp_crane.codegen import compile_library

            path = compile_library("tpe_truncnorm", _SOURCE, optimization="-O2",
                                   fallback="Optuna's own truncated-normal functions")
            lib = None
            if path is not None:
                dll = ctypes.CDLL(path)
                f, g = dll.log_ndtr, dll.erf_all
                f.restype, g.restype = ctypes.c_int64, None
                f.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_double, ctypes.c_double]
                g.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64]
                lib = (f, g)
            _STATE["lib"] = lib
        return _STATE["lib"]


def _optuna_functions():
    """Optuna's ``(_log_ndtr, _log_ndtr_single, erf)`` (its module-level originals)."""
    from optuna.samplers._tpe import _erf, _truncnorm

    return _STATE.get("saved", (_truncnorm._log_ndtr,))[0], _truncnorm._log_ndtr_single, _erf.erf


def log_ndtr(a) -> np.ndarray:
    """``log(Phi(a))`` elementwise as Optuna's ``_truncnorm._log_ndtr`` computes it (same bits).

    ``a``: array-like of floats, any shape; returns a float64 array of that shape.
    """
    f = _library()[0]
    x = np.ascontiguousarray(a, dtype=np.float64)
    out = np.empty_like(x)
    if f(x.ctypes.data, out.ctypes.data, x.size, _SQRT2, _INV_SQRT2):
        single = _optuna_functions()[1]
        left = ~(x > -20)
        out[left] = [single(v) for v in x[left]]
    return out


def erf(x) -> np.ndarray:
    """The error function as Optuna's ``_erf.erf`` computes it (same bits): libm's below 2000
    elements, Optuna's polynomials from there (its own function). ``x``: ndarray, any shape."""
    x = np.asarray(x)
    if x.size >= _ERF_LIST_BELOW:
        return _optuna_functions()[2](x)
    x64 = np.ascontiguousarray(x, dtype=np.float64)
    out = np.empty_like(x64)
    _library()[1](x64.ctypes.data, out.ctypes.data, x64.size)
    return out


def _probe() -> np.ndarray:
    """Arguments covering every branch of both functions and their edges (and NaN, +-inf, -0)."""
    edges = np.array([6.0, -20.0, _INV_SQRT2 * _SQRT2, -_INV_SQRT2 * _SQRT2, 0.0, -0.0, 2.0**-28, 0.84375,
                      1.25, 1 / 0.35, 1e-300, -1e-300, np.inf, -np.inf, np.nan, 37.5, -37.5, -1e3])
    near = np.concatenate([np.nextafter(edges[:10], np.inf), np.nextafter(edges[:10], -np.inf)])
    rng = np.random.default_rng(27)
    return np.concatenate([edges, near, np.linspace(-45, 45, 1801), rng.normal(0, 4, 400),
                           rng.uniform(-1, 1, 200), -np.abs(rng.standard_cauchy(100))])


def check_against_optuna() -> bool:
    """Whether the compiled pair equals the installed Optuna's functions bit for bit on
    :func:`_probe` (False without a compiler). Computed once per process."""
    with _LOCK:
        done = _STATE.get("ok")
    if done is not None:
        return done
    ok = False
    try:
        stock = _optuna_functions()
    except (ImportError, AttributeError):  # an Optuna without these functions: its own code runs
        stock = None
    if stock is not None and _library() is not None:
        stock_log_ndtr, _, stock_erf = stock
        a = _probe()
        grid = a[: a.size // 7 * 7].reshape(-1, 7)[:, 1:4]  # a strided view
        same = lambda p, q: p.shape == q.shape and p.dtype == q.dtype and np.array_equal(  # noqa: E731
            p.view(np.int64), q.view(np.int64))
        with warnings.catch_warnings(), np.errstate(all="ignore"):  # inf - inf in Optuna's series
            warnings.simplefilter("ignore", RuntimeWarning)
            ok = (same(log_ndtr(a), stock_log_ndtr(a)) and same(erf(a), stock_erf(a))
                  and same(log_ndtr(grid), stock_log_ndtr(grid)))
    with _LOCK:
        _STATE["ok"] = ok
    return ok


@contextlib.contextmanager
def compiled_truncnorm():
    """Within the block, Optuna's truncated normal uses :func:`log_ndtr` and :func:`erf` (same bits,
    checked once per process by :func:`check_against_optuna`); outside it, Optuna's own. Nests and
    may be entered from several threads (the functions are swapped back when the last block ends)."""
    if not check_against_optuna():
        yield False
        return
    from optuna.samplers._tpe import _truncnorm

    with _LOCK:
        if not _STATE.get("depth"):
            _STATE["saved"] = (_truncnorm._log_ndtr, _truncnorm.erf)
            _truncnorm._log_ndtr, _truncnorm.erf = log_ndtr, erf
        _STATE["depth"] = _STATE.get("depth", 0) + 1
    try:
        yield True
    finally:
        with _LOCK:
            _STATE["depth"] -= 1
            if not _STATE["depth"]:
                _truncnorm._log_ndtr, _truncnorm.erf = _STATE.pop("saved")

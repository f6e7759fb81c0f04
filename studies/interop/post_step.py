"""The vector environment's work after a kernel step, in one compiled call (the bound path).

After the plant kernel has advanced every copy by one period, :meth:`CraneVectorEnv.step` needs
the violation counts, whether every copy stayed inside the validity envelope, the rewards and
their terms, and the observations (exact and float32). In NumPy that is some forty calls on
arrays of ``B`` values, about as long as the kernel's own work beyond the step at
``B = 1024``. :class:`PostStep` does it in one pass of C code compiled once per machine through
the verified cache (:func:`ocp_crane.codegen.compile_library`), with the same IEEE operations
in the same order as the NumPy path (``-ffp-contract=off``, no fast-math): the same bits,
which ``tests/test_env_stepping.py`` checks against the NumPy path and the single environment.

Without a C compiler :func:`post_step_library` is ``None`` and the environment keeps its NumPy
path. Every array is bound once (its address kept in a C struct, as :meth:`ocp_crane.Plant.bind`
does): a step is one call with the sample index.
"""

from __future__ import annotations

import ctypes
import threading

import numpy as np

__all__ = ["post_step_library", "PostStep"]

_SOURCE = r"""
#include <math.h>
#include <stdint.h>

typedef struct {
    int64_t n, nx, ny;
    const double *xn, *xp, *y, *u, *noise; /* noise: (n, K+1, 5) or NULL */
    int64_t sn;                            /* noise: values between two copies' rows */
    const double *ref, *c;                 /* ref: (K+1, 3) */
    const float *lo, *hi;
    int64_t *counts;
    double *reward, *terms, *exact;
    float *obs;
} post_args;

/* numpy's clip of a float32 (clip.cpp): max then min, a NaN kept */
static float clip32(float x, float lo, float hi) {
    float m = isnan(x) ? x : (x > lo ? x : lo);
    return isnan(m) ? m : (m < hi ? m : hi);
}

/* The step of n copies to sample k (from k - 1). c[0..8] = x_min, x_max, w_max, u_min, u_max,
   x_d(0), tracking weight, K+1, effort weight * dt. Adds to counts (2, n); writes reward (n,),
   terms (2, n), exact (n, 8), obs (n, 8) float32; returns the number of copies outside the
   envelope (a NaN is outside). */
int64_t post_step(const post_args *a, int64_t k) {
    const int64_t n = a->n, nx = a->nx, ny = a->ny;
    const double *c = a->c, *ref = a->ref + 3 * k;
    const double *noise = a->noise ? a->noise + 5 * k : 0;
    int64_t outside = 0;
    for (int64_t i = 0; i < n; i++) {
        double x = a->xn[i * nx], tip = a->y[i * ny + 2], ui = a->u[i];
        a->counts[i] += (ui <= c[3]) | (ui >= c[4]);
        a->counts[n + i] += fabs(tip) > c[2];
        outside += !(x >= c[0] && x <= c[1] && fabs(tip) <= c[2]);
        double e1 = x - ref[0];
        double sq = e1 * e1;
        if (k == 1) {
            double e0 = a->xp[i * nx] - c[5];
            sq = sq + e0 * e0;
        }
        double ce = c[6] * sq;
        ce = ce / c[7];
        double cu = c[8] * ui;
        cu = cu * ui;
        a->reward[i] = -(ce + cu);
        a->terms[i] = -ce;
        a->terms[n + i] = -cu;
        const double *yi = a->y + i * ny;
        double *e = a->exact + 8 * i;
        float *o = a->obs + 8 * i;
        for (int j = 0; j < 5; j++)
            e[j] = noise ? yi[j] + noise[i * a->sn + j] : yi[j];
        for (int j = 0; j < 3; j++)
            e[5 + j] = ref[j];
        for (int j = 0; j < 8; j++)
            o[j] = clip32((float)e[j], a->lo[j], a->hi[j]);
    }
    return outside;
}
"""

_LOCK = threading.Lock()
_LIBRARY: list = []  # [function or None] once tried


class _Args(ctypes.Structure):
    _fields_ = [(name, ctypes.c_int64 if name in ("n", "nx", "ny", "sn") else ctypes.c_void_p) for name in
                ("n", "nx", "ny", "xn", "xp", "y", "u", "noise", "sn", "ref", "c", "lo", "hi", "counts", "reward",
                 "terms", "exact", "obs")]


def post_step_library():
    """The compiled step (a ctypes function), or ``None`` without a compiler (built once per process,
    from the verified cache after the first build on a machine)."""
    with _LOCK:
        if not _LIBRARY:
            from ocp_crane.codegen import compile_library

            path = compile_library("vector_env_post_step", _SOURCE, optimization="-O2",
                                   fallback="the vector environment's NumPy path")
            fn = None
            if path is not None:
                fn = ctypes.CDLL(path).post_step
                fn.restype = ctypes.c_int64
                fn.argtypes = [ctypes.c_void_p, ctypes.c_int64]
            _LIBRARY.append(fn)
        return _LIBRARY[0]


class PostStep:
    """The compiled work after a kernel step, bound to the arrays of ``n`` copies.

    Parameters
    ----------
    fn : ctypes function
        :func:`post_step_library`.
    X_next, X_prev : ndarray, shape (n, nx)
        States after and before the step (C-contiguous float64).
    Y : ndarray, shape (n, ny)
        Outputs ``C x`` after the step (C-contiguous).
    u : ndarray, shape (n,)
        The held forces [N].
    noise : ndarray, shape (n, K+1, 5), or None
        The sensor noise of every sample (C-contiguous).
    reference : ndarray, shape (K+1, 3)
        ``x_d, x_d', x_d''`` at the samples (C-contiguous).
    constants : ndarray, shape (9,)
        ``x_min, x_max, w_max`` [m], ``u_min, u_max`` [N], ``x_d`` at sample 0 [m], the tracking
        weight, ``K + 1``, the effort weight times ``dt``.
    low32, high32 : ndarray, shape (8,), float32
        The observation bounds.
    counts : ndarray, shape (2, n), int64
        Steps at an input bound and with the tip beyond the envelope (each step's added).
    reward : ndarray, shape (n,)
    terms : ndarray, shape (2, n)
        Tracking and effort terms.
    exact : ndarray, shape (n, 8)
    obs : ndarray, shape (n, 8), float32
        Written at each step.
    """

    def __init__(self, fn, *, X_next, X_prev, Y, u, noise, reference, constants, low32, high32, counts, reward,
                 terms, exact, obs):
        n, nx = X_next.shape
        shapes = {"X_next": (X_next, (n, nx), np.float64), "X_prev": (X_prev, (n, nx), np.float64),
                  "Y": (Y, (n, Y.shape[-1]), np.float64), "u": (u, (n,), np.float64),
                  "reference": (reference, (reference.shape[0], 3), np.float64),
                  "constants": (constants, (9,), np.float64), "low32": (low32, (8,), np.float32),
                  "high32": (high32, (8,), np.float32), "counts": (counts, (2, n), np.int64),
                  "reward": (reward, (n,), np.float64), "terms": (terms, (2, n), np.float64),
                  "exact": (exact, (n, 8), np.float64), "obs": (obs, (n, 8), np.float32)}
        if noise is not None:
            shapes["noise"] = (noise, (n, reference.shape[0], 5), np.float64)
        for name, (a, shape, dtype) in shapes.items():
            if a.shape != shape or a.dtype != dtype or not a.flags.c_contiguous:
                raise ValueError(f"PostStep: {name} is {a.dtype} {a.shape}: expected a C-contiguous {np.dtype(dtype)} "
                                 f"{shape}")
        self._keep = (X_next, X_prev, Y, u, noise, reference, constants, low32, high32, counts, reward, terms, exact,
                      obs)
        self.n_samples = reference.shape[0]
        self._args = _Args(n, nx, Y.shape[1], X_next.ctypes.data, X_prev.ctypes.data, Y.ctypes.data, u.ctypes.data,
                           None if noise is None else noise.ctypes.data, 0 if noise is None else noise.shape[1] * 5,
                           reference.ctypes.data, constants.ctypes.data, low32.ctypes.data, high32.ctypes.data,
                           counts.ctypes.data, reward.ctypes.data, terms.ctypes.data, exact.ctypes.data,
                           obs.ctypes.data)
        self._ref = ctypes.addressof(self._args)
        self._fn = fn

    def __call__(self, k: int) -> int:
        """The step to sample ``k`` (from ``k - 1``, ``1 <= k <= K``): the copies outside the envelope."""
        if not 1 <= k < self.n_samples:
            raise IndexError(f"sample {k} is outside 1..{self.n_samples - 1}")
        return self._fn(self._ref, k)

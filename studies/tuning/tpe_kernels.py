"""Optuna's TPE draw compiled: the same bits at a fraction of the CPU.

A multivariate TPE draw (60 trials, 16 parameters) is numpy on small arrays: a few hundred
calls per draw, most of its time call overhead, and two functions of
``optuna.samplers._tpe._truncnorm`` that call a Python function per element (``_log_ndtr``
through ``np.frompyfunc``, in every Newton step of the truncated normal's inverse CDF, and
``erf`` below 2000 elements, a list of ``math.erf``). This module computes the same operations
in C (``-ffp-contract=off``, no fast-math; libm's ``exp``, ``log``, ``log1p``, ``expm1``, ``erf``,
``erfc``, ``pow``, which are Python's ``math`` functions and, where checked, numpy's):

- :func:`log_ndtr` and :func:`erf`: the two scalar loops. :func:`compiled_truncnorm` puts them
  in place of Optuna's for the duration of a draw.
- :class:`CompiledMixture`: ``_MixtureOfProductDistribution.sample`` and ``.log_pdf`` (the
  acquisition function's two densities and the candidates' draw), element by element Optuna's
  operations in Optuna's order; the random draws (``choice``, ``rand``, ``uniform``), the
  categorical parameters and every reduction (the sums over parameters, the log-sum-exp over
  kernels) stay Optuna's own numpy lines, so the draws come from the same random stream and
  are summed in numpy's order. The Newton iteration stops, as Optuna's, when every element of
  the call has converged. Where Optuna's arrays reach 2000 elements (its ``erf`` changes
  method there) or a start value is NaN, Optuna's own functions compute that part.
- :func:`compiled_parzen_kernels`: the Parzen estimator's kernels of the unstepped numerical
  parameters (``_calculate_numerical_distributions``: logs, neighbour distances, end-point
  rule, clip, prior kernel), numpy's ``argsort`` ordering them between two compiled halves
  (its order of tied observations is numpy's alone), packed as :class:`CompiledMixture` reads them.

All are used only when the library was built (a C compiler, :func:`ocp_crane.codegen.compile_library`)
and, once per process, equal Optuna's own code bit for bit on a probe (:func:`check_against_optuna`,
:func:`check_mixture_against_optuna`): every branch and edge of the scalar functions; numpy's
``exp``, ``log``, ``log1p`` and ``expm1`` equal to libm's on contiguous and strided arrays (numpy
has its own SIMD versions on some CPUs: there the mixture and the kernels are left to Optuna); and whole mixtures
(log and linear parameters, categorical ones, bounds on the observations, 0 to 60 observations)
sampled and evaluated by both. An Optuna or numpy that computes anything else keeps its own
code. The trials are therefore those of the stock sampler (``tests/test_tuning.py`` checks a
study's trials with and without them).
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import threading
import warnings

import numpy as np

__all__ = ["compiled_truncnorm", "check_against_optuna", "check_mixture_against_optuna", "compiled_mixture",
           "compiled_parzen_kernels", "CompiledMixture", "log_ndtr", "erf"]

_SOURCE = r"""#include <math.h>
#include <stdint.h>
#include <float.h>

/* Constants as Optuna and numpy compute them (handed over from Python, not recomputed here):
   k[0] = 2**0.5, k[1] = 1 / 2**0.5, k[2] = _norm_pdf_logC, k[3] = _ndtri_exp_approx_C,
   k[4] = 0.5 * math.log(2 * math.pi), k[5] = numpy's NPY_LOGE2 (log 2). */

static double ndtr_single(double a, const double *k) {
    double x = a / k[0];
    if (x < -k[1]) return 0.5 * erfc(-x);
    if (x < k[1]) return 0.5 + 0.5 * erf(x);
    return 1.0 - 0.5 * erfc(x);
}

/* optuna _truncnorm._log_ndtr_single, the asymptotic series below -20 (and NaN) included */
static double log_ndtr1(double a, const double *k) {
    if (a > 6) return -ndtr_single(-a, k);
    if (a > -20) return log(ndtr_single(a, k));
    double a2 = pow(a, 2.0);
    double log_lhs = -0.5 * a2 - log(-a) - k[4];
    double last_total = 0.0, rhs = 1.0, numerator = 1.0, denom_factor = 1.0, denom_cons = 1 / a2;
    int sign = 1;
    int64_t i = 0;
    while (fabs(last_total - rhs) > DBL_EPSILON) {
        i++;
        last_total = rhs;
        sign = -sign;
        denom_factor *= denom_cons;
        numerator *= (double)(2 * i - 1);
        rhs += (double)sign * numerator * denom_factor;
    }
    return log_lhs + log(rhs);
}

/* optuna _truncnorm._ndtr (vector form: erf of libm, the branch below 2000 elements) */
static double ndtr_vec(double a, const double *k) { return 0.5 + 0.5 * erf(a / k[0]); }

static double log_diff(double p, double q) { return p + log1p(-exp(q - p)); }

/* optuna _truncnorm._log_gauss_mass, one element */
static double log_gauss_mass1(double a, double b, const double *k) {
    if (b <= 0) return log_diff(log_ndtr1(b, k), log_ndtr1(a, k));
    if (a > 0) return log_diff(log_ndtr1(-a, k), log_ndtr1(-b, k));
    return log1p(-ndtr_vec(a, k) - ndtr_vec(-b, k));
}

/* numpy's npy_logaddexp */
static double logaddexp(double x, double y, const double *k) {
    if (x == y) return x + k[5];
    double tmp = x - y;
    if (tmp > 0) return x + log1p(exp(-tmp));
    if (tmp <= 0) return y + log1p(exp(tmp));
    return tmp;
}

/* optuna _truncnorm._ndtri_exp on the n values y[idx[0..n)] (one call of Optuna's: the Newton
   steps stop when all of them have converged), written to x[idx[.]]. Returns -1 if a start
   value is NaN (Optuna's is then uninitialized memory), else 0. */
static int ndtri_exp_group(const double *y, const int64_t *idx, int64_t n, double *x, double *z,
                           const double *k) {
    for (int64_t j = 0; j < n; j++) {
        double v = y[idx[j]];
        double zz = v > -1e-2 ? log(-expm1(v)) : v;
        if (zz < -5) x[idx[j]] = -sqrt(-2.0 * (zz + k[2]));
        else if (zz >= -5) x[idx[j]] = -k[3] * log(expm1(-zz));
        else return -1;
        z[idx[j]] = zz;
    }
    for (int it = 0; it < 100; it++) {
        int all = 1;
        for (int64_t j = 0; j < n; j++) {
            int64_t i = idx[j];
            double xi = x[i];
            double lnx = log_ndtr1(xi, k);
            double lnp = -0.5 * (xi * xi) - k[2];
            double dx = (lnx - z[i]) * exp(lnx - lnp);
            xi -= dx;
            x[i] = xi;
            if (!(fabs(dx) < 1e-8 * fabs(xi))) all = 0;
        }
        if (all) break;
    }
    for (int64_t j = 0; j < n; j++) {
        int64_t i = idx[j];
        if (y[i] > -1e-2) x[i] *= -1;
    }
    return 0;
}

/* optuna _truncnorm.ppf(q, a, b) on n elements (any order), out written; work: 2 n doubles,
   iwork: n int64. Returns 0, or -1 (out unusable) where Optuna's would read uninitialized memory. */
static int ppf(const double *q, const double *a, const double *b, int64_t n, double *out,
               double *work, int64_t *iwork, const double *k) {
    double *y = work, *z = work + n;
    int64_t nl = 0;
    for (int64_t i = 0; i < n; i++) nl += a[i] < 0;
    int64_t *left = iwork, *right = iwork + nl, il = 0, ir = 0;
    for (int64_t i = 0; i < n; i++) {
        double lm = log_gauss_mass1(a[i], b[i], k);
        if (a[i] < 0) {
            y[i] = logaddexp(log_ndtr1(a[i], k), log(q[i]) + lm, k);
            left[il++] = i;
        } else {
            y[i] = logaddexp(log_ndtr1(-b[i], k), log1p(-q[i]) + lm, k);
            right[ir++] = i;
        }
    }
    if (il && ndtri_exp_group(y, left, il, out, z, k)) return -1;
    if (ir && ndtri_exp_group(y, right, ir, out, z, k)) return -1;
    for (int64_t j = 0; j < ir; j++) out[right[j]] = -out[right[j]];
    for (int64_t i = 0; i < n; i++) {
        if (q[i] == 0) out[i] = a[i];
        if (q[i] == 1) out[i] = b[i];
        if (a[i] == b[i]) out[i] = NAN;
    }
    return 0;
}

/* A mixture's numerical kernels, packed: mu (m, nk) row-major, sigma (m, nk), then per dimension
   j < m its adapted low, adapted high, 1.0 for a log dimension (else 0.0) and its column in
   the samples (a whole number): kern[2 m nk + 4 j + 0..3]. */
#define MU(j, r) kern[(j) * nk + (r)]
#define SIGMA(j, r) kern[m * nk + (j) * nk + (r)]
#define DIM(j, f) kern[2 * m * nk + 4 * (j) + (f)]

/* The numerical part of optuna _MixtureOfProductDistribution.sample after its random draws.
   ws: act (batch: the active kernels, whole numbers), q (m, batch: the uniform draws), ret
   (batch, ld: the samples; only the numerical columns are written), then 7 m batch doubles and
   m batch int64 of work. For dimension j and element s, with the kernel r = act[s]:
   a = (low_j - mu) / sigma, b = (high_j - mu) / sigma, ret[s, col_j] = ppf(q, a, b) * sigma + mu
   (its exp in a log dimension). Returns 0, or -1 with nothing written (where Optuna's would read
   uninitialized memory). */
int64_t mixture_sample(const double *kern, int64_t nk, int64_t m, double *ws, int64_t batch,
                       int64_t ld, const double *k) {
    int64_t n = m * batch;
    const double *act = ws, *q = ws + batch;
    double *ret = ws + batch + n, *a = ret + batch * ld, *b = a + n, *x = b + n, *scale = x + n,
           *loc = scale + n, *work = loc + n;
    int64_t *iwork = (int64_t *)(work + 2 * n);
    for (int64_t j = 0; j < m; j++)
        for (int64_t s = 0; s < batch; s++) {
            int64_t i = j * batch + s, r = (int64_t)act[s];
            loc[i] = MU(j, r);
            scale[i] = SIGMA(j, r);
            a[i] = (DIM(j, 0) - loc[i]) / scale[i];
            b[i] = (DIM(j, 1) - loc[i]) / scale[i];
        }
    if (ppf(q, a, b, n, x, work, iwork, k)) return -1;
    for (int64_t j = 0; j < m; j++) {
        int is_log = DIM(j, 2) != 0.0;
        int64_t col = (int64_t)DIM(j, 3);
        for (int64_t s = 0; s < batch; s++) {
            int64_t i = j * batch + s;
            double v = x[i] * scale[i] + loc[i];
            ret[s * ld + col] = is_log ? exp(v) : v;
        }
    }
    return 0;
}

/* The numerical terms of optuna _MixtureOfProductDistribution.log_pdf. ws: x (nc, ld: the
   samples), terms (nc, nk, m), then 6 nk m + nc m doubles of work. terms[c, r, j] =
   truncnorm.logpdf of x[c, col_j] (its log in a log dimension) under kernel r of dimension j,
   with a = (low_j - mu) / sigma, b = (high_j - mu) / sigma. The inner loop runs over the
   dimensions, contiguous in every array, so that it is vectorised (IEEE operations all). */
void mixture_log_pdf_terms(const double *kern, int64_t nk, int64_t m, double *ws, int64_t nc,
                           int64_t ld, const double *k) {
    int64_t n = nk * m;
    const double *x = ws;
    double *terms = ws + nc * ld, *a = terms + nc * n, *b = a + n, *lm = b + n, *ls = lm + n,
           *mu = ls + n, *sg = mu + n, *xs = sg + n;
    for (int64_t j = 0; j < m; j++)
        for (int64_t r = 0; r < nk; r++) {
            int64_t i = r * m + j;
            mu[i] = MU(j, r);
            sg[i] = SIGMA(j, r);
            a[i] = (DIM(j, 0) - mu[i]) / sg[i];
            b[i] = (DIM(j, 1) - mu[i]) / sg[i];
            lm[i] = log_gauss_mass1(a[i], b[i], k);
            ls[i] = log(sg[i]);
        }
    for (int64_t c = 0; c < nc; c++)
        for (int64_t j = 0; j < m; j++) {
            double xv = x[c * ld + (int64_t)DIM(j, 3)];
            xs[c * m + j] = DIM(j, 2) != 0.0 ? log(xv) : xv;
        }
    for (int64_t c = 0; c < nc; c++)
        for (int64_t r = 0; r < nk; r++) {
            const double *xc = xs + c * m, *ar = a + r * m, *br = b + r * m, *lr = lm + r * m, *sr = ls + r * m,
                         *mr = mu + r * m, *gr = sg + r * m;
            double *out = terms + (c * nk + r) * m;
            for (int64_t j = 0; j < m; j++) {
                double zz = (xc[j] - mr[j]) / gr[j];
                double t = -(zz * zz) / 2.0 - k[2] - lr[j] - sr[j];
                t = (zz < ar[j] || zz > br[j]) ? -INFINITY : t;
                out[j] = ar[j] == br[j] ? NAN : t;
            }
        }
}

/* optuna _ParzenEstimator._calculate_numerical_distributions for m unstepped parameters at
   once, in two halves around numpy's argsort (its order, ties included, is numpy's alone).
   obs: (m, n) the observations of each parameter; bounds: (m, 4) its low, high, 1.0 if log and
   its column in the search space. parzen_mus writes mu (m, n): the observations or their log,
   and lh (m, 2): low and high or their log. */
void parzen_mus(const double *obs, const double *bounds, int64_t m, int64_t n, double *mu, double *lh) {
    for (int64_t j = 0; j < m; j++) {
        int is_log = bounds[4 * j + 2] != 0.0;
        for (int64_t i = 0; i < n; i++) mu[j * n + i] = is_log ? log(obs[j * n + i]) : obs[j * n + i];
        lh[2 * j] = is_log ? log(bounds[4 * j]) : bounds[4 * j];
        lh[2 * j + 1] = is_log ? log(bounds[4 * j + 1]) : bounds[4 * j + 1];
    }
}

static double np_maximum(double a, double b) { return (a >= b || isnan(a)) ? a : b; }
static double np_clip(double x, double lo, double hi) {
    x = isnan(x) ? x : (x > lo ? x : lo);
    return isnan(x) ? x : (x < hi ? x : hi);
}

/* The second half: with order (m, n) numpy's argsort of each row of mu, each parameter's
   neighbour distances (the end-point rule unless endpoints), put back in observation order,
   clipped to [width / min(100, n + 2) (or eps without magic), width], the prior kernel
   (0.5 (low + high), width) appended: written to kern, CompiledMixture's layout (mu (m, n + 1),
   sigma (m, n + 1), then per parameter the distribution's adapted low and high, 1.0 if log, its
   column). work: n + 2 + n doubles. */
void parzen_kernels(const double *mu, const double *lh, const int64_t *order, int64_t m, int64_t n,
                    int64_t endpoints, int64_t magic, double eps, const double *bounds, double *kern,
                    double *work) {
    int64_t nk = n + 1;
    double *e = work, *ss = work + n + 2;
    for (int64_t j = 0; j < m; j++) {
        const double *mj = mu + j * n;
        const int64_t *oj = order + j * n;
        double low = lh[2 * j], high = lh[2 * j + 1];
        e[0] = low;
        e[n + 1] = high;
        for (int64_t i = 0; i < n; i++) e[i + 1] = mj[oj[i]];
        for (int64_t i = 0; i < n; i++) ss[i] = np_maximum(e[i + 1] - e[i], e[i + 2] - e[i + 1]);
        if (!endpoints && n + 2 >= 4) {
            ss[0] = e[2] - e[1];
            ss[n - 1] = e[n] - e[n - 1];
        }
        double width = high - low;
        double floor_ = magic ? width / fmin(100.0, 1.0 + (double)(n + 1)) : eps;
        double *mu_all = kern + j * nk, *sigma_all = kern + m * nk + j * nk;
        for (int64_t i = 0; i < n; i++) {
            mu_all[i] = mj[i];
            sigma_all[oj[i]] = np_clip(ss[i], floor_, width);
        }
        mu_all[n] = 0.5 * (low + high);
        sigma_all[n] = width;
    }
    for (int64_t j = 0; j < m; j++) {  /* low and high: lh is their log in a log dimension */
        double *d = kern + 2 * m * nk + 4 * j;
        d[0] = lh[2 * j];
        d[1] = lh[2 * j + 1];
        d[2] = bounds[4 * j + 2];
        d[3] = bounds[4 * j + 3];
    }
}

/* libm's exp, log, log1p and expm1 of x[0..n), written to out[0..4n) (numpy's are checked
   against them: the compiled mixture computes with libm's) */
void libm4(const double *x, double *out, int64_t n) {
    for (int64_t i = 0; i < n; i++) {
        out[i] = exp(x[i]);
        out[n + i] = log(x[i]);
        out[2 * n + i] = log1p(x[i]);
        out[3 * n + i] = expm1(x[i]);
    }
}

/* optuna _truncnorm._log_ndtr elementwise (the series below -20 included) */
void log_ndtr(const double *a, double *out, int64_t n, const double *k) {
    for (int64_t i = 0; i < n; i++) out[i] = log_ndtr1(a[i], k);
}

void erf_all(const double *x, double *out, int64_t n) {
    for (int64_t i = 0; i < n; i++) out[i] = erf(x[i]);
}
"""

_LOCK = threading.Lock()
_STATE: dict = {}  # "lib": _Library or None; "ok", "mixture_ok": probe results; "depth", "saved"
_ERF_LIST_BELOW = 2000  # optuna _erf.erf: a list of math.erf below this size, polynomials above


class _Library:
    """The compiled functions (ctypes) and the constants they are handed, built once per process."""

    def __init__(self, path: str) -> None:
        from optuna.samplers._tpe import _truncnorm

        dll = ctypes.CDLL(path)
        p, i = ctypes.c_void_p, ctypes.c_int64
        for name, res, args in (("log_ndtr", None, [p, p, i, p]), ("erf_all", None, [p, p, i]),
                                ("libm4", None, [p, p, i]), ("mixture_sample", i, [p, i, i, p, i, i, p]),
                                ("mixture_log_pdf_terms", None, [p, i, i, p, i, i, p]),
                                ("parzen_mus", None, [p, p, i, i, p, p]),
                                ("parzen_kernels", None, [p, p, p, i, i, i, i, ctypes.c_double, p, p, p])):
            f = getattr(dll, name)
            f.restype, f.argtypes = res, args
            setattr(self, name, f)
        # 2**0.5 and 1 / 2**0.5 as Python computes them, Optuna's two constants, the series'
        # 0.5 * log(2 pi), numpy's NPY_LOGE2 (its logaddexp of equal arguments)
        self.constants = np.array([2**0.5, 1 / 2**0.5, _truncnorm._norm_pdf_logC, _truncnorm._ndtri_exp_approx_C,
                                   0.5 * math.log(2 * math.pi), 0.693147180559945309417232121458176568])
        self.k = self.constants.ctypes.data


def _library():
    """The compiled functions, or None without a compiler (built once per process)."""
    with _LOCK:
        if "lib" not in _STATE:
            from ocp_crane.codegen import compile_library

            path = compile_library("tpe_kernels", _SOURCE, optimization="-O3", flags=("-fno-strict-aliasing",),
                                   fallback="Optuna's own TPE numerics")
            _STATE["lib"] = None if path is None else _Library(path)
        return _STATE["lib"]


def _optuna_functions():
    """Optuna's ``(_log_ndtr, erf)`` (its module-level originals)."""
    from optuna.samplers._tpe import _erf, _truncnorm

    return _STATE.get("saved", (_truncnorm._log_ndtr,))[0], _erf.erf


def log_ndtr(a) -> np.ndarray:
    """``log(Phi(a))`` elementwise as Optuna's ``_truncnorm._log_ndtr`` computes it (same bits).

    ``a``: array-like of floats, any shape; returns a float64 array of that shape.
    """
    lib = _library()
    x = np.ascontiguousarray(a, dtype=np.float64)
    out = np.empty_like(x)
    lib.log_ndtr(x.ctypes.data, out.ctypes.data, x.size, lib.k)
    return out


def erf(x) -> np.ndarray:
    """The error function as Optuna's ``_erf.erf`` computes it (same bits): libm's below 2000
    elements, Optuna's polynomials from there (its own function). ``x``: ndarray, any shape."""
    x = np.asarray(x)
    if x.size >= _ERF_LIST_BELOW:
        return _optuna_functions()[1](x)
    x64 = np.ascontiguousarray(x, dtype=np.float64)
    out = np.empty_like(x64)
    _library().erf_all(x64.ctypes.data, out.ctypes.data, x64.size)
    return out


def _same(p: np.ndarray, q: np.ndarray) -> bool:
    return p.shape == q.shape and p.dtype == q.dtype and np.array_equal(p.view(np.int64), q.view(np.int64))


def _probe() -> np.ndarray:
    """Arguments covering every branch of both functions and their edges (and NaN, +-inf, -0)."""
    s2, is2 = 2**0.5, 1 / 2**0.5
    edges = np.array([6.0, -20.0, is2 * s2, -is2 * s2, 0.0, -0.0, 2.0**-28, 0.84375,
                      1.25, 1 / 0.35, 1e-300, -1e-300, np.inf, -np.inf, np.nan, 37.5, -37.5, -1e3])
    near = np.concatenate([np.nextafter(edges[:10], np.inf), np.nextafter(edges[:10], -np.inf)])
    rng = np.random.default_rng(27)
    return np.concatenate([edges, near, np.linspace(-45, 45, 451), rng.normal(0, 4, 150),
                           rng.uniform(-1, 1, 100), -np.abs(rng.standard_cauchy(50))])


def check_against_optuna() -> bool:
    """Whether :func:`log_ndtr` and :func:`erf` equal the installed Optuna's functions bit for bit
    on :func:`_probe` (False without a compiler). Computed once per process."""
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
        stock_log_ndtr, stock_erf = stock
        a = _probe()
        grid = a[: a.size // 7 * 7].reshape(-1, 7)[:, 1:4]  # a strided view
        with warnings.catch_warnings(), np.errstate(all="ignore"):  # inf - inf in Optuna's series
            warnings.simplefilter("ignore", RuntimeWarning)
            ok = (_same(log_ndtr(a), stock_log_ndtr(a)) and _same(erf(a), stock_erf(a))
                  and _same(log_ndtr(grid), stock_log_ndtr(grid)))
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


class _Workspace(threading.local):
    """A thread's growing buffer for the compiled mixture's inputs, outputs and work (its address
    taken once per growth: ``ndarray.ctypes`` costs more than the small draws' arithmetic)."""

    def __init__(self) -> None:
        self.buffer, self.address = np.empty(0), 0

    def get(self, n: int):
        if self.buffer.size < n:
            self.buffer = np.empty(max(n, 2 * self.buffer.size, 4096))
            self.address = self.buffer.ctypes.data
        return self.buffer, self.address


_WORKSPACE = _Workspace()


class CompiledMixture:
    """Optuna's ``_MixtureOfProductDistribution`` (``weights``, ``distributions``) with ``sample``
    and ``log_pdf`` compiled: the same results to the bit (see the module docstring). Made by
    :func:`compiled_mixture`, which checks that it may be used.

    Parameters
    ----------
    mixture : optuna.samplers._tpe.probability_distributions._MixtureOfProductDistribution
        ``weights`` (nk,) and one batched distribution per parameter, none of them stepped.
    packed : ndarray, optional
        The numerical kernels already in the compiled layout (the m numerical parameters in the
        mixture's order, nk kernels): ``mu`` (m, nk) and ``sigma`` (m, nk) row-major, then per
        parameter its adapted low and high, 1.0 if log (else 0.0) and its column, (2 m nk + 4 m,)
        float64 (:func:`studies.tuning.schedule._numerical_kernels` makes them so). Default:
        packed here from ``mixture``.
    """

    def __init__(self, mixture, packed: np.ndarray | None = None) -> None:
        from optuna.samplers._tpe.probability_distributions import _BatchedCategoricalDistributions

        self.mixture, self.weights = mixture, mixture.weights
        self.n_params = len(mixture.distributions)
        self.categorical, self.columns, self.log_columns, numerical = [], [], [], []
        for i, d in enumerate(mixture.distributions):
            if isinstance(d, _BatchedCategoricalDistributions):
                self.categorical.append((i, d))
                continue
            numerical.append(d)
            self.columns.append(i)
            if d.is_log:
                self.log_columns.append(i)
        self.n_numerical = len(numerical)
        if packed is None:
            if any(d.step != 0.0 for d in numerical):
                raise ValueError("CompiledMixture: stepped parameters (int or step=) are Optuna's alone")
            dims = [(d.adapted_low, d.adapted_high, float(d.is_log), float(i)) for i, d in zip(self.columns, numerical)]
            packed = np.concatenate([np.ravel([d.mu for d in numerical]), np.ravel([d.sigma for d in numerical]),
                                     np.ravel(dims)]).astype(float) if numerical else np.empty(0)
        # the C side's layout: mu (m, nk), sigma (m, nk), then (low, high, log, column) per parameter
        self.kernels = packed
        self._lib = _library()
        self._address = packed.ctypes.data

    def _categorical_columns(self, rng, active_indices, ret) -> None:
        for i, d in self.categorical:  # Optuna's own lines
            active_weights = d.weights[active_indices, :]
            rnd_quantile = rng.rand(len(active_indices))
            cum_probs = np.cumsum(active_weights, axis=-1)
            assert np.isclose(cum_probs[:, -1], 1).all()
            cum_probs[:, -1] = 1  # Avoid numerical errors.
            ret[:, i] = np.sum(cum_probs < rnd_quantile[:, np.newaxis], axis=-1)

    def sample(self, rng: np.random.RandomState, batch_size: int) -> np.ndarray:
        """``batch_size`` draws, (batch_size, n_params), from ``rng`` as Optuna's ``sample`` draws them."""
        from optuna.samplers._tpe import _truncnorm

        nk, m, width = len(self.weights), self.n_numerical, self.n_params
        active_indices = rng.choice(nk, p=self.weights, size=batch_size)
        n = m * batch_size
        buffer, address = _WORKSPACE.get(batch_size * (1 + width) + 9 * n)
        ret = buffer[batch_size + n: batch_size + n + batch_size * width].reshape(batch_size, width)
        self._categorical_columns(rng, active_indices, ret)
        if m:
            q = rng.uniform(low=0, high=1, size=(m, batch_size))
            failed = n >= _ERF_LIST_BELOW  # Optuna's erf changes method: its own ppf
            if not failed:
                buffer[:batch_size] = active_indices
                buffer[batch_size: batch_size + n] = q.ravel()
                failed = self._lib.mixture_sample(self._address, nk, m, address, batch_size, width, self._lib.k) != 0
            if failed:  # Optuna's lines on the same draws
                numerical = [self.mixture.distributions[i] for i in self.columns]
                mus = np.asarray([d.mu[active_indices] for d in numerical])
                sigmas = np.asarray([d.sigma[active_indices] for d in numerical])
                lows = np.asarray([d.adapted_low for d in numerical])
                highs = np.asarray([d.adapted_high for d in numerical])
                ret[:, self.columns] = _truncnorm.rvs(a=(lows[:, np.newaxis] - mus) / sigmas,
                                                      b=(highs[:, np.newaxis] - mus) / sigmas, loc=mus,
                                                      scale=sigmas, random_state=_Replay(q)).T
                ret[:, self.log_columns] = np.exp(ret[:, self.log_columns])
        return ret.copy()

    def log_pdf(self, x: np.ndarray) -> np.ndarray:
        """The mixture's log density at ``x`` (n, n_params), (n,), as Optuna's ``log_pdf``."""
        nk, m, width = len(self.weights), self.n_numerical, self.n_params
        if nk * m >= _ERF_LIST_BELOW:  # Optuna's erf changes method: its own function
            return self.mixture.log_pdf(x)
        weighted_log_pdf = np.zeros((len(x), nk), dtype=np.float64)
        for i, d in self.categorical:  # Optuna's own lines
            xi = x[:, i, np.newaxis, np.newaxis].astype(np.int64)
            weighted_log_pdf += np.log(np.take_along_axis(d.weights[np.newaxis], xi, axis=-1))[..., 0]
        if m:
            nc = len(x)
            buffer, address = _WORKSPACE.get(nc * width + nc * nk * m + 6 * nk * m + nc * m)
            buffer[: nc * width].reshape(nc, width)[...] = x
            self._lib.mixture_log_pdf_terms(self._address, nk, m, address, nc, width, self._lib.k)
            weighted_log_pdf += buffer[nc * width: nc * width + nc * nk * m].reshape(nc, nk, m).sum(axis=-1)
        weighted_log_pdf += np.log(self.weights[np.newaxis])
        max_ = weighted_log_pdf.max(axis=1)
        # We need to avoid (-inf) - (-inf) when the probability is zero.
        max_[np.isneginf(max_)] = 0
        with np.errstate(divide="ignore"):  # Suppress warning in log(0).
            return np.log(np.exp(weighted_log_pdf - max_[:, None]).sum(axis=1)) + max_


class _Replay:
    """A random state that hands back draws already made (Optuna's ``rvs`` on the same uniforms)."""

    def __init__(self, q: np.ndarray) -> None:
        self._q = q

    def uniform(self, low, high, size):
        if (low, high) != (0, 1) or tuple(size) != self._q.shape:
            raise RuntimeError(f"_Replay: asked for uniform({low}, {high}, {size}), holds {self._q.shape}")
        return self._q


def compiled_mixture(mixture, packed: np.ndarray | None = None):
    """``mixture`` (Optuna's ``_MixtureOfProductDistribution``) as a :class:`CompiledMixture` (its
    kernels ``packed`` if given, see there), or None where Optuna's own must compute it: no
    compiler, a probe that differs (:func:`check_mixture_against_optuna`), or a stepped parameter."""
    from optuna.samplers._tpe.probability_distributions import _BatchedCategoricalDistributions

    if not check_mixture_against_optuna():
        return None
    if packed is None and any(d.step != 0.0 for d in mixture.distributions
                              if not isinstance(d, _BatchedCategoricalDistributions)):
        return None
    return CompiledMixture(mixture, packed)


def compiled_parzen_kernels(columns, distributions, indices, consider_endpoints: bool, consider_magic_clip: bool,
                            eps: float):
    """The kernels of unstepped numerical parameters as Optuna's
    ``_ParzenEstimator._calculate_numerical_distributions`` makes them one at a time (the same
    operations; numpy's ``argsort`` orders them), packed in :class:`CompiledMixture`'s layout:
    ``(mu (m, n + 1), sigma (m, n + 1), packed)``, the first two views of the last. None where
    Optuna's own must compute them (:func:`check_mixture_against_optuna` false: libm's ``log``
    is not numpy's here).

    ``columns``: m arrays of n observations (internal representation); ``distributions``: their
    ``FloatDistribution`` objects, none stepped; ``indices``: each parameter's column in the
    search space; the three Parzen-estimator settings as Optuna's parameters hold them."""
    if not check_mixture_against_optuna():
        return None
    return _parzen_kernels(columns, distributions, indices, consider_endpoints, consider_magic_clip, eps)


def _parzen_kernels(columns, distributions, indices, consider_endpoints, consider_magic_clip, eps):
    """:func:`compiled_parzen_kernels` without the check (the check's own probe calls it)."""
    lib = _library()
    m, n = len(distributions), len(columns[0])
    nk = n + 1
    buffer, address = _WORKSPACE.get(2 * m * n + 6 * m + 2 * n + 2)
    buffer[: m * n].reshape(m, n)[...] = columns
    at_bounds, at_mu = m * n, m * n + 4 * m
    at_lh = at_mu + m * n
    buffer[at_bounds: at_mu] = [v for d, i in zip(distributions, indices) for v in (d.low, d.high, float(d.log), i)]
    lib.parzen_mus(address, address + 8 * at_bounds, m, n, address + 8 * at_mu, address + 8 * at_lh)
    order = np.argsort(buffer[at_mu: at_lh].reshape(m, n), axis=1)  # numpy's order of each row (ties as Optuna's)
    packed = np.empty(2 * m * nk + 4 * m)
    lib.parzen_kernels(address + 8 * at_mu, address + 8 * at_lh, order.ctypes.data, m, n, int(consider_endpoints),
                       int(consider_magic_clip), eps, address + 8 * at_bounds, packed.ctypes.data,
                       address + 8 * (at_lh + 2 * m))
    return packed[: m * nk].reshape(m, nk), packed[m * nk: 2 * m * nk].reshape(m, nk), packed


def _probe_mixtures():
    """``(mixture, observations, search space, parameters)`` of Optuna's Parzen estimators (as the
    TPE sampler builds them) covering the compiled paths: log and linear parameters, a categorical
    one, observations on the bounds and tied, 0, 1, 7 and 60 observations, both end-point rules."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution
    from optuna.samplers._tpe.parzen_estimator import _ParzenEstimator, _ParzenEstimatorParameters
    from optuna.samplers._tpe.sampler import default_weights

    rng = np.random.default_rng(31)
    space = {"a": FloatDistribution(1e-3, 1e3, log=True), "b": FloatDistribution(-500.0, 0.0),
             "c": CategoricalDistribution([True, False, "x"]), "d": FloatDistribution(0.0, 4.0),
             "e": FloatDistribution(0.01, 1.0, log=True)}
    out = []
    for n, endpoints in ((0, False), (1, True), (7, False), (60, False), (60, True)):
        obs = {"a": np.exp(rng.uniform(np.log(1e-3), np.log(1e3), n)), "b": rng.uniform(-500, 0, n),
               "c": rng.integers(0, 3, n), "d": rng.uniform(0, 4, n), "e": np.exp(rng.uniform(np.log(0.01), 0, n))}
        if n > 3:
            obs["b"][:2], obs["d"][2], obs["a"][3] = 0.0, 0.0, 1e3  # on the bounds
            obs["e"][4:6] = obs["e"][1]  # ties
        sub = space if n != 7 else {k: space[k] for k in "abde"}
        parameters = _ParzenEstimatorParameters(1.0, True, endpoints, default_weights, True)
        out.append((_ParzenEstimator({k: obs[k] for k in sub}, sub, parameters)._mixture_distribution,
                    {k: obs[k] for k in sub}, sub, parameters))
    return out


def _numpy_is_libm() -> bool:
    """Whether numpy's exp, log, log1p and expm1 are libm's on this machine (contiguous and
    strided arrays, the ranges a draw meets)."""
    rng = np.random.default_rng(32)
    x = np.concatenate([rng.normal(0, 30, 1500), rng.uniform(-1e-3, 1e-3, 200), np.exp(rng.uniform(-50, 50, 300)),
                        [0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 709.0, -745.0]])
    out = np.empty(4 * x.size)
    _library().libm4(x.ctypes.data, out.ctypes.data, x.size)
    want = out.reshape(4, x.size)
    with np.errstate(all="ignore"):
        for j, f in enumerate((np.exp, np.log, np.log1p, np.expm1)):
            wide = np.repeat(x, 3)[1::3]  # the same values as a strided view
            if not (_same(f(x), want[j]) and _same(f(wide), want[j])):
                return False
    return True


def check_mixture_against_optuna() -> bool:
    """Whether :class:`CompiledMixture` and :func:`compiled_parzen_kernels` equal Optuna's code
    bit for bit (False without a compiler): :func:`check_against_optuna`, numpy's transcendental
    functions equal to libm's, the :func:`_probe_mixtures` sampled (the same seeds) and evaluated
    at the samples by both, and their numerical kernels built by both. Computed once per process."""
    with _LOCK:
        done = _STATE.get("mixture_ok")
    if done is not None:
        return done
    ok = False
    if check_against_optuna() and _numpy_is_libm():
        try:
            probes = _probe_mixtures()
        except (ImportError, AttributeError, TypeError):  # another Optuna: its own code runs
            probes = None
        if probes is not None:
            with compiled_truncnorm(), warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore", RuntimeWarning)
                ok = all(_probe_ok(seed, *probe) for seed, probe in enumerate(probes))
    with _LOCK:
        _STATE["mixture_ok"] = ok
    return ok


def _probe_ok(seed: int, mixture, observations: dict, space: dict, parameters) -> bool:
    """One probe of :func:`check_mixture_against_optuna`: draws, densities, kernels."""
    from optuna.distributions import CategoricalDistribution
    from optuna.samplers._tpe.parzen_estimator import EPS

    ours = CompiledMixture(mixture)
    want = mixture.sample(np.random.RandomState(seed), 24)
    if not (_same(ours.sample(np.random.RandomState(seed), 24), want)
            and _same(ours.log_pdf(want), mixture.log_pdf(want))):
        return False
    names = [p for p, d in space.items() if not isinstance(d, CategoricalDistribution)]
    if not len(next(iter(observations.values()))):
        return True
    index = {p: i for i, p in enumerate(space)}
    mu, sigma, _ = _parzen_kernels([observations[p] for p in names], [space[p] for p in names],
                                   [index[p] for p in names], parameters.consider_endpoints,
                                   parameters.consider_magic_clip, EPS)
    stock = [mixture.distributions[index[p]] for p in names]
    return all(_same(mu[j], d.mu) and _same(sigma[j], d.sigma) for j, d in enumerate(stock))

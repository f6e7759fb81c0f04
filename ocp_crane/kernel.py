"""The batched plant kernel: C generated from the symbolic substep, the runs innermost.

:class:`~ocp_crane.Plant` steps every batch through one compiled function generated here
from its CasADi substep (the same symbolic expression as :attr:`Plant.step_function
<ocp_crane.Plant.step_function>`, so the physics is written once). The generated code:

- **runs innermost.** Every scalar operation of the substep becomes one operation on a
  vector of ``LANES`` runs (GCC vector extensions), so the compiler emits SIMD across runs;
  a batch is processed ``LANES`` runs at a time, and the runs that do not fill a block go
  through a second copy of the same generated code on scalars. Each operation is one IEEE
  rounding in both copies, and the code is built with ``-ffp-contract=off`` (no FMA
  contraction, no reassociation): a run's bits do not depend on its position or its batch
  (docs/reproducibility.md; ``tests/test_kernel.py`` checks every position and size).
- **hoists what depends on the parameters only.** An instruction of the substep whose
  inputs are run-time parameters, matrix-exponential coefficients or constants is moved
  to a per-run set-up function, evaluated once per parameter set (:meth:`PlantKernel.constants`);
  the step reads its results. Same operations in the same order: the same bits.
- **evaluates the forcing once per distinct time.** The ``n`` substeps of a period sample
  the forcing at ``2 n + 1`` half-substep times; each sinusoid is evaluated at the first by
  ``sin``/``cos`` and carried to the others by the angle-addition recurrence (one rotation
  each, exact to a few ulps).
- **reads and writes numpy memory in place.** The arrays of a whole closed loop are bound
  once (:meth:`PlantKernel.bind`); a step is then one ``ctypes`` call with the sample index,
  no argument conversion. It also returns the outputs ``C x`` (the same fixed-order sum as
  :func:`ocp_crane.batched.matvec_rows`) and counts the runs that left the envelope or are
  not finite.
"""

from __future__ import annotations

import ctypes
import math

import casadi as ca
import numpy as np

from .codegen import compile_library

__all__ = ["PlantKernel", "BoundBatch", "kernel_source", "LANES"]

#: Runs per vector: four doubles fill an AVX2 register (two SSE2 registers without AVX2).
LANES = 4

# scalar C (per run, set-up) and vector C (per block of runs, step) for each CasADi operation
_BINARY = {ca.OP_ADD: "({a} + {b})", ca.OP_SUB: "({a} - {b})", ca.OP_MUL: "({a} * {b})",
           ca.OP_DIV: "({a} / {b})"}
_UNARY_SHARED = {ca.OP_NEG: "(-{a})", ca.OP_SQ: "({a} * {a})", ca.OP_TWICE: "({a} + {a})",
                 ca.OP_ASSIGN: "{a}"}
# libm functions: applied lane by lane in the step (the same scalar call for every run)
_LIBM_UNARY = {ca.OP_SQRT: "sqrt", ca.OP_EXP: "exp", ca.OP_LOG: "log", ca.OP_SIN: "sin",
               ca.OP_COS: "cos", ca.OP_TAN: "tan", ca.OP_TANH: "tanh", ca.OP_FABS: "fabs",
               ca.OP_FLOOR: "floor", ca.OP_CEIL: "ceil"}
_LIBM_BINARY = {ca.OP_POW: "pow", ca.OP_CONSTPOW: "pow", ca.OP_FMIN: "fmin", ca.OP_FMAX: "fmax",
                ca.OP_ATAN2: "atan2", ca.OP_COPYSIGN: "copysign"}


def _literal(value: float) -> str:
    """A C literal with exactly ``value``'s bits."""
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "INFINITY" if value > 0 else "(-INFINITY)"
    return float(value).hex()


def _split(substep: ca.Function, n_step_inputs: int):
    """Scalar set-up code, vector step code and the number of per-run constants.

    The inputs ``0..n_step_inputs-1`` of ``substep`` change at every step (state, input,
    forcing values); the others are per-run constants (parameters, coefficients). Every
    instruction is placed in the set-up when none of its inputs changes at every step.
    """
    names = ("x", "u", "ft", "fd", "p", "e")  # the C names of the substep's inputs
    slots: dict[int, tuple[str, str]] = {}  # work slot -> (kind, C expression)
    prep, step, exported, constants = [], [], {}, {}

    def as_step(w):
        kind, expr = slots[w]
        if kind == "step":
            return expr
        if kind == "const":  # from a table (a vector each in the vector code)
            return f"KCAT({constants.setdefault(expr, len(constants))})"
        if expr not in exported:  # a per-run constant the step reads: export it
            exported[expr] = len(exported)
            prep.append(f"  pc[{exported[expr]}] = {expr};")
        return f"KAT({exported[expr]})"

    outputs = {}
    for k in range(substep.n_instructions()):
        op = substep.instruction_id(k)
        ins, outs = substep.instruction_input(k), substep.instruction_output(k)
        if op == ca.OP_INPUT:
            i, nz = ins
            expr = f"{names[i]}[{nz}]" if names[i] != "u" else "u"
            slots[outs[0]] = ("step" if i < n_step_inputs else "prep", expr)
            continue
        if op == ca.OP_CONST:
            slots[outs[0]] = ("const", _literal(substep.instruction_constant(k)))
            continue
        if op == ca.OP_OUTPUT:
            outputs[(outs[0], outs[1])] = as_step(ins[0])
            continue
        args = list(ins[:2]) if op in _BINARY or op in _LIBM_BINARY else [ins[0]]
        kinds = [slots[w][0] for w in args]
        name = f"r{k}"
        if "step" not in kinds:  # parameters and constants only: computed once per run
            exprs = [slots[w][1] for w in args]
            prep.append(f"  const double {name} = {_expression(op, exprs)};")
            slots[outs[0]] = ("prep", name)
            continue
        exprs = [as_step(w) for w in args]
        step.append(f"  const VT {name} = {_expression(op, exprs)};")
        slots[outs[0]] = ("step", name)
    n_out = substep.nnz_out(0)
    step += [f"  x1[{i}] = {outputs[(0, i)]};" for i in range(n_out)]
    return "\n".join(prep), "\n".join(step), len(exported), list(constants)


def _expression(op, a):
    """C of one operation on arguments ``a``, through the macros the template defines for scalars and vectors."""
    if op in _BINARY:
        return _BINARY[op].format(a=a[0], b=a[1])
    if op in _UNARY_SHARED:
        return _UNARY_SHARED[op].format(a=a[0])
    if op == ca.OP_INV:
        return f"(ONEV / {a[0]})"
    if op == ca.OP_FABS:  # clear the sign bit: fabs, lane by lane, in one instruction
        return f"VABS({a[0]})"
    if op in _LIBM_UNARY:
        return f"LANES1({_LIBM_UNARY[op]}, {a[0]})"
    if op in _LIBM_BINARY:
        return f"LANES2({_LIBM_BINARY[op]}, {a[0]}, {a[1]})"
    raise NotImplementedError(f"the plant kernel has no translation of CasADi operation {op}")


_TEMPLATE = r"""
/* The batched plant kernel (ocp_crane.kernel): generated, do not edit. */
#define _GNU_SOURCE
#include <math.h>
#include <stdint.h>

#define LANES @LANES@
#define NX @NX@
#define NSIN @NSIN@
#define NCH (3 * NSIN + 1)
#define NP @NP@
#define NE @NE@
#define NPC @NPC@
#define NY @NY@

typedef double vd __attribute__((vector_size(8 * LANES)));
typedef double vdu __attribute__((vector_size(8 * LANES), aligned(8)));
typedef int64_t vi __attribute__((vector_size(8 * LANES)));

#define VC(c) ((vd){@BROADCAST@})
#define VCI(c) {@BROADCAST@}
static const vi ABS_MASK = VCI(INT64_MAX);
static const vd ONE = VCI(1.0);
static inline vd vabs(vd a) { return (vd)((vi)a & ABS_MASK); }  /* fabs: the sign bit cleared */
/* the substep's constants, one vector each, and as scalars; not const, so the compiler reads
   them as memory operands instead of broadcasting each from a scalar (fewer instructions: the
   substep is bound by their number); hidden: no indirection */
__attribute__((visibility("hidden"))) vd KC[@NKC@] = {@KC@};
__attribute__((visibility("hidden"))) double KC1[@NKC@] = {@KC1@};
#define lanes1(f, a) ({ vd a_ = (a), r_; for (int l = 0; l < LANES; l++) r_[l] = f(a_[l]); r_; })
#define lanes2(f, a, b) ({ vd a_ = (a), b_ = (b), r_; for (int l = 0; l < LANES; l++) r_[l] = f(a_[l], b_[l]); r_; })

/* the operations on scalars (the set-up and the one-run substep) */
#define VT double
#define KCAT(i) KC1[i]
#define VABS(a) fabs(a)
#define ONEV 1.0
#define LANES1(f, a) f(a)
#define LANES2(f, a, b) f(a, b)

/* per-run constants of one parameter set: p (NP,), e (NE,) -> pc (NPC,) */
static void constants_one(const double* p, const double* e, double* pc)
{
  (void)p; (void)e;
@PREP@
}

/* the same substep for one run (lane l of a block of constants): the same IEEE operations
   in the same order on scalars, so the same bits as any lane of the vector code */
#define KAT(j) K[(j) * LANES]
static void substep1(const double* restrict x, const double u, const double* restrict ft,
                     const double* restrict fd, const double* restrict K, double* restrict x1)
{
  (void)u; (void)ft; (void)fd; (void)K;
@STEP@
}
#undef VT
#undef KAT
#undef KCAT
#undef VABS
#undef ONEV
#undef LANES1
#undef LANES2

/* one substep for LANES runs: forcing values at the substep's start, middle and end */
#define VT vd
#define KAT(j) K[j]
#define KCAT(i) KC[i]
#define VABS(a) vabs(a)
#define ONEV ONE
#define LANES1(f, a) lanes1(f, a)
#define LANES2(f, a, b) lanes2(f, a, b)
static void substep(const vd* restrict x, const vd u, const vd* restrict ft,
                    const vd* restrict fd, const vdu* restrict K, vd* restrict x1)
{
  (void)u; (void)ft; (void)fd; (void)K;
@STEP@
}


int64_t @NAME@_n_constants(void) { return NPC; }
int64_t @NAME@_lanes(void) { return LANES; }

/* constants of n parameter sets: P (n, NP) and E (n, NE) row-major -> PC (n, NPC) */
void @NAME@_constants(int64_t n, const double* P, const double* E, double* PC)
{
  for (int64_t r = 0; r < n; r++) constants_one(P + r * NP, E + r * NE, PC + r * NPC);
}

/* the forcing of one run at the nt half-substep times t0 + j hh: F = sum_k a_k sin(w_k t + phi_k) + c */
static void forcing(const double* f, double t0, double hh, int nt, double* out)
{
  double acc[nt];
  for (int j = 0; j < nt; j++) acc[j] = 0.0;
  for (int k = 0; k < NSIN; k++) {
    const double a = f[k];
    if (a == 0.0) continue;  /* an empty slot contributes nothing (a NaN amplitude is kept) */
    const double w = 0x1.921fb54442d18p+2 * f[NSIN + k];  /* 2 pi f */
    double s, c, sd, cd;
    sincos(w * t0 + f[2 * NSIN + k], &s, &c);
    sincos(w * hh, &sd, &cd);
    for (int j = 0; j < nt; j++) {
      acc[j] = acc[j] + a * s;
      const double s1 = s * cd + c * sd;
      c = c * cd - s * sd;
      s = s1;
    }
  }
  for (int j = 0; j < nt; j++) out[j] = acc[j] + f[3 * NSIN];
}

/* one array of a bound batch: element (k, run, i) at base[k * sk + run * sr + i * si] */
typedef struct { double* base; int64_t sk, sr, si; } view;

typedef struct {
  int64_t n;           /* runs */
  int64_t ns;          /* substeps per period */
  double hh;           /* half substep [s] */
  view x, u, f, xo, y, d;  /* state in, input, forcing coefficients, state out, its outputs, the forces
                              at the period's start [F_trolley, F_dist] (base NULL: none) */
  const double* pc;    /* blocked per-run constants: block b at pc + b * spc, (NPC, LANES) */
  int64_t spc;         /* 0: one block shared by every run */
  const double* c;     /* output matrix (NY, NX), row-major */
  const double* lim;   /* envelope |x_i| <= lim[i] */
  int64_t first_bad;   /* out: first run out of the envelope or not finite, -1 if none */
} batch;

#define AT(v, k, r, i) ((v).base[(k) * (v).sk + (r) * (v).sr + (i) * (v).si])

/* store run r's new state; 1 if it is out of the envelope or not finite */
static int store(batch* b, int64_t k, int64_t r, const double* v)
{
  int bad = 0;
  for (int i = 0; i < NX; i++) {
    AT(b->xo, k, r, i) = v[i];
    bad |= !(fabs(v[i]) <= b->lim[i]);  /* NaN compares false */
  }
  if (bad && b->first_bad < 0) b->first_bad = r;
  return bad;
}

/* advance every run of the batch by one period from sample k (time t0); returns the number
   of runs whose new state is out of the envelope or not finite */
int64_t @NAME@_step(batch* b, int64_t k, double t0)
{
  int64_t n_bad = 0;
  const int ns = (int)b->ns, nt = 2 * ns + 1;
  b->first_bad = -1;
  const int64_t full = b->n - b->n % LANES;
  for (int64_t r0 = 0; r0 < full; r0 += LANES) {  /* whole blocks: the vector code */
    vd xa[NX], xb[NX], ft[nt], fd[nt], u;
    vd *xs = xa, *x1 = xb;
    for (int l = 0; l < LANES; l++) {
      const int64_t r = r0 + l;
      for (int i = 0; i < NX; i++) xs[i][l] = AT(b->x, k, r, i);
      u[l] = AT(b->u, k, r, 0);
      double tmp[nt];
      forcing(&AT(b->f, k, r, 0), t0, b->hh, nt, tmp);
      for (int j = 0; j < nt; j++) ft[j][l] = tmp[j];
      forcing(&AT(b->f, k, r, NCH), t0, b->hh, nt, tmp);
      for (int j = 0; j < nt; j++) fd[j][l] = tmp[j];
      if (b->d.base) { AT(b->d, k, r, 0) = ft[0][l]; AT(b->d, k, r, 1) = tmp[0]; }
    }
    const vdu* K = (const vdu*)(b->pc + (r0 / LANES) * b->spc);
    for (int s = 0; s < ns; s++) {
      substep(xs, u, ft + 2 * s, fd + 2 * s, K, x1);
      vd* t = xs; xs = x1; x1 = t;
    }
    for (int l = 0; l < LANES; l++) {
      double v[NX];
      for (int i = 0; i < NX; i++) v[i] = xs[i][l];
      n_bad += store(b, k, r0 + l, v);
    }
    if (b->y.base) {  /* y_i = ((x_0 c_i0 + x_1 c_i1) + ...): matvec_rows's order */
      for (int i = 0; i < NY; i++) {
        vd acc = xs[0] * VC(b->c[i * NX]);
        for (int j = 1; j < NX; j++) { const vd t = xs[j] * VC(b->c[i * NX + j]); acc = acc + t; }
        for (int l = 0; l < LANES; l++) AT(b->y, k, r0 + l, i) = acc[l];
      }
    }
  }
  for (int64_t r = full; r < b->n; r++) {  /* the rest one by one: the scalar code */
    double xa[NX], xb[NX], ft[nt], fd[nt];
    double *xs = xa, *x1 = xb;
    for (int i = 0; i < NX; i++) xs[i] = AT(b->x, k, r, i);
    const double u = AT(b->u, k, r, 0);
    forcing(&AT(b->f, k, r, 0), t0, b->hh, nt, ft);
    forcing(&AT(b->f, k, r, NCH), t0, b->hh, nt, fd);
    if (b->d.base) { AT(b->d, k, r, 0) = ft[0]; AT(b->d, k, r, 1) = fd[0]; }
    const double* K = b->pc + (r / LANES) * b->spc + r % LANES;
    for (int s = 0; s < ns; s++) {
      substep1(xs, u, ft + 2 * s, fd + 2 * s, K, x1);
      double* t = xs; xs = x1; x1 = t;
    }
    n_bad += store(b, k, r, xs);
    if (b->y.base) {  /* the same sums on scalars */
      for (int i = 0; i < NY; i++) {
        double acc = xs[0] * b->c[i * NX];
        for (int j = 1; j < NX; j++) { const double t = xs[j] * b->c[i * NX + j]; acc = acc + t; }
        AT(b->y, k, r, i) = acc;
      }
    }
  }
  return n_bad;
}
"""


def kernel_source(substep: ca.Function, *, name: str, n_sines: int, n_outputs: int,
                  lanes: int = LANES) -> tuple[str, int]:
    """C source of the kernel for a substep function.

    Parameters
    ----------
    substep : casadi.Function
        ``x1 = substep(x, u, F_trolley, F_dist, p, coefficients)`` (SX): state (nx,), input,
        the forcing values (3,) at the substep's start, middle and end, run-time parameters
        and the integrator's per-run coefficients (:meth:`ocp_crane.Plant.substep_function`).
    name : str
        Prefix of the C symbols.
    n_sines : int
        Sinusoid slots per forcing channel.
    n_outputs : int
        Rows of the output matrix.
    lanes : int
        Runs per vector.

    Returns
    -------
    source : str
    n_constants : int
        Per-run constants the step reads.
    """
    ins = substep.sx_in()
    substep = ca.Function(substep.name(), ins, [ca.cse(substep(*ins))])  # shared subexpressions once
    prep, step, n_pc, consts = _split(substep, 4)
    values = {"LANES": lanes, "NX": substep.nnz_in(0), "NSIN": n_sines, "NP": substep.nnz_in(4),
              "NE": max(1, substep.nnz_in(5)), "NPC": max(1, n_pc), "NY": n_outputs, "NAME": name,
              "PREP": prep, "STEP": step, "BROADCAST": ", ".join(["(c)"] * lanes),
              "NKC": max(1, len(consts)), "KC": ", ".join(f"VCI({c})" for c in consts) or "VCI(0.0)",
              "KC1": ", ".join(consts) or "0.0"}
    src = _TEMPLATE
    for key, val in values.items():
        src = src.replace(f"@{key}@", str(val))
    return src, n_pc


def _cpu_flags() -> tuple[str, ...]:
    """``-mavx2`` where the CPU has AVX2: the same IEEE operations on 4-double registers."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # pragma: no cover - another numpy layout: the portable build
        return ()
    return ("-mavx2",) if features.get("AVX2") else ()


class _View(ctypes.Structure):
    _fields_ = [("base", ctypes.c_void_p), ("sk", ctypes.c_int64), ("sr", ctypes.c_int64),
                ("si", ctypes.c_int64)]


class _Batch(ctypes.Structure):
    _fields_ = [("n", ctypes.c_int64), ("ns", ctypes.c_int64), ("hh", ctypes.c_double), ("x", _View),
                ("u", _View), ("f", _View), ("xo", _View), ("y", _View), ("d", _View), ("pc", ctypes.c_void_p),
                ("spc", ctypes.c_int64), ("c", ctypes.c_void_p), ("lim", ctypes.c_void_p),
                ("first_bad", ctypes.c_int64)]


def _view(arr: np.ndarray | None, ndim: int, what: str) -> _View:
    """The kernel's view of ``arr`` (float64; sample, run and component axes)."""
    if arr is None:
        return _View(None, 0, 0, 0)
    if not isinstance(arr, np.ndarray) or arr.dtype != np.float64 or arr.ndim != ndim:
        raise ValueError(f"{what}: expected a float64 array with {ndim} axes, got "
                         f"{getattr(arr, 'dtype', type(arr).__name__)} {np.shape(arr)}")
    if any(s % 8 for s in arr.strides):
        raise ValueError(f"{what}: strides {arr.strides} are not whole float64 elements")
    strides = [s // 8 for s in arr.strides] + [0] * (3 - ndim)
    return _View(arr.ctypes.data, *strides)


class PlantKernel:
    """The compiled kernel of one plant structure (see the module docstring).

    Parameters
    ----------
    substep : casadi.Function
        The substep (:func:`kernel_source`).
    n_sines : int
        Sinusoid slots per forcing channel.
    n_outputs : int
        Rows of the output matrix.

    Raises
    ------
    RuntimeError
        No C compiler, or the generated code does not compile.
    """

    def __init__(self, substep: ca.Function, *, n_sines: int, n_outputs: int):
        self.nx = substep.nnz_in(0)
        self.n_params = substep.nnz_in(4)
        self.n_coefficients = substep.nnz_in(5)
        self.n_forcing = 2 * (3 * n_sines + 1)
        self.n_outputs = n_outputs
        name = substep.name()
        source, n_constants = kernel_source(substep, name=name, n_sines=n_sines, n_outputs=n_outputs)
        self.n_constants = max(1, n_constants)
        # -O1: the straight-line vector code compiles 8x faster than with -O3 and runs faster
        path = compile_library(name, source, optimization="-O1", flags=_cpu_flags(), fallback="the CasADi VM")
        if path is None:
            raise RuntimeError("the plant kernel could not be compiled")
        lib = ctypes.CDLL(path)
        self._step = getattr(lib, f"{name}_step")
        self._step.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_double]
        self._step.restype = ctypes.c_int64
        self._constants = getattr(lib, f"{name}_constants")
        self._constants.argtypes = [ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        self._constants.restype = None
        self.lanes = int(getattr(lib, f"{name}_lanes")())
        if getattr(lib, f"{name}_n_constants")() != self.n_constants:
            raise RuntimeError("the plant kernel library does not match its source")
        self._lib = lib

    def constants(self, P: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
        """Per-run constants of parameter sets ``P`` (n, n_p) and their integrator coefficients (n, n_co).

        Returns
        -------
        ndarray, shape (n, n_constants)
        """
        P = np.ascontiguousarray(P, dtype=float)
        co = np.ascontiguousarray(coefficients, dtype=float).reshape(len(P), -1)
        if P.shape[1] != self.n_params or co.shape[1] != self.n_coefficients:
            raise ValueError(f"constants: P {P.shape} and coefficients {co.shape} do not fit "
                             f"({self.n_params}, {self.n_coefficients} per run)")
        out = np.empty((len(P), self.n_constants))
        self._constants(len(P), P.ctypes.data, co.ctypes.data, out.ctypes.data)
        return out

    def blocked(self, rows: np.ndarray) -> np.ndarray:
        """Constants ``rows`` (n, n_constants) laid out for the step: (n_blocks, n_constants, lanes),
        blocks of ``lanes`` runs, the last one padded with its first run."""
        n, L = len(rows), self.lanes
        nb = -(-n // L)
        idx = np.arange(nb * L)
        idx = np.where(idx < n, idx, (idx // L) * L)
        return np.ascontiguousarray(rows[idx].reshape(nb, L, -1).transpose(0, 2, 1))

    def bind(self, n: int, blocked: np.ndarray, *, x, u, forcing, out, outputs=None, forces=None, substeps: int,
             h: float, output_matrix: np.ndarray, limits: np.ndarray) -> "BoundBatch":
        """Bind the arrays of ``n`` runs (:meth:`ocp_crane.Plant.bind`).

        ``blocked`` is :meth:`blocked` of the runs' constants, or of one run's for every run
        (one block, shared); ``substeps`` and ``h`` [s] the period's substeps; the outputs are
        ``output_matrix @ x`` (ny, nx) and a run is bad when ``|x_i| > limits[i]`` or not finite.
        """
        return BoundBatch(self, n, blocked, x=x, u=u, forcing=forcing, out=out, outputs=outputs, forces=forces,
                          substeps=substeps, h=h, output_matrix=output_matrix, limits=limits)


class BoundBatch:
    """Arrays bound to the kernel: :meth:`step` advances sample ``k`` with no conversion."""

    def __init__(self, kernel: PlantKernel, n: int, blocked, *, x, u, forcing, out, outputs, forces, substeps, h,
                 output_matrix, limits):
        nx, nf = kernel.nx, kernel.n_forcing
        C = np.ascontiguousarray(output_matrix, dtype=float)
        lim = np.ascontiguousarray(limits, dtype=float)
        if C.shape != (kernel.n_outputs, nx) or lim.shape != (nx,):
            raise ValueError(f"output matrix {C.shape} and limits {lim.shape}: expected "
                             f"({kernel.n_outputs}, {nx}) and ({nx},)")
        for arr, name, width in ((x, "x", nx), (out, "out", nx), (forcing, "forcing", nf),
                                 (outputs, "outputs", kernel.n_outputs), (forces, "forces", 2)):
            if arr is not None and (np.ndim(arr) != 3 or arr.shape[1:] != (n, width)):
                raise ValueError(f"{name} has shape {np.shape(arr)}: expected (n_k, {n}, {width})")
        if np.ndim(u) != 2 or u.shape[1] != n:
            raise ValueError(f"u has shape {np.shape(u)}: expected (n_k, {n})")
        uv = _view(u, 2, "u")
        self._kernel, self.n = kernel, n
        # the samples every bound array holds: the C code does not check k
        self.n_samples = min(a.shape[0] for a in (x, u, forcing, out, outputs, forces) if a is not None)
        self._keep = (x, u, forcing, out, outputs, forces, C, lim)  # the memory the kernel points into
        self._args = _Batch(n, int(substeps), float(h) / 2, _view(x, 3, "x"), _View(uv.base, uv.sk, uv.sr, 0),
                            _view(forcing, 3, "forcing"), _view(out, 3, "out"), _view(outputs, 3, "outputs"),
                            _view(forces, 3, "forces"), None, 0, C.ctypes.data, lim.ctypes.data, -1)
        self._blocked = None
        self.use(blocked)
        self._ref = ctypes.addressof(self._args)
        self._call = kernel._step

    def use(self, blocked: np.ndarray) -> None:
        """Step with other per-run constants (:meth:`PlantKernel.blocked`, same runs)."""
        if blocked is self._blocked:
            return
        k, L = self._kernel, self._kernel.lanes
        nb = -(-self.n // L)
        if (not isinstance(blocked, np.ndarray) or blocked.dtype != np.float64 or not blocked.flags.c_contiguous
                or blocked.ndim != 3 or blocked.shape[1:] != (k.n_constants, L) or blocked.shape[0] not in (1, nb)):
            raise ValueError(f"constants have shape {np.shape(blocked)}: expected a C-contiguous float64 array "
                             f"(1 or {nb}, {k.n_constants}, {L})")
        self._args.pc = blocked.ctypes.data
        self._args.spc = 0 if blocked.shape[0] == 1 else k.n_constants * L
        self._blocked = blocked

    def step(self, k: int, t0: float) -> int:
        """Advance every run from sample ``k`` (start time ``t0`` [s]); the number of runs whose
        new state is out of the envelope or not finite (:attr:`first_bad` is the first)."""
        if not 0 <= k < self.n_samples:
            raise IndexError(f"sample {k} is outside the bound arrays (0..{self.n_samples - 1})")
        return self._call(self._ref, k, t0)

    @property
    def first_bad(self) -> int:
        """The first run found out of the envelope by the last :meth:`step` (-1: none)."""
        return self._args.first_bad

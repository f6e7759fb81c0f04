"""Products over a batch of runs whose bits do not depend on the batch.

A run's numbers must be the same alone and at any position in any batch (docs/reproducibility.md).
A BLAS product (``X @ M.T``, ``einsum``) does not promise that: its kernels split the rows
into blocks whose size depends on the batch and round each block in its own order (seen:
a run in a batch of 3 differs from the run alone by 1e-18 to 1e-12). The products here are
written as a fixed sequence of elementwise multiplications and additions, accumulated over
the contracted index in increasing order. Each elementwise operation is one IEEE-754
rounding, the same at every position of the array and on every CPU, so a row's result is
fixed by that row alone: bit for bit across batch sizes, positions, thread counts, SIMD
kernels and BLAS builds.

The cost is one multiply and one add per contracted index, each over the whole batch: for
the small matrices of a controller or the output map (n <= ~20) a few microseconds.
"""

from __future__ import annotations

import numpy as np

__all__ = ["matvec_rows", "dot_rows"]


def matvec_rows(X, M, out=None) -> np.ndarray:
    """``Y[b] = M @ X[b]`` for every row ``b``, accumulated over ``j = 0..n-1`` in order.

    Parameters
    ----------
    X : array_like, shape (B, n)
        One vector per run.
    M : array_like, shape (m, n)
        The matrix, the same for every run.
    out : ndarray, shape (B, m), optional
        Where to write the result (must not overlap ``X``).

    Returns
    -------
    ndarray, shape (B, m)
        ``sum_j X[b, j] * M[i, j]``: ``(...((X[b,0] M[i,0] + X[b,1] M[i,1]) + X[b,2] M[i,2]) ...)``,
        each product and each sum rounded once; a row's bits depend on that row only.

    Examples
    --------
    >>> import numpy as np
    >>> X = np.array([[1.0, 2.0], [3.0, 4.0]])
    >>> matvec_rows(X, np.array([[1.0, 1.0], [0.0, 2.0]]))
    array([[3., 4.],
           [7., 8.]])
    """
    X = np.asarray(X, dtype=float)
    M = np.asarray(M, dtype=float)
    if X.ndim != 2 or M.ndim != 2 or X.shape[1] != M.shape[1]:
        raise ValueError(f"matvec_rows: X has shape {X.shape} and M {M.shape}: expected (B, n) and (m, n)")
    B, n = X.shape
    if out is None:
        out = np.empty((B, M.shape[0]))
    if n == 0:
        out[...] = 0.0
        return out
    np.multiply(X[:, :1], M[:, 0], out=out)
    term = np.empty_like(out)
    for j in range(1, n):
        np.multiply(X[:, j:j + 1], M[:, j], out=term)
        np.add(out, term, out=out)
    return out


def dot_rows(X, Y) -> np.ndarray:
    """``sum_j X[b, j] * Y[b, j]`` for every row ``b``, accumulated over ``j`` in order.

    Parameters
    ----------
    X : array_like, shape (B, n)
    Y : array_like, shape (B, n) or (n,)
        Per-run vectors, or one vector for every run.

    Returns
    -------
    ndarray, shape (B,)
        Each row's bits depend on that row only (see :func:`matvec_rows`).
    """
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if X.ndim != 2 or Y.shape not in (X.shape, X.shape[1:]):
        raise ValueError(f"dot_rows: X has shape {X.shape} and Y {Y.shape}: expected (B, n) and (B, n) or (n,)")
    B, n = X.shape
    Y2 = Y if Y.ndim == 2 else np.broadcast_to(Y, X.shape)
    if n == 0:
        return np.zeros(B)
    out = X[:, 0] * Y2[:, 0]
    for j in range(1, n):
        out += X[:, j] * Y2[:, j]
    return out

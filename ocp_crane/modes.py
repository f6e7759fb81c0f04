"""Clamped-free (cantilever) Euler-Bernoulli mode shapes, cancellation-free.

The shapes are ``phi_i(y) = cosh b y - cos b y - sigma_i (sinh b y - sin b y)`` with
``b = beta_i`` and ``sigma_i = (cosh bL + cos bL) / (sinh bL + sin bL)``. Written that way,
``cosh - sigma sinh`` loses all its digits once ``bL`` exceeds ~20. We evaluate instead

    cosh z - sigma sinh z = exp(-z) + (1 - sigma) sinh z,
    sinh z - sigma cosh z = -exp(-z) + (1 - sigma) cosh z,

with ``1 - sigma = (sin bL - cos bL - exp(-bL)) / (sinh bL + sin bL)`` and the ratios
``sinh z / (sinh bL + sin bL)`` computed from ``exp(z - bL)``: every term is O(1).
With this normalisation ``int_0^L phi_i phi_j dy = L delta_ij`` and ``phi_i(L) = +-2``.
Why clamped-free and why this basis: docs/decisions.md#boundary-conditions and
docs/decisions.md#modal-discretization.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.optimize import brentq

__all__ = ["cantilever_roots", "CantileverModes"]


@functools.lru_cache(maxsize=None)
def _roots(n: int) -> tuple[float, ...]:
    # 1 + cos x cosh x = 0  <=>  cos x + 1/cosh x = 0 (no overflow); one root per
    # interval around (2i-1) pi / 2.
    g = lambda x: math.cos(x) + 1.0 / math.cosh(x)
    out = []
    for i in range(1, n + 1):
        c = (2 * i - 1) * math.pi / 2
        out.append(brentq(g, c - 1.0 if i == 1 else c - 0.5, c + 0.5, xtol=1e-15, rtol=1e-15))
    return tuple(out)


def cantilever_roots(n: int) -> np.ndarray:
    """The first ``n`` roots ``beta_i L`` of ``1 + cos(bL) cosh(bL) = 0`` [-].

    Examples
    --------
    >>> np.round(cantilever_roots(3), 6)
    array([1.875104, 4.694091, 7.854757])
    """
    if n < 1:
        raise ValueError(f"n = {n} is not allowed: must be >= 1")
    return np.array(_roots(int(n)))


class CantileverModes:
    """The first ``n`` clamped-free modes of a beam of length ``L``.

    Parameters
    ----------
    n : int
        Number of modes.
    L : float
        Beam length [m].

    Attributes
    ----------
    betaL : ndarray, shape (n,)
        Roots ``beta_i L`` [-].
    beta : ndarray, shape (n,)
        Wave numbers ``beta_i`` [1/m].
    sigma : ndarray, shape (n,)
        Mode-shape coefficients ``sigma_i`` [-].
    """

    def __init__(self, n: int, L: float):
        self.n = int(n)
        self.L = float(L)
        self.betaL = cantilever_roots(self.n)
        self.beta = self.betaL / self.L
        bl = self.betaL
        e = np.exp(-bl)
        # denominators scaled by 2 exp(-bL):  (sinh bL + sin bL) * 2 exp(-bL)
        self._den = 1.0 - e**2 + 2.0 * np.sin(bl) * e
        self._one_minus_sigma_num = np.sin(bl) - np.cos(bl) - e  # times 1/(sinh bL + sin bL)
        self.sigma = 1.0 - self._one_minus_sigma_num * 2.0 * e / self._den

    def _hyperbolic(self, y):
        """(cosh z - sigma sinh z, sinh z - sigma cosh z) at z = beta y, shape (len(y), n)."""
        z = np.multiply.outer(np.asarray(y, dtype=float), self.beta)
        bl = self.betaL
        ez = np.exp(-z)
        up = np.exp(z - bl)  # exp(z - bL) <= 1 on [0, L]
        dn = np.exp(-z - bl)
        sinh_ratio = (up - dn) / self._den  # sinh z / (sinh bL + sin bL)
        cosh_ratio = (up + dn) / self._den
        h0 = ez + self._one_minus_sigma_num * sinh_ratio
        h1 = -ez + self._one_minus_sigma_num * cosh_ratio
        return z, h0, h1

    def shape(self, y, derivative: int = 0) -> np.ndarray:
        """Mode shapes or their ``y``-derivatives at points ``y``.

        Parameters
        ----------
        y : array_like, shape (m,)
            Positions along the load [m], ``0 <= y <= L``.
        derivative : {0, 1, 2, 3}
            Order of the derivative in ``y``.

        Returns
        -------
        ndarray, shape (m, n)
            ``d^k phi_i / dy^k`` at each point [1/m^k].
        """
        z, h0, h1 = self._hyperbolic(np.atleast_1d(y))
        s, c = np.sin(z), np.cos(z)
        sg = self.sigma
        if derivative == 0:
            out = h0 - c + sg * s
        elif derivative == 1:
            out = self.beta * (h1 + s + sg * c)
        elif derivative == 2:
            out = self.beta**2 * (h0 + c - sg * s)
        elif derivative == 3:
            out = self.beta**3 * (h1 - s - sg * c)
        else:
            raise ValueError(f"derivative = {derivative} is not allowed: must be 0, 1, 2 or 3")
        return out

    @property
    def coupling(self) -> np.ndarray:
        """Closed-form coupling integrals ``b_i = int_0^L phi_i dy = 2 sigma_i / beta_i`` [m]."""
        return 2.0 * self.sigma / self.beta

    @property
    def stiffness(self) -> np.ndarray:
        """Modal stiffness per unit ``EI``: ``int phi_i'' phi_j'' dy = beta_i^4 L delta_ij`` [1/m^3]."""
        return self.beta**4 * self.L

    def quadrature(self, n_points: int):
        """Gauss-Legendre nodes and weights on ``[0, L]``.

        Returns
        -------
        y : ndarray, shape (n_points,)
            Nodes [m].
        weights : ndarray, shape (n_points,)
            Weights [m]; they sum to ``L``.
        """
        xi, wi = np.polynomial.legendre.leggauss(int(n_points))
        return 0.5 * self.L * (xi + 1.0), 0.5 * self.L * wi

"""The one contract every controller follows.

A controller is batch-first: it steps ``B`` independent runs at once (one run is a batch
of one). At each sample it maps a measurement and a reference to an input::

    controller.reset(seed=7, batch_size=B)
    u, info = controller.step(t, y, r)

=========  ============  =====================================================
argument   shape         content
=========  ============  =====================================================
``t``      scalar        sample time [s]
``y``      (B, 5)        ``x`` [m], ``x'`` [m/s], ``w(L)`` [m], ``w_t(L)`` [m/s],
                         ``w_y(L)`` [-] (:data:`ocp_crane.MEASUREMENT_LABELS`)
``r``      (B, 3)        ``x_d`` [m], ``x_d'`` [m/s], ``x_d''`` [m/s^2]
``u``      (B,)          input [N], clipped to ``[u_min, u_max]``
``info``   dict          internal signals, each (B,); ``compute_time`` [s] of the
                         whole batch step (float); ``u_raw`` (B,) before clipping
=========  ============  =====================================================

A controller never holds the plant: model-based controllers get their own design model
(a :class:`~ocp_crane.CraneParams` that may differ from the plant's).
"""

from __future__ import annotations

import abc
import time
from typing import ClassVar, Sequence

import numpy as np

__all__ = ["Controller", "ControllerError", "N_MEASUREMENTS", "N_REFERENCE"]

N_MEASUREMENTS = 5
N_REFERENCE = 3


class ControllerError(ValueError):
    """A controller computed a non-finite value, or was called wrongly."""


class Controller(abc.ABC):
    """Base class: input validation, clipping, finiteness checks, timing, seeding.

    Subclasses implement :meth:`_reset` and :meth:`_step`, and list the names of the
    signals their ``_step`` returns in :attr:`signal_names`.

    Parameters
    ----------
    dt : float
        Sample period [s].
    u_min, u_max : float
        Input bounds [N].
    """

    #: Short name used in tables and on the command line.
    name: ClassVar[str] = "controller"
    #: Names of the internal signals returned in ``info`` at every step.
    signal_names: ClassVar[tuple[str, ...]] = ()

    def __init__(self, *, dt: float = 0.1, u_min: float = -200.0, u_max: float = 200.0):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} is not allowed: must be finite and > 0")
        if not (np.isfinite(u_min) and np.isfinite(u_max) and u_min < u_max):
            raise ValueError(f"u_min, u_max = {u_min!r}, {u_max!r} are not allowed: need finite u_min < u_max")
        self.dt = float(dt)
        self.u_min = float(u_min)
        self.u_max = float(u_max)
        self.batch_size_ = None
        self.k_ = 0
        self.nonfinite_: dict[int, str] = {}

    # -- the contract -------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int] | None = None, batch_size: int | None = None) -> None:
        """Restore the exact initial state (integrators, adaptive gains, weights, filters).

        Parameters
        ----------
        seed : int or sequence of int, optional
            One seed for every run, or one per run (then ``batch_size`` defaults to its length).
        batch_size : int, optional
            Number of runs ``B`` (default 1, or ``len(seed)``).
        """
        if seed is not None and not np.isscalar(seed):
            seeds = [int(s) for s in seed]
            if batch_size is None:
                batch_size = len(seeds)
            if len(seeds) != batch_size:
                raise ValueError(f"seed has {len(seeds)} entries but batch_size = {batch_size}")
        else:
            batch_size = 1 if batch_size is None else batch_size
            seeds = [seed] * batch_size
        if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
            raise ValueError(f"batch_size = {batch_size!r} is not allowed: must be an integer >= 1")
        self.batch_size_ = int(batch_size)
        self.k_ = 0
        self._reset([np.random.default_rng(s) for s in seeds])

    def step(self, t: float, y, r, *, check: bool = True) -> tuple[np.ndarray, dict]:
        """One sample: measurement ``y`` (B, 5) and reference ``r`` (B, 3) to input ``u`` (B,).

        Parameters
        ----------
        t : float
            Sample time [s].
        y : array_like, shape (B, 5)
        r : array_like, shape (B, 3)
        check : bool
            ``True``: a non-finite input or signal raises :class:`ControllerError`.
            ``False``: it is returned as it is, and :attr:`nonfinite_` maps each run that has
            one to the reason (a batch runner stops those runs alone).

        Returns
        -------
        u : ndarray, shape (B,)
            Input [N], clipped to ``[u_min, u_max]``.
        info : dict
            The signals (each (B,)), ``u_raw`` and ``compute_time`` [s].
        """
        if self.batch_size_ is None:
            raise ControllerError(f"{self.name}: call reset() before step()")
        B = self.batch_size_
        y = np.asarray(y, dtype=float)
        r = np.asarray(r, dtype=float)
        if y.shape != (B, N_MEASUREMENTS):
            raise ControllerError(f"{self.name}: measurement has shape {y.shape}, expected {(B, N_MEASUREMENTS)}")
        if r.shape != (B, N_REFERENCE):
            raise ControllerError(f"{self.name}: reference has shape {r.shape}, expected {(B, N_REFERENCE)}")
        start = time.perf_counter()
        u_raw, signals = self._step(float(t), y, r)
        elapsed = time.perf_counter() - start
        u_raw = np.asarray(u_raw, dtype=float).reshape(B)
        # one pass over everything (a sum is non-finite iff a term is); name the culprit after
        self.nonfinite_ = {}
        if not np.isfinite(self._finite_total(u_raw, signals)):
            for key, value in (("u", u_raw), *signals.items()):
                v = np.asarray(value)
                bad = ~np.isfinite(v) if v.shape == (B,) else np.full(B, not np.all(np.isfinite(v)))
                if bad.any():
                    why = f"{self.name}: {key} is not finite at sample {self.k_} (t = {t:.4f} s)"
                    if check:
                        raise ControllerError(why)
                    for i in np.flatnonzero(bad):
                        self.nonfinite_.setdefault(int(i), why)
        self.k_ += 1
        info = dict(signals)
        info["u_raw"] = u_raw
        info["compute_time"] = elapsed
        return np.clip(u_raw, self.u_min, self.u_max), info

    def _finite_total(self, u_raw: np.ndarray, signals: dict) -> float:
        """A number that is finite iff ``u_raw`` and every signal are (their sum).

        A subclass whose outputs are all views of one array may override this with one
        sum over that array; :meth:`step` still names the culprit itself.
        """
        total = u_raw.sum()
        for value in signals.values():
            total = total + np.sum(value)
        return total

    # -- to implement -------------------------------------------------------------
    @abc.abstractmethod
    def _reset(self, rngs: list[np.random.Generator]) -> None:
        """Set the initial state for ``len(rngs)`` runs; ``rngs[i]`` seeds run ``i``."""

    @abc.abstractmethod
    def _step(self, t: float, y: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, dict]:
        """Return the unclipped input (B,) and a dict of signals, each (B,)."""

    def __repr__(self):
        return f"{type(self).__name__}(dt={self.dt}, u_min={self.u_min}, u_max={self.u_max})"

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
import collections.abc
import inspect
import math
import time
from typing import ClassVar, Sequence

import numpy as np

from ocp_crane import checks

__all__ = ["Controller", "ControllerError", "N_MEASUREMENTS", "N_REFERENCE"]

N_MEASUREMENTS = 5
N_REFERENCE = 3
#: Longest sample period [s] a controller accepts.
_MAX_DT = 3600.0


class ControllerError(ValueError):
    """A controller computed a non-finite value, or was called wrongly."""


class Controller(abc.ABC):
    """Base class: gains, input validation, clipping, finiteness checks, timing, seeding.

    Subclasses implement :meth:`_reset` and :meth:`_step`, list the names of the signals
    their ``_step`` returns in :attr:`signal_names`, name their frozen gains class in
    :attr:`gains_type`, and store every constructor argument under its own name (the
    generic :meth:`__repr__` reads them back). :func:`controllers.check_controller`
    checks a new controller against this contract.

    Parameters
    ----------
    gains : gains_type, optional
        The controller's frozen gains (default ``gains_type()``).
    design_params : CraneParams, optional
        The design model's parameters. Model-based controllers (:attr:`model_based`)
        default to :class:`~ocp_crane.CraneParams`; the others keep ``None``.
    dt : float
        Sample period [s], in (0, 3600].
    u_min, u_max : float
        Input bounds [N].

    Raises
    ------
    ValueError
        For gains that are not a ``gains_type``, design parameters that are not a
        ``CraneParams``, or bad ``dt`` / bounds.
    """

    #: Short name used in tables and on the command line.
    name: ClassVar[str] = "controller"
    #: Names of the internal signals returned in ``info`` at every step.
    signal_names: ClassVar[tuple[str, ...]] = ()
    #: The frozen gains class; ``gains=None`` builds its defaults. ``None``: gains are
    #: stored unchecked.
    gains_type: ClassVar[type | None] = None
    #: The tunable parameters of the gains (:class:`controllers.search.SearchSpace`), with
    #: the defaults as one point; ``None``: not tunable.
    search_space: ClassVar[object | None] = None
    #: Whether the controller uses a design model (``design_params`` then defaults to
    #: :class:`~ocp_crane.CraneParams`).
    model_based: ClassVar[bool] = False

    def __init__(self, *, gains=None, design_params=None, dt: float = 0.1, u_min: float = -200.0,
                 u_max: float = 200.0):
        from ._common import design_params_or_default

        cls = self.gains_type
        if cls is not None:
            if gains is None:
                gains = cls()
            elif not isinstance(gains, cls):
                raise ValueError(f"gains = {gains!r} is not allowed: must be {cls.__name__} or None")
        self.gains = gains
        if self.model_based or design_params is not None:
            design_params = design_params_or_default(design_params)
        self.design_params = design_params
        owner = type(self).__name__
        self.dt = checks.real(owner, "dt", dt, lo=0.0, lo_strict=True, hi=_MAX_DT)
        self.u_min = checks.real(owner, "u_min", u_min)
        self.u_max = checks.real(owner, "u_max", u_max)
        if not self.u_min < self.u_max:
            raise ValueError(f"u_min, u_max = {u_min!r}, {u_max!r} are not allowed: need finite u_min < u_max")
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
        self._reset(_Generators(seeds))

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
        if type(y) is not np.ndarray or y.dtype != np.float64:  # a float64 array goes as it is (no call)
            y = np.asarray(y, dtype=float)
        if type(r) is not np.ndarray or r.dtype != np.float64:
            r = np.asarray(r, dtype=float)
        if y.shape != (B, N_MEASUREMENTS):
            raise ControllerError(f"{self.name}: measurement has shape {y.shape}, expected {(B, N_MEASUREMENTS)}")
        if r.shape != (B, N_REFERENCE):
            raise ControllerError(f"{self.name}: reference has shape {r.shape}, expected {(B, N_REFERENCE)}")
        start = time.perf_counter()
        u_raw, signals = self._step(float(t), y, r)
        elapsed = time.perf_counter() - start
        if type(u_raw) is not np.ndarray or u_raw.dtype != np.float64:
            u_raw = np.asarray(u_raw, dtype=float)
        if u_raw.shape != (B,):
            if u_raw.size != B:
                raise ControllerError(f"{self.name}: _step returned an input of shape {u_raw.shape}, "
                                      f"expected {(B,)}")
            u_raw = u_raw.reshape(B)
        # one pass over everything (a sum is non-finite iff a term is); name the culprit after
        self.nonfinite_ = {}
        if not math.isfinite(self._finite_total(u_raw, signals)):
            for key, value in (("u", u_raw), *signals.items()):
                v = np.asarray(value)
                bad = ~np.isfinite(v) if v.shape == (B,) else np.full(B, not np.all(np.isfinite(v)))
                if bad.any():
                    why = f"{self.name}: {key} is not finite at sample {self.k_} (t = {t:.4f} s)"
                    if check:
                        raise ControllerError(why + _non_finite_measurement(y))
                    for i in np.flatnonzero(bad):
                        self.nonfinite_.setdefault(int(i), why)
        self.k_ += 1
        info = dict(signals)
        info["u_raw"] = u_raw
        info["compute_time"] = elapsed
        # np.clip's values (NaN kept), without its Python wrapper
        u = np.maximum(u_raw, self.u_min)
        return np.minimum(u, self.u_max, out=u), info

    def preview_reference(self, reference: np.ndarray) -> None:
        """Receive the whole reference before a run: ``(K+1, B, 3)``, ``x_d, x_d', x_d''`` at ``k dt``.

        The closed loop calls it after :meth:`reset`. A controller with preview (NMPC over its
        horizon) keeps it; the default ignores it, so the others see the reference sample by
        sample only.
        """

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
    def _reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Set the initial state for ``len(rngs)`` runs; ``rngs[i]`` seeds run ``i`` (made when first read)."""

    @abc.abstractmethod
    def _step(self, t: float, y: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, dict]:
        """Return the unclipped input (B,) and a dict of signals, each (B,)."""

    def __repr__(self):
        """``Name(arg=value, ...)`` listing the constructor arguments that differ from their defaults."""
        parts = []
        for arg, default in self._repr_defaults().items():
            value = getattr(self, arg)
            if not _same(value, default):
                parts.append(f"{arg}={value!r}")
        return f"{type(self).__name__}({', '.join(parts)})"

    def _repr_defaults(self) -> dict:
        """The keyword arguments of the constructor stored on the instance, with the values
        ``None`` stands for (``gains_type()``, the default design parameters)."""
        defaults = {}
        for arg, p in inspect.signature(type(self).__init__).parameters.items():
            if p.kind is not p.KEYWORD_ONLY or not hasattr(self, arg):
                continue
            default = p.default
            if default is None and arg == "gains" and self.gains_type is not None:
                default = self.gains_type()
            elif default is None and arg == "design_params" and self.model_based:
                from ocp_crane import CraneParams

                default = CraneParams()
            defaults[arg] = default
        return defaults


class _Generators(collections.abc.Sequence):
    """One generator per run, ``default_rng(seeds[i])``, each made when first read and kept.

    Most controllers only ask how many runs there are; making 250 generators they never
    draw from cost a tenth of a PID closed loop.
    """

    def __init__(self, seeds):
        self._seeds = list(seeds)
        self._made: dict[int, np.random.Generator] = {}
        for i, s in enumerate(self._seeds):
            if not (s is None or (isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 0)):
                # anything but a plain seed is made now: a seed numpy refuses raises here, as before
                self._made[i] = np.random.default_rng(s)

    def __len__(self) -> int:
        return len(self._seeds)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        i = range(len(self))[i]  # negative indices; IndexError outside
        rng = self._made.get(i)
        if rng is None:
            rng = self._made[i] = np.random.default_rng(self._seeds[i])
        return rng


def _non_finite_measurement(y: np.ndarray) -> str:
    """``"; the measurement ... is not finite"`` naming the first such entry, or ``""``."""
    bad = np.argwhere(~np.isfinite(y))
    if not len(bad):
        return ""
    run, j = bad[0]
    from ocp_crane.model import MEASUREMENT_LABELS

    return f": its measurement {MEASUREMENT_LABELS[j]} = {float(y[run, j])!r} (run {run}) is not finite"


def _same(a, b) -> bool:
    """``a == b`` as one bool (False where equality is not one, e.g. for arrays)."""
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return False

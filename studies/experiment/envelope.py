"""The validity envelope: where the model means something (docs/decisions.md#validity-envelope).

The cantilever load is a small-deflection model and a real trolley runs on a track, so a run
whose load tip swings beyond a fraction of the load's length, or whose trolley leaves its
track, has left the model's domain. One :class:`ValidityEnvelope` says where that is, read by
everyone alike: a study marks such a run *invalid* (:meth:`ValidityEnvelope.check`; it keeps
its metrics, the tables leave it out of their means), and a Gymnasium episode terminates there
(:class:`studies.interop.CraneEnv`).

It is not the plant's divergence guard (:class:`ocp_crane.StateEnvelope`, 1 km and 100 m/s),
which only catches numerical blow-up and stops a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ValidityEnvelope", "DEFAULT_ENVELOPE"]


@dataclass(frozen=True, kw_only=True)
class ValidityEnvelope:
    """Physical limits of a scenario: a run (or an episode) outside them is invalid.

    Parameters
    ----------
    tip_fraction : float
        Largest tip deflection as a fraction [-] of the load's length, ``|w(L)| <= tip_fraction L``,
        in (0, 1] (default 0.2: 2 m on a 10 m load).
    track : tuple of 2 float, optional
        ``(x_min, x_max)`` [m] the trolley must stay within. ``None`` (default): the
        reference's range widened by ``track_margin`` on both sides (always containing ``x0``).
    track_margin : float
        Margin [m] of the default track, >= 0 (default 5 m).

    Raises
    ------
    ValueError
        Naming the field, the value and the allowed range.
    """

    tip_fraction: float = 0.2
    track: tuple | None = None
    track_margin: float = 5.0

    def __post_init__(self):
        f = self.tip_fraction
        if isinstance(f, bool) or not (isinstance(f, (int, float)) and 0 < f <= 1):
            raise ValueError(f"ValidityEnvelope.tip_fraction = {f!r} is not allowed: must be in (0, 1]")
        m = self.track_margin
        if isinstance(m, bool) or not (isinstance(m, (int, float)) and math.isfinite(m) and m >= 0):
            raise ValueError(f"ValidityEnvelope.track_margin = {m!r} is not allowed: must be finite and >= 0 [m]")
        if self.track is not None:
            tr = tuple(float(v) for v in self.track)
            if len(tr) != 2 or not (all(math.isfinite(v) for v in tr) and tr[0] < tr[1]):
                raise ValueError(f"ValidityEnvelope.track = {self.track!r} is not allowed: "
                                 "must be (x_min, x_max) with finite x_min < x_max [m]")
            object.__setattr__(self, "track", tr)

    def limits(self, scenario) -> tuple[float, float, float]:
        """``(x_min, x_max, w_max)`` [m] for ``scenario`` (a :class:`~studies.experiment.scenarios.Scenario`)."""
        if self.track is not None:
            lo, hi = self.track
        else:
            xd = scenario.reference_array()[:, 0]
            lo = min(float(xd.min()), scenario.x0) - self.track_margin
            hi = max(float(xd.max()), scenario.x0) + self.track_margin
        return lo, hi, self.tip_fraction * scenario.plant.L

    @staticmethod
    def outside(position, tip, limits) -> np.ndarray:
        """Which states are outside ``limits`` (:meth:`limits`): ``position``, ``tip`` [m] of one
        shape, NaN outside too."""
        lo, hi, w_max = limits
        x, w = np.asarray(position), np.asarray(tip)
        return ~((x >= lo) & (x <= hi) & (np.abs(w) <= w_max))

    @staticmethod
    def all_inside(position: np.ndarray, tip: np.ndarray, limits) -> bool:
        """Whether no state of the arrays ``position``, ``tip`` [m] is :meth:`outside` ``limits``: one
        reduction per bound (a NaN makes it ``False``), for a batch that is usually all inside."""
        lo, hi, w_max = limits
        return bool(np.minimum.reduce(position, axis=None) >= lo and np.maximum.reduce(position, axis=None) <= hi
                    and np.maximum.reduce(np.abs(tip), axis=None) <= w_max)

    def check(self, result, scenario) -> str | None:
        """Why ``result`` left the envelope (time and state), or ``None`` when it stayed inside.

        Parameters
        ----------
        result : studies.result.Result
        scenario : Scenario
            The scenario of the run (its reference and load length set the limits).
        """
        lo, hi, w_max = limits = self.limits(scenario)
        x, w = result.position, result.tip_deflection
        bad = self.outside(x, w, limits)
        if not bad.any():
            return None
        k = int(np.argmax(bad))
        return (f"invalid: at t = {result.time[k]:.2f} s x = {x[k]:.4g} m, w(L) = {w[k]:.4g} m: outside the "
                f"validity envelope (trolley in [{lo:g}, {hi:g}] m, |w(L)| <= {self.tip_fraction:g} L = {w_max:g} m)")

    def describe(self, position: float, tip: float, limits) -> str:
        """Why one state (``position``, ``tip`` [m]) is outside ``limits``, for an episode's status."""
        lo, hi, w_max = limits
        if not lo <= position <= hi:
            return (f"left the validity envelope: trolley x = {position:.6g} m outside the track "
                    f"[{lo:g}, {hi:g}] m")
        return (f"left the validity envelope: tip deflection |w(L)| = {abs(tip):.6g} m > "
                f"{self.tip_fraction:g} L = {w_max:g} m")


#: The envelope a scenario has unless it states its own.
DEFAULT_ENVELOPE = ValidityEnvelope()

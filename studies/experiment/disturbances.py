"""External disturbance forces ``F(t)`` [N] (docs/decisions.md#scenario-definitions).

A :class:`Disturbance` is a sum of sinusoids plus an optional Gaussian noise ``n(t)`` held
over each controller period and redrawn every period from a generator seeded by the run's
seed (so every controller of a study sees bit-identical samples). It enters either at the
trolley or as a uniform distributed load ``F / L`` on the cable: the two forcing channels
of :func:`ocp_crane.forcing_vector`.

==================  ===============================================================
name                force [N]
==================  ===============================================================
``none``            0
``low``             ``-50 sin(2 pi 0.3 t)``
``high``            ``50 sin(2 pi 8 t)``
``random``          ``20 sin(2 pi 0.3 t) + 20 sin(2 pi 5 t) + n(t)``, ``n ~ N(0, 20^2)``
``random-prose``    ``2 sin(2 pi 0.3 t) + 2 sin(2 pi 5 t) + n(t)``, ``n ~ N(0, 5^2)``
==================  ===============================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ocp_crane import Sinusoid, forcing_vector

__all__ = ["Disturbance", "DISTURBANCES"]

#: Where a disturbance acts.
ENTRIES = ("trolley", "distributed")
#: Second word of the noise generator's seed, ``default_rng([run_seed, NOISE_STREAM])``,
#: so the disturbance noise is independent of the controller's and the sensor's streams.
NOISE_STREAM = 0xD157


def noise_rng(seed: int) -> np.random.Generator:
    """The disturbance-noise generator of the run with seed ``seed``."""
    return np.random.default_rng([int(seed), NOISE_STREAM])


@dataclass(frozen=True, kw_only=True)
class Disturbance:
    """A disturbance force: sinusoids plus held Gaussian noise, at one entry point.

    Parameters
    ----------
    name : str
        Short name (tables, scenario names).
    sines : tuple of ocp_crane.Sinusoid
        Amplitudes [N], frequencies [Hz], phases [rad]; evaluated continuously by the plant.
    noise_std : float
        Standard deviation [N] of the noise ``n(t)``, >= 0; a new sample every controller
        period, held over it.
    entry : {"trolley", "distributed"}
        ``"trolley"``: a force on the trolley (default). ``"distributed"``: the total of a
        uniform load ``F / L`` on the cable.

    Examples
    --------
    >>> d = DISTURBANCES["low"]
    >>> d.forcing(3, seeds=[0], n_sines=3).shape
    (3, 1, 20)
    """

    name: str
    sines: tuple = ()
    noise_std: float = 0.0
    entry: str = "trolley"

    def __post_init__(self):
        sines = tuple(self.sines)
        for i, s in enumerate(sines):
            if not isinstance(s, Sinusoid):
                raise ValueError(f"Disturbance.sines[{i}] = {s!r} is not allowed: must be an ocp_crane.Sinusoid")
            for field in ("amplitude", "frequency", "phase"):
                if not math.isfinite(getattr(s, field)):
                    raise ValueError(f"Disturbance.sines[{i}].{field} = {getattr(s, field)!r} "
                                     "is not allowed: must be finite")
        object.__setattr__(self, "sines", sines)
        if not (isinstance(self.noise_std, (int, float)) and math.isfinite(self.noise_std)
                and self.noise_std >= 0):
            raise ValueError(f"Disturbance.noise_std = {self.noise_std!r} is not allowed: must be finite and >= 0")
        object.__setattr__(self, "noise_std", float(self.noise_std))
        if self.entry not in ENTRIES:
            raise ValueError(f"Disturbance.entry = {self.entry!r} is not allowed: must be one of {ENTRIES}")

    def at(self, entry: str) -> "Disturbance":
        """The same force entering at ``entry`` ("trolley" or "distributed")."""
        return replace(self, entry=entry)

    @property
    def is_random(self) -> bool:
        """True when the force has a noise part (then it depends on the seed)."""
        return self.noise_std > 0

    def noise(self, n_periods: int, seed: int) -> np.ndarray:
        """The held noise values of one run, shape (n_periods,) [N].

        Drawn from :func:`noise_rng` ``(seed)``: the same seed gives the same samples in
        every study, whatever the controller.
        """
        if not self.is_random:
            return np.zeros(n_periods)
        return self.noise_std * noise_rng(seed).standard_normal(n_periods)

    def forcing(self, n_periods: int, *, seeds, n_sines: int) -> np.ndarray:
        """Forcing coefficients for :func:`studies.run.simulation.closed_loop`.

        Parameters
        ----------
        n_periods : int
            Number of controller periods ``K``.
        seeds : sequence of int
            One seed per run (``B`` runs).
        n_sines : int
            The plant's sinusoid slots per channel (``Plant.n_sines``).

        Returns
        -------
        ndarray, shape (K, B, 2 (3 n_sines + 1))
        """
        seeds = list(seeds)
        base = self._vector(0.0, n_sines)
        held_index = 3 * n_sines if self.entry == "trolley" else 2 * (3 * n_sines + 1) - 1
        out = np.broadcast_to(base, (n_periods, len(seeds), base.size)).copy()
        if self.is_random:
            for b, s in enumerate(seeds):
                out[:, b, held_index] = self.noise(n_periods, s)
        return out

    def _vector(self, held: float, n_sines: int) -> np.ndarray:
        if self.entry == "trolley":
            return forcing_vector(trolley=self.sines, trolley_held=held, n_sines=n_sines)
        return forcing_vector(distributed=self.sines, distributed_held=held, n_sines=n_sines)

    def describe(self) -> str:
        """The force as a formula, e.g. ``-50 sin(2π·0.3 t)`` [N]."""
        terms = []
        for s in self.sines:
            ph = f" + {s.phase:g}" if s.phase else ""
            terms.append(f"{s.amplitude:g} sin(2π·{s.frequency:g} t{ph})")
        if self.is_random:
            terms.append(f"N(0, {self.noise_std:g}²) held per period")
        body = " + ".join(terms).replace("+ -", "- ") if terms else "0"
        return body + ("" if self.entry == "trolley" else " (distributed on the load)")


#: The named disturbances (all at the trolley; use :meth:`Disturbance.at`).
#:
#: :meta hide-value:
DISTURBANCES = {
    "none": Disturbance(name="none"),
    "low": Disturbance(name="low", sines=(Sinusoid(-50.0, 0.3),)),
    "high": Disturbance(name="high", sines=(Sinusoid(50.0, 8.0),)),
    "random": Disturbance(name="random", sines=(Sinusoid(20.0, 0.3), Sinusoid(20.0, 5.0)), noise_std=20.0),
    "random-prose": Disturbance(name="random-prose", sines=(Sinusoid(2.0, 0.3), Sinusoid(2.0, 5.0)),
                                noise_std=5.0),
}

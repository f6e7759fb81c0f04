"""Wave loads on the cable: a JONSWAP-shaped force process, seeded per run
(docs/decisions.md#sampled-data-realism).

:class:`WaveLoad` is a :class:`~studies.experiment.disturbances.Disturbance` whose force is a
sum of ``n_components`` sinusoids with the JONSWAP spectrum's shape,

.. math::

    S(f) \\propto f^{-5} \\exp\\left(-\\tfrac54 (f_p / f)^4\\right)
             \\gamma^{\\exp\\left(-(f - f_p)^2 / (2 \\sigma^2 f_p^2)\\right)},
    \\quad \\sigma = 0.07 \\ (f \\le f_p), \\ 0.09 \\ (f > f_p),

scaled so that the force's significant amplitude ``4 std`` is :attr:`WaveLoad.significant_force`:
it is a *load* spectrum of JONSWAP shape (the wave's elevation spectrum carried to a force by
a constant gain), not a hydrodynamic transfer from the sea surface to the cable.

Why the held-value channel and not the plant's sinusoid slots: a sea state needs tens of
components and the compiled plant has ``n_sines = 3`` slots per channel (more slots means
another compiled kernel per structure, for every study). The wave force is instead evaluated
at the middle of each controller period and held over it in the distributed (or trolley)
channel, beside the disturbance's own held noise. The components lie in ``[0.5, 3] f_p``
(0.06 to 0.4 Hz at ``T_p = 8 s``), far below the Nyquist frequency of a 0.1 s period
(5 Hz); a hold of ``dt`` on a sinusoid of frequency ``f`` changes its amplitude by
``sinc(f dt)`` (at 0.4 Hz: -0.26 %), said here rather than corrected.

Frequencies and phases are drawn per run from a generator seeded by the run's seed and
:data:`WAVE_STREAM` (independent of the disturbance noise, the sensors and the controller):
every controller of a study sees the same sea.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .disturbances import Disturbance

__all__ = ["WaveLoad", "jonswap_shape", "WAVE_STREAM", "JONSWAP_BAND"]

#: Second word of the wave generator's seed, ``default_rng([run_seed, WAVE_STREAM])``.
WAVE_STREAM = 0x3A7E
#: Frequency band of the components, as multiples of the peak frequency ``f_p`` [-].
JONSWAP_BAND = (0.5, 3.0)


def jonswap_shape(f, peak_frequency: float, gamma: float = 3.3) -> np.ndarray:
    """The JONSWAP spectrum's shape at frequencies ``f`` [Hz], 1 at ``f_p`` for ``gamma = 1`` [-].

    Parameters
    ----------
    f : array_like
        Frequencies [Hz], > 0.
    peak_frequency : float
        ``f_p = 1 / T_p`` [Hz].
    gamma : float
        Peak enhancement factor [-] (3.3: the North Sea mean; 1: Pierson-Moskowitz).

    Returns
    -------
    ndarray
        ``(f_p / f)^5 exp(-5/4 ((f_p / f)^4 - 1)) gamma^r``, same shape as ``f``.
    """
    f = np.asarray(f, dtype=float)
    ratio = peak_frequency / f
    sigma = np.where(f <= peak_frequency, 0.07, 0.09)
    r = np.exp(-((f - peak_frequency) ** 2) / (2.0 * sigma**2 * peak_frequency**2))
    return ratio**5 * np.exp(-1.25 * (ratio**4 - 1.0)) * gamma**r


@dataclass(frozen=True, kw_only=True)
class WaveLoad(Disturbance):
    """A disturbance plus a JONSWAP-shaped wave force, held per controller period.

    Parameters
    ----------
    name, sines, noise_std, entry
        As :class:`~studies.experiment.disturbances.Disturbance` (``entry`` defaults to
        ``"distributed"``: the waves load the cable).
    significant_force : float
        Significant amplitude of the wave force, 4 standard deviations [N], finite and > 0.
    peak_period : float
        ``T_p`` [s], finite and > 0 (``f_p = 1 / T_p``); the band ``[0.5, 3] f_p`` must lie
        below the Nyquist frequency of the controller period (checked when sampled).
    gamma : float
        JONSWAP peak enhancement [-], in [1, 10].
    n_components : int
        Sinusoids of the sum, in [8, 1024]: one per equal slice of the band, at a seeded
        random frequency inside its slice (so the sum does not repeat within a run) with a
        seeded random phase.
    """

    entry: str = "distributed"
    significant_force: float = 60.0
    peak_period: float = 8.0
    gamma: float = 3.3
    n_components: int = 64

    def __post_init__(self):
        super().__post_init__()
        for field in ("significant_force", "peak_period"):
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"WaveLoad.{field} = {v!r} is not allowed: must be finite and > 0")
            object.__setattr__(self, field, float(v))
        g = self.gamma
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not 1.0 <= g <= 10.0:
            raise ValueError(f"WaveLoad.gamma = {g!r} is not allowed: must be in [1, 10]")
        object.__setattr__(self, "gamma", float(g))
        n = self.n_components
        if isinstance(n, bool) or not isinstance(n, int) or not 8 <= n <= 1024:
            raise ValueError(f"WaveLoad.n_components = {n!r} is not allowed: must be an integer in [8, 1024]")

    @property
    def is_random(self) -> bool:
        """True: the sea depends on the seed."""
        return True

    def without_waves(self) -> Disturbance:
        """The disturbance's own part (sinusoids and held noise), without the waves."""
        return Disturbance(name=self.name, sines=self.sines, noise_std=self.noise_std, entry=self.entry)

    def components(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(amplitudes [N], frequencies [Hz], phases [rad])`` of the run with ``seed``, each (n_components,).

        ``sum a_i^2 / 2 = (significant_force / 4)^2`` exactly: the variance of the force.
        """
        f_p = 1.0 / self.peak_period
        lo, hi = JONSWAP_BAND[0] * f_p, JONSWAP_BAND[1] * f_p
        n = self.n_components
        rng = np.random.default_rng([int(seed), WAVE_STREAM])
        width = (hi - lo) / n
        freqs = lo + width * (np.arange(n) + rng.random(n))
        phases = 2.0 * np.pi * rng.random(n)
        weight = jonswap_shape(freqs, f_p, self.gamma) * width
        amplitudes = np.sqrt(2.0 * weight / weight.sum()) * (self.significant_force / 4.0)
        return amplitudes, freqs, phases

    def wave_force(self, n_periods: int, seed: int, dt: float) -> np.ndarray:
        """The held wave force of one run, shape (n_periods,) [N]: the sum at each period's middle.

        Raises
        ------
        ValueError
            The band's top ``3 f_p`` is not below the Nyquist frequency ``1 / (2 dt)``.
        """
        top = JONSWAP_BAND[1] / self.peak_period
        if not top < 0.5 / dt:
            raise ValueError(f"WaveLoad.peak_period = {self.peak_period:g} s is not allowed at dt = {dt:g} s: "
                             f"the band's top {top:g} Hz must be below the Nyquist frequency {0.5 / dt:g} Hz")
        a, f, ph = self.components(seed)
        t_mid = (np.arange(n_periods) + 0.5) * dt
        out = np.zeros(n_periods)
        for ai, fi, pi in zip(a, f, ph):  # component by component: a fixed order, the same bits everywhere
            out += ai * np.sin(2.0 * np.pi * fi * t_mid + pi)
        return out

    def forcing(self, n_periods: int, *, seeds, n_sines: int, dt: float = 0.1) -> np.ndarray:
        """As :meth:`Disturbance.forcing <studies.experiment.disturbances.Disturbance.forcing>`, with the
        wave force added to the held value of the entry's channel (period ``dt`` [s])."""
        seeds = list(seeds)
        out = self.without_waves().forcing(n_periods, seeds=seeds, n_sines=n_sines)
        held_index = 3 * n_sines if self.entry == "trolley" else 2 * (3 * n_sines + 1) - 1
        for b, s in enumerate(seeds):
            out[:, b, held_index] += self.wave_force(n_periods, s, dt)
        return out

    def describe(self) -> str:
        """The load in words, e.g. ``JONSWAP waves H = 60 N, T_p = 8 s, γ = 3.3 (distributed on the load)``."""
        own = self.without_waves().describe().replace(" (distributed on the load)", "")
        waves = (f"JONSWAP waves 4σ = {self.significant_force:g} N, T_p = {self.peak_period:g} s, "
                 f"γ = {self.gamma:g}")
        body = waves if own == "0" else f"{own} + {waves}"
        return body + ("" if self.entry == "trolley" else " (distributed on the load)")

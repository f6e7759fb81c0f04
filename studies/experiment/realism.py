"""Sampled-data realism of a scenario: what stands between every controller and the plant
(docs/decisions.md#sampled-data-realism).

An :class:`Actuation` is a scenario option (:attr:`Scenario.actuation
<studies.experiment.scenarios.Scenario>`) that wraps **every** controller of the scenario in the
real-time wrappers of :mod:`controllers.realtime`, so that no controller is judged on a loop
the others do not have:

================  ===============================================================
field             effect
================  ===============================================================
``input_delay``   samples of computation delay (logical execution time: the input
                  computed from ``y_k`` is applied at ``t_{k+1}``)
``rate_limit``    the actuator's command moves by at most this [N/s]
``lag``           the actuator's force lags its command, time constant [s]
``quantization``  the resolution of each of the 5 measurements (an encoder's count)
================  ===============================================================

:data:`SAMPLED_DATA` (one sample of delay, nothing else) is the default of the headline
scenarios (:data:`studies.experiment.scenarios.HEADLINE_SCENARIOS`); the paper's
conditions have none, as in the paper.

Structural damping is the other stated choice: the new scenarios keep the paper's viscous
``c = 10 N s/m²`` (about 0.14 % of critical on the first flexible mode, 3.47 Hz, a value no
measurement supports), and :data:`DAMPING_RATIOS` is the sensitivity axis, the plant's extra
``modal_damping_ratio`` on every flexible mode (the parameter the margins'
:data:`~studies.analysis.margins.DAMPING_CASES` vary too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controllers.realtime import check_quantization, with_actuation

__all__ = ["Actuation", "SAMPLED_DATA", "DAMPING_RATIOS", "MAX_INPUT_DELAY"]

#: Most samples of computation delay a scenario may state.
MAX_INPUT_DELAY = 100
#: The structural-damping sensitivity axis: extra modal damping ratios [-] on the flexible
#: modes (0.1 %, 0.5 %, 2 %), :func:`studies.experiment.scenarios.with_damping`.
DAMPING_RATIOS = (0.001, 0.005, 0.02)


@dataclass(frozen=True, kw_only=True)
class Actuation:
    """The real-time and actuator effects a scenario applies to every controller.

    Parameters
    ----------
    input_delay : int
        Samples of computation delay, in ``[0, MAX_INPUT_DELAY]`` (1: logical execution time,
        the input computed at ``t_k`` acts from ``t_{k+1}``; 0 N before the first one).
    rate_limit : float, optional
        Largest rate of the actuator's command [N/s], finite and ``> 0`` (``None``: none).
    lag : float, optional
        Time constant of the actuator's first-order lag [s], finite and ``> 0`` (``None``: none).
    quantization : tuple of 5 float, optional
        Measurement resolutions (``x`` [m], ``x'`` [m/s], ``w(L)`` [m], ``w_t(L)`` [m/s],
        ``w_y(L)`` [-]), each finite and ``>= 0`` (``None``: none).

    Raises
    ------
    ValueError
        Naming the field, the value and the allowed range.

    Examples
    --------
    >>> Actuation(input_delay=1, lag=0.2).describe()
    '1 sample of delay, lag 0.2 s'
    """

    input_delay: int = 0
    rate_limit: float | None = None
    lag: float | None = None
    quantization: tuple | None = None

    def __post_init__(self):
        n = self.input_delay
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= MAX_INPUT_DELAY:
            _fail("input_delay", n, f"must be an integer in [0, {MAX_INPUT_DELAY}] [samples]")
        for name, unit in (("rate_limit", "N/s"), ("lag", "s")):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                _fail(name, v, f"must be finite and > 0 [{unit}] or None")
            object.__setattr__(self, name, float(v))
        if self.quantization is not None:
            try:
                steps = check_quantization(self.quantization)
            except ValueError:
                _fail("quantization", self.quantization, "must be 5 finite resolutions >= 0 or None")
            object.__setattr__(self, "quantization", steps)

    @property
    def is_ideal(self) -> bool:
        """True when it changes nothing (no delay, no actuator, no quantizer)."""
        return self == Actuation()

    def apply(self, controller):
        """``controller`` wrapped (:func:`controllers.realtime.with_actuation`); itself when ideal."""
        return with_actuation(controller, input_delay=self.input_delay, rate_limit=self.rate_limit, lag=self.lag,
                              quantization=self.quantization)

    def describe(self) -> str:
        """In words, e.g. ``"1 sample of delay, lag 0.2 s"``."""
        parts = []
        if self.input_delay:
            parts.append(f"{self.input_delay} sample{'s' if self.input_delay > 1 else ''} of delay")
        if self.rate_limit is not None:
            parts.append(f"rate limit {self.rate_limit:g} N/s")
        if self.lag is not None:
            parts.append(f"lag {self.lag:g} s")
        if self.quantization is not None:
            parts.append(f"encoder {self.quantization[0] * 1e3:g} mm")
        return ", ".join(parts) if parts else "ideal"


def _fail(name, value, allowed):
    raise ValueError(f"Actuation.{name} = {value!r} is not allowed: {allowed}")


#: The default of the new scenarios: one sample of computation delay for every controller.
SAMPLED_DATA = Actuation(input_delay=1)

"""The worked example of the Controllers page: a PD law with sway damping, in 40 lines.

The page includes this file verbatim and runs it in a closed loop as a doctest, so what
the guide shows is what the test suite checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers import Controller


@dataclass(frozen=True, kw_only=True)
class PdGains:
    """Gains of :class:`PdController`.

    Parameters
    ----------
    kp : float
        Position gain [N/m], > 0.
    kd : float
        Velocity gain [N s/m], >= 0.
    k_sway : float
        Gain on the tip velocity ``w_t(L)`` [N s/m] (0: no sway feedback).
    """

    kp: float = 150.0
    kd: float = 250.0
    k_sway: float = 0.0

    def __post_init__(self):
        for name, low in (("kp", 0.0), ("kd", 0.0), ("k_sway", -math.inf)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and (v > low or (name == "kd" and v == 0))):
                raise ValueError(f"PdGains.{name} = {v!r} is not allowed: must be finite and "
                                 f"{'> 0' if name == 'kp' else '>= 0' if name == 'kd' else 'real'}")


class PdController(Controller):
    """``u = -kp (x - x_d) - kd (x' - x_d') - k_sway w_t(L)`` [N], clipped by the base class.

    Parameters
    ----------
    gains : PdGains, optional
    dt, u_min, u_max : float
        See :class:`controllers.base.Controller`.
    """

    name = "example_pd"
    signal_names = ("e1",)
    gains_type = PdGains  # gains=None means PdGains(); a study file's gains are its fields

    def __init__(self, *, gains: PdGains | None = None, design_params=None, **kw):
        super().__init__(gains=gains, **kw)  # design_params: not model-based, accepted like every controller's

    def _reset(self, rngs):
        pass  # no internal state: nothing to restore

    def _step(self, t, y, r):
        g = self.gains
        e1 = y[:, 0] - r[:, 0]
        u = -g.kp * e1 - g.kd * (y[:, 1] - r[:, 1]) - g.k_sway * y[:, 3]
        return u, {"e1": e1}

"""Small helpers shared by test modules (the studies' own reference and a plain settling time)."""

import math

import numpy as np

from studies.experiment.references import Quintic

DT = 0.1


def quintic_reference(T: float = 20.0, dt: float = DT, x1: float = 1.2, t_move: float = 5.0) -> np.ndarray:
    """The scenarios' smooth rest-to-rest move ``x_d, x_d', x_d''`` (K+1, 3), quintic 0 -> x1 [m] in t_move [s]."""
    t = np.arange(int(round(T / dt)) + 1) * dt
    return Quintic(target=x1, duration=t_move).sample(t)


def settling_time(time, x, target: float, band: float = 0.02) -> float:
    """First time [s] after which ``|x - target| <= band |target|`` holds to the end (inf if never)."""
    outside = np.flatnonzero(np.abs(x - target) > band * abs(target))
    if len(outside) == 0:
        return float(time[0])
    if outside[-1] == len(x) - 1:
        return math.inf
    return float(time[outside[-1] + 1])

"""The environment's conventions that a policy needs outside it (no Gymnasium here).

A policy trained in :class:`~studies.interop.env.CraneEnv` runs in ``closed_loop`` through
:class:`~studies.interop.policy.PolicyController`: both round the observation to float32 and
clip it to the same bounds (:func:`observation_bounds`, :func:`to_observation32`) and map a
normalised action to the force the same way (:func:`force_from_normalised`), so the two give
the same bits.
"""

from __future__ import annotations

import numpy as np

from ..run.batch import plant_for

__all__ = ["ACTION_KINDS", "NOISE_SIGMAS", "observation_bounds", "to_observation32", "force_from_normalised"]

#: The action spaces: forces [N], or ``[-1, 1]`` mapped to ``[u_min, u_max]``.
ACTION_KINDS = ("force", "normalised")
#: Noise standard deviations by which the measurement bounds are widened (a larger draw is clipped).
NOISE_SIGMAS = 8.0


def observation_bounds(scenario, envelope=None) -> tuple[np.ndarray, np.ndarray]:
    """Finite bounds ``(low, high)`` (8,) float32 of the observations of ``scenario``.

    The trolley's position within the validity envelope's track and the tip deflection within
    its ``w_max`` (a state beyond ends the episode and is not observed), the other
    measurements within ``sum_j |C_ij| limit_j`` of the plant's
    :class:`~ocp_crane.StateEnvelope` (a state beyond diverged), each widened by
    :data:`NOISE_SIGMAS` standard deviations of the sensor noise; the reference within its own
    range (a constant entry within +-1 of it). Rounded outwards to float32.

    Parameters
    ----------
    scenario : Scenario
    envelope : ValidityEnvelope, optional
        Default: the scenario's.
    """
    envelope = scenario.validity if envelope is None else envelope
    lo_x, hi_x, w_max = envelope.limits(scenario)
    plant = plant_for(scenario.plant, scenario.dt)
    model, env = plant.model, plant.envelope
    limit = np.full(model.nx, env.velocity)
    limit[0], limit[1:model.nz] = env.position, env.modal
    C = model.output_matrix[:5]
    reach = np.abs(C) @ limit
    sigma = np.zeros(5) if scenario.measurement_noise is None else np.asarray(scenario.measurement_noise, float)
    margin = NOISE_SIGMAS * sigma
    low, high = -reach - margin, reach + margin
    low[0], high[0] = lo_x - margin[0], hi_x + margin[0]
    low[2], high[2] = -w_max - margin[2], w_max + margin[2]
    ref = scenario.reference_array()
    r_lo, r_hi = ref.min(axis=0), ref.max(axis=0)
    flat = r_hi == r_lo  # a constant entry (a step's x_d'): a box of width 2, not 0
    r_lo, r_hi = np.where(flat, r_lo - 1.0, r_lo), np.where(flat, r_hi + 1.0, r_hi)
    low = np.concatenate([low, r_lo])
    high = np.concatenate([high, r_hi])
    low32, high32 = low.astype(np.float32), high.astype(np.float32)
    low32 = np.where(low32 > low, np.nextafter(low32, np.float32(-np.inf)), low32)
    high32 = np.where(high32 < high, np.nextafter(high32, np.float32(np.inf)), high32)
    return low32, high32


def to_observation32(observation, low, high) -> np.ndarray:
    """The float32 observation an agent sees: ``observation`` (..., 8) rounded, then clipped to ``[low, high]``
    (broadcast against it: bounds of the observation's own shape take numpy's one-pass loop)."""
    rounded = np.asarray(observation).astype(np.float32)
    return np.clip(rounded, low, high, out=rounded)


def force_from_normalised(a, u_min: float, u_max: float) -> np.ndarray:
    """Forces [N] of normalised actions ``a`` (clipped to [-1, 1]): ``c + h a``, ``c``, ``h`` the bounds' centre and half-width."""
    centre, half = 0.5 * (u_max + u_min), 0.5 * (u_max - u_min)
    return centre + half * np.clip(np.asarray(a, dtype=float), -1.0, 1.0)

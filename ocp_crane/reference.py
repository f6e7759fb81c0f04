"""A plain NumPy implementation of the crane equations, written from docs/decisions.md#model-variants independently
of the CasADi model (dense mass matrix inverted once with NumPy). It is the baseline for the
integrator benchmark and an independent check of :class:`~ocp_crane.CraneModel` in the tests.
"""

from __future__ import annotations

import numpy as np

from .modes import CantileverModes
from .params import CraneParams

__all__ = ["numpy_rhs"]


def numpy_rhs(params: CraneParams):
    """Return ``f(t, x, u, F_trolley, F_dist) -> xdot`` for one run (NumPy, shape (nx,)).

    Parameters
    ----------
    params : CraneParams

    Returns
    -------
    callable
        ``xdot = f(t, x, u, F_trolley, F_dist)``, ``x`` of shape (2 (N + 1),).
    """
    p = params
    N, L = p.n_modes, p.L
    modes = CantileverModes(N, L)
    b = modes.coupling
    m, m_a, m_e, k_d = (p.mass_per_length, p.added_mass_per_length,
                        p.effective_mass_per_length, p.drag_coefficient)
    M = np.zeros((N + 1, N + 1))
    M[0, 0] = p.total_mass + (m_a * L if p.model == "consistent" else 0.0)
    M[0, 1:] = (m_e if p.model == "consistent" else m) * b
    M[1:, 0] = m_e * b
    M[1:, 1:] = m_e * L * np.eye(N)
    omega = np.sqrt(p.EI * modes.beta**4 / m_e)
    c_modal = p.c * L + 2 * p.modal_damping_ratio * omega * m_e * L
    k_modal = p.EI * modes.beta**4 * L
    y, w = modes.quadrature(p.n_quad)
    Phi = modes.shape(y)
    M_inv = np.linalg.inv(M)  # constant: factored once, as a fair baseline would
    Phi_w = Phi.T * w

    def f(t, x, u, F_trolley=0.0, F_dist=0.0):
        z_dot = x[N + 1:]
        q, q_dot = x[1:N + 1], z_dot[1:]
        v = z_dot[0] + Phi @ q_dot - p.current_speed
        drag = k_d * v * np.abs(v)  # N/m along the load
        rhs = np.empty(N + 1)
        rhs[0] = u + F_trolley
        if p.model == "consistent":
            rhs[0] += -w @ drag + F_dist
        rhs[1:] = -c_modal * q_dot - k_modal * q - Phi_w @ drag + b * F_dist / L
        return np.concatenate([z_dot, M_inv @ rhs])

    return f

"""The interval's value and Jacobians for the real-time iteration's preparation, by structure.

Lawson's exponential RK4 (:func:`~ocp_crane.ocp.transcription.exp_rk4_interval`) applies exact
linear flows ``e^{A t}`` and evaluates the nonlinear rest ``n(x)`` (the drag) at four points per
substep. Its Jacobian by the chain rule,

    dy_2 = [E_1, G_1] + h/2 E_1 dk_1,  dk_i = N(y_i) dy_i,  ...,
    dx+ = [E_2, G_2] + h/6 (E_2 dk_1 + 2 E_1 (dk_2 + dk_3) + dk_4),

needs ``N = dn/dx`` only where it is structurally non-zero (the drag acts on the velocity rows
and depends on the velocities only: 25 of 100 entries for four modes), so it costs about half
the operations of differentiating the whole step by automatic differentiation (15.3k against
28.1k per stage for the default design model; 31.4k with the former ``n = f(y) - A y``), with
Jacobians equal to rounding.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..model import CraneModel

__all__ = ["interval_sensitivities"]


def interval_sensitivities(transcription, model: CraneModel) -> ca.Function:
    """``(x, u) -> (x_next, dx_next/dx, dx_next/du)`` of ``transcription``'s interval on ``model``.

    ``"exp-rk4"``: by the chain rule through the exact flows (:func:`exp_rk4_sensitivities`);
    ``"rk4"``: automatic differentiation of the interval.
    """
    n = transcription.substeps_for(model)
    if transcription.integrator == "exp-rk4":
        return exp_rk4_sensitivities(model, transcription.dt, n)
    interval = transcription.interval(model)
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u")
    F = interval(x, u)
    return ca.Function("interval_sensitivities", [x, u], [F, ca.jacobian(F, x), ca.jacobian(F, u)])


def exp_rk4_flows(model: CraneModel, h: float):
    """``(E_1, G_1, E_2, G_2)``: ``e^{A t}`` and ``int_0^t e^{As} ds B`` at ``t = h/2`` and ``h``, as DM."""
    from scipy.linalg import expm

    lin = model.linearize()
    nx = model.nx
    out = []
    for t in (h / 2, h):  # one block exponential each
        blk = np.zeros((nx + 1, nx + 1))
        blk[:nx, :nx], blk[:nx, nx:] = lin.A, lin.B
        E = expm(blk * t)
        out += [ca.DM(E[:nx, :nx]), ca.DM(E[:nx, nx:])]
    return tuple(out)


def exp_rk4_sensitivities(model: CraneModel, dt: float, substeps: int = 1, *, jacobians: bool = True) -> ca.Function:
    """Lawson's exponential RK4 over ``dt`` [s]: ``(x, u) -> (x_next[, dx_next/dx, dx_next/du])``.

    The value is computed by the same operations as
    :func:`~ocp_crane.ocp.transcription.exp_rk4_interval` (that function is this one without
    ``jacobians``).
    """
    nx = model.nx
    h = dt / substeps
    E1, G1, E2, G2 = exp_rk4_flows(model, h)
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u")
    y = ca.SX.sym("y", nx)
    # n = f(y, 0) - A y is the drag's accelerations less their slope at rest (zero without a
    # current): the model's nonlinear part itself, not rhs - A y, whose stiffness terms cancel
    # only numerically (and would make dn/dx depend on the positions structurally)
    n_y = ca.vertcat(ca.SX(model.nz, 1), model.nonlinear_parametric(y, 0, 0, 0, model.param_vector()))
    slope = np.array(ca.Function("slope", [y], [ca.jacobian(n_y, y)])(np.zeros(nx)))
    if np.any(slope != 0):
        n_y = n_y - ca.mtimes(ca.DM(slope), y)
    drag = ca.Function("drag", [y], [n_y, ca.jacobian(n_y, y)] if jacobians else [n_y], {"cse": True})

    def n(xx):
        out = drag(xx)
        return (out[0], out[1]) if jacobians else (out, None)

    xk = x
    dx = ca.horzcat(ca.DM.eye(nx), ca.DM(nx, 1)) if jacobians else None  # d xk / d(x, u), (nx, nx + 1)
    for _ in range(substeps):
        half = ca.mtimes(E1, xk) + G1 * u
        full = ca.mtimes(E2, xk) + G2 * u
        k1, N1 = n(xk)
        k2, N2 = n(half + h / 2 * ca.mtimes(E1, k1))
        k3, N3 = n(half + h / 2 * k2)
        k4, N4 = n(full + h * ca.mtimes(E1, k3))
        xk_next = full + h / 6 * (ca.mtimes(E2, k1) + 2 * ca.mtimes(E1, k2 + k3) + k4)
        if jacobians:
            dhalf = ca.mtimes(E1, dx) + ca.horzcat(ca.DM(nx, nx), G1)
            dfull = ca.mtimes(E2, dx) + ca.horzcat(ca.DM(nx, nx), G2)
            dk1 = ca.mtimes(N1, dx)
            dk2 = ca.mtimes(N2, dhalf + ca.mtimes(h / 2 * E1, dk1))
            dk3 = ca.mtimes(N3, dhalf + h / 2 * dk2)
            dk4 = ca.mtimes(N4, dfull + ca.mtimes(h * E1, dk3))
            dx = dfull + ca.mtimes(h / 6 * E2, dk1) + ca.mtimes(h / 3 * E1, dk2 + dk3) + h / 6 * dk4
        xk = xk_next
    if not jacobians:
        return ca.Function("interval", [x, u], [xk], ["x", "u"], ["x_next"])
    return ca.Function("interval_sensitivities", [x, u], [xk, dx[:, :nx], dx[:, nx]], ["x", "u"],
                       ["x_next", "jac_x", "jac_u"])

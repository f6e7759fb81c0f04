"""The symbolic CasADi model of the crane: trolley + clamped-free load in water."""

from __future__ import annotations

import operator
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from .modes import CantileverModes
from .params import CraneParams

__all__ = ["CraneModel", "LinearizedModel", "OUTPUT_LABELS", "MEASUREMENT_LABELS",
           "RUNTIME_PARAMETERS", "STRUCTURAL_PARAMETERS", "modal_matrices", "max_frequency", "state_size"]

#: Parameters that the compiled functions take at run time (a batch may differ in them).
RUNTIME_PARAMETERS = ("m_t", "m_r", "d", "EI", "c", "rho", "C_a", "C_d", "current_speed",
                      "modal_damping_ratio")
#: Parameters built into the symbolic structure (mode shapes, quadrature, variant).
STRUCTURAL_PARAMETERS = ("L", "n_modes", "n_quad", "model")
_RUNTIME, _STRUCTURAL = operator.attrgetter(*RUNTIME_PARAMETERS), operator.attrgetter(*STRUCTURAL_PARAMETERS)

#: Names of the rows of :attr:`CraneModel.outputs`.
OUTPUT_LABELS = ("x", "x_dot", "w_tip", "w_tip_dot", "w_tip_slope", "root_shear")
#: The measurements a controller sees (docs/decisions.md#measurements): the first five outputs.
MEASUREMENT_LABELS = OUTPUT_LABELS[:5]


class CraneModel:
    r"""Galerkin model of the trolley and its flexible load, as CasADi functions.

    The load deflection is ``w(y, t) = sum_i phi_i(y) q_i(t)`` on the clamped-free
    cantilever modes (:class:`~ocp_crane.modes.CantileverModes`). With ``z = [x, q_1..q_N]``
    the equations are ``M z'' = F(z, z', u, F_trolley, F_dist)`` with a constant mass
    matrix ``M``, factored once at construction.

    ``"faithful"`` (the paper as printed, docs/decisions.md#model-variants)::

        (m_t+m_r) x'' + m sum_j b_j q_j''                 = u + F_trolley
        m_e (b_i x'' + L q_i'') + c L q_i' + EI beta_i^4 L q_i = -F_d,i + b_i F_dist / L

    ``"consistent"``: the trolley row becomes
    ``(m_t+m_r+m_a L) x'' + m_e sum_j b_j q_j'' = u + F_trolley - int k_d v|v| dy + F_dist``.

    Here ``F_d,i = int phi_i k_d v|v| dy`` (Gauss-Legendre), ``v = x' + w_t - U_c``, and
    ``F_dist`` is the total of a uniform distributed load ``F_dist / L`` pushing the load
    in ``+x`` (in the paper's notation ``Delta f = -F_dist / L``).

    State vector (``nx = 2 (N + 1)``):

    ========  ==================  ======  ==========================================
    index     label               unit    meaning
    ========  ==================  ======  ==========================================
    0         ``x``               m       trolley position
    1..N      ``q1..qN``          m       modal amplitudes (``w = sum phi_i q_i``)
    N+1       ``x_dot``           m/s     trolley velocity
    N+2..     ``q1_dot..qN_dot``  m/s     modal velocities
    ========  ==================  ======  ==========================================

    Inputs of :attr:`rhs`: ``x`` (nx,), ``u`` [N] trolley force, ``F_trolley`` [N]
    disturbance on the trolley, ``F_dist`` [N] total uniform load on the cable.

    Parameters
    ----------
    params : CraneParams
        Physical parameters; ``params.model`` selects the variant.

    Attributes
    ----------
    rhs : casadi.Function
        ``xdot = rhs(x, u, F_trolley, F_dist)``.
    outputs : casadi.Function
        ``y = outputs(x)``, rows :data:`OUTPUT_LABELS`: trolley position [m] and velocity
        [m/s], tip deflection ``w(L)`` [m], tip velocity ``w_t(L)`` [m/s], tip slope
        ``w_y(L)`` [-], root shear ``EI w_yyy(0)`` [N].
    energy : casadi.Function
        Mechanical energy [J]: kinetic energy of trolley, load and entrained water
        (``1/2 z'^T M_c z'`` with the consistent, symmetric mass matrix) plus strain energy.
    storage : casadi.Function
        The variant's own storage function [J] (:attr:`storage_mass_matrix`): never increases
        with ``u = 0`` and no drag. For the consistent model it equals :attr:`energy`; the
        faithful model does not conserve the physical energy even without drag (the added-mass
        reaction never reaches the trolley), but it is passive for this one.
    momentum : casadi.Function
        The variant's trolley-row momentum ``(M z')_0`` [kg m/s]; for the faithful model
        the printed ``(m_t+m_r) x' + m sum b_j q_j'``.

    Examples
    --------
    >>> model = CraneModel(CraneParams())
    >>> model.nx, model.state_labels[:3]
    (10, ('x', 'q1', 'q2'))
    >>> np.round(model.natural_frequencies(), 3)
    array([ 0.596,  3.474,  9.476, 18.436])
    """

    def __init__(self, params: CraneParams | None = None):
        if params is None:
            params = CraneParams()
        if not isinstance(params, CraneParams):
            raise ValueError(f"params must be a CraneParams, got {type(params).__name__}")
        self.params = p = params
        N = p.n_modes
        self.n_modes = N
        self.nz = N + 1
        self.nx = state_size(p)
        self.state_labels = (
            ("x",) + tuple(f"q{i}" for i in range(1, N + 1))
            + ("x_dot",) + tuple(f"q{i}_dot" for i in range(1, N + 1))
        )
        self.output_labels = OUTPUT_LABELS
        self.measurement_labels = MEASUREMENT_LABELS
        self.modes = modes = CantileverModes(N, p.L)

        self.mass_matrix, self.damping_matrix, self.stiffness_matrix = modal_matrices(p, modes)
        self.consistent_mass_matrix = modal_matrices(replace(p, model="consistent"), modes)[0]

        X = ca.SX.sym("x", self.nx)
        u, Ft, Fd = ca.SX.sym("u"), ca.SX.sym("F_trolley"), ca.SX.sym("F_dist")
        P = ca.SX.sym("p", len(RUNTIME_PARAMETERS))
        xdot_p = self._dynamics(X, u, Ft, Fd, dict(zip(RUNTIME_PARAMETERS, ca.vertsplit(P))))
        #: ``xdot = rhs_parametric(x, u, F_trolley, F_dist, p)`` with ``p`` the run-time
        #: parameters :data:`RUNTIME_PARAMETERS` (see :meth:`param_vector`).
        self.rhs_parametric = ca.Function(
            "rhs_parametric", [X, u, Ft, Fd, P], [xdot_p],
            ["x", "u", "F_trolley", "F_dist", "p"], ["xdot"])
        #: accelerations (nz,) from input, disturbances and drag alone (stiffness and damping
        #: left out), for the exponential integrator: ``nonlinear_parametric(x, u, Ft, Fd, p)``.
        self.nonlinear_parametric = ca.Function(
            "nonlinear_parametric", [X, u, Ft, Fd, P],
            [self._dynamics(X, u, Ft, Fd, dict(zip(RUNTIME_PARAMETERS, ca.vertsplit(P))), linear=False)],
            ["x", "u", "F_trolley", "F_dist", "p"], ["zdd"])
        xdot = self._dynamics(X, u, Ft, Fd, {k: getattr(p, k) for k in RUNTIME_PARAMETERS})
        self.rhs = ca.Function(
            "rhs", [X, u, Ft, Fd], [xdot], ["x", "u", "F_trolley", "F_dist"], ["xdot"])

        phi_L = modes.shape([p.L])[0]
        dphi_L = modes.shape([p.L], 1)[0]
        d3phi_0 = modes.shape([0.0], 3)[0]
        z, zd = X[: N + 1], X[N + 1 :]
        q, qd = z[1:], zd[1:]
        y = ca.vertcat(
            z[0], zd[0],
            ca.dot(ca.DM(phi_L), q), ca.dot(ca.DM(phi_L), qd), ca.dot(ca.DM(dphi_L), q),
            p.EI * ca.dot(ca.DM(d3phi_0), q),
        )
        self.outputs = ca.Function("outputs", [X], [y], ["x"], ["y"])
        #: ``y = output_matrix @ x``: every output is linear in the state, shape (6, nx).
        self.output_matrix = np.array(ca.Function("output_jacobian", [X], [ca.jacobian(y, X)])(
            np.zeros(self.nx)))
        Mc = ca.DM(self.consistent_mass_matrix)
        E = 0.5 * ca.bilin(Mc, zd, zd) + 0.5 * ca.bilin(ca.DM(self.stiffness_matrix), z, z)
        self.energy = ca.Function("energy", [X], [E], ["x"], ["E"])
        S = self.storage_mass_matrix
        Es = 0.5 * ca.bilin(ca.DM(S), zd, zd) + 0.5 * ca.bilin(ca.DM(self.stiffness_matrix), z, z)
        self.storage = ca.Function("storage", [X], [Es], ["x"], ["E"])
        self.momentum = ca.Function(
            "momentum", [X], [ca.dot(ca.DM(self.mass_matrix[0, :]), zd)], ["x"], ["P"])
        self._rest_linearization = None  # filled by the first linearize() at rest

    # -- numeric helpers ----------------------------------------------------------
    def _dynamics(self, X, u, Ft, Fd, v, linear=True):
        """``xdot`` as an SX expression; ``v`` maps run-time parameter names to numbers or symbols.

        ``linear=False`` drops the stiffness and damping forces and returns only the
        accelerations (nz,) due to the input, the disturbances and the drag: the part an
        exponential integrator does not treat exactly.
        """
        p, modes, N = self.params, self.modes, self.n_modes
        L = p.L
        b = ca.DM(modes.coupling)
        m = v["m_r"] / L
        m_a = 0.25 * np.pi * v["rho"] * v["C_a"] * v["d"] ** 2
        m_e = m + m_a
        k_d = 0.5 * v["rho"] * v["C_d"] * v["d"]
        stiff = v["EI"] * ca.DM(modes.stiffness)
        omega_clamped = ca.sqrt(v["EI"] * ca.DM(modes.beta**4) / m_e)
        modal_c = v["c"] * L + 2.0 * v["modal_damping_ratio"] * omega_clamped * m_e * L
        y_q, w_q = modes.quadrature(p.n_quad)
        Phi = ca.DM(modes.shape(y_q))  # (n_quad, N)
        z, zd = X[: N + 1], X[N + 1 :]
        q, qd = z[1:], zd[1:]
        vel = zd[0] + ca.mtimes(Phi, qd) - v["current_speed"]  # water-relative speed at the nodes
        weighted = k_d * ca.DM(w_q) * vel * ca.fabs(vel)  # k_d v|v| times the quadrature weight
        F_q = -ca.mtimes(Phi.T, weighted) + b / L * Fd
        if linear:
            F_q = F_q - modal_c * qd - stiff * q
        F_x = u + Ft
        if p.model == "faithful":
            a, g = v["m_t"] + v["m_r"], m * b
        else:
            a, g = v["m_t"] + v["m_r"] + m_a * L, m_e * b
            F_x = F_x - ca.sum1(weighted) + Fd
        # M = [[a, g^T], [m_e b, m_e L I]]: its inverse in closed form (Schur complement),
        # O(N) and valid for symbolic parameters too.
        h, D = m_e * b, m_e * L
        xdd = (F_x - ca.dot(g, F_q) / D) / (a - ca.dot(g, h) / D)
        qdd = (F_q - h * xdd) / D
        return ca.vertcat(zd, xdd, qdd) if linear else ca.vertcat(xdd, qdd)

    def param_vector(self, params: CraneParams | None = None) -> np.ndarray:
        """Run-time parameter vector of ``params`` for :attr:`rhs_parametric`, shape (n_p,).

        Raises
        ------
        ValueError
            If a structural field (``L``, ``n_modes``, ``n_quad``, ``model``) differs from
            this model's: those are built into the symbolic model.
        """
        params = self.params if params is None else params
        if not isinstance(params, CraneParams):
            raise ValueError(f"params must be a CraneParams, got {type(params).__name__}")
        # one getter per group (a closed loop of many draws asks for every draw's vector)
        if _STRUCTURAL(params) != _STRUCTURAL(self.params):
            for name in STRUCTURAL_PARAMETERS:
                if getattr(params, name) != getattr(self.params, name):
                    raise ValueError(
                        f"CraneParams.{name} = {getattr(params, name)!r} is not allowed here: it is "
                        f"structural and this model was built with {name} = {getattr(self.params, name)!r}")
        return np.array(_RUNTIME(params), dtype=float)

    @property
    def storage_mass_matrix(self) -> np.ndarray:
        """Symmetric positive-definite ``S`` of the variant's storage function [kg].

        Consistent: the mass matrix itself. Faithful: its trolley row scaled by ``m_e / m``,
        which makes it symmetric; then ``E_f = 1/2 z'^T S z' + 1/2 q^T K q`` obeys
        ``dE_f/dt = (m_e/m) x' (u + F_trolley) - q'^T C q' - (drag power on the modes)``.
        """
        S = self.mass_matrix.copy()
        if self.params.model == "faithful":
            p = self.params
            S[0, :] *= p.effective_mass_per_length / p.mass_per_length
        return S

    def rest_state(self, x0: float = 0.0) -> np.ndarray:
        """The rest state with the trolley at ``x0`` [m], shape (nx,)."""
        s = np.zeros(self.nx)
        s[0] = x0
        return s

    def measure(self, x) -> np.ndarray:
        """Measurements :data:`MEASUREMENT_LABELS` of states ``x``, shape (..., 5)."""
        return self.output(x)[..., :5]

    def output(self, x) -> np.ndarray:
        """Outputs :data:`OUTPUT_LABELS` of states ``x`` of shape (nx,) or (B, nx)."""
        x = np.asarray(x, dtype=float)
        y = np.array(self.outputs(x.reshape(-1, self.nx).T)).T
        return y.reshape(x.shape[:-1] + (len(OUTPUT_LABELS),))

    def linearize(self, x_eq=None, u_eq: float = 0.0) -> "LinearizedModel":
        """Exact symbolic Jacobians at ``(x_eq, u_eq)``.

        The linearization at rest (the default) is computed once per model and shared: its
        arrays are read-only (``np.array(lin.A)`` gives a writeable copy).

        Parameters
        ----------
        x_eq : array_like, shape (nx,), optional
            Linearization state (default: rest at ``x = 0``).
        u_eq : float
            Input [N].

        Returns
        -------
        LinearizedModel
            ``dx/dt = A dx + B du + Bd [F_trolley, F_dist]``, ``dy = C dx + D du`` with
            ``y`` the :data:`OUTPUT_LABELS`.
        """
        at_rest = x_eq is None and u_eq == 0.0
        if at_rest and self._rest_linearization is not None:
            return self._rest_linearization
        lin = self._linearization(self.rest_state() if x_eq is None else np.asarray(x_eq, dtype=float),
                                  u_eq)
        if at_rest:  # the model is immutable in spirit: the shared arrays must be too
            for m in (lin.A, lin.B, lin.Bd, lin.C, lin.D):
                m.flags.writeable = False
            self._rest_linearization = lin
        return lin

    def _linearization(self, x_eq: np.ndarray, u_eq: float) -> LinearizedModel:
        """Evaluate the Jacobians at ``(x_eq, u_eq)`` (uncached; see :meth:`linearize`)."""
        X = ca.SX.sym("x", self.nx)
        u, Ft, Fd = ca.SX.sym("u"), ca.SX.sym("Ft"), ca.SX.sym("Fd")
        f = self.rhs(X, u, Ft, Fd)
        y = self.outputs(X)
        jac = ca.Function(
            "linearization", [X, u, Ft, Fd],
            [ca.jacobian(f, X), ca.jacobian(f, u), ca.jacobian(f, ca.vertcat(Ft, Fd)),
             ca.jacobian(y, X), ca.jacobian(y, u)],
        )
        A, B, Bd, C, D = (np.array(m) for m in jac(x_eq, u_eq, 0.0, 0.0))
        return LinearizedModel(A=A, B=B, Bd=Bd, C=C, D=D, state_labels=self.state_labels,
                               output_labels=self.output_labels)

    def natural_frequencies(self, trolley: str = "free") -> np.ndarray:
        """Natural frequencies of the linearized model [Hz], ascending, rigid mode excluded.

        Parameters
        ----------
        trolley : {"free", "fixed"}
            ``"fixed"`` holds the trolley still (``x'' = 0``): the clamped load alone.
        """
        if trolley == "free":
            lam = np.linalg.eigvals(self.linearize().A)
        elif trolley == "fixed":
            M, C, K = (a[1:, 1:] for a in (self.mass_matrix, self.damping_matrix,
                                             self.stiffness_matrix))
            n = self.n_modes
            Minv = np.linalg.inv(M)
            A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
            lam = np.linalg.eigvals(A)
        else:
            raise ValueError(f"trolley = {trolley!r} is not allowed: must be 'free' or 'fixed'")
        w = np.abs(lam[lam.imag > 0])  # one of each complex pair: |lambda| = omega_n
        return np.sort(w) / (2 * np.pi)

    @property
    def max_frequency(self) -> float:
        """Largest undamped natural frequency [rad/s] (sets the integration step)."""
        return max_frequency(self.params, self.modes)

    def __repr__(self):
        return f"CraneModel({self.params!r})"


def state_size(params: CraneParams) -> int:
    """Length ``nx = 2 (N + 1)`` of the state of a model of ``params`` (trolley and N modes, then
    their velocities), without building the model."""
    return 2 * (params.n_modes + 1)


def modal_matrices(p: CraneParams, modes: CantileverModes | None = None):
    """Mass, damping and stiffness matrices of ``M z'' + C z' + K z = forces`` at rest.

    Parameters
    ----------
    p : CraneParams
    modes : CantileverModes, optional
        Built from ``p`` if not given.

    Returns
    -------
    M, C, K : ndarray, shape (N+1, N+1)
        ``M`` [kg] (non-symmetric for the faithful variant), ``C`` [N s/m] (the drag has zero
        slope at rest), ``K`` [N/m].
    """
    modes = CantileverModes(p.n_modes, p.L) if modes is None else modes
    N, L, b = p.n_modes, p.L, modes.coupling
    m, m_a, m_e = p.mass_per_length, p.added_mass_per_length, p.effective_mass_per_length
    M = np.zeros((N + 1, N + 1))
    if p.model == "faithful":
        M[0, 0], M[0, 1:] = p.total_mass, m * b
    else:
        M[0, 0], M[0, 1:] = p.total_mass + m_a * L, m_e * b
    M[1:, 0] = m_e * b
    M[1:, 1:] = m_e * L * np.eye(N)
    omega_clamped = np.sqrt(p.EI * modes.beta**4 / m_e)
    C = np.diag(np.r_[0.0, p.c * L + 2.0 * p.modal_damping_ratio * omega_clamped * m_e * L])
    K = np.diag(np.r_[0.0, p.EI * modes.stiffness])
    return M, C, K


def max_frequency(p: CraneParams, modes: CantileverModes | None = None) -> float:
    """Largest undamped natural frequency of the model at rest [rad/s] (sets the RK4 step)."""
    M, _, K = modal_matrices(p, modes)
    return float(np.sqrt(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, K))))))


@dataclass(frozen=True)
class LinearizedModel:
    """A linearization ``dx' = A dx + B du + Bd dF``, ``dy = C dx + D du``.

    Attributes
    ----------
    A : ndarray, shape (nx, nx)
    B : ndarray, shape (nx, 1)
        Input matrix for ``u`` [N].
    Bd : ndarray, shape (nx, 2)
        Disturbance matrix for ``[F_trolley, F_dist]`` [N].
    C : ndarray, shape (6, nx)
        Output matrix for :data:`OUTPUT_LABELS`.
    D : ndarray, shape (6, 1)
    """

    A: np.ndarray
    B: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_labels: tuple
    output_labels: tuple

    def to_statespace(self):
        """The same system as a ``control.StateSpace`` (input ``u``, outputs named)."""
        import control  # deferred: python-control is slow to import

        return control.ss(self.A, self.B, self.C, self.D, inputs=["u"],
                          outputs=list(self.output_labels), states=list(self.state_labels))

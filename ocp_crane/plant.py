"""The plant stepper: one controller period under a zero-order-held input.

Within the period ``[t0, t0 + dt]`` the disturbance is evaluated continuously at every
Runge-Kutta stage, so an 8 Hz force sampled by a 10 Hz controller does not alias to 2 Hz (docs/decisions.md#sampling-and-integration).
The forcing of each channel (trolley, distributed) is a sum of sinusoids plus a value
held over the period (a noise sample redrawn every period, docs/decisions.md#scenario-definitions)::

    F(t) = sum_k a_k sin(2 pi f_k t + phi_k) + c

Its coefficients are one flat vector per run, laid out by :func:`forcing_vector`.
"""

from __future__ import annotations

import math
import threading
import types
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .batched import matvec_rows
from .blas import one_thread
from .kernel import PlantKernel
from .model import RUNTIME_PARAMETERS, STRUCTURAL_PARAMETERS, CraneModel, max_frequency
from .params import CraneParams

__all__ = ["Plant", "RunStepper", "Sinusoid", "forcing_vector", "SimulationDiverged", "StateEnvelope", "substeps_for",
           "ETD_MAX_STEP", "RK4_OMEGA_H", "RK4_MAX_OMEGA_H"]


#: Largest ETDRK4 step [s]: resolves an 8 Hz force to ~1e-4 (the linear part is exact).
ETD_MAX_STEP = 0.025
#: RK4's target ``h omega_max`` for the automatic substep.
RK4_OMEGA_H = 1.0
#: Largest ``h omega_max`` an RK4 substep may reach (RK4 is stable to 2.83: a margin).
RK4_MAX_OMEGA_H = 2.5


def substeps_for(method: str, dt: float, omega_max: float = 0.0, *, omega_h: float = RK4_OMEGA_H) -> int:
    """The substep rule: how many substeps integrate a period ``dt`` [s] by default.

    ``"etdrk4"`` integrates the linear part exactly, so its substep only has to resolve the
    forcing and the drag: ``ceil(dt / ETD_MAX_STEP)``. ``"rk4"`` is bounded by the fastest
    mode ``omega_max`` [rad/s]: ``ceil(dt omega_max / omega_h)``, so that ``h omega_max <= omega_h``.
    Everything that chooses a substep (a plant, a campaign's plant for its stiffest draw, the
    NMPC's prediction model) asks this function.
    """
    if method == "rk4":
        return max(1, math.ceil(dt * omega_max / omega_h))
    return max(1, math.ceil(dt / ETD_MAX_STEP))

#: Parameter sets whose set-up (matrix exponentials, kernel constants) a plant keeps.
_SETUP_CACHE_SIZE = 4096


class SimulationDiverged(RuntimeError):
    """A simulation produced a non-finite state or left the :class:`StateEnvelope`.

    Attributes
    ----------
    time : float
        Time [s] at which the bad state was found.
    state : str
        Label of the first offending state.
    run : int
        Index of the run in the batch.
    """

    def __init__(self, message, *, time, state, run):
        super().__init__(message)
        self.time, self.state, self.run = time, state, run


@dataclass(frozen=True)
class Sinusoid:
    """``amplitude * sin(2 pi frequency t + phase)``: amplitude [N], frequency [Hz], phase [rad]."""

    amplitude: float
    frequency: float
    phase: float = 0.0


@dataclass(frozen=True, kw_only=True)
class StateEnvelope:
    """Bounds outside which a state is taken to have diverged.

    Parameters
    ----------
    position : float
        Largest ``|x|`` [m].
    velocity : float
        Largest ``|x'|`` and ``|q_i'|`` [m/s].
    modal : float
        Largest ``|q_i|`` [m] (the tip deflection is ``2 |q|`` per mode).
    """

    position: float = 1e3
    velocity: float = 1e2
    modal: float = 1e2


def forcing_vector(trolley=(), distributed=(), *, trolley_held=0.0, distributed_held=0.0,
                   n_sines: int = 3) -> np.ndarray:
    """Flat forcing coefficients for :meth:`Plant.step`.

    Parameters
    ----------
    trolley, distributed : sequence of Sinusoid
        Sinusoids of the force on the trolley and of the total uniform load on the cable.
    trolley_held, distributed_held : float
        Values [N] held over the period.
    n_sines : int
        Sinusoid slots per channel (the plant's ``n_sines``).

    Returns
    -------
    ndarray, shape (2 * (3 n_sines + 1),)
        ``[a_1..a_K, f_1..f_K, phi_1..phi_K, c]`` for the trolley, then the same for the cable.
    """
    out = []
    for sines, held, name in ((trolley, trolley_held, "trolley"),
                              (distributed, distributed_held, "distributed")):
        sines = tuple(sines)
        if len(sines) > n_sines:
            raise ValueError(f"{name} has {len(sines)} sinusoids: at most n_sines = {n_sines}")
        a = np.zeros(n_sines)
        f = np.zeros(n_sines)
        ph = np.zeros(n_sines)
        for k, s in enumerate(sines):
            a[k], f[k], ph[k] = s.amplitude, s.frequency, s.phase
        out += [a, f, ph, [held]]
    return np.concatenate(out).astype(float)


class Plant:
    """Advance the crane by one controller period ``dt`` under a zero-order-held input.

    Two fixed-step integrators of the symbolic model:

    ``"etdrk4"`` (default)
        Exponential time differencing RK4 (Cox & Matthews 2002) on ``x' = A(p) x + n(x, t)``:
        the linear part (stiffness, damping, coupling; the drag has no slope at rest) is
        integrated exactly by matrix exponentials computed once per parameter vector, so the
        stiff high modes set no step limit; the drag, input and forcing go through RK4-like
        stages. Substep ``<= 25 ms`` (4 per 0.1 s period) resolves an 8 Hz force.
    ``"rk4"``
        Classical Runge-Kutta 4 with the substep chosen from the fastest mode,
        ``h omega_max <= omega_h`` (stability limit 2.83).

    Measured on a bang-bang move with an 8 Hz force near mode 3, against a 384-substep RK4
    reference: ETDRK4 with 4 substeps has state error 2.1e-4 and is ~1.7x faster than RK4
    with 12 substeps (state error 2.8e-3, concentrated in the 18 Hz fourth mode).

    Compiled (the default), every step goes through the batched kernel
    (:mod:`ocp_crane.kernel`): C generated from the same symbolic substep, the runs innermost,
    a run's bits independent of its batch. :meth:`step` is the array interface;
    :meth:`bind` binds the arrays of a whole closed loop once, so that a step is one call
    without conversion; :meth:`prepare` does the per-run set-up (matrix exponentials and
    the kernel's constants) of many parameter sets at once.

    Parameters
    ----------
    model : CraneModel
        The crane.
    dt : float
        Controller period [s], > 0.
    substeps : int, optional
        Substeps per period; by default ``ceil(dt / 0.025)`` for ETDRK4 and
        ``ceil(dt * omega_max / omega_h)`` for RK4.
    omega_h : float
        RK4 only: target ``h * omega_max`` for the automatic substep (:func:`substeps_for`), in
        (0, :data:`RK4_MAX_OMEGA_H`].
    n_sines : int
        Sinusoid slots per forcing channel.
    compiled : bool
        Step through the compiled kernel (cached on disk); ``False`` evaluates
        :attr:`step_function` in the CasADi virtual machine (slow: the reference).
    envelope : StateEnvelope, optional
        Bounds for :meth:`check`.
    method : {"etdrk4", "rk4"}
        The integrator.

    Attributes
    ----------
    step_function : casadi.Function
        The period map ``x1 = step(x0, u, t0, forcing, p[, etd])`` in the CasADi virtual
        machine (symbolic: the floors' NLP differentiates it); ``x0`` (nx,), ``u`` [N],
        ``t0`` [s], ``forcing`` (n_forcing,), ``p`` run-time parameters, ``etd`` the
        ETDRK4 matrices (:meth:`etd_coefficients`). The kernel integrates the same substep
        and agrees with it to ~1e-14 (its forcing times are computed in another order).
    kernel : ocp_crane.kernel.PlantKernel or None
        The compiled kernel (``None`` with ``compiled=False`` or without a C compiler).

    Examples
    --------
    >>> plant = Plant(CraneModel(), dt=0.1)
    >>> x1 = plant.step(plant.model.rest_state(), 200.0, 0.0, plant.no_forcing)
    >>> bool(x1[plant.model.nz] > 0)   # the trolley starts moving
    True
    """

    def __init__(self, model: CraneModel, dt: float = 0.1, *, substeps: int | None = None,
                 omega_h: float = RK4_OMEGA_H, n_sines: int = 3, compiled: bool = True,
                 envelope: StateEnvelope | None = None, method: str = "etdrk4"):
        if not isinstance(model, CraneModel):
            raise ValueError(f"model must be a CraneModel, got {type(model).__name__}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} is not allowed: must be finite and > 0")
        if not (isinstance(omega_h, (int, float)) and 0 < omega_h <= RK4_MAX_OMEGA_H):
            raise ValueError(f"omega_h = {omega_h!r} is not allowed: must be in (0, {RK4_MAX_OMEGA_H}]")
        if method not in ("rk4", "etdrk4"):
            raise ValueError(f"method = {method!r} is not allowed: must be 'rk4' or 'etdrk4'")
        if substeps is None:
            substeps = substeps_for(method, dt, model.max_frequency if method == "rk4" else 0.0, omega_h=omega_h)
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps = {substeps!r} is not allowed: must be an integer >= 1")
        if not isinstance(n_sines, int) or n_sines < 1:
            raise ValueError(f"n_sines = {n_sines!r} is not allowed: must be an integer >= 1")
        self.model = model
        self.method = method
        self.dt = float(dt)
        self.substeps = substeps
        self.n_sines = n_sines
        self.n_forcing = 2 * (3 * n_sines + 1)
        self.envelope = envelope or StateEnvelope()
        self.no_forcing = np.zeros(self.n_forcing)
        self.default_params = model.param_vector()
        self.step_function = self._period_function()
        self.kernel = _kernel(self) if compiled else None
        # per-thread call buffers: a Plant may be shared by threads
        self._local = threading.local()
        self._setup_cache: dict = {}  # parameter bytes -> (ETD coefficients, kernel constants)
        self._setup_lock = threading.Lock()
        self._linear_part = None
        self._vm_step = None
        nz = model.nz
        limits = np.empty(model.nx)
        limits[0], limits[1:nz] = self.envelope.position, self.envelope.modal
        limits[nz:] = self.envelope.velocity
        self._limits = limits

    # -- the symbolic step ------------------------------------------------------------
    @property
    def n_coefficients(self) -> int:
        """Length of a run's integrator coefficients: the ETDRK4 matrices, or the RK4 substep."""
        nx, nz = self.model.nx, self.model.nz
        return 2 * nx * nx + 4 * nx * nz if self.method == "etdrk4" else 1

    def _substep(self, x, u, ft, fd, prm, co):
        """The state after one substep (SX): ``ft``, ``fd`` the forcing at its start, middle
        and end; ``co`` the ETDRK4 matrices (:meth:`etd_coefficients`) or, for RK4, ``[h]``."""
        model = self.model
        if self.method == "rk4":
            h = co[0]

            def rhs(xx, j):
                return model.rhs_parametric(xx, u, ft[j], fd[j], prm)

            k1 = rhs(x, 0)
            k2 = rhs(x + 0.5 * h * k1, 1)
            k3 = rhs(x + 0.5 * h * k2, 1)
            k4 = rhs(x + h * k3, 2)
            return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        # Cox & Matthews (2002) ETDRK4 on x' = A(p) x + n(x, t): the linear part (stiffness,
        # damping, coupling) is exact through matrix exponentials computed per parameter
        # vector (:meth:`etd_coefficients`); the drag, input and forcing go through RK4-like
        # stages. The nonlinear term only has acceleration rows, so the phi-matrices are
        # needed on those nz columns only.
        nx, nz = model.nx, model.nz
        sizes = [nx * nx, nx * nx, nx * nz, nx * nz, nx * nz, nx * nz]
        offs = np.cumsum([0] + sizes)
        shapes = [(nx, nx), (nx, nx)] + [(nx, nz)] * 4
        E, E2, Q, F1, F2, F3 = (ca.reshape(co[offs[i]:offs[i + 1]], *shapes[i]) for i in range(6))

        def n(xx, j):
            return model.nonlinear_parametric(xx, u, ft[j], fd[j], prm)

        Nu = n(x, 0)
        E2x = ca.mtimes(E2, x)
        a = E2x + ca.mtimes(Q, Nu)
        Na = n(a, 1)
        b = E2x + ca.mtimes(Q, Na)
        Nb = n(b, 1)
        cc = ca.mtimes(E2, a) + ca.mtimes(Q, 2 * Nb - Nu)
        Nc = n(cc, 2)
        return ca.mtimes(E, x) + ca.mtimes(F1, Nu) + ca.mtimes(F2, Na + Nb) + ca.mtimes(F3, Nc)

    def _symbols(self):
        nx = self.model.nx
        return (ca.SX.sym("x", nx), ca.SX.sym("u"), ca.SX.sym("p", len(RUNTIME_PARAMETERS)))

    def substep_function(self) -> ca.Function:
        """One substep with the forcing given at its start, middle and end (what the kernel compiles).

        Returns
        -------
        casadi.Function
            ``x1 = substep(x, u, F_trolley, F_dist, p, coefficients)``: state (nx,), input [N],
            forcing values (3,) [N] at ``t, t + h/2, t + h``, run-time parameters (n_p,) and
            the integrator's coefficients (:attr:`n_coefficients`,).
        """
        x, u, prm = self._symbols()
        ft, fd = ca.SX.sym("F_trolley", 3), ca.SX.sym("F_dist", 3)
        co = ca.SX.sym("coefficients", self.n_coefficients)
        name = f"plant_{self.method}_{self.model.params.model}"
        return ca.Function(name, [x, u, ft, fd, prm, co], [self._substep(x, u, ft, fd, prm, co)],
                           ["x", "u", "F_trolley", "F_dist", "p", "coefficients"], ["x1"])

    def _period_function(self) -> ca.Function:
        nx, K, h = self.model.nx, self.n_sines, self.dt / self.substeps
        x, u, prm = self._symbols()
        t = ca.SX.sym("t")
        c = ca.SX.sym("forcing", self.n_forcing)

        def force(tt, off):
            a, f, ph, held = c[off:off + K], c[off + K:off + 2 * K], c[off + 2 * K:off + 3 * K], c[off + 3 * K]
            return ca.sum1(a * ca.sin(2 * math.pi * f * tt + ph)) + held

        times = (t, t + 0.5 * h, t + h)
        ft = [force(tt, 0) for tt in times]
        fd = [force(tt, 3 * K + 1) for tt in times]
        etd = self.method == "etdrk4"
        co = ca.SX.sym("etd", self.n_coefficients) if etd else [h]
        args = [x, u, t, c, prm] + ([co] if etd else [])
        substep = ca.Function(f"{self.method}_substep", args, [self._substep(x, u, ft, fd, prm, co)])
        acc = substep.mapaccum(f"{self.method}_loop", self.substeps)
        X0 = ca.MX.sym("x0", nx)
        U, T0, C = ca.MX.sym("u"), ca.MX.sym("t0"), ca.MX.sym("forcing", self.n_forcing)
        Pm = ca.MX.sym("p", len(RUNTIME_PARAMETERS))
        n = self.substeps
        times = T0 + h * ca.DM(np.arange(n)).T
        ins, names = [X0, U, T0, C, Pm], ["x0", "u", "t0", "forcing", "p"]
        rep = [ca.repmat(U, 1, n), times, ca.repmat(C, 1, n), ca.repmat(Pm, 1, n)]
        if etd:
            Co = ca.MX.sym("etd", self.n_coefficients)
            ins, names, rep = ins + [Co], names + ["etd"], rep + [ca.repmat(Co, 1, n)]
        xs = acc(X0, *rep)
        return ca.Function("plant_step_etd" if etd else "plant_step", ins, [xs[:, -1]], names, ["x1"])

    # -- per-run set-up -------------------------------------------------------------
    def etd_coefficients(self, p: np.ndarray) -> np.ndarray:
        """The ETDRK4 step's constant matrices for run-time parameters ``p`` (the ``etd`` input of
        :attr:`step_function`).

        Parameters
        ----------
        p : ndarray, shape (n_p,)
            Run-time parameters (:meth:`param_vector`).

        Returns
        -------
        ndarray, shape (2 nx^2 + 4 nx nz,)
            ``e^{Ah}``, ``e^{Ah/2}`` and the phi-matrices on the acceleration columns, each
            flattened column-major, concatenated; cached per ``p`` (the same bits as
            :meth:`prepare` computes for a batch).
        """
        if self.method != "etdrk4":
            raise ValueError(f"etd_coefficients: this plant integrates with {self.method!r}, not 'etdrk4'")
        p = np.ascontiguousarray(p, dtype=float)
        return self._setup(p.reshape(1, -1))[0][0]

    def prepare(self, params) -> np.ndarray:
        """Run-time parameters of a batch of parameter sets, with their set-up done at once.

        The set-up of a parameter set (the ETDRK4 matrix exponentials, the kernel's per-run
        constants) is computed here for every set not seen before, stacked (one exponential
        call for the batch, one BLAS thread), and kept for :meth:`step` and :meth:`bind`.

        Parameters
        ----------
        params : sequence of CraneParams, or array_like, shape (n, n_p)
            Parameter sets (checked by :meth:`param_vector`), or their vectors.

        Returns
        -------
        ndarray, shape (n, n_p)
        """
        if isinstance(params, np.ndarray) and params.ndim == 2:
            P = np.ascontiguousarray(params, dtype=float)
            if P.shape[1] != len(RUNTIME_PARAMETERS):
                raise ValueError(f"params has shape {P.shape}: expected (n, {len(RUNTIME_PARAMETERS)})")
        else:
            P = np.stack([self.param_vector(p) for p in params])
        self._setup(P)
        return P

    def _setup(self, P: np.ndarray):
        """``(coefficients (n, n_co), constants (n, n_c) or None)`` of parameter vectors ``P`` (n, n_p),
        computed for the missing ones in one batch and cached."""
        keys = [row.tobytes() for row in P]
        cache, found, missing = self._setup_cache, {}, []
        for k in dict.fromkeys(keys):
            hit = cache.get(k)  # another thread may clear the cache meanwhile: get, never index
            if hit is None:
                missing.append(k)
            else:
                found[k] = hit
        if missing:
            Pm = np.stack([np.frombuffer(k) for k in missing])
            co = self._etd_rows(Pm) if self.method == "etdrk4" else np.full((len(Pm), 1), self.dt / self.substeps)
            co.flags.writeable = False  # shared by every caller: read-only
            const = [None] * len(Pm)
            if self.kernel is not None:
                const = self.kernel.constants(Pm, co)
                const.flags.writeable = False
            new = {k: (c, k_c) for k, c, k_c in zip(missing, co, const)}
            with self._setup_lock:
                if len(cache) + len(new) > _SETUP_CACHE_SIZE:
                    cache.clear()
                cache.update(new)
            found.update(new)
        rows = [found[k] for k in keys]
        return [r[0] for r in rows], [r[1] for r in rows]

    def _etd_rows(self, P: np.ndarray) -> np.ndarray:
        # The linear part A(p) from the symbolic model (its Jacobian at rest with the drag off:
        # the drag is in the nonlinear term), evaluated for the whole batch in one call.
        model = self.model
        nx, nz, h = model.nx, model.nz, self.dt / self.substeps
        if self._linear_part is None:
            x, _, prm = self._symbols()
            i = RUNTIME_PARAMETERS.index("C_d")
            xdot = model.rhs_parametric(x, 0, 0, 0, ca.vertcat(prm[:i], 0, prm[i + 1:]))
            A = ca.substitute(ca.jacobian(xdot, x), x, ca.DM.zeros(nx))
            self._linear_part = ca.Function("linear_part", [prm], [ca.vec(A)])
        from scipy.linalg import expm  # deferred: scipy.linalg is slow to import

        n = len(P)
        A = np.array(self._linear_part(ca.DM(P.T))).T.reshape(n, nx, nx).transpose(0, 2, 1)

        def phis(Z, order):
            # exp of [[Z, S, 0..], [0, 0, I, ..], ..., [0, .., 0]] (S selects the nz
            # acceleration columns) holds e^Z and phi_k(Z) S, k = 1..order: an
            # (nx + order nz)-square exponential instead of (order + 1) nx; one call for
            # the batch (scipy exponentiates each matrix on its own: the same bits as alone).
            m = nx + order * nz
            W = np.zeros((n, m, m))
            W[:, :nx, :nx] = Z
            W[:, nz:nx, nx:nx + nz] = np.eye(nz)
            for k in range(1, order):
                W[:, nx + (k - 1) * nz:nx + k * nz, nx + k * nz:nx + (k + 1) * nz] = np.eye(nz)
            Ew = expm(W)
            return [Ew[:, :nx, :nx]] + [Ew[:, :nx, nx + k * nz:nx + (k + 1) * nz] for k in range(order)]

        # one BLAS thread: bits independent of the thread count, and no overhead on small products
        with one_thread():
            E, p1, p2, p3 = phis(A * h, 3)
            E2, q1 = phis(A * (h / 2), 1)
        Q = (h / 2) * q1  # the nonlinear term lives in the acceleration rows
        F1 = h * (p1 - 3 * p2 + 4 * p3)
        F2 = 2 * h * (p2 - 2 * p3)
        F3 = h * (4 * p3 - p2)
        # each matrix flattened column-major, as the symbolic step reshapes them
        return np.concatenate([m.transpose(0, 2, 1).reshape(n, -1) for m in (E, E2, Q, F1, F2, F3)], axis=1)

    def param_vector(self, params: CraneParams | None = None) -> np.ndarray:
        """Run-time parameters of ``params`` for :meth:`step`, checked against this plant.

        Parameters
        ----------
        params : CraneParams, optional
            Default: the model's own.

        Returns
        -------
        ndarray, shape (n_p,)
            Values of :data:`ocp_crane.model.RUNTIME_PARAMETERS`.

        Raises
        ------
        ValueError
            If a structural field differs from the model's, or (``method="rk4"``) if the
            parameters make the fastest mode too fast for the substep (``h omega_max > 2.5``).
        """
        vec = self.model.param_vector(params)
        if self.method == "rk4" and params is not None and params is not self.model.params:
            w = max_frequency(params, self.model.modes)
            h = self.dt / self.substeps
            if h * w > RK4_MAX_OMEGA_H:
                raise ValueError(
                    f"CraneParams with EI = {params.EI!r} give omega_max = {w:.4g} rad/s: too fast for "
                    f"this plant's RK4 substep h = {h:.4g} s (needs h omega_max <= {RK4_MAX_OMEGA_H}); build the "
                    f"Plant with more substeps")
        return vec

    # -- stepping ---------------------------------------------------------------------
    def step(self, x, u, t0: float, forcing=None, params=None) -> np.ndarray:
        """Advance one period.

        Parameters
        ----------
        x : array_like, shape (nx,) or (B, nx)
            State at ``t0``.
        u : float or array_like, shape (B,)
            Input [N], held over the period.
        t0 : float
            Start of the period [s].
        forcing : array_like, shape (n_forcing,) or (B, n_forcing), optional
            Forcing coefficients (:func:`forcing_vector`); none by default.
        params : array_like, shape (n_p,) or (B, n_p), optional
            Run-time parameters from :meth:`param_vector` (per run in a batch); by default
            the model's own.

        Returns
        -------
        ndarray, same shape as ``x``
            State at ``t0 + dt``.
        """
        x = np.asarray(x, dtype=float)
        forcing = self.no_forcing if forcing is None else np.asarray(forcing, dtype=float)
        p = self.default_params if params is None else np.asarray(params, dtype=float)
        u = np.asarray(u, dtype=float)
        nx = self.model.nx
        if (self.kernel is not None and x.shape == (nx,) and u.ndim == 0 and forcing.shape == self.no_forcing.shape
                and p.shape == self.default_params.shape):  # one run (an environment, a replay): the short way
            buf = self._buffers(1)
            buf.x1[:] = x
            buf.u1[0] = u
            buf.f1[:] = forcing
            buf.batch.use(self._blocked(p, 1))
            buf.batch.step(0, float(t0))
            return buf.out1.copy()
        if x.shape[-1:] != (nx,) or x.ndim > 2:
            raise ValueError(f"x has shape {x.shape}: expected ({nx},) or (B, {nx})")
        B = x.shape[0] if x.ndim == 2 else 1
        for name, arr, width in (("forcing", forcing, self.n_forcing), ("params", p, len(self.default_params))):
            if arr.shape[-1:] != (width,) or arr.ndim > 2 or (arr.ndim == 2 and arr.shape[0] not in (1, B)):
                raise ValueError(f"{name} has shape {arr.shape}: expected ({width},) or ({B}, {width})")
        if u.size not in (1, B):
            raise ValueError(f"u has shape {u.shape}: expected a scalar or ({B},)")
        if self.kernel is None:
            out = self._step_vm(x.reshape(B, nx), u, float(t0), forcing, p)
        else:
            buf = self._buffers(B)
            buf.x[0] = x
            buf.u[0] = u.reshape(-1)
            buf.f[0] = forcing
            buf.batch.use(self._blocked(p, B))
            buf.batch.step(0, float(t0))
            out = buf.out[0].copy()
        return out if x.ndim == 2 else out[0]

    def bind(self, params=None, *, x, u, forcing, out, outputs=None, forces=None):
        """Bind the arrays of a batch of runs for many steps without conversion.

        Every array has the sample on its first axis and the run on its second (any strides:
        views of a closed loop's storage, broadcast forcing). ``B`` is ``x.shape[1]``.

        Parameters
        ----------
        params : array_like, shape (n_p,) or (B, n_p), optional
            Run-time parameters, shared or per run (default the model's own).
        x : ndarray, shape (n_k, B, nx)
            State at sample ``k``.
        u : ndarray, shape (n_k, B)
            Input [N] over period ``k``.
        forcing : ndarray, shape (n_k, B, n_forcing)
            Forcing coefficients of period ``k``.
        out : ndarray, shape (n_k, B, nx)
            Where the state at ``k + 1`` is written.
        outputs : ndarray, shape (n_k, B, ny), optional
            Where its outputs ``C x`` (:attr:`CraneModel.output_matrix`, the order of
            :func:`ocp_crane.batched.matvec_rows`) are written.
        forces : ndarray, shape (n_k, B, 2), optional
            Where ``[F_trolley, F_dist]`` [N] at the period's start is written (:meth:`force`
            at ``t0``, as the integrator evaluates it).

        Returns
        -------
        BoundBatch
            ``bound.step(k, t0)`` advances sample ``k`` (start time ``t0`` [s]) and returns
            the number of runs whose new state is out of the envelope or not finite (then
            :meth:`check` names them).
        """
        B = x.shape[1]
        p = self.default_params if params is None else np.asarray(params, dtype=float)
        if p.ndim == 2 and p.shape[0] != B or p.shape[-1] != len(self.default_params):
            raise ValueError(f"params has shape {p.shape}: expected ({len(self.default_params)},) or "
                             f"({B}, {len(self.default_params)})")
        if self.kernel is None:
            return _VmBatch(self, p, x=x, u=u, forcing=forcing, out=out, outputs=outputs, forces=forces)
        return self.kernel.bind(B, self._blocked(p, B), x=x, u=u, forcing=forcing, out=out, outputs=outputs,
                                forces=forces,
                                substeps=self.substeps, h=self.dt / self.substeps,
                                output_matrix=self.model.output_matrix, limits=self._limits)

    def bind_run(self, params=None, *, forcing, x0) -> "RunStepper":
        """One run's whole episode bound to the kernel: the one-run path of an environment.

        Parameters
        ----------
        params : array_like, shape (n_p,), optional
            Run-time parameters (default the model's own).
        forcing : array_like, shape (K, n_forcing)
            Forcing coefficients of each period.
        x0 : array_like, shape (nx,)
            State at sample 0.

        Returns
        -------
        RunStepper
        """
        return RunStepper(self, params, forcing, x0)

    def _blocked(self, p: np.ndarray, B: int) -> np.ndarray:
        # the kernel's constants laid out for B runs (one block for shared parameters);
        # the same parameters come back at every step of a run: keep the last layout
        local = self._local
        key = (p.tobytes(), p.ndim, B)
        if getattr(local, "blocked_key", None) != key:
            rows = np.stack(self._setup(p.reshape(-1, p.shape[-1]))[1])
            local.blocked = self.kernel.blocked(rows if p.ndim == 2 and len(rows) == B else rows[:1])
            local.blocked_key = key
        return local.blocked

    def _buffers(self, B: int):
        # per-thread arrays bound once per batch size: a call copies into them
        local = self._local
        bufs = getattr(local, "buffers", None)
        if bufs is None:
            bufs = local.buffers = {}
        buf = bufs.get(B)
        if buf is None:
            if len(bufs) > 8:
                bufs.clear()
            nx = self.model.nx
            buf = bufs[B] = types.SimpleNamespace()
            buf.x, buf.out = np.zeros((1, B, nx)), np.zeros((1, B, nx))
            buf.u, buf.f = np.zeros((1, B)), np.zeros((1, B, self.n_forcing))
            buf.batch = self.bind(self.default_params, x=buf.x, u=buf.u, forcing=buf.f, out=buf.out)
            buf.x1, buf.u1, buf.f1, buf.out1 = buf.x[0, 0], buf.u[0], buf.f[0, 0], buf.out[0, 0]  # B = 1 views
        return buf

    def _step_vm(self, X, u, t0, forcing, p):
        # the CasADi virtual machine, column by column (the reference of the kernel)
        B = X.shape[0]
        U = np.broadcast_to(np.asarray(u, dtype=float).reshape(-1), (B,)).reshape(1, B)
        C = np.ascontiguousarray(np.broadcast_to(forcing, (B, self.n_forcing)).T)
        P = p.reshape(-1, 1) if p.ndim == 1 else np.ascontiguousarray(np.broadcast_to(p, (B, p.shape[-1])).T)
        extra = ()
        if self.method == "etdrk4":
            extra = (np.stack(self._setup(np.ascontiguousarray(P.T))[0], axis=1),)
        if self._vm_step is None:  # the same expressions inlined into one SX graph: 1.4x faster in the VM
            self._vm_step = self.step_function.expand()
        return np.array(self._vm_step(np.ascontiguousarray(X.T), U, t0, C, P, *extra)).T

    def force(self, t, forcing) -> np.ndarray:
        """Evaluate the forcing at times ``t``.

        Parameters
        ----------
        t : float or ndarray
            Time(s) [s], broadcast against the leading dimensions of ``forcing``.
        forcing : array_like, shape (..., n_forcing)

        Returns
        -------
        ndarray, shape (..., 2)
            ``[F_trolley, F_dist]`` [N].
        """
        c = np.asarray(forcing, dtype=float)
        K = self.n_sines
        t = np.asarray(t, dtype=float)[..., None]
        out = []
        for off in (0, 3 * K + 1):
            held = c[..., off + 3 * K]
            # slots with no amplitude anywhere add nothing: left out (most scenarios use one or two)
            active = off + np.flatnonzero(np.any(c[..., off:off + K] != 0, axis=tuple(range(c.ndim - 1))))
            if active.size == 0:
                out.append(np.broadcast_to(held, np.broadcast_shapes(held.shape, t.shape[:-1])))
                continue
            a, f, ph = c[..., active], c[..., active + K], c[..., active + 2 * K]
            out.append((a * np.sin(2 * np.pi * f * t + ph)).sum(-1) + held)
        return np.stack(out, axis=-1)

    def check(self, x, t: float) -> None:
        """Raise :class:`SimulationDiverged` if a state is non-finite or out of the envelope.

        Parameters
        ----------
        x : ndarray, shape (nx,) or (B, nx)
        t : float
            Time of ``x`` [s], for the message.
        """
        x2 = np.atleast_2d(x)
        bad = ~(np.abs(x2) <= self._limits)  # NaN compares False: caught too
        if bad.any():
            run, idx = np.argwhere(bad)[0]
            label = self.model.state_labels[idx]
            value = x2[run, idx]
            why = "is not finite" if not np.isfinite(value) else (
                f"left the envelope |{label}| <= {self._limits[idx]:g}")
            raise SimulationDiverged(
                f"simulation diverged at t = {t:.4f} s: state {label} = {value:.6g} {why}"
                + (f" (run {run} of the batch)" if x2.shape[0] > 1 else ""),
                time=t, state=label, run=int(run))


class RunStepper:
    """One run stepped through arrays bound once (:meth:`Plant.bind_run`).

    A step writes the input, makes one kernel call and returns the number of bad runs: no
    argument conversion, no allocation. The trajectory is kept: ``states[k]`` (nx,) and
    ``outputs[k]`` (ny,) (``C x``, the fixed order of :func:`ocp_crane.batched.matvec_rows`,
    the same bits as :func:`~studies.run.simulation.closed_loop` stores) for ``k = 0..K``.
    """

    def __init__(self, plant: Plant, params, forcing, x0):
        model = plant.model
        F = np.asarray(forcing, dtype=float)
        if F.ndim != 2 or F.shape[1] != plant.n_forcing or F.shape[0] < 1:
            raise ValueError(f"forcing has shape {F.shape}: expected (K, {plant.n_forcing}) with K >= 1")
        K = F.shape[0]
        p = plant.default_params if params is None else np.asarray(params, dtype=float)
        if p.shape != plant.default_params.shape:
            raise ValueError(f"params has shape {p.shape}: expected ({len(plant.default_params)},)")
        self.n_periods, self.dt = K, plant.dt
        self._states = np.empty((K + 1, 1, model.nx))
        self._outputs = np.empty((K + 1, 1, model.output_matrix.shape[0]))
        self._states[0, 0] = x0
        matvec_rows(self._states[0], model.output_matrix, out=self._outputs[0])
        self._u = np.zeros((K, 1))
        self._forcing = np.ascontiguousarray(F).reshape(K, 1, plant.n_forcing)
        self._bound = plant.bind(p, x=self._states[:-1], u=self._u, forcing=self._forcing, out=self._states[1:],
                                 outputs=self._outputs[1:])
        self.states, self.outputs = self._states[:, 0], self._outputs[:, 0]

    def step(self, k: int, u: float) -> int:
        """Hold ``u`` [N] over period ``k``: ``states[k + 1]`` and ``outputs[k + 1]`` are written.

        Returns
        -------
        int
            1 if the new state is out of the plant's envelope or not finite
            (:meth:`Plant.check` says why), else 0.
        """
        self._u[k, 0] = u
        return self._bound.step(k, k * self.dt)

    def hold(self, k: int) -> None:
        """Sample ``k + 1`` repeats sample ``k`` (a stopped run keeps its last good state)."""
        self.states[k + 1] = self.states[k]
        self.outputs[k + 1] = self.outputs[k]


_KERNELS: dict = {}
_KERNELS_LOCK = threading.Lock()


def _kernel(plant: Plant) -> PlantKernel | None:
    """The compiled kernel of ``plant``'s structure, built once per process (``None``, with a
    warning, when it cannot be compiled: the plant then steps in the CasADi VM)."""
    key = (tuple(getattr(plant.model.params, f) for f in STRUCTURAL_PARAMETERS), plant.method, plant.n_sines)
    with _KERNELS_LOCK:
        if key not in _KERNELS:
            try:
                _KERNELS[key] = PlantKernel(plant.substep_function(), n_sines=plant.n_sines,
                                            n_outputs=plant.model.output_matrix.shape[0])
            except RuntimeError as exc:
                warnings.warn(f"{exc}: the plant steps in the CasADi VM (slow)", RuntimeWarning, stacklevel=3)
                _KERNELS[key] = None
        return _KERNELS[key]


class _VmBatch:
    """:meth:`Plant.bind` of an uncompiled plant: the same interface, stepped in the CasADi VM."""

    def __init__(self, plant: Plant, p, *, x, u, forcing, out, outputs, forces):
        self.plant, self.p = plant, p
        self.x, self.u, self.forcing, self.out, self.outputs, self.forces = x, u, forcing, out, outputs, forces
        self.first_bad = -1

    def use(self, blocked) -> None:  # pragma: no cover - the VM has no constants to swap
        pass

    def step(self, k: int, t0: float) -> int:
        plant = self.plant
        X = plant._step_vm(np.asarray(self.x[k]), self.u[k], float(t0), np.asarray(self.forcing[k]), self.p)
        self.out[k] = X
        if self.outputs is not None:
            self.outputs[k] = matvec_rows(X, plant.model.output_matrix)
        if self.forces is not None:
            self.forces[k] = plant.force(t0, self.forcing[k])
        bad = ~np.all(np.abs(X) <= plant._limits, axis=1)  # NaN compares False: caught too
        self.first_bad = int(np.argmax(bad)) if bad.any() else -1
        return int(bad.sum())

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
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from .blas import one_thread
from .codegen import compile_function
from .model import RUNTIME_PARAMETERS, CraneModel, max_frequency, modal_matrices
from .params import CraneParams

__all__ = ["Plant", "Sinusoid", "forcing_vector", "SimulationDiverged", "StateEnvelope", "substeps_for",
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

    Two fixed-step integrators, both compiled to C once and called without rebuilding:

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
    Batches of runs are evaluated by the same compiled code column by column.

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
        Compile to C (cached on disk); ``False`` uses the CasADi virtual machine.
    envelope : StateEnvelope, optional
        Bounds for :meth:`check`.
    method : {"etdrk4", "rk4"}
        The integrator.

    Attributes
    ----------
    step_function : casadi.Function
        ``x1 = step(x0, u, t0, forcing, p[, etd])``; ``x0`` (nx,), ``u`` [N], ``t0`` [s],
        ``forcing`` (n_forcing,), ``p`` run-time parameters, ``etd`` the ETDRK4 matrices.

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
        build = self._build if method == "rk4" else self._build_etdrk4
        self.step_function = compile_function(build(), enabled=compiled)
        # per-thread call buffers and batch cache: a Plant may be shared by threads
        self._local = threading.local()
        self._etd_cache: dict = {}
        self._etd_lock = threading.Lock()
        nz = model.nz
        limits = np.empty(model.nx)
        limits[0], limits[1:nz] = self.envelope.position, self.envelope.modal
        limits[nz:] = self.envelope.velocity
        self._limits = limits

    def _build(self) -> ca.Function:
        nx, K, h = self.model.nx, self.n_sines, self.dt / self.substeps
        x = ca.SX.sym("x", nx)
        u, t = ca.SX.sym("u"), ca.SX.sym("t")
        c = ca.SX.sym("forcing", self.n_forcing)

        def force(tt, off):
            a, f, ph, held = c[off:off + K], c[off + K:off + 2 * K], c[off + 2 * K:off + 3 * K], c[off + 3 * K]
            return ca.sum1(a * ca.sin(2 * math.pi * f * tt + ph)) + held

        prm = ca.SX.sym("p", len(RUNTIME_PARAMETERS))

        def rhs(xx, tt):
            return self.model.rhs_parametric(xx, u, force(tt, 0), force(tt, 3 * K + 1), prm)

        k1 = rhs(x, t)
        k2 = rhs(x + 0.5 * h * k1, t + 0.5 * h)
        k3 = rhs(x + 0.5 * h * k2, t + 0.5 * h)
        k4 = rhs(x + h * k3, t + h)
        substep = ca.Function("rk4_substep", [x, u, t, c, prm],
                              [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        acc = substep.mapaccum("rk4_loop", self.substeps)
        X0 = ca.MX.sym("x0", nx)
        U, T0, C = ca.MX.sym("u"), ca.MX.sym("t0"), ca.MX.sym("forcing", self.n_forcing)
        Pm = ca.MX.sym("p", len(RUNTIME_PARAMETERS))
        times = T0 + h * ca.DM(np.arange(self.substeps)).T
        n = self.substeps
        xs = acc(X0, ca.repmat(U, 1, n), times, ca.repmat(C, 1, n), ca.repmat(Pm, 1, n))
        return ca.Function("plant_step", [X0, U, T0, C, Pm], [xs[:, -1]],
                           ["x0", "u", "t0", "forcing", "p"], ["x1"])

    def _build_etdrk4(self) -> ca.Function:
        # Cox & Matthews (2002) ETDRK4 on x' = A(p) x + n(x, t): the linear part (stiffness,
        # damping, coupling) is exact through matrix exponentials computed per parameter
        # vector (:meth:`etd_coefficients`); the drag, input and forcing go through RK4-like
        # stages. The nonlinear term only has acceleration rows, so the phi-matrices are
        # needed on those nz columns only.
        model, K = self.model, self.n_sines
        nx, nz, h = model.nx, model.nz, self.dt / self.substeps
        x = ca.SX.sym("x", nx)
        u, t = ca.SX.sym("u"), ca.SX.sym("t")
        c = ca.SX.sym("forcing", self.n_forcing)
        prm = ca.SX.sym("p", len(RUNTIME_PARAMETERS))
        co = ca.SX.sym("etd", 2 * nx * nx + 4 * nx * nz)
        sizes = [nx * nx, nx * nx, nx * nz, nx * nz, nx * nz, nx * nz]
        offs = np.cumsum([0] + sizes)
        shapes = [(nx, nx), (nx, nx)] + [(nx, nz)] * 4
        E, E2, Q, F1, F2, F3 = (ca.reshape(co[offs[i]:offs[i + 1]], *shapes[i]) for i in range(6))

        def force(tt, off):
            a, f, ph, held = c[off:off + K], c[off + K:off + 2 * K], c[off + 2 * K:off + 3 * K], c[off + 3 * K]
            return ca.sum1(a * ca.sin(2 * math.pi * f * tt + ph)) + held

        def n(xx, tt):
            return model.nonlinear_parametric(xx, u, force(tt, 0), force(tt, 3 * K + 1), prm)

        Nu = n(x, t)
        E2x = ca.mtimes(E2, x)
        a = E2x + ca.mtimes(Q, Nu)
        Na = n(a, t + 0.5 * h)
        b = E2x + ca.mtimes(Q, Na)
        Nb = n(b, t + 0.5 * h)
        cc = ca.mtimes(E2, a) + ca.mtimes(Q, 2 * Nb - Nu)
        Nc = n(cc, t + h)
        x1 = ca.mtimes(E, x) + ca.mtimes(F1, Nu) + ca.mtimes(F2, Na + Nb) + ca.mtimes(F3, Nc)
        substep = ca.Function("etdrk4_substep", [x, u, t, c, prm, co], [x1])
        acc = substep.mapaccum("etdrk4_loop", self.substeps)
        X0 = ca.MX.sym("x0", nx)
        U, T0, C = ca.MX.sym("u"), ca.MX.sym("t0"), ca.MX.sym("forcing", self.n_forcing)
        Pm, Co = ca.MX.sym("p", len(RUNTIME_PARAMETERS)), ca.MX.sym("etd", co.numel())
        n_sub = self.substeps
        times = T0 + h * ca.DM(np.arange(n_sub)).T
        xs = acc(X0, ca.repmat(U, 1, n_sub), times, ca.repmat(C, 1, n_sub), ca.repmat(Pm, 1, n_sub),
                 ca.repmat(Co, 1, n_sub))
        return ca.Function("plant_step_etd", [X0, U, T0, C, Pm, Co], [xs[:, -1]],
                           ["x0", "u", "t0", "forcing", "p", "etd"], ["x1"])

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
            flattened column-major, concatenated; cached per ``p``.
        """
        key = p.tobytes()
        hit = self._etd_cache.get(key)
        if hit is not None:
            return hit
        from scipy.linalg import expm

        model = self.model
        nx, nz, h = model.nx, model.nz, self.dt / self.substeps
        params = replace(model.params, **dict(zip(RUNTIME_PARAMETERS, p.tolist())))
        M, C, Kmat = modal_matrices(params, model.modes)
        A = np.zeros((nx, nx))
        A[:nz, nz:] = np.eye(nz)
        A[nz:, :nz] = -np.linalg.solve(M, Kmat)
        A[nz:, nz:] = -np.linalg.solve(M, C)

        def phis(Z, order):
            # exp of [[Z, S, 0..], [0, 0, I, ..], ..., [0, .., 0]] (S selects the nz
            # acceleration columns) holds e^Z and phi_k(Z) S, k = 1..order: an
            # (nx + order nz)-square exponential instead of (order + 1) nx.
            n = nx + order * nz
            W = np.zeros((n, n))
            W[:nx, :nx] = Z
            W[nz:nx, nx:nx + nz] = np.eye(nz)
            for k in range(1, order):
                W[nx + (k - 1) * nz:nx + k * nz, nx + k * nz:nx + (k + 1) * nz] = np.eye(nz)
            Ew = expm(W)
            return [Ew[:nx, :nx]] + [Ew[:nx, nx + k * nz:nx + (k + 1) * nz] for k in range(order)]

        # one BLAS thread: bits independent of the thread count, and no overhead on small products
        with one_thread():
            E, p1, p2, p3 = phis(A * h, 3)
            E2, q1 = phis(A * (h / 2), 1)
        Q = (h / 2) * q1  # the nonlinear term lives in the acceleration rows
        F1 = h * (p1 - 3 * p2 + 4 * p3)
        F2 = 2 * h * (p2 - 2 * p3)
        F3 = h * (4 * p3 - p2)
        out = np.concatenate([m.ravel(order="F") for m in (E, E2, Q, F1, F2, F3)])
        with self._etd_lock:
            if len(self._etd_cache) > 4096:
                self._etd_cache.clear()
            self._etd_cache[key] = out
        return out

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
        nx = self.model.nx
        if x.shape[-1:] != (nx,) or x.ndim > 2:
            raise ValueError(f"x has shape {x.shape}: expected ({nx},) or (B, {nx})")
        B = x.shape[0] if x.ndim == 2 else 1
        for name, arr, width in (("forcing", forcing, self.n_forcing), ("params", p, len(self.default_params))):
            if arr.shape[-1:] != (width,) or arr.ndim > 2 or (arr.ndim == 2 and arr.shape[0] not in (1, B)):
                raise ValueError(f"{name} has shape {arr.shape}: expected ({width},) or ({B}, {width})")
        if np.size(u) not in (1, B):
            raise ValueError(f"u has shape {np.shape(u)}: expected a scalar or ({B},)")
        if x.ndim == 1 and forcing.ndim == 1 and np.ndim(u) == 0 and p.ndim == 1:
            return self._step_one(x, float(u), float(t0), forcing, p)
        X = np.ascontiguousarray(np.broadcast_to(x, (B, self.model.nx)).T)
        U = np.broadcast_to(np.asarray(u, dtype=float).reshape(-1), (B,)).reshape(1, B)
        C = np.ascontiguousarray(np.broadcast_to(forcing, (B, self.n_forcing)).T)
        # CasADi maps over columns; a single column is broadcast to every run
        P = p.reshape(-1, 1) if p.ndim == 1 else np.ascontiguousarray(np.broadcast_to(p, (B, p.shape[-1])).T)
        extra = ()
        if self.method == "etdrk4":
            extra = (self._etd_batch(P),)
        out = np.array(self.step_function(X, U, float(t0), C, P, *extra)).T
        return out if x.ndim == 2 else out[0]

    def _etd_batch(self, P):
        # the same parameter columns come back at every step of a run: keep the DM
        local, key = self._local, P.tobytes()
        if getattr(local, "etd_key", None) != key:
            cols = [self.etd_coefficients(np.ascontiguousarray(P[:, j])) for j in range(P.shape[1])]
            local.etd_val = ca.DM(np.stack(cols, axis=1))
            local.etd_key = key
        return local.etd_val

    def _step_one(self, x, u, t0, forcing, p):
        # CasADi's buffer interface: a call costs ~0.2 us instead of ~20 us.
        b = self._local
        if getattr(b, "buffer", None) is None:
            b.x, b.u, b.t = np.zeros(self.model.nx), np.zeros(1), np.zeros(1)
            b.c, b.p = np.zeros(self.n_forcing), np.zeros(len(RUNTIME_PARAMETERS))
            b.res = np.zeros(self.model.nx)
            args = [b.x, b.u, b.t, b.c, b.p]
            if self.method == "etdrk4":
                b.e = np.zeros(self.step_function.size1_in(5))
                args.append(b.e)
            buf, trigger = self.step_function.buffer()
            for i, arr in enumerate(args):
                buf.set_arg(i, memoryview(arr))
            buf.set_res(0, memoryview(b.res))
            b.buffer = (buf, trigger)
        b.x[:] = x
        b.u[0] = u
        b.t[0] = t0
        b.c[:] = forcing
        b.p[:] = p
        if self.method == "etdrk4":
            b.e[:] = self.etd_coefficients(p)
        b.buffer[1]()
        return b.res.copy()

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
            a, f, ph = c[..., off:off + K], c[..., off + K:off + 2 * K], c[..., off + 2 * K:off + 3 * K]
            out.append((a * np.sin(2 * np.pi * f * t + ph)).sum(-1) + c[..., off + 3 * K])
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

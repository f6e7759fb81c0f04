"""The paper's controller: adaptive hierarchical SMC with an online neural compensator
(docs/decisions.md#proposed-controller).

Per sample, with ``e1 = x - x_d`` (ours, docs/decisions.md#sign-convention; the paper prints ``x_d - x``) and ``e2 = -w_t(L)``::

    a  = LPF_tau[(x'_k - x'_{k-1}) / dt]                     trolley acceleration estimate
    s1 = Kp1 e1 + Ki1 int e1 + Kd1 e1'
    s2 = Kp2 e2 + Ki2 int e2 + Kd2 (a - w_t(L)) + alpha a + beta w_y(L)
    s0 = K0 (s1 + s2)
    u  = -Ks0 sat(s0/phi0) - Ks1 sat(s1/phi1) - Kr1 s1' - Ks2 sat(s2/phi2) - Kr2 s2'
         + sigma Theta s0 + W^T tanh(V z + b)
    Theta <- Theta - gamma s0^2 dt,    W <- W - eta s0 tanh(V z + b) dt

torch is imported when a :class:`ProposedController` is built, never by this module.
"""

from __future__ import annotations

import contextlib
import functools
import math
from dataclasses import dataclass

import numpy as np

from ocp_crane import checks

from ._common import check_gains, finite_tuple
from .base import Controller
from .search import Constraint, SearchSpace, Tunable

__all__ = ["ProposedGains", "ProposedController", "SIGN_CONVENTIONS"]

#: ``"spec"``: ``e1 = x - x_d``; ``"printed"``: the paper's ``e1 = x_d - x`` (destabilising).
SIGN_CONVENTIONS = ("spec", "printed")


@dataclass(frozen=True, kw_only=True)
class ProposedGains:
    """All gains of the proposed controller: the paper's tables, ours for the
    missing ones (docs/decisions.md#proposed-controller).

    Parameters
    ----------
    Kp1, Ki1, Kd1 : float
        Trolley surface gains ``s1`` [1/m, 1/(m s), s/m of the surface unit] (paper: 400, 5, 150).
    Kp2, Ki2, Kd2 : float
        Load surface gains ``s2`` [su s/m, su/m, su s/m] (paper: 100, 5, 50); ``su`` is the
        surfaces' unit, which the paper never fixes. ``Kd2`` multiplies ``a - w_t(L)``, a sum of
        m/s^2 and m/s as printed: its unit is only nominal.
    alpha, beta : float
        Weights of ``a`` [s^2/m] and ``w_y(L)`` [-] in ``s2`` (paper: 0.2, 0.5).
    K0 : float
        Global surface gain ``s0 = K0 (s1 + s2)`` [-] (ours: 0.01).
    Ks0, Ks1, Ks2 : float
        Switching gains [N] (paper: 10, 10, 50).
    Ks3, K_bend, K_w : float
        In the paper's gain table but in no equation: kept, unused [N, nominal] (4, 4, 4).
    Kr1, Kr2 : float
        Reaching gains on ``s1'``, ``s2'`` [N per surface rate] (ours: 0.5, 0).
    phi : float
        Smoothing factor of ``sat(r) = r / (|r| + phi)`` [-] (ours: 1).
    phi0, phi1, phi2 : float
        Scales of ``s0, s1, s2`` inside ``sat`` [su] (ours: 0.1, 10, 1000).
    gamma : float
        Adaptation rate of ``Theta`` [N/(surface^2 s)] (paper: 2.5).
    theta0 : float
        Initial adaptive gain ``Theta(0)`` [N per surface unit] (ours: -50).
    alpha1, alpha2 : float
        ``sigma`` for ``|s0| > delta`` and ``|s0| <= delta`` [-] (paper: 2, 1).
    delta : float
        Switching threshold on ``|s0|`` [su] (ours: 0.1).
    eta_min, eta_max : float
        NN learning rates for ``|s0| <= delta`` and ``> delta`` [N/(su s)]: ``W`` is in N
        (paper: 3e-4, 1.2e-3).
    n_hidden : int
        Hidden units (paper: 10).
    hidden_std : float
        Standard deviation of the fixed seeded hidden weights ``V`` and biases ``b`` [-], on
        the scaled inputs (0.5).
    input_scales : tuple of 4 floats
        NN input ``z = [e1, e1', x, x'] / input_scales`` ([m, m/s, m, m/s]; ours: 1.2, 0.5, 1.2, 0.5).
    tau_acc : float
        Time constant of the acceleration low-pass [s] (ours: 0.5).
    compensator : bool
        Include the NN term ``W^T tanh(V z + b)`` (on; off gives the same controller
        without it, for the NN ablation).
    theta_projection : bool
        Project ``Theta`` onto ``[theta_min, 0]`` after each update (option, off).
    theta_min : float
        Lower bound of the projection [N/su].
    anti_windup : bool
        Hold ``int e1`` and ``int e2`` at a sample that follows a saturated one (off).
    sign_convention : {"spec", "printed"}
        ``e1 = x - x_d`` (ours) or the paper's printed ``e1 = x_d - x``.
    """

    Kp1: float = 400.0
    Ki1: float = 5.0
    Kd1: float = 150.0
    Kp2: float = 100.0
    Ki2: float = 5.0
    Kd2: float = 50.0
    alpha: float = 0.2
    beta: float = 0.5
    K0: float = 0.01
    Ks0: float = 10.0
    Ks1: float = 10.0
    Ks2: float = 50.0
    Ks3: float = 4.0
    K_bend: float = 4.0
    K_w: float = 4.0
    Kr1: float = 0.5
    Kr2: float = 0.0
    phi: float = 1.0
    phi0: float = 0.1
    phi1: float = 10.0
    phi2: float = 1000.0
    gamma: float = 2.5
    theta0: float = -50.0
    alpha1: float = 2.0
    alpha2: float = 1.0
    delta: float = 0.1
    eta_min: float = 3e-4
    eta_max: float = 1.2e-3
    n_hidden: int = 10
    hidden_std: float = 0.5
    input_scales: tuple = (1.2, 0.5, 1.2, 0.5)
    tau_acc: float = 0.5
    compensator: bool = True
    theta_projection: bool = False
    theta_min: float = -500.0
    anti_windup: bool = False
    sign_convention: str = "spec"

    def __post_init__(self):
        check_gains(
            self,
            positive=("K0", "phi", "phi0", "phi1", "phi2", "delta", "tau_acc"),
            non_negative=("Kp1", "Ki1", "Kd1", "Kp2", "Ki2", "Kd2", "Ks0", "Ks1", "Ks2", "Ks3",
                          "K_bend", "K_w", "Kr1", "Kr2", "gamma", "alpha1", "alpha2", "eta_min",
                          "eta_max", "hidden_std"),
            finite=("alpha", "beta", "theta0", "theta_min"),
            choices={"sign_convention": SIGN_CONVENTIONS, "compensator": (True, False),
                     "theta_projection": (True, False), "anti_windup": (True, False)},
        )
        n_hidden = checks.integer("ProposedGains", "n_hidden", self.n_hidden, 1, 10_000)
        if type(self.n_hidden) is not int:
            object.__setattr__(self, "n_hidden", n_hidden)
        finite_tuple(self, "input_scales", length=4, positive=True)
        if self.theta_projection and not self.theta_min <= min(self.theta0, 0.0):
            raise ValueError(f"ProposedGains.theta_min = {self.theta_min!r} is not allowed: "
                             f"must be <= min(theta0, 0) = {min(self.theta0, 0.0)!r} with projection")


#: Columns of the block (B, n) one step writes: first the signals in ``signal_names`` order
#: (``theta`` is the Theta this step used), then the next step's state (``theta_next`` is
#: Theta after the update, ``u`` the unclipped input).
_COLUMNS = ("s0", "s1", "s2", "theta", "sigma", "u_psi", "eta", "a_hat", "u_sm", "u_ad",
            "int_e1", "int_e2", "v", "theta_next", "u")
_COL = {name: i for i, name in enumerate(_COLUMNS)}
#: The batch axis of the NN's tensors is padded to a multiple of this (twice the widest
#: vector of doubles torch dispatches to, AVX-512).
_TORCH_LANES = 16


def _law_column(c: dict, *, first: bool, anti_windup: bool, theta_projection: bool):
    """The elementwise law for one run as a CasADi Function (everything but the NN).

    ``(y (5), r (3), previous block row (n)) -> (block row (n), z0, z1, z2, z3, step)``: the
    surfaces, the saturations, the ``sigma``/``eta`` switching, the integrals, the
    acceleration filter, ``u_sm + u_ad``, the Theta update, the scaled NN input ``z`` and the
    NN step ``-eta s0 dt``, term by term as in the module docstring. ``c`` holds the gains
    (folded, see :class:`ProposedController`) as numbers; ``first`` builds the first sample
    (no backward differences, no anti-windup hold yet).
    """
    import casadi as ca

    y, r, prev = ca.SX.sym("y", 5), ca.SX.sym("r", 3), ca.SX.sym("prev", len(_COLUMNS))
    s = {name: prev[i] for i, name in enumerate(_COLUMNS)}
    dt = c["dt"]
    x, v, w_t, w_y = y[0], y[1], y[3], y[4]
    e1 = c["sign"] * (x - r[0])
    e1d = c["sign"] * (v - r[1])
    e2 = -w_t
    raw = 0.0 if first else (v - s["v"]) / dt  # backward difference of x', 0 at the first sample
    a = s["a_hat"] + c["acc_gain"] * (raw - s["a_hat"])
    int_e1, int_e2 = s["int_e1"] + e1 * dt, s["int_e2"] + e2 * dt
    if anti_windup and not first:  # hold after a saturated sample
        held = ca.logic_or(s["u"] > c["u_max"], s["u"] < c["u_min"])
        int_e1, int_e2 = ca.if_else(held, s["int_e1"], int_e1), ca.if_else(held, s["int_e2"], int_e2)
    s1 = c["Kp1"] * e1 + c["Ki1"] * int_e1 + c["Kd1"] * e1d
    s2 = c["c_w_t"] * w_t + c["Ki2"] * int_e2 + c["c_a"] * a + c["beta"] * w_y
    s0 = c["K0"] * (s1 + s2)
    u_sm = (-c["Ks0"] * s0 / (ca.fabs(s0) + c["phi_phi0"]) - c["Ks1"] * s1 / (ca.fabs(s1) + c["phi_phi1"])
            - c["Ks2"] * s2 / (ca.fabs(s2) + c["phi_phi2"]))
    if not first:
        u_sm = u_sm - c["Kr1/dt"] * (s1 - s["s1"])
        if c["Kr2/dt"]:
            u_sm = u_sm - c["Kr2/dt"] * (s2 - s["s2"])
    large = ca.fabs(s0) > c["delta"]
    sigma = ca.if_else(large, c["alpha1"], c["alpha2"])
    u_ad = sigma * s["theta_next"] * s0
    eta = ca.if_else(large, c["eta_max"], c["eta_min"])
    theta = s["theta_next"] - c["gamma dt"] * (s0 * s0)
    if theta_projection:
        theta = ca.fmin(ca.fmax(theta, c["theta_min"]), 0.0)
    row = {"int_e1": int_e1, "int_e2": int_e2, "s1": s1, "s2": s2, "a_hat": a, "v": v,
           "theta_next": theta, "u": u_sm + u_ad, "u_psi": 0.0, "s0": s0, "sigma": sigma, "eta": eta,
           "u_sm": u_sm, "u_ad": u_ad, "theta": s["theta_next"]}
    outputs = [ca.vertcat(*[row[name] for name in _COLUMNS]),
               e1 * c["inv_scale0"], e1d * c["inv_scale1"], x * c["inv_scale2"], v * c["inv_scale3"],
               eta * s0 * -dt]
    return ca.Function("proposed_law_first" if first else "proposed_law", [y, r, prev], outputs)


@functools.lru_cache(maxsize=None)
def _law(batch_size: int, constants: tuple, first: bool, anti_windup: bool, theta_projection: bool):
    """:func:`_law_column` mapped over ``batch_size`` columns and compiled to C.

    Cached in the process and on disk (by the generated source): each gain set and batch
    size compiles once (about 0.2 s), ever.
    """
    from ocp_crane.codegen import compile_function

    column = _law_column(dict(constants), first=first, anti_windup=anti_windup,
                         theta_projection=theta_projection)
    return compile_function(column.map(batch_size, "serial"))


class ProposedController(Controller):
    """The paper's adaptive HSMC with torch NN compensation, batch-first (module docstring).

    Discretization: integrals by the rectangle rule including the current sample; ``s1'``,
    ``s2'`` by backward differences (0 at the first sample); ``Theta`` and ``W`` updated by
    explicit Euler after the input is computed (the input at sample ``k`` uses
    ``Theta_k``, ``W_k``). The NN is ``u_psi = W^T tanh(V z + b)`` with ``V`` (10, 4) and
    ``b`` (10,) drawn per run from that run's seed, ``N(0, hidden_std^2)``, and fixed;
    ``W`` starts at 0 and adapts. The NN runs in torch ``float64`` over the batch, with the
    update written out by hand.

    Implementation: everything but the NN (surfaces, saturations, ``sigma``/``eta``
    switching, integrals, acceleration filter, Theta update, the NN's input and step) is
    one compiled CasADi function over the ``B`` columns, called through its buffer
    interface; the gains are constants in its code, so each gain set and batch size
    compiles once (about 0.2 s, two small libraries: the first sample and the others) and
    is cached on disk. Each step writes a fresh block (B, 15) holding this step's signals
    and the next step's state: the returned signals are read-only views of it that later
    steps never overwrite. The NN is in-place torch operations on preallocated tensors
    (``V z + b`` as four ``addcmul``, ``tanh_``, ``W^T h`` as one product and ``H - 1``
    ``addcmul`` over the hidden units, the update as one ``addcmul_``), on a batch axis padded
    to a multiple of 16: every operation is elementwise in a fixed order and every entry goes
    through the same vectorized kernel, so a run's bits do not depend on the batch
    (docs/reproducibility.md; with ``torch_threads = 1``, the default).

    Parameters
    ----------
    gains : ProposedGains, optional
        Default ``ProposedGains()``.
    design_params : CraneParams, optional
        Unused (the controller is not model-based); accepted for a uniform interface.
    dt, u_min, u_max : float
        Sample period [s] and input bounds [N].
    torch_threads : int or None
        Intra-op threads torch uses inside a step (restored after it). The tensors are
        small (``n_hidden x B``): on a shared machine more threads only contend, so the
        default is 1. ``None`` leaves torch's setting alone.
    """

    name = "proposed"
    signal_names = ("s0", "s1", "s2", "theta", "sigma", "u_psi", "eta", "a_hat", "u_sm", "u_ad")
    gains_type = ProposedGains
    #: The surface, switching, adaptation and learning-rate gains, a decade either side of
    #: the paper's values; the NN learning rate near the surface stays below the one away from it.
    #: Then every constant we chose where the paper is silent (docs/decisions.md#proposed-controller).
    search_space = SearchSpace(ProposedGains, (
        Tunable("Kp1", 40.0, 4000.0, log=True), Tunable("Kd1", 15.0, 1500.0, log=True),
        Tunable("Kp2", 10.0, 1000.0, log=True), Tunable("Kd2", 5.0, 500.0, log=True),
        Tunable("K0", 1e-3, 0.1, log=True), Tunable("Ks0", 1.0, 100.0, log=True, unit="N"),
        Tunable("gamma", 0.25, 25.0, log=True),
        Tunable("eta_min", 3e-5, 3e-3, log=True), Tunable("eta_max", 1.2e-4, 1.2e-2, log=True),
        # reaching gain on s1': 0 (no reaching term) ... 4, the span over which the step was
        # seen to turn into a limit cycle (at 0, 0.1, 1, 2 and 4): linear, it must reach 0
        Tunable("Kr1", 0.0, 4.0, unit="N/su"),
        # the sigma / learning-rate switching threshold on |s0| and the three sat() scales:
        # a decade either side of ours (0.1; 0.1, 10, 1000)
        Tunable("delta", 0.01, 1.0, log=True, unit="su"),
        Tunable("phi0", 0.01, 1.0, log=True, unit="su"), Tunable("phi1", 1.0, 100.0, log=True, unit="su"),
        Tunable("phi2", 100.0, 1e4, log=True, unit="su"),
        # Theta(0): from 10x ours (-500, the projection's default floor) to 0 (no initial gain)
        Tunable("theta0", -500.0, 0.0, unit="N/su"),
        # acceleration low-pass: one sample (0.1 s) ... 10x ours (0.5 s)
        Tunable("tau_acc", 0.1, 5.0, log=True, unit="s")),
        constraints=(Constraint("eta_min", "eta_max"),))

    def __init__(self, *, gains: ProposedGains | None = None, design_params=None, dt: float = 0.1,
                 u_min: float = -200.0, u_max: float = 200.0, torch_threads: int | None = 1):
        super().__init__(gains=gains, design_params=design_params, dt=dt, u_min=u_min, u_max=u_max)
        import torch  # only here: importing controllers or this module stays torch-free

        self._torch = torch
        self._sign = 1.0 if self.gains.sign_convention == "spec" else -1.0
        self._inv_scales = 1.0 / np.asarray(self.gains.input_scales, dtype=float)
        if torch_threads is not None and (isinstance(torch_threads, bool) or not isinstance(
                torch_threads, (int, np.integer)) or torch_threads < 1):
            raise ValueError(f"torch_threads = {torch_threads!r} is not allowed: must be an integer >= 1 or None")
        self.torch_threads = torch_threads
        g = self.gains
        c = {"sign": self._sign, "dt": self.dt, "c_w_t": -(g.Kp2 + g.Kd2), "c_a": g.Kd2 + g.alpha,
             "phi_phi0": g.phi * g.phi0, "phi_phi1": g.phi * g.phi1, "phi_phi2": g.phi * g.phi2,
             "Kr1/dt": g.Kr1 / self.dt, "Kr2/dt": g.Kr2 / self.dt, "gamma dt": g.gamma * self.dt,
             "acc_gain": 1.0 - math.exp(-self.dt / g.tau_acc), "u_min": self.u_min, "u_max": self.u_max}
        c.update({f"inv_scale{j}": float(self._inv_scales[j]) for j in range(4)})
        c.update({n: float(getattr(g, n)) for n in ("Kp1", "Ki1", "Kd1", "Ki2", "beta", "K0", "Ks0", "Ks1",
                                                    "Ks2", "delta", "alpha1", "alpha2", "eta_max",
                                                    "eta_min", "theta_min")})
        self._constants = tuple(sorted(c.items()))

    def _reset(self, rngs):
        torch, g, B = self._torch, self.gains, len(rngs)
        H = g.n_hidden
        # the batch axis padded to a whole number of torch's widest vector loop (2 x 8
        # doubles): every run's entries then go through the same vectorized kernel, never
        # the scalar tail, so a run's bits do not depend on the batch size or its position
        Bp = -(-B // _TORCH_LANES) * _TORCH_LANES
        V = np.zeros((Bp, H, 4))
        b = np.zeros((Bp, H))
        for i, rng in enumerate(rngs):  # each run's network from its own seed
            V[i] = rng.normal(0.0, g.hidden_std, (H, 4))
            b[i] = rng.normal(0.0, g.hidden_std, H)
        # layout (input, hidden, batch): the batch is the contiguous, vectorized axis
        self._V = torch.from_numpy(np.ascontiguousarray(V.transpose(2, 1, 0)))  # (4, H, Bp)
        self._b = torch.from_numpy(np.ascontiguousarray(b.T))  # (H, Bp)
        self._W = torch.zeros((H, Bp), dtype=torch.float64)  # (H, Bp)
        self._V_rows = tuple(self._V[j] for j in range(4))
        self._pre = torch.empty((H, Bp), dtype=torch.float64)
        self._u_psi = np.zeros(Bp)
        # the law's NN outputs: z (4 rows) and the step -eta s0 dt, rows the torch views share
        self._nn_in = np.zeros((5, Bp))
        nn_in = torch.from_numpy(self._nn_in)
        self._z_rows, self._nn_step = tuple(nn_in[j] for j in range(4)), nn_in[4]
        block = np.zeros((B, len(_COLUMNS)))
        block[:, _COL["theta_next"]] = g.theta0
        block.flags.writeable = False
        self._block = block
        # the first sample and the others: two compiled laws, buffers set up once. CasADi's
        # buffer keeps only the raw pointer, so every array it reads or writes must outlive
        # the call: measurement and reference are copied into arrays owned here.
        self._y_in = np.zeros((B, 5))
        self._r_in = np.zeros((B, 3))
        self._buffers = []
        for first in (True, False):
            law = _law(B, self._constants, first, bool(g.anti_windup), bool(g.theta_projection))
            buffer, trigger = law.buffer()
            buffer.set_arg(0, memoryview(self._y_in))
            buffer.set_arg(1, memoryview(self._r_in))
            for j in range(5):
                buffer.set_res(j + 1, memoryview(self._nn_in[j, :B]))
            self._buffers.append((buffer, trigger))
        self._buffer, self._trigger = self._buffers[0]

    # state of the next step, read-only views of the last block
    @property
    def theta_(self) -> np.ndarray:
        """Adaptive gain ``Theta`` the next step uses, shape (B,) [N per surface unit]."""
        return self._block[:, _COL["theta_next"]]

    @property
    def int_e1_(self) -> np.ndarray:
        """``int e1 dt`` so far, shape (B,) [m s]."""
        return self._block[:, _COL["int_e1"]]

    @property
    def int_e2_(self) -> np.ndarray:
        """``int e2 dt`` so far, shape (B,) [m s]."""
        return self._block[:, _COL["int_e2"]]

    def _step(self, t, y, r):
        block = np.empty((len(y), len(_COLUMNS)))
        buffer = self._buffer
        np.copyto(self._y_in, y)  # y, r are often strided views or temporaries
        np.copyto(self._r_in, r)
        buffer.set_arg(2, memoryview(self._block))  # self._block and block outlive the call
        buffer.set_res(0, memoryview(block))
        self._trigger()
        self._buffer, self._trigger = self._buffers[1]
        c = _COL
        if self.gains.compensator:
            u, u_psi = block[:, c["u"]], block[:, c["u_psi"]]
            self._network(u_psi)
            np.add(u, u_psi, out=u)  # (u_sm + u_ad) + u_psi
        block.flags.writeable = False
        self._block = block
        return block[:, c["u"]], dict(zip(self.signal_names, block.T))  # the first columns

    def _finite_total(self, u_raw, signals):
        """One sum over this step's block: ``u_raw`` and every signal are columns of it."""
        if u_raw.base is not self._block:  # not from _step: the base class's sum of each
            return super()._finite_total(u_raw, signals)
        return np.add.reduce(self._block, axis=None)

    def _network(self, u_psi: np.ndarray) -> None:
        """``u_psi = W^T tanh(V z + b)`` into ``u_psi`` (B,), then ``W += step * tanh(V z + b)``.

        ``z`` and ``step`` are the rows the law has just written. No tensor here requires
        grad, so autograd records nothing without a ``no_grad`` context.
        """
        torch, n = self._torch, self.torch_threads
        previous = torch.get_num_threads()
        switch = n is not None and n != previous
        if switch:
            torch.set_num_threads(n)
        try:
            V, z, h, W = self._V_rows, self._z_rows, self._pre, self._W
            torch.addcmul(self._b, V[0], z[0], out=h)
            h.addcmul_(V[1], z[1]).addcmul_(V[2], z[2]).addcmul_(V[3], z[3]).tanh_()
            # W^T h as a fixed sequence of elementwise products over the hidden units (a
            # reduction kernel would choose its order by the batch size)
            acc = torch.from_numpy(self._u_psi)
            torch.mul(W[0], h[0], out=acc)
            for j in range(1, W.shape[0]):
                acc.addcmul_(W[j], h[j])
            u_psi[:] = self._u_psi[:len(u_psi)]
            W.addcmul_(h, self._nn_step)
        finally:
            if switch:
                torch.set_num_threads(previous)

    def _hidden(self, z):
        """``tanh(V z + b)`` (H, B) for unscaled inputs ``z`` (4, B) (under no_grad), by the
        same padded kernels as a step."""
        torch = self._torch
        B = z.shape[1]
        zp = np.zeros((4, self._b.shape[1]))
        zp[:, :B] = z * self._inv_scales[:, None]
        zt = torch.from_numpy(zp)
        V = self._V
        pre = torch.addcmul(self._b, V[0], zt[0])
        for j in range(1, 4):
            pre.addcmul_(V[j], zt[j])
        return pre.tanh_()[:, :B]

    @contextlib.contextmanager
    def _threads(self):
        """Run torch with ``torch_threads`` intra-op threads (restored afterwards)."""
        torch, n = self._torch, self.torch_threads
        previous = torch.get_num_threads()
        if n is None or n == previous:
            with torch.no_grad():
                yield
            return
        torch.set_num_threads(n)
        try:
            with torch.no_grad():
                yield
        finally:
            torch.set_num_threads(previous)

    def hidden(self, y, r) -> np.ndarray:
        """Hidden-layer activations ``tanh(V z + b)`` for a measurement and a reference.

        Parameters
        ----------
        y : array_like, shape (B, 5)
            Measurement (as for :meth:`step`).
        r : array_like, shape (B, 3)
            Reference.

        Returns
        -------
        ndarray, shape (B, n_hidden)
            ``u_psi = sum(W * hidden)`` per run, and the update moves ``W`` along it.
        """
        y = np.asarray(y, dtype=float)
        r = np.asarray(r, dtype=float)
        z = np.stack([self._sign * (y[:, 0] - r[:, 0]), self._sign * (y[:, 1] - r[:, 1]),
                      y[:, 0], y[:, 1]])
        with self._threads():
            return self._hidden(z).numpy().T.copy()

    @property
    def weights_(self) -> np.ndarray:
        """The adaptive output weights ``W``, shape (B, n_hidden) (a copy)."""
        return self._W.numpy()[:, :self.batch_size_].T.copy()

    @property
    def V_(self):
        """The fixed hidden weights ``V`` of every run, a torch tensor (4, n_hidden, B) (a view)."""
        return self._V[:, :, :self.batch_size_]

    @property
    def b_(self):
        """The fixed hidden biases ``b`` of every run, a torch tensor (n_hidden, B) (a view)."""
        return self._b[:, :self.batch_size_]

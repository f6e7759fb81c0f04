"""Real-time iteration: one Gauss-Newton SQP iteration of the OCP, split as real-time NMPC does it.

A real-time iteration (RTI) solves one QP per sample in two phases:

* **preparation**, between samples, from a linearization point whose first stage is the
  *predicted* state: the constraint residuals and Jacobian (the expensive part) and, with
  full condensing, the dense QP in the inputs;
* **feedback**, when the new state ``x0`` arrives: the state enters the QP only through the
  bounds of the first stage (``d_0 = x0 - x_0^lin``) and the reference only through the
  linear term; the QP is solved and the step taken.

Linearizing at the predicted state instead of the new one changes the Jacobians by
``O(|x0 - x_0^lin|)``, hence the step by ``O(|x0 - x_0^lin| (|x0 - x_0^lin| + |d|))``: zero when
the prediction is exact, and small beside the feedback's own first-order response to the
state (about 0.1 % of it on the crane's step with a 60 N step in the input).

With full condensing both phases are each one compiled CasADi function called through
CasADi's buffer interface (no argument conversion): the preparation evaluates the stage
Jacobians and condenses them by the ``O(H^2 nx^2)`` recursions below into one flat array; the
feedback reads that array where the preparation wrote it, forms the QP's linear term and
bounds by two ``O(H nx^2)`` sweeps, solves it (DAQP's code generated into the same function
when ``qpsol="daqp"`` and ``jit``) and recovers the states by the linearized dynamics.
"""

from __future__ import annotations

import math
import os
import time

import casadi as ca
import numpy as np
import scipy.sparse

from .solver import SolverOptions, _jit_options, _qp_options

__all__: list[str] = []


class _Linearization:
    """What a preparation leaves for the feedback (one per linearization point).

    ``w`` the linearization point; structured: ``g, A`` the constraint values and Jacobian;
    condensed: ``data``, the flat array the compiled preparation wrote (``w`` is its head).
    """

    __slots__ = ("w", "g", "A", "data", "prepare_time")

    def __init__(self, w, g, A, data, prepare_time):
        self.w, self.g, self.A, self.data, self.prepare_time = w, g, A, data, prepare_time


def _dm(m) -> ca.DM:
    """A SciPy sparse matrix as a sparse CasADi DM (its structural zeros kept out of the code)."""
    m = scipy.sparse.csc_matrix(m)
    m.sort_indices()
    return ca.DM(ca.Sparsity(m.shape[0], m.shape[1], m.indptr.tolist(), m.indices.tolist()), m.data.tolist())


def _daqp_jit_options(fopts: dict) -> dict:
    """``fopts`` (the project's JIT) with the include and link flags of CasADi's bundled DAQP."""
    root = os.path.dirname(ca.__file__)
    opts = dict(fopts)
    jit = dict(opts["jit_options"])
    jit["flags"] = list(jit["flags"]) + [f"-I{os.path.join(root, 'include')}"]
    # CasADi compiles to an object, then links it: DAQP on the link line
    jit["linker_flags"] = list(jit.get("linker_flags", [])) + [f"-L{root}", "-ldaqp", f"-Wl,-rpath,{root}"]
    opts["jit_options"] = jit
    return opts


class _RealTimeIteration:
    """One Gauss-Newton SQP iteration as one QP, split into preparation and feedback.

    CasADi's ``sqpmethod`` with ``max_iter = 1`` evaluates the constraint Jacobian twice per
    call (before the step and again to test convergence after it); a real-time iteration needs
    only the first. The QP in the step ``d`` from the linearization point ``w``::

        min 1/2 d' H d + grad J' d   s.t.  lbg - g <= A d <= ubg - g,  lbx - w <= d <= ubx - w

    is solved once and the full step taken (no line search, as in RTI). The cost being
    quadratic, ``J(w + d) = J + grad J' d + 1/2 d' H d`` exactly, and its gradient is affine in
    the reference: the feedback evaluates it at the reference it is given.

    ``condensing = "none"``: the structured QP goes to the QP solver (HPIPM with the OCP
    blocks). ``"full"``: the states are eliminated by the linearized dynamics
    ``ds_{k+1} = A_k ds_k + B_k du_k + b_k`` (``ds_0 = d_0``), leaving a dense QP in the ``H``
    inputs (box bounds, plus the tip rows as general constraints) for a dense solver (DAQP,
    qpOASES). With the stage cost blocks ``[[Q_k, S_k'], [S_k, R_k]]`` on ``(ds_k, du_k)``
    (the cost is stage-wise: the input-rate term sees ``u_{k-1}`` through the lifted state)
    and ``P_H`` the terminal block, the preparation runs ``P_k = Q_k + A_k' P_{k+1} A_k`` backward
    and ``Gamma_{k+1} = [A_k Gamma_k, B_k]`` (the states' sensitivities to the inputs) forward;
    then ``Hc[i, i] = R_i + B_i' P_{i+1} B_i`` and ``Hc[i, :i] = (A_i' P_{i+1} B_i + S_i')' Gamma_i``.
    The feedback's linear term is ``gq_i = r_i + S_i o_i + B_i' lam_{i+1}`` with the free response
    ``o_{k+1} = A_k o_k + b_k`` (``o_0 = d_0``) forward and ``lam_k = Q_k o_k + q_k + A_k' lam_{k+1}``
    backward (``q, r`` the cost gradient at the linearization point and the reference).

    Parameters
    ----------
    u_bounds : (float, float)
        Input bounds in the decision vector's units (the bound scale).
    tip_bound : float or None
        ``|w(L)| <= tip_bound`` [m] at stages 1..H (the rows ``tip_row``).

    The condensed phases keep their argument arrays between calls (the buffer interface
    reads raw pointers): one object serves one thread.
    """

    def __init__(self, nlp: dict, H_J: ca.DM, options: SolverOptions, H: int, ns: int, ng: list[int],
                 interval: ca.Function, u_scale: float, tip_row, *, u_bounds, tip_bound):
        w, p, J, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
        fopts = _jit_options() if options.jit else {}
        self._condensed = options.condensing == "full"
        self._u_scale, self._tip_row = float(u_scale), None if tip_row is None else np.asarray(tip_row, float)
        # The cost is a quadratic form in (w, p) (sums of squares of linear terms):
        # J = 1/2 w'Mww w + w'Mwp p + 1/2 p'Mpp p, its gradient Mww w + Mwp p.
        n_w = int(w.numel())
        wp = ca.vertcat(w, p)
        M = ca.evalf(ca.substitute(ca.hessian(J, wp)[0], wp, ca.DM.zeros(wp.numel())))
        M = scipy.sparse.csr_matrix(np.array(ca.densify(M)))
        self._Mww, self._Mwp, self._Mpp = M[:n_w, :n_w], M[:n_w, n_w:], M[n_w:, n_w:]
        self._H = H_J
        self._qpsol = options.qpsol
        self._rti, self._max_iter, self._tol = options.rti, options.max_iter, options.tol
        self._tol_du = options.tol if options.tol_du is None else options.tol_du
        self._N, self._ns, self._nx = H, ns, ns - 1
        self._n_w, self._n_g, self._n_p = n_w, int(g.numel()), int(p.numel())
        self._stats: dict = {}
        has_tip = any(ng)
        self._tip_rows = np.array([ns + (k - 1) * (ns + 1) + ns for k in range(1, H)] + [H * ns + H - 1]) \
            if has_tip else np.zeros(0, dtype=int)
        self._is = [k * (ns + 1) + np.arange(ns) for k in range(H + 1)]
        self._iu = np.array([k * (ns + 1) + ns for k in range(H)])
        self._u_lo, self._u_hi = (float(b) for b in u_bounds)
        self._tip_bound = tip_bound
        # the bounds of the structured QP (the first stage is fixed per call)
        self._lbx, self._ubx = np.full(n_w, -np.inf), np.full(n_w, np.inf)
        self._lbx[self._iu], self._ubx[self._iu] = self._u_lo, self._u_hi
        self._lbg, self._ubg = np.zeros(self._n_g), np.zeros(self._n_g)
        if has_tip:
            self._lbg[self._tip_rows], self._ubg[self._tip_rows] = -tip_bound, tip_bound
        if self._condensed:
            self._build_condensed(interval, options, fopts)
        else:
            A = ca.jacobian(g, w)
            self._data = ca.Function("rti_data", [w, p], [g, A], fopts)
            qp_opts = _qp_options(options, H, ns, ng)
            self._qp = ca.conic("rti_qp", options.qpsol, {"h": H_J.sparsity(), "a": A.sparsity()}, qp_opts)

    # -- the two phases -----------------------------------------------------------
    def prepare(self, w_lin) -> _Linearization:
        """Linearize at ``w_lin`` (n_w,) and, condensing, build the dense QP."""
        start = time.perf_counter()
        if self._condensed:
            b = self._prep
            b.w[:] = w_lin
            data = np.zeros(self._n_data)
            b.buffer.set_res(0, memoryview(data))
            b.trigger()
            return _Linearization(data[:self._n_w], None, None, data, time.perf_counter() - start)
        w_lin = np.array(w_lin, dtype=float).reshape(-1)
        g, A = self._data(w_lin, 0)
        return _Linearization(w_lin, g, A, None, time.perf_counter() - start)

    def feedback(self, lin: _Linearization, *, x0, u_prev: float, x_ref) -> dict:
        """Solve the prepared QP from the state ``x0`` (nx,), the previous input ``u_prev`` (in
        the bound scale) and the stage references ``x_ref`` ((N+1, nx) or broadcast to it).

        Returns a dict: ``x`` the new decision vector, ``f`` its cost, ``lam_x``, ``lam_g``
        the multipliers; condensed also ``xs`` (N+1, nx) and ``us`` (N,) [N] the plan,
        ``hdu`` = ``|Hc du|_inf`` and ``finite`` (every output finite). Condensed, they are
        views of one array the call allocated.
        """
        if self._condensed:
            return self._feedback_condensed(lin, x0, u_prev, x_ref)
        w = lin.w
        p = np.broadcast_to(np.asarray(x_ref, dtype=float), (self._N + 1, self._nx)).reshape(-1)
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        s0 = self._is[0]
        lbx[s0[:-1]] = ubx[s0[:-1]] = x0
        lbx[s0[-1]] = ubx[s0[-1]] = u_prev
        grad = self._Mww @ w + self._Mwp @ p
        sol = self._qp(h=self._H, g=grad, a=lin.A, lba=ca.DM(self._lbg) - lin.g, uba=ca.DM(self._ubg) - lin.g,
                       lbx=lbx - w, ubx=ubx - w)
        d = np.array(sol["x"]).reshape(-1)
        self._set_stats(self._qp.stats(), d)
        x = w + d
        return {"x": x, "f": self._objective(x, p), "lam_x": np.array(sol["lam_x"]).reshape(-1),
                "lam_g": np.array(sol["lam_a"]).reshape(-1)}

    def solve(self, w0, *, x0, u_prev: float, x_ref) -> dict:
        """Both phases from ``w0`` (its first stage already the new state), like an ``nlpsol`` call.

        A converged solve (``rti=False``, condensed) repeats them from each iterate, taking full
        steps, until the gaps are below ``tol`` and the QP step's gradient ``|Hc du|_inf``
        (the change of the reduced gradient it makes, the dual infeasibility it removes) is
        below ``tol_du``, or ``max_iter`` iterations.
        """
        if self._rti:
            return self.feedback(self.prepare(w0), x0=x0, u_prev=u_prev, x_ref=x_ref)
        w = w0
        for it in range(1, self._max_iter + 1):
            lin = self.prepare(w)
            out = self.feedback(lin, x0=x0, u_prev=u_prev, x_ref=x_ref)
            if not self._stats["return_status"].startswith("Maximum"):  # the QP failed
                self._stats["iter_count"] = it
                return out
            w = out["x"]
            if lin.data[-1] <= self._tol and out["hdu"] <= self._tol_du:  # data[-1]: the largest gap
                self._stats = {"return_status": "Solve_Succeeded", "success": True, "iter_count": it}
                return out
        self._stats = {"return_status": "Maximum_Iterations_Exceeded", "success": False, "iter_count": it}
        return out

    def stats(self) -> dict:
        """``return_status``, ``success`` and ``iter_count`` of the last call, like ``nlpsol``."""
        return dict(self._stats)

    # -- internals ----------------------------------------------------------------
    def _set_stats(self, qp: dict, d) -> None:
        text = str(qp.get("return_status", ""))
        # HPIPM stopping at its iteration limit (code 1) still gives a usable step; sqpmethod
        # takes it too. The one SQP iteration done is reported as sqpmethod reports it.
        usable = qp.get("success", False) or (self._qpsol == "hpipm" and text.strip() in ("1", "MAX_ITER"))
        if usable and np.all(np.isfinite(d)):
            text = "Maximum_Iterations_Exceeded"
        elif "infeas" not in text.lower():
            text = f"QP failed: {text}"
        self._stats = {"return_status": text, "success": False, "iter_count": 1}

    def _objective(self, w, p) -> float:
        Mp = self._Mwp @ p
        return float(0.5 * w @ (self._Mww @ w) + w @ Mp + 0.5 * p @ (self._Mpp @ p))

    def _stage_blocks(self):
        """The cost's Hessian blocks: per stage ``(Q_k, S_k, R_k)`` on ``(ds_k, du_k)``, and ``P_H``."""
        N, ns = self._N, self._ns
        Mww = self._Mww.toarray()
        blocks = [Mww[k * (ns + 1):(k + 1) * (ns + 1), k * (ns + 1):(k + 1) * (ns + 1)] for k in range(N)]
        terminal = Mww[N * (ns + 1):, N * (ns + 1):]
        outside = Mww.copy()
        for k in range(N):
            outside[k * (ns + 1):(k + 1) * (ns + 1), k * (ns + 1):(k + 1) * (ns + 1)] = 0.0
        outside[N * (ns + 1):, N * (ns + 1):] = 0.0
        if np.any(outside != 0.0):  # an invariant of the transcription (the lifted state), not user input
            raise RuntimeError("condensing needs a stage-wise cost: the cost Hessian couples stages")
        return [(ca.DM(b[:ns, :ns]), ca.DM(b[ns:, :ns]), float(b[ns, ns])) for b in blocks], ca.DM(terminal)

    def _build_condensed(self, interval: ca.Function, options: SolverOptions, fopts: dict) -> None:
        """The compiled preparation and feedback of the fully condensed QP, and their buffers."""
        N, ns, nx, n_w, n_p = self._N, self._ns, self._nx, self._n_w, self._n_p
        n_t = self._tip_rows.size
        us = self._u_scale
        stages, terminal = self._stage_blocks()
        # the intervals' values and Jacobians, stage by stage
        xs, uu = ca.SX.sym("x", nx), ca.SX.sym("u")
        Fs = interval(xs, uu)
        blocks = ca.Function("rti_blocks", [xs, uu], [Fs, ca.jacobian(Fs, xs), ca.jacobian(Fs, uu)]).map(N)
        tip = None if self._tip_row is None else ca.DM(self._tip_row).T  # (1, nx)

        # ---- preparation: w -> data = [w, Jx, Bx, gx, gu, Hc, Ac, gap] -------------------
        w = ca.MX.sym("w", n_w)
        SU = ca.reshape(w[:N * (ns + 1)], ns + 1, N)
        S = ca.horzcat(SU[:ns, :], w[N * (ns + 1):])  # (ns, N+1): stage states [x_k, u_{k-1}]
        X, UL, U = S[:nx, :], S[nx, :], SU[ns, :]
        F, Jx, Ju = blocks(X[:, :N], U * us)
        Bx = Ju * us
        gx = F - X[:, 1:]
        gu = U - UL[:, 1:]
        gap = ca.fmax(ca.mmax(ca.fabs(gx)), ca.mmax(ca.fabs(gu)))
        A = [Jx[:, k * nx:(k + 1) * nx] for k in range(N)]
        Bbar = [ca.vertcat(Bx[:, k], 1) for k in range(N)]
        diag, v = [None] * N, [None] * N
        P = terminal  # P_{i+1} in the sweep below
        for i in range(N - 1, -1, -1):
            Q_i, S_i, R_i = stages[i]
            PB = ca.mtimes(P, Bbar[i])
            diag[i] = R_i + ca.dot(Bbar[i], PB)
            v[i] = ca.vertcat(ca.mtimes(A[i].T, PB[:nx]), 0) + S_i.T
            if i:
                P = Q_i + ca.diagcat(ca.mtimes(A[i].T, ca.mtimes(P[:nx, :nx], A[i])), ca.MX(1, 1))
        rows, tips, G = [], [], None  # G: Gamma_i's state rows (nx, i); its lifted-input row is e_{i-1}'
        for i in range(N):
            if i:
                strict = ca.mtimes(v[i][:nx].T, G) + ca.horzcat(ca.MX(1, i - 1), v[i][nx])
                rows.append(ca.horzcat(strict, ca.MX(1, N - i)))
                G = ca.horzcat(ca.mtimes(A[i], G), Bx[:, i])
            else:
                rows.append(ca.MX(1, N))
                G = Bx[:, 0]
            if tip is not None:
                tips.append(ca.horzcat(ca.mtimes(tip, G), ca.MX(1, N - i - 1)))
        L = ca.vertcat(*rows)  # strictly lower triangle
        Hc = ca.densify(L + L.T + ca.diag(ca.vertcat(*diag)))
        Ac = ca.densify(ca.vertcat(*tips)) if tips else ca.MX(0, N)
        parts = [w, ca.vec(Jx), ca.vec(Bx), ca.vec(gx), ca.vec(gu), ca.vec(Hc), ca.vec(Ac), gap]
        # dense outputs: a buffer holds nonzeros only, so a structural zero would shift the rest
        prepare = ca.Function("rti_prepare", [w], [ca.densify(ca.vertcat(*parts))], fopts)
        sizes = [int(e.numel()) for e in parts]
        self._n_data = int(sum(sizes))
        offsets = np.cumsum([0] + sizes)

        # ---- feedback: (data, x0, u_prev, p) -> [w_new, f, |Hc du|, lam_u, lam_a] ----------
        data = ca.MX.sym("data", self._n_data)
        x0, up, p = ca.MX.sym("x0", nx), ca.MX.sym("u_prev"), ca.MX.sym("p", n_p)
        seg = [data[int(offsets[j]):int(offsets[j + 1])] for j in range(len(parts))]
        w, Jx, Bx = seg[0], ca.reshape(seg[1], nx, nx * N), ca.reshape(seg[2], nx, N)
        gx, gu, Hc = ca.reshape(seg[3], nx, N), seg[4], ca.reshape(seg[5], N, N)
        Ac = ca.reshape(seg[6], n_t, N)
        A = [Jx[:, k * nx:(k + 1) * nx] for k in range(N)]
        Bbar = [ca.vertcat(Bx[:, k], 1) for k in range(N)]
        iu = self._iu.tolist()
        d0 = ca.vertcat(x0 - w[:nx], up - w[nx])
        grad = ca.mtimes(_dm(self._Mww), w) + ca.mtimes(_dm(self._Mwp), p)
        o = [d0]  # the free response: the step with du = 0
        for k in range(N):
            o.append(ca.vertcat(ca.mtimes(A[k], o[k][:nx]) + gx[:, k], gu[k]))
        gs = [grad[self._is[k].tolist()] for k in range(N + 1)]
        lam = ca.mtimes(terminal, o[N]) + gs[N]
        gq = [None] * N
        for k in range(N - 1, -1, -1):
            Q_k, S_k, _ = stages[k]
            gq[k] = grad[iu[k]] + ca.mtimes(S_k, o[k]) + ca.dot(Bbar[k], lam)
            lam = ca.mtimes(Q_k, o[k]) + gs[k] + ca.vertcat(ca.mtimes(A[k].T, lam[:nx]), 0)
        gq = ca.vertcat(*gq)
        wu = w[iu]
        qp_in = {"h": Hc, "g": gq, "lbx": self._u_lo - wu, "ubx": self._u_hi - wu}
        if n_t:
            base = ca.vertcat(*[ca.mtimes(tip, w[self._is[k][:nx].tolist()] + o[k][:nx]) for k in range(1, N + 1)])
            qp_in.update(a=Ac, lba=-self._tip_bound - base, uba=self._tip_bound - base)
        fused = options.qpsol == "daqp" and options.jit
        qp = ca.conic("rti_dense_qp", options.qpsol, {"h": ca.Sparsity.dense(N, N), "a": ca.Sparsity.dense(n_t, N)},
                      self._dense_qp_options(options, error_on_fail=fused))
        if fused:  # DAQP's C code generated into the feedback: one call, its failure the return code
            qp_out = qp(**qp_in)
            self._qp = None
        else:  # the QP called between two compiled halves (its plugin has no code generation)
            names = list(qp_in)
            pre = ca.Function("rti_feedback_qp", [data, x0, up, p], [ca.densify(qp_in[k]) for k in names], fopts)
            q_sym = {k: ca.MX.sym(k, qp_in[k].sparsity()) for k in names}
            qp_out = {k: ca.MX.sym(k, qp.sparsity_out(k)) for k in ("x", "lam_x", "lam_a")}
        du = qp_out["x"]
        ds = [d0]
        for k in range(N):
            ds.append(ca.vertcat(ca.mtimes(A[k], ds[k][:nx]) + Bx[:, k] * du[k] + gx[:, k], du[k] + gu[k]))
        d = ca.vertcat(*[e for k in range(N) for e in (ds[k], du[k])], ds[N])
        w_new = w + d
        f = 0.5 * ca.bilin(_dm(self._Mww), w_new, w_new) + ca.dot(w_new, ca.mtimes(_dm(self._Mwp), p)) \
            + 0.5 * ca.bilin(_dm(self._Mpp), p, p)
        hdu = ca.norm_inf(ca.mtimes(Hc, du))
        # the plan as OcpSolution holds it (states (N+1, nx) row-major, inputs [N]) and the
        # multipliers in the full vectors, so that the caller only takes views
        W_new = ca.reshape(w_new[:N * (ns + 1)], ns + 1, N)
        x_plan = ca.vec(ca.horzcat(W_new[:nx, :], w_new[N * (ns + 1):N * (ns + 1) + nx]))
        u_plan = W_new[ns, :].T * us
        lam_x = ca.MX(n_w, 1)
        lam_x[iu] = qp_out["lam_x"]
        lam_g = ca.MX(self._n_g, 1)
        if n_t:
            lam_g[self._tip_rows.tolist()] = qp_out["lam_a"]
        body = ca.vertcat(w_new, x_plan, u_plan, lam_x, lam_g, f, hdu)
        out = ca.densify(ca.vertcat(body, ca.sum1(body)))  # the sum: finite iff every entry is
        self._n_out = int(out.numel())
        self._out_slices = np.cumsum([0, n_w, nx * (N + 1), N, n_w, self._n_g]).tolist()
        if fused:
            feedback = ca.Function("rti_feedback", [data, x0, up, p], [out], _daqp_jit_options(fopts))
            self._fb = _Buffers(feedback, ["data", "x0", "u_prev", "p"], [0, nx, 1, n_p], skip=(0,))
            self._fb.p_stages = self._fb.p.reshape(N + 1, nx)
        else:
            post = ca.Function("rti_feedback_step", [data, x0, up, p] + [qp_out[k] for k in ("x", "lam_x", "lam_a")],
                               [out], fopts)
            self._fb = _Buffers(pre, ["data", "x0", "u_prev", "p"], [0, nx, 1, n_p], skip=(0,))
            self._fb.p_stages = self._fb.p.reshape(N + 1, nx)
            self._qp = qp
            self._qp_names = names
            self._qp_sizes = [int(q_sym[k].numel()) for k in names]
            self._post = post
        self._prep = _Buffers(prepare, ["w"], [n_w])

    def _dense_qp_options(self, options: SolverOptions, *, error_on_fail: bool) -> dict:
        qp_opts: dict = {"error_on_fail": error_on_fail}
        if options.qpsol == "daqp":
            # no proximal term (Hc is positive definite); a tight primal tolerance: the tip rows
            # are metres, a 1e-6 violation moves the plan
            qp_opts["daqp"] = {"iter_limit": 10000, "primal_tol": 1e-10}
        elif options.qpsol == "qpoases":
            qp_opts.update({"printLevel": "none", "sparse": False, "schur": False})
        elif options.qpsol == "osqp":
            qp_opts.update({"osqp": {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10,
                                     "max_iter": 20000, "polish": True}})
        return qp_opts

    def _feedback_condensed(self, lin, x0, u_prev, x_ref) -> dict:
        fb = self._fb
        if self._qp is None:
            # a fresh memory per call: DAQP's generated code keeps its working set between
            # calls of one memory, so a solution would depend on the calls before it (other
            # runs of a batch): each call starts from the same state, batch = single
            fb.renew()
        fb.x0[:] = x0
        fb.u_prev[0] = u_prev
        fb.p_stages[:] = x_ref
        fb.buffer.set_arg(0, memoryview(lin.data))
        out = np.zeros(self._n_out)
        if self._qp is None:
            fb.buffer.set_res(0, memoryview(out))
            fb.trigger()
            # the generated DAQP call returns non-zero unless the QP was solved to optimality
            text = "Maximum_Iterations_Exceeded" if fb.buffer.ret() == 0 else "QP failed: DAQP did not solve it"
        else:
            text = self._split_qp(lin, out)
        o = self._out_slices
        if text.startswith("Maximum") and not math.isfinite(out[-1]):
            text = "QP failed: non-finite step"
        self._stats = {"return_status": text, "success": False, "iter_count": 1}
        return {"x": out[:o[1]], "xs": out[o[1]:o[2]].reshape(self._N + 1, self._nx), "us": out[o[2]:o[3]],
                "lam_x": out[o[3]:o[4]], "lam_g": out[o[4]:o[5]], "f": out[-3], "hdu": out[-2],
                "finite": math.isfinite(out[-1])}

    def _split_qp(self, lin, out) -> str:
        """The QP between the compiled halves (solvers without code generation): its status text."""
        if not hasattr(self, "_split"):
            names, sizes = self._qp_names, self._qp_sizes
            qp_args = [np.zeros(n) for n in sizes]
            for j, arr in enumerate(qp_args):
                self._fb.buffer.set_res(j, memoryview(arr))
            qbuf, qtrig = self._qp.buffer()
            for j, name in enumerate(names):
                qbuf.set_arg(self._qp.index_in(name), memoryview(qp_args[j]))
            N, n_t = self._N, self._tip_rows.size
            qp_res = {"x": np.zeros(N), "lam_x": np.zeros(N), "lam_a": np.zeros(n_t)}
            for name, arr in qp_res.items():
                qbuf.set_res(self._qp.index_out(name), memoryview(arr))
            pbuf, ptrig = self._post.buffer()
            fb = self._fb
            for j, arr in enumerate([fb.x0, fb.u_prev, fb.p, qp_res["x"], qp_res["lam_x"], qp_res["lam_a"]]):
                pbuf.set_arg(j + 1, memoryview(arr))
            self._split = (qp_args, qbuf, qtrig, qp_res, pbuf, ptrig)
        qp_args, qbuf, qtrig, qp_res, pbuf, ptrig = self._split
        self._fb.trigger()
        qtrig()
        stats = qbuf.stats()
        self._set_stats(stats, qp_res["x"])
        pbuf.set_arg(0, memoryview(lin.data))
        pbuf.set_res(0, memoryview(out))
        ptrig()
        return self._stats["return_status"]


class _Buffers:
    """A compiled function's buffer interface with its input arrays owned here (set once)."""

    def __init__(self, f: ca.Function, names, sizes, skip=()):
        self._f, self._inputs = f, []
        for j, (name, n) in enumerate(zip(names, sizes)):
            arr = np.zeros(n)
            setattr(self, name, arr)
            if j not in skip:  # skipped inputs point at each call's own array
                self._inputs.append((j, arr))
        self.renew()

    def renew(self) -> None:
        """A new buffer (a memory of its own, checked out afresh) on the same input arrays."""
        self.buffer, self.trigger = self._f.buffer()
        for j, arr in self._inputs:
            self.buffer.set_arg(j, memoryview(arr))

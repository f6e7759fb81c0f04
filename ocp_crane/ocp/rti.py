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
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
import scipy.sparse

from .solver import SolverOptions, _jit_options, _qp_options

__all__: list[str] = []


class _Linearization:
    """What a preparation leaves for the feedback (one per linearization point)."""

    __slots__ = ("w", "g", "A", "cond", "prepare_time")

    def __init__(self, w, g, A, cond, prepare_time):
        self.w, self.g, self.A, self.cond, self.prepare_time = w, g, A, cond, prepare_time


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
    blocks). ``"full"``: the preparation eliminates the states by the linearized dynamics,
    ``d = Z du + z0 d_0 + zc``, leaving a dense QP in the ``H`` inputs (box bounds, plus the
    tip rows as general constraints) for a dense solver (DAQP, qpOASES).
    """

    def __init__(self, nlp: dict, H_J: ca.DM, options: SolverOptions, H: int, ns: int, ng: list[int],
                 interval: ca.Function, u_scale: float, tip_row):
        w, p, J, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
        fopts = _jit_options() if options.jit else {}
        A = ca.jacobian(g, w)
        self._condensed = options.condensing == "full"
        if self._condensed:
            # the intervals' values and Jacobians, dense, stage by stage: all condensing needs
            x, u = ca.SX.sym("x", ns - 1), ca.SX.sym("u")
            F = interval(x, u)
            blocks = ca.Function("rti_blocks", [x, u], [F, ca.jacobian(F, x), ca.jacobian(F, u)], fopts)
            self._blocks = blocks.map(H)
        else:
            self._data = ca.Function("rti_data", [w, p], [g, A], fopts)
        self._u_scale, self._tip_row = float(u_scale), None if tip_row is None else np.asarray(tip_row, float)
        # The cost is a quadratic form in (w, p) (sums of squares of linear terms):
        # J = 1/2 w'Mww w + w'Mwp p + 1/2 p'Mpp p, its gradient Mww w + Mwp p; in sparse NumPy
        # the feedback needs no CasADi call for it.
        n_w = int(w.numel())
        wp = ca.vertcat(w, p)
        M = ca.evalf(ca.substitute(ca.hessian(J, wp)[0], wp, ca.DM.zeros(wp.numel())))
        M = scipy.sparse.csr_matrix(np.array(ca.densify(M)))
        self._Mww, self._Mwp, self._Mpp = M[:n_w, :n_w], M[:n_w, n_w:], M[n_w:, n_w:]
        self._H = H_J
        self._qpsol = options.qpsol
        self._rti, self._max_iter, self._tol = options.rti, options.max_iter, options.tol
        self._tol_du = options.tol if options.tol_du is None else options.tol_du
        self._N, self._ns = H, ns
        self._n_w, self._n_g = int(w.numel()), int(g.numel())
        self._stats: dict = {}
        has_tip = any(ng)
        self._tip_rows = np.array([ns + (k - 1) * (ns + 1) + ns for k in range(1, H)] + [H * ns + H - 1]) \
            if has_tip else np.zeros(0, dtype=int)
        self._is = [k * (ns + 1) + np.arange(ns) for k in range(H + 1)]
        self._iu = np.array([k * (ns + 1) + ns for k in range(H)])
        self._is_all = np.concatenate(self._is)
        if self._condensed:
            n_t = self._tip_rows.size
            qp_opts: dict = {"error_on_fail": False}
            if options.qpsol == "daqp":
                # no proximal term (Hc is positive definite); a tight primal tolerance: the tip rows
                # are metres, a 1e-6 violation moves the plan
                qp_opts["daqp"] = {"iter_limit": 10000, "primal_tol": 1e-10}
            elif options.qpsol == "qpoases":
                qp_opts.update({"printLevel": "none", "sparse": False, "schur": False})
            elif options.qpsol == "osqp":
                qp_opts.update({"osqp": {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10,
                                         "max_iter": 20000, "polish": True}})
            self._qp = ca.conic("rti_dense_qp", options.qpsol,
                                {"h": ca.Sparsity.dense(H, H), "a": ca.Sparsity.dense(n_t, H)}, qp_opts)
        else:
            qp_opts = _qp_options(options, H, ns, ng)
            self._qp = ca.conic("rti_qp", options.qpsol, {"h": H_J.sparsity(), "a": A.sparsity()}, qp_opts)

    # -- the two phases -----------------------------------------------------------
    def prepare(self, w_lin) -> _Linearization:
        """Linearize at ``w_lin`` (n_w,) and, condensing, build the dense QP."""
        start = time.perf_counter()
        w_lin = np.asarray(w_lin, dtype=float).reshape(-1)
        if self._condensed:
            return _Linearization(w_lin, None, None, self._condense(w_lin), time.perf_counter() - start)
        g, A = self._data(w_lin, 0)
        return _Linearization(w_lin, g, A, None, time.perf_counter() - start)

    def feedback(self, lin: _Linearization, *, p, lbx, ubx, lbg, ubg) -> dict:
        """Solve the prepared QP for the bounds (which carry the new state) and reference ``p``."""
        w = lin.w
        p = np.asarray(p, dtype=float).reshape(-1)
        if self._condensed:
            return self._feedback_condensed(lin, p, lbx, ubx, lbg, ubg)
        grad = self._Mww @ w + self._Mwp @ p
        sol = self._qp(h=self._H, g=grad, a=lin.A, lba=ca.DM(lbg) - lin.g, uba=ca.DM(ubg) - lin.g,
                       lbx=lbx - w, ubx=ubx - w)
        d = np.array(sol["x"]).reshape(-1)
        self._set_stats(self._qp.stats(), d)
        return {"x": w + d, "f": self._objective(w + d, p), "lam_x": sol["lam_x"], "lam_g": sol["lam_a"]}

    def __call__(self, *, x0, p, lbx, ubx, lbg, ubg, lam_x0=None, lam_g0=None):
        """Both phases at ``x0`` (its first stage already the new state), like an ``nlpsol`` call.

        A converged solve (``rti=False``, condensed) repeats them from each iterate, taking full
        steps, until the gaps are below ``tol`` and the QP step's gradient ``|Hc du|_inf``
        (the change of the reduced gradient it makes, the dual infeasibility it removes) is
        below ``tol_du``, or ``max_iter`` iterations.
        """
        lbx, ubx = np.asarray(lbx, dtype=float), np.asarray(ubx, dtype=float)
        if self._rti:
            return self.feedback(self.prepare(x0), p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        w = np.asarray(x0, dtype=float).reshape(-1)
        for it in range(1, self._max_iter + 1):
            lin = self.prepare(w)
            out = self.feedback(lin, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
            if not self._stats["return_status"].startswith("Maximum"):  # the QP failed
                self._stats["iter_count"] = it
                return out
            w = out["x"]
            du = w[self._iu] - lin.w[self._iu]
            if lin.cond["gap"] <= self._tol and np.max(np.abs(lin.cond["Hc"] @ du)) <= self._tol_du:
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

    def _condense(self, w) -> dict:
        """Eliminate the states: ``d = Z du + z0 d_0 + zc`` and the dense QP's matrices."""
        N, ns = self._N, self._ns
        nx = ns - 1
        S = w[self._is_all].reshape(N + 1, ns)  # stage states [x_k, u_{k-1}] (scaled)
        su = w[self._iu]
        F, Jx, Ju = (np.array(v) for v in self._blocks(S[:N, :nx].T, su * self._u_scale))
        Jx = Jx.reshape(nx, N, nx)  # Jx[:, k, :] = dF/dx at stage k
        # M[k] = [T_k | Gam_k | c_k]: ds_k = T_k d_0 + Gam_k du + c_k, by the linearized gaps
        # (F - s_{k+1}): ds_{k+1} = A_k ds_k + B_k du_k + g_k, where A_k acts on x_k only (F
        # does not depend on u_{k-1}) and the lifted input is copied; one product per stage
        M = np.zeros((N + 1, ns, ns + N + 1))
        M[0, :, :ns] = np.eye(ns)
        Bx = Ju * self._u_scale
        gx = F - S[1:, :nx].T
        for k in range(N):
            Mk = M[k + 1]
            np.matmul(Jx[:, k, :], M[k, :nx], out=Mk[:nx])
            Mk[:nx, ns + k] += Bx[:, k]
            Mk[:nx, -1] += gx[:, k]
            Mk[nx, ns + k] = 1.0
            Mk[nx, -1] = su[k] - S[k + 1, nx]
        M = M.reshape((N + 1) * ns, ns + N + 1)
        Z = np.zeros((self._n_w, N))
        z0 = np.zeros((self._n_w, ns))
        zc = np.zeros(self._n_w)
        Z[self._is_all], z0[self._is_all], zc[self._is_all] = M[:, ns:ns + N], M[:, :ns], M[:, -1]
        Z[self._iu, np.arange(N)] = 1.0
        # the dense QP's linear term Z'(grad + H off), off = z0 d_0 + zc and grad = Mww w + Mwp p,
        # is affine in (d_0, p): g_q = q + Qp p + Q0 d_0
        HZ = np.asarray(self._Mww @ Z)
        gap = max(np.max(np.abs(gx)), np.max(np.abs(su - S[1:, nx])))
        cond = {"gap": gap, "Z": Z, "z0": z0, "zc": zc, "Hc": Z.T @ HZ, "q": Z.T @ (self._Mww @ w) + HZ.T @ zc,
                "Qp": np.asarray((self._Mwp.T @ Z).T), "Q0": HZ.T @ z0}
        if self._tip_row is not None:  # tip rows c' x_k, k = 1..H: general constraints on du
            ix = np.stack([self._is[k][:nx] for k in range(1, N + 1)])
            cond.update(Ac=np.einsum("j,kjh->kh", self._tip_row, Z[ix]), At0=np.einsum("j,kjh->kh", self._tip_row, z0[ix]),
                        Atc=zc[ix] @ self._tip_row, gt=S[1:, :nx] @ self._tip_row)
        return cond

    def _feedback_condensed(self, lin, p, lbx, ubx, lbg, ubg) -> dict:
        c, w = lin.cond, lin.w
        s0 = self._is[0]
        d0 = lbx[s0] - w[s0]  # the first stage is fixed by equal bounds: the new state
        gq = c["q"] + c["Qp"] @ p + c["Q0"] @ d0
        iu = self._iu
        qp_args = dict(h=c["Hc"], g=gq, lbx=lbx[iu] - w[iu], ubx=ubx[iu] - w[iu])
        if self._tip_rows.size:
            base = c["gt"] + c["At0"] @ d0 + c["Atc"]
            qp_args.update(a=c["Ac"], lba=np.asarray(lbg)[self._tip_rows] - base,
                           uba=np.asarray(ubg)[self._tip_rows] - base)
        sol = self._qp(**qp_args)
        du = np.array(sol["x"]).reshape(-1)
        self._set_stats(self._qp.stats(), du)
        w_new = w + c["Z"] @ du + c["z0"] @ d0 + c["zc"]
        lam_x = np.zeros(self._n_w)
        lam_x[iu] = np.array(sol["lam_x"]).reshape(-1)
        lam_g = np.zeros(self._n_g)
        if self._tip_rows.size:
            lam_g[self._tip_rows] = np.array(sol["lam_a"]).reshape(-1)
        return {"x": w_new, "f": self._objective(w_new, p), "lam_x": lam_x, "lam_g": lam_g}

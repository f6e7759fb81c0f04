"""Real-time iteration: one Gauss-Newton SQP iteration of the OCP as one structured QP."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .solver import SolverOptions, _jit_options, _qp_options

__all__: list[str] = []


class _RealTimeIteration:
    """One Gauss-Newton SQP iteration as a single structured QP, called like an ``nlpsol``.

    CasADi's ``sqpmethod`` with ``max_iter = 1`` evaluates the constraint Jacobian twice per
    call (before the step and again to test convergence after it); a real-time iteration needs
    only the first. The QP in the step ``d``::

        min 1/2 d' H d + grad J' d   s.t.  lbg - g <= A d <= ubg - g,  lbx - w <= d <= ubx - w

    is solved once and the full step taken (no line search, as in RTI). The cost being
    quadratic, ``J(w + d) = J + grad J' d + 1/2 d' H d`` exactly.
    """

    def __init__(self, nlp: dict, H_J: ca.DM, options: SolverOptions, H: int, ns: int, ng: list[int]):
        w, p, J, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
        fopts = _jit_options() if options.jit else {}
        A = ca.jacobian(g, w)
        self._data = ca.Function("rti_data", [w, p], [g, A, ca.gradient(J, w), J], fopts)
        qp_opts = _qp_options(options, H, ns, ng)
        self._qp = ca.conic("rti_qp", options.qpsol, {"h": H_J.sparsity(), "a": A.sparsity()}, qp_opts)
        self._H = H_J
        self._qpsol = options.qpsol
        self._stats: dict = {}

    def __call__(self, *, x0, p, lbx, ubx, lbg, ubg, lam_x0=None, lam_g0=None):
        w0 = ca.DM(x0)
        g, A, grad, J = self._data(w0, p)
        sol = self._qp(h=self._H, g=grad, a=A, lba=ca.DM(lbg) - g, uba=ca.DM(ubg) - g,
                       lbx=ca.DM(lbx) - w0, ubx=ca.DM(ubx) - w0)
        qp = self._qp.stats()
        d = sol["x"]
        f = J + ca.dot(grad, d) + 0.5 * ca.bilin(self._H, d, d)
        text = str(qp.get("return_status", ""))
        # HPIPM stopping at its iteration limit (code 1) still gives a usable step; sqpmethod
        # takes it too. The one SQP iteration done is reported as sqpmethod reports it.
        usable = qp.get("success", False) or (self._qpsol == "hpipm" and text.strip() in ("1", "MAX_ITER"))
        if usable and np.all(np.isfinite(np.array(d))):
            text = "Maximum_Iterations_Exceeded"
        elif "infeas" not in text.lower():
            text = f"QP failed: {text}"
        self._stats = {"return_status": text, "success": False, "iter_count": 1}
        return {"x": w0 + d, "f": f, "lam_x": sol["lam_x"], "lam_g": sol["lam_a"]}

    def stats(self) -> dict:
        """``return_status``, ``success`` and ``iter_count`` of the last call, like ``nlpsol``."""
        return dict(self._stats)

"""Stability margins of the loops that have a linear form: PID, and LQR with its Kalman filter.

Each controller is written as the discrete linear system it is (measurement ``y`` (5) to input
``u``, at rest, without clipping or anti-windup), the plant as the zero-order-hold sampling of
a model's linearization at rest (input ``u`` to the measurement ``y``), and the loop is broken
at the input: ``L(z) = -C(z) G(z)``, scalar. Gain, phase and delay margins come from
python-control's :func:`control.stability_margins` on ``L`` (with the Nyquist frequency
``pi / dt`` added as a phase crossover when ``L(-1)`` is real and negative, which
python-control does not test).

The design model and the plant may differ: the same controller on its own design model and on
the plant's linearization gives the margin the mismatch costs, e.g. a design on the faithful
variant closing the loop around the consistent one.

    from studies.analysis.margins import margins_table
    table = margins_table()          # a DataFrame, one row per controller x (design, plant)
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

__all__ = ["Margins", "pid_system", "lqr_system", "plant_system", "loop_margins", "margins_table",
           "MARGIN_CASES"]


@dataclass(frozen=True)
class Margins:
    """Margins of a loop broken at the input.

    Attributes
    ----------
    gain_margin : float
        Smallest gain increase ``k > 1`` that destabilizes the loop [-] (``inf``: none).
    gain_margin_low : float
        Largest gain decrease ``k < 1`` that destabilizes it [-] (``0``: none; a loop with
        integral action around a double integrator is conditionally stable).
    phase_margin : float
        Smallest ``180 + arg L`` over the gain crossovers [deg] (``inf``: ``|L|`` never 1).
    delay_margin : float
        Smallest extra input delay that destabilizes the loop [s]: ``pm / w`` over the gain
        crossovers (``inf``: none).
    crossover : float
        Gain-crossover frequency of the phase margin [rad/s] (``nan``: none).
    stable : bool
        Whether the closed loop at unit gain is stable (all poles inside the unit circle).
        A margin means little for an unstable loop.
    """

    gain_margin: float
    gain_margin_low: float
    phase_margin: float
    delay_margin: float
    crossover: float
    stable: bool

    @property
    def gain_margin_db(self) -> float:
        """:attr:`gain_margin` in dB."""
        return 20 * math.log10(self.gain_margin) if self.gain_margin > 0 else -math.inf


def pid_system(gains, dt: float):
    """The PID law (:class:`controllers.pid.PidController`) as a discrete system ``y -> u``.

    ``u_k = -Kp x_k - Ki I_k - Kd x'_k`` with ``I_k = I_{k-1} + x_k dt`` (rectangle rule
    including the current sample), derivative on the measured ``x'``; the state is
    ``I_{k-1}``. With ``derivative="error"`` the D term is the same at rest (``x_d' = 0``).

    Parameters
    ----------
    gains : controllers.pid.PidGains
    dt : float
        Sample period [s].

    Returns
    -------
    control.StateSpace
        1 state, 5 inputs (:data:`ocp_crane.MEASUREMENT_LABELS`), 1 output, sample time ``dt``.
    """
    import control

    Bc = np.zeros((1, 5))
    Bc[0, 0] = dt
    Dc = np.zeros((1, 5))
    Dc[0, 0], Dc[0, 1] = -(gains.Kp + gains.Ki * dt), -gains.Kd
    return control.ss([[1.0]], Bc, [[-gains.Ki]], Dc, dt)


def lqr_system(controller):
    """An :class:`controllers.lqr.LqrController` as a discrete system ``y -> u``.

    The current-form Kalman filter predicted with the controller's own input:
    ``x_hat = x_bar + L (y - C x_bar)``, ``u = -K x_hat``, ``x_bar+ = Ad x_hat + Bd u``, so
    ``x_bar+ = (Ad - Bd K)(I - L C) x_bar + (Ad - Bd K) L y`` and
    ``u = -K (I - L C) x_bar - K L y``. Without integral action (the default); the
    feed-forward is zero at rest.

    Returns
    -------
    control.StateSpace
        ``nx`` states, 5 inputs, 1 output, sample time ``controller.dt``.

    Raises
    ------
    ValueError
        For a controller with integral action.
    """
    import control

    if controller.integral:
        raise ValueError("lqr_system: integral action is not supported (build the LQR with integral=False)")
    Ad, Bd, L, C = controller._Ad, controller._Bd, controller._L, controller._C
    K = controller.K_[None, :]
    closed = Ad - Bd @ K
    I_LC = np.eye(Ad.shape[0]) - L @ C
    return control.ss(closed @ I_LC, closed @ L, -K @ I_LC, -K @ L, controller.dt)


def plant_system(params, dt: float):
    """ZOH sampling of the linearization at rest of ``CraneModel(params)``: ``u -> y`` (5 outputs).

    The water drag vanishes at rest, so the flexible modes of this plant are undamped.
    """
    import control

    from controllers.lqr import discretize
    from ocp_crane import CraneModel

    lin = CraneModel(params).linearize()
    Ad, Bd = discretize(lin.A, lin.B, dt)
    return control.ss(Ad, Bd, lin.C[:5], np.zeros((5, 1)), dt)


def loop_margins(controller_system, plant, dt: float | None = None) -> Margins:
    """Margins of ``L(z) = -C(z) G(z)``, the loop broken at the plant input.

    Parameters
    ----------
    controller_system : control.StateSpace
        ``y -> u`` (5 inputs, 1 output), e.g. :func:`pid_system`.
    plant : control.StateSpace
        ``u -> y`` (1 input, 5 outputs), e.g. :func:`plant_system`; same sample time.

    Returns
    -------
    Margins
    """
    import control

    with warnings.catch_warnings():
        # the rigid body and the integrator put poles at z = 1: the response at w = 0 is singular
        warnings.filterwarnings("ignore", "singular matrix in frequency response", RuntimeWarning)
        return _margins(-(controller_system * plant))


def _margins(loop) -> Margins:
    import control

    dt = float(loop.dt)
    gm, pm, _, wpc, wgc, _ = (np.atleast_1d(np.asarray(v, dtype=float))
                              for v in control.stability_margins(loop, returnall=True))
    gains = [1.0 / abs(complex(loop(np.exp(1j * w * dt)))) for w in wpc if math.isfinite(w)]
    at_nyquist = complex(loop(-1.0))
    if at_nyquist.real < 0 and abs(at_nyquist.imag) <= 1e-9 * max(abs(at_nyquist), 1e-300):
        gains.append(1.0 / abs(at_nyquist))
    up = [g for g in gains if g > 1]
    down = [g for g in gains if g < 1]
    pms = [(p, w) for p, w in zip(pm, wgc) if math.isfinite(p) and math.isfinite(w)]
    if pms:
        phase, w_c = min(pms, key=lambda pw: abs(pw[0]))
        delays = [math.radians(p) / w for p, w in pms if w > 0 and p > 0]
        delay = min(delays) if delays else 0.0
    else:
        phase, w_c, delay = math.inf, math.nan, math.inf
    cl = control.feedback(loop, 1, sign=-1)
    stable = bool(np.all(np.abs(control.poles(cl)) < 1.0))
    return Margins(gain_margin=min(up) if up else math.inf, gain_margin_low=max(down) if down else 0.0,
                   phase_margin=float(phase), delay_margin=float(delay), crossover=float(w_c), stable=stable)


#: The (design model, plant) pairs of :func:`margins_table`: label -> (design changes, plant changes)
#: applied to :class:`~ocp_crane.CraneParams`.
MARGIN_CASES = {
    "nominal (faithful)": ({}, {}),
    "nominal (consistent)": ({"model": "consistent"}, {"model": "consistent"}),
    "faithful design, consistent plant": ({}, {"model": "consistent"}),
    "consistent design, faithful plant": ({"model": "consistent"}, {}),
    "1-mode design, 8-mode plant": ({"n_modes": 1}, {"n_modes": 8}),
    "2-mode design, 8-mode plant": ({"n_modes": 2}, {"n_modes": 8}),
    "4-mode design, 8-mode plant": ({}, {"n_modes": 8}),
}


def margins_table(controllers=("pid", "lqr"), cases=None, *, dt: float = 0.1):
    """Margins of each linear controller for each (design model, plant) pair.

    Parameters
    ----------
    controllers : sequence of {"pid", "lqr"}
        Built with :func:`controllers.make_controller` and their default gains.
    cases : dict, optional
        Label -> (design changes, plant changes) (default :data:`MARGIN_CASES`).
    dt : float
        Sample period [s].

    Returns
    -------
    pandas.DataFrame
        One row per controller and case: ``controller, case, design, plant, stable,
        gain_margin, gain_margin_db, gain_margin_low, phase_margin [deg], delay_margin [s],
        crossover [rad/s]``, and ``phase_margin_loss`` [deg]: the phase margin on the
        design model minus that on the plant.
    """
    import pandas as pd

    from controllers import make_controller
    from ocp_crane import CraneParams

    rows = []
    for name in controllers:
        if name not in ("pid", "lqr"):
            raise ValueError(f"controller {name!r} has no linear form here: must be 'pid' or 'lqr'")
        for label, (design_change, plant_change) in (cases or MARGIN_CASES).items():
            design = replace(CraneParams(), **design_change)
            plant = replace(CraneParams(), **plant_change)
            ctrl = make_controller(name, design_params=design, dt=dt)
            system = pid_system(ctrl.gains, dt) if name == "pid" else lqr_system(ctrl)
            on_design = loop_margins(system, plant_system(design, dt))
            on_plant = loop_margins(system, plant_system(plant, dt))
            rows.append({"controller": name, "case": label, "design": _describe(design),
                         "plant": _describe(plant), "stable": on_plant.stable,
                         "gain_margin": on_plant.gain_margin, "gain_margin_db": on_plant.gain_margin_db,
                         "gain_margin_low": on_plant.gain_margin_low, "phase_margin": on_plant.phase_margin,
                         "delay_margin": on_plant.delay_margin, "crossover": on_plant.crossover,
                         "phase_margin_loss": on_design.phase_margin - on_plant.phase_margin})
    return pd.DataFrame(rows)


def _describe(params) -> str:
    return f"{params.model}, {params.n_modes} modes"

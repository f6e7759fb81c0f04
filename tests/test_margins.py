"""Stability margins: closed forms, independent frequency responses and closed-loop eigenvalues."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from controllers.pid import PidGains
from studies.analysis.margins import (Loop, closed_loop_poles, frequency_response, linear_form, loop_margins, loop_of,
                                      margins_of, margins_table, pid_system, plant_system)

M, DT = 150.0, 0.1


# -- 1. loops with closed-form margins --------------------------------------------------
def first_order(a: float, gain: float, delay: int = 0) -> Loop:
    """``L(z) = z^-delay gain / (z - a)``: a sampled first-order plant behind a static gain."""
    return Loop(np.array([[a]]), np.array([[1.0]]), np.array([[gain]]), 0.0, DT).delayed(delay)


def test_first_order_loop_matches_its_closed_form():
    # L(z) = Kb / (z - a): L(-1) = -Kb / (1 + a) is the only phase crossing, |e^{jt} - a| = Kb the gain one
    a, kb = 0.6, 0.9
    m = margins_of(first_order(a, kb))
    theta = math.acos((1 + a * a - kb * kb) / (2 * a))
    phase = -math.degrees(np.angle(np.exp(1j * theta) - a))
    assert m.stable and m.confirmed
    assert m.gain_margin == pytest.approx((1 + a) / kb, rel=1e-6)
    assert m.gain_margin_frequency == pytest.approx(math.pi / DT, rel=1e-12)
    assert m.gain_margin_low == 0.0  # stable for every smaller gain
    assert m.crossover == pytest.approx(theta / DT, rel=1e-6)
    assert m.phase_margin == pytest.approx(180 + phase, rel=1e-6)
    assert m.delay_margin == pytest.approx(math.radians(180 + phase) / (theta / DT), rel=1e-6)


def test_first_order_loop_with_one_sample_of_delay_matches_its_closed_form():
    # L(z) = Kb / (z (z - a)): arg L = -180° where |e^{jt} - a| = 1, i.e. cos t = a / 2; there
    # |L| = Kb, so GM = 1 / Kb, and the closed loop z^2 - a z + Kb has |z|^2 = Kb
    a, kb = 0.5, 0.8
    m = margins_of(first_order(a, kb, delay=1))
    theta_pc = math.acos(a / 2)
    theta_gc = math.acos((1 + a * a - kb * kb) / (2 * a))
    phase = -math.degrees(theta_gc + np.angle(np.exp(1j * theta_gc) - a))
    assert m.stable and m.confirmed
    assert m.gain_margin == pytest.approx(1 / kb, rel=1e-6)
    assert m.gain_margin_frequency == pytest.approx(theta_pc / DT, rel=1e-6)
    assert m.crossover == pytest.approx(theta_gc / DT, rel=1e-6)
    assert m.phase_margin == pytest.approx(180 + phase, rel=1e-6)
    tau = math.radians(180 + phase) / (theta_gc / DT)
    assert m.delay_margin == pytest.approx(tau, rel=1e-6)
    # the integer delay margin: the first n whose z^(n+1) (z - a) + Kb has a root outside the circle
    first = next(n for n in range(1, 50) if np.max(np.abs(np.roots(np.r_[1.0, -a, np.zeros(n), kb]))) > 1)
    assert m.delay_margin_samples == first and (first - 1) * DT < tau <= first * DT
    assert m.stable_gains == ((0.0, pytest.approx(1 / kb, rel=1e-9)),)


# -- the PID on a rigid mass against a hand-written frequency sweep ----------------------
def rigid_mass(dt=DT, mass=M):
    """ZOH sampling of ``M x'' = u`` with the measurement layout (x, x' and three zeros)."""
    import control

    C = np.zeros((5, 2))
    C[0, 0] = C[1, 1] = 1.0
    return control.ss([[1.0, dt], [0.0, 1.0]], [[dt ** 2 / (2 * mass)], [dt / mass]], C, np.zeros((5, 1)), dt)


def hand_loop(g: PidGains, z):
    """``L(z)`` by hand: ``(Kp + Ki dt z/(z-1)) Gx(z) + Kd Gv(z)``, ``Gx = dt^2 (z+1) / (2 M (z-1)^2)``,
    ``Gv = dt / (M (z-1))`` (the ZOH-sampled double integrator and its velocity)."""
    gx = DT ** 2 * (z + 1) / (2 * M * (z - 1) ** 2)
    gv = DT / (M * (z - 1))
    return (g.Kp + g.Ki * DT * z / (z - 1)) * gx + g.Kd * gv


def sweep_margins(g: PidGains):
    """Gain and phase crossovers on a dense grid of ``w`` in (0, pi/dt], refined by brentq."""
    L = lambda w: hand_loop(g, np.exp(1j * w * DT))  # noqa: E731
    w = np.linspace(1e-3, math.pi / DT, 200001)
    mag = np.abs(L(w)) - 1
    imag = np.imag(L(w))
    gcs = [brentq(lambda v: abs(L(v)) - 1, w[i], w[i + 1], xtol=1e-14)
           for i in np.flatnonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))]
    pcs = [brentq(lambda v: np.imag(L(v)), w[i], w[i + 1], xtol=1e-14)
           for i in np.flatnonzero(np.sign(imag[:-1]) != np.sign(imag[1:]))]
    pcs = [p for p in pcs if np.real(L(p)) < 0] + [math.pi / DT]  # L(-1) is real and negative
    gains = [1 / abs(L(p)) for p in pcs]
    pms = [180 + math.degrees(np.angle(L(v))) for v in gcs]
    return gcs, pms, gains


@pytest.mark.parametrize("omega", [1.0, 2.0])
def test_pid_on_a_rigid_mass_matches_a_frequency_sweep(omega):
    g = PidGains.from_bandwidth(omega, mass=M)
    m = loop_margins(pid_system(g, DT), rigid_mass())
    gcs, pms, gains = sweep_margins(g)
    assert len(gcs) == 1 and m.stable and m.confirmed
    assert m.crossover == pytest.approx(gcs[0], rel=1e-6)
    assert m.phase_margin == pytest.approx(pms[0], rel=1e-6)
    assert m.delay_margin == pytest.approx(math.radians(pms[0]) / gcs[0], rel=1e-6)
    assert m.gain_margin == pytest.approx(min(x for x in gains if x > 1), rel=1e-6)
    assert m.gain_margin_low == pytest.approx(max(x for x in gains if x < 1), rel=1e-6)
    # at the Nyquist frequency only the D term is left: L(-1) = -Kd dt / (2 M)
    assert 1 / (g.Kd * DT / (2 * M)) in [pytest.approx(x, rel=1e-12) for x in gains]
    # the integer delay margin brackets the continuous estimate
    n = m.delay_margin_samples
    assert (n - 1) * DT < m.delay_margin <= n * DT


def test_delay_states_are_a_pure_delay():
    loop = loop_of(pid_system(PidGains(), DT), rigid_mass())
    w = np.linspace(0.05, math.pi / DT, 37)
    for n in (1, 3):
        assert np.allclose(frequency_response(loop.delayed(n), w),
                           np.exp(-1j * w * DT * n) * frequency_response(loop, w), rtol=1e-10, atol=0)


# -- 2. the paper's PID and LQR on the faithful model ---------------------------------------
@pytest.fixture(scope="module")
def faithful_loops():
    from controllers import make_controller
    from ocp_crane import CraneParams

    plant = plant_system(CraneParams(), DT)
    ctrls = {name: make_controller(name, dt=DT) for name in ("pid", "lqr")}
    ctrls["lqr-continuous"] = make_controller("lqr", dt=DT, design="continuous")  # the design before issue 24
    loops = {name: loop_of(linear_form(c), plant) for name, c in ctrls.items()}
    return ctrls, loops, {name: margins_of(loop) for name, loop in loops.items()}


def _closed_loop_stable(loop: Loop, gain: float) -> bool:
    """Stability of the closed loop built by python-control (independent of :meth:`Loop.closed_loop_matrix`)."""
    import control

    return bool(np.max(np.abs(control.poles(control.feedback(gain * loop.to_control(), 1)))) < 1)


@pytest.mark.parametrize("name, gm, pm, w_c", [("pid", 4.6166, 33.684, 21.990), ("lqr", 4.9977, 61.063, 4.9667),
                                                ("lqr-continuous", 3.7100, 22.571, 22.227)])
def test_gain_margins_are_confirmed_by_eigenvalues(faithful_loops, name, gm, pm, w_c):
    _, loops, margins = faithful_loops
    loop, m = loops[name], margins[name]
    assert m.stable and m.confirmed
    # the referee's numbers (closed-loop eigenvalues and a dense grid), not python-control's 2.41 / 1.92
    assert m.gain_margin == pytest.approx(gm, rel=1e-4)
    assert m.phase_margin == pytest.approx(pm, rel=1e-4) and m.crossover == pytest.approx(w_c, rel=1e-4)
    for check in (_closed_loop_stable, lambda lp, k: bool(np.max(np.abs(closed_loop_poles(lp, k))) < 1)):
        assert check(loop, 0.98 * m.gain_margin) and not check(loop, 1.02 * m.gain_margin)
        assert check(loop, 1.0)
        if m.gain_margin_low > 0:  # PID's integral action: conditionally stable
            assert check(loop, 1.02 * m.gain_margin_low) and not check(loop, 0.98 * m.gain_margin_low)
    assert (name == "pid") == (m.gain_margin_low > 0)


@pytest.mark.parametrize("name", ["pid", "lqr"])
def test_the_crossings_are_crossings(faithful_loops, name):
    """|L| = 1 and arg L = -180° at the reported crossings, by python-control's own frequency response."""
    import control

    _, loops, margins = faithful_loops
    sys, m = loops[name].to_control(), margins[name]
    kinds = {c.kind for c in m.crossings}
    assert kinds == {"gain", "phase"}
    w = np.array([c.frequency for c in m.crossings])
    resp = control.frequency_response(sys, w)
    mag, phase = np.atleast_1d(np.squeeze(resp.magnitude)), np.atleast_1d(np.squeeze(resp.phase))
    for c, g, ph in zip(m.crossings, mag, np.degrees(phase)):
        if c.kind == "gain":
            assert g == pytest.approx(1.0, abs=1e-6)
        else:
            assert abs((ph + 180.0 + 180.0) % 360.0 - 180.0) < 1e-6
    # the reported margins come from those crossings
    assert m.crossover in [c.frequency for c in m.crossings if c.kind == "gain"]
    assert 1 / m.gain_margin == pytest.approx(
        next(c.magnitude for c in m.crossings if c.frequency == m.gain_margin_frequency), rel=1e-12)
    # one sample of delay destabilizes both (integer delay margin 1, continuous estimate below dt)
    assert m.delay_margin_samples == 1 and 0 < m.delay_margin < DT
    assert not margins_of(loops[name].delayed(1), delays=False).stable


def test_frequency_response_matches_python_control(faithful_loops):
    import control

    _, loops, _ = faithful_loops
    w = np.geomspace(1e-2, math.pi / DT, 101)
    resp = control.frequency_response(loops["lqr"].to_control(), w)
    theirs = np.squeeze(resp.magnitude) * np.exp(1j * np.squeeze(resp.phase))
    assert np.allclose(frequency_response(loops["lqr"], w), theirs, rtol=1e-8, atol=0)


@pytest.mark.parametrize("name", ["pid", "lqr"])
def test_linear_forms_are_the_controllers(faithful_loops, name):
    """The linear form reproduces the controller's own steps on small signals (no clipping)."""
    ctrls, _, _ = faithful_loops
    ctrl = ctrls[name]
    system = linear_form(ctrl)
    ctrl.reset(seed=0)
    rng = np.random.default_rng(1)
    x = np.zeros(system.A.shape[0])
    for k in range(40):
        y = 1e-3 * rng.standard_normal(5)
        u, _ = ctrl.step(k * DT, y[None, :], np.zeros((1, 3)))
        u_lin = system.C @ x + system.D @ y
        x = system.A @ x + system.B @ y
        assert float(u[0]) == pytest.approx(float(u_lin[0]), rel=1e-9, abs=1e-12)


def test_margins_table_rows():
    t = margins_table(controllers=("pid",), cases={"nominal": ({}, {}), "swap": ({}, {"model": "consistent"})},
                      input_delays=(0, 1), delays=False)
    assert list(t["case"]) == ["nominal", "nominal", "swap", "swap"] and list(t["input_delay"]) == [0, 1, 0, 1]
    nominal = t[t["case"] == "nominal"].set_index("input_delay")
    assert nominal.loc[0, "stable"] and nominal.loc[0, "phase_margin_loss"] == 0.0
    assert not nominal.loc[1, "stable"] and math.isnan(nominal.loc[1, "gain_margin"])
    assert t["confirmed"].all()
    with pytest.raises(ValueError, match="no linear form"):
        margins_table(controllers=("hsmc",))


def test_cli_writes_the_table_units_and_figures(tmp_path, capsys):
    import json

    import pandas as pd

    from studies.cli import main

    out = tmp_path / "m"
    assert main(["margins", "--controllers", "pid", "--delays", "0,1", "--set", "plant.n_modes=2",
                 "--out", str(out), "--quiet"]) == 0
    table = pd.read_csv(out / "margins.csv")
    assert list(table["input_delay"]) == [0, 1] and list(table["case"]) == ["n_modes=2"] * 2
    assert table.loc[0, "stable"] and not table.loc[1, "stable"] and table["confirmed"].all()
    units = json.loads((out / "margins.units.json").read_text())["units"]
    assert units["phase_margin"] == "deg" and units["delay_margin"] == "s" and set(units) == set(table.columns)
    for kind in ("bode", "nyquist"):  # a case of one's own is drawn without delay
        assert (out / f"{kind}_pid_n-modes-2_delay0.png").stat().st_size > 0
        assert not (out / f"{kind}_pid_n-modes-2_delay1.png").exists()
    assert "pid" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["margins", "--controllers", "hsmc"])
    assert exc.value.code == 2 and "linear form" in capsys.readouterr().err

"""Stability margins: a sampled PID on a rigid mass against an independent frequency sweep."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from controllers.pid import PidGains
from studies.analysis.margins import loop_margins, margins_table, pid_system

M, DT = 150.0, 0.1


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
    assert len(gcs) == 1 and m.stable
    assert m.crossover == pytest.approx(gcs[0], rel=1e-6)
    assert m.phase_margin == pytest.approx(pms[0], rel=1e-6)
    assert m.delay_margin == pytest.approx(math.radians(pms[0]) / gcs[0], rel=1e-6)
    assert m.gain_margin == pytest.approx(min(x for x in gains if x > 1), rel=1e-6)
    assert m.gain_margin_low == pytest.approx(max(x for x in gains if x < 1), rel=1e-6)
    # at the Nyquist frequency only the D term is left: L(-1) = -Kd dt / (2 M)
    assert 1 / (g.Kd * DT / (2 * M)) in [pytest.approx(x, rel=1e-12) for x in gains]


def test_a_delay_at_the_delay_margin_is_marginal():
    """An input delay of d samples, d dt just under/over the delay margin: stable/unstable."""
    import control

    g = PidGains.from_bandwidth(1.0, mass=M)
    m = loop_margins(pid_system(g, DT), rigid_mass())
    d = m.delay_margin / DT
    assert 1 < d < 20
    for n, expect in ((math.floor(d), True), (math.ceil(d), False)):
        delay = control.ss(np.eye(n, k=-1), np.eye(n, 1), np.eye(1, n, n - 1), 0, DT)
        loop = loop_margins(pid_system(g, DT), rigid_mass() * delay)
        assert loop.stable is expect, (n, d)


def test_margins_table_rows():
    t = margins_table(cases={"nominal": ({}, {}), "swap": ({}, {"model": "consistent"})})
    assert list(t["controller"]) == ["pid", "pid", "lqr", "lqr"]
    assert np.all(t.loc[t["case"] == "nominal", "phase_margin_loss"] == 0.0)
    assert t.loc[t["case"] == "nominal", "stable"].all()
    with pytest.raises(ValueError, match="no linear form"):
        margins_table(controllers=("hsmc",))

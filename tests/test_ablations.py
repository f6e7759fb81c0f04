"""Ablations of the proposed law: registered names, the contract, and what each one changes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controllers import ABLATION_NAMES, check_controller, controller_class, controller_record, make_controller
from controllers.proposed import ProposedGains

pytest.importorskip("torch")

DT = 0.1


def open_loop_data(B=2, K=40, seed=3):
    """Measurements (K, B, 5) of a trolley swinging about the target, references (K, B, 3)."""
    rng = np.random.default_rng(seed)
    t = np.arange(K)[:, None] * DT
    amp = rng.uniform(0.5, 1.5, (1, B))
    y = np.stack([1.2 + amp * np.sin(0.7 * t), 0.7 * amp * np.cos(0.7 * t), 0.05 * amp * np.sin(3.7 * t),
                  0.18 * amp * np.cos(3.7 * t), 0.01 * amp * np.sin(3.7 * t)], -1)
    r = np.stack([np.full((K, B), 1.2), np.zeros((K, B)), np.zeros((K, B))], -1)
    return y, r


def run(ctrl, y, r, seed=0):
    K, B = y.shape[:2]
    ctrl.reset(seed=[seed + i for i in range(B)] if B > 1 else seed, batch_size=B)
    us, sig = [], {}
    for k in range(K):
        u, info = ctrl.step(k * DT, y[k], r[k])
        us.append(u.copy())
        for key, val in info.items():
            if key != "compute_time":
                sig.setdefault(key, []).append(np.array(val, dtype=float))
    return np.array(us), {k: np.array(v) for k, v in sig.items()}


@pytest.mark.parametrize("name", ABLATION_NAMES)
def test_each_ablation_follows_the_contract(name):
    check_controller(lambda: make_controller(name, dt=DT))
    assert make_controller(name).name == name


def test_nn_off_is_the_compensator_free_law():
    y, r = open_loop_data()
    full_u, full = run(make_controller("proposed", dt=DT), y, r)
    off_u, off = run(make_controller("proposed-nn-off", dt=DT), y, r)
    # the law's state (integrals, filter, Theta) does not depend on the input, so on the same
    # measurements the NN-off input is the full law's u_sm + u_ad, i.e. its u_raw minus u_psi
    assert np.max(np.abs(full["u_psi"])) > 0  # the full law's NN did act
    np.testing.assert_allclose(off["u_raw"], full["u_sm"] + full["u_ad"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(off["u_raw"], full["u_raw"] - full["u_psi"], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(off["u_psi"], 0.0)
    np.testing.assert_array_equal(off["theta"], full["theta"])
    # and the same as the proposed controller built with compensator=False
    plain_u, _ = run(make_controller("proposed", dt=DT, gains=ProposedGains(compensator=False)), y, r)
    np.testing.assert_allclose(off_u, plain_u, rtol=0, atol=1e-12)


def test_what_each_ablation_changes():
    y, r = open_loop_data()
    _, full = run(make_controller("proposed", dt=DT), y, r)
    _, fixed = run(make_controller("proposed-theta-fixed", dt=DT), y, r)
    np.testing.assert_array_equal(fixed["theta"], ProposedGains().theta0)
    assert np.min(full["theta"]) < ProposedGains().theta0  # the paper's Theta moves (down)
    _, sig = run(make_controller("proposed-sigma-off", dt=DT), y, r)
    np.testing.assert_array_equal(sig["sigma"], 1.0)
    assert np.any(full["sigma"] == 2.0)  # the paper's sigma switched to alpha1
    _, proj = run(make_controller("proposed-theta-projection", dt=DT), y * 3, r)
    assert np.all(proj["theta"] >= -100.0) and np.min(proj["theta"]) == -100.0
    _, e3 = run(make_controller("proposed-eta-1e3", dt=DT), y, r)
    np.testing.assert_allclose(e3["eta"], 1e3 * full["eta"], rtol=1e-15)
    _, e4 = run(make_controller("proposed-eta-1e4", dt=DT), y, r)
    assert np.max(np.abs(e4["u_psi"])) > 100 * np.max(np.abs(full["u_psi"]))


def test_ablation_gains_apply_on_top_and_guard_the_ablation():
    cls = controller_class("proposed-nn-off")
    record = controller_record("proposed-nn-off")
    assert record.group == "ablation" and record.gains_type is cls.gains_type and record.search_space is None
    from studies.experiment.specs import build_gains

    g = build_gains("proposed-nn-off", {"Kp1": 300.0})
    assert g.Kp1 == 300.0 and g.compensator is False
    with pytest.raises(ValueError, match="NnOffGains"):
        cls(gains=ProposedGains())
    assert replace(g, Kp1=400.0) == type(g)()

"""The headline scenarios and sampled-data realism (issue 22): the new metrics on signals
with closed-form answers, the actuator and encoder wrappers, the JONSWAP wave load, the new
scenarios' definitions, and the one-sample delay caught by both the 60 s metrics and the margins."""

import dataclasses
import math
import re

import numpy as np
import pytest

from controllers import check_controller, make_controller
from controllers.realtime import FirstOrderLag, InputDelay, Quantizer, with_actuation
from studies import metrics as M
from studies.experiment.realism import SAMPLED_DATA, Actuation
from studies.experiment.scenarios import (HEADLINE_PAIRS, HEADLINE_SCENARIOS, MOVE_SIZES, PAPER_CONDITIONS, SCENARIOS,
                                          get_scenario, with_damping)
from studies.experiment.waves import WaveLoad, jonswap_shape
from test_metrics import make_result

DT = 0.1


def _result(u, x, v=None, w_tip=None, t_move=0.0):
    t = np.arange(len(x)) * DT
    move = {"time": t_move, "start": 0.0, "target": 1.0}
    r = make_result(t, x, np.zeros(len(x)), u=u, w_tip=w_tip, meta={"move": move})
    if v is not None:
        out = r.outputs.copy()
        out[:, 1] = v
        r = dataclasses.replace(r, outputs=out, measurements=out[:, :5])
    return r


# -- metrics ----------------------------------------------------------------------
def test_work_and_peak_power_of_a_constant_force_on_a_known_motion():
    # a constant 100 N while the trolley moves forward then back by 1 m each way
    t = np.arange(201) * DT
    x = np.sin(np.pi * t / 20.0)               # 0 -> 1 (t = 10 s) -> 0 (t = 20 s)
    v = np.pi / 20.0 * np.cos(np.pi * t / 20.0)
    r = _result(np.full(201, 100.0), x, v)
    # |u| |dx| summed: 100 N * (1 m out + 1 m back), exact (the speed changes sign at a sample)
    assert M.mechanical_work(r) == pytest.approx(200.0, rel=1e-12)
    assert M.peak_power(r) == pytest.approx(100.0 * np.pi / 20.0, rel=1e-12)  # at t = 0 and 20 s
    assert M.METRICS["mechanical_work"].unit == "J" and M.METRICS["peak_power"].unit == "W"


def test_chattering_split_adds_up_and_lands_on_the_window():
    rng = np.random.default_rng(3)
    u = rng.normal(0, 50, 301)
    r = _result(u, np.zeros(301), t_move=2.0)  # steady window from t = 12 s, sample 120
    total, early, late = M.chattering_energy(r), M.chattering_transient(r), M.chattering_steady(r)
    assert early + late == pytest.approx(total, rel=1e-12)
    applied = u[:-1]
    assert late == pytest.approx(np.sum(np.diff(applied[119:]) ** 2) / DT, rel=1e-12)  # jumps at t >= 12 s


def test_input_power_above_1hz_is_half_the_amplitude_squared():
    t = np.arange(301) * DT
    # steady window 10 s .. 30 s (200 applied samples): whole cycles of both sinusoids
    u = 40.0 + 30.0 * np.sin(2 * np.pi * 0.25 * t) + 8.0 * np.sin(2 * np.pi * 2.0 * t + 0.3)
    r = _result(u, np.zeros(301))
    assert M.input_power_above_1hz(r) == pytest.approx(8.0**2 / 2, rel=1e-10)
    assert M.input_power_above(r, cutoff=0.1) == pytest.approx(30.0**2 / 2 + 8.0**2 / 2, rel=1e-10)


def test_sway_and_regulation_after_the_move():
    t = np.arange(601) * DT
    w = np.where(t >= 15.0, 0.02 * np.sin(2 * np.pi * t), 0.5)  # a big transient, then 2 cm of sway
    r = _result(np.zeros(601), np.where(t >= 15.0, 0.01, 1.0), w_tip=w, t_move=5.0)
    # 451 samples in [15, 60] s, 10 per cycle of sin(2 pi t): sum sin^2 = 45 cycles * 5 (the last sample is 0)
    assert M.sway_after_move(r, delay=M.TRANSIENT_WINDOW) == pytest.approx(0.02 * math.sqrt(225 / 451), rel=1e-12)
    # the default window opens 5 s after the move (SWAY_DELAY): the last 5 s of the transient count
    assert M.sway_after_move(r) == pytest.approx(math.sqrt((50 * 0.25 + 225 * 0.02**2) / 501), rel=1e-12)
    assert M.regulation_mse(r) == pytest.approx(1e-4, rel=1e-12)
    assert math.isnan(M.sway_after_move(_result(np.zeros(50), np.zeros(50), t_move=0.0)))


# -- wrappers ---------------------------------------------------------------------
def _open_loop(ctrl, n=30):
    ctrl.reset(seed=0, batch_size=1)
    out = []
    for k in range(n):
        u, _ = ctrl.step(k * DT, np.zeros((1, 5)), np.array([[1.0, 0.0, 0.0]]))
        out.append(u[0])
    return np.array(out)


def test_first_order_lag_follows_its_closed_form_and_delay_shifts_by_one_sample():
    base = _open_loop(make_controller("pid"))
    tau = 0.3
    lagged = _open_loop(FirstOrderLag(make_controller("pid"), tau=tau))
    a = math.exp(-DT / tau)
    expect = np.zeros_like(base)
    for k in range(1, len(base)):
        expect[k] = a * expect[k - 1] + (1 - a) * np.clip(base[k - 1], -200, 200)
    assert np.array_equal(lagged, expect)
    delayed = _open_loop(InputDelay(make_controller("pid"), samples=1))
    assert delayed[0] == 0.0 and np.array_equal(delayed[1:], base[:-1])


def test_quantizer_rounds_each_channel_to_its_step():
    seen = []

    class Spy(type(make_controller("pid"))):
        def _step(self, t, y, r):
            seen.append(np.array(y))
            return super()._step(t, y, r)

    q = Quantizer(Spy(), steps=(1e-3, 0.0, 0.0, 0.0, 0.01))
    q.reset(seed=0, batch_size=1)
    q.step(0.0, np.array([[0.12345, 0.777, 0.1, 0.2, 0.026]]), np.zeros((1, 3)))
    assert seen[-1][0].tolist() == pytest.approx([0.123, 0.777, 0.1, 0.2, 0.03], abs=1e-15)
    with pytest.raises(ValueError, match="quantization"):
        Quantizer(make_controller("pid"), steps=(1, 2))


def test_wrapped_controllers_keep_the_contract_batch_equals_single():
    for kw in ({"lag": 0.2, "rate_limit": 500.0, "input_delay": 1}, {"quantization": (1e-4, 1e-3, 0, 0, 0)}):
        report = check_controller(lambda: with_actuation(make_controller("pid"), **kw))  # raises on a failure
        assert "batch = single runs" in report.properties


def test_actuation_checks_its_fields_and_ideal_is_none():
    assert Actuation().is_ideal and SAMPLED_DATA.input_delay == 1
    for bad in ({"input_delay": -1}, {"input_delay": 1.5}, {"lag": 0.0}, {"rate_limit": float("inf")},
                {"quantization": (1, 2, 3)}):
        field = next(iter(bad))
        with pytest.raises(ValueError, match=rf"Actuation\.{field} = "):
            Actuation(**bad)
    with pytest.raises(ValueError, match=r"Scenario\.actuation = "):
        get_scenario("none").with_(actuation={"input_delay": 1})
    sc = get_scenario("none").with_(actuation=Actuation())
    assert sc.actuation is None and "actuation" not in sc.to_dict()
    pid = make_controller("pid")
    assert sc.actuated(pid) is pid


# -- waves ------------------------------------------------------------------------
def test_jonswap_load_has_its_variance_its_peak_and_its_seed():
    sea = WaveLoad(name="sea", significant_force=60.0, peak_period=8.0)
    a, f, _ = sea.components(7)
    assert np.sum(a**2) / 2 == pytest.approx((60.0 / 4) ** 2, rel=1e-12)  # exactly (4 std)^2 / 16
    assert f[np.argmax(a)] == pytest.approx(1 / 8.0, rel=0.05)             # the largest component at f_p
    fine = np.linspace(0.05, 0.5, 20001)
    assert fine[np.argmax(jonswap_shape(fine, 0.125))] == pytest.approx(0.125, rel=1e-3)
    long = sea.wave_force(20000, 7, DT)  # 2000 s: the time average of F^2 tends to sum a^2 / 2
    assert np.mean(long**2) == pytest.approx(225.0, rel=0.05)
    assert np.array_equal(sea.wave_force(100, 7, DT), long[:100])
    assert not np.array_equal(sea.wave_force(100, 8, DT), long[:100])
    with pytest.raises(ValueError, match="Nyquist"):
        WaveLoad(name="fast", peak_period=0.5).wave_force(10, 0, DT)
    with pytest.raises(ValueError, match=r"WaveLoad\.gamma = "):
        WaveLoad(name="x", gamma=0.5)


def test_sea_scenario_puts_the_waves_on_the_distributed_channel_only():
    sc = get_scenario("sea")
    forcing = sc.forcing([11, 12])
    assert forcing.shape == (600, 2, 20)
    held = forcing[:, :, -1]
    assert np.array_equal(held[:, 0], sc.disturbance.wave_force(600, 11, DT))
    assert not forcing[:, :, :-1].any()  # no sinusoid slot and no trolley force is used
    assert sc.plant.current_speed == 0.2 and sc.plant.model == "consistent"


# -- the scenarios ----------------------------------------------------------------
def test_new_scenarios_are_realistic_by_default_and_paired_consistent_first():
    assert len(HEADLINE_SCENARIOS) == 3 + len(MOVE_SIZES)
    for name in HEADLINE_SCENARIOS:
        sc = SCENARIOS[name]
        assert sc.duration >= 60.0 and sc.actuation.input_delay == 1 and sc.plant.model == "consistent"
        twin = SCENARIOS[name.replace("-v1", "-faithful-v1")]
        assert twin.plant.model == "faithful" and dataclasses.replace(twin, name=name, plant=sc.plant,
                                                                       description=sc.description) == sc
    assert [p[0] for p in HEADLINE_PAIRS] == list(HEADLINE_SCENARIOS)
    for name in PAPER_CONDITIONS:  # the paper's conditions keep the paper's ideal loop
        assert SCENARIOS[name].actuation is None and SCENARIOS[name].duration in (20.0, 30.0)
    assert get_scenario("actuator").actuation == Actuation(input_delay=1, lag=0.2, rate_limit=1000.0)
    assert get_scenario("sensor").actuation.quantization[0] == 1e-4
    assert [SCENARIOS[f"move-{s:g}-v1"].reference.target for s in MOVE_SIZES] == list(MOVE_SIZES)


def test_damping_axis_changes_the_plant_only():
    sc = with_damping(get_scenario("move-1.2"), 0.005)
    assert sc.name == "move-1.2-zeta0.5pct-v1" and sc.plant.modal_damping_ratio == 0.005
    assert sc.design_params.modal_damping_ratio == 0.0 and sc.mismatch
    with pytest.raises(ValueError, match="ratio"):
        with_damping(sc, -0.1)


# -- the one-sample delay, seen by the metrics of a 60 s run and by the margins ------
def test_one_sample_of_delay_destabilizes_pid_and_lqr_on_the_faithful_plant():
    from studies.analysis.margins import margins_table
    from studies.run.study import run_study

    name = "move-1.2-faithful-v1"
    runs = run_study(["pid", "lqr"], [name], n_seeds=1, progress=False).runs.set_index("controller")
    for ctrl in ("pid", "lqr"):
        row = runs.loc[ctrl]
        assert row["status"] == "ok"
        assert row["limit_cycle"] == 1.0, ctrl                       # a sustained oscillation ...
        assert row["limit_cycle_frequency"] == pytest.approx(3.47, abs=0.05), ctrl  # ... of the 1st mode
        assert row["limit_cycle_growth"] > 0.0, ctrl                 # ... still growing after 60 s
    ideal = run_study(["pid"], [get_scenario(name).with_(actuation=None)], n_seeds=1, progress=False).runs
    assert ideal["limit_cycle"].iloc[0] == 0.0  # without the delay the same loop is quiet
    damped = run_study(["pid"], [with_damping(get_scenario(name), 0.005)], n_seeds=1, progress=False).runs
    assert damped["limit_cycle"].iloc[0] == 0.0  # 0.5 % of modal damping: the delayed loop is stable again
    cases = {"faithful": ({}, {}), "damped": ({}, {"modal_damping_ratio": 0.005})}
    table = margins_table(("pid", "lqr"), cases, input_delays=(0, 1), delays=False)
    stable = {(r.controller, r.case, r.input_delay): bool(r.stable) for r in table.itertuples()}
    assert stable == {("pid", "faithful", 0): True, ("pid", "faithful", 1): False, ("lqr", "faithful", 0): True,
                      ("lqr", "faithful", 1): False, ("pid", "damped", 0): True, ("pid", "damped", 1): True,
                      ("lqr", "damped", 0): True, ("lqr", "damped", 1): False}


def test_headline_table_puts_the_consistent_plant_first():
    import pandas as pd

    from studies.analysis.headline import headline_table

    ok, invalid = dict(status="ok", outcome="ok"), dict(status="invalid: at t = 1 s", outcome="invalid")
    runs = pd.DataFrame([
        dict(scenario="sea-faithful-v1", controller="pid", **ok, mse=1.0, limit_cycle=1.0),
        dict(scenario="sea-v1", controller="pid", **ok, mse=3.0, limit_cycle=0.0),
        dict(scenario="sea-v1", controller="pid", **ok, mse=5.0, limit_cycle=1.0),
        dict(scenario="sea-v1", controller="pid", **invalid, mse=99.0, limit_cycle=1.0),
        dict(scenario="move-3-v1", controller="lqr", **ok, mse=7.0, limit_cycle=0.0)])
    table = headline_table(runs).set_index(["scenario", "controller"])
    assert list(table.columns) == ["mse (consistent)", "limit cycles (consistent)", "mse (faithful)",
                                   "limit cycles (faithful)"]
    assert table.loc[("sea-v1", "pid")].tolist() == [4.0, 0.5, 1.0, 1.0]  # the invalid run is not averaged
    assert table.loc[("move-3-v1", "lqr"), "mse (consistent)"] == 7.0
    assert math.isnan(table.loc[("move-3-v1", "lqr"), "mse (faithful)"])
    assert list(table.index) == [("sea-v1", "pid"), ("move-3-v1", "lqr")]  # HEADLINE_PAIRS' order


def test_wave_load_keeps_its_own_sinusoids_and_noise():
    from ocp_crane import Sinusoid

    sea = WaveLoad(name="sea+low", sines=(Sinusoid(-50.0, 0.3),), noise_std=5.0, entry="trolley")
    assert sea.describe().startswith("-50 sin(2π·0.3 t) + N(0, 5²) held per period + JONSWAP waves 4σ = 60 N")
    assert "N(0" not in WaveLoad(name="sea").describe()
    own = sea.without_waves().forcing(50, seeds=[4], n_sines=3)
    both = sea.forcing(50, seeds=[4], n_sines=3, dt=DT)
    assert np.array_equal(both[:, 0, :9], own[:, 0, :9])          # the sinusoid slots unchanged
    assert np.array_equal(both[:, 0, 9], own[:, 0, 9] + sea.wave_force(50, 4, DT))  # waves on the trolley's held value


def test_a_campaign_applies_the_scenarios_actuator_to_every_controller():
    from studies import Campaign, ControllerSpec
    from studies.run.pipeline import execute_campaign

    c = Campaign(name="act", controllers=(ControllerSpec("pid"), ControllerSpec("hsmc")), scenarios=("actuator",),
                 draws=1, duration=3.0, metrics=("mse",))
    done = execute_campaign(c, keep_series=True)
    a, step = math.exp(-DT / 0.2), 1000.0 * DT
    for ctrl in ("pid", "hsmc"):
        res = done.series[("actuator", ctrl, 0)]
        v = res.signals["u_controller"]  # the controller's own input, before delay, rate limit and lag
        # rebuilt by hand: one sample late, then at most 1000 N/s, then the 0.2 s lag, from rest
        command, force = 0.0, [0.0]
        for k in range(len(v) - 1):
            delayed = v[k - 1] if k else 0.0
            command += np.clip(np.clip(delayed, -200, 200) - command, -step, step)
            force.append(a * force[-1] + (1 - a) * command)
        assert np.allclose(res.inputs[:-1], force[:-1], rtol=0, atol=1e-9), ctrl
        assert np.any(res.signals["rate_limited"][:-1] == 1.0), ctrl  # the limit did bind


def test_study_file_delay_key_is_checked_applied_and_hashed_only_when_given():
    from studies.experiment.studyfile import StudyFileError, parse_study_file

    def doc(**realism):
        d = {"study": {"name": "delay", "seed": 1, "draws": 1, "scenarios": ["move-1.2", "actuator", "none"]},
             "controllers": [{"name": "pid"}]}
        return {**d, "realism": realism} if realism is not None else d

    plain = parse_study_file({k: v for k, v in doc().items() if k != "realism"}).campaign
    assert plain.delay_samples is None and "delay_samples" not in plain.to_config()
    assert plain.scenario("move-1.2").actuation.input_delay == 1      # the scenarios' own delay
    assert plain.scenario("none").actuation is None
    two = parse_study_file(doc(delay_samples=2)).campaign
    assert two.scenario("move-1.2").actuation.input_delay == 2
    act = two.scenario("actuator").actuation
    assert (act.input_delay, act.lag, act.rate_limit) == (2, 0.2, 1000.0)  # the actuator is kept
    assert two.scenario("none").actuation.input_delay == 2           # the paper's ideal loop gets it too
    zero = parse_study_file(doc(delay_samples=0)).campaign
    assert zero.scenario("move-1.2").actuation is None               # an ideal actuation is none
    assert zero.scenario("actuator").actuation.input_delay == 0
    # in the hash only when given: given as the scenarios' own value it is still a different campaign
    same = parse_study_file(doc(delay_samples=1)).campaign
    assert same.scenario("move-1.2") == plain.scenario("move-1.2")
    assert len({plain.config_hash, same.config_hash, two.config_hash, zero.config_hash}) == 4
    assert parse_study_file(doc()).campaign.config_hash == plain.config_hash  # an empty [realism]
    for bad, words in ((-1, "[realism] delay_samples = -1 is not allowed: must be an integer in [0, 100]"),
                       (101, "delay_samples = 101 is not allowed"), (1.5, "delay_samples"), (True, "delay_samples")):
        with pytest.raises(StudyFileError, match=re.escape(words)):
            parse_study_file(doc(delay_samples=bad))
    with pytest.raises(StudyFileError, match="unknown key 'delay_sample'.*did you mean 'delay_samples'"):
        parse_study_file(doc(delay_sample=1))
    with pytest.raises(ValueError, match="Campaign.delay_samples"):
        dataclasses.replace(plain, delay_samples=-3)

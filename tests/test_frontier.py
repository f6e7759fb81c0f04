"""The hindsight trade-off frontier (ocp_crane.ocp.frontier, studies.analysis.frontier): replayed
through closed_loop, monotone, below every shipped controller, equal to an independent QP where
the problem is one, validated on read; and the discrimination rule.

The frontiers come from docs/frontiers_fast.json (benchmarks/bench_frontier.py --write, the
fast grid; a cold solve is ~20 s to minutes), seeded into a temporary cache (frontier.seed_cache,
as the docs' fast profile does) and validated by replay when read; the controllers run live."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from helpers import Replay
from studies import metrics as M
from studies.analysis import frontier as FR
from studies.analysis import frontier_distances as FD
from studies.run import closed_loop, plant_for, run_study

FIXTURE = Path(__file__).resolve().parent.parent / "docs" / "frontiers_fast.json"


@pytest.fixture(scope="module")
def frontiers(tmp_path_factory):
    """``{case: (scenario, seed, Frontier)}`` read through the (validating) cache."""
    folder = tmp_path_factory.mktemp("frontiers")
    mp = pytest.MonkeyPatch()
    mp.setattr(FR, "frontier_folder", lambda: folder)
    cases = FD.frontier_cases()
    # every case seeded, and the calm plans: a skipped one means the fixture is for another problem (regenerate it)
    assert FD.seed_stored(FIXTURE) == list(cases) + list(FD.causal_cases())
    out = {}
    for name, sc in cases.items():
        seed = sc.run_seeds(1)[0]
        f = FR.hindsight_frontier(sc, seed, grid=FR.FAST_GRID)
        assert f.cached  # read, not solved: the replay agreed with the stored metrics
        out[name] = (sc, seed, f)
    yield out
    mp.undo()


#: The cases the default suite runs the controllers on (every stored frontier is validated by replay;
#: the controllers' runs on the other 60 s cases cost ~2 s each: under the slow mark).
STUDY_CASES = ("none-v1", "move-0.3-v1", "sea-v1", "sea-stand-in-v1", "qp-v1")


def _study(frontiers, names):
    scs = [frontiers[n][0] for n in names if n in frontiers]
    return FD.attach_frontier(run_study(list(FD.SHIPPED_FAST), scs, progress=False), grid=FR.FAST_GRID)


@pytest.fixture(scope="module")
def study(frontiers):
    return _study(frontiers, STUDY_CASES)


def test_frontier_points_replay_through_the_closed_loop(frontiers):
    # the received inputs played back, and (with a delay or an actuator) the commands that deliver
    # them played back one delay earlier through the scenario's own actuation in the loop
    from ocp_crane.ocp.hindsight import actuator_commands

    for name, (sc, seed, f) in frontiers.items():
        plant = plant_for(sc.plant, sc.dt)
        a = sc.actuation
        for p in f.points:
            ctrls = [Replay(p.inputs, dt=sc.dt, u_min=sc.u_min, u_max=sc.u_max)]
            if a is not None:
                cmd = actuator_commands(p.inputs, dt=sc.dt, lag=a.lag)[a.input_delay:]
                ctrls.append(sc.actuated(Replay(cmd, dt=sc.dt, u_min=sc.u_min, u_max=sc.u_max)))
            for ctrl in ctrls:
                r = closed_loop(plant, ctrl, reference=sc.reference_array(), forcing=sc.forcing([seed], plant.n_sines),
                                x0=plant.model.rest_state(sc.x0), seeds=[seed], params=[sc.plant],
                                move=sc.reference.last_move)[0]
                assert FR.yardstick_metric(sc)(r) == pytest.approx(p.mse, rel=1e-9, abs=0), name
                assert M.chattering_energy(r) == pytest.approx(p.activity, rel=1e-9, abs=0), name
                assert M.sway_after_move(r) == pytest.approx(p.sway, rel=1e-9, abs=0), name
            if a is not None and a.rate_limit is not None:  # the optimum respects the limit: the loop's acts at rounding
                assert np.max(np.abs(np.diff(np.r_[0.0, cmd]))) <= a.rate_limit * sc.dt * (1 + 1e-12), name
            assert p.inputs.min() >= sc.u_min and p.inputs.max() <= sc.u_max
            if p.sway_bound is not None:  # the bound holds (IPOPT's constraint tolerance)
                assert p.sway <= p.sway_bound * (1 + 1e-6), name
            # the optimizer's objective is the replayed one
            assert p.objective == pytest.approx(p.mse + p.activity_weight * p.activity, rel=1e-6), name


def test_mse_along_the_frontier_is_non_increasing_in_activity(frontiers):
    for name, (sc, seed, f) in frontiers.items():
        act, mse = f.curve()
        assert np.all(np.diff(act) > 0) and np.all(np.diff(mse) <= 0), name
        grid = np.logspace(np.log10(act[0]) + 1e-12, np.log10(act[-1]) + 1, 200)
        assert np.all(np.diff(f.mse_at(grid)) <= 1e-15), name
        assert f.mse_at(act[-1] * 10)[0] == f.floor and math.isnan(f.mse_at(act[0] / 2)[0])
        # the scalarization: a larger lambda buys less activity with more MSE (unbounded points)
        free = [p for p in f.points if p.sway_bound is None]
        assert [p.activity_weight for p in free] == list(FR.FAST_GRID.activity_weights)
        assert all(b.mse >= a.mse * (1 - 1e-9) and b.activity <= a.activity * (1 + 1e-9)
                   for a, b in zip(free, free[1:])), name
        assert free[0].label == "floor" and all(p.label == "best found" for p in f.points[1:])


def test_no_shipped_controller_lies_below_its_frontier(study):
    _assert_none_below(study.runs)


@pytest.mark.slow  # the controllers on the other stored 60 s frontiers (~2 s per case)
def test_no_shipped_controller_lies_below_the_other_stored_frontiers(frontiers):
    others = [n for n in frontiers if n not in STUDY_CASES]
    assert others
    _assert_none_below(_study(frontiers, others).runs)


def _assert_none_below(runs):
    assert runs.frontier_excess_mse.notna().all(), runs[["scenario", "controller", "frontier_excess_mse"]]
    # below the supporting-line bound (what the points prove if they are global optima): never,
    # beyond the stated tolerance
    below = runs[runs.frontier_excess_mse_max < -FD.FRONTIER_TOLERANCE]
    assert below.empty, below[["scenario", "controller", "mse", "chattering_energy", "frontier_excess_mse_max"]]
    # the interpolated frontier lies above the bound: the true excess is between the two columns (the
    # hindsight reference's; against a causal plan a run may lie below: it beats the plan)
    hind = runs.reference == "hindsight"
    assert (runs.frontier_excess_mse[hind] <= runs.frontier_excess_mse_max[hind] + 1e-12).all()
    yardstick = {n: sc.yardstick for n, sc in FD.frontier_cases().items()}
    track = np.where(runs.scenario.map(yardstick) == "mse", runs.mse, runs.regulation_mse)  # its scenario's metric
    assert np.allclose(runs.frontier_excess_mse, track / runs.frontier_mse - 1)
    # no run dominates a frontier point in (MSE, activity, sway) by more than the tolerance
    assert (runs.frontier_epsilon[hind] > np.log10(1 - FD.FRONTIER_TOLERANCE)).all(), runs.frontier_epsilon


def _linear_responses(sc, seed):
    """``(p_free, G)``: positions of the free response and of a unit input in each period (a linear plant)."""
    K = sc.n_periods
    U = np.vstack([np.zeros(K), np.eye(K)])
    plant = plant_for(sc.plant, sc.dt)
    runs = closed_loop(plant, FR._Playback(U, dt=sc.dt, u_min=-2.0, u_max=2.0), reference=sc.reference_array(),
                       forcing=np.repeat(sc.forcing([seed], plant.n_sines), K + 1, axis=1),
                       x0=np.tile(plant.model.rest_state(sc.x0), (K + 1, 1)), seeds=[seed] * (K + 1),
                       params=[sc.plant] * (K + 1))
    P = np.array([r.position for r in runs])           # (K+1 runs, K+1 samples)
    return P[0], (P[1:] - P[0]).T                      # G: (K+1 samples, K inputs)


def test_drag_free_frontier_matches_the_independent_qp(frontiers):
    # C_d = 0: the period map is linear, so MSE + lambda * chattering over box bounds is a convex
    # QP; solved here by scipy's bounded least squares on the plant's own impulse responses
    from scipy.optimize import lsq_linear

    sc, seed, f = frontiers["qp-v1"]
    assert sc.plant.C_d == 0.0
    K, dt = sc.n_periods, sc.dt
    p_free, G = _linear_responses(sc, seed)
    b0 = sc.reference_array()[:, 0] - p_free
    D = np.diff(np.eye(K), axis=0)
    for p in (q for q in f.points if q.sway_bound is None):
        A = np.vstack([G / math.sqrt(K + 1), math.sqrt(p.activity_weight / dt) * D])
        b = np.r_[b0 / math.sqrt(K + 1), np.zeros(K - 1)]
        qp = lsq_linear(A, b, bounds=(sc.u_min, sc.u_max), method="bvls", tol=1e-14)
        mse = float(np.mean((p_free + G @ qp.x - sc.reference_array()[:, 0]) ** 2))
        act = float(np.sum(np.diff(qp.x) ** 2) / dt)
        assert p.mse + p.activity_weight * p.activity == pytest.approx(mse + p.activity_weight * act, rel=1e-6)
        if p.activity_weight > 0:  # strictly convex: the same minimiser (at lambda = 0 only its MSE is unique)
            assert p.mse == pytest.approx(mse, rel=1e-6) and p.activity == pytest.approx(act, rel=1e-6)
            assert np.max(np.abs(p.inputs - qp.x)) < 1e-3 * sc.u_max


def test_drag_free_frontier_through_a_lag_and_a_rate_limit_matches_the_independent_qp(frontiers):
    # the actuator written as a state: f_{k+1} = a f_k + (1 - a) r_k from f_0 = 0 (a = exp(-dt/tau)),
    # the command r = cumsum of its steps, each step boxed by the rate limit (r_0 = 0: the delay);
    # the input bounds are left out and checked inactive at the QP's optimum, so it is the optimum
    # of the bounded problem too; solved by scipy's bounded least squares on the plant's impulse responses
    from scipy.optimize import lsq_linear

    sc, seed, f = frontiers["qp-actuator-v1"]
    act = sc.actuation
    assert sc.plant.C_d == 0.0 and act.lag is not None and act.rate_limit is not None and act.input_delay == 1
    K, dt, step = sc.n_periods, sc.dt, act.rate_limit * sc.dt
    p_free, G = _linear_responses(sc.with_(actuation=None), seed)
    a, lag = math.exp(-dt / act.lag), np.zeros((K, K))   # the lag's response to a unit command in period j
    for j in range(K):
        state = 0.0
        for k in range(j + 1, K):
            state = a * state + (1 - a) * (k - 1 == j)
            lag[k, j] = state
    S = np.tril(np.ones((K, K)))[:, 1:]                 # r = S dr, r_0 = 0
    D = np.diff(np.eye(K), axis=0)
    b0 = sc.reference_array()[:, 0] - p_free
    for p in (q for q in f.points if q.sway_bound is None):
        A = np.vstack([G @ lag @ S / math.sqrt(K + 1), math.sqrt(p.activity_weight / dt) * D @ lag @ S])
        b = np.r_[b0 / math.sqrt(K + 1), np.zeros(K - 1)]
        qp = lsq_linear(A, b, bounds=(-step, step), method="bvls", tol=1e-14, max_iter=100 * K)
        assert qp.status > 0, qp.message                     # converged (not the iteration limit)
        r = S @ qp.x
        assert sc.u_min < r.min() and r.max() < sc.u_max      # the bounds are inactive
        if p.activity_weight == 0:                           # the rate limit binds (else the test could not fail)
            assert np.sum(np.abs(qp.x) > step * (1 - 1e-9)) >= 5
        u = lag @ r
        mse = float(np.mean((p_free + G @ u - sc.reference_array()[:, 0]) ** 2))
        activity = float(np.sum(np.diff(u) ** 2) / dt)
        assert p.mse + p.activity_weight * p.activity == pytest.approx(mse + p.activity_weight * activity, rel=1e-6)
        if p.activity_weight > 0:
            assert p.mse == pytest.approx(mse, rel=1e-6) and p.activity == pytest.approx(activity, rel=1e-6)


def test_drag_free_frontier_is_a_proven_floor_below_every_controller(frontiers, study):
    # convex: each point is the global optimum of MSE + lambda activity, so the supporting lines
    # bound every input's MSE at its activity, with no tolerance but rounding
    sc, seed, f = frontiers["qp-v1"]
    runs = study.runs[study.runs.scenario == "qp-v1"]
    bound = f.lower_bound(runs.chattering_energy.to_numpy())
    assert np.all(runs.mse.to_numpy() >= bound * (1 - 1e-9))
    act, mse = f.curve()
    assert np.all(f.lower_bound(act) <= mse * (1 + 1e-9))   # the bound lies below the points
    assert f.lower_bound([1e12])[0] == pytest.approx(f.floor)


def test_discrimination_rule(study):
    d = FD.discrimination(study.runs).set_index("scenario")
    assert not d.loc["none-v1", "discriminating"], d     # the paper's step: saturated, every controller alike
    assert d.loc["move-0.3-v1", "discriminating"], d      # a new scenario (the move family's smallest move)
    assert d.loc["sea-stand-in-v1", "discriminating"], d
    assert (d.controllers == len(FD.SHIPPED_FAST)).all()
    with pytest.raises(ValueError, match="threshold"):
        FD.discrimination(study.runs, threshold=0)


def test_one_arbitrarily_bad_controller_does_not_make_a_scenario_discriminate():
    # a synthetic runs table (the rule is a pure function of it): five controllers within 4 points
    # of each other on three seeds; then one of them made arbitrarily bad, and a tuned one too
    import pandas as pd

    rng = np.random.default_rng(3)
    base = {"pid": 0.03, "lqr": 0.02, "hsmc": 0.04, "nnsmc": 0.06, "proposed": 0.05}

    def table(excess):
        return pd.DataFrame([{"scenario": "flat-v1", "controller": c, "seed": s,
                              "frontier_excess_mse": m + 0.002 * rng.standard_normal()}
                             for c, m in excess.items() for s in range(3)])

    calm = FD.discrimination(table(base)).iloc[0]
    assert not calm.discriminating and calm.spread == pytest.approx(0.03, abs=0.01)
    assert calm.spread_low <= calm.spread <= calm.spread_high and calm.best == "lqr"
    for bad in (0.5, 50.0, 1e6):
        d = FD.discrimination(table({**base, "nnsmc": bad})).iloc[0]
        assert not d.discriminating and d.worst == "nnsmc" and d.spread < FD.DISCRIMINATION_THRESHOLD, bad
    # a badly tuned copy is no default-gain run: left out (judged on the registered names)
    tuned = pd.concat([table(base), table({"proposed-tuned": 1e3})])
    assert FD.discrimination(tuned).iloc[0].controllers == len(base)
    # two controllers far from the best do make it discriminate; fewer than three give no verdict
    assert FD.discrimination(table({**base, "nnsmc": 0.5, "proposed": 0.4})).iloc[0].discriminating
    few = FD.discrimination(table({"pid": 0.0, "lqr": 1.0})).iloc[0]
    assert not few.discriminating and math.isnan(few.spread)


def test_cached_frontier_is_validated_on_read(frontiers, tmp_path, monkeypatch):
    sc, seed, f = frontiers["qp-v1"]
    monkeypatch.setattr(FR, "frontier_folder", lambda: tmp_path)
    FR._write_cached(tmp_path / f"{sc.name}-{seed}-{f.key[:24]}.json", f)
    path = next(tmp_path.glob("*.json"))
    assert FR.hindsight_frontier(sc, seed, grid=FR.FAST_GRID).cached
    body = json.loads(path.read_text())
    p0 = body["points"][0]
    for change in ({"mse": p0["mse"] * 0.5}, {"inputs": [1e4] * sc.n_periods}, {"activity": 1.0},
                   {"inputs": "nope"}, {"extra": 1}):
        bad = {**body, "points": [{**p0, **change}, *body["points"][1:]]}
        path.write_text(json.dumps(bad))
        with pytest.warns(RuntimeWarning, match="ignoring the cached frontier"):
            assert FR._read_cached(path, f.key, sc, seed, None, FR.FAST_GRID) is None
    path.write_text(json.dumps({**body, "key": "0" * 64}))
    with pytest.warns(RuntimeWarning, match="another problem"):
        assert FR._read_cached(path, f.key, sc, seed, None, FR.FAST_GRID) is None


def test_bad_settings_name_the_field(frontiers):
    from ocp_crane.ocp import FrontierOcp, HindsightOcp

    with pytest.raises(ValueError, match="activity_weights"):
        FR.FrontierGrid(activity_weights=(1e-8, 0.0))
    with pytest.raises(ValueError, match="sway_fractions"):
        FR.FrontierGrid(sway_fractions=(1.5,))
    sc, seed, _ = frontiers["qp-v1"]
    plant = plant_for(sc.plant, sc.dt)
    run = HindsightOcp(plant=plant, params=plant.param_vector(sc.plant),
                       forcing=sc.forcing([seed], plant.n_sines)[:, 0, :], reference=sc.reference_array()[:, 0],
                       x0=plant.model.rest_state(0.0))
    for field, value in (("activity_weight", -1.0), ("sway_bound", 0.0), ("sway_start", 1e3)):
        with pytest.raises(ValueError, match=f"FrontierOcp.{field}"):
            FrontierOcp(run=run, **{field: value})
    for field, value in (("lag", 0.0), ("rate_limit", math.inf), ("lag", True)):
        with pytest.raises(ValueError, match=f"HindsightOcp.{field}"):
            HindsightOcp(plant=plant, params=run.params, forcing=run.forcing, reference=run.reference, x0=run.x0,
                         **{field: value})


@pytest.mark.slow  # ~20 s cold: the fixture's drag-free frontier solved again
def test_drag_free_frontier_solved_live_equals_the_fixture(frontiers):
    sc, seed, f = frontiers["qp-v1"]
    live = FR.hindsight_frontier(sc, seed, grid=FR.FAST_GRID, cache=False)
    for a, b in zip(live.points, f.points):
        assert a.mse == pytest.approx(b.mse, rel=1e-6) and a.activity == pytest.approx(b.activity, rel=1e-5)


def test_tables_statistics_figure_and_page_read_the_distances(frontiers, study):
    from studies.analysis import comparison_table, compare_effects
    from studies.report import frontier_figure, frontier_page

    cols = list(comparison_table(study.runs, ["mse", "chattering_energy"]).columns)
    assert cols[2:6] == ["MSE [m²]", "MSE / frontier at equal activity - 1 [-]", "MSE / frontier's bound - 1 [-]",
                         "ε-indicator to the frontier [decades]"]
    # paired effects on the distance: the same rows, paired by scenario and draw
    eff = compare_effects(study.runs, metrics=["frontier_excess_mse"], baseline="pid")
    assert set(eff.metric) == {"frontier_excess_mse"} and len(eff) == (len(FD.SHIPPED_FAST) - 1) * study.runs.scenario.nunique()
    verdicts = FD.discrimination(study.runs)
    fig = frontier_figure(frontiers["qp-v1"][2], study.runs[study.runs.scenario == "qp-v1"], discriminating=True)
    assert len(fig.axes[0].lines) >= 3 + len(FD.SHIPPED_FAST) and "discriminates" in fig.axes[0].get_title()
    causal = {"qp-v1": FD.CausalReference(scenario="qp-v1", value_of_hindsight=0.2, matters=True,
                                          metrics=np.zeros((1, 3)))}
    page = frontier_page(study, {k: v[2] for k, v in frontiers.items()}, verdicts, figures={"qp-v1": "f.png"},
                         causal=causal)
    assert "20.0% above the floor; it matters" in page
    for name in frontiers:  # every stored frontier gets a section
        assert f"## {name}" in page
    assert "![qp-v1: runs against the frontier](f.png)" in page and "discriminat" in page
    # sea-v1 and its faithful twin on their regulation yardstick: the page names the metric, and says
    # their floors are zero (the only stored cases whose floor is)
    assert "its yardstick is `regulation_mse`" in page and page.count("zero to the solver's precision") == 2
    assert "computed in the full (release) profile" not in page
    # the fast profile computes no causal reference: the page says where it is, and no case claims one
    fast = frontier_page(study, {k: v[2] for k, v in frontiers.items()}, verdicts, causal=None)
    assert "computed in the full (release) profile" in fast and "Knowing the disturbance" not in fast


def test_seed_cache_skips_entries_for_another_problem_naming_the_case(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setattr(FR, "frontier_folder", lambda: cache)
    body = json.loads(FIXTURE.read_text())[0]["body"]
    stored = tmp_path / "stored.json"
    stored.write_text(json.dumps([{"case": "none-v1", "body": {**body, "key": "0" * 64}},
                                  {"case": "no-such-case", "body": body}]))
    with pytest.warns(RuntimeWarning) as caught:
        assert FR.seed_cache(stored, FD.frontier_cases()) == []
    text = " ".join(str(w.message) for w in caught)
    assert "'none-v1'" in text and "another problem" in text and "'no-such-case'" in text
    assert not cache.exists() or not any(cache.iterdir())
    stored.write_text(json.dumps({"case": "none-v1"}))
    with pytest.raises(ValueError, match="not a list"):
        FR.seed_cache(stored, FD.frontier_cases())


@pytest.mark.slow  # two drag-free frontiers (~40 s cold)
def test_causal_reference_says_when_knowing_the_disturbance_matters(frontiers):
    from studies.experiment import get_scenario

    sc, seed, _ = frontiers["qp-v1"]
    calm = FD.causal_reference(sc, seed, cache=False)  # no disturbance: the plan is the optimum
    assert calm.value_of_hindsight == pytest.approx(0.0, abs=1e-9) and not calm.matters
    windy = sc.with_(name="qp-windy-v1", disturbance=get_scenario("low-v1").disturbance)
    ref = FD.causal_reference(windy, windy.run_seeds(1)[0], cache=False)
    assert ref.value_of_hindsight > 0 and ref.metrics.shape == (len(FD.CAUSAL_GRID.activity_weights), 3)


#: sea-v1's calm plan (the stored sea-calm-v1 frontier, CAUSAL_GRID) replayed with the waves: (mse, activity,
#: sway) per point, from the run that solved both frontiers (benchmarks/bench_frontier.py --causal sea-v1).
SEA_CAUSAL = [[0.002448144151465127, 143178.46834443166, 0.007086301491878084],
              [0.0027245416952330513, 5392.271715780242, 0.006813639691725847],
              [0.002090228138746876, 1404.1385050070396, 0.006602849345305041]]


def test_sea_v1_causal_reference_is_the_stored_calm_plan_replayed_without_a_solve(frontiers, monkeypatch):
    def no_solve(*args, **kwargs):
        raise AssertionError("solved: the calm plan should be read from the stored frontiers")

    monkeypatch.setattr(FR, "_solve", no_solve)
    sc, seed, f = frontiers["sea-v1"]
    ref = FD.causal_reference(sc, seed, hindsight=f)  # may solve, but must not need to
    assert ref.metrics == pytest.approx(np.array(SEA_CAUSAL), rel=1e-9, abs=0)
    assert ref.value_of_hindsight == pytest.approx(SEA_CAUSAL[0][0] / f.floor - 1, rel=1e-9) and ref.matters
    # its curve: the lower envelope of the three points is the lambda = 1e-6 plan alone (least activity
    # and least MSE), so the reference is that MSE from its activity on, and not covered below it
    act = [SEA_CAUSAL[2][1] / 2, SEA_CAUSAL[2][1], 1e5, 1e9]
    assert np.isnan(ref.mse_at(act)[0]) and np.all(ref.mse_at(act)[1:] == SEA_CAUSAL[2][0])
    # without the disturbance's frontier it is read from the cache too, the same numbers
    assert FD.causal_reference(sc, seed, solve=False) is None  # the plan's grid: no sea-v1 frontier stored on it
    assert FD.causal_reference(sc, seed, hindsight=f, solve=False).metrics.tolist() == ref.metrics.tolist()


def test_distances_are_against_the_causal_reference_where_it_matters(frontiers, study):
    runs = study.runs
    sea = runs[runs.scenario == "sea-v1"]
    assert len(sea) == len(FD.SHIPPED_FAST) and set(sea.reference) == {"causal"}
    sc, seed, f = frontiers["sea-v1"]
    ref, f_sea = FD.causal_reference(sc, seed, hindsight=f, solve=False), f
    assert np.allclose(sea.frontier_mse, ref.mse_at(sea.chattering_energy.to_numpy()), rtol=1e-12, atol=0)
    assert np.allclose(sea.frontier_excess_mse, sea.regulation_mse / SEA_CAUSAL[2][0] - 1, rtol=1e-9, atol=0)
    assert np.allclose(sea.frontier_epsilon, [ref.epsilon(*r) for r in sea[["regulation_mse", "chattering_energy",
                                                                             "sway_after_move"]].to_numpy()])
    # the bound stays the hindsight frontier's (the test that no run lies below the frontier)
    assert np.allclose(sea.frontier_excess_mse_max, sea.regulation_mse / f.lower_bound(sea.chattering_energy) - 1)
    assert (sea.frontier_excess_mse_max > 1e6).all()  # the hindsight floor is zero: no scale
    # the others keep the hindsight reference; sea-stand-in-v1's calm plan is stored and knowing its
    # disturbance is worth less than HINDSIGHT_MATTERS
    assert set(runs[runs.scenario != "sea-v1"].reference) == {"hindsight"}
    sc, seed, f = frontiers["sea-stand-in-v1"]
    standin = FD.causal_reference(sc, seed, hindsight=f, solve=False)
    assert standin is not None and not standin.matters and standin.value_of_hindsight <= FD.HINDSIGHT_MATTERS
    assert standin.value_of_hindsight == pytest.approx(0.01972, rel=1e-3)  # bench_frontier.py --causal sea-stand-in-v1
    # the table says which reference its distances use
    from studies.analysis import comparison_table

    tab = comparison_table(runs, ["mse", "chattering_energy"])
    assert tab.columns[-1] == "reference"
    assert dict(zip(tab.scenario, tab.reference)) == {n: "causal" if n == "sea-v1" else "hindsight" for n in tab.scenario}
    # and so does the page (the docs' fast profile gives the stored plans' causal references)
    from studies.report import frontier_page

    page = frontier_page(study, {"sea-v1": f_sea}, FD.discrimination(runs), causal={"sea-v1": ref})
    assert "it matters (above 5 %)" in page and "the tables below use it" in page
    cells = {c.strip() for line in page.splitlines() if line.startswith("|") for c in line.split("|")}
    assert "causal" in cells and "hindsight" not in cells  # only sea-v1's section
    # the verdict is on the causal distances: sea-v1's spread from them
    v = FD.discrimination(runs).set_index("scenario").loc["sea-v1"]
    med = sea.groupby("controller").frontier_excess_mse.median().sort_values()
    assert v.spread == pytest.approx(med.iloc[-2] - med.iloc[0], rel=1e-12)


def test_delayed_optimum_is_the_qp_over_the_received_inputs_and_replays_through_the_delayed_loop(frontiers):
    # one sample of delay: the plant receives 0 N over the first period and any sequence after it;
    # the drag-free problem over the received inputs is the QP without the first input's column,
    # and the received optimum replays bit for bit as the shifted command through InputDelay
    from scipy.optimize import lsq_linear

    from controllers.realtime import InputDelay
    from ocp_crane.ocp import FrontierOcp, HindsightOcp, transcribe_frontier
    from studies.experiment.realism import SAMPLED_DATA

    sc, seed, _ = frontiers["qp-v1"]
    sc = sc.with_(name="qp-short-v1", duration=3.0)  # 30 periods: a few seconds of CPU
    delayed = sc.with_(name="qp-delayed-v1", actuation=SAMPLED_DATA)
    assert FR.input_delay(delayed) == 1
    assert FR.frontier_key(delayed, seed, None, FR.FAST_GRID) != FR.frontier_key(sc, seed, None, FR.FAST_GRID)
    K, dt, lam = sc.n_periods, sc.dt, 1e-8
    plant = plant_for(sc.plant, dt)
    run = HindsightOcp(plant=plant, params=plant.param_vector(sc.plant),
                       forcing=sc.forcing([seed], plant.n_sines)[:, 0, :], reference=sc.reference_array()[:, 0],
                       x0=plant.model.rest_state(sc.x0), input_delay=1)
    sol = transcribe_frontier(FrontierOcp(run=run, activity_weight=lam), u_start=np.full(K, 50.0))
    assert sol.inputs[0] == 0.0
    p_free, G = _linear_responses(sc, seed)
    b0 = sc.reference_array()[:, 0] - p_free
    D = np.diff(np.eye(K), axis=0)[:, 1:]            # the activity of (0, v_1, ..., v_{K-1})
    A = np.vstack([G[:, 1:] / math.sqrt(K + 1), math.sqrt(lam / dt) * D])
    qp = lsq_linear(A, np.r_[b0 / math.sqrt(K + 1), np.zeros(K - 1)], bounds=(sc.u_min, sc.u_max),
                    method="bvls", tol=1e-14)
    assert np.max(np.abs(sol.inputs[1:] - qp.x)) < 1e-3 * sc.u_max
    assert sol.objective == pytest.approx(np.sum((A @ qp.x - np.r_[b0 / math.sqrt(K + 1),
                                                                          np.zeros(K - 1)]) ** 2), rel=1e-6)
    replay = FR.replay_metrics(delayed, seed, sol.inputs)[0]
    command = np.r_[sol.inputs[1:], 0.0]              # what a controller computes one sample earlier
    r = closed_loop(plant, InputDelay(Replay(command, dt=dt, u_min=sc.u_min, u_max=sc.u_max), samples=1),
                    reference=sc.reference_array(), forcing=sc.forcing([seed], plant.n_sines),
                    x0=plant.model.rest_state(sc.x0), seeds=[seed], params=[sc.plant],
                    move=sc.reference.last_move)[0]
    np.testing.assert_array_equal(replay, [M.mse(r), M.chattering_energy(r), M.sway_after_move(r)])
    with pytest.raises(ValueError, match="HindsightOcp.input_delay"):
        HindsightOcp(plant=plant, params=run.params, forcing=run.forcing, reference=run.reference, x0=run.x0,
                     input_delay=K)


def test_the_key_names_the_actuator_only_when_it_has_a_lag_or_a_rate_limit():
    from studies.experiment import Actuation, get_scenario

    sc = get_scenario("actuator-v1")
    seed = sc.run_seeds(1)[0]
    keys = {FR.frontier_key(sc.with_(actuation=Actuation(input_delay=1, **kw)), seed, None, FR.FAST_GRID)
            for kw in ({}, {"lag": 0.2}, {"rate_limit": 1000.0}, {"lag": 0.2, "rate_limit": 1000.0},
                       {"lag": 0.3, "rate_limit": 1000.0})}
    assert len(keys) == 5
    # the quantizer acts on measurements only: the key of sensor-v1 is that of the delayed move
    assert FR.frontier_key(get_scenario("sensor-v1"), seed, None, FR.FAST_GRID) == \
        FR.frontier_key(get_scenario("move-1.2-v1"), seed, None, FR.FAST_GRID)
    assert get_scenario("sensor-v1").run_seeds(1) == get_scenario("move-1.2-v1").run_seeds(1)


def _regulation_qp_case():
    """Drag-free, one mode, 12 s, the sea state's waves on the load: a regulation scenario whose problem is a QP."""
    from ocp_crane import CraneParams
    from studies.experiment import get_scenario

    sea = get_scenario("sea-v1")
    assert sea.yardstick == "regulation_mse"
    return sea.with_(name="qp-regulation-v1", duration=12.0, plant=CraneParams(n_modes=1, C_d=0.0),
                     actuation=None, description="drag-free, one mode, 12 s, waves: regulation from 10 s on")


def test_windowed_frontier_replays_and_equals_the_qp_with_no_weight_before_the_window(tmp_path, monkeypatch):
    # the regulation yardstick: the problem minimises the MSE over t >= t_m + 10 s (regulation_mse's
    # window), its points replay to that metric, and on the drag-free plant each point is the QP
    # with zero weight on the errors before the window
    from scipy.optimize import lsq_linear

    monkeypatch.setattr(FR, "frontier_folder", lambda: tmp_path)
    sc = _regulation_qp_case()
    seed = sc.run_seeds(1)[0]
    assert FR.tracking_start(sc) == 10.0 and FR.yardstick_metric(sc) is M.regulation_mse
    whole = sc.with_(yardstick="mse")
    assert FR.frontier_key(sc, seed, None, FR.FAST_GRID) != FR.frontier_key(whole, seed, None, FR.FAST_GRID)
    assert sc.to_dict() == whole.to_dict()  # an analysis choice: not the run's (nor a campaign's hash)
    grid = FR.FrontierGrid(activity_weights=(1e-8,), sway_fractions=(0.5,), starts=1)
    f = FR.hindsight_frontier(sc, seed, grid=grid)
    assert FR.hindsight_frontier(sc, seed, grid=grid).cached  # its own file, validated by the windowed replay
    plant = plant_for(sc.plant, sc.dt)
    K, dt = sc.n_periods, sc.dt
    p_free, G = _linear_responses(sc, seed)
    b0 = sc.reference_array()[:, 0] - p_free
    W = sc.time >= 10.0 - 1e-9                        # the window; zero weight before it
    D = np.diff(np.eye(K), axis=0)
    for p in f.points:
        r = closed_loop(plant, Replay(p.inputs, dt=dt, u_min=sc.u_min, u_max=sc.u_max),
                        reference=sc.reference_array(), forcing=sc.forcing([seed], plant.n_sines),
                        x0=plant.model.rest_state(sc.x0), seeds=[seed], params=[sc.plant],
                        move=sc.reference.last_move)[0]
        assert M.regulation_mse(r) == pytest.approx(p.mse, rel=1e-9, abs=0)
        assert M.chattering_energy(r) == pytest.approx(p.activity, rel=1e-9, abs=0)
        assert M.sway_after_move(r) == pytest.approx(p.sway, rel=1e-9, abs=0)
        assert p.objective == pytest.approx(p.mse + p.activity_weight * p.activity, rel=1e-6)
        if p.sway_bound is not None:
            assert p.sway <= p.sway_bound * (1 + 1e-6)
            continue
        A = np.vstack([G[W] / math.sqrt(W.sum()), math.sqrt(p.activity_weight / dt) * D])
        b = np.r_[b0[W] / math.sqrt(W.sum()), np.zeros(K - 1)]
        qp = lsq_linear(A, b, bounds=(sc.u_min, sc.u_max), method="bvls", tol=1e-14)
        mse = float(np.mean((p_free + G @ qp.x - sc.reference_array()[:, 0])[W] ** 2))
        act = float(np.sum(np.diff(qp.x) ** 2) / dt)
        # lambda > 0: strictly convex, the same minimiser
        assert p.mse + p.activity_weight * p.activity == pytest.approx(mse + p.activity_weight * act, rel=1e-6)
        assert p.mse == pytest.approx(mse, rel=1e-6) and p.activity == pytest.approx(act, rel=1e-6)
        assert np.max(np.abs(p.inputs - qp.x)) < 1e-3 * sc.u_max
        # the window matters: the whole-run QP's input regulates worse after the move
        Aw = np.vstack([G / math.sqrt(K + 1), math.sqrt(p.activity_weight / dt) * D])
        qw = lsq_linear(Aw, np.r_[b0 / math.sqrt(K + 1), np.zeros(K - 1)], bounds=(sc.u_min, sc.u_max),
                        method="bvls", tol=1e-14)
        ratio = np.mean((p_free + G @ qw.x - sc.reference_array()[:, 0])[W] ** 2) / p.mse
        assert ratio > 1.5, ratio
    with pytest.raises(ValueError, match="Scenario.yardstick"):
        sc.with_(yardstick="iae")
    with pytest.raises(ValueError, match="HindsightOcp.tracking_start"):
        from ocp_crane.ocp import HindsightOcp
        HindsightOcp(plant=plant, params=plant.param_vector(sc.plant), forcing=sc.forcing([seed], plant.n_sines)[:, 0],
                     reference=sc.reference_array()[:, 0], x0=plant.model.rest_state(0.0), tracking_start=-1.0)

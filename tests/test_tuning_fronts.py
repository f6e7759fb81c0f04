"""Held-out fronts judged against a yardstick: hypervolume fractions of the hindsight frontier's
(closed forms), the held-out frontier as the mean of per-run frontier points."""

from types import SimpleNamespace

import numpy as np
import pytest

from studies.experiment import ParameterRange
from studies.tuning import DrawSpec, Objective, Tuning
from studies.tuning.results import heldout_frontier, hypervolume_fractions

PARAMS = (ParameterRange(name="C_d", low=0.6, high=1.0),)
FRONTIER = [(1.0, 4.0), (2.0, 2.0), (4.0, 1.0)]  # staircase area at (5, 5): 1 + 6 + 4 = 11
REF = (5.0, 5.0)


def test_fractions_of_a_known_frontier_are_closed_forms():
    fronts = {("a", 0): np.array([(2.0, 4.0), (4.0, 2.0)]),  # area 2 + 3 = 5
              ("b", 0): np.array([(3.0, 3.0)])}               # area 2 x 2 = 4
    hv = hypervolume_fractions(fronts, REF, yardstick=FRONTIER, yardstick_name="frontier X").set_index("controller")
    assert hv.loc["a", "hypervolume"] == pytest.approx(5.0)
    assert hv.loc["a", "yardstick_hypervolume"] == pytest.approx(11.0)
    assert hv.loc["a", "hypervolume_fraction"] == pytest.approx(5 / 11)
    assert hv.loc["b", "hypervolume_fraction"] == pytest.approx(4 / 11)
    assert set(hv["yardstick"]) == {"frontier X"} and set(hv["beyond_yardstick"]) == {0}
    # without a frontier: the best front found, {(2, 4), (3, 3), (4, 2)}, area 1 + 2 + 3 = 6
    best = hypervolume_fractions(fronts, REF).set_index("controller")
    assert best.loc["a", "hypervolume_fraction"] == pytest.approx(5 / 6)
    assert best.loc["b", "hypervolume_fraction"] == pytest.approx(4 / 6)
    assert set(best["yardstick"]) == {"best front found"}


def test_a_front_passing_between_the_frontiers_points_is_counted_and_stays_below_one():
    # (1.5, 3) is dominated by no frontier point: the denominator is the union's area, 11 + 0.5
    hv = hypervolume_fractions({("c", 0): np.array([(1.5, 3.0)])}, REF, yardstick=FRONTIER)
    row = hv.iloc[0]
    assert row["beyond_yardstick"] == 1
    assert row["yardstick_hypervolume"] == pytest.approx(11.5)
    assert row["hypervolume_fraction"] == pytest.approx(3.5 * 2.0 / 11.5)


def _campaign():
    tuning = Tuning(name="t", controllers=("pid",),
                    training=DrawSpec(scenarios=("none",), draws=2, seed=1, parameters=PARAMS, duration=2.0),
                    heldout=DrawSpec(scenarios=("none", "random"), draws=3, seed=2, parameters=PARAMS, duration=2.0),
                    objective=Objective(terms={"mse": 1.0}), trials=1)
    return tuning.heldout_campaign({})


def _fake_lookup(index, grids=("fast",), missing=()):
    """Run ``i``'s frontier: at the j-th lambda (MSE, activity) = (1 / (j + 1) + i, j + 2 i), and a
    sway-bounded point at (0, 0) that must not enter (it would dominate everything)."""
    def lookup(sc, seed, prm, grid):
        i = index[(sc.name, seed)]
        name = "fast" if grid.activity_weights == (0.0, 1e-8, 1e-6) else "full"
        if name not in grids or i in missing:
            return None
        pts = [SimpleNamespace(activity_weight=lam, sway_bound=None, mse=1 / (j + 1) + i, activity=j + 2.0 * i)
               for j, lam in enumerate((0.0, 1e-8, 1e-6))]
        pts.append(SimpleNamespace(activity_weight=0.0, sway_bound=0.1, mse=0.0, activity=0.0))
        return SimpleNamespace(points=pts[::-1])  # in any order: sorted by lambda
    return lookup


def test_the_heldout_frontier_is_the_mean_of_every_runs_point_per_lambda():
    camp = _campaign()
    runs = [(ch.scenario.name, s) for ch in camp.chunks() for s in ch.seeds]
    index = {r: i for i, r in enumerate(runs)}
    n = len(runs)
    assert n == 6
    pts, name = heldout_frontier([camp], ("mse", "chattering_energy"), lookup=_fake_lookup(index))
    expected = np.array([(1 / (j + 1) + (n - 1) / 2, j + (n - 1.0)) for j in range(3)])
    assert np.allclose(np.sort(pts, axis=0), np.sort(expected, axis=0))
    assert name.startswith("hindsight frontier (fast grid") and f"{n} held-out runs" in name
    # the full grid first when it is cached for every run
    _, name = heldout_frontier([camp], ("mse", "chattering_energy"), lookup=_fake_lookup(index, ("full", "fast")))
    assert "full grid" in name
    # one run without a cached frontier: no yardstick, the table says why
    pts, name = heldout_frontier([camp], ("mse", "chattering_energy"), lookup=_fake_lookup(index, missing={4}))
    assert pts is None and name.startswith("best front found") and "6 held-out runs" in name
    # fronts in other metrics than the frontier's
    pts, name = heldout_frontier([camp], ("mse", "tip_peak"), lookup=_fake_lookup(index))
    assert pts is None and "tip_peak" in name
    # a regulation scenario's frontier is in regulation_mse (Scenario.yardstick): not the fronts' mse
    sea = Tuning(name="t", controllers=("pid",), training=_draws("none", 1), heldout=_draws("sea", 2),
                 objective=Objective(terms={"mse": 1.0}), trials=1).heldout_campaign({})
    pts, name = heldout_frontier([sea], ("mse", "chattering_energy"), lookup=_fake_lookup({}))
    assert pts is None and "sea-v1 is in another metric" in name


def _draws(scenario, seed):
    return DrawSpec(scenarios=(scenario,), draws=1, seed=seed, parameters=PARAMS, duration=2.0)


def test_cache_only_lookup_finds_no_frontier_for_drawn_plants():
    pts, name = heldout_frontier([_campaign()], ("mse", "chattering_energy"))
    assert pts is None and name.startswith("best front found")


# -- attainment curves across seeds -----------------------------------------------------------
SEED_FRONTS = [np.array([(1.0, 3.0), (3.0, 1.0)]), np.array([(2.0, 2.0)]), np.array([(0.5, 5.0), (4.0, 0.5)])]


def test_attainment_curves_of_three_synthetic_fronts_are_the_known_staircases():
    from studies.tuning.attainment import attainment_curve

    # worked by hand from the step functions f_i(x) at x = 0.5, 1, 2, 3, 4
    best = [(0.5, 5), (1, 3), (2, 2), (3, 1), (4, 0.5)]  # the union's non-dominated points
    median = [(1, 5), (2, 3), (3, 2), (4, 1)]             # corners mixing seeds: (1, 5) is no front's point
    worst = [(2, 5), (4, 2)]                              # attained by every seed
    for k, expected in ((1, best), (2, median), (3, worst)):
        assert np.array_equal(attainment_curve(SEED_FRONTS, k), np.array(expected, dtype=float)), k
    with pytest.raises(ValueError, match="k = 4"):
        attainment_curve(SEED_FRONTS, 4)


def test_a_curve_bounds_exactly_the_points_attained_by_k_seeds():
    """Against counting: on random fronts, z is attained by >= k seeds iff a k-curve corner weakly dominates it."""
    from studies.tuning.attainment import attainment_curve

    rng = np.random.default_rng(3)
    fronts = [rng.uniform(0, 1, (rng.integers(1, 6), 2)) for _ in range(5)]
    Z = rng.uniform(0, 1.2, (400, 2))
    count = np.array([sum(np.any(np.all(f <= z, axis=1)) for f in fronts) for z in Z])
    for k in range(1, 6):
        corners = attainment_curve(fronts, k)
        covered = np.array([np.any(np.all(corners <= z, axis=1)) for z in Z])
        assert np.array_equal(covered, count >= k), k
        assert np.all(np.diff(corners[:, 0]) > 0) and np.all(np.diff(corners[:, 1]) < 0)


def test_the_attainment_table_and_figure_give_best_median_and_worst_per_controller():
    import matplotlib.pyplot as plt

    from studies.tuning.attainment import attainment_table, plot_attainment

    fronts = {("pid", s): f for s, f in enumerate(SEED_FRONTS)}
    fronts[("lqr", 0)] = np.array([(1.0, 1.0)])
    t = attainment_table(fronts, ("mse_penalised", "chattering_energy_objective"))
    pid = t[t["controller"] == "pid"]
    assert dict(zip(pid["level"], pid["k"])) == {"best": 1, "50%": 2, "worst": 3}
    med = pid[pid["level"] == "50%"].sort_values("corner")
    assert np.array_equal(med[["mse_penalised", "chattering_energy_objective"]].to_numpy(),
                          [(1, 5), (2, 3), (3, 2), (4, 1)])
    lqr = t[t["controller"] == "lqr"]  # one seed: the three curves are its front
    assert len(lqr) == 3 and set(lqr["k"]) == {1}
    fig = plot_attainment(t, ("mse_penalised", "chattering_energy_objective"))
    gids = {ln.get_gid() for ln in fig.axes[0].get_lines()}
    assert {"attainment:pid:50%", "attainment:pid:best", "attainment:pid:worst"} <= gids
    line = next(ln for ln in fig.axes[0].get_lines() if ln.get_gid() == "attainment:pid:worst")
    assert np.array_equal(line.get_xydata(), [(2, 5), (4, 2)])
    plt.close(fig)


# -- held-out ranks over budgets --------------------------------------------------------------
def _trials(tuning, values, controller="pid", seed=0):
    """A trials table of one single-objective study: trial n has value values[n] and omega = n + 1."""
    import pandas as pd

    point = tuning.space(controller).default_point()
    rows = []
    for n, v in enumerate(values):
        p = {**point, "omega": float(n + 1)} if controller == "pid" else point
        rows.append({"mode": "single", "state": "COMPLETE", "controller": controller, "seed": seed, "slot": n,
                     "number": n, "value": v, "default": n == 0, **{f"param_{k}": x for k, x in p.items()}})
    return pd.DataFrame(rows)


def test_the_gains_at_each_budget_are_the_best_trial_among_its_first_trials():
    from studies.tuning.results import BUDGETS, budget_trials

    tuning = Tuning(name="t", controllers=("pid",),
                    training=DrawSpec(scenarios=("none",), draws=2, seed=1, parameters=PARAMS, duration=2.0),
                    heldout=DrawSpec(scenarios=("none", "random"), draws=3, seed=2, parameters=PARAMS, duration=2.0),
                    objective=Objective(terms={"mse": 1.0}), trials=8)
    at = budget_trials(tuning, _trials(tuning, [5, 3, 4, 1, 2, 0.5, 6, 0.5]))
    # first 2 trials -> trial 1; first 4 -> trial 3; all 8 -> trial 5 (tied with 7: the earliest)
    assert [int(at[("pid", 0, f)][2]["number"]) for f in BUDGETS] == [1, 3, 5]
    assert [at[("pid", 0, f)][0]["omega"] for f in BUDGETS] == [2.0, 4.0, 6.0]


def test_heldout_ranks_over_budgets_show_the_flips():
    import pandas as pd

    from studies.tuning.results import heldout_budget_ranks

    # held-out MSE per label: a is better than b at the quarter budget, worse after; c always last
    mse = {"a-q": 0.1, "b-q": 0.2, "a-h": 0.3, "b-h": 0.15, "a": 0.3, "b": 0.15, "c": 0.9}
    runs = pd.DataFrame([{"controller": lab, "outcome": "ok", "mse": m + d, "chattering_energy": 0.0,
                          "saturation_fraction": 0.0, "tip_peak": 0.0}
                         for lab, m in mse.items() for d in (-0.01, 0.01)])
    labels = {("a", 0, 0.25): ("a-q", 3), ("a", 0, 0.5): ("a-h", 9), ("a", 0, 1.0): ("a", 9),
              ("b", 0, 0.25): ("b-q", 1), ("b", 0, 0.5): ("b-h", 6), ("b", 0, 1.0): ("b", 6),
              ("c", 0, 0.25): ("c", 0), ("c", 0, 0.5): ("c", 0), ("c", 0, 1.0): ("c", 0)}
    tuning = SimpleNamespace(seeds=(0,), controllers=("a", "b", "c"), objective=Objective(terms={"mse": 1.0}))
    t = heldout_budget_ranks(tuning, runs, labels)
    rank = {(r.controller, r.budget): r.rank for r in t.itertuples()}
    assert [rank[("a", f)] for f in (0.25, 0.5, 1.0)] == [1, 2, 2]
    assert [rank[("b", f)] for f in (0.25, 0.5, 1.0)] == [2, 1, 1]
    assert set(t[t["controller"] == "c"]["rank"]) == {3}
    flips = t.groupby("controller")["flips"].first()
    assert flips["a"] and flips["b"] and not flips["c"]
    assert t[(t["controller"] == "a") & (t["budget"] == 0.25)]["heldout_objective"].iloc[0] == pytest.approx(0.1)

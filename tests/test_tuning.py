"""The tuning protocol: known optima, resume after SIGKILL, equal budgets, held-out disjointness, fronts."""

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import optuna
import pytest

from controllers.lqr import LqrWeights
from studies.tuning import DrawSpec, Objective, Tuning, hypervolume_2d, pareto_front, run_trials, trials_table
from studies.tuning.spec import check_disjoint
from studies.tuning.trials import front_dominance, kendall_tau, study_name
from studies.tuning.results import run_tuning, storage_urls
from studies.experiment import ParameterRange
from studies.tuning.report import plot_fronts

PARAMS = (ParameterRange(name="C_d", low=0.6, high=1.0), ParameterRange(name="m_r", low=40.0, high=60.0))
ROOT = Path(__file__).resolve().parents[1]


def small_tuning(**kw):
    """Two 2-s draws of the step for training; the random step held out."""
    base = dict(name="t", controllers=("pid", "hsmc"),
                training=DrawSpec(scenarios=("none",), draws=2, seed=1, parameters=PARAMS, duration=2.0),
                heldout=DrawSpec(scenarios=("none", "random"), draws=3, seed=2, parameters=PARAMS, duration=2.0),
                objective=Objective(terms={"mse": 1.0}), trials=6)
    base.update(kw)
    return Tuning(**base)


def summary(mse, chattering=0.0):
    return {"mse": mse, "chattering_energy": chattering, "saturation_fraction": 0.0, "tip_peak": 0.0,
            "tip_peak_max": 0.0, "failed": 0, "evaluations": 2}


# -- known optima -----------------------------------------------------------------------
def test_tpe_finds_the_known_optimum_of_a_quadratic_in_the_pid_gains():
    """Objective (Kp/1000 - 1.3)^2: best Kp = 1300 N/m, i.e. omega* = sqrt(1300/450) rad/s on the
    bandwidth rule Kp = 3 M omega^2. Tolerance: 3 % on omega after 40 TPE trials."""
    tuning = small_tuning(trials=40)
    study = run_trials(tuning, "pid", 0, "single", optuna.storages.InMemoryStorage(),
                       evaluate=lambda c, g: summary((g.get("Kp", 450.0) / 1000 - 1.3) ** 2 + 0.05))
    omega = study.best_params["omega"]
    assert abs(omega / math.sqrt(1300 / 450) - 1) < 0.03
    assert 0.05 <= study.best_value < 0.05 + 0.01  # consistent with the 3 % on omega (6 % on Kp)


@pytest.mark.parametrize("sampler, trials, tol", [("cmaes", 150, 0.03), ("tpe", 80, 0.1)])
def test_samplers_find_the_known_optimum_of_a_quadratic_in_the_lqr_log_weights(sampler, trials, tol):
    """Objective sum_i log(w_i / w_i*)^2 over the four LQR excursions (minimum 0 at w*, inside the
    space). Tolerance on the objective: CMA-ES 0.03, TPE 0.1 (a 4-D TPE converges slower)."""
    star = {"position": 0.2, "velocity": 3.0, "modal": 1.5, "modal_rate": 0.3}
    default = LqrWeights()

    def evaluate(c, g):
        w = {**{k: getattr(default, k) for k in star}, **g}
        return summary(sum(math.log(w[k] / star[k]) ** 2 for k in star))

    tuning = small_tuning(controllers=("lqr",), sampler=sampler, trials=trials)
    study = run_trials(tuning, "lqr", 0, "single", optuna.storages.InMemoryStorage(), evaluate=evaluate)
    assert study.best_value < tol
    assert len(study.trials) == trials


# -- resume -------------------------------------------------------------------------------
_KILLED = textwrap.dedent("""
    import os, sys, time
    sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
    from test_tuning import small_tuning
    from studies.tuning import evaluate_gains, run_trials
    tuning = small_tuning()
    calls = []
    def evaluate(c, g):
        calls.append(1)
        if len(calls) == 4:  # the 4th trial: its parameters are stored, then the worker dies mid-run
            open({marker!r}, "w").close()
            time.sleep(120)
        return tuning.objective.summarize(evaluate_gains(tuning, c, g).runs)
    run_trials(tuning, "pid", 3, "single", {url!r}, evaluate=evaluate)
""")


def test_sigkill_and_restart_gives_the_planned_trials_and_the_same_trials_as_uninterrupted(tmp_path):
    tuning = small_tuning()
    url = f"sqlite:///{tmp_path / 'killed.db'}"
    marker = tmp_path / "marker"
    script = _KILLED.format(root=str(ROOT), tests=str(ROOT / "tests"), marker=str(marker), url=url)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env)
    try:
        deadline = time.time() + 120
        while not marker.exists():
            assert proc.poll() is None, "the tuning process ended before it was killed"
            assert time.time() < deadline
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    name = study_name(tuning, "pid", 3, "single")
    before = optuna.load_study(study_name=name, storage=url).trials
    assert [t.state.name for t in before] == ["COMPLETE"] * 3 + ["RUNNING"]
    run_trials(tuning, "pid", 3, "single", url)  # restart
    after = optuna.load_study(study_name=name, storage=url).trials
    assert [t.state.name for t in after] == ["COMPLETE"] * tuning.trials
    assert sorted(t.user_attrs["slot"] for t in after) == list(range(tuning.trials))
    # an uninterrupted run with the same seed, one worker: the same trials
    ref = run_trials(tuning, "pid", 3, "single", f"sqlite:///{tmp_path / 'whole.db'}").trials
    assert [t.params for t in after] == [t.params for t in ref]
    assert [t.values for t in after] == [t.values for t in ref]
    assert after[3].params == before[3].params  # the killed trial was re-run, not re-drawn


# -- equal budgets, logged metrics, fronts --------------------------------------------------------
@pytest.fixture(scope="module")
def mo_tuning(tmp_path_factory):
    """PID and HSMC, single- and multi-objective, 6 trials each, stored in a SQLite file."""
    folder = tmp_path_factory.mktemp("mo")
    return folder, run_tuning(small_tuning(trials=6, multi_objective=True, population=3), folder, heldout=False)


def test_every_controller_gets_the_same_closed_loop_evaluations_single_and_multi_objective(mo_tuning):
    tmp_path, result = mo_tuning
    tuning = result.tuning
    table = result.trials
    assert table.equals(trials_table(tuning, storage_urls(tuning, tmp_path)))
    assert set(table["state"]) == {"COMPLETE"}
    evals = table.groupby(["mode", "controller"])["evaluations"].sum()
    assert set(evals) == {tuning.trials * tuning.training.n_runs}
    assert len(evals) == 4
    for m in tuning.objective.metrics:  # every metric logged per trial, not only the objective
        assert table[m].notna().all()
    single = table[table["mode"] == "single"]
    # the objective is the declared weighted sum plus the saturation penalty (a 2-s step saturates)
    penalty = np.maximum(0.0, single["saturation_fraction"] - 0.1)
    assert np.allclose(single["value"], single["mse"] + penalty) and (penalty > 0).any()


def test_a_failed_run_gives_the_worst_value():
    obj = Objective(terms={"mse": 1.0}, worst=500.0)
    assert obj.value({**summary(0.1), "failed": 1}) == 500.0
    assert obj.values({**summary(0.1), "failed": 2}) == (500.0, 500.0)
    pen = Objective(terms={"mse": 1.0}, saturation_limit=0.1, saturation_penalty=2.0, tip_bound=0.5, tip_penalty=3.0)
    s = {**summary(0.1), "saturation_fraction": 0.3, "tip_peak_max": 0.7}
    assert pen.value(s) == pytest.approx(0.1 + 2.0 * 0.2 + 3.0 * 0.2)


def test_pareto_front_points_are_non_dominated_and_the_rest_dominated():
    rng = np.random.default_rng(0)
    P = rng.random((200, 2))
    front = set(pareto_front(P).tolist())
    for i, p in enumerate(P):
        dominated = np.any(np.all(P <= p, axis=1) & np.any(P < p, axis=1))
        assert dominated == (i not in front)


def test_hypervolume_closed_forms():
    assert hypervolume_2d([[1.0, 1.0]], [3.0, 2.0]) == pytest.approx(2.0)
    # a staircase: (0, 2), (1, 1), (2, 0) against (3, 3): 3*1 + 2*1 + 1*1 ... = 1*1 + 1*2 + 1*3
    assert hypervolume_2d([[0, 2], [1, 1], [2, 0], [2.5, 2.5]], [3, 3]) == pytest.approx(6.0)
    assert hypervolume_2d([[4, 0]], [3, 3]) == 0.0
    dom = front_dominance({"a": np.array([[0.0, 0.0]]), "b": np.array([[1.0, 1.0], [-1.0, 2.0]])})
    assert dom[("a", "b")] == 0.5 and dom[("b", "a")] == 0.0


def test_kendall_tau_of_identical_and_reversed_rankings():
    tau = kendall_tau({0: {"a": 1, "b": 2, "c": 3}, 1: {"a": 1, "b": 2, "c": 3}, 2: {"a": 3, "b": 2, "c": 1}})
    assert tau[(0, 1)] == pytest.approx(1.0) and tau[(0, 2)] == pytest.approx(-1.0)


# -- held-out draws --------------------------------------------------------------------------
def test_heldout_draws_share_no_seed_and_no_parameter_draw_with_training():
    tuning = small_tuning()
    train, held = tuning.training_campaign(), tuning.heldout_campaign({})
    train_seeds = {s for sc in train.scenario_names for s in train.run_seeds(sc)}
    held_seeds = {s for sc in held.scenario_names for s in held.run_seeds(sc)}
    assert not train_seeds & held_seeds
    rows = {tuple(r) for r in train.parameter_table()}
    assert not any(tuple(r) in rows for r in held.parameter_table())
    assert set(held.scenario_names) - set(train.scenario_names)
    # the check can fail: the same seed, or no scenario left out
    with pytest.raises(ValueError, match="share 2 run seed"):
        small_tuning(heldout=DrawSpec(scenarios=("none", "random"), draws=3, seed=1, parameters=PARAMS))
    with pytest.raises(ValueError, match="hold at least one scenario type out"):
        small_tuning(heldout=DrawSpec(scenarios=("none",), draws=3, seed=2, parameters=PARAMS))
    with pytest.raises(ValueError, match="share 2 parameter draw"):
        check_disjoint(train, train.__class__(**{**vars(train), "scenario_seeds": True,
                                                 "scenarios": ("none", "low")}))


def test_every_point_drawn_on_a_front_is_non_dominated_within_its_controllers_trials(mo_tuning):
    import matplotlib.pyplot as plt

    result = mo_tuning[1]
    fig = plot_fronts(result)
    t = result.trials
    drawn = [ln for ln in fig.axes[0].get_lines() if str(ln.get_gid()).startswith("front:")]
    assert len(drawn) == 2  # two controllers, one seed
    for line in drawn:
        _, c, s = line.get_gid().split(":")
        mine = t[(t["controller"] == c) & (t["seed"] == int(s[1:])) & (t["mode"] == "pareto")
                 & (t["state"] == "COMPLETE") & (t["failed"] == 0)]
        P = mine[["value", "value2"]].to_numpy()
        pts = line.get_xydata()
        assert len(pts) >= 1
        for p in pts:
            assert any(np.allclose(p, q) for q in P)  # a trial of this controller and seed
            assert not np.any(np.all(P <= p, axis=1) & np.any(P < p, axis=1))  # dominated by none
        # and every non-dominated trial is drawn
        nd = [q for q in P if not np.any(np.all(P <= q, axis=1) & np.any(P < q, axis=1))]
        assert len({tuple(q) for q in nd}) == len(pts)
    stars = [ln for ln in fig.axes[0].get_lines() if str(ln.get_gid()).startswith("weighted:")]
    assert {ln.get_gid() for ln in stars} == {"weighted:pid", "weighted:hsmc"}
    plt.close(fig)
    assert set(result.hypervolume["controller"]) == {"pid", "hsmc"} and (result.hypervolume["hypervolume"] > 0).all()


def test_gains_the_controller_refuses_score_the_worst_value_and_count_in_the_budget():
    def evaluate(c, g):
        if g.get("Kp", 450.0) > 1000.0:
            raise ValueError("refused")
        return summary(0.1)

    tuning = small_tuning(trials=12)
    study = run_trials(tuning, "pid", 0, "single", optuna.storages.InMemoryStorage(), evaluate=evaluate)
    refused = [t for t in study.trials if t.params["omega"] > math.sqrt(1000 / 450)]
    assert refused and all(t.value == tuning.objective.worst for t in refused)
    assert all(t.user_attrs["metrics"]["evaluations"] == 2 for t in study.trials)
    assert [t.state.name for t in study.trials] == ["COMPLETE"] * 12


def test_one_shared_database_holds_every_study(tmp_path):
    tuning = small_tuning(trials=2)
    url = f"sqlite:///{tmp_path / 'shared.db'}"
    result = run_tuning(tuning, tmp_path / "out", storage=url, heldout=False)
    assert set(storage_urls(tuning, tmp_path, url).values()) == {url}
    assert len(optuna.get_all_study_summaries(url)) == len(tuning.jobs()) == 2
    assert result.evaluations().tolist() == [2 * tuning.training.n_runs] * 2
    assert not list((tmp_path / "out" / "tuning").glob("*.db"))

"""The tuning protocol: known optima, resume after SIGKILL, equal budgets, held-out disjointness, fronts."""

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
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
    """Objective sum log(K/K*)^2 over Kp, Ki, Kd with K* = from_poles(1.5, 0.5, 2) (off the
    triple-pole line, inside the space), plus 0.05 for the error derivative: minimum 0.05 at
    that point with derivative on measurement. Tolerance 0.15 on the objective after 60 TPE
    trials (5-D, two of them categorical)."""
    from controllers.pid import PidGains

    star = PidGains.from_poles(1.5, zeta=0.5, pole_ratio=2.0)
    default = PidGains()

    def evaluate(c, g):
        k = {n: g.get(n, getattr(default, n)) for n in ("Kp", "Ki", "Kd")}
        mode = 0.05 if g.get("derivative", "measurement") == "error" else 0.0
        return summary(sum(math.log(k[n] / getattr(star, n)) ** 2 for n in k) + mode + 0.05)

    tuning = small_tuning(trials=60)
    study = run_trials(tuning, "pid", 0, "single", optuna.storages.InMemoryStorage(), evaluate=evaluate)
    assert 0.05 <= study.best_value < 0.05 + 0.15
    assert study.best_params["derivative"] == "measurement"
    default_value = study.trials[0].value  # the defaults: log(K/K*)^2 summed, about 1.2 above the minimum
    assert default_value > 1.0 and study.best_value < default_value / 5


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


def _lqr_log_distance(controller, gains):
    """The summary of sum_i log(w_i / w_i*)^2 over the LQR weights drawn (a known optimum w*)."""
    star = {"position": 0.2, "velocity": 3.0, "modal": 1.5, "modal_rate": 0.3}
    return summary(sum(math.log(gains[k] / star[k]) ** 2 for k in star if k in gains))


def _stock_tpe(monkeypatch):
    """Optuna's TPE sampler as it ships inside TrialSeededSampler: no kept caches, no compiled code."""
    import contextlib

    from studies.tuning import schedule

    monkeypatch.setattr(schedule, "compiled_truncnorm", lambda: contextlib.nullcontext(False))
    monkeypatch.setattr(schedule, "_kept", lambda sampler: sampler)


def test_a_kept_tpe_sampler_seeded_per_trial_draws_what_a_fresh_sampler_per_trial_draws(monkeypatch):
    """The TPE sampler is kept and reseeded per slot (schedule._reseed), with its caches
    (schedule._kept); building a fresh stock one per trial (the independent reference) gives the
    very same 25 trials (15 past start-up)."""
    from studies.tuning import schedule

    tuning = small_tuning(controllers=("lqr",), trials=25)
    kept = run_trials(tuning, "lqr", 0, "single", optuna.storages.InMemoryStorage(), evaluate=_lqr_log_distance).trials
    monkeypatch.setattr(schedule, "_reseed", lambda sampler, seed: False)
    monkeypatch.setattr(schedule, "_kept", lambda sampler: sampler)
    fresh = run_trials(tuning, "lqr", 0, "single", optuna.storages.InMemoryStorage(), evaluate=_lqr_log_distance).trials
    assert len(kept) == 25 and [t.params for t in kept] == [t.params for t in fresh]
    assert len({tuple(sorted(t.params.items())) for t in kept}) == 25


def test_a_kept_tpe_samplers_observations_and_search_space_are_optunas():
    """schedule._kept: the cached internal representation of the trials equals Optuna's own
    (values and dtypes: floats, ints, choices, a trial without every parameter skipped, a
    running one computed afresh), before and after more trials, and the intersection search
    space is Optuna's, a copy."""
    from studies.tuning import schedule

    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3))
    ours = schedule._kept(optuna.samplers.TPESampler(seed=0, multivariate=True))
    stock = optuna.samplers.TPESampler(seed=0, multivariate=True)

    def objective(trial):
        x = trial.suggest_float("x", 1e-3, 1.0, log=True)
        n = trial.suggest_int("n", 1, 9)
        c = trial.suggest_categorical("c", [True, "b", 3.0])
        if trial.number % 4 == 1:
            return x
        return x + n + (c == "b") + trial.suggest_float("z", -1.0, 1.0)

    for rounds in (6, 5):
        study.optimize(objective, n_trials=rounds)
        study.ask().suggest_float("x", 1e-3, 1.0, log=True)  # a running trial
        space = stock._search_space.calculate(study)
        got = ours._search_space.calculate(study)
        assert got == space and all(got[k] is not v for k, v in space.items())
        assert list(got) == ["c", "n", "x"]
        trials = study.get_trials(deepcopy=False)
        for sub in (space, {**space, "z": optuna.distributions.FloatDistribution(-1.0, 1.0)}, {}):
            want, have = stock._get_internal_repr(trials, sub, study), ours._get_internal_repr(trials, sub, study)
            assert want.keys() == have.keys()
            for k in want:
                assert have[k].dtype == want[k].dtype and np.array_equal(have[k], want[k])
                assert 0 < len(have[k]) == sum(sub.keys() <= t.params.keys() for t in trials) < len(trials)


def test_the_kept_tpe_samplers_parzen_kernels_are_optunas_bit_for_bit():
    """schedule._ColumnsParzenEstimator (every numerical parameter's kernels computed together)
    builds Optuna's own estimator to the bit: log, linear, integer, stepped and categorical
    parameters, 0 to 30 observations, tied observations, both clip and end-point rules."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution
    from optuna.samplers._tpe.parzen_estimator import _ParzenEstimator, _ParzenEstimatorParameters
    from optuna.samplers._tpe.sampler import default_weights

    from studies.tuning import schedule

    rng = np.random.default_rng(4)
    space = {"a": FloatDistribution(1e-3, 10.0, log=True), "b": FloatDistribution(-5.0, 5.0),
             "c": IntDistribution(1, 9), "d": IntDistribution(1, 64, log=True),
             "e": CategoricalDistribution([True, "x", 3.0]), "f": FloatDistribution(0.0, 1.0, step=0.1)}

    def draw(n):
        obs = {"a": np.exp(rng.uniform(np.log(1e-3), np.log(10.0), n)), "b": rng.uniform(-5, 5, n),
               "c": rng.integers(1, 10, n).astype(float), "d": rng.integers(1, 65, n).astype(float),
               "e": rng.integers(0, 3, n), "f": np.round(rng.uniform(0, 10, n)) / 10}
        for v in obs.values():
            v[1:3] = v[0]  # ties (and a repeated point)
        return obs

    def flat(estimator):
        m = estimator._mixture_distribution
        return [m.weights] + [(type(d), *d) for d in m.distributions]

    for magic in (True, False):
        for endpoints in (True, False):
            parameters = _ParzenEstimatorParameters(1.0, magic, endpoints, default_weights, True)
            for n in (0, 1, 2, 3, 4, 7, 30):
                obs = {k: v[:n] for k, v in draw(max(n, 3)).items()}
                for sub in (space, {k: space[k] for k in "ab"}):
                    got = flat(schedule._ColumnsParzenEstimator({k: obs[k] for k in sub}, sub, parameters))
                    want = flat(_ParzenEstimator({k: obs[k] for k in sub}, sub, parameters))
                    assert len(got) == len(want)
                    for g, w in zip(got, want):
                        if isinstance(w, np.ndarray):
                            assert g.dtype == w.dtype and np.array_equal(g.view(np.int64), w.view(np.int64))
                            continue
                        assert len(g) == len(w) and g[0] is w[0]
                        for x, y in zip(g[1:], w[1:]):
                            if isinstance(y, np.ndarray):
                                assert x.dtype == y.dtype and x.shape == y.shape
                                assert np.array_equal(x.view(np.int64), y.view(np.int64)) if y.dtype == float \
                                    else np.array_equal(x, y)
                            else:
                                assert x == y and type(x) is type(y)


def test_compiled_truncnorm_equals_optunas_own_functions_bit_for_bit():
    """studies.tuning.tpe_kernels: the compiled log-ndtr and erf give Optuna's bits on every branch
    (edges, NaN, +-inf, the series below -20 left to Optuna's scalar function), any shape and stride."""
    from optuna.samplers._tpe import _erf, _truncnorm

    from studies.tuning import tpe_kernels

    assert tpe_kernels.check_against_optuna()
    rng = np.random.default_rng(5)
    a = np.concatenate([rng.normal(0, 8, 3000), [-20.0, -25.0, 6.0, np.nan, -np.inf, np.inf]])
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for x in (a, a[::3], a[:2400].reshape(40, 60).T, a[:1500]):
            want, got = _truncnorm._log_ndtr(x), tpe_kernels.log_ndtr(x)
            assert got.shape == want.shape and np.array_equal(got.view(np.int64), want.view(np.int64))
            want, got = _erf.erf(x), tpe_kernels.erf(x)
            assert got.shape == want.shape and np.array_equal(got.view(np.int64), want.view(np.int64))


def _needs_libm_numpy():
    """Skip where numpy's exp/log are not libm's (numpy's AVX-512 versions): the compiled draw is
    off there by design (checked by the test of the switch), Optuna's own code draws."""
    from studies.tuning import tpe_kernels

    if tpe_kernels._library() is not None and not tpe_kernels._numpy_is_libm():
        pytest.skip("numpy's exp/log differ from libm's on this CPU: the compiled TPE draw is off here")


def test_the_compiled_draw_gives_the_stock_samplers_trials(monkeypatch):
    """The tuning's TPE draws run through the compiled mixture (its samples and both densities
    counted) and give the very trials of Optuna's own sampler (no kept caches, no compiled
    code): 25 trials of a 4-D study, 15 past start-up."""
    from studies.tuning import tpe_kernels

    _needs_libm_numpy()
    calls = []
    for name in ("sample", "log_pdf"):
        inner = getattr(tpe_kernels.CompiledMixture, name)
        monkeypatch.setattr(tpe_kernels.CompiledMixture, name,
                            lambda self, *a, _f=inner, _n=name: calls.append(_n) or _f(self, *a))
    tuning = small_tuning(controllers=("lqr",), trials=25)
    fast = run_trials(tuning, "lqr", 0, "single", optuna.storages.InMemoryStorage(), evaluate=_lqr_log_distance).trials
    assert calls.count("sample") == 15 and calls.count("log_pdf") == 30  # every draw past start-up
    _stock_tpe(monkeypatch)
    n = len(calls)
    stock = run_trials(tuning, "lqr", 0, "single", optuna.storages.InMemoryStorage(), evaluate=_lqr_log_distance).trials
    assert len(calls) == n and len(fast) == 25
    assert [t.params for t in fast] == [t.params for t in stock]


def _random_mixture(rng, trial: int):
    """An Optuna Parzen estimator's mixture over a random space (log, linear and categorical
    parameters, 0-150 observations, some on the bounds, both end-point rules)."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution
    from optuna.samplers._tpe.parzen_estimator import _ParzenEstimator, _ParzenEstimatorParameters
    from optuna.samplers._tpe.sampler import default_weights

    space = {}
    for j in range(int(rng.integers(1, 17))):
        kind = rng.integers(0, 4)
        if kind == 0:
            space[f"p{j}"] = FloatDistribution(1e-3, 10 ** rng.uniform(-2, 4), log=True)
        elif kind == 1:
            space[f"p{j}"] = FloatDistribution(-rng.uniform(0, 500), rng.uniform(0.1, 5))
        elif kind == 2 and trial % 3 == 0:
            space[f"p{j}"] = CategoricalDistribution([True, False, "x"])
        else:
            space[f"p{j}"] = FloatDistribution(0.0, 4.0)
    n = int(rng.integers(0, 150 if trial % 7 == 0 else 70))
    obs = {}
    for k, d in space.items():
        if isinstance(d, CategoricalDistribution):
            obs[k] = rng.integers(0, 3, n)
        elif d.log:
            obs[k] = np.exp(rng.uniform(np.log(d.low), np.log(d.high), n))
        else:
            obs[k] = rng.uniform(d.low, d.high, n)
            if n > 3 and trial % 5 == 0:
                obs[k][:2], obs[k][2] = d.high, d.low
    parameters = _ParzenEstimatorParameters(1.0, True, bool(trial % 2), default_weights, True)
    return _ParzenEstimator(obs, space, parameters)._mixture_distribution


def test_the_compiled_mixture_samples_and_evaluates_as_optunas_bit_for_bit():
    """studies.tuning.tpe_kernels.CompiledMixture against Optuna's _MixtureOfProductDistribution
    on 150 random mixtures: the same draws from the same seed and the same log densities at
    them, to the bit, also where Optuna's own functions compute a part (2000 elements and more:
    large batches, many kernels), the random stream left where Optuna's leaves it; a stepped
    parameter is refused (Optuna's path)."""
    from optuna.distributions import FloatDistribution, IntDistribution
    from optuna.samplers._tpe.parzen_estimator import _ParzenEstimator, _ParzenEstimatorParameters
    from optuna.samplers._tpe.sampler import default_weights

    from studies.tuning import tpe_kernels

    _needs_libm_numpy()
    assert tpe_kernels.check_mixture_against_optuna()
    rng = np.random.default_rng(6)
    same = lambda p, q: p.shape == q.shape and np.array_equal(p.view(np.int64), q.view(np.int64))  # noqa: E731
    large = 0
    with tpe_kernels.compiled_truncnorm(), warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        for trial in range(150):
            mixture = _random_mixture(rng, trial)
            ours = tpe_kernels.compiled_mixture(mixture)
            batch = 200 if trial % 11 == 0 else 24
            n_numerical = len(ours.columns)
            large += n_numerical * max(batch, len(mixture.weights)) >= 2000
            seed = int(rng.integers(1 << 30))
            stock_rng, our_rng = np.random.RandomState(seed), np.random.RandomState(seed)
            want, got = mixture.sample(stock_rng, batch), ours.sample(our_rng, batch)
            assert same(got, want), trial
            assert stock_rng.randint(1 << 30) == our_rng.randint(1 << 30)  # the stream where Optuna's left it
            assert same(ours.log_pdf(want), mixture.log_pdf(want)), trial
        assert large >= 5  # Optuna's own functions took part
        stepped = _ParzenEstimator({"i": np.array([1.0, 3.0]), "x": np.array([0.5, 0.2])},
                                   {"i": IntDistribution(1, 9), "x": FloatDistribution(0.0, 1.0)},
                                   _ParzenEstimatorParameters(1.0, True, False, default_weights, True))
        assert tpe_kernels.compiled_mixture(stepped._mixture_distribution) is None
        with pytest.raises(ValueError, match="stepped"):
            tpe_kernels.CompiledMixture(stepped._mixture_distribution)


def test_the_compiled_draw_is_off_where_numpy_is_not_libm_and_the_trials_stay_optunas(monkeypatch):
    """Where numpy's exp/log differ from libm's (numpy's AVX-512 versions; simulated here) the
    check fails, no compiled mixture or kernels are made, and a study draws stock Optuna's trials."""
    from studies.tuning import tpe_kernels

    if tpe_kernels._library() is None:
        pytest.skip("no C compiler: the compiled draw is off anyway")
    monkeypatch.setattr(tpe_kernels, "_STATE", {k: v for k, v in tpe_kernels._STATE.items() if k != "mixture_ok"})
    monkeypatch.setattr(tpe_kernels, "_numpy_is_libm", lambda: False)
    assert not tpe_kernels.check_mixture_against_optuna()
    assert tpe_kernels.compiled_parzen_kernels([np.array([0.5])], [optuna.distributions.FloatDistribution(0, 1)],
                                               [0], True, True, 1e-12) is None
    made = []
    monkeypatch.setattr(tpe_kernels, "CompiledMixture", lambda *a: made.append(1))
    tuning = small_tuning(controllers=("lqr",), trials=15)
    ours = run_trials(tuning, "lqr", 0, "single", optuna.storages.InMemoryStorage(), evaluate=_lqr_log_distance).trials
    assert not made
    _stock_tpe(monkeypatch)
    stock = run_trials(tuning, "lqr", 0, "single", optuna.storages.InMemoryStorage(), evaluate=_lqr_log_distance).trials
    assert [t.params for t in ours] == [t.params for t in stock]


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


@pytest.mark.parametrize("kind", ["journal", pytest.param("sqlite", marks=pytest.mark.slow)])
def test_sigkill_and_restart_gives_the_planned_trials_and_the_same_trials_as_uninterrupted(tmp_path, kind, capfd):
    """Issue 27, must show 3 (the journal storage, the default); the SQLite path a user names, slow."""
    from studies.tuning.storage import journal_url, open_storage

    tuning = small_tuning()
    url = journal_url(tmp_path / "killed.journal") if kind == "journal" else f"sqlite:///{tmp_path / 'killed.db'}"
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
    before = optuna.load_study(study_name=name, storage=open_storage(url)).trials
    assert [t.state.name for t in before] == ["COMPLETE"] * 3 + ["RUNNING"]
    run_trials(tuning, "pid", 3, "single", url)  # restart
    assert "number 3) was orphaned" in capfd.readouterr().err  # the warning names the orphaned trial
    after = optuna.load_study(study_name=name, storage=open_storage(url)).trials
    # the killed trial failed, its parameters run again: the planned trials, none lost or duplicated
    assert [t.state.name for t in after] == ["COMPLETE"] * 3 + ["FAIL"] + ["COMPLETE"] * (tuning.trials - 3)
    done = sorted((t for t in after if t.state.name == "COMPLETE"), key=lambda t: t.user_attrs["slot"])
    assert [t.user_attrs["slot"] for t in done] == list(range(tuning.trials))
    assert len({tuple(sorted(t.params.items())) for t in done}) == tuning.trials
    assert after[4].params == before[3].params and after[4].user_attrs["rerun_of"] == 3  # re-run, not re-drawn
    # an uninterrupted run with the same seed, one worker: the same trials
    ref = run_trials(tuning, "pid", 3, "single", journal_url(tmp_path / "whole.journal")).trials
    assert [t.params for t in done] == [t.params for t in ref]
    assert [t.values for t in done] == [t.values for t in ref]


# -- equal budgets, logged metrics, fronts --------------------------------------------------------
@pytest.fixture(scope="module")
def mo_tuning(tmp_path_factory):
    """PID and HSMC, single- and multi-objective, 6 trials each, stored in a SQLite file, judged
    on the held-out draws (the fronts are drawn there)."""
    folder = tmp_path_factory.mktemp("mo")
    tuning = small_tuning(trials=6, multi_objective=True, population=3,
                          objective=Objective(terms={"mse": 1.0, "chattering_energy": 1e-8}),
                          heldout=DrawSpec(scenarios=("none", "random"), draws=4, seed=2, parameters=PARAMS,
                                           duration=2.0, outside=0.5, widen=3.0))
    return folder, run_tuning(tuning, folder)


def test_every_controller_gets_the_same_closed_loop_evaluations_single_and_multi_objective(mo_tuning):
    tmp_path, result = mo_tuning
    tuning = result.tuning
    table = result.trials
    assert table.equals(trials_table(tuning, storage_urls(tuning, tmp_path)))
    assert set(table["state"]) == {"COMPLETE"}
    # the same trials each; a trial that reused an earlier one's parameters ran no closed loop
    reused = table["reused_from"].notna() if "reused_from" in table else table["evaluations"] < 0
    assert (table[reused]["evaluations"] == 0).all()
    table = table.assign(budget=np.where(reused, tuning.training.n_runs, table["evaluations"]))
    evals = table.groupby(["mode", "controller"])["budget"].sum()
    assert set(evals) == {tuning.trials * tuning.training.n_runs}
    assert len(evals) == 4
    for m in tuning.objective.metrics:  # every metric logged per trial, not only the objective
        assert table[m].notna().all()
    single = table[table["mode"] == "single"]
    # the objective is the declared weighted sum plus the saturation penalty (a 2-s step saturates)
    penalty = np.maximum(0.0, single["saturation_fraction"] - 0.1)
    assert np.allclose(single["value"], single["mse"] + 1e-8 * single["chattering_energy"] + penalty)
    assert (penalty > 0).any()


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


def test_every_front_point_is_non_dominated_among_its_controllers_heldout_evaluations(mo_tuning, tmp_path):
    import matplotlib.pyplot as plt
    import pandas as pd

    from studies.tuning import write_tuning

    result = mo_tuning[1]
    ev = result.front_evaluations
    assert set(ev["source"]) == {"default", "tuned", "pareto"}
    # the evaluations are held-out ones: each is the objective of that label's held-out runs
    runs = result.heldout_runs  # both boxes' draws
    row = ev[(ev["source"] == "default") & (ev["controller"] == "pid")].iloc[0]
    summ = result.tuning.objective.summarize(runs[runs["controller"] == "pid"])
    assert row["mse"] == pytest.approx(summ["mse"]) and row["mse_penalised"] == pytest.approx(
        summ["mse"] + result.tuning.objective.penalty(summ))
    fig = plot_fronts(result)
    drawn = [ln for ln in fig.axes[0].get_lines() if str(ln.get_gid()).startswith("front:")]
    assert len(drawn) == 2  # two controllers, one seed
    for line in drawn:
        _, c, s = line.get_gid().split(":")
        mine = ev[(ev["controller"] == c) & (ev["seed"] == int(s[1:])) & (ev["failed"] == 0)]
        P = mine[["mse_penalised", "chattering_energy_objective"]].to_numpy()
        pts = line.get_xydata()
        assert len(pts) >= 1
        for p in pts:
            assert any(np.allclose(p, q) for q in P)  # a held-out evaluation of this controller and seed
            assert not np.any(np.all(P <= p, axis=1) & np.any(P < p, axis=1))  # dominated by none
        nd = [q for q in P if not np.any(np.all(P <= q, axis=1) & np.any(P < q, axis=1))]
        assert len({tuple(q) for q in nd}) == len(pts)  # and every non-dominated one is drawn
    stars = [ln for ln in fig.axes[0].get_lines() if str(ln.get_gid()).startswith("weighted:")]
    assert {ln.get_gid() for ln in stars} == {"weighted:pid", "weighted:hsmc"}
    plt.close(fig)
    # hypervolume fractions of the best front found lie in [0, 1]; the reference is the defaults' median
    hv = result.hypervolume
    assert set(hv["controller"]) == {"pid", "hsmc"}
    assert ((hv["hypervolume_fraction"] >= 0) & (hv["hypervolume_fraction"] <= 1 + 1e-12)).all()
    assert hv["yardstick"].str.startswith("best front found").all()  # no frontier cached for drawn plants
    d = ev[(ev["source"] == "default")]
    assert result.reference == pytest.approx((np.median(d["mse_penalised"]), np.median(d["chattering_energy_objective"])))
    # fronts.csv: raw metrics and penalised objectives in separate columns
    write_tuning(result, tmp_path, figures=False)
    fronts = pd.read_csv(tmp_path / "fronts.csv")
    assert {"mse", "penalty", "mse_penalised", "chattering_energy", "saturation_fraction"} <= set(fronts.columns)
    assert np.allclose(fronts["mse_penalised"], fronts["mse"] + fronts["penalty"])
    att = pd.read_csv(tmp_path / "attainment.csv")  # one seed: best = 50 % = worst = the front
    assert set(att["level"]) == {"best", "50%", "worst"} and set(att["controller"]) == {"pid", "hsmc"}


def test_no_trial_parameters_are_evaluated_twice_in_one_study():
    """A PID space of 2^5 = 32 points (integer ranges of two values, two choices): 40 NSGA-II
    trials must re-propose points; each point is evaluated once, a repeat reuses its value."""
    spaces = {"pid": {n: {"low": 1.0, "high": 2.0, "integer": True, "log": False}
                      for n in ("omega", "zeta", "pole_ratio")}}
    tuning = small_tuning(controllers=("pid",), trials=40, population=4, spaces=spaces)
    seen = []

    def evaluate(c, g):
        seen.append(tuple(sorted(g.items())))
        return summary(g.get("Kp", 450.0) / 1000, g.get("Kd", 450.0))

    study = run_trials(tuning, "pid", 0, "pareto", optuna.storages.InMemoryStorage(), evaluate=evaluate)
    params = [tuple(sorted(t.params.items())) for t in study.trials]
    assert len(study.trials) == 40 and len(set(params)) < 40  # the sampler did re-propose
    assert len(seen) == len(set(params)) == len(set(seen))  # one evaluation per distinct point
    for t in study.trials:
        m = t.user_attrs["metrics"]
        if "reused_from" in m:
            twin = study.trials[m["reused_from"]]
            assert twin.params == t.params and twin.values == t.values and m["evaluations"] == 0


def test_gains_the_controller_refuses_score_the_worst_value_and_count_in_the_budget():
    def evaluate(c, g):
        if g.get("Kp", 450.0) > 1000.0:
            raise ValueError("refused")
        return summary(0.1)

    tuning = small_tuning(trials=12)
    study = run_trials(tuning, "pid", 0, "single", optuna.storages.InMemoryStorage(), evaluate=evaluate)
    space = tuning.space("pid")
    refused = [t for t in study.trials if space.gains(t.params).Kp > 1000.0]
    assert refused and all(t.value == tuning.objective.worst for t in refused)
    assert all(t.user_attrs["metrics"]["evaluations"] == 2 for t in study.trials)
    assert [t.state.name for t in study.trials] == ["COMPLETE"] * 12


def test_one_shared_database_holds_every_study(tmp_path):
    tuning = small_tuning(trials=2)
    url = f"sqlite:///{tmp_path / 'shared.db'}"
    result = run_tuning(tuning, tmp_path / "out", storage=url, heldout=False)
    assert set(storage_urls(tuning, tmp_path, url).values()) == {url}
    names = {s.study_name for s in optuna.get_all_study_summaries(url)}
    assert names >= {study_name(tuning, *job) for job in tuning.jobs()} and len(tuning.jobs()) == 2
    assert names - {study_name(tuning, *job) for job in tuning.jobs()} == {"t-" + tuning.study_key + "-judgement-t2-g0"}
    assert result.evaluations().tolist() == [2 * tuning.training.n_runs] * 2
    assert not list((tmp_path / "out" / "tuning").glob("*.db")) + list((tmp_path / "out" / "tuning").glob("*.journal"))


# -- the defaults are the first trial -------------------------------------------------------------
@pytest.mark.parametrize("controller", ["pid", "hsmc", "proposed"])
def test_the_first_trial_is_the_default_and_the_tuned_objective_is_no_worse(controller):
    """The objective is a quadratic whose optimum lies away from the defaults; the defaults score
    (1 + ...) and random trials mostly worse: with 1 trial the best is exactly the default, with
    more it is <= the default's value."""
    from controllers import controller_record

    space = controller_record(controller).search_space
    default = space.default_point()
    numeric = [t for t in space.tunables if not getattr(t, "choices", None)]

    def value(g):  # squared distance in the unit cube to a point 0.9 of the way up every range
        point = {**default, **{k: v for k, v in g.items() if k in default}}
        return sum((t.to_unit(point[t.name]) - 0.9) ** 2 for t in numeric if t.name in point)

    calls = []

    def evaluate(c, g):
        calls.append(dict(g))
        return summary(value({**space.gains_dict(default), **g}) + 1.0)

    tuning = small_tuning(controllers=(controller,), trials=1)
    study = run_trials(tuning, controller, 0, "single", optuna.storages.InMemoryStorage(), evaluate=evaluate)
    first = study.trials[0]
    assert first.params == default and first.user_attrs["default"] is True
    assert calls[0] == {}  # the default point is the shipped gains: no override
    default_value = first.value
    assert study.best_value == default_value
    for n in (2, 5):
        tuning = small_tuning(controllers=(controller,), trials=n)
        study = run_trials(tuning, controller, 0, "single", optuna.storages.InMemoryStorage(), evaluate=evaluate)
        assert study.trials[0].params == default
        assert study.best_value <= default_value
        assert [t.user_attrs.get("default", False) for t in study.trials].count(True) == 1


def test_a_heldout_result_worse_than_the_default_is_flagged():
    import pandas as pd

    from studies.tuning.trials import heldout_table

    rows = []
    for d in range(6):
        rows.append({"controller": "pid", "scenario": "none", "draw": d, "mse": 1.0 + 0.01 * d,
                     "chattering_energy": 2.0})
        rows.append({"controller": "pid-tuned-s0", "scenario": "none", "draw": d, "mse": 1.5 + 0.01 * d,
                     "chattering_energy": 1.0})
    table = heldout_table(pd.DataFrame(rows), {"pid-tuned-s0": "pid"}, n_resamples=200)
    flags = dict(zip(table["metric"], table["worse_than_default"]))
    assert flags == {"mse": True, "chattering_energy": False}


# -- convergence ----------------------------------------------------------------------------------
def test_the_criterion_stops_a_tuning_with_a_known_optimum_and_not_one_still_improving():
    """Known optimum: 1 + log(w/w*)^2 in LQR's position weight (w* = 0.2 m inside [0.05, 5], the
    other weights ignored), TPE: it must stop before the 200-trial ceiling with the best within
    a log-distance of 0.1 of w* (objective < 1.01). Still improving: a value that falls as 1/k
    with the trial count k whatever the gains (the best improves by 25 % over every last
    quarter): it must run to the ceiling."""
    from studies.tuning import Convergence

    criterion = Convergence(tolerance=0.005, window=0.25, min_trials=20)

    def quadratic(c, g):
        return summary(1.0 + math.log(g.get("position", LqrWeights().position) / 0.2) ** 2)

    for seed in (0, 1):
        tuning = small_tuning(controllers=("lqr",), trials=200, convergence=criterion)
        study = run_trials(tuning, "lqr", seed, "single", optuna.storages.InMemoryStorage(), evaluate=quadratic)
        assert 20 <= len(study.trials) < 200
        values = [t.value for t in study.trials]
        assert criterion.holds(values) and (len(values) == 20 or not criterion.holds(values[:-1]))
        assert study.best_value < 1.01

    calls = []

    def improving(c, g):
        calls.append(1)
        return summary(1.0 / len(calls))

    tuning = small_tuning(controllers=("lqr",), trials=60, convergence=criterion)
    study = run_trials(tuning, "lqr", 0, "single", optuna.storages.InMemoryStorage(), evaluate=improving)
    assert len(study.trials) == 60
    assert criterion.improvement([t.value for t in study.trials]) == pytest.approx(1 - 45 / 60, rel=0.05)


def test_convergence_criterion_closed_forms_and_bad_values():
    from studies.tuning import Convergence

    c = Convergence(tolerance=0.01, window=0.25, min_trials=4)
    assert c.improvement([5.0, 4.0, 3.0]) == math.inf  # before min_trials
    # 8 trials, window 2: best 2.0 after trial 6, 1.99 after trial 8: 0.5 % <= 1 %
    assert c.improvement([5, 4, 3, 2.5, 2.2, 2.0, 2.0, 1.99]) == pytest.approx(0.005)
    assert c.holds([5, 4, 3, 2.5, 2.2, 2.0, 2.0, 1.99])
    assert not c.holds([5, 4, 3, 2.5, 2.2, 2.0, 2.0, 1.9])
    # a budget growing with the dimension: 3 per tunable, 4 tunables -> tested from trial 12
    d = Convergence(tolerance=0.01, window=0.25, min_trials=4, per_dimension=3)
    flat = [5, 4, 3, 2.5, 2.2, 2.0, 2.0, 2.0]
    assert c.holds(flat) and d.holds(flat, dimension=1) and not d.holds(flat, dimension=4)
    assert d.first_test(4) == 12 and d.holds(flat + [2.0] * 4, dimension=4)
    for kw, word in ((dict(tolerance=-0.1), "tolerance"), (dict(window=0.0), "window"),
                     (dict(min_trials=1), "min_trials"), (dict(per_dimension=-1), "per_dimension")):
        with pytest.raises(ValueError, match=word):
            Convergence(**kw)


def test_rank_intervals_show_a_flipping_rank_and_a_stable_one():
    import pandas as pd

    from studies.tuning.results import rank_intervals

    ranking = pd.DataFrame([{"seed": 0, "controller": "a", "rank": 1}, {"seed": 0, "controller": "b", "rank": 2},
                            {"seed": 0, "controller": "c", "rank": 3}, {"seed": 1, "controller": "a", "rank": 2},
                            {"seed": 1, "controller": "b", "rank": 1}, {"seed": 1, "controller": "c", "rank": 3},
                            {"seed": "default", "controller": "a", "rank": math.nan}])
    training = ranking[ranking["seed"] != "default"].assign(budget=1.0)
    table = rank_intervals(ranking, training).set_index("controller")
    assert table.loc["a", "heldout_flips"] and table.loc["b", "heldout_flips"]
    assert not table.loc["c", "heldout_flips"]
    assert (table.loc["a", "heldout_rank_min"], table.loc["a", "heldout_rank_max"]) == (1, 2)
    assert table.loc["c", "heldout_rank_median"] == 3.0


def test_the_tuning_report_has_bands_over_seeds_and_says_what_converged(mo_tuning):
    import matplotlib.pyplot as plt

    from studies.tuning import tuning_markdown
    from studies.tuning.report import plot_tuning_curves

    result = mo_tuning[1]
    fig = plot_tuning_curves(result)
    gids = {str(a.get_gid()) for a in fig.axes[0].get_children()}
    assert {"curve:pid", "band:pid", "curve:hsmc", "band:hsmc"} <= gids
    plt.close(fig)
    conv = result.convergence.set_index("controller")
    # 6 trials < the default criterion's 20: not converged, and said so
    assert not conv["converged"].any() and (conv["trials"] == 6).all()
    assert result.converged() == {"pid": False, "hsmc": False}
    text = tuning_markdown(result)
    assert "## Convergence" in text and "| pid | no (1 of 1 seeds not)" in text
    assert "asks for >= 5 seeds" in text
    # held-out ranks at a quarter, half and all of the trials: the gains each study had then, run held out
    hr = result.heldout_ranks
    assert set(hr["budget"]) == {0.25, 0.5, 1.0} and set(hr["controller"]) == {"pid", "hsmc"}
    runs = result.heldout_runs
    for row in hr.itertuples():
        assert (runs["controller"] == row.label).any()  # every ranked label ran on the held-out draws
        if row.budget == 1.0:
            assert row.label == f"{row.controller}-tuned-s0"
    assert {"heldout_budget_rank_min", "heldout_budget_flips"} <= set(result.rank_intervals.columns)


# -- held-out that generalises --------------------------------------------------------------------
def test_heldout_draws_partly_outside_the_training_box_and_the_default_keeps_todays_draws():
    inside_only = DrawSpec(scenarios=("none", "random"), draws=4, seed=2, parameters=PARAMS, duration=2.0)
    assert inside_only.widened() is None and inside_only.inside() is inside_only
    assert set(inside_only.to_config()) == {"scenarios", "draws", "seed", "parameters", "duration", "plant"}
    tuning = small_tuning(heldout=DrawSpec(scenarios=("none", "random"), draws=4, seed=2, parameters=PARAMS,
                                           duration=2.0, outside=0.5, widen=3.0))
    inner = tuning.heldout_campaign({}).parameter_table()
    wide_campaign = tuning.heldout_widened_campaign({})
    wide = wide_campaign.parameter_table()
    assert len(inner) == len(wide) == 2
    lows = np.array([p.low for p in PARAMS])
    highs = np.array([p.high for p in PARAMS])
    assert np.all((inner >= lows) & (inner <= highs))
    # the widened box: C_d in [0.2, 1.4], m_r in [20, 80]; its draws fall outside the training box
    assert [(p.low, p.high) for p in wide_campaign.parameters] == [pytest.approx((0.2, 1.4)), pytest.approx((20.0, 80.0))]
    assert np.any((wide < lows) | (wide > highs))
    # disjoint from the training draws, and classified apart
    check_disjoint(tuning.training_campaign(), wide_campaign)
    assert tuning.heldout_kind("none") == "interpolation"
    assert tuning.heldout_kind("none", widened=True) == "outside the box"
    assert tuning.heldout_kind("random") == "new scenario type"
    with pytest.raises(ValueError, match="outside = 0.1 is not allowed with 4 draws"):
        DrawSpec(scenarios=("none",), draws=4, seed=2, parameters=PARAMS, outside=0.1)
    with pytest.raises(ValueError, match="widen = 0.5"):
        DrawSpec(scenarios=("none",), draws=4, seed=2, parameters=PARAMS, outside=0.5, widen=0.5)


def test_the_heldout_table_reports_interpolation_apart_from_generalisation(mo_tuning):
    from studies.tuning.report import heldout_summary

    result = mo_tuning[1]
    h = result.heldout
    kinds = dict(zip(h["scenario"], h["kind"]))
    assert kinds == {"none": "interpolation", "random": "new scenario type",
                     "none [widened box]": "outside the box",
                     "random [widened box]": "new scenario type, outside the box"}
    summary_table = heldout_summary(result)
    assert list(dict.fromkeys(summary_table["kind"]))[0] == "interpolation"
    assert set(summary_table["worse_than_default"]) <= {"WORSE", ""}
    # the widened draws were run: 2 per scenario, numbered after the 2 inside ones
    runs = result.heldout_runs
    wide = runs[runs["scenario"].str.endswith("[widened box]") & (runs["controller"] == "pid")]
    assert sorted(wide["draw"]) == [2, 2, 3, 3]

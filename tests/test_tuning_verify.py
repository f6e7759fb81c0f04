"""Tuning databases verified (issue 26, H5): each SQLite tampering refused, the gains of the true best written."""

import sqlite3

import optuna
import pytest

from studies.experiment import ParameterRange
from studies.tuning import DrawSpec, Objective, TrialCheckError, Tuning, run_tuning
from studies.tuning.results import storage_urls
from studies.tuning.trials import best_trials, run_trials, trials_table
from studies.tuning.verify import confirm_best


PARAMS = (ParameterRange(name="C_d", low=0.6, high=1.0),)


def _tuning(trials=3):
    # one controller, two 2-s training draws: a trial is two closed loops (the held-out draws are not run)
    return Tuning(name="v", controllers=("pid",),
                  training=DrawSpec(scenarios=("none",), draws=2, seed=1, duration=2.0, parameters=PARAMS,
                                    plant={"n_modes": 2}),
                  heldout=DrawSpec(scenarios=("none", "random"), draws=2, seed=2, duration=2.0, parameters=PARAMS),
                  objective=Objective(terms={"mse": 1.0}), trials=trials)


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tune") / "out"
    tuning = _tuning()
    result = run_tuning(tuning, folder, heldout=False)
    (url,) = storage_urls(tuning, folder).values()
    return tuning, folder, url, result


def _db(url):
    return url[len("sqlite:///"):]


def _sql(url, *statements):
    con = sqlite3.connect(_db(url))
    try:
        for st in statements:
            con.execute(*st) if isinstance(st, tuple) else con.execute(st)
        con.commit()
    finally:
        con.close()


def _worst_trial(url):
    con = sqlite3.connect(_db(url))
    try:
        return con.execute("SELECT t.trial_id, t.number FROM trials t JOIN trial_values v ON v.trial_id = t.trial_id "
                           "ORDER BY v.value DESC LIMIT 1").fetchone()
    finally:
        con.close()


def _copy_trial(url):
    """A copy of the worst trial, with its seal, under a new number (made to look the best)."""
    con = sqlite3.connect(_db(url))
    try:
        tid, _ = _worst_trial(url)
        study_id, state, start, end = con.execute("SELECT study_id, state, datetime_start, datetime_complete "
                                                  "FROM trials WHERE trial_id = ?", (tid,)).fetchone()
        number = con.execute("SELECT MAX(number) + 1 FROM trials").fetchone()[0]
        new = con.execute("INSERT INTO trials (number, study_id, state, datetime_start, datetime_complete) "
                          "VALUES (?, ?, ?, ?, ?)", (number, study_id, state, start, end)).lastrowid
        con.execute("INSERT INTO trial_params (trial_id, param_name, param_value, distribution_json) "
                    "SELECT ?, param_name, param_value, distribution_json FROM trial_params WHERE trial_id = ?",
                    (new, tid))
        con.execute("INSERT INTO trial_values (trial_id, objective, value, value_type) "
                    "SELECT ?, objective, -1.0, value_type FROM trial_values WHERE trial_id = ?", (new, tid))
        con.execute("INSERT INTO trial_user_attributes (trial_id, key, value_json) "
                    "SELECT ?, key, value_json FROM trial_user_attributes WHERE trial_id = ?", (new, tid))
        con.commit()
        return number
    finally:
        con.close()


def _edit_value(url):
    tid, number = _worst_trial(url)
    _sql(url, ("UPDATE trial_values SET value = -1.0 WHERE trial_id = ?", (tid,)))  # the worst made the best
    return number


def _edit_param(url):
    tid, number = _worst_trial(url)
    _sql(url, ("UPDATE trial_params SET param_value = param_value * 1.01 WHERE trial_id = ?", (tid,)))
    return number


def _delete_seal(url):
    tid, number = _worst_trial(url)
    _sql(url, ("DELETE FROM trial_user_attributes WHERE trial_id = ? AND key = 'seal'", (tid,)))
    return number


TAMPERINGS = {"edited value": _edit_value, "edited parameter": _edit_param, "deleted attribute": _delete_seal,
              "copied trial": _copy_trial}


def test_the_written_gains_are_those_of_the_true_best_trial(tuned):
    tuning, folder, url, result = tuned
    study = optuna.load_study(study_name=optuna.get_all_study_summaries(url)[0].study_name, storage=url)
    best = min(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,)), key=lambda t: (t.value, t.number))
    point, gains, row = result.tuned[("pid", 0)]
    assert int(row["number"]) == best.number and point == best.params  # exactly its parameters
    assert all("seal" in t.user_attrs for t in study.trials)


@pytest.mark.parametrize("kind", sorted(TAMPERINGS))
def test_each_sqlite_tampering_is_refused_on_resume_naming_the_trial(tuned, tmp_path, kind):
    import shutil

    tuning, folder, url, _ = tuned
    copy = tmp_path / "out"
    shutil.copytree(folder, copy)
    (copy_url,) = storage_urls(tuning, copy).values()
    number = TAMPERINGS[kind](copy_url)
    with pytest.raises(TrialCheckError, match=rf"trial\(s\) {number} fail their seal"):
        run_tuning(tuning, copy, heldout=False)  # resume: refused before any trial runs or any gains


def test_a_best_trial_that_does_not_reproduce_its_objective_is_refused():
    tuning = _tuning(trials=3)
    storage = optuna.storages.InMemoryStorage()
    calls = []

    def evaluate(c, g):  # the same gains give another value on the re-evaluation: not reproducible
        calls.append(g)
        return _summary(g.get("Kp", 450.0) * (1 + 1e-12 * (len(calls) > 3)))

    run_trials(tuning, "pid", 0, "single", storage, evaluate=evaluate)
    best = best_trials(tuning, trials_table(tuning, storage))
    with pytest.raises(TrialCheckError, match=r"best trial \(\d+\) of pid seed 0 stores objective .* re-evaluation"):
        confirm_best(tuning, best, evaluate=evaluate)
    calls.clear()  # a reproducible evaluation passes
    confirm_best(tuning, best, evaluate=lambda c, g: _summary(g.get("Kp", 450.0)))


def _summary(mse):
    return {"mse": mse, "chattering_energy": 0.0, "saturation_fraction": 0.0, "tip_peak": 0.0, "tip_peak_max": 0.0,
            "failed": 0, "evaluations": 2}

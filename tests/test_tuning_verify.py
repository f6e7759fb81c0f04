"""Tuning storages verified (issue 26, H5): each tampering of a journal file (the default) or an SQLite
database refused, the gains of the true best written."""

import json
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


@pytest.fixture(scope="module", params=["journal", "sqlite"])
def tuned(tmp_path_factory, request):
    """A tuning in its default journal file, or in an SQLite file the user names (inside the folder)."""
    folder = tmp_path_factory.mktemp("tune") / "out"
    tuning = _tuning()
    storage = None
    if request.param == "sqlite":
        folder.mkdir()
        storage = f"sqlite:///{folder / 'named.db'}"
    result = run_tuning(tuning, folder, heldout=False, storage=storage)
    (url,) = set(storage_urls(tuning, folder, storage).values())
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


# -- the same four tamperings of a journal file (its lines are JSON operations) ----------------------
def _journal(url):
    return url[len("journal:"):]


def _journal_worst(url):
    from studies.tuning.storage import open_storage

    st = open_storage(url)
    (summary,) = [s for s in optuna.get_all_study_summaries(st) if "-judgement-" not in s.study_name]
    done = optuna.load_study(study_name=summary.study_name, storage=st).get_trials(
        states=(optuna.trial.TrialState.COMPLETE,))
    return max(done, key=lambda t: t.value)


def _rewrite(url, edit):
    path = _journal(url)
    with open(path) as f:
        logs = [json.loads(line) for line in f]
    with open(path, "w") as f:
        f.writelines(json.dumps(log) + "\n" for log in edit(logs))


def _j_edit_value(url):
    t = _journal_worst(url)
    _rewrite(url, lambda logs: [{**g, "values": [-1.0]} if g["op_code"] == 6 and g["trial_id"] == t._trial_id
                                and g["state"] == 1 else g for g in logs])
    return t.number


def _j_edit_param(url):
    """One parameter of the worst trial scaled by 1.01 where the journal holds it: its own log
    (op 5, set trial param) or the log creating the trial with its parameters (op 4: a trial
    asked in a batch is one line; the n-th creation log makes trial id n)."""
    t = _journal_worst(url)
    edited = []

    def edit(logs):
        out, created = [], -1
        for g in logs:
            if g["op_code"] == 4 and "study_id" in g:
                created += 1
                floats = sorted(n for n, v in g.get("params", {}).items()
                                if "FloatDistribution" in g["distributions"][n] and v != 0)  # not a choice's index
                if created == t._trial_id and floats and not edited:
                    name = floats[0]
                    g = {**g, "params": {**g["params"], name: g["params"][name] * 1.01}}
                    edited.append(("creation log", name))
            elif (g["op_code"] == 5 and g["trial_id"] == t._trial_id and not edited
                  and "FloatDistribution" in g["distribution"] and g["param_value_internal"] != 0):
                g = {**g, "param_value_internal": g["param_value_internal"] * 1.01}
                edited.append(("parameter log", g["param_name"]))
            out.append(g)
        return out

    _rewrite(url, edit)
    assert len(edited) == 1, edited  # the tampering happened: the refusal below is the seal's doing
    return t.number


def _j_delete_seal(url):
    t = _journal_worst(url)
    _rewrite(url, lambda logs: [g for g in logs if not (g["op_code"] == 8 and g["trial_id"] == t._trial_id
                                                         and "seal" in g["user_attr"])])
    return t.number


def _j_copy_trial(url):
    """A copy of the worst trial, with its seal, appended as a new trial (made to look the best)."""
    from optuna.distributions import distribution_to_json

    t = _journal_worst(url)
    study_id = next(g["study_id"] for g in _logs(url) if g["op_code"] == 4 and "study_id" in g)
    copy = {"op_code": 4, "worker_id": "forger", "study_id": study_id, "state": 1, "value": -1.0, "values": None,
            "datetime_start": None, "distributions": {k: distribution_to_json(d) for k, d in t.distributions.items()},
            "params": {k: t.distributions[k].to_internal_repr(v) for k, v in t.params.items()},
            "user_attrs": t.user_attrs, "system_attrs": {}, "intermediate_values": {}}
    _rewrite(url, lambda logs: logs + [copy])
    number = sum(g["op_code"] == 4 and g["study_id"] == study_id for g in _logs(url)) - 1
    return number


def _logs(url):
    with open(_journal(url)) as f:
        return [json.loads(line) for line in f]


TAMPERINGS = {"edited value": (_edit_value, _j_edit_value), "edited parameter": (_edit_param, _j_edit_param),
              "deleted attribute": (_delete_seal, _j_delete_seal), "copied trial": (_copy_trial, _j_copy_trial)}


def test_the_written_gains_are_those_of_the_true_best_trial(tuned):
    from studies.tuning.storage import open_storage
    from studies.tuning.trials import study_name

    tuning, folder, url, result = tuned
    study = optuna.load_study(study_name=study_name(tuning, "pid", 0, "single"), storage=open_storage(url))
    best = min(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,)), key=lambda t: (t.value, t.number))
    point, gains, row = result.tuned[("pid", 0)]
    assert int(row["number"]) == best.number and point == best.params  # exactly its parameters
    assert all("seal" in t.user_attrs for t in study.trials)


@pytest.mark.parametrize("kind", sorted(TAMPERINGS))
def test_each_tampering_is_refused_on_resume_naming_the_trial(tuned, tmp_path, kind):
    import shutil

    tuning, folder, url, _ = tuned
    copy = tmp_path / "out"
    shutil.copytree(folder, copy)
    storage = None if url.startswith("journal:") else url.replace(str(folder), str(copy))
    (copy_url,) = set(storage_urls(tuning, copy, storage).values())
    number = TAMPERINGS[kind][copy_url.startswith("journal:")](copy_url)
    with pytest.raises(TrialCheckError, match=rf"trial\(s\) {number} fail their seal"):
        run_tuning(tuning, copy, heldout=False, storage=storage)  # resume: refused before any trial runs or gains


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

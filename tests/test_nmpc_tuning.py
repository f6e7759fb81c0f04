"""NMPC is tuned like the others: its search space's trials run on one compiled solver."""

from __future__ import annotations

import optuna

from controllers.nmpc import NmpcController, NmpcOptions
from ocp_crane.ocp import build_count, rti
from studies.experiment.specs import ParameterRange
from studies.tuning import DrawSpec, Objective, Tuning, run_trials


def test_the_search_space_gives_the_defaults_and_plain_tables():
    space = NmpcController.search_space
    assert space.gains(space.default_point()) == NmpcOptions()
    point = dict(space.default_point(), position=1000.0, terminal_scale=2.0)
    table = space.gains_dict(point)  # what a campaign's controller spec holds: plain values
    assert table["weights"]["position"] == 1000.0 and table["terminal_scale"] == 2.0
    assert NmpcOptions(**table) == space.gains(point)


def test_a_tuned_gains_file_holds_the_weights_as_a_table(tmp_path):
    from studies.experiment.gainsfile import load_gains_file, write_gains_file
    from studies.experiment.specs import build_gains

    space = NmpcController.search_space
    point = dict(space.default_point(), tip=20.0, input_rate=1e-9)
    path = write_gains_file(tmp_path / "nmpc.toml", controller="nmpc", gains=space.gains_dict(point), point=point,
                            meta={"tuning": "t"})
    controller, gains, _ = load_gains_file(path)
    assert controller == "nmpc" and build_gains("nmpc", gains) == space.gains(point)


def test_five_trials_of_an_nmpc_tuning_compile_once_and_the_weights_change_the_loop(monkeypatch):
    monkeypatch.setattr(rti, "_COMPILED", {})  # this test's builds only
    params = (ParameterRange(name="C_d", low=0.6, high=1.0),)
    tuning = Tuning(name="nmpc-t", controllers=("nmpc",),
                    training=DrawSpec(scenarios=("none",), draws=1, seed=1, parameters=params, duration=2.0),
                    heldout=DrawSpec(scenarios=("none", "random"), draws=2, seed=2, parameters=params, duration=2.0),
                    objective=Objective(terms={"mse": 1.0}), trials=5)
    before = build_count()
    study = run_trials(tuning, "nmpc", 0, "single", optuna.storages.InMemoryStorage())
    trials = study.get_trials(deepcopy=False)
    assert len(trials) == 5 and all(t.state == optuna.trial.TrialState.COMPLETE for t in trials)
    assert build_count() - before == 1  # five weightings, one compiled solver
    metrics = [t.user_attrs["metrics"] for t in trials]
    assert all(m["failed"] == 0 for m in metrics)
    assert len({m["mse"] for m in metrics}) == 5  # each weighting its own closed loop

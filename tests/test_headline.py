"""The headline tables: both plant variants side by side with the limit-cycle share and the
distance to the hindsight frontier where one is cached (studies.analysis.headline), and
``crane compare --plants``."""

import math

import pandas as pd
import pytest

from studies.analysis.headline import DISTANCE_LABEL, headline_notes, headline_pairs, headline_table

OK = dict(status="ok", outcome="ok")


def _runs():
    return pd.DataFrame([
        dict(scenario="move-1.2-v1", controller="pid", **OK, mse=0.1, limit_cycle=0.0, frontier_excess_mse=0.2),
        dict(scenario="move-1.2-v1", controller="pid", **OK, mse=0.3, limit_cycle=1.0, frontier_excess_mse=0.4),
        dict(scenario="move-1.2-faithful-v1", controller="pid", **OK, mse=0.02, limit_cycle=1.0,
             frontier_excess_mse=math.nan),
        dict(scenario="actuator-v1", controller="pid", **OK, mse=0.15, limit_cycle=0.0,
             frontier_excess_mse=math.nan),
        dict(scenario="none-v1", controller="pid", **OK, mse=0.5, limit_cycle=0.0, frontier_excess_mse=0.1)])


def test_headline_table_puts_the_distance_beside_each_plant():
    runs = _runs()
    table = headline_table(runs).set_index(["scenario", "controller"])
    assert list(table.columns) == ["mse (consistent)", "limit cycles (consistent)", "mse (faithful)",
                                   "limit cycles (faithful)", f"{DISTANCE_LABEL} (consistent)",
                                   f"{DISTANCE_LABEL} (faithful)"]
    row = table.loc[("move-1.2-v1", "pid")]
    assert row["mse (consistent)"] == pytest.approx(0.2) and row["limit cycles (consistent)"] == 0.5
    assert row[f"{DISTANCE_LABEL} (consistent)"] == pytest.approx(0.3)  # the mean over the seeds
    assert math.isnan(row[f"{DISTANCE_LABEL} (faithful)"])             # no frontier cached
    assert list(table.index) == [("move-1.2-v1", "pid"), ("actuator-v1", "pid")]  # none-v1 is no pair
    # without the distance column the table is the plain one
    assert f"{DISTANCE_LABEL} (consistent)" not in headline_table(runs.drop(columns="frontier_excess_mse")).columns


def test_headline_notes_say_why_a_distance_is_missing():
    runs = _runs()
    assert headline_pairs(runs.scenario) == [("move-1.2-v1", "move-1.2-faithful-v1"),
                                             ("actuator-v1", "actuator-faithful-v1")]
    assert headline_notes(runs) == ["move-1.2-faithful-v1: no cached frontier", "actuator-v1: no cached frontier"]


def test_compare_plants_both_adds_the_twins_and_refuses_a_model(capsys):
    from studies.cli import main
    from studies.cli.compare import _with_twins

    assert _with_twins(["move-1.2", "sea-faithful-v1", "none"]) == ["move-1.2-v1", "move-1.2-faithful-v1",
                                                                    "sea-v1", "sea-faithful-v1", "none-v1"]
    assert main(["compare", "--plants", "both", "--model", "faithful", "--scenarios", "move-1.2"]) == 2
    assert "--plants both and --model exclude each other" in capsys.readouterr().err


def test_headline_section_of_the_results_page():
    from studies.report.frontier import headline_section

    lines = headline_section(_runs())
    text = "\n".join(lines)
    assert lines[0] == "## Both plant variants" and "consistent one first" in text
    rows = [line.split("|")[1:3] for line in text.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert [[c.strip() for c in r] for r in rows] == [["move-1.2-v1", "pid"], ["actuator-v1", "pid"]]
    assert f"{DISTANCE_LABEL} (faithful)" in text
    assert "- actuator-v1: no cached frontier" in text
    assert headline_section(_runs()[lambda r: r.scenario == "none-v1"]) == []  # no pair: no section

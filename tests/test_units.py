"""Every CSV and JSON the commands write names its units (a ``*.units.json`` beside each CSV)."""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import fields
from pathlib import Path

import pandas as pd
import pytest

from studies.cli import main
from studies.units import PARAM_UNITS, column_unit, column_units, units_path

ROOT = Path(__file__).resolve().parents[1]

STUDY = """
[study]
name = "u"
seed = 3
draws = 2
scenarios = ["none"]
duration = 3.0
output = "study"
metrics = ["mse", "max_error", "settling_time"]

[[controllers]]
name = "pid"

[[controllers]]
name = "lqr"

[executor]
kind = "serial"

[statistics]
resamples = 200
claims = [{ name = "c", metric = "mse", controller = "lqr", baseline = "pid", min_reduction = 0.1 }]
"""


def run(argv):
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([str(a) for a in argv]) == 0


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    out = tmp_path_factory.mktemp("units")
    run(["compare", "--controllers", "pid", "--scenarios", "none", "--duration", "3", "--out", out / "compare",
         "--quiet", "--no-figures"])
    run(["simulate", "--controller", "lqr", "--scenario", "low", "--duration", "3", "--out", out / "simulate",
         "--quiet"])
    (out / "u.toml").write_text(STUDY)
    run(["study", out / "u.toml", "--quiet", "--no-figures"])
    return out


def test_every_csv_has_a_units_sidecar_naming_every_column(outputs):
    csvs = sorted(outputs.rglob("*.csv"))
    assert len(csvs) >= 8  # runs, comparison, summary, time series, statistics, claims, ...
    for csv in csvs:
        side = units_path(csv)
        if csv.parent.name == "timeseries":
            side = csv.parent / "timeseries.units.json"  # one for the folder
        assert side.is_file(), f"{csv} has no units"
        units = json.loads(side.read_text())["units"]
        columns = list(pd.read_csv(csv).columns)  # a plain CSV: no comment lines to skip
        assert set(columns) <= set(units), (csv, sorted(set(columns) - set(units)))
        unknown = [c for c in columns if units[c] == "unknown"]
        assert not unknown, f"{csv}: columns without a unit: {unknown}"


def test_the_units_are_the_metrics_and_the_physics(outputs):
    runs = json.loads((outputs / "compare" / "study" / "runs.units.json").read_text())["units"]
    assert runs["mse"] == "m²" and runs["settling_time"] == "s" and runs["chattering_energy"] == "N²/s"
    ts = json.loads((outputs / "simulate" / "timeseries" / "timeseries.units.json").read_text())["units"]
    assert ts["time"] == "s" and ts["u"] == "N" and ts["x"] == "m" and ts["state_q1_dot"] == "m/s"
    assert ts["w_tip_slope"] == "-" and ts["meas_x_dot"] == "m/s"
    stats = pd.read_csv(outputs / "study" / "statistics.csv")
    assert dict(zip(stats["metric"], stats["unit"])) == {"mse": "m²", "max_error": "m", "settling_time": "s"}
    side = json.loads((outputs / "study" / "statistics.units.json").read_text())
    assert side["provenance"]["campaign"] == "u" and len(side["provenance"]["config_hash"]) == 64


def test_json_outputs_name_their_units(outputs):
    manifest = json.loads((outputs / "compare" / "study" / "provenance.json").read_text())
    assert manifest["units"]["scenario plant and design parameters"]["m_t"] == "kg"
    assert manifest["metrics"]["mse"]["unit"] == "m²"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["model", "--json"]) == 0
    model = json.loads(buf.getvalue())
    assert model["units"]["params"]["EI"] == "N m²" and model["units"]["natural_frequencies_hz"] == "Hz"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        main(["model"])
    assert "EI                   1.5e+06 N m²" in buf.getvalue()


def test_every_parameter_and_audit_column_has_a_unit():
    from ocp_crane import CraneParams
    from studies.analysis import audit_report

    assert {f.name for f in fields(CraneParams)} == set(PARAM_UNITS)
    # read from the docstring: every real-valued field has one, the counts and the choice none
    assert all(PARAM_UNITS[f.name] for f in fields(CraneParams) if f.type in ("float", float))
    assert PARAM_UNITS["c"] == "N s/m²" and PARAM_UNITS["C_a"] == "-" and PARAM_UNITS["n_modes"] == ""
    frame = audit_report({}, "none-v1").to_frame()
    assert "unknown" not in column_units(frame.columns).values()
    assert column_unit("a column nobody writes") is None
    assert column_unit("MSE [m²]") == "m²"

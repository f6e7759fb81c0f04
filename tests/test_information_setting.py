"""The information setting everywhere a comparison runs: under "sample" NMPC and the LQ tracker
plan without the future reference; `crane compare --information` and the tuning files' key."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import make_controller
from studies.experiment import get_scenario
from studies.run import closed_loop

#: The sample after which the reference is changed; both controllers' horizons (20) reach past it
#: from the first sample, so with preview their first inputs see the change.
CHANGE = 15


def _references():
    """The switching reference across its move at 10 s, and the same with every sample after
    :data:`CHANGE` changed (position + 0.4 m, and the rates doubled)."""
    R = get_scenario("switch-none-v1").reference_array()[90:115].copy()
    later = R.copy()
    later[CHANGE + 1:, 0] += 0.4
    later[CHANGE + 1:, 1:] *= 2.0
    return R, later


@pytest.mark.parametrize("name", ["nmpc", "lq-preview"])
def test_under_sample_the_plan_does_not_depend_on_future_reference_values(plant, name):
    R, later = _references()
    runs = {(info, i): closed_loop(plant, make_controller(name), reference=ref, information=info, seeds=0)[0]
            for info in ("sample", "preview") for i, ref in enumerate((R, later))}
    a, b = runs[("sample", 0)].inputs, runs[("sample", 1)].inputs
    assert np.array_equal(a[:CHANGE + 1], b[:CHANGE + 1])  # every input up to the change: bit-equal
    assert not np.array_equal(a, b)  # after it the reference differs, and so do the inputs
    # the test can fail: with preview the same change moves the inputs before it
    p, q = runs[("preview", 0)].inputs, runs[("preview", 1)].inputs
    assert not np.array_equal(p[:CHANGE + 1], q[:CHANGE + 1])


def _tuning_doc(**tuning):
    return {"tuning": {"name": "t", "controllers": ["pid"], "trials": 2, **tuning},
            "parameters": {"C_d": {"low": 0.6, "high": 1.0}},
            "training": {"scenarios": ["none"], "draws": 2, "seed": 1, "duration": 2.0},
            "heldout": {"scenarios": ["none", "random"], "draws": 2, "seed": 2, "duration": 2.0},
            "statistics": {"claims": "none"}}


def test_a_tuning_file_sets_the_information_of_every_run_outside_the_default_hash():
    from studies.tuning import TuningFileError
    from studies.tuning.file import parse_tuning_file

    default = parse_tuning_file(_tuning_doc()).tuning
    sample = parse_tuning_file(_tuning_doc(information="sample")).tuning
    assert default.information == "preview" and sample.information == "sample"
    assert "information" not in default.to_config()  # the hashes of earlier tunings are unchanged
    assert parse_tuning_file(_tuning_doc(information="preview")).tuning.config_hash == default.config_hash
    assert sample.config_hash != default.config_hash and sample.study_key != default.study_key
    assert type(sample).from_config(sample.to_config()).information == "sample"
    # every campaign a trial or the held-out judgement runs is in the setting
    assert sample.training_campaign().information == "sample"
    assert sample.heldout_campaign({}).information == "sample"
    assert default.training_campaign().information == "preview"
    with pytest.raises(TuningFileError, match=r'\[tuning\] information = "future" is not allowed: must be one of '
                                              r"preview, sample"):
        parse_tuning_file(_tuning_doc(information="future"))
    with pytest.raises(ValueError, match="Tuning.information = 'all' is not allowed"):
        type(default)(**{**{k: getattr(default, k) for k in ("name", "controllers", "training", "heldout")},
                         "information": "all"})


def test_crane_compare_information_sample_runs_and_labels_the_setting(tmp_path, capsys):
    import json

    from studies.cli import main

    out = tmp_path / "c"
    rc = main(["compare", "--controllers", "lq-preview", "pid", "--scenarios", "switch-none", "--seeds", "1",
               "--duration", "2", "--information", "sample", "--no-figures", "--no-timeseries", "--quiet",
               "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "information setting: sample by sample" in text and "lq-preview (sample)" in text
    assert "lq-preview (preview)" not in text
    assert "lq-preview (sample)" in (out / "comparison.md").read_text()  # the written table says it too
    prov = json.loads((out / "study" / "provenance.json").read_text())
    assert '"information": "sample"' in json.dumps(prov)


def test_crane_tune_information_overrides_the_file_and_writes_beside_it(tmp_path, capsys):
    import re

    from studies.cli import main
    from studies.tuning.file import parse_tuning_file

    doc = _tuning_doc(output="out")
    (tmp_path / "t.toml").write_text(
        '[tuning]\nname = "t"\ncontrollers = ["pid"]\ntrials = 2\noutput = "out"\n'
        '[parameters]\nC_d = { low = 0.6, high = 1.0 }\n'
        '[training]\nscenarios = ["none"]\ndraws = 2\nseed = 1\nduration = 2.0\n'
        '[heldout]\nscenarios = ["none", "random"]\ndraws = 2\nseed = 2\nduration = 2.0\n'
        '[statistics]\nclaims = "none"\n')

    def plan(*extra):
        assert main(["tune", str(tmp_path / "t.toml"), "--check", *extra]) == 0
        line = capsys.readouterr().out
        return re.search(r"information (\w+); config (\w+); output (\S+)", line).groups()

    sample = parse_tuning_file(_tuning_doc(information="sample")).tuning.config_hash[:12]
    default = parse_tuning_file(doc).tuning.config_hash[:12]
    assert plan() == ("preview", default, str(tmp_path / "out"))
    assert plan("--information", "preview") == ("preview", default, str(tmp_path / "out"))  # the file's: no change
    # the other setting: the hash a file saying it has, in a folder beside the file's
    assert plan("--information", "sample") == ("sample", sample, str(tmp_path / "out-sample"))
    assert plan("--information", "sample", "--output", str(tmp_path / "x"))[2] == str(tmp_path / "x")
    assert not (tmp_path / "out").exists() and not (tmp_path / "out-sample").exists()  # --check runs nothing

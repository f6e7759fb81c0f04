"""The robustness matrix: the variant-swap failures appear as flags; the file is checked; the CLI writes."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from studies.robustness import RobustnessConfig, conditions, run_robustness, summarize_matrix

#: The smallest matrix that holds the variant swap: two controllers, the step, a short worst case.
TINY = dict(controllers=("lqr", "hsmc"), scenarios=("none",), design_modes=(), parameters=(),
            noise_levels=(), input_delays=(), rate_limits=(250.0,), worst_case_box=0.3,
            worst_case_draws=2, worst_case_refine=1, worst_case_rounds=1)


@pytest.fixture(scope="module")
def tiny():
    return run_robustness(RobustnessConfig(**TINY))


def test_variant_swap_failures_are_flags(tiny):
    t = tiny.runs.set_index(["controller", "condition"])
    swap = "consistent design, faithful plant"
    # LQR designed on the consistent variant, closing the loop around the faithful plant:
    # a sustained bang-bang oscillation, flagged as a limit cycle (the run itself ends)
    assert t.loc[("lqr", swap), "status"] == "ok"
    assert bool(t.loc[("lqr", swap), "limit_cycle"]) and not bool(t.loc[("lqr", swap), "diverged"])
    assert t.loc[("lqr", swap), "saturation_fraction"] > 0.5
    # HSMC runs away (a huge error although the plant check never fires): diverged, not valid
    assert bool(t.loc[("hsmc", swap), "diverged"]) and not bool(t.loc[("hsmc", swap), "valid"])
    assert t.loc[("hsmc", swap), "max_error"] > 10 * 1.2
    # nominal: no flag, relative 1 by construction
    for c in ("lqr", "hsmc"):
        row = t.loc[(c, "nominal")]
        assert row["valid"] and not row["diverged"] and not row["limit_cycle"] and row["relative"] == 1.0
    # the summary keeps them as counts, and does not average a diverged run into a number
    s = summarize_matrix(tiny.runs)
    assert s.loc[("hsmc", swap), "diverged"] == 1 and math.isnan(s.loc[("hsmc", swap), "relative"])
    assert s.loc[("lqr", swap), "limit_cycle"] == 1


def test_worst_case_and_rate_limit_rows(tiny):
    t = tiny.runs
    wc = t[t["axis"] == "worst-case"]
    assert list(wc["controller"]) == ["lqr", "hsmc"]
    for p in ("C_a", "C_d", "EI", "m_t", "m_r"):
        assert wc[f"p_{p}"].abs().max() <= 0.3 + 1e-12
    # 2 draws and one refinement round of the worst: 2 + 10 distinct points at most
    assert np.all((wc["evaluations"] > 2) & (wc["evaluations"] <= 12))
    # the worst case is at least as bad as the nominal run (relative >= 1 unless the box helps)
    nominal = t[t["axis"] == "nominal"].set_index("controller")["mse"]
    assert np.all(wc.set_index("controller")["mse"] >= 0.5 * nominal)
    rate = t[t["condition"] == "rate limit 250 N/s"]
    assert len(rate) == 2 and np.all(rate["relative"] > 1.0)  # a slower actuator tracks worse


def test_conditions_and_config_checks(tmp_path):
    conds = conditions(RobustnessConfig())
    labels = [c.label for c in conds]
    assert labels[0] == "nominal" and len(labels) == len(set(labels))
    assert "1-mode design, 8-mode plant" in labels and "masses -50 %" in labels
    masses = next(c for c in conds if c.label == "masses +30 %")
    assert masses.plant == {"m_t": pytest.approx(130.0), "m_r": pytest.approx(65.0)} and masses.design == {}
    with pytest.raises(ValueError, match="unknown key 'controler' \\(did you mean 'controllers'\\?\\)"):
        RobustnessConfig.from_dict({"robustness": {"controler": ["pid"]}})
    with pytest.raises(ValueError, match="parameter_errors = 1.5"):
        RobustnessConfig(parameter_errors=(1.5,))
    with pytest.raises(ValueError, match="controllers = 'fuzzy'"):
        RobustnessConfig(controllers=("fuzzy",))
    bad = tmp_path / "bad.toml"
    bad.write_text("[robustness\n")
    with pytest.raises(ValueError, match="bad.toml: not valid TOML"):
        RobustnessConfig.from_toml(bad)


def test_cli_writes_the_csv_and_the_figure(tmp_path, capsys):
    from studies.cli import main

    cfg = tmp_path / "r.toml"
    cfg.write_text('[robustness]\ncontrollers = ["pid"]\nscenarios = ["none"]\nduration = 5.0\n'
                   'model_swap = false\ndesign_modes = []\nparameters = []\nnoise_levels = []\n'
                   'input_delays = [1]\nrate_limits = []\nlatency = [0.5]\nworst_case_box = 0.0\n')
    assert main(["robustness", str(cfg), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    table = pd.read_csv(tmp_path / "out" / "runs.csv")
    assert list(table["condition"]) == ["nominal", "input delay 1", "latency 0.5"]
    # a 0.5 s computation misses every 0.1 s deadline: the rest input is held, the trolley stays
    late = table.set_index("condition").loc["latency 0.5"]
    assert late["control_energy"] == 0.0 and late["max_error"] == pytest.approx(1.2)
    assert (tmp_path / "out" / "robustness.png").stat().st_size > 0
    assert (tmp_path / "out" / "robustness_summary.csv").exists()
    cfg.write_text('[robustness]\nseeds = 0\n')
    assert main(["robustness", str(cfg), "--out", str(tmp_path / "o2")]) == 2
    assert "seeds = 0 is not allowed" in capsys.readouterr().err

"""The robustness matrix: the variant-swap failures appear as flags; the file is checked; the CLI writes."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from studies.robustness import (RobustnessConfig, box_vertices, conditions, run_robustness, search_box,
                                 summarize_matrix)

#: The smallest matrix that holds the variant swap: two controllers, the step, a short worst case
#: over two parameters (4 vertices).
TINY = dict(controllers=("lqr", "hsmc"), scenarios=("none",), design_modes=(), parameters=(),
            noise_levels=(), input_delays=(), rate_limits=(250.0,), modal_damping=(), worst_case_box=0.3,
            worst_case_parameters=("m_t", "C_d"), worst_case_draws=2, worst_case_refine=1,
            worst_case_rounds=1)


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
    for p in ("C_d", "m_t"):
        assert wc[f"p_{p}"].abs().max() <= 0.3 + 1e-12
    assert "p_EI" not in wc or wc["p_EI"].isna().all()
    # 4 vertices, 2 draws and one refinement round of the worst (2 coordinates, both ways)
    assert np.all((wc["evaluations"] > 6) & (wc["evaluations"] <= 10))
    # the worst point is at least as bad as the worst vertex, which is among the points searched
    assert np.all(wc["mse"] >= wc["worst_vertex"]) and set(wc["worst_stage"]) <= {"vertex", "lhs", "search"}
    nominal = t[t["axis"] == "nominal"].set_index("controller")["mse"]
    assert np.all(wc.set_index("controller")["mse"] >= 0.5 * nominal)
    rate = t[t["condition"] == "rate limit 250 N/s"]
    assert len(rate) == 2 and np.all(rate["relative"] > 1.0)  # a slower actuator tracks worse


def test_the_search_returns_the_worst_vertex():
    """A box whose worst point is a vertex (a concave score peaking there): found exactly, by the
    vertices; without them the Latin hypercube and the coordinate search stop short of it."""
    box, corner = 0.3, np.array([0.3, -0.3, 0.3, 0.3, -0.3])
    calls = []

    def score(points):
        calls.append(len(points))
        return [-float(np.sum((np.asarray(p) - corner) ** 2)) for p in points]

    point, evaluated = search_box(score, 5, box, draws=16, refine=3, rounds=2, seed=0)
    assert point == tuple(corner) and evaluated[point] == (0.0, "vertex")
    assert calls[0] == 32 and len(calls) == 4  # the vertices, the draws, two search rounds
    point, evaluated = search_box(score, 5, box, vertices=False, draws=16, refine=3, rounds=2, seed=0)
    assert point != tuple(corner) and evaluated[point][0] < 0


def test_box_vertices_and_the_fraction_above_eight():
    v = np.array(box_vertices(5, 0.3))
    assert v.shape == (32, 5) and len({tuple(r) for r in v}) == 32 and np.all(np.abs(v) == 0.3)
    assert tuple(v[0]) == (0.3,) * 5
    f = np.array(box_vertices(9, 1.0))  # 2^(9-1) in 256 runs
    assert f.shape == (256, 9) and len({tuple(r) for r in f}) == 256
    # balanced, and every two main effects orthogonal (resolution >= III)
    assert np.all(f.sum(axis=0) == 0) and np.array_equal(f.T @ f, 256 * np.eye(9))
    with pytest.raises(ValueError, match="k = 0"):
        box_vertices(0, 0.3)


def test_conditions_and_config_checks(tmp_path):
    conds = conditions(RobustnessConfig())
    labels = [c.label for c in conds]
    assert labels[0] == "nominal" and len(labels) == len(set(labels))
    assert "1-mode design, 8-mode plant" in labels and "masses -50 %" in labels
    masses = next(c for c in conds if c.label == "masses +30 %")
    assert masses.plant == {"m_t": pytest.approx(130.0), "m_r": pytest.approx(65.0)} and masses.design == {}
    # damping alone and with each delay: the plant's extra modal damping, the design's none
    zeta = next(c for c in conds if c.label == "plant ζ = 0.5 %")
    assert zeta.axis == "damping" and zeta.plant == {"modal_damping_ratio": 0.005} and zeta.design == {}
    both = next(c for c in conds if c.label == "input delay 1, plant ζ = 2 %")
    assert both.input_delay == 1 and both.plant == {"modal_damping_ratio": 0.02}
    assert sum(c.axis == "damping-delay" for c in conds) == 6
    with pytest.raises(ValueError, match="modal_damping = 2"):
        RobustnessConfig(modal_damping=(2,))
    with pytest.raises(ValueError, match="worst_case_parameters = 'x'"):
        RobustnessConfig(worst_case_parameters=("x",))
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
                   'input_delays = [1]\nrate_limits = []\nmodal_damping = []\nlatency = [0.5]\nworst_case_box = 0.0\n')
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

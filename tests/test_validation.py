"""The model-validation tables (studies.analysis.validation) and their pages (studies.report.pages).

Each check is asserted on the DataFrame the docs render, against a closed form, an
independent computation or an invariant; none needs the site to be built.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ocp_crane import CraneParams
from studies.analysis import validation
from studies.analysis import to_markdown
from studies.report import pages


@pytest.fixture(scope="module")
def params():
    return CraneParams()


def test_clamped_frequencies_match_the_closed_form(params):
    df = validation.clamped_frequencies(params)
    assert list(df["medium"].unique()) == ["in water", "in vacuum"]
    assert len(df) == 2 * params.n_modes
    # independent: the first cantilever root 1.8751040687 (1 + cos x cosh x = 0) and m_e by hand
    m = params.mass_per_length
    m_e = m + params.added_mass_per_length
    f1 = 1.8751040687119611**2 / (2 * math.pi * params.L**2) * math.sqrt(params.EI / m_e)
    water1 = df[(df["medium"] == "in water") & (df["mode"] == 1)].iloc[0]
    assert water1["closed_form"] == pytest.approx(f1, rel=1e-9)
    assert water1["model"] == pytest.approx(f1, rel=1e-9)
    assert (df["rel_diff"] < 1e-10).all()
    # in vacuum the beam is lighter by the added mass: every frequency higher by sqrt(m_e / m)
    water = df[df["medium"] == "in water"]["model"].to_numpy()
    vacuum = df[df["medium"] == "in vacuum"]["model"].to_numpy()
    np.testing.assert_allclose(vacuum / water, math.sqrt(m_e / m), rtol=1e-9)


def test_a_free_trolley_raises_every_frequency_and_the_variants_differ(params):
    df = validation.variant_frequencies(params)
    assert list(df["mode"]) == list(range(1, params.n_modes + 1))
    assert (df["faithful_free"] > df["held"]).all()
    assert (df["consistent_free"] > df["faithful_free"]).all()  # added mass on the trolley row
    # the held column is the clamped table's in-water model column
    clamped = validation.clamped_frequencies(params)
    np.testing.assert_array_equal(df["held"], clamped[clamped["medium"] == "in water"]["model"])


def test_mode_convergence_is_monotone_for_the_symmetric_variant(params):
    df = validation.mode_convergence(params, n_modes=(1, 2, 4, 8), n_ref=10)
    for variant in validation.VARIANTS:
        sub = df[df["variant"] == variant]
        assert list(sub["n_modes"]) == [1, 2, 4, 8]
        assert np.isnan(sub["rel_diff_f2"].iloc[0]) and sub["rel_diff_f2"].iloc[1:].notna().all()
        assert (np.diff(sub["rel_diff_f1"]) < 0).all()  # converges
    consistent = df[df["variant"] == "consistent"]["f1"].to_numpy()
    assert (np.diff(consistent) <= 0).all()  # Rayleigh-Ritz: an upper bound that only falls


def test_step_convergence_shows_fourth_order(params):
    df = validation.step_convergence(params)
    for method in ("etdrk4", "rk4"):
        sub = df[df["integrator"] == method]
        assert sub["automatic"].sum() == 1
        assert (np.diff(sub["max_error"]) < 0).all()  # a smaller substep is more accurate
        assert np.isnan(sub["observed_order"].iloc[0])
        orders = sub["observed_order"].iloc[1:]
        assert ((orders > 3.3) & (orders < 4.7)).all(), orders  # both are fourth-order methods
    etdrk4 = df[df["integrator"] == "etdrk4"]["observed_order"]
    assert etdrk4.iloc[-1] == pytest.approx(4.0, abs=0.2)  # ETDRK4's order in the asymptotic range
    assert (df[df["integrator"] == "rk4"]["h_omega_max"] <= 2.5).all()  # RK4's stability limit
    np.testing.assert_allclose(df["h"] * df["substeps"], 0.1, rtol=1e-12)


def test_energy_check_faithful_keeps_momentum_consistent_is_passive(params):
    df = validation.energy_check(params).set_index("variant")
    # the same energy function and state: the same E(0), half the consistent momentum at 1 m/s
    assert df.loc["faithful", "E0"] == df.loc["consistent", "E0"]
    assert df.loc["consistent", "E0"] == pytest.approx(0.5 * df.loc["consistent", "P0"], rel=1e-12)
    # at 1 m/s with the load moving rigidly: the faithful trolley row carries trolley and load,
    # the consistent one also the entrained water m_a L
    assert df.loc["faithful", "P0"] == pytest.approx(params.m_t + params.m_r, rel=1e-12)
    assert df.loc["consistent", "P0"] == pytest.approx(
        params.m_t + params.m_r + params.added_mass_per_length * params.L, rel=1e-12)
    assert abs(df.loc["faithful", "dP"]) < 1e-9 * df.loc["faithful", "P0"]
    assert df.loc["faithful", "max_rise"] > 0  # as printed, the energy can rise
    assert df.loc["consistent", "max_rise"] <= 0 and df.loc["consistent", "dE"] < 0
    assert df.loc["consistent", "dP"] < 0


def test_sign_convention_printed_diverges_or_saturates():
    df = validation.sign_convention_check(("none-v1",)).set_index("convention")
    assert df.loc["spec", "ok"] and df.loc["spec", "final_abs_error"] < 0.05
    assert df.loc["spec", "mse"] < 1.0
    assert df.loc["printed", "saturation_fraction"] > 0.5
    assert df.loc["printed", "mse"] > 100 * df.loc["spec", "mse"]
    text = pages.sign_convention_page(df.reset_index())
    assert "`printed`" in text and "fraction clipped" in text


def test_validation_page_renders_every_table(params):
    text = pages.validation_page(params)
    headings = [line for line in text.splitlines() if line.startswith("### ")]
    assert len(headings) == 5, headings
    assert text.count("\n\n| ") == 5  # one table per section
    assert f"{validation.clamped_frequencies(params)['closed_form'].iloc[0]:.5g}" in text
    assert "Provenance" in text and "numpy" in text


def test_to_markdown_formats_and_a_one_character_numeric_column():
    import pandas as pd

    df = pd.DataFrame({"N": [1, 2], "err": [1.5e-7, math.nan]})
    text = to_markdown(df, formats={"err": "{:.1e}"})
    rule = text.splitlines()[1]
    assert rule.split("|")[1].strip() == "-:"  # a hyphen besides the colon: a valid delimiter
    assert "1.5e-07" in text and "—" in text


def test_definition_and_gains_tables():
    from controllers import CONTROLLER_NAMES
    from studies.experiment import SCENARIOS
    from studies.metrics import METRICS

    assert len(pages.scenario_table()) == len(SCENARIOS)
    metrics = pages.metric_table()
    assert len(metrics) == len(METRICS)
    assert metrics["definition and window (the function's docstring)"].str.len().min() > 10
    pid = pages.gains_table("pid", {"Kp": 150.0}).set_index("gain")
    assert pid.loc["Kp", "value"] == "150" and "[N/m]" in pid.loc["Kp", "meaning"]
    page = pages.gains_page()
    assert all(f"### `{name}`" in page for name in CONTROLLER_NAMES)
    with pytest.raises(ValueError):
        pages.gains_table("pid", {"Kp": -1.0})

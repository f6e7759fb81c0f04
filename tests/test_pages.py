"""The Results pages (studies.report.pages) rendered from a small CampaignResult, without Sphinx."""

from __future__ import annotations

import pytest

from studies.analysis import run_campaign
from studies.experiment import parse_study_file
from studies.report import pages

STUDY = {
    "study": {"name": "pages-test", "seed": 3, "draws": 4, "scenarios": ["none"], "duration": 3.0,
              "metrics": ["mse", "control_energy"]},
    "parameters": {"C_d": {"low": 0.6, "high": 1.0}},
    "controllers": [{"name": "pid"}, {"name": "lqr"}, {"name": "pid", "label": "pid-soft", "gains": {"Kp": 200.0}}],
    "statistics": {"baseline": "pid", "resamples": 199, "claims": [
        {"name": "lqr halves the MSE", "metric": "mse", "controller": "lqr", "baseline": "pid",
         "min_reduction": 0.5}]},
}


@pytest.fixture(scope="module")
def study_and_result():
    study = parse_study_file(STUDY, source="pages-test.toml")
    return study, run_campaign(study.campaign, statistics=study.statistics)


def _table_rows(text: str, first_cell: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()
            if line.startswith("| ") and line.split("|")[1].strip() == first_cell]


def test_campaign_page_has_every_comparison_and_claim(study_and_result):
    study, result = study_and_result
    text = pages.campaign_page(result, source="pages-test.toml")
    assert text.startswith("# Parameter-uncertainty campaign `pages-test`")
    head, _, effects = text.partition("## Effects, every pair kept")
    rows = _table_rows(head, "`none`")
    # the effects table: every pair of every comparison, with a margin verdict
    assert len(_table_rows(effects.split("## Claims")[0], "`none`")) == len(result.effects) == 4
    comparisons = result.comparisons
    assert len(comparisons) == 2 * 2  # (lqr, pid-soft) x 2 metrics
    assert len([r for r in rows if r[1] in ("mse", "control_energy")]) == len(comparisons)
    claims = _table_rows(text, "lqr halves the MSE")
    assert len(claims) == 1 and claims[0][-1] == result.claims["verdict"].iloc[0]
    assert study.campaign.config_hash[:12] in text and "C_d ∈ [0.6, 1]" in text
    assert "## Figures" not in text  # none given


def test_comparison_page_lists_runs_and_gains(study_and_result):
    study, result = study_and_result
    text = pages.comparison_page(result, figures={"none": "figures/none.png"})
    for label in study.campaign.labels:
        [row] = _table_rows(text, label)
        assert row[1] == "4/4"  # runs ok
    assert "- `pid-soft`: Kp = 200" in text and "- `pid`: Kp = 450" in text
    assert ":::{figure} figures/none.png" in text
    assert "Runs that did not finish" not in text
    seeds = ", ".join(map(str, study.campaign.run_seeds("none")))
    assert f"- **run seeds**: none: {seeds}" in text


def test_provenance_block_names_code_and_versions(study_and_result):
    _, result = study_and_result
    block = pages.provenance_block({"what": "x"}, result.provenance)
    assert block.startswith(":::{admonition} Provenance") and block.rstrip().endswith(":::")
    assert f"- **code**: {result.provenance['code_version']}" in block and "numpy " in block

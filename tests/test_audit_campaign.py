"""The audit is one computation (run_audit): a paired campaign, the same verdicts in the CLI and
the docs, the printed-sign runaway shown as invalid."""

import json
import sys
from pathlib import Path

import pytest

from studies.analysis import audit as A
from studies.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "docs" / "_ext"))


@pytest.fixture(scope="module")
def report():
    from helpers import seed_floor_cache

    seed_floor_cache()  # the none-v1 floor from the fixture (validated on read), not a 15 s solve
    return A.run_audit("none-v1", draws=4)


def rows_by_id(rows):
    return {r.id: r for r in rows}


def test_campaign_verdicts_and_the_printed_law_is_invalid(report):
    rows = rows_by_id(report.claims)
    assert report.campaign["draws"] == 4 and set(report.result.runs["draw"]) == {0, 1, 2, 3}
    # the MSE order claim: proposed and PID are within a few per mille on none-v1, so with the
    # 5 % margin it is "equivalent", i.e. it does not hold; the basis shows the campaign interval
    row = rows["claim.mse_lowest_vs_pid"]
    assert "CI over 4 paired plants" in row.basis and "margin ±5 %" in row.basis
    assert row.verdict == A.DOES_NOT_HOLD and "equivalent" in row.basis
    printed = rows["claim.printed_law_converges"]
    assert printed.verdict == A.DOES_NOT_HOLD and "left the envelope" in printed.basis
    assert report.campaign["invalid_runs"] == 4
    runs = report.result.runs
    assert (runs[runs.controller == A.PRINTED_SIGN]["outcome"] == "invalid").all()
    # the reachability check uses the plant's MSE floor
    floor = rows_by_id(report.consistency)["check.min_mse.pid"]
    assert floor.ours == pytest.approx(0.05228, rel=1e-3) and floor.verdict == A.DOES_NOT_HOLD


def test_cli_and_docs_give_the_same_audit(report, capsys, tmp_path):
    from studies.report import pages

    assert main(["audit", "--scenario", "none", "--draws", "4", "--json"]) == 0
    cli = {r["id"]: r for r in json.loads(capsys.readouterr().out)}
    text = pages.audit_page(A.run_audit("none-v1", draws=4))  # what the docs' audit page renders
    for rid, r in rows_by_id(report.claims + report.consistency).items():
        assert cli[rid]["verdict"] == r.verdict, rid
        line = next(ln for ln in text.splitlines() if ln.startswith(f"| {rid} "))
        assert f"| {r.verdict} " in line, rid

"""`crane compare`, `crane simulate`, `crane audit`: end to end, help, bad arguments."""

import pandas as pd
import pytest

from studies.cli import build_parser, main
from studies.cli.common import display_label
from studies.cli.compare import QUICK_SCENARIOS
from controllers import controller_names


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """`crane compare --quick` once for the module: (output folder, stdout)."""
    out = tmp_path_factory.mktemp("compare")
    capture = pytest.MonkeyPatch()
    import io
    import sys

    buf = io.StringIO()
    capture.setattr(sys, "stdout", buf)
    try:
        rc = main(["compare", "--quick", "--out", str(out), "--no-progress"])
    finally:
        capture.undo()
    assert rc == 0
    return out, buf.getvalue()


def test_compare_quick_writes_its_tables_and_figures(quick):
    out, text = quick
    for name in ("comparison.md", "comparison.csv", "comparison.tex", "summary.csv",
                 "study/runs.csv", "study/provenance.json"):
        assert (out / name).is_file(), name
    for sc in QUICK_SCENARIOS:
        png = out / "figures" / f"{sc}.png"
        assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the shipped controllers only: an installed plug-in does not join unless asked for
    # (a controller that previews the reference is marked: "lq-preview (preview)")
    expected = [display_label(c) for c in controller_names(ablations=False, plugins=False) if c != "nmpc"]
    table = pd.read_csv(out / "comparison.csv")
    assert len(table) == len(expected) * len(QUICK_SCENARIOS)
    assert list(dict.fromkeys(table["controller"])) == expected
    runs = pd.read_csv(out / "study" / "runs.csv")
    assert (runs["status"] == "ok").all()
    # what was printed is the Markdown table that was written
    assert (out / "comparison.md").read_text() in text
    assert "\\begin{tabular}" in (out / "comparison.tex").read_text()


def test_simulate_prints_metrics_and_plots(tmp_path, capsys):
    png = tmp_path / "run.png"
    assert main(["simulate", "--controller", "pid", "--scenario", "low", "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert "pid on low-v1" in text and "MSE [m²]" in text and png.is_file()


def test_audit_prints_computed_verdicts(capsys):
    from helpers import seed_floor_cache

    seed_floor_cache()  # the none-v1 MSE floor from the fixture, validated on read (no 15 s solve)
    assert main(["audit", "--scenario", "none", "--draws", "4"]) == 0
    text = capsys.readouterr().out
    assert "none-v1" in text and "check.min_time.lqr" in text
    # the printed sign e1 = x_d - x was run and found destabilising (docs/decisions.md#sign-convention)
    assert "| claim.printed_law_converges" in text and "proposed-printed" in text
    line = next(ln for ln in text.splitlines() if ln.startswith("| claim.printed_law_converges"))
    assert "does not hold" in line
    assert "does not hold" in text and "holds" in text


@pytest.mark.parametrize("argv,needle", [
    (["compare", "--controllers", "pid", "fuzzy"], "argument --controllers: unknown controller 'fuzzy': allowed are"),
    (["compare", "--scenarios", "storm"], "argument --scenarios: unknown scenario 'storm': allowed are"),
    (["compare", "--seeds", "0"], "argument --seeds: '0' is not allowed: must be an integer in [1, 10000]"),
    (["compare", "--entry", "keel"], "argument --entry: invalid choice: 'keel'"),
    (["simulate", "--controller", "pid"], "the following arguments are required: --scenario"),
    (["audit", "--value-rtol", "-1"], "argument --value-rtol: '-1' is not allowed"),
])
def test_bad_arguments_give_one_line(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("command", ["compare", "simulate", "audit"])
def test_help_explains_every_option(command):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    text = sub.format_help()
    for action in sub._actions:
        for opt in action.option_strings:
            assert opt in text
        if action.option_strings and action.dest != "help":
            assert action.help and len(action.help) > 10, action.option_strings


@pytest.mark.parametrize("command", [["compare", "--quick"], ["simulate", "--controller", "pid", "--scenario", "low"],
                                     ["audit"]])
def test_unwritable_out_is_one_line_before_any_run(tmp_path, capsys, command):
    import time

    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    for out in ("/dev/null", str(blocker), str(blocker / "below")):
        start = time.perf_counter()
        assert main(command + ["--out", out]) == 2
        assert time.perf_counter() - start < 2.0  # nothing was simulated
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and out in err and "--out" in err, err

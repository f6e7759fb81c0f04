"""A controller that previews the reference is marked wherever its results are shown: crane study's
header, comparison lines and figures, the docs' comparison page (issue 29: "NMPC's preview marked
wherever its results appear"; crane compare's tables are tests/test_cli.py's)."""

import pandas as pd

from studies.cli.common import preview_labels, preview_note, relabel

STUDY = """
[study]
name = "marked"
seed = 5
draws = 2
scenarios = ["none"]
duration = 1.0
output = "out"
metrics = ["mse"]
{information}

[[controllers]]
name = "pid"

[[controllers]]
name = "lq-preview"

[executor]
kind = "serial"

[statistics]
resamples = 100
"""


def test_preview_labels_mark_the_controllers_that_preview_and_sample_by_sample_say_so():
    names = ["pid", "nmpc", "lq-preview"]
    assert preview_labels(names) == {"pid": "pid", "nmpc": "nmpc (preview)", "lq-preview": "lq-preview (preview)"}
    # sample by sample, a controller that could preview is held to the current sample: its label says so
    assert preview_labels(names, "sample") == {"pid": "pid", "nmpc": "nmpc (sample)", "lq-preview": "lq-preview (sample)"}
    assert preview_note(preview_labels(names, "sample")) is None
    assert preview_note(preview_labels(names)).startswith("  nmpc (preview), lq-preview (preview): sees the reference")
    table = pd.DataFrame({"controller": ["nmpc", "pid"], "baseline": ["pid", "pid"], "x": [1.0, 2.0]})
    shown = relabel(table, preview_labels(names))
    assert list(shown["controller"]) == ["nmpc (preview)", "pid"] and list(shown["baseline"]) == ["pid", "pid"]
    assert list(table["controller"]) == ["nmpc", "pid"]  # the stored table keeps its labels
    assert relabel(None, {}) is None


def test_crane_study_marks_the_previewing_controller_in_its_header_lines_and_figures(tmp_path, capsys, monkeypatch):
    import studies.report.campaign_figures as cf
    from studies.cli import main

    drawn = []
    monkeypatch.setattr(cf, "save_figures", lambda result, folder, **k: drawn.append(k.get("labels")) or [])
    (tmp_path / "s.toml").write_text(STUDY.format(information=""))
    assert main(["study", str(tmp_path / "s.toml"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "  lq-preview (preview): sees the reference over its prediction horizon" in out, out
    assert any("lq-preview (preview) / pid" in line for line in out.splitlines() if "mse" in line), out
    assert drawn == [{"pid": "pid", "lq-preview": "lq-preview (preview)"}]
    # the stored runs keep the plain label (a resumed or verified folder matches its plan)
    assert set(pd.read_csv(tmp_path / "out" / "runs.csv")["controller"]) == {"pid", "lq-preview"}


def test_campaign_figures_draw_the_marked_names(tmp_path, monkeypatch):
    from types import SimpleNamespace

    import studies.report.campaign_figures as cf

    runs = pd.DataFrame({"scenario": "none-v1", "controller": ["pid", "lq-preview"] * 2, "draw": [0, 0, 1, 1],
                         "outcome": "ok", "status": "ok", "mse": [1.0, 0.9, 1.1, 0.95]})
    comparisons = pd.DataFrame({"scenario": ["none-v1"], "metric": ["mse"], "controller": ["lq-preview"],
                                "baseline": ["pid"], "ratio": [0.9], "ratio_low": [0.85], "ratio_high": [0.95]})
    seen = []
    monkeypatch.setattr(cf, "distribution_figure", lambda r, *a, **k: seen.append(set(r["controller"]))
                        or cf._pyplot().figure())
    monkeypatch.setattr(cf, "comparison_figure", lambda c, **k: seen.append(set(c["controller"]) | set(c["baseline"]))
                        or cf._pyplot().figure())
    result = SimpleNamespace(runs=runs, comparisons=comparisons, metrics=["mse"])
    assert len(cf.save_figures(result, tmp_path, labels={"lq-preview": "lq-preview (preview)"})) == 2
    assert seen == [{"pid", "lq-preview (preview)"}, {"pid", "lq-preview (preview)"}]
    assert set(runs["controller"]) == {"pid", "lq-preview"}  # the result itself is not changed


def test_sample_by_sample_nothing_is_marked(tmp_path, capsys):
    from studies.cli import main

    (tmp_path / "s.toml").write_text(STUDY.format(information='information = "sample"'))
    assert main(["study", str(tmp_path / "s.toml"), "--check"]) == 0
    out = capsys.readouterr().out
    assert "(preview)" not in out, out


def test_the_docs_comparison_page_marks_it_in_its_tables_and_captions():
    from studies import Campaign, ControllerSpec, run_campaign
    from studies.report import pages

    c = Campaign(name="m", controllers=(ControllerSpec("pid"), ControllerSpec("lq-preview")), scenarios=("none",),
                 draws=1, duration=1.0, metrics=("mse",))
    result = run_campaign(c)
    text = pages.comparison_page(result, figures={"none": "f.png"}, labels=preview_labels(c.controllers))
    rows = [line.split("|")[1].strip() for line in text.splitlines() if line.startswith("| ") and "1/1" in line]
    assert rows == ["pid", "lq-preview (preview)"], text
    assert "controllers overlaid; lq-preview (preview) previews the reference." in text
    assert "(preview)" not in pages.comparison_page(result, figures={"none": "f.png"})

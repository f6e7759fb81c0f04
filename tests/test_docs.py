"""The documentation: the site builds (fast profile, warnings as errors; the ``docs`` marker: ``.ci/run``
runs these after the default suite, ``pytest -m docs``), its results change
with the study files, every docstring example runs, every public object is documented.
"""

from __future__ import annotations

import dataclasses
import doctest
import importlib
import inspect
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
sys.path.insert(0, str(DOCS / "_ext"))

import crane_docs  # noqa: E402

from studies.experiment import load_study_file  # noqa: E402
from studies.report.api_pages import PUBLIC_PACKAGES, public_modules  # noqa: E402

MODULES = [m for pkg in PUBLIC_PACKAGES for m in public_modules(pkg)]
DOCTEST_FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


# -- 1. the site builds with the documented command, no warnings --------------------------
@pytest.fixture(scope="module")
def site_build(tmp_path_factory):
    import contextlib
    import io

    from studies.cli import main

    out = tmp_path_factory.mktemp("site")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = main(["docs", "--profile", "fast", "--out", str(out)])  # the documented command
    return status, out, err.getvalue()


@pytest.fixture(scope="module")
def site(site_build):
    return site_build[:2]


@pytest.mark.docs
def test_site_builds_without_warnings(site):
    from studies.cli.docs import WARNINGS_FILE

    status, out = site
    warnings = (out / WARNINGS_FILE).read_text()
    assert status == 0 and not warnings.strip(), f"the site build reported:\n{warnings}"
    for page in ("index", "getting_started", "model", "controllers", "scenarios_metrics", "results",
                 "_generated/comparison", "api/index", "api/ocp_crane.model"):
        assert (out / f"{page}.html").is_file(), page


@pytest.mark.docs
def test_results_page_has_tables_figures_and_provenance(site):
    _, out = site
    html = (out / "_generated" / "comparison.html").read_text()
    c = load_study_file(DOCS / crane_docs.PROFILES["fast"][0]).campaign
    assert c.config_hash[:12] in html
    assert html.count("<table") >= len(c.scenarios)
    for sc in c.scenarios:
        img = out / "_images" / f"{sc}.png"
        assert img.is_file() and img.stat().st_size > 10_000, img
        assert f'src="../_images/{sc}.png"' in html
    for ctrl in c.labels:
        assert re.search(rf"<td[^>]*><p>{ctrl}</p></td>", html), ctrl
    assert "Provenance" in html and "numpy " in html and "casadi " in html
    audit = (out / "_generated" / "audit.html").read_text()
    assert "does not hold" in audit and crane_docs.AUDIT_SCENARIO in audit
    campaign = (out / "_generated" / "campaign.html").read_text()
    assert "Paired comparisons" in campaign and "CI" in campaign and "<img" in campaign
    frontier = (out / "_generated" / "frontier.html").read_text()
    from studies.analysis.frontier_distances import frontier_cases

    for name in frontier_cases():  # per scenario: its frontier figure and whether it discriminates
        assert f'src="../_images/frontier_{name}.png"' in frontier, name
    assert "does not discriminate" in frontier and "discriminates" in frontier
    learned = (out / "_generated" / "learned.html").read_text()
    from studies.interop.training import load_train_file

    tf = load_train_file(DOCS / crane_docs.TRAINING["fast"])
    assert tf.config_hash[:12] in learned and "learning_curve.png" in learned and "not in its training" in learned
    rows = re.findall(rf"<td[^>]*><p>{re.escape(tf.settings.name)}</p></td>", learned)
    assert len(rows) >= len(tf.tuning.heldout.scenarios) + 1  # the held-out rows and the frontier row
    assert "Distance to the hindsight frontier" in learned


@pytest.mark.docs
def test_model_page_shows_the_validation_tables(site):
    # The numbers are checked on the DataFrames (tests/test_validation.py); here, that the
    # built page shows them.
    from studies.analysis import clamped_frequencies, energy_check

    _, out = site
    html = (out / "model.html").read_text()
    clamped = clamped_frequencies()
    assert "in water" in html and f"{clamped['closed_form'].iloc[0]:.5g}" in html
    assert f"{energy_check()['dE'].iloc[1]:+.4g}" in html  # the consistent variant's energy loss


@pytest.mark.docs
def test_the_build_reports_its_stages(site_build):
    """Progress while the results pages compute and the worked example runs: never minutes of silence."""
    _, _, err = site_build
    for page in ("results/comparison", "results/audit", "results/campaign", "results/fair", "results/frontier",
                 "results/learned"):
        assert f"crane docs: {page}: " in err and re.search(rf"crane docs: {page}: done in [0-9.]+ s", err), page
    assert "crane docs: running the cells of interop" in err and re.search(r"interop: 7 cells in", err)


def test_a_tuning_page_reports_each_finished_study_not_each_trial(capsys):
    """The fair comparison's tuning (two minutes in CI) is not silent, and prints one line per study."""
    say = crane_docs.study_done("results/fair")
    for line in ("pid seed 0 trial 5/6: objective 0.07, best 0.06 (trial 2)",
                 "pid mo seed 1 trial 6/6: objective 0.07, best 0.06 (trial 2)",
                 "lqr seed 0 trial 16/60: objective 0.1", "judging on the held-out draws"):
        say(line)
    assert capsys.readouterr().err.splitlines() == [
        "crane docs: results/fair: pid mo seed 1 trial 6/6: objective 0.07, best 0.06 (trial 2)",
        "crane docs: results/fair: judging on the held-out draws"]


def test_sphinx_reading_and_writing_report_each_page(tmp_path):
    """`crane docs` runs Sphinx quietly: its reading (one line per page) and writing still say what they do."""
    import subprocess

    src = tmp_path / "src"
    src.mkdir()
    (src / "conf.py").write_text("import sys\nsys.path.insert(0, %r)\nextensions = ['myst_parser', 'crane_docs']\n"
                                 "crane_docs_generated = 1\n" % str(DOCS / "_ext"))
    (src / "index.md").write_text("# Tiny\n\n```{toctree}\nother\n```\n")
    (src / "other.md").write_text("# Other\n\nText.\n")
    done = subprocess.run([sys.executable, "-m", "sphinx", "-q", "-W", "-b", "html", str(src), str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stderr.splitlines() if ln.startswith("crane docs: ")]
    assert lines[:3] == ["crane docs: reading 2 page(s) ...", "crane docs: read index (1/2)",
                         "crane docs: read other (2/2)"], done.stderr
    assert lines[3] == "crane docs: writing the html pages ..." and re.fullmatch(
        r"crane docs: pages written in [0-9.]+ s", lines[4]) and len(lines) == 5, done.stderr


def _tiny_site(tmp_path, cell: str, timeout: int):
    src = tmp_path / "src"
    src.mkdir()
    (src / "conf.py").write_text(
        "import sys\nsys.path.insert(0, %r)\nextensions = ['myst_parser', 'crane_cells']\n"
        "crane_cell_timeout = %d\n" % (str(DOCS / "_ext"), timeout))
    (src / "index.md").write_text(f"# Tiny\n\n```{{crane-cell}}\nx = 6 * 7\nx\n```\n\n```{{crane-cell}}\n{cell}\n```\n")
    return src


def test_a_cell_that_never_ends_fails_in_one_line_within_its_timeout(tmp_path):
    """What a kernel that never starts did (a 10-minute silent hang): now a timeout, one line, the page named."""
    import subprocess
    import time

    src = _tiny_site(tmp_path, "import time\ntime.sleep(3600)", timeout=2)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "sphinx", "-q", "-W", "-b", "html", str(src), str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode != 0 and time.perf_counter() - start < 120
    lines = [ln for ln in done.stderr.splitlines() if "crane docs:" in ln and "timed out" in ln]
    assert len(lines) == 1 and "index, cell 2" in lines[0] and "timed out after 2 s" in lines[0], done.stderr


def test_cells_share_a_namespace_and_show_values(tmp_path):
    import subprocess

    src = _tiny_site(tmp_path, "print('the answer is', x)", timeout=60)
    done = subprocess.run([sys.executable, "-m", "sphinx", "-q", "-W", "-b", "html", str(src), str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    html = (tmp_path / "out" / "index.html").read_text()
    assert "42" in html and "the answer is 42" in html


# -- 2. a gain in the study file changes the numbers -----------------------------------------
def test_results_page_follows_the_gain_in_the_study_file(tmp_path):
    from studies.report import comparison_page
    from studies.analysis import run_campaign

    base = ('[study]\nname = "gain-test"\nseed = 7\ndraws = 1\nscenarios = ["low-v1"]\n'
            'metrics = ["mse", "settling_time"]\n[[controllers]]\nname = "pid"\n')
    files = {"a": base, "b": base + "gains = { Kp = 150.0 }\n"}
    campaigns = {}
    for label, text in files.items():
        (tmp_path / f"{label}.toml").write_text(text)
        campaigns[label] = load_study_file(tmp_path / f"{label}.toml").campaign
    assert campaigns["a"].config_hash != campaigns["b"].config_hash
    runs = {k: run_campaign(c).runs for k, c in campaigns.items()}
    again = run_campaign(campaigns["a"]).runs
    assert runs["a"]["mse"].tolist() == again["mse"].tolist()  # same study: same numbers
    assert runs["a"]["mse"].iloc[0] != runs["b"]["mse"].iloc[0]  # one gain changed: the numbers change
    result_b = run_campaign(campaigns["b"])
    page_b = comparison_page(result_b)
    assert "Kp = 150" in page_b and campaigns["b"].config_hash[:12] in page_b


def test_both_profiles_are_ordinary_study_files_without_running_them():
    from studies.experiment import get_scenario

    studies = {p: [load_study_file(DOCS / f) for f in files] for p, files in crane_docs.PROFILES.items()}
    assert set(studies) == {"fast", "full"}
    for comparison, campaign in studies.values():
        assert comparison.campaign.parameters == ()  # the comparison runs the nominal plant
        assert campaign.campaign.parameters and campaign.campaign.draws >= 2
        names = {s.name for s in comparison.campaign.controllers}
        assert crane_docs.AUDIT_SCENARIO in comparison.campaign.scenarios
        assert {"pid", "lqr", "proposed", "hsmc", "nnsmc"} <= names  # the audit reuses these runs
        c = comparison.campaign
        for name in c.scenarios:  # seeded as run_study / crane compare: the same numbers on the page
            assert c.run_seeds(name) == get_scenario(name).run_seeds(c.draws)
    fast, full = studies["fast"][0].campaign, studies["full"][0].campaign
    assert fast.config_hash != full.config_hash and full.n_runs > fast.n_runs


# -- 3. doctests ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", MODULES)
def test_module_doctests(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=DOCTEST_FLAGS, verbose=False, report=True)
    assert result.failed == 0, f"{result.failed} doctest failure(s) in {name}"


def test_doctests_exist_for_the_core_objects():
    finder = doctest.DocTestFinder()
    counted = {name: sum(len(t.examples) for t in finder.find(importlib.import_module(name)))
               for name in ("ocp_crane.params", "ocp_crane.model", "ocp_crane.plant")}
    assert all(n > 0 for n in counted.values()), counted


@pytest.mark.parametrize("page", ["getting_started.md", "controllers.md"])
def test_guide_examples_run(page):
    result = doctest.testfile(str(DOCS / page), module_relative=False, optionflags=DOCTEST_FLAGS,
                              globs={}, report=True)
    assert result.attempted > 5 and result.failed == 0


# -- 4. every public object has a docstring; configuration fields carry units --------------
def _public_objects():
    seen = set()
    for name in MODULES:
        module = importlib.import_module(name)
        names = getattr(module, "__all__", None)
        if names is None:
            names = [n for n, o in vars(module).items() if not n.startswith("_")
                     and (inspect.isclass(o) or inspect.isfunction(o)) and o.__module__ == name]
        for n in names:
            obj = getattr(module, n)
            if not (inspect.isclass(obj) or inspect.isfunction(obj)):
                continue
            key = f"{obj.__module__}.{obj.__qualname__}"
            if key in seen:
                continue
            seen.add(key)
            yield key, obj
            if inspect.isclass(obj):
                for attr, raw in vars(obj).items():
                    if attr.startswith("_"):
                        continue
                    if isinstance(raw, property) or inspect.isfunction(raw) \
                            or isinstance(raw, (classmethod, staticmethod)):
                        yield f"{key}.{attr}", getattr(obj, attr) if not isinstance(raw, property) else raw


def test_every_public_object_has_a_docstring():
    objects = dict(_public_objects())
    assert len(objects) > 100  # the walk really covers the three packages
    missing = [name for name, obj in objects.items() if not (inspect.getdoc(obj) or "").strip()]
    assert not missing, "public objects without a docstring:\n" + "\n".join(missing)


# Configuration dataclasses (SI, frozen) whose float fields must state a unit "[...]".
_CONFIG_CLASS = re.compile(r"(Params|Gains|Weights|Envelope)$")
# Known gaps, to be closed by their owners; the test fails when one is fixed and still listed.
_KNOWN_MISSING_UNITS: dict[str, set[str]] = {}


def _fields_without_units(cls) -> set[str]:
    from numpydoc.docscrape import NumpyDocString

    doc = NumpyDocString(inspect.getdoc(cls) or "")
    described = {}
    for prm in doc["Parameters"] + doc["Attributes"]:
        for n in prm.name.split(","):
            described[n.strip()] = prm.type + " " + " ".join(prm.desc)
    out = set()
    for f in dataclasses.fields(cls):
        if f.type in (float, "float"):
            text = described.get(f.name)
            if text is None or "[" not in text:
                out.add(f.name)
    return out


def test_configuration_fields_state_their_units():
    checked, gaps = 0, {}
    for name, obj in _public_objects():
        if inspect.isclass(obj) and dataclasses.is_dataclass(obj) and _CONFIG_CLASS.search(obj.__name__):
            checked += 1
            missing = _fields_without_units(obj)
            if missing:
                gaps[name] = missing
    assert checked >= 6  # CraneParams, StateEnvelope, PidGains, LqrWeights, HsmcGains, ...
    new = {k: v - _KNOWN_MISSING_UNITS.get(k, set()) for k, v in gaps.items()}
    new = {k: v for k, v in new.items() if v}
    assert not new, f"float fields without a unit [..] in the docstring: {new}"
    fixed = {k: v - gaps.get(k, set()) for k, v in _KNOWN_MISSING_UNITS.items()}
    fixed = {k: v for k, v in fixed.items() if v}
    assert not fixed, f"now documented, remove from _KNOWN_MISSING_UNITS: {fixed}"

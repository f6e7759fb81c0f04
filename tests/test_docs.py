"""The documentation: the site builds (fast profile, warnings as errors), its results change
with the study configuration, every docstring example runs, every public object is documented.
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

MODULES = [m for pkg in crane_docs.PUBLIC_PACKAGES for m in crane_docs.public_modules(pkg)]
DOCTEST_FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


# -- 1. the site builds with the documented command, no warnings --------------------------
@pytest.fixture(scope="module")
def site(tmp_path_factory):
    from studies.cli import main

    out = tmp_path_factory.mktemp("site")
    status = main(["docs", "--profile", "fast", "--out", str(out)])  # the documented command
    return status, out


def test_site_builds_without_warnings(site):
    from studies.cli.docs import WARNINGS_FILE

    status, out = site
    warnings = (out / WARNINGS_FILE).read_text()
    assert status == 0 and not warnings.strip(), f"the site build reported:\n{warnings}"
    for page in ("index", "getting_started", "model", "controllers", "scenarios_metrics", "results",
                 "_generated/comparison", "api/index", "api/ocp_crane.model"):
        assert (out / f"{page}.html").is_file(), page


def test_results_page_has_tables_figures_and_provenance(site):
    _, out = site
    html = (out / "_generated" / "comparison.html").read_text()
    cfg = crane_docs.load_study_config(profile="fast")
    assert cfg.config_hash in html
    assert html.count("<table") >= len(cfg.scenarios)
    for sc in cfg.scenarios:
        img = out / "_images" / f"{sc}.png"
        assert img.is_file() and img.stat().st_size > 10_000, img
        assert f'src="../_images/{sc}.png"' in html
    for ctrl in cfg.controllers:
        assert re.search(rf"<td[^>]*><p>{ctrl}</p></td>", html), ctrl
    assert "Provenance" in html and "numpy " in html and "casadi " in html
    audit = (out / "_generated" / "audit.html").read_text()
    assert "does not hold" in audit and cfg.audit_scenario in audit
    campaign = (out / "_generated" / "campaign.html").read_text()
    assert "Paired comparisons" in campaign and "CI" in campaign and "<img" in campaign


def test_model_page_frequencies_match_the_closed_form(site):
    # The validation table is computed at build time; check it against an independent value.
    import numpy as np

    from ocp_crane import CraneParams, cantilever_roots

    _, out = site
    text = (DOCS / "_generated" / "fragments" / "validation.md").read_text()
    p = CraneParams()
    f1 = cantilever_roots(1)[0] ** 2 / (2 * np.pi * p.L**2) * np.sqrt(p.EI / p.effective_mass_per_length)
    row = re.search(r"\| in water \| 1 \| [0-9.]+ \| ([0-9.]+) \| ([0-9.]+) \|", text)
    assert row is not None
    assert float(row.group(1)) == pytest.approx(f1, rel=1e-4)
    assert float(row.group(2)) == pytest.approx(f1, rel=1e-4)
    assert "in water" in (out / "model.html").read_text()


# -- 2. a gain in the study configuration changes the numbers ------------------------------
def _pid_row(markdown: str) -> list[str]:
    rows = [line for line in markdown.splitlines() if re.match(r"^\|\s*pid\s*\|", line)]
    assert len(rows) == 1, rows
    return [c.strip() for c in rows[0].strip("|").split("|")][2:]  # the metric cells


def test_results_page_follows_the_gain_in_the_configuration(tmp_path):
    base = 'controllers = ["pid"]\n[fast]\nscenarios = ["low-v1"]\nn_seeds = 1\n'
    files = {}
    for label, kp in (("a", None), ("b", 150.0)):
        text = base + (f"[fast.gains.pid]\nKp = {kp}\n" if kp is not None else "")
        files[label] = tmp_path / f"{label}.toml"
        files[label].write_text(text)
    cfg_a = crane_docs.load_study_config(files["a"], "fast")
    cfg_b = crane_docs.load_study_config(files["b"], "fast")
    assert cfg_b.gains == {"pid": {"Kp": 150.0}}
    assert cfg_a.config_hash != cfg_b.config_hash
    page_a = crane_docs.render_comparison(cfg_a, tmp_path / "a")
    page_a2 = crane_docs.render_comparison(cfg_a, tmp_path / "a2")
    page_b = crane_docs.render_comparison(cfg_b, tmp_path / "b")
    assert _pid_row(page_a) == _pid_row(page_a2)  # same configuration: same numbers
    assert _pid_row(page_a) != _pid_row(page_b)  # one gain changed: the numbers change
    mse_a, mse_b = float(_pid_row(page_a)[0]), float(_pid_row(page_b)[0])
    assert mse_a != mse_b
    assert "Kp = 150" in page_b and cfg_b.config_hash in page_b
    assert (tmp_path / "b" / "figures" / "low-v1.png").is_file()


def test_study_configuration_rejects_bad_input(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('controllers = ["pid"]\nscenario = ["low-v1"]\n')
    with pytest.raises(ValueError, match="unknown keys.*scenario"):
        crane_docs.load_study_config(bad, "fast")
    with pytest.raises(ValueError, match="StudyConfig.controllers"):
        crane_docs.StudyConfig(controllers=("pdi",))
    with pytest.raises(ValueError, match="unknown scenario"):
        crane_docs.StudyConfig(scenarios=("stormy-v1",))
    with pytest.raises(ValueError, match="profile"):
        crane_docs.load_study_config(None, "medium")


def test_both_profiles_are_valid_without_running_them():
    from studies.experiment.studyfile import load_study_file

    for profile in ("fast", "full"):
        cfg = crane_docs.load_study_config(profile=profile)
        assert cfg.profile == profile and cfg.campaign_path.is_file()
        study = load_study_file(cfg.campaign_path)  # validates the whole campaign file, runs nothing
        assert study.campaign.draws >= 1
    fast, full = (crane_docs.load_study_config(profile=p) for p in ("fast", "full"))
    assert fast.config_hash != full.config_hash
    assert len(full.scenarios) * full.n_seeds > len(fast.scenarios) * fast.n_seeds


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

"""Study files: a campaign described in TOML, validated whole before anything runs.

``crane study CONFIG.toml`` reads one of these (:func:`load_study_file`). Every key is checked
(spelling, type, range) and every name resolved (controllers and their gains, scenarios,
metrics, parameters); the first problem is one line naming the file, the table, the key,
the value and what is allowed, raised as :class:`StudyFileError` (a ``ValueError``)::

    bad.toml: [study] draws = 0 is not allowed: must be an integer >= 1

A complete file (every table but ``[study]`` and ``[[controllers]]`` is optional)::

    [study]
    name = "paper-uncertainty"       # campaign name
    seed = 2024                      # campaign seed (LHS and every run seed)
    draws = 200                      # uncertain plants per (scenario, controller)
    scenarios = ["random", "low"]    # studies.experiment.scenarios names
    metrics = ["mse", "max_error"]   # studies.metrics names (default: a standard set)
    output = "out/paper"             # output folder, relative to this file
    chunk_size = 50                  # draws per chunk (batch, storage and resume unit)
    duration = 20.0                  # [s], overrides the scenarios' (optional)
    design = "nominal"               # or "drawn": controllers design with the drawn plant
    integrator = "etdrk4"            # plant integrator: etdrk4 (default) or rk4

    [plant]                          # CraneParams overrides of the nominal plant
    n_modes = 4

    [parameters]                     # uncertain parameters, SI units
    C_a = { low = 0.6, high = 1.0 }
    EI = { low = 1.2e6, high = 1.8e6, scale = "log" }

    [[controllers]]
    name = "pid"                     # controllers.make_controller name
    label = "pid"                    # table name (optional, default: name)
    gains = { Kp = 450.0 }           # overrides of the controller's gains (optional)
    # gains_file = "tuned/pid-3f2a....toml"   # or: tuned gains from `crane tune` (relative to this file)
    options = {}                     # keyword options of the controller (optional)

    [executor]
    kind = "local"                   # serial | local | dask
    workers = 2                      # processes / Dask workers (default: the cores)
    address = "tcp://host:8786"      # Dask scheduler (optional; implies kind = "dask")

    [statistics]
    baseline = "pid"                 # controller label every other one is compared with
    confidence = 0.95
    resamples = 9999
    method = "BCa"                   # BCa | percentile | basic
    seed = 0
    claims = "paper"                 # "paper", "none", or a list of claim tables

The campaign itself (what is simulated) is hashed for provenance and resume; the executor,
the output folder and the statistics are not part of that hash, so the same study resumes
in the same folder whichever executor runs it.
"""

from __future__ import annotations

import difflib
import math
import os
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

from ocp_crane import CraneParams

from .campaign import DEFAULT_METRICS, DESIGN_MODES, PLANT_INTEGRATORS, Campaign, check_metrics
from .specs import UNCERTAIN_PARAMETERS, ControllerSpec, ParameterRange, build_gains
from .claims import BOOTSTRAP_METHODS, PAPER_CLAIMS, Claim
from .scenarios import Scenario

__all__ = ["Study", "StudyFileError", "load_study_file", "parse_study_file", "ExecutorSettings",
           "StatisticsSettings", "EXECUTOR_KINDS"]

#: How a study's chunks can be run (:func:`studies.run.executors.make_executor`).
EXECUTOR_KINDS = ("serial", "local", "dask")


class StudyFileError(ValueError):
    """A study file is invalid; the message is one line naming file, key, value and what is allowed."""


@dataclass(frozen=True, kw_only=True)
class ExecutorSettings:
    """Where a study runs (:func:`studies.run.executors.make_executor` arguments)."""

    kind: str = "local"
    workers: int | None = None
    address: str | None = None


@dataclass(frozen=True, kw_only=True)
class StatisticsSettings:
    """How a study's results are compared (:func:`studies.analysis.statistics.compare_controllers`)."""

    baseline: str
    confidence: float = 0.95
    resamples: int = 9999
    method: str = "BCa"
    seed: int = 0
    claims: tuple = ()


@dataclass(frozen=True, kw_only=True)
class Study:
    """A validated study file.

    Attributes
    ----------
    campaign : studies.experiment.campaign.Campaign
        What is simulated.
    output : pathlib.Path
        Output folder.
    executor : ExecutorSettings
    statistics : StatisticsSettings
    source : str
        The file it came from.
    """

    campaign: Campaign
    output: Path
    executor: ExecutorSettings
    statistics: StatisticsSettings
    source: str = ""


# -- the schema ---------------------------------------------------------------------
# key -> (kind, required); kinds: "str", "int", "float", "bool", "list[str]", "table", "any"
_STUDY = {"name": ("str", True), "seed": ("int", True), "draws": ("int", True),
          "scenarios": ("list[str]", True), "metrics": ("list[str]", False), "output": ("str", False),
          "chunk_size": ("int", False), "duration": ("float", False), "design": ("str", False),
          "integrator": ("str", False)}
_CONTROLLER = {"name": ("str", True), "label": ("str", False), "gains": ("table", False),
               "gains_file": ("str", False), "options": ("table", False)}
_RANGE = {"low": ("float", True), "high": ("float", True), "scale": ("str", False)}
_EXECUTOR = {"kind": ("str", False), "workers": ("int", False), "address": ("str", False)}
_STATISTICS = {"baseline": ("str", False), "confidence": ("float", False), "resamples": ("int", False),
               "method": ("str", False), "seed": ("int", False), "claims": ("any", False)}
_CLAIM = {"name": ("str", True), "metric": ("str", True), "controller": ("str", True),
          "baseline": ("str", True), "min_reduction": ("float", True), "source": ("str", False)}
_TOP = {"study": ("table", True), "plant": ("table", False), "parameters": ("table", False),
        "controllers": ("list[table]", True), "executor": ("table", False),
        "statistics": ("table", False)}
_TYPE_WORDS = {"str": "a string", "int": "an integer", "float": "a number", "bool": "true or false",
               "list[str]": "an array of strings", "table": "a table", "list[table]": "an array of tables"}


class _Checker:
    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, message: str):
        raise StudyFileError(f"{self.source}: {where} {message}".replace("  ", " "))

    def keys(self, where: str, table: dict, schema: dict):
        for key in table:
            if key not in schema:
                close = difflib.get_close_matches(key, list(schema), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                self.fail(where, f"unknown key {key!r}{hint}: allowed are {', '.join(schema)}")
        for key, (kind, required) in schema.items():
            if required and key not in table:
                self.fail(where, f"missing key {key!r} ({_TYPE_WORDS.get(kind, 'a value')})")
            if key in table:
                self.type(where, key, table[key], kind)

    def type(self, where, key, value, kind):
        ok = {"str": lambda v: isinstance(v, str),
              "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
              "float": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
              "bool": lambda v: isinstance(v, bool),
              "list[str]": lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
              "table": lambda v: isinstance(v, dict),
              "list[table]": lambda v: isinstance(v, list) and all(isinstance(x, dict) for x in v),
              "any": lambda v: True}[kind](value)
        if not ok:
            self.fail(where, f"{key} = {_show(value)} has the wrong type: expected {_TYPE_WORDS[kind]}")
        if kind == "float" and not math.isfinite(value):
            self.fail(where, f"{key} = {_show(value)} is not allowed: must be finite")

    def value(self, where, key, value, allowed):
        self.fail(where, f"{key} = {_show(value)} is not allowed: {allowed}")


def _show(v) -> str:
    if isinstance(v, str):
        return repr(v).replace("'", '"') if '"' not in v else repr(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v)


def _strip(msg: str) -> str:
    """A ValueError message from a dataclass check, reduced to ``key = value is not allowed: ...``."""
    return str(msg).splitlines()[0]


def load_study_file(path) -> Study:
    """Read and validate a study file.

    Parameters
    ----------
    path : path-like
        A ``.toml`` study file.

    Returns
    -------
    Study

    Raises
    ------
    StudyFileError
        A one-line message for the first problem (unreadable file, TOML syntax, misspelt
        key, wrong type, out-of-range value, unknown name).
    """
    path = Path(path)
    source = path.name
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise StudyFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise StudyFileError(f"{source}: not valid TOML: {_strip(exc)}") from None
    return parse_study_file(doc, source=source, base=path.parent)


def parse_study_file(doc: dict, *, source: str = "<study>", base=".") -> Study:
    """Validate a parsed study document (see the module docstring) into a :class:`Study`.

    Parameters
    ----------
    doc : dict
        As returned by :func:`tomllib.loads`.
    source : str
        Name used in error messages.
    base : path-like
        Folder that a relative ``output`` is resolved against.

    Raises
    ------
    StudyFileError
    """
    ck = _Checker(source)
    ck.keys("top level:", doc, _TOP)
    st = doc["study"]
    ck.keys("[study]", st, _STUDY)

    # [plant]
    plant = dict(doc.get("plant", {}))
    allowed_plant = [f.name for f in fields(CraneParams)]
    for key, value in plant.items():
        if key not in allowed_plant:
            close = difflib.get_close_matches(key, allowed_plant, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            ck.fail("[plant]", f"unknown key {key!r}{hint}: allowed are {', '.join(allowed_plant)}")
    try:
        CraneParams(**plant)
    except ValueError as exc:
        key = next((k for k in plant if f"CraneParams.{k} " in str(exc)), None)
        if key is None:
            ck.fail("[plant]", _strip(exc))
        ck.value("[plant]", key, plant[key], _strip(exc).split("is not allowed: ", 1)[-1])

    # [parameters]
    ranges = []
    for key, spec in doc.get("parameters", {}).items():
        where = f"[parameters.{key}]"
        if key not in UNCERTAIN_PARAMETERS:
            close = difflib.get_close_matches(key, UNCERTAIN_PARAMETERS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            ck.fail("[parameters]", f"unknown parameter {key!r}{hint}: allowed are {', '.join(UNCERTAIN_PARAMETERS)}")
        if not isinstance(spec, dict):
            ck.fail("[parameters]", f"{key} = {_show(spec)} has the wrong type: expected a table "
                                    "{ low = ..., high = ... }")
        ck.keys(where, spec, _RANGE)
        if spec.get("scale", "linear") not in ("linear", "log"):
            ck.value(where, "scale", spec["scale"], "must be one of linear, log")
        if not spec["low"] < spec["high"]:
            ck.value(where, "high", spec["high"], f"must be > low = {spec['low']!r}")
        try:
            ranges.append(ParameterRange(name=key, low=spec["low"], high=spec["high"],
                                         scale=spec.get("scale", "linear")))
        except ValueError as exc:
            ck.fail(where, _strip(exc))

    # [study] values
    if not st["name"].strip():
        ck.value("[study]", "name", st["name"], "must be a non-empty string")
    if "output" in st and not st["output"].strip():
        ck.value("[study]", "output", st["output"], "must name a folder (relative to the study file or absolute)")
    if st["seed"] < 0:
        ck.value("[study]", "seed", st["seed"], "must be an integer >= 0")
    if st["draws"] < 1:
        ck.value("[study]", "draws", st["draws"], "must be an integer >= 1")
    if "chunk_size" in st and st["chunk_size"] < 1:
        ck.value("[study]", "chunk_size", st["chunk_size"], "must be an integer >= 1")
    if "duration" in st and not st["duration"] > 0:
        ck.value("[study]", "duration", st["duration"], "must be a number > 0 [s]")
    design = st.get("design", "nominal")
    if design not in DESIGN_MODES:
        ck.value("[study]", "design", design, f"must be one of {', '.join(DESIGN_MODES)}")
    integrator = st.get("integrator", "etdrk4")
    if integrator not in PLANT_INTEGRATORS:
        ck.value("[study]", "integrator", integrator, f"must be one of {', '.join(PLANT_INTEGRATORS)}")
    if not st["scenarios"]:
        ck.value("[study]", "scenarios", st["scenarios"], "must name at least one scenario")
    if len(set(st["scenarios"])) != len(st["scenarios"]):
        ck.value("[study]", "scenarios", st["scenarios"], "must not repeat a scenario")
    from .scenarios import get_scenario

    for name in st["scenarios"]:
        try:
            sc = get_scenario(name)
        except ValueError as exc:
            ck.value("[study]", "scenarios", name, _strip(exc).split(": ", 1)[-1])
        if "duration" in st:
            n = st["duration"] / sc.dt
            if abs(n - round(n)) > 1e-9 * max(1.0, n):
                ck.value("[study]", "duration", st["duration"], f"must be a whole number of periods dt = {sc.dt}")
    metrics = st.get("metrics", list(DEFAULT_METRICS))
    if not metrics:
        ck.value("[study]", "metrics", metrics, "must name at least one metric")
    for m in metrics:
        try:
            check_metrics([m])
        except ValueError as exc:
            ck.fail("[study]", f"metrics = {_show(m)} {_strip(exc).split(f'{m!r} ', 1)[-1]}")

    # [[controllers]]
    ctrls = doc["controllers"]
    if not ctrls:
        ck.fail("[[controllers]]", "is empty: list at least one controller")
    specs = []
    from controllers import CONTROLLER_NAMES

    for i, c in enumerate(ctrls):
        where = f"[[controllers]] #{i + 1}"
        ck.keys(where, c, _CONTROLLER)
        if c["name"] not in CONTROLLER_NAMES:
            ck.value(where, "name", c["name"], f"must be one of {', '.join(CONTROLLER_NAMES)}")
        label = c.get("label", c["name"])
        where = f"[[controllers]] {label!r}"
        if any(s.label == label for s in specs):
            ck.value(where, "label", label, "must be unique: give each controller entry its own label")
        if "gains_file" in c:  # tuned gains (crane tune), relative to this file
            if "gains" in c:
                ck.fail(where, "gains and gains_file are not allowed together: give one")
            from .gainsfile import load_gains_file

            gpath = Path(c["gains_file"])
            try:
                tuned_name, tuned_gains, _ = load_gains_file(gpath if gpath.is_absolute() else Path(base) / gpath)
            except ValueError as exc:
                ck.fail(where + " gains_file:", _strip(exc))
            if tuned_name != c["name"]:
                ck.value(where, "gains_file", c["gains_file"], f"holds gains of {tuned_name!r}, not {c['name']!r}")
            c = {**c, "gains": tuned_gains}
        try:
            gains = build_gains(c["name"], c.get("gains", {}))
        except (ValueError, TypeError) as exc:
            ck.fail(where + " gains:", _strip(exc))
        spec = ControllerSpec(name=c["name"], label=label, gains=c.get("gains", {}),
                              options=c.get("options", {}))
        try:  # options and gains together: build the controller once on the nominal plant
            spec.build(Scenario(name="check-v1", plant=CraneParams(**plant)))
        except TypeError as exc:
            ck.fail(where + " options:", f"{_strip(exc)} (options = {c.get('options', {})})")
        except ValueError as exc:
            ck.fail(where + ":", _strip(exc))
        del gains
        specs.append(spec)
    labels = [s.label for s in specs]

    # [executor]
    ex = doc.get("executor", {})
    ck.keys("[executor]", ex, _EXECUTOR)
    kind = ex.get("kind", "dask" if ex.get("address") else "local")
    if kind not in EXECUTOR_KINDS:
        ck.value("[executor]", "kind", kind, f"must be one of {', '.join(EXECUTOR_KINDS)}")
    if "workers" in ex and ex["workers"] < 1:
        ck.value("[executor]", "workers", ex["workers"], "must be an integer >= 1")
    if ex.get("address") and kind != "dask":
        ck.value("[executor]", "address", ex["address"], f"needs kind = \"dask\" (kind is {kind!r})")
    executor = ExecutorSettings(kind=kind, workers=ex.get("workers"), address=ex.get("address") or None)

    # [statistics]
    sd = doc.get("statistics", {})
    ck.keys("[statistics]", sd, _STATISTICS)
    baseline = sd.get("baseline", labels[0])
    if baseline not in labels:
        ck.value("[statistics]", "baseline", baseline, f"must be a controller label: {', '.join(labels)}")
    conf = sd.get("confidence", 0.95)
    if not 0 < conf < 1:
        ck.value("[statistics]", "confidence", conf, "must be in (0, 1)")
    if sd.get("resamples", 9999) < 100:
        ck.value("[statistics]", "resamples", sd["resamples"], "must be an integer >= 100")
    if sd.get("method", "BCa") not in BOOTSTRAP_METHODS:
        ck.value("[statistics]", "method", sd["method"], f"must be one of {', '.join(BOOTSTRAP_METHODS)}")
    if sd.get("seed", 0) < 0:
        ck.value("[statistics]", "seed", sd["seed"], "must be an integer >= 0")
    claims_raw = sd.get("claims", "paper")
    if claims_raw == "paper":
        claims = PAPER_CLAIMS
    elif claims_raw == "none":
        claims = ()
    elif isinstance(claims_raw, list) and all(isinstance(x, dict) for x in claims_raw):
        claims = []
        for j, cl in enumerate(claims_raw):
            where = f"[[statistics.claims]] #{j + 1}"
            ck.keys(where, cl, _CLAIM)
            for role in ("controller", "baseline"):
                if cl[role] not in labels:
                    ck.value(where, role, cl[role], f"must be a controller label: {', '.join(labels)}")
            if cl["metric"] not in metrics:
                ck.value(where, "metric", cl["metric"], f"must be a metric of the study: {', '.join(metrics)}")
            try:
                claims.append(Claim(**cl))
            except ValueError as exc:
                ck.fail(where, _strip(exc))
        claims = tuple(claims)
    else:
        ck.value("[statistics]", "claims", claims_raw, 'must be "paper", "none" or an array of claim tables')
    stats = StatisticsSettings(baseline=baseline, confidence=float(conf), resamples=sd.get("resamples", 9999),
                               method=sd.get("method", "BCa"), seed=sd.get("seed", 0), claims=claims)

    try:
        campaign = Campaign(name=st["name"], controllers=tuple(specs), scenarios=tuple(st["scenarios"]),
                            parameters=tuple(ranges), draws=st["draws"], seed=st["seed"], plant=plant,
                            duration=st.get("duration"), design=design, metrics=tuple(metrics),
                            chunk_size=st.get("chunk_size", 50), integrator=integrator)
    except ValueError as exc:  # pragma: no cover - every field was checked above
        ck.fail("[study]", _strip(exc))
    output = Path(st.get("output", f"out/{st['name']}"))
    if not output.is_absolute():
        output = Path(os.path.normpath(Path(base) / output))
    return Study(campaign=campaign, output=output, executor=executor, statistics=stats, source=source)

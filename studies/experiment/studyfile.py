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
    output = "out/paper"             # optional, relative to this file (default results/study/<name>)
    chunk_size = 50                  # draws per chunk (batch, storage and resume unit)
    duration = 20.0                  # [s], overrides the scenarios' (optional)
    design = "nominal"               # or "drawn": controllers design with the drawn plant
    integrator = "etdrk4"            # plant integrator: etdrk4 (default) or rk4
    scenario_seeds = false           # true: run seeds from each scenario's seed (as run_study)
    information = "preview"          # or "sample": no controller sees the future reference

    [plant]                          # CraneParams overrides of the nominal plant
    n_modes = 4

    [reference]                      # replaces every scenario's reference (optional)
    kind = "quintic"                 # step | quintic | switching, then that class's fields
    target = 1.5                     # [m]; step: target, time, start; quintic: start,
    duration = 4.0                   # target, duration, t0; switching: targets, times

    [realism]                        # sampled-data realism of every scenario (optional)
    delay_samples = 1                # samples of computation delay for every controller, in
                                     # [0, 100] (default: each scenario's own: 1 on the
                                     # headline scenarios, 0 on the paper's); in the
                                     # campaign's config hash only when given

    [parameters]                     # uncertain parameters, SI units
    C_a = { low = 0.6, high = 1.0 }
    EI = { low = 1.2e6, high = 1.8e6, scale = "log" }

    [[controllers]]
    name = "pid"                     # controllers.make_controller name (or a plug-in's; a
                                     # "module:Class" path only with allow_import / --allow-import)
    label = "pid"                    # table name (optional, default: name)
    gains = { Kp = 450.0 }           # overrides of the controller's gains (optional)
    # gains_file = "tuned/pid-3f2a....toml"   # or: tuned gains from `crane tune` (relative to this file,
                                     # inside its folder; elsewhere only with crane study --gains-path)
    options = {}                     # keyword options of the controller (optional)

    [executor]
    kind = "local"                   # serial | local | dask
    workers = 2                      # processes / Dask workers (default: the cores)
    address = "tcp://host:8786"      # Dask scheduler (optional; implies kind = "dask"; used
                                     # only with `crane study --trust-address`, see below)

    [statistics]
    baseline = "pid"                 # controller label every other one is compared with
    confidence = 0.95
    resamples = 9999
    method = "BCa"                   # BCa | percentile | basic
    seed = 0
    claims = "paper"                 # "paper", "none", or a list of claim tables
    margin = 0.05                    # practical-equivalence margin on ratios (+-5 %): within it,
                                     # a comparison is "equivalent", not "holds" or "fails"

A Dask scheduler is trusted code: whatever it returns is unpickled in this process, so a
scheduler run by someone else can run anything as you. A study file (which may come from
anyone) may therefore name an executor kind, but its ``address`` is used only when the
person running the command confirms it (``crane study --trust-address``) or gives the
address on the command line (``--address``); otherwise the study is refused before
anything runs. Real clusters should use TLS (``--tls-ca-file``, ``--tls-cert``,
``--tls-key``, or Dask's own ``distributed.comm.tls`` configuration).

Limits (each a one-line error): the file's size, nesting and integers as every TOML file a user
may receive (:data:`studies.experiment.tomlfile.LIMITS`, size and nesting checked before
parsing), ``draws``
at most :data:`studies.experiment.campaign.MAX_DRAWS`, runs of at most
:data:`studies.experiment.scenarios.MAX_PERIODS` periods, ``resamples`` at most
:data:`studies.experiment.MAX_RESAMPLES`, ``workers`` at most
:data:`studies.experiment.settings.MAX_WORKERS`. ``output`` is a relative path that stays inside the
study file's folder (``crane study --output`` chooses any other place); without it a study writes
to ``results/study/<name>`` in the working directory, like every command
(:func:`studies.experiment.settings.default_output`); a ``gains_file`` likewise lies inside the
folder (symbolic links followed: a link out of it is outside), unless the person running the command names that
file or its folder (``crane study --gains-path``); ``name`` is a plain name (letters, digits, ``._+-``).

The campaign itself (what is simulated) is hashed for provenance and resume; the executor,
the output folder and the statistics are not part of that hash, so the same study resumes
in the same folder whichever executor runs it.
"""

from __future__ import annotations

import difflib
import os
import re
from dataclasses import dataclass, fields
from pathlib import Path

from ocp_crane import CraneParams

from .campaign import (DEFAULT_METRICS, DESIGN_MODES, INFORMATION_SETTINGS, MAX_DRAWS, PLANT_INTEGRATORS, Campaign,
                       check_metrics)
from .claims import PAPER_CLAIMS, Claim
from .scenarios import Scenario
from .specs import UNCERTAIN_PARAMETERS, ControllerSpec, ParameterRange, build_gains
from .settings import ExecutorSettings, StatisticsSettings, bootstrap_from_table, default_output, executor_from_table
from .tomlfile import Checker, TomlFileError, as_toml, first_line, read_toml, stays_inside, within

__all__ = ["Study", "StudyFileError", "load_study_file", "parse_study_file"]

#: A campaign name: it names the default output folder ``results/study/<name>``, so no path parts.
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,99}$")


class StudyFileError(TomlFileError):
    """A study file is invalid; the message is one line naming file, key, value and what is allowed."""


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
          "integrator": ("str", False), "scenario_seeds": ("bool", False), "information": ("str", False)}
_CONTROLLER = {"name": ("str", True), "label": ("str", False), "gains": ("table", False),
               "gains_file": ("str", False), "options": ("table", False)}
_RANGE = {"low": ("float", True), "high": ("float", True), "scale": ("str", False)}
_STATISTICS = {"baseline": ("str", False), "confidence": ("float", False), "resamples": ("int", False),
               "method": ("str", False), "seed": ("int", False), "claims": ("any", False),
               "margin": ("float", False)}
_CLAIM = {"name": ("str", True), "metric": ("str", True), "controller": ("str", True),
          "baseline": ("str", True), "min_reduction": ("float", True), "source": ("str", False)}
_REALISM = {"delay_samples": ("int", False)}
_TOP = {"study": ("table", True), "plant": ("table", False), "reference": ("table", False),
        "realism": ("table", False), "parameters": ("table", False),
        "controllers": ("list[table]", True), "executor": ("table", False),
        "statistics": ("table", False)}
def load_study_file(path, *, allow_import: bool = False, gains_paths=()) -> Study:
    """Read and validate a study file.

    Parameters
    ----------
    path : path-like
        A ``.toml`` study file.
    allow_import : bool
        Accept ``module:Class`` controller names, which import and run code the file names
        (off: such a file is refused; the file may come from someone else).
    gains_paths : sequence of path-like
        Gains files, or folders of them, that a ``gains_file`` outside the study file's folder
        may name: given by the person running the command (``crane study --gains-path``), never
        by the file.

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
    doc = read_toml(path, error=StudyFileError, what="a study file is a page of TOML")
    return parse_study_file(doc, source=path.name, base=path.parent, allow_import=allow_import,
                            gains_paths=gains_paths)


def parse_study_file(doc: dict, *, source: str = "<study>", base=".", allow_import: bool = False,
                     gains_paths=()) -> Study:
    """Validate a parsed study document (see the module docstring) into a :class:`Study`.

    Parameters
    ----------
    doc : dict
        As returned by :func:`tomllib.loads`.
    source : str
        Name used in error messages.
    base : path-like
        Folder that a relative ``output`` is resolved against (without ``output``: the working
        directory's ``results/study/<name>``).
    allow_import : bool
        Accept ``module:Class`` controller names (see :func:`load_study_file`).
    gains_paths : sequence of path-like
        See :func:`load_study_file`.

    Raises
    ------
    StudyFileError
    """
    ck = Checker(source, StudyFileError)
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
    for key, value in plant.items():
        ck.plain("[plant]", key, value)
    try:
        CraneParams(**plant)
    except ValueError as exc:
        key = next((k for k in plant if f"CraneParams.{k} " in str(exc)), None)
        if key is None:
            ck.fail("[plant]", first_line(exc))
        ck.value("[plant]", key, plant[key], first_line(exc).split("is not allowed: ", 1)[-1])

    # [reference]
    reference = None
    if "reference" in doc:
        from .references import reference_from_table

        try:
            reference = reference_from_table(doc["reference"])
        except (ValueError, TypeError) as exc:
            ck.fail("[reference]", first_line(exc))

    # [realism]
    realism = doc.get("realism", {})
    ck.keys("[realism]", realism, _REALISM)
    delay_samples = realism.get("delay_samples")
    if delay_samples is not None:
        from .realism import MAX_INPUT_DELAY

        if not 0 <= delay_samples <= MAX_INPUT_DELAY:
            ck.value("[realism]", "delay_samples", delay_samples,
                     f"must be an integer in [0, {MAX_INPUT_DELAY}] (samples of computation delay)")

    # [parameters]
    ranges = []
    for key, spec in doc.get("parameters", {}).items():
        where = f"[parameters.{key}]"
        if key not in UNCERTAIN_PARAMETERS:
            close = difflib.get_close_matches(key, UNCERTAIN_PARAMETERS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            ck.fail("[parameters]", f"unknown parameter {key!r}{hint}: allowed are {', '.join(UNCERTAIN_PARAMETERS)}")
        if not isinstance(spec, dict):
            ck.fail("[parameters]", f"{key} = {as_toml(spec)} has the wrong type: expected a table "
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
            ck.fail(where, first_line(exc))

    # [study] values
    if not st["name"].strip():
        ck.value("[study]", "name", st["name"], "must be a non-empty string")
    if not _NAME.match(st["name"]) or st["name"] in (".", ".."):
        ck.value("[study]", "name", st["name"], "must be a plain name: up to 100 letters, digits and ._+- "
                                                "(it names the output folder)")
    if "output" in st:
        out = st["output"]
        if not out.strip():
            ck.value("[study]", "output", out, "must name a folder relative to the study file")
        if not stays_inside(out):
            ck.value("[study]", "output", out, "must stay inside the study file's folder (a relative path "
                                               "without ..); use crane study --output for another place")
    if st["seed"] < 0:
        ck.value("[study]", "seed", st["seed"], "must be an integer >= 0")
    if not 1 <= st["draws"] <= MAX_DRAWS:
        ck.value("[study]", "draws", st["draws"], f"must be an integer in [1, {MAX_DRAWS}]")
    if "chunk_size" in st and not 1 <= st["chunk_size"] <= MAX_DRAWS:
        ck.value("[study]", "chunk_size", st["chunk_size"], f"must be an integer in [1, {MAX_DRAWS}]")
    if "duration" in st and not st["duration"] > 0:
        ck.value("[study]", "duration", st["duration"], "must be a number > 0 [s]")
    design = st.get("design", "nominal")
    if design not in DESIGN_MODES:
        ck.value("[study]", "design", design, f"must be one of {', '.join(DESIGN_MODES)}")
    integrator = st.get("integrator", "etdrk4")
    if integrator not in PLANT_INTEGRATORS:
        ck.value("[study]", "integrator", integrator, f"must be one of {', '.join(PLANT_INTEGRATORS)}")
    information = st.get("information", "preview")
    if information not in INFORMATION_SETTINGS:
        ck.value("[study]", "information", information, f"must be one of {', '.join(INFORMATION_SETTINGS)}")
    if not st["scenarios"]:
        ck.value("[study]", "scenarios", st["scenarios"], "must name at least one scenario")
    from .scenarios import MAX_PERIODS, get_scenario

    resolved = {}
    for name in st["scenarios"]:
        try:
            sc = get_scenario(name)
        except ValueError as exc:
            head, _, rest = first_line(exc).partition(": ")
            hint = head[head.index(" (did you mean"):] if " (did you mean" in head else ""
            ck.value("[study]", "scenarios", name, f"not a known scenario{hint}: {rest}")
        if sc.name in resolved:  # "random" and "random-v1" are one scenario
            ck.value("[study]", "scenarios", st["scenarios"],
                     f"must not repeat a scenario ({resolved[sc.name]!r} and {name!r} are both {sc.name})")
        resolved[sc.name] = name
        if "duration" in st:
            n = st["duration"] / sc.dt
            if n > MAX_PERIODS:
                ck.value("[study]", "duration", st["duration"],
                         f"must be at most {MAX_PERIODS} periods dt = {sc.dt} ({MAX_PERIODS * sc.dt:g} s)")
            if abs(n - round(n)) > 1e-9 * max(1.0, n):
                ck.value("[study]", "duration", st["duration"], f"must be a whole number of periods dt = {sc.dt}")
    metrics = st.get("metrics", list(DEFAULT_METRICS))
    if not metrics:
        ck.value("[study]", "metrics", metrics, "must name at least one metric")
    for m in metrics:
        try:
            check_metrics([m])
        except ValueError as exc:
            ck.fail("[study]", f"metrics = {as_toml(m)} {first_line(exc).split(f'{m!r} ', 1)[-1]}")

    # [[controllers]]
    ctrls = doc["controllers"]
    if not ctrls:
        ck.fail("[[controllers]]", "is empty: list at least one controller")
    specs = []
    from controllers import controller_names
    from controllers.plugins import is_import_path

    known = controller_names()
    for i, c in enumerate(ctrls):
        where = f"[[controllers]] #{i + 1}"
        ck.keys(where, c, _CONTROLLER)
        for table in ("gains", "options"):
            for key, value in c.get(table, {}).items():
                ck.plain(f"{where} {table}:", key, value)
        name = c["name"]
        if is_import_path(name):
            if not allow_import:
                ck.fail(where, f"name = {as_toml(name)} is a class path: it would import and run code this file "
                               "names; refused unless you trust the file (crane study --allow-import)")
        elif name.lower() in known:
            name = name.lower()
        else:
            close = difflib.get_close_matches(name.lower(), known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            ck.value(where, "name", name, f"is not a known controller{hint}: must be one of {', '.join(known)}")
        label = c.get("label", name)
        where = f"[[controllers]] {label!r}"
        if any(s.label == label for s in specs):
            ck.value(where, "label", label, "must be unique: give each controller entry its own label")
        if "gains_file" in c:  # tuned gains (crane tune), relative to this file
            if "gains" in c:
                ck.fail(where, "gains and gains_file are not allowed together: give one")
            from .gainsfile import load_gains_file

            gpath = Path(base) / c["gains_file"]  # an absolute gains_file stays absolute
            if not any(within(gpath, allowed) for allowed in (base, *gains_paths)):  # links followed
                ck.value(where, "gains_file", c["gains_file"], "must lie inside the study file's folder; a gains file "
                         "elsewhere is read only when you name it, or its folder, on the command line: "
                         "crane study --gains-path PATH")
            try:
                tuned_name, tuned_gains, _ = load_gains_file(gpath)
            except ValueError as exc:
                ck.fail(where + " gains_file:", first_line(exc))
            if tuned_name != c["name"]:
                ck.value(where, "gains_file", c["gains_file"], f"holds gains of {tuned_name!r}, not {c['name']!r}")
            c = {**c, "gains": tuned_gains}
        try:
            gains = build_gains(name, c.get("gains", {}))
        except (ValueError, TypeError) as exc:
            ck.fail(where + " gains:", first_line(exc))
        spec = ControllerSpec(name=name, label=label, gains=c.get("gains", {}),
                              options=c.get("options", {}))
        try:  # options and gains together: build the controller once on the nominal plant
            spec.build(Scenario(name="check-v1", plant=CraneParams(**plant)))
        except TypeError as exc:
            ck.fail(where + " options:", f"{first_line(exc)} (options = {c.get('options', {})})")
        except ValueError as exc:
            ck.fail(where + ":", first_line(exc))
        del gains
        specs.append(spec)
    labels = [s.label for s in specs]

    # [executor]
    executor = executor_from_table(doc.get("executor", {}), ck)

    # [statistics]
    sd = doc.get("statistics", {})
    ck.keys("[statistics]", sd, _STATISTICS)
    baseline = sd.get("baseline", labels[0])
    if baseline not in labels:
        ck.value("[statistics]", "baseline", baseline, f"must be a controller label: {', '.join(labels)}")
    bootstrap = bootstrap_from_table(sd, ck)
    margin = sd.get("margin", 0.05)
    if not 0 <= margin < 1:
        ck.value("[statistics]", "margin", margin, "must be in [0, 1) (equivalence margin on ratios, 0.05 = +-5 %)")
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
                ck.fail(where, first_line(exc))
        claims = tuple(claims)
    else:
        ck.value("[statistics]", "claims", claims_raw, 'must be "paper", "none" or an array of claim tables')
    stats = StatisticsSettings(baseline=baseline, claims=claims, margin=float(margin), **bootstrap)

    try:
        campaign = Campaign(name=st["name"], controllers=tuple(specs), scenarios=tuple(st["scenarios"]),
                            parameters=tuple(ranges), draws=st["draws"], seed=st["seed"], plant=plant,
                            duration=st.get("duration"), design=design, metrics=tuple(metrics),
                            chunk_size=st.get("chunk_size", 50), integrator=integrator,
                            scenario_seeds=st.get("scenario_seeds", False), information=information,
                            delay_samples=delay_samples,
                            **({"reference": reference} if reference is not None else {}))
    except ValueError as exc:  # pragma: no cover - every field was checked above
        ck.fail("[study]", first_line(exc))
    output = (Path(os.path.normpath(Path(base) / st["output"])) if "output" in st
              else default_output("study", st["name"]))
    return Study(campaign=campaign, output=output, executor=executor, statistics=stats, source=source)

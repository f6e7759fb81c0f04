"""Tuning files: a fair-comparison tuning described in TOML, validated whole before anything runs.

``crane tune CONFIG.toml`` reads one of these (:func:`load_tuning_file`); the first problem is
one line naming the file, the table, the key and what is allowed (:class:`TuningFileError`)::

    bad.toml: [tuning] trials = 0 is not allowed: must be an integer >= 1

A complete file (see ``examples/tune_paper.toml``)::

    [tuning]
    name = "paper-tuning"
    controllers = ["pid", "lqr", "hsmc", "nnsmc", "proposed"]   # each with a search space
    sampler = "tpe"                  # tpe | cmaes
    trials = 60                      # per controller and seed; each trial = every training draw
    seeds = [0, 1, 2]                # sampler seeds (rank stability)
    multi_objective = true           # also NSGA-II on [objective] pareto, same budget
    population = 10                  # NSGA-II population
    output = "out/tune-paper"        # optional, inside this file's folder (default results/tune/<name>)
    storage = "postgresql://u@host/db"   # optional; default one journal file per study in <output>/tuning/
    information = "sample"           # optional: no controller sees the future reference (default
                                     # "preview": NMPC and lq-preview see it over their horizon)

    [convergence]                    # optional: run each study until converged, trials the ceiling
    tolerance = 0.005                # at most 0.5 % better ...
    window = 0.25                    # ... over the last quarter of the trials
    min_trials = 20                  # tested from this trial on
    min_seeds = 5                    # the seeds the criterion asks for (fewer are reported)
    per_dimension = 4                # ... and from 4 trials per tunable (a budget growing with it)

    [parameters]                     # uncertain parameters of both training and held-out draws
    C_d = { low = 0.6, high = 1.0 }

    [plant]                          # CraneParams overrides (optional)
    n_modes = 4

    [training]                       # the draws the tuner sees
    scenarios = ["none", "random"]
    draws = 10                       # per scenario
    seed = 11
    duration = 20.0                  # optional [s]

    [heldout]                        # the draws it is judged on: other seeds, other draws,
    scenarios = ["none", "random", "low"]   # and a scenario type the training lacks
    draws = 20                       # >= 2 inside the box and >= 2 outside it: paired intervals
    seed = 12
    outside = 0.5                    # optional: this fraction of the draws from a widened box
    widen = 2.0                      # ... each range this many times wider about its centre

    [objective]
    terms = { mse = 1.0, chattering_energy = 1e-8 }   # metric -> weight on its mean
    saturation_limit = 0.1           # allowed saturation fraction; the excess is penalized
    saturation_penalty = 1.0
    tip_bound = 0.6                  # [m], optional; the excess of the worst run is penalized
    tip_penalty = 1.0
    worst = 1000.0                   # value of a trial with a failed run
    pareto = ["mse", "chattering_energy"]
    reference = [0.2, 5e6]           # hypervolume reference point (optional; default: the median of
                                     # the controllers' default held-out points, where the defaults live)

    [space.pid]                      # bound overrides of a declared search space (optional)
    omega = { low = 0.3, high = 3.0, log = true }
    anti_windup = { choices = [true] }   # a choice: a subset of its declared choices

    [executor]
    kind = "local"                   # serial | local | dask
    workers = 2

    [statistics]
    confidence = 0.95
    resamples = 2000
    method = "BCa"
    seed = 0
    claims = "paper"                 # "paper" or "none": re-judged with tuned controllers
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from ..experiment import (INFORMATION_SETTINGS, LIMITS, PAPER_CLAIMS, Checker, ExecutorSettings, StatisticsSettings,
                          TomlFileError, as_toml, bootstrap_from_table, check_metrics, executor_from_table, first_line,
                          parse_study_file, read_toml, stays_inside)

__all__ = ["TuningFile", "TuningFileError", "load_tuning_file", "check_storage_url"]

#: A tuning name: it names the studies and their journal files in ``<output>/tuning/``, so no path parts.
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")
#: Storage URL back ends (SQLAlchemy dialects Optuna's RDB storage runs on).
STORAGE_BACKENDS = ("sqlite", "postgresql", "mysql")
_MAX_URL = 2000
#: Most trials per study (as ``crane tune --trials``).
MAX_TRIALS = 10**6


def check_storage_url(url) -> str | None:
    """Why ``url`` cannot be a tuning's Optuna storage (one phrase), or None.

    Checked before anything runs: a string without spaces or control characters, a URL
    SQLAlchemy parses, one of :data:`STORAGE_BACKENDS` whose driver is installed; SQLite: a file
    (not ``:memory:``, not a folder) in an existing folder; a server: a host, a port in
    [1, 65535] and a database name. Nothing is connected to.
    """
    if not isinstance(url, str) or not url.strip():
        return "must be a database URL such as sqlite:///path/to/file.db or postgresql://user@host/db"
    if len(url) > _MAX_URL or any(ch.isspace() or ord(ch) < 32 or ord(ch) == 127 for ch in url):
        return f"must be a URL of at most {_MAX_URL} characters without spaces or control characters"
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    try:
        u = make_url(url)
    except (ArgumentError, ValueError) as exc:
        return f"is not a database URL ({str(exc).splitlines()[0][:120]}): e.g. sqlite:///path/to/file.db"
    backend = u.get_backend_name()
    if backend not in STORAGE_BACKENDS:
        return f"has scheme {u.drivername!r}: must be one of {', '.join(STORAGE_BACKENDS)} (e.g. sqlite:///tune.db)"
    if backend == "sqlite":
        path = u.database or ""
        if not path or path == ":memory:" or path.startswith("file:"):
            return "must name an SQLite file (sqlite:///path/to/file.db): an in-memory database is lost at exit"
        folder = os.path.dirname(os.path.abspath(path))
        if os.path.isdir(path):
            return f"names the folder {path}: must name an SQLite file in it"
        if not os.path.isdir(folder):
            return f"names a file in {folder}, which does not exist: create it first"
        if not os.access(folder, os.W_OK):
            return f"names a file in {folder}, which you cannot write"
        return _driver(u)
    if not u.host:
        return "must name the database server's host (postgresql://user@host/db)"
    try:
        port = u.port
    except ValueError:
        port = -1
    if port is not None and not 1 <= port <= 65535:
        return f"has port {port}: must be in [1, 65535]"
    if not u.database:
        return "must name the database (postgresql://user@host/db)"
    return _driver(u)


def _driver(u) -> str | None:
    """Why the driver of URL ``u`` cannot be loaded, or None."""
    try:
        u.get_dialect().import_dbapi()
    except ImportError as exc:
        return f"needs the database driver of {u.drivername!r}, not installed ({exc.name or exc})"
    except Exception as exc:  # an unknown driver name (sqlalchemy's NoSuchModuleError)
        return f"has an unknown driver {u.drivername!r} ({str(exc).splitlines()[0][:120]})"
    return None


class TuningFileError(TomlFileError):
    """A tuning file is invalid; one line naming file, key, value and what is allowed."""


@dataclass(frozen=True, kw_only=True)
class TuningFile:
    """A validated tuning file: the :class:`~studies.tuning.trials.Tuning`, where it writes,
    how it runs and how its intervals are computed."""

    tuning: object
    output: Path
    storage: str | None
    executor: ExecutorSettings
    statistics: StatisticsSettings
    source: str = ""


_TOP = {"tuning": ("table", True), "convergence": ("table", False), "parameters": ("table", False),
        "plant": ("table", False),
        "training": ("table", True), "heldout": ("table", True), "objective": ("table", False),
        "space": ("table", False), "executor": ("table", False), "statistics": ("table", False)}
_TUNING = {"name": ("str", True), "controllers": ("list[str]", True), "sampler": ("str", False),
           "trials": ("int", True), "seeds": ("any", False), "multi_objective": ("bool", False),
           "population": ("int", False), "output": ("str", False), "storage": ("str", False),
           "information": ("str", False)}
_DRAWS = {"scenarios": ("list[str]", True), "draws": ("int", True), "seed": ("int", True),
          "duration": ("float", False)}
_HELDOUT = {**_DRAWS, "outside": ("float", False), "widen": ("float", False)}
_OBJECTIVE = {"terms": ("table", False), "saturation_limit": ("float", False),
              "saturation_penalty": ("float", False), "tip_bound": ("float", False),
              "tip_penalty": ("float", False), "worst": ("float", False), "pareto": ("list[str]", False),
              "reference": ("any", False)}
_CONVERGENCE = {"tolerance": ("float", False), "window": ("float", False), "min_trials": ("int", False),
                "min_seeds": ("int", False), "per_dimension": ("int", False)}
_TUNABLE = {"low": ("float", False), "high": ("float", False), "log": ("bool", False), "integer": ("bool", False),
            "choices": ("any", False)}
_STATISTICS = {"confidence": ("float", False), "resamples": ("int", False), "method": ("str", False),
               "seed": ("int", False), "claims": ("str", False)}


def load_tuning_file(path) -> TuningFile:
    """Read and validate a tuning file (see the module docstring).

    Raises
    ------
    TuningFileError
        One line for the first problem.
    """
    path = Path(path)
    doc = read_toml(path, error=TuningFileError, what="a tuning file is a page of TOML")
    return parse_tuning_file(doc, source=path.name, base=path.parent)


def parse_tuning_file(doc: dict, *, source: str = "<tuning>", base=".") -> TuningFile:
    """Validate a parsed tuning document into a :class:`TuningFile` (raises :class:`TuningFileError`)."""
    from controllers import controller_names, controller_record

    from .spec import SAMPLERS, Convergence, DrawSpec, Objective, Tuning, tuning_space

    ck = Checker(source, TuningFileError)
    ck.keys("top level:", doc, _TOP)
    tu = doc["tuning"]
    ck.keys("[tuning]", tu, _TUNING)
    if not _NAME.match(tu["name"]) or tu["name"] in (".", ".."):
        ck.value("[tuning]", "name", tu["name"], "must be a plain name: up to 64 letters, digits and ._+- (it names "
                                                 "the databases in <output>/tuning/)")
    if not tu["controllers"] or len(set(tu["controllers"])) != len(tu["controllers"]):
        ck.value("[tuning]", "controllers", tu["controllers"], "must name at least one controller, each once")
    known = controller_names()
    tunable = [n for n in known if controller_record(n).search_space is not None]
    for c in tu["controllers"]:
        if c not in tunable:
            why = "declares no search space" if c in known else "is not known"
            ck.fail("[tuning]", f"controllers: {c!r} {why}: allowed are {', '.join(tunable)}")
    if not 1 <= tu["trials"] <= MAX_TRIALS:
        ck.value("[tuning]", "trials", tu["trials"], f"must be an integer in [1, {MAX_TRIALS}]")
    sampler = tu.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        ck.value("[tuning]", "sampler", sampler, f"must be one of {', '.join(SAMPLERS)}")
    seeds = tu.get("seeds", [0])
    if not (isinstance(seeds, list) and 0 < len(seeds) <= 1000
            and all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= LIMITS["integer"] for s in seeds)
            and len(set(seeds)) == len(seeds)):
        ck.value("[tuning]", "seeds", seeds, f"must be an array of 1 to 1000 distinct integers in [0, {LIMITS['integer']}]")
    if "output" in tu and (not tu["output"].strip() or tu["output"].startswith("~") or "\0" in tu["output"]):
        ck.value("[tuning]", "output", tu["output"], "must name a folder relative to this file (~ is not expanded: "
                                                     "write the path)")
    if "output" in tu and not stays_inside(tu["output"]):  # a received file must not write elsewhere
        ck.value("[tuning]", "output", tu["output"], "must stay inside the tuning file's folder (a relative path "
                                                     "without ..); use crane tune --output for another place")
    if "storage" in tu:
        why = check_storage_url(tu["storage"])
        if why:
            ck.value("[tuning]", "storage", tu["storage"], why)
    information = tu.get("information", "preview")
    if information not in INFORMATION_SETTINGS:
        ck.value("[tuning]", "information", information, f"must be one of {', '.join(INFORMATION_SETTINGS)}")
    if not 2 <= tu.get("population", 10) <= 10_000:
        ck.value("[tuning]", "population", tu["population"], "must be an integer in [2, 10000]")

    # [parameters], [plant], the scenarios: checked by the study-file rules on a stand-in study
    draws = {}
    for part in ("training", "heldout"):
        d = doc[part]
        ck.keys(f"[{part}]", d, _HELDOUT if part == "heldout" else _DRAWS)
        stand_in = {"study": {"name": part, "seed": d["seed"], "draws": d["draws"], "scenarios": d["scenarios"],
                              **({"duration": d["duration"]} if "duration" in d else {})},
                    "controllers": [{"name": "pid"}], "statistics": {"claims": "none"}}
        for key in ("parameters", "plant"):
            if key in doc:
                stand_in[key] = doc[key]
        try:
            study = parse_study_file(stand_in, source=source)
        except ValueError as exc:
            raise TuningFileError(str(exc).replace("[study]", f"[{part}]")) from None
        c = study.campaign
        extra = {k: d[k] for k in ("outside", "widen") if k in d}
        try:
            draws[part] = DrawSpec(scenarios=c.scenarios, draws=c.draws, seed=c.seed, parameters=c.parameters,
                                   duration=c.duration, plant=c.plant, **extra)
        except ValueError as exc:
            ck.fail(f"[{part}]", first_line(exc).replace("DrawSpec.", ""))
    # the held-out table pairs tuned and default per (scenario, kind): one draw of a kind gives a
    # row with neither means nor interval (studies.analysis.statistics._comparison_or_empty)
    ho = draws["heldout"]
    per_kind = [k for k in (ho.draws - ho.n_outside, ho.n_outside) if k]
    if min(per_kind) < 2:
        ck.value("[heldout]", "draws", ho.draws,
                 (f"with outside = {ho.outside} it gives {ho.draws - ho.n_outside} draw(s) inside the box and "
                  f"{ho.n_outside} outside" if ho.n_outside else "it gives 1 draw per scenario")
                 + ": the paired held-out comparison needs at least 2 of each")

    # [convergence]: run each study until it holds, [tuning] trials the ceiling
    convergence = None
    if "convergence" in doc:
        cv = doc["convergence"]
        ck.keys("[convergence]", cv, _CONVERGENCE)
        try:
            convergence = Convergence(**cv)
        except ValueError as exc:
            ck.fail("[convergence]", first_line(exc).replace("Convergence.", ""))

    # [objective]
    ob = doc.get("objective", {})
    ck.keys("[objective]", ob, _OBJECTIVE)
    kw = {k: ob[k] for k in ("saturation_limit", "saturation_penalty", "tip_bound", "tip_penalty", "worst") if k in ob}
    for m, w in ob.get("terms", {}).items():
        try:
            check_metrics([m])
        except ValueError as exc:
            ck.fail("[objective] terms:", first_line(exc))
        ck.type("[objective] terms:", m, w, "float")
    for m in ob.get("pareto", []):
        try:
            check_metrics([m])
        except ValueError as exc:
            ck.fail("[objective] pareto:", first_line(exc))
    if "terms" in ob:
        kw["terms"] = dict(ob["terms"])
    if "pareto" in ob:
        kw["pareto"] = tuple(ob["pareto"])
    try:
        objective = Objective(**kw)
    except ValueError as exc:
        ck.fail("[objective]", first_line(exc).replace("Objective.", ""))
    reference = ob.get("reference")
    if reference is not None and not (isinstance(reference, list) and len(reference) == 2
                                      and all(isinstance(v, (int, float)) and v > 0 for v in reference)):
        ck.value("[objective]", "reference", reference, "must be two numbers > 0")

    # [space.<controller>]
    spaces = {}
    for c, over in doc.get("space", {}).items():
        if c not in tu["controllers"]:
            ck.fail("[space]", f"unknown controller {c!r}: must be one of [tuning] controllers "
                               f"{', '.join(tu['controllers'])}")
        if not isinstance(over, dict):
            ck.fail("[space]", f"{c} = {as_toml(over)} has the wrong type: expected a table")
        names = controller_record(c).search_space.names
        for name, bounds in over.items():
            where = f"[space.{c}]"
            if name not in names:
                ck.fail(where, f"unknown parameter {name!r}: allowed are {', '.join(names)}")
            if not isinstance(bounds, dict):
                ck.fail(where, f"{name} = {as_toml(bounds)} has the wrong type: expected a table {{ low = ..., high = ... }}")
            ck.keys(f"[space.{c}.{name}]", bounds, _TUNABLE)
        try:
            space = tuning_space(c, over)
        except ValueError as exc:
            ck.fail(f"[space.{c}]", first_line(exc))
        for corner in ("low", "high"):  # bounds whose gains overflow or are refused fail now, not after trials
            point = {t.name: t.choices[0 if corner == "low" else -1] if hasattr(t, "choices") else getattr(t, corner)
                     for t in space.tunables}
            try:
                space.gains_dict(point)
            except (ValueError, ArithmeticError, TypeError) as exc:
                why = first_line(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
                ck.fail(f"[space.{c}]", f"the {corner} corner of the space gives no valid gains ({why}): "
                                        "narrow the bounds")
        spaces[c] = {k: dict(v) for k, v in over.items()}

    # [executor], [statistics]
    executor = executor_from_table(doc.get("executor", {}), ck)
    sd = doc.get("statistics", {})
    ck.keys("[statistics]", sd, _STATISTICS)
    bootstrap = bootstrap_from_table(sd, ck, resamples=2000)
    claims_key = sd.get("claims", "paper")
    if claims_key not in ("paper", "none"):
        ck.value("[statistics]", "claims", claims_key, 'must be "paper" or "none"')
    claims = () if claims_key == "none" else tuple(
        cl for cl in PAPER_CLAIMS if cl.controller in tu["controllers"] and cl.baseline in tu["controllers"])
    statistics = StatisticsSettings(baseline=tu["controllers"][0], claims=claims, **bootstrap)
    try:
        tuning = Tuning(name=tu["name"], controllers=tuple(tu["controllers"]), training=draws["training"],
                        heldout=draws["heldout"], objective=objective, sampler=sampler, trials=tu["trials"],
                        seeds=tuple(seeds), multi_objective=tu.get("multi_objective", False),
                        population=tu.get("population", 10), spaces=spaces,
                        reference=None if reference is None else tuple(float(v) for v in reference), claims=claims,
                        convergence=convergence, information=information)
    except ValueError as exc:  # the held-out draws overlap the training ones
        ck.fail("[heldout]", first_line(exc))
    from ..experiment import default_output

    if "output" in tu:  # named in the file: relative to it, inside its folder (checked above)
        output = Path(os.path.normpath(Path(base) / tu["output"]))
    else:  # the working directory's results/tune/<name>, like every command
        output = default_output("tune", tu["name"])
    return TuningFile(tuning=tuning, output=output, storage=tu.get("storage"), executor=executor,
                      statistics=statistics, source=source)

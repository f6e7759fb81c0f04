"""What the ``crane`` subcommands share: argument types that give one line naming what is allowed,
the common options, and scenario resolution."""

from __future__ import annotations

import argparse
import difflib
import importlib.util
import os
import sys
import tempfile
from pathlib import Path

__all__ = ["CliError"]  # the rest serves the subcommands, not users

from ..report.figures import FIGURE_FORMATS  # the formats every command that draws accepts


class CliError(Exception):
    """A usage problem found before anything runs: ``crane`` prints it as one line, exit 2."""


def did_you_mean(text: str, allowed) -> str:
    """``" (did you mean 'x'?)"`` for the closest of ``allowed`` to ``text``, or ``""``."""
    lower = {a.lower(): a for a in allowed}
    close = difflib.get_close_matches(text.lower(), list(lower), n=1, cutoff=0.6)
    return f" (did you mean {lower[close[0]]!r}?)" if close else ""


def require_extra(module: str, extra: str, what: str) -> None:
    """Raise :class:`CliError` with the install command when ``module`` is not importable.

    Parameters
    ----------
    module : str
        Top-level module the feature imports (``"sphinx"``, ``"distributed"``).
    extra : str
        The ``pyproject.toml`` extra that installs it (``"docs"``, ``"dist"``).
    what : str
        What needs it, for the message (``"crane docs"``).
    """
    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise CliError(f"{what} needs {module}, which is not installed: pip install -e '.[{extra}]'")


def check_output_dir(path, option: str = "--out") -> Path:
    """Create the output folder ``path`` now (before any run) and check that it is writable.

    Raises
    ------
    CliError
        ``path`` is a file, cannot be created, or is not writable (the message names the option).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CliError(f"{option} {path} is a file, not a folder: give a folder path")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise CliError(f"{option} {path}: cannot write there ({exc.strerror or exc}): give a writable "
                       "folder") from None
    return path


def check_figure_file(path, option: str = "--plot") -> Path:
    """Check a figure file's format (its suffix) and create its folder, before any run.

    Raises
    ------
    CliError
        The suffix is not one of :data:`FIGURE_FORMATS`, or the folder cannot be written.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in FIGURE_FORMATS:
        raise CliError(f"{option} {path}: format {fmt or '(none)'!r} is not supported: the file name must "
                       f"end in one of {', '.join('.' + f for f in FIGURE_FORMATS)}")
    if path.is_dir():
        raise CliError(f"{option} {path} is a folder: give a file name")
    check_output_dir(path.parent if str(path.parent) else Path(os.curdir), option=f"{option} folder")
    return path


def controller_name(text: str) -> str:
    """Argument type: a registered controller name, case-insensitive (a plug-in is loaded and checked)."""
    from controllers import controller_names, controller_record

    allowed = controller_names()
    name = {a.lower(): a for a in allowed}.get(text.lower())
    if name is None:
        raise argparse.ArgumentTypeError(f"unknown controller {text!r}{did_you_mean(text, allowed)}: "
                                         f"allowed are {', '.join(allowed)}")
    record = controller_record(name)
    if record.group == "plugin":  # load and check it now, before anything runs
        try:
            record.load()
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return name


def scenario_name(text: str) -> str:
    """Argument type: a scenario name, with or without version, resolved to the versioned name."""
    from ..experiment.scenarios import get_scenario

    try:
        return get_scenario(text).name
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def int_in(lo: int, hi: int):
    """Argument type factory: an integer in ``[lo, hi]``."""
    def parse(text: str) -> int:
        try:
            v = int(text) if len(text) <= 20 else None  # int() of a huge string is slow
        except ValueError:
            v = None
        if v is None or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{text[:30]!r} is not allowed: must be an integer in [{lo}, {hi}]")
        return v
    return parse


def float_above(lo: float, *, strict: bool):
    """Argument type factory: a finite number ``> lo`` (``strict``) or ``>= lo``."""
    rule = f"> {lo:g}" if strict else f">= {lo:g}"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = float("nan")
        if not ((v > lo if strict else v >= lo) and v < float("inf")):
            raise argparse.ArgumentTypeError(f"{text!r} is not allowed: must be a finite number {rule}")
        return v
    return parse


def writable_folder(path: Path | None, prog: str) -> str | None:
    """Why ``path`` cannot receive results (one line), or None: checked before anything runs.

    The message form of :func:`check_output_dir` (which creates the folder and probes it).
    """
    if path is None:
        return None
    try:
        check_output_dir(path)
    except CliError as exc:
        return f"crane {prog}: error: {exc}"
    return None


def fail(message: str) -> int:
    """Print ``message`` on stderr; the exit status 2."""
    print(message, file=sys.stderr)
    return 2


def scenarios_help() -> str:
    """The known scenarios and their descriptions, for ``--help``."""
    from ..experiment.scenarios import SCENARIOS

    return "; ".join(f"{n}: {s.description}" for n, s in SCENARIOS.items())


def add_model_option(p):
    """Add ``--model faithful|consistent`` to parser ``p``."""
    p.add_argument("--model", choices=("faithful", "consistent"), default=None,
                   help="plant (and design) model variant: faithful = as printed (default), consistent = "
                        "Newton's law for the whole system (docs/decisions.md#model-variants); the scenario names get -consistent")


def add_common(p):
    """Add the options ``compare`` shares (``--seeds``, ``--entry``, ``--no-progress``, ``--model``)."""
    from ..experiment.scenarios import MAX_SEEDS

    p.add_argument("--seeds", type=int_in(1, MAX_SEEDS), default=1, metavar="N",
                   help="seeds per (controller, scenario), averaged in the table (default 1)")
    p.add_argument("--entry", choices=("trolley", "distributed"), default=None,
                   help="where the disturbance enters (default: the trolley)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_model_option(p)


def resolve_scenarios(names, entry, model=None):
    """Scenarios by name with the disturbance ``entry`` and the plant ``model`` variant applied (renamed when changed)."""
    from dataclasses import replace

    from ..experiment.scenarios import get_scenario

    out = []
    for n in names:
        sc = get_scenario(n, entry=entry)
        if model is not None and model != sc.plant.model:
            sc = sc.with_(name=f"{sc.base_name}-{model}-v{sc.version}", plant=replace(sc.plant, model=model),
                          design=None if sc.design is None else replace(sc.design, model=model),
                          description=f"{sc.description} ({model} model)")
        out.append(sc)
    return out



# -- experiment overrides (simulate, compare) -------------------------------------------
def add_experiment_options(p) -> None:
    """``--duration``, ``--dt``, ``--set``, ``--reference``: change the scenarios' experiment."""
    p.add_argument("--duration", type=float_above(0.0, strict=True), default=None, metavar="S",
                   help="run length [s] instead of the scenario's (a whole number of periods)")
    p.add_argument("--dt", type=float_above(0.0, strict=True), default=None, metavar="S",
                   help="controller period [s] instead of the scenario's 0.1 s")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a crane parameter: plant.<field>=<value> (plant and controllers' design "
                        "model) or design.<field>=<value> (design model only: a mismatch), e.g. "
                        "plant.m_t=200; fields as in `crane model`; repeatable")
    p.add_argument("--reference", default=None, metavar="KIND:ARGS",
                   help="reference instead of the scenario's: step:TARGET[,TIME[,START]], "
                        "quintic:START,TARGET,DURATION[,T0], switching:X1,X2,...@T1,T2,... [m, s]")


def _parse_overrides(items) -> tuple[dict, dict]:
    from dataclasses import fields

    from ocp_crane import CraneParams

    kinds = {f.name: f.type if isinstance(f.type, str) else f.type.__name__ for f in fields(CraneParams)}
    plant, design = {}, {}
    for item in items:
        key, eq, text = item.partition("=")
        target, dot, name = key.strip().partition(".")
        if not eq or not dot or target not in ("plant", "design"):
            raise CliError(f"--set {item!r} is not allowed: must be plant.<field>=<value> or "
                           "design.<field>=<value>, e.g. plant.m_t=200")
        if name not in kinds:
            raise CliError(f"--set {item!r}: unknown field {name!r}{did_you_mean(name, kinds)}: allowed are "
                           f"{', '.join(kinds)}")
        text = text.strip()
        if kinds[name] == "str":
            value = text
        else:
            try:
                value = int(text) if kinds[name] == "int" else float(text)
            except ValueError:
                raise CliError(f"--set {item!r}: {text!r} is not a number") from None
        (plant if target == "plant" else design)[name] = value
    return plant, design


def apply_experiment(scenarios, args) -> list:
    """The scenarios with ``args``' ``--duration``, ``--dt``, ``--set`` and ``--reference`` applied.

    A changed scenario gets the base name ``<base>-custom`` and its description lists the changes,
    so its numbers are never filed under the ready-made scenario's name (and its definition, hence
    the config hash, differs).

    Raises
    ------
    CliError
        One line for a bad override (validated by :class:`~ocp_crane.CraneParams`, the reference
        classes and :class:`~studies.experiment.scenarios.Scenario`).
    """
    from dataclasses import replace

    from ..experiment.references import parse_reference

    plant_set, design_set = _parse_overrides(getattr(args, "overrides", None) or [])
    reference = None
    if getattr(args, "reference", None):
        try:
            reference = parse_reference(args.reference)
        except ValueError as exc:
            raise CliError(f"--reference: {exc}") from None
    said = [f"duration {args.duration:g} s"] if args.duration else []
    said += [f"dt {args.dt:g} s"] if args.dt else []
    said += [f"{k}={v}" for k, v in (*(("plant." + k, v) for k, v in plant_set.items()),
                                     *(("design." + k, v) for k, v in design_set.items()))]
    said += [f"reference {args.reference}"] if reference is not None else []
    if not said:
        return list(scenarios)
    out = []
    for sc in scenarios:
        try:
            plant = replace(sc.plant, **plant_set)
            design = sc.design if sc.design is None or not plant_set else replace(sc.design, **plant_set)
            if design_set:
                design = replace(design or plant, **design_set)
            changes = {"plant": plant, "design": design}
            if args.duration:
                changes["duration"] = args.duration
            if args.dt:
                changes["dt"] = args.dt
            if reference is not None:
                changes["reference"] = reference
            sc = sc.with_(name=f"{sc.base_name}-custom-v{sc.version}",
                          description=f"{sc.description} (changed: {', '.join(said)})", **changes)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        out.append(sc)
    return out


def scenario_hash(scenario) -> str:
    """SHA-256 of a scenario's definition (its description left out): what ``config`` prints."""
    from ..experiment import config_hash

    d = scenario.to_dict()
    d.pop("description", None)
    return config_hash(d)



def check_compile_cache() -> None:
    """Check the compile cache and the user's key (theirs alone, as the folders above them) before anything runs.

    Raises
    ------
    ocp_crane.codegen.CacheError
        As the first compile would, one line naming the folder and the fix.
    """
    from ocp_crane.codegen import check_cache

    check_cache()

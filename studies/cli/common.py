"""What the ``crane`` subcommands share: argument types that give one line naming what is allowed,
the common options, and scenario resolution."""

from __future__ import annotations

import argparse
import difflib
import importlib.util
import math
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
        elif kinds[name] == "int":
            value = _integer(text, f"--set {item!r}", f"{target}.{name}")
        else:
            try:
                value = float(text)
            except ValueError:
                raise CliError(f"--set {item!r}: {text!r} is not a number") from None
        (plant if target == "plant" else design)[name] = value
    return plant, design


def _integer(text: str, where: str, field: str) -> int:
    """``text`` as an integer, or a :class:`CliError` saying the field takes whole numbers."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        v = float(text)
    except ValueError:
        raise CliError(f"{where}: {field} takes an integer: {text!r} is not one") from None
    hint = f" (e.g. {math.floor(v)} or {math.ceil(v)})" if math.isfinite(v) and abs(v) < 1e6 else ""
    raise CliError(f"{where}: {field} takes an integer: {text!r} is not a whole number{hint}")


#: What a deep-sea crane's parameters plausibly are, ``field: (low, high)`` in SI units: a value
#: outside is accepted (:data:`ocp_crane.params.PARAMETER_RANGES` bounds what the model can
#: build) but warned about, with what it implies. From a lab model in a tank to an offshore
#: trolley: docs/getting_started.md lists them.
PLAUSIBLE_RANGES = {
    "m_t": (10.0, 1e5),            # kg
    "m_r": (1.0, 1e5),             # kg
    "L": (1.0, 5000.0),            # m
    "d": (0.01, 5.0),              # m
    "EI": (1e3, 1e10),             # N m^2
    "c": (0.0, 1e4),               # N s/m^2
    "rho": (800.0, 1100.0),        # kg/m^3: water
    "C_a": (0.0, 3.0),             # -
    "C_d": (0.0, 3.0),             # -
    "current_speed": (-3.0, 3.0),  # m/s
    "modal_damping_ratio": (0.0, 0.3),  # -
}


def plausibility_warnings(params, where: str = "plant") -> list[str]:
    """One line per field of ``params`` (a :class:`~ocp_crane.CraneParams`) outside
    :data:`PLAUSIBLE_RANGES`, stating the range and what the value implies: the first natural
    frequency (trolley free) against the default's, and for a mass the rigid acceleration at
    200 N. An empty list when every field is plausible (nothing is computed then)."""
    from ocp_crane import CraneModel, CraneParams

    from ..units import PARAM_UNITS

    default = CraneParams()
    odd = [(n, getattr(params, n)) for n, (lo, hi) in PLAUSIBLE_RANGES.items()
           if not lo <= getattr(params, n) <= hi]
    if not odd:
        return []

    def f1(p):
        f = CraneModel(p).natural_frequencies("free")
        return float(f[0]) if f.size else float("nan")

    mine, base = f1(params), f1(default)
    ratio = mine / base if base > 0 else float("nan")
    if not math.isfinite(ratio):
        implies = f"gives f1 = {mine:.3g} Hz"
    elif ratio < 1 / 1.5:
        implies = f"gives f1 = {mine:.2g} Hz, {1 / ratio:.0f}× below the default ({base:.3g} Hz)"
    elif ratio > 1.5:
        implies = f"gives f1 = {mine:.3g} Hz, {ratio:.0f}× above the default ({base:.3g} Hz)"
    else:
        implies = f"gives f1 = {mine:.3g} Hz (default {base:.3g} Hz)"
    out = []
    for name, value in odd:
        lo, hi = PLAUSIBLE_RANGES[name]
        unit = PARAM_UNITS.get(name, "")
        unit = "" if unit in ("", "-") else f" {unit}"
        what = implies
        if name in ("m_t", "m_r"):
            what += f"; 200 N accelerates the whole crane at {200.0 / params.total_mass:.3g} m/s² " \
                    f"(default {200.0 / default.total_mass:.3g} m/s²)"
        out.append(f"{where}.{name} = {value:g}{unit} is far outside a deep-sea crane's range "
                   f"({lo:g} to {hi:g}{unit}): it {what}")
    return out


def describe_reference(reference) -> str:
    """The reference in words, as the ready-made scenarios' descriptions begin (``step 0 → 1.2 m``)."""
    from ..experiment.references import Quintic, Step, TargetSwitching

    if isinstance(reference, Step):
        at = f" at {reference.time:g} s" if reference.time else ""
        return f"step {reference.start:g} → {reference.target:g} m{at}"
    if isinstance(reference, Quintic):
        at = f" from {reference.t0:g} s" if reference.t0 else ""
        return (f"quintic rest-to-rest move {reference.start:g} → {reference.target:g} m in "
                f"{reference.duration:g} s{at}")
    if isinstance(reference, TargetSwitching):
        return (f"target switching {', '.join(f'{v:g}' for v in reference.targets)} m at "
                f"{', '.join(f'{v:g}' for v in reference.times)} s")
    return str(reference)


def _reference_arity(text: str) -> None:
    """The positional forms need their required values: ``quintic:0,1.2`` is not a move."""
    kind, _, rest = str(text).strip().partition(":")
    required = {"step": ("TARGET",), "quintic": ("START", "TARGET", "DURATION")}.get(kind.lower())
    if required is None or "=" in rest or not rest.strip():
        return
    given = len(rest.split(","))
    if given < len(required):
        form = {"step": "step:TARGET[,TIME[,START]], e.g. step:1.5",
                "quintic": "quintic:START,TARGET,DURATION[,T0], e.g. quintic:0,1.2,5"}[kind.lower()]
        raise CliError(f"--reference {text!r}: {kind.lower()} needs {len(required)} values "
                       f"({', '.join(required)}), got {given}: {form} [m, s]")


def _duration_hint(duration: float, dt: float) -> str:
    """``--duration`` values near ``duration`` that are whole numbers of periods ``dt``."""
    n = duration / dt
    lo, hi = max(1, math.floor(n)), max(1, math.ceil(n))
    options = sorted({round(k * dt, 9) for k in (lo, hi)})
    return " or ".join(f"--duration {v:g} ({round(v / dt)} periods)" for v in options)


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
        _reference_arity(args.reference)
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
            description = sc.description
            if reference is not None:
                changes["reference"] = reference
                # the description says what runs: the new reference, not the base scenario's
                old = describe_reference(sc.reference)
                new = describe_reference(reference)
                description = new + description[len(old):] if description.startswith(old) \
                    else f"{new}; {description}"
            dt = changes.get("dt", sc.dt)
            n = changes.get("duration", sc.duration) / dt
            if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
                raise CliError(f"the run of {changes.get('duration', sc.duration):g} s is not a whole number "
                               f"of periods dt = {dt:g} s ({sc.name}): try "
                               f"{_duration_hint(changes.get('duration', sc.duration), dt)}")
            sc = sc.with_(name=f"{sc.base_name}-custom-v{sc.version}",
                          description=f"{description} (changed: {', '.join(said)})", **changes)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        out.append(sc)
    _warn_plausibility(out, plant_set, design_set, getattr(args, "command", ""))
    for sc in out:  # a move after the end: the step-response metrics would measure nothing
        move = sc.reference.last_move.time
        if move >= sc.duration:
            print(f"crane {getattr(args, 'command', '')}: warning: {sc.name}: the reference's last move (at "
                  f"{move:g} s) comes after the run's end ({sc.duration:g} s): settling, rise and overshoot "
                  f"see no move; give --duration above {move:g}", file=sys.stderr, flush=True)
    return out


def _warn_plausibility(scenarios, plant_set, design_set, command) -> None:
    """Warn once (stderr) about each ``--set`` value outside :data:`PLAUSIBLE_RANGES`."""
    if not scenarios or not (plant_set or design_set):
        return
    sc = scenarios[0]
    lines = []
    for where, changed, params in (("plant", plant_set, sc.plant), ("design", design_set, sc.design_params)):
        lines += [ln for ln in plausibility_warnings(params, where) if ln.split(" = ")[0].split(".")[1] in changed]
    prefix = f"crane {command}: " if command else ""
    for line in lines:
        print(f"{prefix}warning: {line}", file=sys.stderr, flush=True)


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


# -- controller options (simulate, compare) -------------------------------------------------
_BOUND_BY_SCENARIO = ("gains", "design_params", "dt")  # set by the scenario, never an option


def add_controller_options(p) -> None:
    """``--option CONTROLLER.KEY=VALUE``: a controller's gain or option from the command line."""
    p.add_argument("--option", dest="controller_options", action="append", default=[],
                   metavar="CONTROLLER.KEY=VALUE",
                   help="set a controller's option: a field of its gains or a keyword of its class, e.g. "
                        "nmpc.horizon=30, nmpc.solver=ipopt (that solver with its own defaults), "
                        "nmpc.solver.max_iter=5 (one field of the default solver), pid.Kp=300; "
                        "checked before anything runs, shown in the header and part of the config hash; "
                        "repeatable")


def _parse_value(text: str, default, annotation: str, where: str, field: str):
    """``text`` as the kind of value ``field`` takes (from its default, else its annotation)."""
    text = text.strip()
    kind = type(default).__name__ if default is not None else next(
        (k for k in ("bool", "int", "float", "tuple", "str") if k in str(annotation)), "str")
    if text.lower() == "none" and default is None:
        return None
    if kind == "bool":
        words = {"true": True, "1": True, "yes": True, "on": True, "false": False, "0": False, "no": False,
                 "off": False}
        if text.lower() not in words:
            raise CliError(f"{where}: {field} takes true or false: {text!r} is neither")
        return words[text.lower()]
    if kind == "int":
        return _integer(text, where, field)
    if kind in ("float", "tuple"):
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise CliError(f"{where}: {field} takes {'numbers' if kind == 'tuple' else 'a number'}: "
                           f"{text!r} is not") from None
        if kind == "float" and len(values) != 1:
            raise CliError(f"{where}: {field} takes one number, not {text!r}")
        return values if kind == "tuple" else values[0]
    return text


def parse_controller_options(items, controllers) -> dict:
    """``--option`` items as ``{controller: {"gains": {...}, "options": {...}}}``, checked.

    ``CONTROLLER.FIELD=VALUE`` sets a field of the controller's gains dataclass (for NMPC its
    :class:`~controllers.nmpc.NmpcOptions`: ``horizon``, ``solver``, ...) or a keyword option
    of its class (``lqr.integral``). A field holding a dataclass (NMPC's ``solver``,
    ``weights``) takes ``FIELD.SUB=VALUE`` for one of its fields on top of the default, or
    ``FIELD=WORD`` for that class with its first field (the solver's ``method``) set and its own
    defaults for the rest.

    Parameters
    ----------
    items : list of str
        The ``--option`` arguments.
    controllers : sequence of str
        The controllers of this run (an option for another is refused).

    Raises
    ------
    CliError
        One line: the form, an unknown controller or field (with the allowed ones), or a value
        its gains dataclass refuses.
    """
    import dataclasses
    import inspect

    from controllers import controller_class, controller_record

    from ..experiment.specs import build_gains

    names = [c for c in controllers if isinstance(c, str)]
    out: dict = {}
    for item in items or ():
        where = f"--option {item!r}"
        key, eq, text = item.partition("=")
        controller, dot, path = key.strip().partition(".")
        controller = controller.lower()  # controller names are case-insensitive, field names are not
        field, _, sub = path.partition(".")
        if not eq or not dot or not field:
            raise CliError(f"{where} is not allowed: must be CONTROLLER.KEY=VALUE, e.g. nmpc.horizon=30")
        if controller not in names:
            raise CliError(f"{where}: controller {controller!r} is not in this run{did_you_mean(controller, names)}: "
                           f"it runs {', '.join(names)}")
        gcls = controller_record(controller).gains_type
        gain_fields = {f.name: f for f in dataclasses.fields(gcls)} if gcls is not None else {}
        signature = inspect.signature(controller_class(controller).__init__).parameters
        keywords = {n: p for n, p in signature.items()
                    if p.kind is p.KEYWORD_ONLY and n not in _BOUND_BY_SCENARIO}
        entry = out.setdefault(controller, {"gains": {}, "options": {}})
        if field in gain_fields:
            default = getattr(gcls(), field)
            if dataclasses.is_dataclass(default):
                sub_fields = {f.name: f for f in dataclasses.fields(default)}
                table = entry["gains"].setdefault(field, {})
                if not isinstance(table, dict):
                    raise CliError(f"{where}: {controller}.{field} is already set as a whole")
                if sub:
                    if sub not in sub_fields:
                        raise CliError(f"{where}: {controller}.{field} has no field {sub!r}"
                                       f"{did_you_mean(sub, sub_fields)}: allowed are {', '.join(sub_fields)}")
                    table[sub] = _parse_value(text, getattr(default, sub), sub_fields[sub].type, where,
                                              f"{controller}.{field}.{sub}")
                else:  # one word: that class with its first field set, its own defaults for the rest
                    first = next(iter(sub_fields))
                    try:
                        whole = type(default)(**{first: text.strip()})
                    except (TypeError, ValueError) as exc:
                        raise CliError(f"{where}: {exc}") from None
                    entry["gains"][field] = dataclasses.asdict(whole)
            elif sub:
                raise CliError(f"{where}: {controller}.{field} has no fields: give {controller}.{field}=VALUE")
            else:
                entry["gains"][field] = _parse_value(text, default, gain_fields[field].type, where,
                                                     f"{controller}.{field}")
        elif field in keywords and not sub:
            p = keywords[field]
            default = None if p.default is inspect.Parameter.empty else p.default
            entry["options"][field] = _parse_value(text, default, p.annotation, where, f"{controller}.{field}")
        else:
            allowed = [*gain_fields, *keywords]
            raise CliError(f"{where}: {controller} has no option {field!r}{did_you_mean(field, allowed)}: "
                           f"allowed are {', '.join(allowed)}")
        try:
            build_gains(controller, entry["gains"])
        except (TypeError, ValueError) as exc:
            raise CliError(f"{where}: {exc}") from None
    return out


def controller_specs(controllers, options: dict) -> list:
    """``controllers`` with each named one that has ``options`` (from :func:`parse_controller_options`)
    as a :class:`~studies.experiment.specs.ControllerSpec` carrying them."""
    from ..experiment.specs import ControllerSpec

    return [ControllerSpec(c, gains=options[c]["gains"], options=options[c]["options"])
            if isinstance(c, str) and c in options else c for c in controllers]


def options_text(items) -> str:
    """The ``--option`` items as the header shows them (``nmpc.horizon=30, ...``)."""
    return ", ".join(item.strip() for item in items)


def run_config_hash(scenario, controller_options: dict | None = None) -> str:
    """:func:`scenario_hash`, with the controllers' ``--option`` values when there are any (absent
    otherwise, so the hash of an unchanged run stands)."""
    from ..run.store import config_hash

    d = scenario.to_dict()
    d.pop("description", None)
    if controller_options:
        d["controller_options"] = controller_options
    return config_hash(d)


def json_safe(value):
    """``value`` with every non-finite float (``nan``: undefined, ``inf``: never reached) as ``None``,
    which JSON has (``NaN`` and ``Infinity`` are not JSON)."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def display_label(spec) -> str:
    """A controller's name in tables and figures, marked when it sees more than the others:
    ``nmpc (preview)``, ``lq-preview (preview)`` when the controller tracks the reference over its
    horizon (docs/decisions.md#nmpc, docs/decisions.md#information-settings)."""
    from ..experiment.specs import ControllerSpec

    spec = spec if isinstance(spec, ControllerSpec) else ControllerSpec(spec)
    try:
        gains = spec.effective_gains()
    except (ValueError, TypeError):
        return spec.label
    return f"{spec.label} (preview)" if getattr(gains, "preview", False) is True else spec.label


def preview_labels(controllers, information: str = "preview") -> dict[str, str]:
    """Each controller's label mapped to its :func:`display_label` (``{"nmpc": "nmpc (preview)", ...}``);
    in the ``"sample"`` information setting a controller that could preview is ``"nmpc (sample)"``
    (it is held to the current sample), the others map to themselves.

    Parameters
    ----------
    controllers : sequence of ControllerSpec or str
    information : {"preview", "sample"}
        The campaign's information setting (:attr:`studies.experiment.Campaign.information`).
    """
    labels = {(c if isinstance(c, str) else c.label): display_label(c) for c in controllers}
    if information == "sample":
        labels = {k: v.removesuffix(" (preview)") + (" (sample)" if v.endswith(" (preview)") else "")
                  for k, v in labels.items()}
    return labels


def preview_note(labels: dict[str, str]) -> str | None:
    """The header line that says which controllers preview the reference (None when none does)."""
    preview = [v for v in labels.values() if v.endswith("(preview)")]
    if not preview:
        return None
    return (f"  {', '.join(preview)}: sees the reference over its prediction horizon; the others see only "
            "its current sample (docs/decisions.md#nmpc)")


def relabel(table, labels: dict[str, str]):
    """``table`` (runs, comparisons or effects) with its ``controller`` and ``baseline`` columns shown
    through ``labels`` (:func:`preview_labels`); None stays None. The stored results keep the plain labels."""
    if table is None:
        return None
    return table.replace({c: labels for c in ("controller", "baseline") if c in table.columns})


def checkout_root() -> Path:
    """The folder above the packages: a checkout's root when running from one."""
    return Path(__file__).resolve().parents[2]


def packaged_root() -> Path:
    """Where a wheel keeps the shipped files (``studies/_shipped``, written by ``setup.py`` build_py)."""
    from importlib import resources

    return Path(str(resources.files("studies") / "_shipped"))


def shipped_file(relative) -> Path:
    """A file the README names beside the packages (``examples/...``, ``tests/golden/...``,
    ``docs/...``): the checkout's when running from one, else the copy a wheel carries in
    ``studies/_shipped`` (``setup.py``).

    Raises
    ------
    FileNotFoundError
        Neither has it.
    """
    relative = Path(relative)
    for root in (checkout_root(), packaged_root()):
        if (root / relative).exists():
            return root / relative
    raise FileNotFoundError(f"{relative} is neither in a checkout nor in the installed package")


def input_file(text: str, command: str) -> tuple[Path, bool]:
    """The file ``crane <command> FILE`` reads, and whether it is a shipped example.

    ``text`` as given when it exists. Otherwise a shipped file named by its README path
    (``examples/paper_claims.toml``) or by its path inside ``examples/`` (``paper_claims.toml``,
    ``robustness/quick.toml``, ``.toml`` optional) is taken from the checkout or, installed from
    a wheel, from the package, with one line on stderr saying which file is used. Anything else
    is returned unchanged, so the command's reader reports it missing in its usual line.

    Parameters
    ----------
    text : str
        The command-line argument.
    command : str
        The subcommand, for the message (``study``, ``tune``, ``robustness``).

    Returns
    -------
    path : Path
    shipped : bool
        True when the file is a shipped copy (its folder is not the user's to write in: the
        command writes under ``results/<command>/``).
    """
    given = Path(text)
    if given.exists() or given.is_absolute() or ".." in given.parts or not text.strip():
        return given, False
    names = [given] if given.parts[0] in ("examples", "docs") else [Path("examples") / given]
    if given.suffix != ".toml":
        names = [n.with_name(n.name + ".toml") for n in names] + names
    for name in names:
        try:
            found = shipped_file(name)
        except FileNotFoundError:
            continue
        if found.is_file():
            print(f"crane {command}: {text} is not in {Path.cwd()}; using the shipped {name.as_posix()} "
                  f"({found})", file=sys.stderr, flush=True)
            return found, True
    return given, False

"""What the ``crane`` subcommands share: argument types that give one line naming what is allowed,
the common options, and scenario resolution."""

from __future__ import annotations

import argparse

__all__ = ["controller_name", "scenario_name", "int_at_least", "float_above", "scenarios_help",
           "add_model_option", "add_common", "resolve_scenarios"]


def controller_name(text: str) -> str:
    """Argument type: a registered controller name (one line naming the allowed ones otherwise)."""
    from ..experiment.specs import available_controllers

    allowed = available_controllers()
    if text not in allowed:
        raise argparse.ArgumentTypeError(f"unknown controller {text!r}: allowed are {', '.join(allowed)}")
    return text


def scenario_name(text: str) -> str:
    """Argument type: a scenario name, with or without version, resolved to the versioned name."""
    from ..experiment.scenarios import get_scenario

    try:
        return get_scenario(text).name
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def int_at_least(lo: int):
    """Argument type factory: an integer ``>= lo``."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or v < lo:
            raise argparse.ArgumentTypeError(f"{text!r} is not allowed: must be an integer >= {lo}")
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


def scenarios_help() -> str:
    """The known scenarios and their descriptions, for ``--help``."""
    from ..experiment.scenarios import SCENARIOS

    return "; ".join(f"{n}: {s.description}" for n, s in SCENARIOS.items())


def add_model_option(p):
    """Add ``--model faithful|consistent`` to parser ``p``."""
    p.add_argument("--model", choices=("faithful", "consistent"), default=None,
                   help="plant (and design) model variant: faithful = as printed (default), consistent = "
                        "Newton's law for the whole system (SPEC §1); the scenario names get -consistent")


def add_common(p):
    """Add the options ``compare`` shares (``--seeds``, ``--entry``, ``--no-progress``, ``--model``)."""
    p.add_argument("--seeds", type=int_at_least(1), default=1, metavar="N",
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


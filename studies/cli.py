"""The ``crane`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, fields

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """Bad arguments: one line naming the argument and what is allowed, exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _add_model_command(sub):
    from ocp_crane import CraneParams

    p = sub.add_parser("model", help="print the crane parameters, state layout and natural frequencies",
                       description="Print the crane parameters, the state layout and the natural "
                                   "frequencies [Hz] of the model linearized at rest.")
    for f in fields(CraneParams):
        kind = {"int": int, "str": str}.get(f.type if isinstance(f.type, str) else f.type.__name__, float)
        p.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, type=kind, default=None,
                       metavar=f.name.upper(), help=f"override CraneParams.{f.name} (default {f.default!r})")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd_model)


def _cmd_model(args) -> int:
    from ocp_crane import CraneModel, CraneParams

    overrides = {f.name: getattr(args, f.name) for f in fields(CraneParams) if getattr(args, f.name) is not None}
    try:
        params = CraneParams(**overrides)
    except ValueError as exc:
        print(f"crane model: error: {exc}", file=sys.stderr)
        return 2
    model = CraneModel(params)
    free = model.natural_frequencies("free")
    fixed = model.natural_frequencies("fixed")
    if args.json:
        print(json.dumps({
            "model_variant": params.model,
            "params": asdict(params),
            "derived": {"mass_per_length": params.mass_per_length,
                        "added_mass_per_length": params.added_mass_per_length,
                        "drag_coefficient": params.drag_coefficient},
            "state_labels": list(model.state_labels),
            "natural_frequencies_hz": {"trolley_free": free.tolist(), "trolley_fixed": fixed.tolist()},
        }, indent=2))
        return 0
    print(f"Crane model, variant: {params.model}")
    for f in fields(params):
        print(f"  {f.name:<20} {getattr(params, f.name)!r}")
    print(f"  {'m_a (added mass)':<20} {params.added_mass_per_length:.4g} kg/m")
    print(f"  {'k_d (drag)':<20} {params.drag_coefficient:.4g} N s^2/m^3")
    print(f"State ({model.nx}): " + ", ".join(model.state_labels))
    print("Natural frequencies [Hz]")
    print("  trolley free : " + ", ".join(f"{v:.4g}" for v in free))
    print("  trolley fixed: " + ", ".join(f"{v:.4g}" for v in fixed))
    return 0


# Modules that add subcommands: each has ``add_commands(subparsers)``. Keeping them apart
# lets each command live beside the code it drives.
_COMMAND_MODULES = ("studies.commands", "studies.campaign_cli", "studies.docs_cli")


def build_parser() -> argparse.ArgumentParser:
    """The ``crane`` argument parser with all its subcommands."""
    import importlib

    parser = _Parser(prog="crane", description="ocp-crane: compare controllers on a deep-sea crane.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_model_command(sub)
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.add_commands(sub)
    return parser


def main(argv=None) -> int:
    """Entry point of the ``crane`` console script."""
    from ocp_crane._cache import CacheError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except CacheError as exc:  # an untrusted compile cache: one line naming the folder and the fix
        print(f"crane {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

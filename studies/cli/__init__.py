"""The ``crane`` command line."""

from __future__ import annotations

import argparse
import sys

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """Bad arguments: one line naming the argument and what is allowed, exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


# Modules that add subcommands, one per subcommand: each has ``add_commands(subparsers)``.
_COMMAND_MODULES = ("studies.cli.model", "studies.cli.compare", "studies.cli.simulate", "studies.cli.audit",
                    "studies.cli.study", "studies.cli.docs", "studies.cli.tune")


def build_parser() -> argparse.ArgumentParser:
    """The ``crane`` argument parser with all its subcommands."""
    import importlib

    parser = _Parser(prog="crane", description="ocp-crane: compare controllers on a deep-sea crane.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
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
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())

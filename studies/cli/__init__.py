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
                    "studies.cli.study", "studies.cli.docs", "studies.cli.robustness",
                    "studies.cli.tune", "studies.cli.cache", "studies.cli.margins", "studies.cli.verify",
                    "studies.cli.train")


def build_parser() -> argparse.ArgumentParser:
    """The ``crane`` argument parser with all its subcommands."""
    import importlib

    parser = _Parser(prog="crane", description="ocp-crane: compare controllers on a deep-sea crane.")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in _COMMAND_MODULES:
        importlib.import_module(name).add_commands(sub)
    return parser


def _version() -> str:
    import ocp_crane

    return f"crane (ocp-crane) {ocp_crane.__version__}"


def main(argv=None) -> int:
    """Entry point of the ``crane`` console script.

    A :class:`~studies.cli.common.CliError` raised by a subcommand (a bad path, format or
    missing extra, found before anything runs) or an untrusted compile cache is printed as
    one line, exit status 2.
    """
    from ocp_crane.codegen import CacheError

    from .common import CliError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (CliError, CacheError) as exc:  # one line naming the problem and the fix
        print(f"crane {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

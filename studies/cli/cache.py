"""``crane cache adopt DIR``: trust a compile cache that this user did not build, on purpose.

A compile cache holds native code that ``crane`` loads, so only artefacts signed with the
user's own key (``~/.config/ocp-crane``, :mod:`ocp_crane.codegen`) are ever loaded; a cache
folder copied into place (a CI cache restore, a colleague's tarball) is rebuilt, and so is a
cache of the previous format. ``crane cache adopt DIR`` lists what it would sign; with
``--yes`` it signs every artefact of ``DIR`` with the user's key, after which they load as if
built here. Do it only for a folder whose origin you trust as you would trust its code.
"""

from __future__ import annotations

__all__ = ["add_commands"]


def add_commands(subparsers) -> None:
    """Add ``cache`` (``cache adopt DIR``) to the ``crane`` subcommands."""
    p = subparsers.add_parser("cache", help="the compile cache: adopt a cache built elsewhere, on purpose",
                              description="crane loads only compiled artefacts signed with your own key "
                                          "(~/.config/ocp-crane): a cache folder copied into place is rebuilt. "
                                          "'crane cache adopt DIR --yes' signs one on purpose.")
    sub = p.add_subparsers(dest="cache_command", required=True)
    a = sub.add_parser("adopt", help="sign every artefact of a cache folder with your key (after --yes)",
                       description="Sign every compiled artefact of DIR with your key, so that crane loads "
                                   "them: they are native code that runs as you. Without --yes, only list them.")
    a.add_argument("folder", metavar="DIR", help="the cache folder (e.g. ~/.cache/ocp-crane after a restore)")
    a.add_argument("--yes", action="store_true", help="sign them (you trust where DIR came from)")
    a.set_defaults(func=_cmd_adopt)


def _cmd_adopt(args) -> int:
    import os

    from ocp_crane.codegen import adopt_cache, key_dir

    from .common import CliError

    if not os.path.isdir(args.folder):
        raise CliError(f"{args.folder}: no such folder: give the cache folder to adopt")
    # an untrusted folder (someone else's, open to others, below such a folder) is refused as a
    # cache would be: CacheError, one line
    actions = adopt_cache(args.folder, apply=args.yes)
    signed = [a for a in actions if not a[1].startswith("skipped")]
    for path, action in actions:
        print(f"  {action if args.yes else 'would be ' + action}: {path}")
    if args.yes:
        print(f"signed {len(signed)} artefact(s) of {args.folder} with your key ({key_dir()}); "
              f"{len(actions) - len(signed)} skipped")
    else:
        print(f"{len(signed)} artefact(s) of {args.folder} would be signed with your key: they are native code "
              "that crane loads and runs as you; run again with --yes if you trust where the folder came from "
              "(nothing was signed)")
    return 0

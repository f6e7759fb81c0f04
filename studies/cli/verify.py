"""``crane verify FOLDER [--rerun K]``: is a results folder what its campaign computes?

A results folder may come from a colleague, a CI artefact or an old run. Each chunk was
signed with the key of whoever wrote it (:mod:`studies.run.store`), so chunks signed with your
key are yours; a colleague's are *unverified*, which says nothing about them either way.
``crane verify`` rebuilds the campaign from the folder's manifest (nothing from it is run but
the registered controllers and scenarios it names), checks every chunk against the plan (run
indices, labels, draws, seeds, drawn parameters, columns and types) and against your key, and
with ``--rerun K`` re-runs ``K`` chunks chosen at random (unverified ones first; the seed is
printed, ``--seed`` repeats the choice) and compares them bit for bit with what is stored: the
folder is then trusted by evidence, not by signature. Nothing in the folder is written.

Exit status: 0 every stored chunk is the plan's and every re-run chunk is identical; 1 a
chunk is rejected or differs from its re-run (each named); 2 a usage error (no such folder, no
manifest, a manifest that is not a campaign). Why evidence and not signatures:
docs/decisions.md#stored-results-verified.
"""

from __future__ import annotations

from pathlib import Path

from .common import CliError, int_in

__all__ = ["add_commands"]

def add_commands(sub) -> None:
    """Register ``verify`` on the ``crane`` subparsers."""
    p = sub.add_parser("verify", help="check a results folder against its plan and your key; re-run chunks",
                       description="Check every chunk of a results folder against its campaign's plan and your "
                                   "key; with --rerun K, re-run K chunks chosen at random and compare them bit "
                                   "for bit. Writes nothing. Exit 0: confirmed; 1: a chunk is rejected or "
                                   "differs (named); 2: usage error.")
    p.add_argument("folder", type=Path, metavar="FOLDER", help="the output folder of a campaign (its manifest.json)")
    p.add_argument("--rerun", type=int_in(0, 100_000), default=0, metavar="K",
                   help="re-run K chunks chosen at random (unverified first) and compare them bit for bit")
    p.add_argument("--seed", type=int_in(0, 2**63 - 1), default=None, metavar="S",
                   help="seed of the choice of chunks (default: a random one, printed)")
    p.set_defaults(func=_cmd_verify)


def _campaign_of(folder: Path):
    """The campaign of ``folder``'s manifest (CliError, one line, if there is none)."""
    import json

    from ..experiment import Campaign, read_regular
    from ..run.store import MAX_MANIFEST_BYTES

    manifest = folder / "manifest.json"
    if not folder.is_dir():
        raise CliError(f"{folder}: no such folder")
    data = read_regular(manifest, MAX_MANIFEST_BYTES, error=CliError)  # a FIFO or device: refused at once
    if len(data) > MAX_MANIFEST_BYTES:
        raise CliError(f"{manifest}: larger than {MAX_MANIFEST_BYTES >> 20} MiB: not a manifest")
    try:
        doc = json.loads(data.decode("utf-8"))
        campaign = Campaign.from_config(doc["config"]["campaign"])
        return campaign, str(doc.get("name", ""))
    except (ValueError, TypeError, KeyError, AttributeError, RecursionError) as exc:
        raise CliError(f"{manifest}: not a campaign's manifest ({str(exc)[:200]})") from None


def _cmd_verify(args) -> int:
    import random
    import secrets

    from ..run.pipeline import run_chunk
    from ..run.store import ResultStore, StoreError, rows_equal
    from .common import check_compile_cache

    campaign, name = _campaign_of(args.folder)
    plan = campaign.chunks()
    try:  # the configuration as this code resolves it: a folder resolved otherwise is refused
        store = ResultStore(args.folder, config=campaign.resolved_config(), plan=plan, name=name, readonly=True)
    except StoreError as exc:
        raise CliError(str(exc)) from None
    stored = sorted(store.completed())
    unverified = [c for c, _ in store.unverified]
    rejected = dict(store.rejected)
    print(f"{args.folder}: campaign {name!r}, config {store.config_hash[:12]}: {len(stored)} of {len(plan)} chunks "
          f"stored; {len(stored) - len(unverified) - len(rejected)} signed by your key, {len(unverified)} "
          f"unverified (not signed by your key), {len(rejected)} rejected")
    for chunk, why in store.rejected:
        print(f"  rejected chunk {chunk}: {why}")
    differ = []
    if args.rerun:
        seed = secrets.randbelow(2**63) if args.seed is None else args.seed
        rng = random.Random(seed)
        readable = [c for c in stored if c not in rejected]
        first = [c for c in readable if c in set(unverified)]
        rest = [c for c in readable if c not in set(unverified)]
        k = min(args.rerun, len(readable))
        chosen = rng.sample(first, min(k, len(first))) + rng.sample(rest, k - min(k, len(first)))
        chosen.sort()
        print(f"re-running {len(chosen)} chunk(s) {chosen} (seed {seed}; --seed {seed} repeats the choice)")
        check_compile_cache()
        for chunk in chosen:
            fresh = sorted(run_chunk(plan[chunk]), key=lambda r: r["run"])
            kept = sorted(store.read_chunk(chunk), key=lambda r: r["run"])
            if rows_equal(kept, fresh):
                print(f"  chunk {chunk}: identical bit for bit")
            else:
                differ.append(chunk)
                print(f"  chunk {chunk}: DIFFERS from its re-run ({_first_difference(kept, fresh)})")
    if rejected or differ:
        bad = sorted(set(rejected) | set(differ))
        print(f"not confirmed: chunk(s) {bad} are not what this campaign computes")
        return 1
    if args.rerun:
        print(f"confirmed: every stored chunk is the plan's and {len(chosen)} re-run chunk(s) are identical"
              + (f"; {len(unverified)} chunk(s) are not signed by your key" if unverified else ""))
    else:
        print("every stored chunk is the plan's" + (f"; {len(unverified)} chunk(s) are not signed by your key: "
                                                    "--rerun K confirms them by evidence" if unverified else ""))
    return 0


def _first_difference(kept: list, fresh: list) -> str:
    """The first run and column where ``kept`` and ``fresh`` differ, one phrase."""
    import math

    for a, b in zip(kept, fresh):
        for key in a:
            x, y = a[key], b.get(key)
            if x != y and not (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y)):
                return f"run {a.get('run')}: {key} stored {x!r}, re-run {y!r}"
    return "the rows differ"

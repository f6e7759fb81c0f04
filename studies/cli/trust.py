"""Which Dask scheduler a command may connect to: the one rule of every command with an executor.

A Dask scheduler is trusted code: the results it sends back are unpickled in this process,
so connecting to a scheduler someone else runs lets them run anything as you. The files a
command reads (study files, tuning files) may come from anyone, so:

- the address of a scheduler comes from the command line (``--address``), or from the
  file's ``[executor] address`` only when the person running the command says so
  (``--trust-address``); a file's address without the flag is refused before anything
  runs (one line, exit 2), and ``--check`` validates without connecting;
- an address is ``tcp://host:port`` or ``tls://host:port``; TLS files (``--tls-ca-file``,
  ``--tls-cert``, ``--tls-key``) must be readable PEM files (loaded into a TLS context before
  anything runs) and are for a scheduler at a ``tls://`` address;
- ``--executor dask`` without an address starts a LocalCluster that only this process
  can join (TLS with throwaway credentials, :class:`studies.run.executors.DaskExecutor`).

Every command with an executor adds its options with :func:`add_executor_options`, decides
with :func:`resolve_executor` and opens it with :func:`open_executor` (the only caller of
:func:`studies.run.executors.make_executor` in the command line; ``tests/test_trust.py``
checks both for every command). ``crane robustness`` runs in its own process and its file
cannot name an executor (an ``[executor]`` table is refused).
"""

from __future__ import annotations

import re
import sys
from dataclasses import replace
from pathlib import Path

__all__ = ["add_executor_options", "resolve_executor", "open_executor", "check_address", "TRUST_OPTIONS"]

#: The options :func:`add_executor_options` adds (every command with ``--executor`` has them all).
TRUST_OPTIONS = ("--executor", "--address", "--trust-address", "--tls-ca-file", "--tls-cert", "--tls-key",
                 "--worker-timeout")
_ADDRESS = re.compile(r"^(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9][A-Za-z0-9.-]{0,252}):([0-9]{1,5})$")


def add_executor_options(p, *, file_kind: str) -> None:
    """Add the executor options of :data:`TRUST_OPTIONS` to parser ``p``.

    Parameters
    ----------
    p : argparse.ArgumentParser
    file_kind : str
        What the command reads (``"study file"``, ``"tuning file"``), for the help.
    """
    from ..experiment.settings import EXECUTOR_KINDS

    p.add_argument("--executor", choices=EXECUTOR_KINDS, default=None,
                   help="override [executor] kind (dask without --address starts a LocalCluster only this "
                        "process can join)")
    p.add_argument("--address", default=None, metavar="URL",
                   help="Dask scheduler address, tcp://host:port or tls://host:port (implies --executor dask). "
                        "A scheduler is trusted code: what it returns is unpickled here")
    p.add_argument("--trust-address", action="store_true",
                   help=f"connect to the [executor] address of the {file_kind} (never done without this flag)")
    p.add_argument("--tls-ca-file", default=None, metavar="FILE", help="Dask TLS: certificate authority file")
    p.add_argument("--tls-cert", default=None, metavar="FILE", help="Dask TLS: client certificate file")
    p.add_argument("--tls-key", default=None, metavar="FILE",
                   help="Dask TLS: client private key file (if not in --tls-cert)")
    from ..run.executors import DEFAULT_WORKER_TIMEOUT
    from .common import float_above

    p.add_argument("--worker-timeout", type=float_above(0.0, strict=True), default=DEFAULT_WORKER_TIMEOUT,
                   metavar="S", help="Dask: stop after S seconds with no usable worker (all died or left), keeping "
                                     f"what is stored for resume (default {DEFAULT_WORKER_TIMEOUT:g})")
    p.set_defaults(trust_rule=True)


def check_address(text, where: str) -> str:
    """``text`` if it is a ``tcp://`` or ``tls://`` ``host:port`` address, else a one-line :class:`CliError`."""
    from .common import CliError

    ok = isinstance(text, str) and _ADDRESS.match(text)
    if not ok or not 1 <= int(ok.group(3)) <= 65535:
        shown = repr(text)[:80]
        raise CliError(f"{where} = {shown} is not a scheduler address: must be tcp://host:port or tls://host:port "
                       "(port 1-65535)")
    return text


def resolve_executor(args, settings, source, *, check: bool = False):
    """Apply the command line to a file's executor settings under the trust rule.

    Parameters
    ----------
    args : argparse.Namespace
        With the options of :func:`add_executor_options` (and optionally ``workers``).
    settings : studies.experiment.settings.ExecutorSettings
        The file's ``[executor]``.
    source : str or Path
        The file, for messages.
    check : bool
        Validating only (``--check``): a file's address is reported, not refused, and never used.

    Returns
    -------
    (ExecutorSettings, dict or None)
        The settings to run with (``address`` only from the command line or a trusted file)
        and the TLS files for :class:`distributed.Security` (``None`` without them).

    Raises
    ------
    CliError
        A file's address without ``--trust-address``, a malformed address, a missing TLS
        file, or TLS options without an address.
    """
    from .common import CliError

    if args.address is not None:  # an empty one too: never a silent fall-back to the file's
        check_address(args.address, "--address")
    kind = "dask" if args.address else (args.executor or settings.kind)
    from_file = settings.address if kind == "dask" and not args.address else None
    if from_file:
        check_address(from_file, f"{source}: [executor] address")
        if check and not args.trust_address:
            print(f"note: {source}: [executor] address = {from_file!r} is used only with --trust-address",
                  file=sys.stderr)
        elif not args.trust_address:
            raise CliError(f"{source}: [executor] address = {from_file!r} is not used without confirmation: a Dask "
                           "scheduler runs code in this process (its results are unpickled); pass --trust-address "
                           "if you trust it, or choose --executor local")
    address = args.address or (from_file if args.trust_address else None)
    workers = getattr(args, "workers", None) or settings.workers
    tls = {k: getattr(args, k) for k in ("tls_ca_file", "tls_cert", "tls_key") if getattr(args, k)}
    for k, v in tls.items():
        if not Path(v).is_file():
            raise CliError(f"--{k.replace('_', '-')} {v}: no such file")
    if tls and not address:
        raise CliError("--tls-* options are for a scheduler at an address (--address, or the file's with "
                       "--trust-address): the local cluster of --executor dask makes its own credentials")
    if tls:
        _check_tls_files(tls, address)
    if kind == "dask":  # the [dist] extra, checked before anything runs
        from .common import require_extra

        require_extra("distributed", "dist", "the dask executor")
        if not address:
            require_extra("cryptography", "dist", "the dask executor's local cluster (its TLS credentials)")
    try:
        return replace(settings, kind=kind, address=address, workers=workers), tls or None
    except ValueError as exc:  # the settings check themselves: --workers beyond the limit
        raise CliError(str(exc)) from None


def _check_tls_files(tls: dict, address: str) -> None:
    """Load the TLS files into a context now, so a wrong file is one line before anything runs.

    Raises
    ------
    CliError
        An unreadable file, one that is not a PEM certificate (or key), a key that does not
        match its certificate, or TLS files with a ``tcp://`` address.
    """
    import ssl

    from .common import CliError

    if address.startswith("tcp://"):
        raise CliError(f"--address {address} is plain tcp:// but --tls-* files were given: use the scheduler's "
                       "tls:// address (or drop the TLS files if the scheduler really has no TLS)")
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    option, path = "--tls-ca-file", tls.get("tls_ca_file")
    try:
        if path is not None:
            ctx.load_verify_locations(cafile=path)
        if "tls_cert" in tls or "tls_key" in tls:
            option, path = "--tls-cert", tls.get("tls_cert", tls.get("tls_key"))
            ctx.load_cert_chain(path, tls.get("tls_key"))
    except ssl.SSLError as exc:
        what = "a PEM certificate authority" if option == "--tls-ca-file" else \
            "a PEM certificate with its private key (or the key in --tls-key matching it)"
        raise CliError(f"{option} {path}: not {what} ({exc.reason or exc})") from None
    except OSError as exc:
        raise CliError(f"{option} {path}: cannot read it ({exc.strerror or exc})") from None


def open_executor(settings, security: dict | None = None, *, worker_timeout: float | None = None):
    """The executor of ``settings`` (from :func:`resolve_executor`), a context manager.

    ``worker_timeout`` (``--worker-timeout``) is for Dask: seconds with no usable worker
    before the command stops (:class:`studies.run.executors.WorkersLost`).

    Raises
    ------
    studies.run.executors.ExecutorError
        The scheduler cannot be reached (one line).
    """
    from ..run.executors import make_executor

    opts = {"security": security} if security else {}
    if settings.kind == "dask" and worker_timeout is not None:
        opts["worker_timeout"] = worker_timeout
    return make_executor(settings.kind, workers=settings.workers, address=settings.address, **opts)

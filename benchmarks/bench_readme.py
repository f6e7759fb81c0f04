"""Run a README command as a new user would and time it: exit code, first-output latency, wall and CPU.

The first-output latency is the time from starting the command to the first byte it writes on
stdout or stderr (what a user waits before knowing that something happens). CPU time is the
command's and every child process it waited for (``os.wait4``), so a process pool's workers count.

One command, as the README writes it (``crane`` is replaced by ``<python> -m studies.cli`` and a
leading ``python`` by this interpreter, so a checkout runs it with ``PYTHONPATH=<checkout>``)::

    PYTHONPATH=$PWD python benchmarks/bench_readme.py 'crane model --json'

Every command of the README in order, in a folder (a fresh clone), as a Markdown table::

    PYTHONPATH=/tmp/clone python benchmarks/bench_readme.py --all --cwd /tmp/clone --log /tmp/readme-logs

``--limit S`` interrupts a command after ``S`` seconds with SIGINT to its process group (what
Ctrl-C in a terminal does; every resumable command handles it), for the commands that run much
longer (``crane tune examples/tune_paper.toml``); the row then says how long the command took to
stop after it (killed with SIGKILL when it has not stopped ``--grace`` seconds later). Nothing here
is a test: it prints measurements.
"""

from __future__ import annotations

import argparse
import os
import re
import selectors
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

#: The README's commands in the order a user meets them, with the placeholders of the "More
#: commands" table filled in (``C [C ...]``, ``S``, ``FOLDER``, ``K``) and each optional flag run once.
#: ``bash .ci/run`` and the venv set-up are not here: CI is measured on its own, and the fresh-venv
#: install was measured once (it downloads every dependency).
README_COMMANDS = (
    "crane --version",
    "crane model",
    "crane model --json",
    "crane compare",
    "crane compare --quick",
    "crane simulate --controller pid proposed --scenario random --plot --animate",
    "crane audit",
    "crane study examples/paper_claims.toml",
    "crane verify results/study/paper-claims --rerun 2",
    "crane robustness examples/robustness/quick.toml",
    "crane tune examples/tune_paper.toml",
    "crane compare --gains results/tune/tune-paper/tuned/*.toml",
    "crane docs --profile fast",
    "python -c \"from studies.cli.common import shipped_file; print(shipped_file('examples'))\"",
)


@dataclass
class Timing:
    """One command's measurements (seconds; ``first_output`` is ``None`` when it wrote nothing)."""

    command: str
    exit_code: int
    first_output: float | None
    wall: float
    cpu: float
    load_before: float
    load_after: float
    interrupted: bool
    stopped_after: float | None  # seconds from SIGINT to the exit (None: not interrupted, or killed)
    first_line: str
    last_line: str


def as_run(command: str, python: str = sys.executable) -> str:
    """The shell command that runs a README ``command`` without an installed ``crane`` script."""
    command = re.sub(r"^crane(?=\s|$)", f"{shlex.quote(python)} -m studies.cli", command.strip())
    return re.sub(r"^python3?(?=\s)", shlex.quote(python), command)


def _lines(data: bytes) -> list[str]:
    return [line for line in data.decode(errors="replace").splitlines() if line.strip()]


def _terminal_signals() -> None:
    """In the child: Ctrl-C and Ctrl-\\ as a terminal delivers them. A process started in the
    background of a non-interactive shell (``cmd &``, ``nohup``) inherits SIGINT and SIGQUIT
    ignored, and Python then installs no KeyboardInterrupt handler: the measured command would
    never see the SIGINT of ``--limit``."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGQUIT, signal.SIG_DFL)


def run_timed(command: str, cwd: str | None = None, limit: float | None = None, log: Path | None = None,
              grace: float = 60.0) -> Timing:
    """Run ``command`` (a README command, see :func:`as_run`) through bash in ``cwd`` and time it.

    Parameters
    ----------
    limit : float, optional
        Seconds after which the command's process group gets SIGINT (then SIGKILL ``grace`` s later).
    log : Path, optional
        File that receives everything the command wrote (stdout and stderr, interleaved).
    """
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.Popen(["bash", "-c", as_run(command)], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, start_new_session=True,
                            preexec_fn=_terminal_signals)
    selector = selectors.DefaultSelector()
    for stream in (proc.stdout, proc.stderr):
        os.set_blocking(stream.fileno(), False)
        selector.register(stream, selectors.EVENT_READ)
    first_output, output, interrupted, killed = None, bytearray(), False, False
    while selector.get_map():
        elapsed = time.perf_counter() - t0
        if limit is not None and not interrupted and elapsed > limit:
            os.killpg(proc.pid, signal.SIGINT)
            interrupted = True
        if interrupted and not killed and elapsed > limit + grace:
            os.killpg(proc.pid, signal.SIGKILL)
            killed = True
        for key, _ in selector.select(timeout=0.5):
            chunk = key.fileobj.read1(65536) if hasattr(key.fileobj, "read1") else key.fileobj.read(65536)
            if not chunk:
                selector.unregister(key.fileobj)
                continue
            if first_output is None:
                first_output = time.perf_counter() - t0
            output.extend(chunk)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if log is not None:
        log.write_bytes(bytes(output))
    lines = _lines(bytes(output))
    return Timing(command=command, exit_code=proc.returncode, first_output=first_output, wall=wall,
                  cpu=usage.ru_utime + usage.ru_stime, load_before=load_before, load_after=os.getloadavg()[0],
                  interrupted=interrupted, stopped_after=wall - limit if interrupted and not killed else None,
                  first_line=lines[0][:100] if lines else "",
                  last_line=lines[-1][:100] if lines else "")


HEADER = ("| command | exit | first output (s) | wall (s) | CPU (s) | load before / after |\n"
          "| --- | --- | --- | --- | --- | --- |")


def row(t: Timing) -> str:
    """A Markdown table row of ``t``."""
    first = "none" if t.first_output is None else f"{t.first_output:.2f}"
    code = str(t.exit_code)
    if t.interrupted:
        code += (" (killed: SIGINT did not stop it)" if t.stopped_after is None
                 else f" (SIGINT, stopped {t.stopped_after:.1f} s later)")
    return (f"| `{t.command}` | {code} | {first} | {t.wall:.1f} | {t.cpu:.1f} | "
            f"{t.load_before:.2f} / {t.load_after:.2f} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", nargs="?", help="one README command, as written (omit with --all)")
    parser.add_argument("--all", action="store_true", help="every command of README_COMMANDS, in order")
    parser.add_argument("--cwd", help="the folder to run in (a fresh clone); default: this one")
    parser.add_argument("--limit", type=float, help="interrupt (SIGINT) a command after this many seconds")
    parser.add_argument("--grace", type=float, default=60.0, help="seconds after SIGINT before SIGKILL (default 60)")
    parser.add_argument("--log", help="folder for one log file per command")
    parser.add_argument("--only", nargs="+", type=int, help="with --all: run only these indices of the list (0-based)")
    args = parser.parse_args(argv)
    if bool(args.all) == bool(args.command):
        parser.error("give one command or --all")
    commands = README_COMMANDS if args.all else (args.command,)
    indices = args.only if args.only is not None else range(len(commands))
    log_dir = Path(args.log) if args.log else None
    if log_dir:
        log_dir.mkdir(parents=True, exist_ok=True)
    print(f"python {sys.executable}; cwd {args.cwd or os.getcwd()}; PYTHONPATH={os.environ.get('PYTHONPATH', '')}; "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}", flush=True)
    print(HEADER, flush=True)
    for i in indices:
        log = log_dir / f"{i:02d}.log" if log_dir else None
        t = run_timed(commands[i], cwd=args.cwd, limit=args.limit, log=log, grace=args.grace)
        print(row(t), flush=True)
        print(f"<!-- {i}: first line: {t.first_line!r}; last line: {t.last_line!r} -->", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

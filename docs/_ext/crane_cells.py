"""Sphinx extension: run a page's code cells in the build's own process, no notebook kernel.

A page writes its code as ``crane-cell`` blocks (MyST: a fenced block ```` ```{crane-cell} ````);
the cells of one page share one namespace and run in order while the page is read. Each cell
is shown with what it printed, the value of its last expression (as a notebook shows it) and
the matplotlib figures it left open (saved under ``_generated/cells/``, then closed).

Nothing starts a kernel or a subprocess, so nothing can wait for one: a cell has a timeout
(``crane_cell_timeout`` seconds, 600 by default, enough for a loaded machine; ``:timeout:``
per cell), and a cell that fails or times out stops the build with one line naming the page,
the cell and the cause. A progress line per page goes to stderr.
"""

from __future__ import annotations

import ast
import contextlib
import io
import signal
import sys
import threading
import time
from pathlib import Path

from docutils import nodes
from docutils.parsers.rst import directives
from sphinx.errors import ExtensionError
from sphinx.util.docutils import SphinxDirective

__all__ = ["CellTimeout", "run_cell", "setup"]


class CellTimeout(Exception):
    """A cell ran longer than its timeout."""


@contextlib.contextmanager
def _deadline(seconds: float):
    """Raise :class:`CellTimeout` in the block after ``seconds`` (main thread; elsewhere no limit)."""
    if threading.current_thread() is not threading.main_thread() or seconds <= 0:
        yield
        return

    def expired(signum, frame):
        raise CellTimeout(f"timed out after {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def run_cell(code: str, namespace: dict, *, filename: str = "<cell>", timeout: float = 600.0) -> tuple[str, object]:
    """Run ``code`` in ``namespace``: what it printed and the value of its last expression (or ``None``).

    Raises
    ------
    CellTimeout
        After ``timeout`` seconds.
    Exception
        Whatever the code raised.
    """
    tree = ast.parse(code, filename=filename)
    last = tree.body.pop() if tree.body and isinstance(tree.body[-1], ast.Expr) else None
    out = io.StringIO()
    with _deadline(timeout), contextlib.redirect_stdout(out):
        exec(compile(tree, filename, "exec"), namespace)  # noqa: S102  (the docs' own code)
        value = None if last is None else eval(compile(ast.Expression(last.value), filename, "eval"), namespace)
    return out.getvalue(), value


class CraneCell(SphinxDirective):
    """``crane-cell``: run the block (see the module docstring); ``:timeout:`` seconds."""

    has_content = True
    option_spec = {"timeout": directives.positive_int}

    def run(self):
        env, docname = self.env, self.env.docname
        state = env.temp_data.setdefault("crane_cells", {"namespace": {"__name__": f"crane_cell_{docname}"},
                                                         "count": 0, "start": time.perf_counter()})
        state["count"] += 1
        n = state["count"]
        if n == 1:
            print(f"crane docs: running the cells of {docname} ...", file=sys.stderr, flush=True)
        code = "\n".join(self.content)
        where = f"{docname}, cell {n} (line {self.lineno})"
        timeout = float(self.options.get("timeout", env.config.crane_cell_timeout))
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        try:
            printed, value = run_cell(code, state["namespace"], filename=f"{docname}:cell{n}", timeout=timeout)
        except CellTimeout as exc:
            raise ExtensionError(f"crane docs: {where}: {exc}") from None
        except Exception as exc:  # the page's code failed: one line, the build stops
            detail = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise ExtensionError(f"crane docs: {where}: {type(exc).__name__}: {detail}") from None
        out = [nodes.literal_block(code, code, language="python", classes=["crane-cell-input"])]
        shown = printed + ("" if value is None else repr(value) + "\n")
        if shown.strip():
            out.append(nodes.literal_block(shown, shown.rstrip("\n"), language="text", classes=["crane-cell-output"]))
        folder = Path(env.srcdir) / "_generated" / "cells"
        for num in plt.get_fignums():
            folder.mkdir(parents=True, exist_ok=True)
            name = f"{docname.replace('/', '_')}-{n}-{num}.png"
            plt.figure(num).savefig(folder / name, dpi=110)
            out.append(nodes.image(uri=f"/_generated/cells/{name}", alt=f"figure of cell {n}"))
        plt.close("all")
        return out


def _report(app, docname, source):
    state = app.env.temp_data.get("crane_cells")
    if state:
        print(f"crane docs: {docname}: {state['count']} cells in {time.perf_counter() - state['start']:.1f} s",
              file=sys.stderr, flush=True)


def setup(app):
    """Register ``crane-cell`` and ``crane_cell_timeout`` [s]."""
    app.add_config_value("crane_cell_timeout", 600, "env")
    app.add_directive("crane-cell", CraneCell)
    app.connect("doctree-read", lambda app, doctree: _report(app, app.env.docname, None))
    return {"version": "1", "parallel_read_safe": False, "parallel_write_safe": True}

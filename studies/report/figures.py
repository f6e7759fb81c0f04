"""Figures in the paper's style: per scenario, trajectories, tracking error and the input.

One figure per scenario, four panels sharing the time axis: the trolley position with the
reference (dashed), the tracking error ``e = x - x_d`` (symmetric-log axis: linear within
±1 cm, so a 1.2 m step and millimetre steady-state errors are both readable), the load's
tip deflection ``w(L)``, and the applied input ``u`` with the bounds ``±u_max`` dotted.
Controllers differ by colour *and* line style (readable in grey print). A controller whose
input chatters is drawn in the input panel as its envelope (min-max over 1 s, shaded) with
its 1 s mean, under the others, so it no longer hides them. Drawn with matplotlib's Agg
canvas directly (no ``pyplot``, no global backend switch), so it works headless and in
threads; the format follows the file's suffix (PNG, PDF, SVG).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ..result import Result

__all__ = ["plot_runs", "plot_scenarios", "series_styles", "FIGURE_FORMATS"]

#: Line colours per controller name (others cycle through a fallback palette).
COLORS = {"pid": "tab:blue", "lqr": "tab:orange", "hsmc": "tab:green", "nnsmc": "tab:purple",
          "proposed": "tab:red", "nmpc": "tab:brown"}
#: Line styles per controller name, so that curves differ without colour.
STYLES = {"pid": "-", "lqr": "--", "hsmc": "-.", "nnsmc": ":", "proposed": "-", "nmpc": (0, (5, 1, 1, 1))}
#: Colours of controllers without one of their own (plug-ins), in order of appearance; reused with
#: another line style once every one is taken.
PALETTE = ("tab:cyan", "tab:olive", "tab:pink", "tab:gray", "black", "gold", "teal", "navy")
#: Line styles tried in turn for a colour already taken (a variant of a controller, a reused colour).
LINE_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1)), (0, (3, 1, 1, 1, 1, 1)), (0, (1, 1)), (0, (6, 3)))
#: Markers of a controller's variants (``pid-tuned``, ``proposed-nn-off``), one per variant of a base.
VARIANT_MARKERS = ("o", "s", "^", "D", "v", "x", "P", "*")
#: Formats :func:`plot_scenarios` writes (``fmt``) and the CLI accepts.
FIGURE_FORMATS = ("png", "pdf", "svg")
#: Envelope window of a chattering input [s].
_ENVELOPE = 1.0


def chatters(result: Result, *, threshold: float = 1.0) -> bool:
    """True when the input reverses often and by much: ``sum |du|`` per second of run
    exceeds ``threshold`` times the input range ``u_max - u_min`` (``|du|`` summed only where
    the increment changes sign, so a smooth ramp never chatters). On the paper's random
    disturbance PID, LQR and HSMC stay below 0.4 (input noise of 10-20 N a sample) and the
    bang-bang-like NN-SMC and proposed inputs reach about 7.

    Parameters
    ----------
    result : Result
    threshold : float
        Reversing variation per second, as a fraction of the input range [1/s].
    """
    u = np.asarray(result.inputs[:-1], dtype=float)
    if u.size < 3 or not np.all(np.isfinite(u)):
        return False
    du = np.diff(u)
    reversing = np.abs(du[1:])[np.sign(du[1:]) * np.sign(du[:-1]) < 0]
    seconds = max(float(result.time[-1] - result.time[0]), result.dt)
    return float(reversing.sum()) / seconds > threshold * (result.u_max - result.u_min)


def _envelope(t, u, dt):
    """Min, max and mean of ``u`` over a sliding window of :data:`_ENVELOPE` seconds."""
    n = max(1, int(round(_ENVELOPE / dt)))
    pad = np.pad(u, (n // 2, n - 1 - n // 2), mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, n)
    return win.min(axis=1), win.max(axis=1), win.mean(axis=1)


def _base(name: str) -> str | None:
    """The shipped controller that ``name`` varies (``pid-tuned`` -> ``pid``), or None."""
    if name in COLORS:
        return name
    bases = [b for b in COLORS if name.startswith(b + "-")]
    return max(bases, key=len) if bases else None


def series_styles(names: Sequence[str]) -> dict:
    """Colour, line style and marker of each series, distinct for every name (as many as 64 plug-ins).

    A shipped controller has its own colour and style (:data:`COLORS`, :data:`STYLES`); a variant
    of one (``pid-tuned``, ``proposed-nn-off``: the base name, a hyphen, a suffix) keeps its
    base's colour with the next free line style and a marker of its own, so a tuned controller
    reads as its base's kin; any other name takes the next :data:`PALETTE` colour, and once
    every colour is taken, a colour again with a line style not yet drawn in it.

    Parameters
    ----------
    names : sequence of str
        Series names in drawing order (repeats get the first one's style).

    Returns
    -------
    dict
        ``name -> (color, linestyle, marker)``; ``marker`` is None for a base controller and a plug-in.
    """
    out, taken, variants = {}, set(), {}
    colors = iter([c for c in PALETTE] * len(LINE_STYLES))
    for name in dict.fromkeys(names):
        base = _base(name)
        marker = None
        if base == name:
            color, ls = COLORS[name], STYLES.get(name, "-")
        elif base is not None:
            color, ls = COLORS[base], None
            marker = VARIANT_MARKERS[variants.setdefault(base, 0) % len(VARIANT_MARKERS)]
            variants[base] += 1
        else:
            color, ls = next(colors, "tab:gray"), None
        if ls is None or (color, ls) in taken:
            free = [s for s in LINE_STYLES if (color, s) not in taken]
            ls = free[0] if free else LINE_STYLES[len(out) % len(LINE_STYLES)]
        taken.add((color, ls))
        out[name] = (color, ls, marker)
    return out


def plot_runs(results: Sequence[Result], *, title: str = "", path=None, dpi: int = 120):
    """Overlay runs (one per controller) of one scenario.

    Parameters
    ----------
    results : sequence of Result
        Runs to overlay; the first one's reference is drawn dashed.
    title : str
        Figure title (default: the scenario name); wrapped to the figure's width.
    path : path, optional
        Save there; the suffix sets the format (one of :data:`FIGURE_FORMATS`).
    dpi : int
        Resolution of a raster file.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not results:
        raise ValueError("plot_runs needs at least one Result")
    title = _wrap(title or results[0].scenario, 78)
    n_lines = title.count("\n") + 1
    fig = Figure(figsize=(7.5, 9.0))  # fixed margins: constrained layout costs ~0.6 s a figure
    FigureCanvasAgg(fig)
    ax_x, ax_e, ax_w, ax_u = fig.subplots(4, 1, sharex=True, gridspec_kw={"height_ratios": (1.1, 1, 0.9, 1.2)})
    first = results[0]
    ax_x.plot(first.time, first.reference[:, 0], color="k", ls=(0, (2, 2)), lw=1.0, label="reference $x_d$")
    styles = series_styles([r.controller for r in results])
    bounds = set()
    for z, r in enumerate(results):
        color, ls, marker = styles[r.controller]
        label = r.controller + ("" if r.ok else " (stopped)")
        kw = dict(color=color, ls=ls, lw=1.4 if ls == "-" else 1.6, zorder=3 + z)
        if marker is not None:  # a variant: its base's colour, its own style and marker
            kw.update(marker=marker, markevery=max(1, len(r.time) // 12), ms=4)
        ax_x.plot(r.time, r.position, label=label, **kw)
        ax_e.plot(r.time, r.error, **kw)
        ax_w.plot(r.time, r.tip_deflection * 1e3, **kw)
        if chatters(r):
            lo, hi, mean = _envelope(r.time, np.asarray(r.inputs, dtype=float), r.dt)
            ax_u.fill_between(r.time, lo, hi, color=color, alpha=0.15, lw=0, zorder=1,
                              label=f"{label} chatters: min-max band and mean over {_ENVELOPE:g} s")
            ax_u.plot(r.time, mean, color=color, ls=ls, lw=1.2, zorder=2)
        else:
            ax_u.step(r.time, r.inputs, where="post", **kw)
        bounds.update((r.u_min, r.u_max))
    for b in bounds:
        ax_u.axhline(b, color="0.3", ls=":", lw=0.9, zorder=0)
    if bounds:
        lim = max(abs(b) for b in bounds)
        ax_u.set_ylim(-1.12 * lim, 1.12 * lim)
        ax_u.text(1.0, max(bounds), " $u_{max}$", transform=ax_u.get_yaxis_transform(), va="center",
                  fontsize="small", color="0.3", clip_on=False)
    ax_e.set_yscale("symlog", linthresh=0.01, linscale=1.0)
    ax_e.axhline(0.0, color="0.5", lw=0.6, zorder=0)
    ax_x.set_ylabel("trolley $x$ [m]")
    ax_e.set_ylabel("error $x - x_d$ [m]\n(linear within ±1 cm)")
    ax_w.set_ylabel("load tip $w(L)$ [mm]")
    ax_u.set_ylabel("input $u$ [N]")
    ax_u.set_xlabel("time $t$ [s]")
    for ax in (ax_x, ax_e, ax_w, ax_u):
        ax.grid(True, alpha=0.3)
    handles, labels = ax_x.get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=min(4, len(labels)), fontsize="small",
               frameon=False, bbox_to_anchor=(0.5, 1.0 - (0.018 + 0.022 * n_lines)))
    if ax_u.get_legend_handles_labels()[0]:
        ax_u.legend(loc="lower right", fontsize="x-small", framealpha=0.85)
    fig.suptitle(title, fontsize="medium", y=0.995, va="top")
    n_legend_rows = -(-len(labels) // min(4, len(labels)))
    top = 1.0 - (0.03 + 0.022 * n_lines + 0.025 * n_legend_rows)
    fig.subplots_adjust(left=0.14, right=0.94, bottom=0.06, top=top, hspace=0.12)
    if path is not None:
        path = Path(path)
        fmt = path.suffix.lstrip(".").lower()
        if fmt not in FIGURE_FORMATS:
            raise ValueError(f"path = {str(path)!r} is not allowed: the suffix must be one of "
                             f"{', '.join('.' + f for f in FIGURE_FORMATS)}")
        fig.savefig(path, dpi=dpi, format=fmt)
    return fig


def plot_scenarios(result, out, *, draw: int = 0, scenarios: Sequence[str] | None = None,
                   descriptions: dict | None = None, fmt: str = "png") -> list[Path]:
    """One figure per scenario of a result, controllers overlaid, as ``<out>/<scenario>.<fmt>``.

    Parameters
    ----------
    result : studies.run.campaign_result.CampaignResult
        Its kept time series (``keep_series=True``; a scenario without any is skipped).
    out : path
        Folder (created).
    draw : int
        Which draw's runs to draw.
    scenarios : sequence of str, optional
        Default: every scenario of the runs table.
    descriptions : dict, optional
        ``{scenario: text}`` for the titles.
    fmt : {"png", "pdf", "svg"}
        File format.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    if fmt not in FIGURE_FORMATS:
        raise ValueError(f"fmt = {fmt!r} is not allowed: must be one of {', '.join(FIGURE_FORMATS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(scenarios) if scenarios is not None else list(dict.fromkeys(result.runs["scenario"]))
    paths = []
    for name in names:
        runs = result.select(scenario=name, draw=draw)
        if not runs:
            continue
        title = name + (f": {descriptions[name]}" if descriptions and descriptions.get(name) else "")
        path = out / f"{name}.{fmt}"
        plot_runs(runs, title=title, path=path)
        paths.append(path)
    return paths


def _wrap(text: str, width: int = 80) -> str:
    words, lines, cur = text.split(), [], ""
    for w in words:
        if cur and len(cur) + 1 + len(w) > width:
            lines.append(cur)
            cur = w
        else:
            cur = f"{cur} {w}".strip()
    lines.append(cur)
    return "\n".join(lines)


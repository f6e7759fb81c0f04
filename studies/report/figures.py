"""Figures in the paper's style: per scenario, trolley and load trajectories and the input.

One figure per scenario, three panels sharing the time axis: the trolley position with
the reference (dashed), the load's tip deflection ``w(L)``, and the applied input ``u``;
the controllers are overlaid in fixed colours. Drawn with matplotlib's Agg canvas directly
(no ``pyplot``, no global backend switch), so it works headless and in threads.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from ..result import Result

__all__ = ["plot_runs", "plot_study", "plot_campaign", "COLORS"]

#: Line colours per controller name (others cycle through the default palette).
COLORS = {"pid": "tab:blue", "lqr": "tab:orange", "hsmc": "tab:green", "nnsmc": "tab:purple",
          "proposed": "tab:red", "nmpc": "tab:brown"}


def plot_runs(results: Sequence[Result], *, title: str = "", path=None, dpi: int = 120):
    """Overlay runs (one per controller) of one scenario.

    Parameters
    ----------
    results : sequence of Result
        Runs to overlay; the first one's reference is drawn dashed.
    title : str
        Figure title (default: the scenario name).
    path : path, optional
        Save as PNG (or the suffix's format) there.
    dpi : int
        Resolution of the saved file.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not results:
        raise ValueError("plot_runs needs at least one Result")
    fig = Figure(figsize=(7.0, 7.0))  # fixed margins: constrained layout costs ~0.6 s a figure
    FigureCanvasAgg(fig)
    ax_x, ax_w, ax_u = fig.subplots(3, 1, sharex=True)
    first = results[0]
    ax_x.plot(first.time, first.reference[:, 0], "k--", lw=1.0, label="reference $x_d$")
    palette = iter(("tab:cyan", "tab:olive", "tab:pink", "tab:gray"))
    for r in results:
        color = COLORS.get(r.controller) or next(palette, None)
        label = r.controller + ("" if r.ok else " (stopped)")
        ax_x.plot(r.time, r.position, color=color, lw=1.3, label=label)
        ax_w.plot(r.time, r.tip_deflection * 1e3, color=color, lw=1.0, label=label)
        ax_u.step(r.time, r.inputs, where="post", color=color, lw=1.0, label=label)
    ax_x.set_ylabel("trolley $x$ [m]")
    ax_w.set_ylabel("load tip $w(L)$ [mm]")
    ax_u.set_ylabel("input $u$ [N]")
    ax_u.set_xlabel("time $t$ [s]")
    for ax in (ax_x, ax_w, ax_u):
        ax.grid(True, alpha=0.3)
    ax_x.legend(loc="lower right", fontsize="small", ncol=2)
    fig.suptitle(title or first.scenario)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.08, top=0.9 if "\n" in (title or "") else 0.93,
                        hspace=0.12)
    if path is not None:
        fig.savefig(Path(path), dpi=dpi)
    return fig


def plot_study(study, out, *, seed_index: int = 0, scenarios: Sequence[str] | None = None,
               descriptions: dict | None = None) -> list[Path]:
    """One figure per scenario of a study, controllers overlaid, as ``<out>/<scenario>.png``.

    Parameters
    ----------
    study : studies.run.study.StudyResult
    out : path
        Folder (created).
    seed_index : int
        Which seed's runs to draw.
    scenarios : sequence of str, optional
        Default: every scenario of the study.
    descriptions : dict, optional
        ``{scenario: text}`` for the titles.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(scenarios) if scenarios is not None else list(dict.fromkeys(r.scenario for r in study.results))
    paths = []
    for name in names:
        runs = study.select(scenario=name, seed_index=seed_index)
        if not runs:
            continue
        title = name + (f": {descriptions[name]}" if descriptions and descriptions.get(name) else "")
        path = out / f"{name}.png"
        plot_runs(runs, title=_wrap(title), path=path)
        paths.append(path)
    return paths


def plot_campaign(result, out, *, draw: int = 0, scenarios: Sequence[str] | None = None,
                  descriptions: dict | None = None) -> list[Path]:
    """:func:`plot_study` for a :class:`~studies.analysis.results.CampaignResult` run with
    ``keep_series=True``: one figure per scenario of its runs table, of draw ``draw``."""
    names = list(scenarios) if scenarios is not None else list(dict.fromkeys(result.runs["scenario"]))
    return plot_study(_SeriesView(result), out, seed_index=draw, scenarios=names, descriptions=descriptions)


class _SeriesView:
    """What :func:`plot_study` reads of a study (``select``), served by a campaign's series."""

    def __init__(self, result):
        self.result = result

    def select(self, *, scenario: str, seed_index: int) -> list[Result]:
        runs = self.result.runs
        mine = (runs["scenario"] == scenario) & (runs["draw"] == seed_index)
        return [self.result.series(scenario, c, seed_index) for c in dict.fromkeys(runs.loc[mine, "controller"])]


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


"""Bode and Nyquist figures of a loop (python-control's plots) with our crossings marked.

Drawn on matplotlib's Agg canvas directly (no ``pyplot`` state), like :mod:`studies.report.figures`;
python-control draws into the axes it is given. The frequency grid is the margin search's own
(:func:`studies.analysis.margins.frequency_grid`: dense at every lightly damped resonance), so the
peaks the crossings sit on are drawn, not stepped over.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

__all__ = ["plot_bode", "plot_nyquist"]


def _figure(size):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    return fig


def _omega(loop):
    from ..analysis.margins import frequency_grid

    w = frequency_grid(loop, uniform=0, logarithmic=400)
    return w[w >= 1e-2]


def _label(margins) -> str:
    def num(v, fmt):
        return "∞" if v == math.inf else ("—" if v != v else fmt.format(v))

    if not margins.stable:
        return "closed loop unstable (stable gains: " + (", ".join(
            f"{lo:.3g}–{hi:.3g}" for lo, hi in margins.stable_gains) or "none") + ")"
    low = "no lower" if margins.gain_margin_low == 0 else f"lower {num(margins.gain_margin_low, '{:.3g}')}"
    return (f"GM {num(margins.gain_margin, '{:.3g}')}× ({low}), "
            f"PM {num(margins.phase_margin, '{:.3g}')}° at {num(margins.crossover, '{:.3g}')} rad/s, "
            f"delay margin {num(margins.delay_margin * 1e3, '{:.3g}')} ms")


def plot_bode(loop, margins, *, title: str = "", path=None, dpi: int = 120):
    """Bode plot of ``L(e^{j w dt})`` (:func:`control.bode_plot`) with the crossings marked.

    Gain crossings (``|L| = 1``) are circles on the magnitude at 0 dB and on the phase, phase
    crossings (``arg L = -180°``) squares on both; the phase-margin crossover and the gain-margin
    frequency get vertical lines.

    Parameters
    ----------
    loop : studies.analysis.margins.Loop
    margins : studies.analysis.margins.Margins
        Of ``loop`` (:func:`~studies.analysis.margins.margins_of`).
    title : str
    path : path, optional
        Save there (format from the suffix).

    Returns
    -------
    matplotlib.figure.Figure
    """
    import control

    fig = _figure((7.5, 6.0))
    axes = fig.subplots(2, 1, sharex=True, squeeze=False)
    w = _omega(loop)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the poles at z = 1: |L| -> inf as w -> 0
        control.bode_plot(control.frequency_response(loop.to_control(), w), ax=axes, dB=True, deg=True,
                          wrap_phase=-180.0, display_margins=False, title=title or None)
    mag_ax, phase_ax = axes[0, 0], axes[1, 0]
    for c in margins.crossings:
        marker = "o" if c.kind == "gain" else "s"
        color = "C3" if c.kind == "gain" else "C2"
        phase = float(np.mod(c.phase + 180.0, 360.0) - 180.0)  # the plot's wrap: [-180, 180)
        mag_ax.plot(c.frequency, 20 * math.log10(c.magnitude), marker, mfc="none", color=color, ms=7)
        phase_ax.plot(c.frequency, phase, marker, mfc="none", color=color, ms=7)
    for ax in (mag_ax, phase_ax):
        if math.isfinite(margins.crossover):
            ax.axvline(margins.crossover, color="C3", lw=0.8, ls=":")
        if math.isfinite(margins.gain_margin_frequency):
            ax.axvline(margins.gain_margin_frequency, color="C2", lw=0.8, ls=":")
    mag_ax.axhline(0.0, color="0.4", lw=0.6)
    phase_ax.axhline(-180.0, color="0.4", lw=0.6)
    fig.text(0.01, 0.005, _label(margins) + "  (○ |L| = 1, □ ∠L = −180°)", fontsize=7, ha="left", va="bottom")
    if path is not None:
        fig.savefig(path, dpi=dpi)
    return fig


def plot_nyquist(loop, margins, *, title: str = "", path=None, dpi: int = 120, radius: float = 4.0):
    """Nyquist plot of ``L`` (:func:`control.nyquist_plot`, the unit circle drawn) with the
    crossings marked: gain crossings (circles) on the unit circle, phase crossings (squares) on
    the negative real axis at ``-1/GM``.

    ``|L| > radius`` is drawn compressed onto that circle (python-control's
    ``max_curve_magnitude``), and the view is ``[-radius - 0.5, radius + 0.5]``.
    Other parameters as :func:`plot_bode`.
    """
    import control

    from ..analysis.margins import frequency_response

    fig = _figure((6.5, 6.5))
    ax = fig.add_subplot()
    w = _omega(loop)
    with warnings.catch_warnings():
        # the poles at z = 1 lie on the contour: python-control's encirclement count does not
        # apply (the margins' stability comes from the closed-loop eigenvalues instead)
        warnings.simplefilter("ignore")
        response = control.nyquist_response(loop.to_control(), omega=w, warn_encirclements=False,
                                            warn_nyquist=False)
        control.nyquist_plot(response, ax=np.array([[ax]]), unit_circle=True, max_curve_magnitude=radius,
                             title=title or None)
    for c in margins.crossings:
        value = complex(frequency_response(loop, [c.frequency])[0])
        if abs(value) <= radius:
            ax.plot(value.real, value.imag, "o" if c.kind == "gain" else "s", mfc="none",
                    color="C3" if c.kind == "gain" else "C2", ms=7)
    ax.set_xlim(-radius - 0.5, radius + 0.5)
    ax.set_ylim(-radius - 0.5, radius + 0.5)
    ax.set_aspect("equal")
    fig.text(0.01, 0.005, _label(margins), fontsize=7, ha="left", va="bottom")
    if path is not None:
        fig.savefig(path, dpi=dpi)
    return fig

"""Drawing the crane for ``CraneEnv.render``: the trolley on its track and the deflected load."""

from __future__ import annotations

import numpy as np

_WIDTH, _HEIGHT, _DPI = 480, 360, 80


def render_crane(source, X, t, figure=None):
    """``(figure, image)``: the state ``X`` (nx,) at time ``t`` [s] drawn as an RGB array (H, W, 3) uint8.

    The load hangs down from the trolley; its horizontal offset at depth ``y`` is the
    deflection ``w(y) = sum_i phi_i(y) q_i``; the horizontal axis is a window of
    ``+- tip_fraction L`` around the trolley (stretched against the vertical one), the dashed
    line the reference. ``figure`` is reused if given.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    model = source.plant.model
    L, N = source.L, model.n_modes
    if figure is None:
        figure = Figure(figsize=(_WIDTH / _DPI, _HEIGHT / _DPI), dpi=_DPI)
        FigureCanvasAgg(figure)
    figure.clear()
    ax = figure.add_subplot(1, 1, 1)
    lo, hi, w_max = source.limits
    y = np.linspace(0.0, L, 41)
    w = model.modes.shape(y) @ X[1:N + 1]
    x = X[0]
    ax.plot([lo, hi], [0.0, 0.0], color="0.5", lw=2)  # the track
    ax.plot(x + w, -y, color="tab:blue", lw=3)  # the load, deflected
    ax.add_patch(_box(x, L))
    k = min(int(round(t / source.dt)), source.K)
    ax.axvline(source.reference[k, 0], color="tab:green", ls="--", lw=1)
    # a window that follows the trolley, as wide as the envelope lets the tip swing
    half = max(w_max, 0.05 * L)
    ax.set_xlim(x - half, x + half)
    ax.set_ylim(-1.1 * L, 0.15 * L)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("depth [m]")
    ax.set_title(f"{source.scenario.name}  t = {t:.1f} s", fontsize=10)
    figure.tight_layout()
    figure.canvas.draw()
    image = np.asarray(figure.canvas.buffer_rgba())[..., :3].copy()
    return figure, image


def _box(x, L):
    from matplotlib.patches import Rectangle

    w, h = 0.08 * L, 0.05 * L
    return Rectangle((x - w / 2, 0.0), w, h, color="tab:orange")

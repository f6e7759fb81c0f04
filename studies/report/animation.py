"""Animations of runs: the crane moving, one panel per controller, side by side.

Each panel shows the trolley on its track, the load hanging from it deflected by its modes
(``w(y) = sum_i phi_i(y) q_i``, the cantilever shapes of :class:`ocp_crane.modes.CantileverModes`),
the reference position (dashed) and, below, the applied input as a bar between the bounds
(red at a bound). The horizontal axis is the trolley's travel, shared by every panel and
stretched against the vertical one (a 1.2 m move under a 10 m load), so that the sway is seen.

Frames are taken at ``fps`` frames per second of simulated time, from ``t = 0`` to the end of
the longest run: ``floor(T fps) + 1`` frames for a run of ``T`` seconds, each showing the
sample nearest its time (no interpolation: what was simulated). A GIF is written with
Pillow, as matplotlib's Pillow writer does (no ffmpeg needed); an MP4 needs ``ffmpeg`` on the
``PATH``.
Drawn on matplotlib's Agg canvas (no ``pyplot``), so it works headless.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["ANIMATION_FORMATS", "animate_runs", "frame_times", "check_animation_file", "load_deflection"]

#: File suffixes :func:`animate_runs` writes, and what each needs.
ANIMATION_FORMATS = {"gif": "Pillow (matplotlib's PillowWriter)", "mp4": "ffmpeg on the PATH"}
_COLUMNS = 3  # panels per row; more runs wrap onto further rows
_DEPTH_POINTS = 41


def frame_times(duration: float, fps: float) -> np.ndarray:
    """Times [s] of the frames of a ``duration`` s run at ``fps`` frames per second.

    ``k / fps`` for ``k = 0 .. floor(duration fps)`` (one frame at ``t = 0``; the last at or
    before the end), so a 20 s run at 10 fps has 201 frames.
    """
    if not (math.isfinite(duration) and duration >= 0):
        raise ValueError(f"duration = {duration!r} is not allowed: must be finite and >= 0 [s]")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps = {fps!r} is not allowed: must be finite and > 0 [1/s]")
    n = int(math.floor(duration * fps + 1e-9)) + 1
    return np.arange(n) / fps


def load_deflection(result, L: float, y) -> np.ndarray:
    """The load's deflection ``w(y_j, t_k) = sum_i phi_i(y_j) q_i(t_k)`` [m] of a run, shape (K+1, len(y)).

    Parameters
    ----------
    result : studies.Result
        A run whose states hold the modal amplitudes ``q1 .. qN``.
    L : float
        Load length [m].
    y : array_like
        Depths along the load [m], ``0`` (trolley) to ``L`` (tip).
    """
    from ocp_crane.modes import CantileverModes

    modal = [lab for lab in result.state_labels if lab.startswith("q") and not lab.endswith("_dot")]
    if not modal:
        raise ValueError(f"run {result.controller} on {result.scenario} has no modal states: cannot draw its load")
    q = np.asarray(result.states[:, [result.state_labels.index(lab) for lab in modal]], dtype=float)
    return q @ CantileverModes(len(modal), L).shape(np.asarray(y, dtype=float)).T  # for drawing only


def check_animation_file(path) -> Path:
    """``path`` if its suffix is a format of :data:`ANIMATION_FORMATS` that can be written here.

    Raises
    ------
    ValueError
        Another suffix, or ``.mp4`` without ``ffmpeg`` (one line naming the fix).
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in ANIMATION_FORMATS:
        raise ValueError(f"{path}: format {fmt or '(none)'!r} is not supported: the file name must end in "
                         f"{' or '.join('.' + f for f in ANIMATION_FORMATS)}")
    if fmt == "mp4" and shutil.which("ffmpeg") is None:
        raise ValueError(f"{path}: an MP4 needs ffmpeg, which is not on the PATH: install it, or write a "
                         ".gif (Pillow, no ffmpeg needed)")
    return path


def animate_runs(runs: Sequence, path, *, L: float, fps: float = 10.0, labels: Sequence[str] | None = None,
                 title: str = "", dpi: int = 80) -> Path:
    """Write an animation of ``runs`` (one panel each, side by side) to ``path``.

    Parameters
    ----------
    runs : sequence of studies.Result
        One or more runs of one plant structure (their states hold ``q1 .. qN``), usually one
        scenario under several controllers.
    path : str or Path
        ``.gif`` (Pillow) or ``.mp4`` (ffmpeg); see :func:`check_animation_file`.
    L : float
        Load length [m] (the depth axis and the mode shapes).
    fps : float
        Frames per second of simulated time (:func:`frame_times`).
    labels : sequence of str, optional
        Panel titles (default: each run's controller name).
    title : str
        The figure's title (the time is appended per frame).
    dpi : int
        Resolution; a panel is 4 x 4.2 inches.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        No runs, a bad format, ``fps`` or ``L``, or runs without modal states.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    from .figures import series_styles

    runs = list(runs)
    if not runs:
        raise ValueError("runs is empty: nothing to animate")
    if not (math.isfinite(L) and L > 0):
        raise ValueError(f"L = {L!r} is not allowed: must be finite and > 0 [m]")
    path = check_animation_file(path)
    labels = [r.controller for r in runs] if labels is None else list(labels)
    times = frame_times(max(float(r.time[-1]) for r in runs), fps)

    y = np.linspace(0.0, L, _DEPTH_POINTS)
    panels = [(r, np.asarray(r.states[:, r.state_labels.index("x")], dtype=float), load_deflection(r, L, y))
              for r in runs]
    # one horizontal window for every panel: the travel of trolleys, loads and references
    lo = min(min(np.nanmin(x + w.min(axis=1)), np.nanmin(r.reference[:, 0])) for r, x, w in panels)
    hi = max(max(np.nanmax(x + w.max(axis=1)), np.nanmax(r.reference[:, 0])) for r, x, w in panels)
    pad = max(0.1 * (hi - lo), 0.05)
    xlim = (lo - pad, hi + pad)

    n = len(panels)
    cols = min(n, _COLUMNS)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(4.0 * cols, 4.2 * rows + 0.4), dpi=dpi)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2 * rows, cols, height_ratios=[8, 1] * rows, hspace=0.55)
    suptitle = fig.suptitle(title, fontsize=10)
    styles = series_styles([r.controller for r in runs])
    draw = []
    for i, (r, x, w) in enumerate(panels):
        row, col = divmod(i, cols)
        ax = fig.add_subplot(grid[2 * row, col])
        bar_ax = fig.add_subplot(grid[2 * row + 1, col])
        color = styles[r.controller][0]
        ax.axhline(0.0, color="0.5", lw=2)  # the track
        ref_line = ax.axvline(r.reference[0, 0], color="tab:green", ls="--", lw=1, label="reference")
        (load,) = ax.plot(x[0] + w[0], -y, color=color, lw=3)
        box_w, box_h = 0.06 * (xlim[1] - xlim[0]), 0.05 * L
        trolley = ax.add_patch(Rectangle((x[0] - box_w / 2, 0.0), box_w, box_h, color="0.25"))
        ax.set_xlim(*xlim)
        ax.set_ylim(-1.1 * L, 0.2 * L)
        ax.set_xlabel("x [m]")
        if col == 0:
            ax.set_ylabel("depth [m]")
        ax.set_title(labels[i], fontsize=10)
        bar_ax.set_xlim(r.u_min, r.u_max)
        bar_ax.set_ylim(0, 1)
        bar_ax.set_yticks([])
        bar_ax.axvline(0.0, color="0.3", lw=0.8)
        bar_ax.set_xlabel("u [N]", labelpad=1)
        bar = bar_ax.barh([0.5], [r.inputs[0]], height=0.8, color=color)[0]
        draw.append((r, x, w, ref_line, load, trolley, bar, box_w))

    def show(t):
        for r, x, w, ref_line, load, trolley, bar, box_w in draw:
            k = min(int(round(t / r.dt)) if len(r.time) > 1 else 0, len(r.time) - 1)
            ref_line.set_xdata([r.reference[k, 0]] * 2)
            load.set_data(x[k] + w[k], -y)
            trolley.set_x(x[k] - box_w / 2)
            u = float(r.inputs[k])
            bar.set_width(u)
            bar.set_color("tab:red" if u <= r.u_min or u >= r.u_max else "0.35")
        suptitle.set_text(f"{title}   t = {t:5.1f} s" if title else f"t = {t:5.1f} s")

    # the axes, ticks and labels are drawn once; each frame redraws only what moves (blitting),
    # ten times faster than a full redraw per frame
    moving = [suptitle] + [a for d in draw for a in d[3:7]]
    for artist in moving:
        artist.set_animated(True)
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    frames = []
    for t in times:
        show(float(t))
        canvas.restore_region(background)
        for artist in moving:
            fig.draw_artist(artist)
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        _write_gif(frames, path, fps)
    else:
        _write_mp4(frames, path, fps)
    return path


def _write_gif(frames, path: Path, fps: float) -> None:
    """A looping GIF of RGB ``frames`` with Pillow (as matplotlib's PillowWriter writes one)."""
    from PIL import Image

    # one palette for the whole animation (from a few frames; the drawing has few colours) and
    # no dithering: six times cheaper than quantizing each frame on its own, and no flicker
    sample = np.concatenate(frames[::max(1, len(frames) // 4)], axis=0)
    palette = Image.fromarray(sample).quantize(colors=255, method=Image.Quantize.FASTOCTREE)
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    # GIF delays are whole centiseconds
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0)


def _write_mp4(frames, path: Path, fps: float) -> None:
    """An H.264 MP4 of RGB ``frames`` through ``ffmpeg`` (raw frames on its standard input)."""
    import subprocess

    h, w = frames[0].shape[:2]
    command = [shutil.which("ffmpeg") or "ffmpeg", "-y", "-loglevel", "error", "-f", "rawvideo",
               "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", f"{fps:g}", "-i", "-",
               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", "-vcodec", "libx264", str(path)]
    proc = subprocess.run(command, input=b"".join(np.ascontiguousarray(f).tobytes() for f in frames),
                          capture_output=True, check=False)
    if proc.returncode != 0:
        raise OSError(f"ffmpeg failed writing {path}: {proc.stderr.decode(errors='replace').strip()[-300:]}")

"""Tuned-gains files: one controller's gains from a tuning, as a small versioned TOML.

``crane tune`` writes one per controller (``tuned/<controller>-<config hash>.toml``);
``crane compare --gains FILE`` and a study file's ``gains_file`` read them back::

    format = "ocp-crane-tuned-gains-v1"
    controller = "pid"
    tuning = "paper-tuning"
    config_hash = "3f2a..."          # of the tuning configuration that produced it
    sampler = "tpe"
    seed = 0
    trial = 41
    objective = 0.0532
    evaluations = 1200               # closed loops the tuner spent on this controller

    [point]                          # the point of the search space
    omega = 1.93

    [gains]                          # overrides of the controller's gains class
    Kp = 1676.4
    Ki = 1066.9
    Kd = 868.5

A file is untrusted input: its format, controller and every gain are checked
(:func:`load_gains_file`), and a bad one is one line naming the file and the key.
"""

from __future__ import annotations

import math
from pathlib import Path

from .tomlfile import Checker, TomlFileError, first_line, read_toml

__all__ = ["GainsFileError", "load_gains_file", "write_gains_file"]

#: The ``format`` line of a tuned-gains file.
GAINS_FORMAT = "ocp-crane-tuned-gains-v1"
#: Its keys (:class:`~studies.experiment.tomlfile.Checker` schema): the format, the controller,
#: its point and gains, and what the tuning recorded about them.
_SCHEMA = {"format": ("str", True), "controller": ("str", True), "gains": ("table", True), "point": ("table", False),
           "tuning": ("str", False), "config_hash": ("str", False), "sampler": ("str", False), "seed": ("int", False),
           "trial": ("int", False), "objective": ("float", False), "evaluations": ("int", False),
           "code_version": ("str", False)}


class GainsFileError(TomlFileError):
    """A tuned-gains file is invalid (one line naming the file and the key)."""


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):  # an inline table: a nested options object's fields (NMPC's weights)
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} to TOML")


def to_toml(top: dict, tables: dict) -> str:
    """TOML text of scalar keys ``top`` and one level of ``tables`` (what these files need)."""
    lines = [f"{k} = {_value(v)}" for k, v in top.items() if v is not None]
    for name, table in tables.items():
        lines += ["", f"[{name}]"] + [f"{k} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def write_gains_file(path, *, controller: str, gains: dict, point: dict, meta: dict) -> Path:
    """Write a tuned-gains file; returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "# Tuned gains written by `crane tune`; read by `crane compare --gains` and study files.\n"
    text += to_toml({"format": GAINS_FORMAT, "controller": controller, **meta},
                    {"point": dict(point), "gains": dict(gains)})
    path.write_text(text)
    return path


def load_gains_file(path) -> tuple[str, dict, dict]:
    """Read and check a tuned-gains file.

    Returns
    -------
    controller : str
    gains : dict
        Gain overrides (valid for the controller's gains class).
    meta : dict
        The other top-level keys (tuning, config_hash, seed, trial, objective, ...).

    Raises
    ------
    GainsFileError
        Unreadable file, bad TOML, another format, an unknown controller, an unknown or bad gain.
    """
    from controllers import controller_names

    from .specs import build_gains

    path = Path(path)
    doc = read_toml(path, error=GainsFileError, what="a tuned-gains file is a few lines of TOML")
    ck = Checker(path.name, GainsFileError)
    ck.keys("top level:", doc, _SCHEMA)
    if doc["format"] != GAINS_FORMAT:
        ck.value("top level:", "format", doc["format"], f"must be {GAINS_FORMAT!r}")
    controller, known = doc["controller"], controller_names()
    if controller not in known:
        ck.value("top level:", "controller", controller, f"must be one of {', '.join(known)}")
    gains = doc["gains"]  # required: a file without it is not a tuning's (it would pass as "-tuned" defaults)
    for key, value in gains.items():
        ck.plain("[gains]", key, value)
    try:
        build_gains(controller, gains)
    except (TypeError, ValueError) as exc:
        ck.fail("[gains]", first_line(exc))
    meta = {k: v for k, v in doc.items() if k not in ("format", "controller", "gains", "point")}
    return controller, dict(gains), meta

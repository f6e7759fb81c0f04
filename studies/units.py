"""Units of every column the studies write, and the ``*.units.json`` sidecars that carry them.

A CSV keeps plain column names (so that tools and earlier files read it unchanged); beside
``runs.csv`` a ``runs.units.json`` maps every column to its unit::

    {"file": "runs.csv", "units": {"mse": "m²", "settling_time": "s", "controller": "", ...}}

``""`` marks a column without a unit (a name, an id, a status); ``"-"`` a dimensionless
number. Controller signals (``sig_*``) have the units their controller's docstring states.
"""

from __future__ import annotations

import json
import re
from dataclasses import fields
from pathlib import Path

__all__ = ["PARAM_UNITS", "OUTPUT_UNITS", "column_unit", "column_units", "write_units", "units_path",
           "with_unit_column"]

def _param_units() -> dict:
    """Each :class:`ocp_crane.CraneParams` field's ``[unit]`` from its docstring (one source)."""
    from ocp_crane import CraneParams

    doc = CraneParams.__doc__ or ""
    out = {}
    for f in fields(CraneParams):
        m = re.search(rf"^\s*{re.escape(f.name)} : [^\n]*\n\s+[^\[\n]*\[([^\]]+)\]", doc, re.M)
        out[f.name] = m.group(1).replace("^2", "²").replace("^3", "³") if m else ""
    return out


#: Units of :class:`ocp_crane.CraneParams` fields, read from its docstring (``""``: a choice or
#: a count, ``"-"``: dimensionless).
PARAM_UNITS = _param_units()
#: Units of the model's outputs (:data:`ocp_crane.OUTPUT_LABELS`).
OUTPUT_UNITS = {"x": "m", "x_dot": "m/s", "w_tip": "m", "w_tip_dot": "m/s", "w_tip_slope": "-", "root_shear": "N"}
#: The unit of a long table's value columns: that row's metric's, named in its ``unit`` column.
_ROW = "the row's metric's (column unit)"
#: Columns of the time series (:meth:`studies.result.Result.to_pandas`) and the run tables.
_FIXED = {"time": "s", "x_d": "m", "x_d_dot": "m/s", "x_d_ddot": "m/s²", "u": "N", "F_trolley": "N",
          "F_dist": "N", "compute_time": "s", "duration": "s",
          # names, ids, seeds and digests: no unit
          "scenario": "", "controller": "", "status": "", "seed": "", "outcome": "", "run": "", "chunk": "",
          "draw": "", "params_digest": "", "forcing_digest": "", "n_runs": "", "n_ok": "", "n_invalid": "",
          # statistics.csv and claims.csv (long tables: one row per metric, its unit in "unit")
          "campaign": "", "config_hash": "", "metric": "", "unit": "", "baseline": "", "n": "", "n_dropped": "", "method": "",
          "name": "", "verdict": "", "source": "",
          "mean_controller": _ROW, "mean_baseline": _ROW, "mean_difference": _ROW, "diff_low": _ROW,
          "diff_high": _ROW, "ratio": "-", "ratio_low": "-", "ratio_high": "-", "reduction": "-",
          "reduction_low": "-", "reduction_high": "-", "claimed_reduction": "-", "min_reduction": "-",
          "wilcoxon_p": "-", "confidence": "-", "p_value": "-", "p_holm": "-",
          # which method ran (bootstrap interval, signed-rank path) and on which side a claim was tested
          "resamples": "", "wilcoxon_method": "", "p_side": "", "p_method": "", "ci_method": "", "rank_method": "",
          # effects.csv and claims_across.csv (every pair kept, verdicts with a margin)
          "n_pairs": "", "n_finite_pairs": "", "n_failed": "", "finite_controller": "-", "finite_baseline": "-",
          "median_controller": _ROW, "median_baseline": _ROW, "median_ratio": "-", "median_ratio_low": "-",
          "median_ratio_high": "-", "ratio_of_means": "-", "rank_p": "-", "rank_p_holm": "-", "margin": "-",
          "rule": "", "scenarios": "", "holds": "", "fails": "", "inconclusive": "", "equivalent": "",
          "reduction_min": "-", "reduction_max": "-",
          # audit.csv: the paper's number is printed with its unit; ours is in that same unit
          "part": "", "id": "", "statement": "", "paper": "as printed, with its unit", "basis": "",
          "ours": "the unit of the row's 'paper' value (% for a reduction or share)"}
_STATE = re.compile(r"^q\d+(_dot)?$")


def column_unit(name: str) -> str | None:
    """The unit of a column the studies write, or ``None`` if the name is not one of theirs."""
    from .metrics import METRICS

    if name in METRICS:
        return METRICS[name].unit
    if name in _FIXED:
        return _FIXED[name]
    if name in OUTPUT_UNITS:
        return OUTPUT_UNITS[name]
    for prefix in ("meas_", "state_", "p_"):
        if name.startswith(prefix):
            rest = name[len(prefix):]
            if prefix == "p_":
                return PARAM_UNITS.get(rest)
            if rest in OUTPUT_UNITS:
                return OUTPUT_UNITS[rest]
            if _STATE.match(rest):
                return "m/s" if rest.endswith("_dot") else "m"
    if name.startswith("sig_"):
        return "controller signal: see the controller's docstring"
    m = re.match(r"^(.*)\s\[(.*)\]$", name)  # a header that already says it: "MSE [m²]"
    if m:
        return m.group(2)
    return None


def column_units(columns) -> dict[str, str]:
    """``{column: unit}`` for ``columns``; an unknown column maps to ``"unknown"``."""
    out = {}
    for c in columns:
        u = column_unit(str(c))
        out[str(c)] = "unknown" if u is None else u
    return out


def units_path(csv_path) -> Path:
    """``runs.csv`` -> ``runs.units.json`` (beside it)."""
    p = Path(csv_path)
    return p.with_name(p.stem + ".units.json")


def write_units(csv_path, columns, *, extra: dict | None = None) -> Path:
    """Write the units sidecar of ``csv_path`` (:func:`units_path`); returns its path.

    Parameters
    ----------
    csv_path : path
        The CSV the units describe.
    columns : iterable of str
        Its columns.
    extra : dict, optional
        More keys for the JSON (e.g. provenance that must not go into the CSV).
    """
    path = units_path(csv_path)
    doc = {"file": Path(csv_path).name, "units": column_units(columns), **(extra or {})}
    path.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
    return path


def with_unit_column(df):
    """``df`` with a ``unit`` column after ``metric`` (a long table, one metric per row), else ``df``."""
    from .metrics import METRICS

    if "metric" not in df.columns or "unit" in df.columns:
        return df
    out = df.copy()
    out.insert(list(out.columns).index("metric") + 1, "unit",
               [METRICS[m].unit if m in METRICS else "" for m in out["metric"]])
    return out

"""The paper's own numbers, and what they say about each other and about physics.

The paper's comparison table (:data:`PAPER_TABLE`) and the numbers its text states
(:data:`PAPER_TEXT`), as printed; :func:`consistency_checks` checks them against each other and
against physical bounds (:func:`min_rest_to_rest_time`, :func:`min_reach_time`,
:func:`min_step_mse`, and the MSE floor of the audited scenario when given): every verdict is
computed from the printed numbers alone, so changing a number changes the verdict. The claims
against our measurements are :mod:`studies.analysis.audit`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["PAPER_TABLE", "PAPER_TEXT", "consistency_checks"]

HOLDS, DOES_NOT_HOLD, CANNOT_CHECK = "holds", "does not hold", "cannot be checked"
#: A comparison whose campaign interval straddles the margin: neither holds nor fails.
INCONCLUSIVE = "inconclusive"

#: The paper's Table "Performance Comparison of Three Controllers", as printed (strings keep
#: the printed precision, which sets the rounding tolerance of the checks).
PAPER_TABLE = {
    "lqr": {"mse": "0.11625", "max_error": "0.156", "response_time": "1.2"},
    "pid": {"mse": "0.0153", "max_error": "0.05", "response_time": "17.6"},
    "proposed": {"mse": "0.0008", "max_error": "0.0556", "response_time": "7.3"},
}
#: Numbers the paper's text states.
PAPER_TEXT = {
    "mse_reduction_vs_pid": "93.6",      # contributions: "reduce MSE by 93.6 % ... relative to PID"
    "mse_reduction_vs_lqr": "94.8",      # "... and 94.8 % relative to LQR"
    "mse_reduction_vs_hsmc": "37.2",     # "by 37.2 % versus a benchmark fixed-gain HSMC"
    "chattering_reduction_vs_nnsmc": "46",  # "cutting chattering energy by 46 % compared with NN-SMC"
    "mse_share_of_lqr": "0.69",          # "only 0.69 % of the LQR controller's MSE"
    "mse_share_of_pid": "5.23",          # "and 5.23 % of the PID controller's MSE"
    "max_error_reduction_vs_lqr": "64.4",  # "reducing the LQR controller's error by 64.4 %"
    "response_time_proposed": "7.6",     # the text; the table says 7.3
}
#: The paper's set-up for the physical bounds: m_t + m_r [kg], |u| bound [N], move [m], T [s].
PAPER_SETUP = {"mass": 150.0, "u_max": 200.0, "distance": 1.2, "duration": 20.0}
@dataclass(frozen=True)
class AuditRow:
    """One audited statement.

    Attributes
    ----------
    id : str
        Short identifier (``"table.pid.mse"``, ``"claim.mse_vs_pid"``, ``"check.mse_le_max2.lqr"``).
    statement : str
        What the paper says (or what the check tests).
    paper : str
        The paper's number(s).
    ours : float or None
        Our computed value (``None``: not available).
    verdict : str
        :data:`HOLDS`, :data:`DOES_NOT_HOLD` or :data:`CANNOT_CHECK`.
    basis : str
        How ``ours`` was computed and the rule of the verdict.
    """

    id: str
    statement: str
    paper: str
    ours: float | None
    verdict: str
    basis: str


def _decimals(s: str) -> int:
    return len(s.split(".")[1]) if "." in s else 0


def _rounds_to(value: float, printed: str) -> bool:
    """Whether ``value`` rounds to the printed number (half a unit of its last digit)."""
    return abs(value - float(printed)) <= 0.5 * 10 ** (-_decimals(printed)) + 1e-12


def min_rest_to_rest_time(distance: float, mass: float, u_max: float) -> float:
    """Shortest rest-to-rest time [s] of a rigid mass under ``|u| <= u_max``: bang-bang,
    full thrust for half the way and full braking for the rest, ``T = 2 sqrt(D M / u_max)``."""
    return 2.0 * math.sqrt(distance * mass / u_max)


def min_reach_time(distance: float, mass: float, u_max: float) -> float:
    """Shortest time [s] for a rigid mass starting at rest to *reach* ``distance`` at full
    thrust (no braking): ``sqrt(2 D M / u_max)``; any settling time is at least this."""
    return math.sqrt(2.0 * distance * mass / u_max)


def min_step_mse(distance: float, mass: float, u_max: float, duration: float) -> float:
    """Lower bound [m²] on the MSE of a step of ``distance`` at ``t = 0`` over ``duration``.

    A rigid mass from rest has ``x(t) <= u_max t^2 / (2 mass)``, so until it can first reach
    the target (:func:`min_reach_time` ``t_r``) ``|e| >= D - u_max t^2 / (2 M)``; integrating the
    square, ``MSE >= (8/15) D^2 t_r / duration``.
    """
    return 8.0 / 15.0 * distance**2 * min_reach_time(distance, mass, u_max) / duration


def consistency_checks(table=None, text=None, setup=None, floor=None) -> list[AuditRow]:
    """The paper's numbers checked against each other and against physics.

    Every verdict is computed from the printed numbers (``table``, ``text``, ``setup``;
    default :data:`PAPER_TABLE`, :data:`PAPER_TEXT`, :data:`PAPER_SETUP`), so changing a
    number changes the verdict. A quoted percentage "holds" when the table's numbers give
    it to the printed precision. ``floor = (mse, where)`` is the MSE floor [m²] of the
    audited scenario on our plant (:func:`studies.analysis.floors.mse_floor`) and a description of
    it; without it the reachability rows cannot be checked (a continuous rigid-body bound is
    not a bound for the flexible, sampled plant).
    """
    table = PAPER_TABLE if table is None else table
    text = PAPER_TEXT if text is None else text
    setup = PAPER_SETUP if setup is None else setup
    rows = []
    f = {c: {k: float(v) for k, v in row.items()} for c, row in table.items()}
    for c in ("lqr", "pid", "proposed"):
        mse, mx = f[c]["mse"], f[c]["max_error"]
        rows.append(AuditRow(
            f"check.mse_le_max2.{c}", f"{c.upper()}: MSE <= (max error)² (one signal, one window)",
            f"MSE {table[c]['mse']}, max {table[c]['max_error']}", mx**2,
            HOLDS if mse <= mx**2 else DOES_NOT_HOLD, f"max² = {mx**2:.5g} m² vs MSE {mse:g} m²"))
    for key, other in (("mse_reduction_vs_pid", "pid"), ("mse_reduction_vs_lqr", "lqr")):
        ours = 100.0 * (1.0 - f["proposed"]["mse"] / f[other]["mse"])
        rows.append(AuditRow(
            f"check.{key}", f"MSE reduction vs {other.upper()} is {text[key]} %", f"{text[key]} %", ours,
            HOLDS if _rounds_to(ours, text[key]) else DOES_NOT_HOLD,
            f"1 - {table['proposed']['mse']}/{table[other]['mse']} = {ours:.2f} % from the table"))
    for key, other in (("mse_share_of_lqr", "lqr"), ("mse_share_of_pid", "pid")):
        ours = 100.0 * f["proposed"]["mse"] / f[other]["mse"]
        rows.append(AuditRow(
            f"check.{key}", f"proposed MSE is {text[key]} % of {other.upper()}'s", f"{text[key]} %", ours,
            HOLDS if _rounds_to(ours, text[key]) else DOES_NOT_HOLD,
            f"{table['proposed']['mse']}/{table[other]['mse']} = {ours:.3f} %"))
    ours = 100.0 * (1.0 - f["proposed"]["max_error"] / f["lqr"]["max_error"])
    key = "max_error_reduction_vs_lqr"
    rows.append(AuditRow(f"check.{key}", f"max error reduced by {text[key]} % vs LQR", f"{text[key]} %", ours,
                         HOLDS if _rounds_to(ours, text[key]) else DOES_NOT_HOLD,
                         f"1 - {table['proposed']['max_error']}/{table['lqr']['max_error']} = {ours:.2f} %"))
    p, q = f["proposed"]["max_error"], f["pid"]["max_error"]
    rows.append(AuditRow("check.max_error_vs_pid", "proposed max error outperforms PID's",
                         f"{table['proposed']['max_error']} vs {table['pid']['max_error']} m", p - q,
                         HOLDS if p < q else DOES_NOT_HOLD, "ours = proposed - PID [m]; holds if < 0"))
    t_table, t_text = table["proposed"]["response_time"], text["response_time_proposed"]
    rows.append(AuditRow("check.response_time_text_vs_table", "proposed response time: text equals table",
                         f"text {t_text} s, table {t_table} s", float(t_text) - float(t_table),
                         HOLDS if float(t_text) == float(t_table) else DOES_NOT_HOLD, "ours = text - table [s]"))
    D, M, U, T = setup["distance"], setup["mass"], setup["u_max"], setup["duration"]
    t_min, t_reach = min_rest_to_rest_time(D, M, U), min_reach_time(D, M, U)
    bounds = [  # (id, metric, bound, unit, statement, basis)
        ("min_time", "response_time", t_min, "s", "response time >= minimum rest-to-rest time",
         f"bang-bang 2 sqrt(D M / u_max) = {t_min:.3f} s for D = {D:g} m, M = {M:g} kg, u_max = {U:g} N "
         f"(even reaching {D:g} m without braking takes {t_reach:.3f} s)")]
    statement = f"MSE is reachable on the paper's step ({D:g} m at t = 0, {T:g} s)"
    if floor is None:
        for c in ("lqr", "pid", "proposed"):
            rows.append(AuditRow(f"check.min_mse.{c}", f"{c.upper()} {statement}", f"{table[c]['mse']} m²", None,
                                 CANNOT_CHECK, "needs the MSE floor of the audited scenario (studies.analysis.floors)"))
    else:
        value, where = floor
        bounds.append(("min_mse", "mse", value, "m²", statement,
                       f"the smallest whole-run MSE any input with |u| <= {U:g} N reaches on our plant ({where}; "
                       f"optimized over the whole run, studies.analysis.floors) = {value:.4g} m²"))
    for key, metric, bound, unit, statement, basis in bounds:
        for c in ("lqr", "pid", "proposed"):
            rows.append(AuditRow(f"check.{key}.{c}", f"{c.upper()} {statement}", f"{table[c][metric]} {unit}",
                                 bound, HOLDS if f[c][metric] >= bound else DOES_NOT_HOLD, basis))
    for key, what in (("mse_reduction_vs_hsmc", "MSE reduction vs fixed-gain HSMC"),
                      ("chattering_reduction_vs_nnsmc", "chattering energy reduction vs NN-SMC")):
        rows.append(AuditRow(f"check.{key}", f"{what} is {text[key]} %", f"{text[key]} %", None, CANNOT_CHECK,
                             "the paper gives no HSMC / NN-SMC numbers or chattering data"))
    rows.append(AuditRow("check.table_scenario", "the table's scenario is named", "—", None, CANNOT_CHECK,
                         "the paper names no disturbance or reference for the table: ours is stated"))
    return rows



"""The robustness matrix: every controller under every kind of model error, sensor and actuator.

A robustness study runs the controllers on a few base scenarios under a grid of *conditions*,
one axis at a time away from the nominal case, and records per controller x condition the
metrics, the chosen metric relative to the same controller's nominal run, and three flags:

=================  ===================================================================
flag               meaning
=================  ===================================================================
``diverged``       the run stopped (plant check or controller error), or ran away: its
                   largest tracking error exceeds ``runaway`` times the size of the move
``limit_cycle``    :func:`studies.metrics.limit_cycle`: the input oscillates without
                   decaying from the middle to the last third of the run (a tonal
                   oscillation the disturbance does not force, above 0.5 % of the
                   half-range; or a saturating one); its frequency and growth rate are
                   the columns ``limit_cycle_frequency``, ``limit_cycle_growth``
``valid``          not diverged, not outside the scenario's validity envelope (status
                   ``invalid: ...``, where the pipeline marks it) and the metric finite
=================  ===================================================================

Conditions (:func:`~studies.robustness.conditions.conditions`):

- **model**: the design model on one variant, the plant on the other (faithful <->
  consistent), and the consistent plant with an exact design (to tell the variant's own
  effect from the mismatch);
- **modes**: design models with 1, 2, 4 modes against a plant with 8;
- **parameter**: the plant's added mass ``C_a``, drag ``C_d``, ``EI`` and masses
  ``m_t, m_r`` off by +-10/30/50 % while the design keeps the nominal values;
- **noise**: sensor-noise levels (standard deviations of the 5 measurements);
- **delay**: an input delay of 1, 2 samples (:class:`controllers.realtime.InputDelay`);
- **damping**: the plant's extra modal damping ratio ``zeta`` (0.1, 0.5, 2 %) on every
  flexible mode (:attr:`ocp_crane.CraneParams.modal_damping_ratio`; the design keeps its own),
  alone and (**damping-delay**) with each input delay: a delay verdict can hang on damping the
  model does not know;
- **rate**: an actuator rate limit [N/s] (:class:`controllers.realtime.RateLimit`);
- **latency** (optional): the measured compute time applied (:class:`controllers.realtime.Latency`).

The controllers always design with explicit parameters (never the perturbed plant's).
The worst case over the parameter box (``C_a, C_d, EI, m_t, m_r`` within +-``box``) is searched
per controller and base scenario (:func:`worst_case`, :func:`~studies.robustness.box.search_box`): the box's vertices
first (all ``2^k`` for ``k <= 8`` parameters, a regular fraction in 256 runs above), then a
Latin hypercube of draws, then a coordinate search around the worst points found; the worst
point is reported with its coordinates.

Everything is a function of the configuration and the scenarios' seeds; each condition is one
:class:`~studies.experiment.campaign.Campaign` executed by
:func:`studies.run.pipeline.execute_campaign` (one batched closed loop per controller and
group of scenarios; no paired statistics).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .box import search_box
from .conditions import Condition, RobustnessConfig, conditions

__all__ = ["run_robustness", "worst_case", "summarize_matrix", "worst_points"]


def _scenario(base, cond: Condition, duration):
    """The base scenario under ``cond``; the design is always explicit (never the perturbed plant)."""
    plant = replace(base.plant, **cond.plant)
    design = replace(base.design_params, **cond.design)
    changes = {"name": f"{base.base_name}-rob-{cond.slug}-v{base.version}", "plant": plant, "design": design,
               "description": f"{base.description} [{cond.label}]"}
    if cond.noise is not None:
        changes["measurement_noise"] = cond.noise
    if duration is not None:
        changes["duration"] = float(duration)
    return base.with_(**changes)


def _spec(name: str, cond: Condition):
    """The controller ``name`` built for a scenario, wrapped for the condition's actuator."""
    from ..experiment import ControllerSpec, controller_spec

    base = controller_spec(name)
    if cond.input_delay == 0 and cond.rate_limit is None and cond.latency == "none":
        return base

    def factory(sc):
        from controllers.realtime import with_actuation

        return with_actuation(base.build(sc), latency=cond.latency, input_delay=cond.input_delay,
                              rate_limit=cond.rate_limit)

    factory.__qualname__ = f"robustness[{cond.slug}]"
    return ControllerSpec(name, factory)


def _run(names, scenarios, cond, n_seeds):
    """One campaign (no parameter ranges: the scenarios carry the plants), executed.

    The seeds are each scenario's own (``scenario_seeds=True``).

    Returns
    -------
    studies.run.campaign_result.CampaignResult
    """
    from ..experiment import Campaign
    from ..metrics import METRICS
    from ..run import execute_campaign

    campaign = Campaign(name=f"robustness-{cond.slug}", controllers=tuple(_spec(n, cond) for n in names),
                        scenarios=tuple(scenarios), draws=int(n_seeds), scenario_seeds=True,
                        metrics=tuple(METRICS), chunk_size=int(n_seeds))
    return execute_campaign(campaign, throw=False)


def _flags(df, metric: str, runaway: float):
    """Add ``diverged``, ``limit_cycle`` (bool) and ``valid`` to a table of runs (in place)."""
    move = df["move_size"].abs().clip(lower=1e-9)
    runaway_run = df["max_error"] > runaway * move
    # outside the scenario's validity envelope, the run went to its end: not diverged
    outside = df["outcome"] == "invalid"
    df["diverged"] = ((df["outcome"] != "ok") & ~outside) | runaway_run.fillna(False)
    df["limit_cycle"] = (df["limit_cycle"] == 1.0) & ~df["diverged"]
    df["valid"] = ~df["diverged"] & ~outside & np.isfinite(df[metric].astype(float))
    return df


def run_robustness(config: RobustnessConfig, *, progress=None):
    """Run the matrix of ``config`` (and its worst case).

    Parameters
    ----------
    config : RobustnessConfig
    progress : callable, optional
        Called as ``progress(done, total, label)`` after each condition.

    Returns
    -------
    studies.run.campaign_result.CampaignResult
        Its runs: one row per controller x condition x scenario x draw (the ``run`` index
        counts them all), every metric, ``condition, axis``, ``relative`` (the chosen metric
        over the same controller's nominal run), ``diverged, limit_cycle, valid``; the
        worst-case rows have ``axis = "worst-case"``, the parameters ``p_<name>`` of the worst
        point, where it was found (``worst_stage``), the worst vertex's metric (``worst_vertex``)
        and ``evaluations``. Its configuration: the ``[robustness]`` table and every
        condition's scenarios and gains; its summary: the condition labels and the wall time.
    """
    import time
    from dataclasses import asdict

    import pandas as pd

    from ..experiment import get_scenario
    from ..run import CampaignResult, provenance

    start = time.perf_counter()
    bases = [get_scenario(s) for s in config.scenarios]
    conds = conditions(config, bases[0].plant)
    frames, scenarios, gains, metrics = [], {}, {}, []
    total = len(conds) + (1 if config.worst_case_box > 0 else 0)
    for i, cond in enumerate(conds):
        scs = [_scenario(b, cond, config.duration) for b in bases]
        done = _run(config.controllers, scs, cond, config.seeds)
        scenarios.update(done.config["scenarios"])
        gains.update(done.config["gains"])
        metrics = done.config["campaign"]["metrics"]
        df = done.runs.copy()
        base_of = {sc.name: b.name for sc, b in zip(scs, bases)}
        moves = {sc.name: sc.reference.last_move for sc in scs}
        df["move_size"] = [_move_size(moves[s]) for s in df["scenario"]]
        df["scenario"] = [base_of[s] for s in df["scenario"]]
        df.insert(2, "condition", cond.label)
        df.insert(3, "axis", cond.axis)
        frames.append(df)
        if progress is not None:
            progress(i + 1, total, cond.label)
    table = pd.concat(frames, ignore_index=True)
    if config.worst_case_box > 0:
        worst = [worst_case(name, b, config) for name in config.controllers for b in bases]
        table = pd.concat([table, pd.DataFrame(worst)], ignore_index=True)
        if progress is not None:
            progress(total, total, "worst case")
    table["run"] = range(len(table))  # one run index over every condition's campaign
    _flags(table, config.metric, config.runaway)
    nominal = table[table["axis"] == "nominal"].set_index(["controller", "scenario", "draw"])[config.metric]
    keys = list(zip(table["controller"], table["scenario"], table["draw"]))
    ref = np.array([nominal.get(k, np.nan) for k in keys], dtype=float)
    table["relative"] = table[config.metric].astype(float) / ref
    resolved = {"robustness": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()},
                "campaign": {"name": "robustness", "metrics": metrics, "draws": config.seeds, "parameters": []},
                "scenarios": scenarios, "gains": gains}
    table["campaign"], table["config_hash"] = "robustness", provenance(resolved)["config_hash"]
    return CampaignResult(name="robustness", config=resolved, runs=table, provenance=provenance(resolved),
                          summary={"conditions": [c.label for c in conds], "wall_time": time.perf_counter() - start})


def _move_size(move) -> float:
    start = 0.0 if move.start is None else move.start
    return abs(move.target - start) or 1.0


def worst_case(name: str, base, config: RobustnessConfig) -> dict:
    """The worst ``config.metric`` of controller ``name`` over the parameter box.

    The plant's ``config.worst_case_parameters`` are scaled by ``1 + e`` with ``e`` in
    ``[-box, box]``; the design keeps the nominal values. The search is :func:`search_box`:
    the vertices, ``worst_case_draws`` Latin-hypercube draws, then ``worst_case_rounds``
    rounds of a coordinate search around the ``worst_case_refine`` worst points. A diverged
    run, or a non-finite metric, counts as the worst possible (``inf``). One seed (the
    scenario's first).

    Returns
    -------
    dict
        A row: ``controller, scenario, condition, axis = "worst-case", draw, seed,
        status, outcome``, the metrics of the worst run, ``p_<name>`` (relative errors of the worst
        point), ``worst_stage`` (``vertex``, ``lhs`` or ``search``: where it was found),
        ``worst_vertex`` (the worst vertex's metric), ``evaluations``.
    """
    box = config.worst_case_box
    names = tuple(config.worst_case_parameters)
    p0 = base.plant
    cond_label = f"worst case ±{box * 100:g} %"
    rows: dict = {}

    def scenarios(points):
        out = []
        for j, e in enumerate(points):
            plant = replace(p0, **{n: getattr(p0, n) * (1 + v) for n, v in zip(names, e)})
            sc = base.with_(name=f"{base.base_name}-wc{len(rows) + j}-v{base.version}", plant=plant,
                            design=base.design_params)
            out.append(sc if config.duration is None else sc.with_(duration=float(config.duration)))
        return out

    def evaluate(points):
        scs = scenarios(points)
        by_name = {r["scenario"]: r for r in
                   _run([name], scs, Condition("worst", "worst-case", "wc"), 1).runs.to_dict("records")}
        scores = []
        for p, sc in zip(points, scs):
            r = by_name[sc.name]
            runaway = r.get("max_error", np.nan) > config.runaway * _move_size(sc.reference.last_move)
            v = float(r.get(config.metric, np.nan))
            scores.append(math.inf if (r["outcome"] != "ok" or runaway or not math.isfinite(v)) else v)
            rows[p] = (r, sc)
        return scores

    p_worst, evaluated = search_box(evaluate, len(names), box, vertices=config.worst_case_vertices,
                                    draws=max(config.worst_case_draws, 0 if config.worst_case_vertices else 1),
                                    refine=config.worst_case_refine, rounds=config.worst_case_rounds,
                                    seed=config.worst_case_seed)
    row, sc = rows[p_worst]
    row = dict(row)
    vertex_scores = [v for v, stage in evaluated.values() if stage == "vertex"]
    row.update({"scenario": base.name, "condition": cond_label, "axis": "worst-case",
                "move_size": _move_size(sc.reference.last_move), "evaluations": len(evaluated),
                "worst_stage": evaluated[p_worst][1],
                "worst_vertex": max(vertex_scores) if vertex_scores else math.nan})
    row.update({f"p_{n_}": v for n_, v in zip(names, p_worst)})
    return row


def worst_points(table, metric: str = "mse"):
    """The worst-case rows of a robustness table with the coordinates of their worst points.

    Returns
    -------
    pandas.DataFrame
        One row per controller and base scenario: ``controller, scenario``, the metric,
        ``relative`` (to the nominal run), ``worst_stage``, ``worst_vertex`` (the worst vertex's
        metric), ``evaluations`` and ``p_<name>`` (relative errors of the worst point).
    """
    wc = table[table["axis"] == "worst-case"]
    coords = [c for c in wc.columns if c.startswith("p_") and wc[c].notna().any()]
    keep = ["controller", "scenario", metric, "relative", "worst_stage", "worst_vertex", "evaluations", *coords]
    return wc[[c for c in keep if c in wc.columns]].reset_index(drop=True)


def summarize_matrix(table, metric: str = "mse"):
    """Controllers x conditions: the geometric mean of ``relative`` and the flags' counts.

    Returns
    -------
    pandas.DataFrame
        Index ``(controller, condition)`` in table order, columns ``axis, relative`` (geometric
        mean over scenarios and seeds of the valid runs), ``runs, diverged, limit_cycle,
        invalid``.
    """
    import pandas as pd

    rows = []
    for (ctrl, cond), g in table.groupby(["controller", "condition"], sort=False):
        rel = g.loc[g["valid"], "relative"].astype(float)
        rel = rel[np.isfinite(rel) & (rel > 0)]
        rows.append({"controller": ctrl, "condition": cond, "axis": g["axis"].iloc[0],
                     "relative": float(np.exp(np.mean(np.log(rel)))) if len(rel) else math.nan,
                     "runs": len(g), "diverged": int(g["diverged"].sum()),
                     "limit_cycle": int(g["limit_cycle"].sum()), "invalid": int((~g["valid"]).sum())})
    return pd.DataFrame(rows).set_index(["controller", "condition"])

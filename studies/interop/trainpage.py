"""The "Learned controllers" page: a training run (or resumed) and its policy judged like the others.

:func:`learned_controllers_page` trains the file (:func:`studies.interop.training.train`, resumed
from the folder's checkpoint, so a rebuild on the same code trains nothing), then runs the trained
policy beside the shipped controllers (default gains) on the file's held-out draws
(:func:`heldout_comparison`) and, optionally, on the hindsight frontier's reference cases
(:func:`studies.analysis.frontier_distances.attach_frontier`). Every number on the page is computed
there; the sentences saying what the policy does well and badly are derived from the tables
(:func:`verdicts`), not written by hand.
"""

from __future__ import annotations

import math
from pathlib import Path

__all__ = ["heldout_comparison", "verdicts", "learned_controllers_page", "learning_curve_figure", "LEARNED_TABLE_METRICS"]

#: The held-out table's metrics: (column, unit).
LEARNED_TABLE_METRICS = (("mse", "m²"), ("chattering_energy", "N²/s"), ("saturation_fraction", "-"),
                         ("compute_time_mean", "s"), ("deadline_miss_fraction", "-"))


def heldout_comparison(tuning, controllers):
    """``controllers`` on the held-out draws of ``tuning``.

    Parameters
    ----------
    tuning : studies.tuning.Tuning
        Its ``heldout`` draws (inside the parameter box), objective and information setting
        (``replace(tuning, information="sample")`` judges every controller sample by sample).
    controllers : sequence of str or ControllerSpec
        Registered names (their defaults) or specs: a policy's (:func:`~studies.interop.policy.policy_spec`,
        :func:`~studies.interop.policyfile.policy_file_spec`), tuned gains.

    Returns
    -------
    table : pandas.DataFrame
        One row per controller and scenario: the means of :data:`LEARNED_TABLE_METRICS` over the draws
        (MSE [m²], chattering energy [N²/s], saturation fraction [-], compute time per step [s],
        deadline misses: the fraction of steps whose compute time exceeds the period ``dt`` [-]),
        ``information`` (``tuning.information``, the setting the campaign ran in), ``failed`` (runs not ``ok``) and ``objective`` (:meth:`studies.tuning.Objective.value`
        of the controller's runs of that scenario).
    runs : pandas.DataFrame
        The campaign's rows.
    """
    import pandas as pd

    from ..run import execute_campaign

    metrics = tuple(dict.fromkeys(tuple(tuning.objective.metrics) + tuple(m for m, _ in LEARNED_TABLE_METRICS)))
    campaign = tuning.heldout.inside().campaign(f"{tuning.name}-learned", _specs(controllers), metrics,
                                                information=tuning.information)
    runs = execute_campaign(campaign).runs
    rows = []
    for (ctrl, sc), g in runs.groupby(["controller", "scenario"], sort=False):
        summary = tuning.objective.summarize(g)
        rows.append({"controller": ctrl, "scenario": sc, "information": tuning.information,
                     **{m: float(g[m].mean()) for m, _ in LEARNED_TABLE_METRICS},
                     "failed": summary["failed"], "objective": tuning.objective.value(summary)})
    return pd.DataFrame(rows), runs


def _specs(controllers) -> list:
    from ..experiment.specs import ControllerSpec

    return [c if isinstance(c, ControllerSpec) else ControllerSpec(c) for c in controllers]


def verdicts(table, name: str, *, trained_on=()) -> list[str]:
    """Sentences on what the policy ``name`` does well and badly, from :func:`heldout_comparison`'s table.

    Per scenario: its rank by MSE among the controllers and its MSE against the best one's, and
    whether the scenario was in its training; then how its MSE moves from the scenarios in its
    training to the others (beside the controllers' same ratio), and its chattering, saturation,
    compute time per step and deadline misses (where the table has them) against the controllers' range. Pure: the same table gives the same sentences.
    """
    out = []
    others = table[table.controller != name]
    for sc, g in table.groupby("scenario", sort=False):
        mine = g[g.controller == name]
        if mine.empty or others.empty:
            continue
        mse = float(mine.mse.iloc[0])
        ranked = g.sort_values("mse", kind="stable").controller.tolist()
        best = g.loc[g.mse.idxmin()]
        seen = "in its training" if sc in trained_on else "**not in its training**"
        if not math.isfinite(mse) or int(mine.failed.iloc[0]):
            out.append(f"`{sc}` ({seen}): {int(mine.failed.iloc[0])} failed run(s).")
            continue
        if best.controller == name:
            rest = g[g.controller != name]
            nxt = rest.loc[rest.mse.idxmin()]
            out.append(f"`{sc}` ({seen}): the lowest MSE of the {len(g)} controllers, {mse:.3g} m² "
                       f"({float(nxt.mse) / mse:.2g}x below the next, {nxt.controller}).")
        else:
            out.append(f"`{sc}` ({seen}): rank {ranked.index(name) + 1} of {len(g)} by MSE, {mse:.3g} m², "
                       f"{mse / float(best.mse):.2g}x the best ({best.controller}, {float(best.mse):.3g} m²).")
    mine, rest = table[table.controller == name], others
    unseen = ~table.scenario.isin(tuple(trained_on))
    if trained_on and unseen.any() and (~unseen).any() and not mine.empty and not rest.empty:
        ratio = (table[unseen].groupby("controller").mse.mean() / table[~unseen].groupby("controller").mse.mean())
        r, lo, hi = float(ratio[name]), float(ratio.drop(name).min()), float(ratio.drop(name).max())
        out.append(f"On the scenarios absent from its training, its MSE is {r:.3g}x its MSE on those in it (the "
                   f"controllers: {lo:.3g}x to {hi:.3g}x).")
    if not mine.empty and not rest.empty:
        for col, what in (("chattering_energy", "chattering energy"), ("saturation_fraction", "saturation fraction"),
                          ("compute_time_mean", "compute time per step"),
                          ("deadline_miss_fraction", "deadline-miss fraction (steps whose compute time > dt)")):
            if col not in table:
                continue
            per = rest.groupby("controller")[col].mean()
            v, lo, hi = float(mine[col].mean()), float(per.min()), float(per.max())
            where = "below all of them" if v < lo else "above all of them" if v > hi else "within their range"
            out.append(f"Mean {what} {v:.3g}: {where} (the controllers: {lo:.3g} to {hi:.3g}).")
    return out


def learning_curve_figure(curve, path, name):
    """The held-out objective against the simulated seconds of experience, saved to ``path``; returns ``path``.

    ``curve``: the rows of :func:`~studies.interop.training.train`'s ``curve``; with a ``seed``
    column of several training seeds, the median over the seeds and the band from the lowest to
    the highest (:func:`~studies.interop.training.curve_bands`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .training import curve_bands

    n = int(curve["seed"].nunique()) if "seed" in curve else 1
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if n > 1:
        b = curve_bands(curve)
        ax.fill_between(b.simulated_seconds, b.low, b.high, alpha=0.3, label=f"lowest to highest of {n} seeds")
        ax.plot(b.simulated_seconds, b["median"], "o-", label=f"{name}: median")
    else:
        ax.plot(curve["simulated_seconds"], curve["heldout_objective"], "o-", label=name)
    ax.set(xlabel="simulated closed-loop seconds of experience [s]", ylabel="held-out objective",
           title=f"learning curve ({n} training seed{'s' if n > 1 else ''})")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def learned_controllers_page(config, folder, *, controllers=(), tuning_budget=None, frontier_grid=None,
                             frontier_runs=None, figures_url: str = "figures") -> str:
    """Train (or resume) the training file ``config`` in ``folder``; return the "Learned controllers" page.

    Parameters
    ----------
    config : path-like
        A training file (:func:`studies.interop.training.load_train_file`).
    folder : path-like
        Its output folder (checkpoints: a rebuild resumes, here a finished training is only reloaded).
    controllers : sequence of str or ControllerSpec
        Shipped controllers to judge beside the policy (default gains).
    tuning_budget : tuple (str, float), optional
        ``(name, simulated seconds)`` of one tuning study's budget, stated beside the training's.
    frontier_grid : studies.analysis.frontier.FrontierGrid, optional
        With it, the policy and ``controllers`` also run on the frontier's reference cases
        (:func:`studies.analysis.frontier_distances.frontier_cases`, cached frontiers) and the page
        gives their distance to the frontier.
    frontier_runs : pandas.DataFrame, optional
        The controllers' runs on those cases with the frontier columns (the frontier page's,
        :func:`~studies.analysis.frontier_distances.frontier_comparison`): then only the policy runs there.
    figures_url : str
        Where the page finds ``folder/figures``.

    Returns
    -------
    str
        Markdown.
    """
    import pandas as pd

    from ..analysis.tables import to_markdown
    from .training import load_train_file, plan, train

    tf = load_train_file(config)
    folder = Path(folder)
    from dataclasses import replace

    tf = replace(tf, output=folder)
    out = train(tf, progress=False)
    p, s, curve = plan(tf), tf.settings, pd.DataFrame(out["curve"])
    name = s.name
    (folder / "figures").mkdir(parents=True, exist_ok=True)
    learning_curve_figure(curve, folder / "figures" / "learning_curve.png", name)
    from .policy import policy_spec

    table, _ = heldout_comparison(tf.tuning, [policy_spec(out["mlp"], name=name, actions="normalised"),
                                              *controllers])
    trained_on = tuple(tf.tuning.training.scenarios)
    first, last = curve.iloc[0], curve.iloc[-1]
    budget = (f" A tuning study of {{doc}}`the fair comparison </_generated/fair>` (`{tuning_budget[0]}`) spends "
              f"{tuning_budget[1]:g} simulated seconds per controller and sampler seed: the policy had "
              f"{p['simulated_seconds'] / tuning_budget[1]:.3g} times that.") if tuning_budget else ""
    lines = [
        "# Learned controllers", "",
        f"A {s.algorithm.upper()} policy (Stable-Baselines3, hidden layers {list(s.hidden)}, seed {s.seed}) trained by "
        f"`crane train {Path(config).name}` (configuration {tf.config_hash[:12]}) on the {p['draws']} training draws "
        f"({', '.join(f'`{x}`' for x in trained_on)}), then judged like every controller: a policy file in a "
        "campaign, on held-out draws it never saw (the environment's conventions: `studies.interop.conventions`; "
        "the training: `crane train --help`). The policy observes the current sample of the reference only, so its "
        f"runs are the same in both information settings; the tables below are in the "
        f"`{tf.tuning.information}` setting (`crane train --information`, docs/decisions.md#information-settings). This is the docs' small training, not a converged policy: a "
        "release trains `examples/train_paper.toml`.", "",
        f"**Training**: {p['rollouts']} rollouts of {p['steps_per_rollout']} steps = {p['timesteps']} environment "
        f"steps, {p['simulated_seconds']:g} simulated closed-loop seconds.{budget} "
        f"Held-out objective {first.heldout_objective:.4g} untrained, {last.heldout_objective:.4g} after training "
        f"(best {curve.heldout_objective.min():.4g}, at "
        f"{curve.loc[curve.heldout_objective.idxmin(), 'simulated_seconds']:g} s). "
        f"{_monotone(curve.heldout_objective.to_numpy())}",
        "", f"![learning curve]({figures_url}/learning_curve.png)", "",
        "## What it does well and badly", "",
        *[f"- {v}" for v in verdicts(table, name, trained_on=trained_on)], "",
        f"## Held-out draws ({tf.tuning.heldout.draws} per scenario, default gains for the controllers)", "",
        "Means over the draws: MSE [m²], chattering energy [N²/s], saturation fraction [-], compute time per "
        "control step [s] (this machine, this build), `deadline_miss_fraction` [-] the fraction of steps whose "
        "compute time exceeds the sample period dt; `objective` is the file's objective on the scenario's runs.",
        "", to_markdown(table), ""]
    if frontier_grid is not None:
        lines += _frontier_section(out["mlp"], name, () if frontier_runs is not None else controllers,
                                   frontier_grid, frontier_runs)
    return "\n".join(lines)


def _monotone(values) -> str:
    """A sentence on how steadily the held-out objective fell (one training seed: no band)."""
    rises = int(sum(b > a for a, b in zip(values[:-1], values[1:])))
    if rises == 0:
        return "It fell at every evaluation (one training seed: no band over seeds)."
    return (f"It rose at {rises} of the {len(values) - 1} evaluations after the first: the learning is noisy, and "
            "with one training seed the page cannot say how much of the final value is luck.")


def _frontier_section(policy, name, controllers, grid, others=None) -> list[str]:
    import pandas as pd

    from ..analysis import frontier_distances as FD
    from ..analysis.tables import to_markdown
    from ..run import run_study
    from .policy import policy_spec

    cases = FD.frontier_cases()
    specs = [policy_spec(policy, name=name, actions="normalised")] + _specs(controllers)
    result = FD.attach_frontier(run_study(specs, list(cases.values()), progress=False), grid=grid)
    runs = result.runs if others is None else pd.concat([result.runs, others], ignore_index=True)
    t = runs.pivot_table(index="controller", columns="scenario", values="frontier_excess_mse", aggfunc="median",
                         sort=False).reset_index()
    t.columns.name = None
    rank = {sc: runs[runs.scenario == sc].sort_values("frontier_excess_mse").controller.tolist() for sc in cases}
    where = [f"`{sc}`: rank {r.index(name) + 1} of {len(r)}" for sc, r in rank.items() if name in r]
    causal = sorted(set(runs.scenario[runs.get("reference", pd.Series("", index=runs.index)) == "causal"]))
    return ["## Distance to the hindsight frontier", "",
            "`frontier_excess_mse` [-] = MSE / (the frontier's MSE at the run's control activity) - 1 on the "
            "reference cases of {doc}`/_generated/frontier` (nominal plant, one seed; 0 is on the frontier; "
            "none where the run's chattering energy is below the frontier's smallest: no frontier point to compare "
            "with, a gentler controller than any the frontier's grid holds). "
            + (f"Against the causal reference (the calm run's plan replayed with the disturbance, where knowing it "
               f"matters) on {', '.join(f'`{c}`' for c in causal)}: a negative value beats the plan. " if causal else "")
            + f"The policy: {'; '.join(where)}.", "", to_markdown(t), ""]

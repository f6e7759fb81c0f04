"""What a tuning writes: tuned-gains files, tables, the tuning curve, the Pareto fronts, a summary.

:func:`write_tuning` writes a :class:`~studies.tuning.results.TuningResult` to a folder::

    tuned/<controller>-<hash>.toml   tuned gains of the first sampler seed (versioned, with the
                                     tuning's configuration hash; ``crane compare --gains``)
    trials.csv                       every trial of every study: parameters, value(s), every metric
    heldout.csv                      tuned vs default on the held-out draws: every metric, paired CIs
    heldout_runs.csv                 the held-out campaign's rows
    ranking.csv                      held-out objective and rank per seed (and the defaults'), flagged
                                     where the tuned result is worse than the default
    convergence.csv                  per study: trials, converged, trials to convergence
    rank_intervals.csv               per controller: rank min / median / max over seeds (and budgets)
    heldout_ranks.csv                held-out rank per seed and budget (the gains at a quarter, half
                                     and all of the trials), with the flips
    claims.csv                       claims with default and with tuned controllers (held-out)
    fronts.csv, hypervolume.csv      the held-out fronts (raw metrics, penalty and penalised objectives
                                     in separate columns) and their hypervolumes
    figures/tuning_curve.png         best objective so far against trials: median and band over seeds
    attainment.csv                   per controller the best-seed, 50 % and worst-seed attainment
                                     curves of its held-out fronts (:mod:`studies.tuning.attainment`)
    figures/pareto.png               every controller's front; the weighted-sum optimum marked
    figures/attainment.png           the attainment curves
    summary.md                       the tables above in Markdown (:func:`tuning_markdown`)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["write_tuning", "tuning_markdown", "fair_comparison_page"]


def gains_file_name(controller: str, config_hash: str) -> str:
    """``<controller>-<first 12 hex digits of the configuration hash>.toml``."""
    return f"{controller}-{config_hash[:12]}.toml"


def best_so_far(result) -> dict:
    """``{controller: array (seeds, trials)}``: each seed's best training value after each trial;
    a study that stopped early (converged) holds its last value to the longest one's length."""
    t = result.trials
    single = t[(t["mode"] == "single") & (t["state"] == "COMPLETE")]
    curves = {}
    for (c, s), sub in single.groupby(["controller", "seed"], sort=False):
        curves.setdefault(c, []).append(np.minimum.accumulate(sub.sort_values(["slot", "number"])["value"]
                                                                 .to_numpy(dtype=float)))
    out = {}
    for c, cs in curves.items():
        n = max(len(b) for b in cs)
        out[c] = np.vstack([np.r_[b, np.full(n - len(b), b[-1])] for b in cs])
    return out


def plot_tuning_curves(result, path=None):
    """Best training objective so far against trials: per controller the median over the
    sampler seeds (line, ``gid = "curve:<controller>"``) inside the band from the best to the
    worst seed (``gid = "band:<controller>"``); a dot where every seed had converged.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    conv = result.convergence
    for c, B in best_so_far(result).items():
        x = np.arange(1, B.shape[1] + 1)
        line, = ax.step(x, np.median(B, axis=0), where="post", label=f"{c} ({B.shape[0]} seeds)", gid=f"curve:{c}")
        ax.fill_between(x, B.min(axis=0), B.max(axis=0), step="post", alpha=0.2, color=line.get_color(),
                        gid=f"band:{c}")
        if conv is not None and len(conv):
            mine = conv[conv["controller"] == c]
            if len(mine) and mine["converged"].all():
                k = int(mine["trials_to_convergence"].max())
                ax.plot([k], [np.median(B[:, k - 1])], marker="o", color=line.get_color(), ls="none",
                        gid=f"converged:{c}")
    ax.set_yscale("log")
    ax.set_xlabel(f"trial (each {result.tuning.training.n_runs} closed loops)")
    ax.set_ylabel("best objective so far (training)")
    cr = result.criterion
    ax.set_title(f"{result.tuning.name}: {result.tuning.sampler}; median and range over seeds; "
                 f"dot: converged ({cr.tolerance:.1%} over the last {cr.window:.0%})", fontsize=9)
    return _finish(fig, ax, path)


def _finish(fig, ax, path):
    """Grid, legend and layout of a log-log tuning figure; saved to ``path`` when given."""
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120)
    return fig


def plot_fronts(result, path=None):
    """Every controller's Pareto front on the held-out draws on one plot; faint lines for the
    other seeds; a star at each controller's weighted-sum optimum (held-out).

    Each front is a line whose ``gid`` is ``front:<controller>:s<seed>`` and whose points are
    exactly the front (:func:`studies.tuning.trials.pareto_front`).

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    tuning = result.tuning
    fig, ax = plt.subplots(figsize=(7, 4.6))
    colors = {}
    for (c, s), front in result.fronts.items():
        if not len(front):
            continue
        first = s == tuning.seeds[0]
        line, = ax.plot(front[:, 0], front[:, 1], marker="o", ms=4 if first else 2, lw=1.2 if first else 0.6,
                        alpha=1.0 if first else 0.4, color=colors.get(c), drawstyle="steps-post",
                        label=c if c not in colors else None, gid=f"front:{c}:s{s}")
        colors.setdefault(c, line.get_color())
    a, b = tuning.objective.pareto
    ev = result.front_evaluations
    if ev is not None and len(ev):
        for row in ev[(ev["source"] == "tuned") & (ev["seed"] == tuning.seeds[0])].itertuples():
            if row.controller in colors:
                ax.plot([getattr(row, f"{a}_penalised")], [getattr(row, f"{b}_objective")], marker="*", ms=13,
                        color=colors[row.controller], mec="k", ls="none", gid=f"weighted:{row.controller}")
    if result.reference is not None:
        ax.plot(*result.reference, marker="x", color="k", ls="none", label="reference point")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"{a} (+ penalties), held-out mean")
    ax.set_ylabel(f"{b}, held-out mean")
    ax.set_title("Held-out fronts (NSGA-II candidates, defaults, tuned); * = weighted-sum optimum", fontsize=9)
    return _finish(fig, ax, path)


def search_spaces_markdown() -> str:
    """The declared search space of every tunable controller as one Markdown table
    (controller, parameter, range, scale, default, rule), read from the classes."""
    from controllers import CONTROLLER_NAMES, controller_record

    out = ["| controller | parameter | range | scale | default | how it enters the gains |",
           "|---|---|---|---|---|---|"]
    for name in CONTROLLER_NAMES:
        space = controller_record(name).search_space
        if space is None:
            out.append(f"| `{name}` | — | — | — | — | not tuned (no declared space) |")
            continue
        how = (f"`{space.gains_type.__name__}.{space.builder}(...)`" if space.builder
               else f"field of `{space.gains_type.__name__}`")
        for row in space.to_rows():
            mine = [c for c in space.constraints if row["name"] in (c.lower, c.upper)]
            cons = "; " + ", ".join(f"{c.lower} ≤ {c.upper}" for c in mine) if mine else ""
            unit = f" {row['unit']}" if row["unit"] else ""
            default = row["default"] if isinstance(row["default"], (bool, str)) else format(row["default"], "g")
            out.append(f"| `{name}` | `{row['name']}` | {row['range']}{unit} | {row['scale']}"
                       f"{', integer' if row['integer'] else ''} | {default} | {how}{cons} |")
    return "\n".join(out) + "\n"


def _md(df, floatfmt=".4g") -> str:
    if df is None or not len(df):
        return "(none)\n"
    cols = list(df.columns)
    out = ["| " + " | ".join(map(str, cols)) + " |", "|" + "---|" * len(cols)]
    for row in df.itertuples(index=False):
        cells = [format(v, floatfmt) if isinstance(v, float) else str(v) for v in row]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def heldout_summary(result, metrics=("mse", "chattering_energy", "saturation_fraction")):
    """The held-out table reduced to a few metrics: default mean, tuned mean, ratio and its CI, and
    ``worse_than_default`` ("WORSE" where the tuned mean is worse than the default's); rows by
    ``kind``: interpolation first, then draws outside the training box, then new scenario types."""
    h = result.heldout
    if h is None or not len(h):
        return None
    h = h[h["metric"].isin(metrics)]
    h = h[["scenario", "kind", "metric", "controller", "mean_baseline", "mean_controller", "ratio", "ratio_low",
           "ratio_high", "wilcoxon_p", "n", "worse_than_default"]]
    h = h.rename(columns={"mean_baseline": "default", "mean_controller": "tuned"})
    order = {"interpolation": 0, "outside the box": 1, "new scenario type": 2}  # interpolation apart, first
    h = h.iloc[np.argsort([order.get(k, 3) for k in h["kind"]], kind="stable")]
    return h.assign(worse_than_default=h["worse_than_default"].map({True: "WORSE", False: ""}))


def _convergence_table(result):
    """Per controller: converged on every seed, trials to convergence (max over seeds), trials run."""
    import pandas as pd

    conv = result.convergence
    if conv is None or not len(conv):
        return None
    rows = []
    for c, sub in conv.groupby("controller", sort=False):
        rows.append({"controller": c, "converged": "yes" if sub["converged"].all() else
                     f"no ({int((~sub['converged']).sum())} of {len(sub)} seeds not)",
                     "trials_to_convergence": sub["trials_to_convergence"].max() if sub["converged"].all()
                     else float("nan"),
                     "trials_run": int(sub["trials"].max()),
                     "last_window_improvement": float(sub["improvement"].max())})
    return pd.DataFrame(rows)


#: The information setting of a tuning in one sentence (docs/decisions.md#information-settings).
_INFORMATION = {
    "preview": "Information setting *H-step preview*: NMPC and lq-preview see the reference over their horizon, "
               "the others sample by sample.",
    "sample": "Information setting *sample by sample*: no controller sees the future reference.",
}


def tuning_markdown(result) -> str:
    """The tuning's tables in Markdown: budget, held-out comparison, ranking, tau, fronts, claims."""
    import pandas as pd

    tu = result.tuning
    lines = [f"# Tuning {tu.name!r}", "",
             f"Sampler {tu.sampler}, {tu.trials} trials per controller and seed, seeds {list(tu.seeds)}; "
             f"each trial = {tu.training.n_runs} closed loops (training: {', '.join(tu.training.scenarios)}, "
             f"{tu.training.draws} draws, seed {tu.training.seed}); held-out: {', '.join(tu.heldout.scenarios)}, "
             f"{tu.heldout.draws} draws, seed {tu.heldout.seed}. Objective: "
             + " + ".join(f"{w:g} {m}" for m, w in tu.objective.terms.items())
             + f" + penalties (saturation beyond {tu.objective.saturation_limit:g}"
             + ("" if tu.objective.tip_bound is None else f", tip beyond {tu.objective.tip_bound:g} m")
             + f"); a failed run scores {tu.objective.worst:g}. " + _INFORMATION[tu.information], "",
             "## Closed-loop evaluations per controller", ""]
    ev = result.evaluations().reset_index()
    cr = result.criterion
    lines += [_md(ev, "g"), "## Convergence", "",
              (f"Criterion: the best training value improved by at most {cr.tolerance:.2%} over the last "
               f"{cr.window:.0%} of the trials, tested from trial {cr.min_trials}"
               + (f" or {cr.per_dimension} per tunable, whichever is more," if cr.per_dimension else "")
               + " on every one of "
               f"the {len(tu.seeds)} sampler seed(s)"
               + ("" if len(tu.seeds) >= cr.min_seeds else f" (the criterion asks for >= {cr.min_seeds} seeds: "
                  "fewer here, so a 'converged' is weaker than stated)")
               + (f"; the studies ran until it held, within {tu.trials} trials." if tu.convergence is not None else
                  f"; this tuning ran a fixed {tu.trials} trials and is judged by it afterwards.")), "",
              _md(_convergence_table(result), "g"),
              "## Held-out: tuned against the defaults (ratio = tuned / default; WORSE: tuned worse than default)",
              "", _md(heldout_summary(result)), "## Held-out objective and rank", "", _md(result.ranking)]
    if result.rank_intervals is not None and len(result.rank_intervals):
        lines += ["Ranks over the sampler seeds (held-out) and over seeds and budgets of a quarter, half and all "
                  "of the trials (held-out: the gains each study had at that budget, `heldout_ranks.csv`; and "
                  "training); a rank whose min and max differ flips:", "",
                  _md(result.rank_intervals, "g")]
    if result.tau:
        lines += ["Kendall's tau of the held-out ranking between seeds: "
                  + ", ".join(f"{a} vs {b}: {t:.2f}" for (a, b), t in result.tau.items()), ""]
    if result.hypervolume is not None:
        hv = (result.hypervolume.groupby("controller")["hypervolume_fraction"]
              .agg(["mean", "std", "min", "max"]).reset_index())
        a, b = tu.objective.pareto
        lines += [f"## Pareto fronts on the held-out draws: hypervolume at the reference point "
                  f"({result.reference[0]:.4g}, {result.reference[1]:.4g})", "",
                  f"Each front: the non-dominated points among the controller's held-out evaluations (its defaults, "
                  f"its tuned gains, its NSGA-II training front), objectives `{a}` plus penalties and `{b}`. "
                  f"Reference point: {result.summary.get('reference_rule', 'given')}. Hypervolume as a fraction "
                  f"of the yardstick's at the same point, over the seeds; the yardstick: "
                  f"{result.hypervolume['yardstick'].iloc[0]} (`hypervolume.csv`, column `yardstick`):", "", _md(hv)]
        if result.dominance:
            dom = pd.DataFrame([{"front": a, "over": b, "fraction dominated": f}
                                for (a, b), f in result.dominance.items() if f > 0])
            lines += ["Fraction of one front's points dominated by another's (first seed; 1 = dominates it):", "",
                      _md(dom)]
    if result.claims is not None and len(result.claims):
        c = result.claims[["scenario", "name", "verdict", "reduction", "reduction_low", "reduction_high"]]
        lines += ["## Claims on the held-out draws (defaults, then tuned controllers)", "", _md(c)]
    return "\n".join(lines)


def write_tuning(result, folder, *, figures: bool = True) -> list[Path]:
    """Write everything listed in the module docstring; returns the paths written."""
    from ..experiment import write_gains_file
    from ..run import code_version

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tu = result.tuning
    h = tu.config_hash
    paths = []
    for (c, s), (point, gains, row) in result.tuned.items():
        if s != tu.seeds[0]:
            continue
        meta = {"tuning": tu.name, "config_hash": h, "sampler": tu.sampler, "seed": s, "trial": int(row["number"]),
                "objective": float(row["value"]), "evaluations": int(tu.trials * tu.training.n_runs),
                "code_version": code_version()}
        paths.append(write_gains_file(folder / "tuned" / gains_file_name(c, h), controller=c, gains=gains,
                                      point=point, meta=meta))
    tables = {"trials.csv": result.trials, "heldout.csv": result.heldout, "heldout_runs.csv": result.heldout_runs,
              "ranking.csv": result.ranking, "claims.csv": result.claims, "hypervolume.csv": result.hypervolume,
              "convergence.csv": result.convergence, "rank_intervals.csv": result.rank_intervals,
              "heldout_ranks.csv": result.heldout_ranks}
    tables["fronts.csv"] = result.front_table  # raw metric means, penalty, penalised objectives apart
    tables["attainment.csv"] = result.attainment
    for name, df in tables.items():
        if df is not None and len(df):
            df.to_csv(folder / name, index=False)
            paths.append(folder / name)
    (folder / "summary.md").write_text(tuning_markdown(result))
    paths.append(folder / "summary.md")
    if figures:
        import matplotlib.pyplot as plt

        for fn, name in ((plot_tuning_curves, "tuning_curve.png"), (plot_fronts, "pareto.png")):
            if name == "pareto.png" and not result.fronts:
                continue
            plt.close(fn(result, folder / "figures" / name))
            paths.append(folder / "figures" / name)
        if result.attainment is not None and len(result.attainment):
            from .attainment import plot_attainment

            a, b = tu.objective.pareto
            plt.close(plot_attainment(result.attainment, (f"{a}_penalised", f"{b}_objective"),
                                      folder / "figures" / "attainment.png"))
            paths.append(folder / "figures" / "attainment.png")
    return paths


def fair_comparison_page(config, folder, *, executor=None, figures_url: str = "figures", progress=None) -> str:
    """Run (or resume) the tuning file ``config`` in ``folder`` and return a "Fair comparison" page.

    The page is :func:`tuning_markdown` with the tuning curve and the Pareto fronts; a docs
    build calls it on a small tuning (``docs/tune_fast.toml``) and writes the result as a page.

    Parameters
    ----------
    config : path-like
        A tuning file (:func:`studies.tuning.file.load_tuning_file`).
    folder : path-like
        Output folder (its ``tuning/`` databases make a rebuild resume instead of re-tune).
    executor : studies.run.executors.Executor, optional
    figures_url : str
        Where the page finds ``folder/figures`` (relative to the page).
    progress : callable, optional
        Called with each progress line of :func:`run_tuning` (one per trial run).

    Returns
    -------
    str
        Markdown.
    """
    from .file import load_tuning_file
    from .results import run_tuning

    tf = load_tuning_file(config)
    result = run_tuning(tf.tuning, folder, storage=tf.storage, executor=executor, statistics=tf.statistics,
                        progress=progress)
    write_tuning(result, folder)
    body = tuning_markdown(result).split("\n", 1)[1]
    figs = f"![tuning curve]({figures_url}/tuning_curve.png)\n"
    if result.fronts:
        figs += f"\n![Pareto fronts]({figures_url}/pareto.png)\n"
    return (f"# Fair comparison\n\nEvery controller tuned by the same optimizer with the same budget, "
            f"judged on held-out draws (generated from `{Path(config).name}`, configuration "
            f"{result.tuning.config_hash[:12]}; see {{doc}}`/tuning` for the protocol).\n\n{figs}{body}")

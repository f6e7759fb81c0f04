"""``crane compare``: every controller on the paper's conditions: table, figures, data."""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

from controllers import ABLATION_NAMES, CONTROLLER_NAMES  # the shipped controllers (no module is imported)

from .common import (FIGURE_FORMATS, add_common, add_controller_options, add_experiment_options, apply_experiment,
                     check_compile_cache, check_output_dir, controller_name, controller_specs, options_text,
                     parse_controller_options, preview_labels, preview_note, relabel, require_extra,
                     resolve_scenarios, run_config_hash, scenario_name, scenarios_help)

__all__ = ["add_commands", "QUICK_SCENARIOS"]

#: ``crane compare --quick``: the step without and with the random disturbance, and target
#: switching under the random disturbance (every controller but NMPC).
QUICK_SCENARIOS = ("none-v1", "random-v1", "switch-random-v1")
_EXPENSIVE = ("nmpc",)


def add_commands(sub) -> None:
    """Register ``compare`` on the ``crane`` subparsers."""
    from ..experiment.scenarios import PAPER_CONDITIONS

    fmt = argparse.RawDescriptionHelpFormatter
    p = sub.add_parser(
        "compare", help="the shipped controllers on the paper's conditions: table, figures, data",
        formatter_class=fmt,
        description="Run the shipped controllers (installed plug-ins only with --with-plugins or "
                    "--controllers) on the paper's conditions with the embedded defaults, print the "
                    "comparison table (means over seeds) and write under --out: "
                    "comparison.{md,csv,tex}, summary.csv (all metrics), figures/<scenario>.<format> and "
                    "study/ (runs.csv, provenance.json with versions, seeds and the configuration, "
                    "timeseries/*.csv).")
    p.add_argument("--quick", action="store_true",
                   help=f"short version: scenarios {', '.join(QUICK_SCENARIOS)} and every controller "
                        f"except {', '.join(_EXPENSIVE)} (unless --controllers/--scenarios say otherwise)")
    p.add_argument("--out", type=Path, default=Path("results/compare"), metavar="DIR",
                   help="output folder (default: results/compare)")
    p.add_argument("--controllers", nargs="+", type=controller_name, metavar="NAME",
                   help="controllers to compare (default: the shipped ones; a plug-in named here is loaded "
                        "and checked, and refused in one line if it fails)")
    p.add_argument("--with-plugins", action="store_true",
                   help="add every installed controller plug-in (entry-point group ocp_crane.controllers) "
                        "that loads and passes the contract check; one that does not is skipped with a "
                        "warning line")
    p.add_argument("--scenarios", nargs="+", type=scenario_name, metavar="NAME",
                   help=f"scenarios, with or without version (default: {', '.join(PAPER_CONDITIONS)}). "
                        "Known: " + scenarios_help())
    p.add_argument("--plants", choices=("given", "both"), default="given",
                   help="given (default): the scenarios as named; both: each scenario of a headline pair "
                        "(sea, move-*, actuator, sensor) also on its other plant variant, consistent first "
                        "(twice the runs). When a headline pair's scenario runs, a headline table puts the "
                        "two plants side by side with the limit-cycle share and the excess MSE over the "
                        "hindsight frontier where one is cached (docs/decisions.md#sampled-data-realism)")
    p.add_argument("--gains", nargs="+", type=Path, default=(), metavar="FILE",
                   help="tuned-gains files (written by `crane tune`): each adds its controller with those "
                        "gains, labelled <controller>-tuned, next to the defaults; a policy file (written by "
                        "`crane train`) adds its trained policy, labelled by its name")
    p.add_argument("--allow-pickle", action="store_true",
                   help="load a Stable-Baselines3 .zip given to --gains (it unpickles Python objects: its code "
                        "runs here; never done without this flag)")
    add_common(p)
    add_experiment_options(p)
    add_controller_options(p)
    p.add_argument("--information", choices=("preview", "sample"), default="preview",
                   help="what the controllers know of the reference (docs/decisions.md#information-settings): "
                        "preview (default: NMPC and lq-preview see it over their horizon, marked '(preview)') "
                        "or sample (no controller sees the future reference; those that could are marked "
                        "'(sample)')")
    p.add_argument("--format", choices=FIGURE_FORMATS, default="png", help="figure format (default png)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (the same as --no-progress)")
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    p.add_argument("--no-timeseries", action="store_true", help="do not write each run's time series")
    p.add_argument("--export", choices=("netcdf", "mat"), action="append", default=None,
                   help="also write every run's time series as study.nc (NetCDF, for xarray) or study.mat "
                        "(MATLAB) under --out, with units and provenance; may be given twice (NetCDF needs "
                        "xarray, the interop extra; .mat needs only SciPy)")
    p.set_defaults(func=_cmd_compare)


def _cmd_compare(args) -> int:
    from controllers import controller_names

    from ..report.figures import plot_scenarios
    from ..run.study import run_study
    from ..experiment.scenarios import PAPER_CONDITIONS
    from ..analysis.tables import comparison_table, never_finite_notes, to_markdown, write_tables

    start = time.perf_counter()
    controllers = args.controllers or [c for c in controller_names(ablations=False, plugins=False)
                                       if not (args.quick and c in _EXPENSIVE)]
    plugins = _installed_plugins()
    if args.with_plugins:
        controllers = list(controllers) + [c for c in plugins if c not in controllers]
    if not controllers:
        print("crane compare: error: no controller is available (controllers/ has none registered)",
              file=sys.stderr)
        return 2
    try:
        controllers = list(controllers) + _tuned_specs(args.gains, allow_pickle=args.allow_pickle)
    except ValueError as exc:
        print(f"crane compare: error: {exc}", file=sys.stderr)
        return 2
    names = args.scenarios or (QUICK_SCENARIOS if args.quick else PAPER_CONDITIONS)
    if args.plants == "both":
        if args.model is not None:
            print("crane compare: error: --plants both and --model exclude each other (both runs each headline "
                  "scenario on the two plant variants)", file=sys.stderr)
            return 2
        names = _with_twins(names)
    scs = apply_experiment(resolve_scenarios(names, args.entry, args.model), args)
    options = parse_controller_options(args.controller_options, controllers)
    controllers = controller_specs(controllers, options)
    labels = preview_labels(controllers, args.information)
    out = check_output_dir(args.out)  # before any run: a bad folder costs no simulation
    if "netcdf" in (args.export or ()):  # .mat needs SciPy only
        require_extra("xarray", "interop", "crane compare --export netcdf")
    check_compile_cache()
    quiet = args.quiet or args.no_progress
    n_runs = len(controllers) * len(scs) * args.seeds
    # the header first, so the user knows at once what runs and where it goes
    print(f"Comparison: {', '.join(labels.values())} on {', '.join(s.name for s in scs)}, "
          f"{args.seeds} seed(s) each ({n_runs} runs); output {out}", flush=True)
    for s in scs:
        print(f"  {s.name}: {s.description} (config {run_config_hash(s, options)[:12]})")
    if options:
        print(f"  controller options: {options_text(args.controller_options)} (in each config hash)")
    _print_plugins(controllers, plugins)
    note = preview_note(labels)
    if note:
        print(note)
    if args.information == "sample":
        print("  information setting: sample by sample, no controller sees the future reference "
              "(docs/decisions.md#information-settings)")
    sys.stdout.flush()
    if not quiet:
        _prepare_plants(scs)
    study = run_study(controllers, scs, n_seeds=args.seeds, progress=not quiet, information=args.information)
    try:
        study.write(out / "study", timeseries=not args.no_timeseries)
        # the tables say which controller previews
        marked = replace(study, runs=relabel(study.runs, labels))
        paths = write_tables(marked, out)
        preview = [v for v in labels.values() if v.endswith("(preview)")]
        note = (f"; {', '.join(preview)} previews the reference" if preview else
                "; sample by sample: no controller sees the future reference" if args.information == "sample" else "")
        figs = [] if args.no_figures else plot_scenarios(study, out / "figures", fmt=args.format,
                                                         descriptions={s.name: s.description + note for s in scs})
    except OSError as exc:  # full disk, folder removed meanwhile
        print(f"crane compare: error: writing the results into {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print()
    print(f"Means over seeds{'; information setting sample by sample' if args.information == 'sample' else ''}; "
          "∞ = never settled, — = undefined; settling, rise and overshoot measure the "
          f"reference's last move{_last_moves(scs)}")
    print()
    print(to_markdown(comparison_table(marked.runs)))
    for line in never_finite_notes(marked.runs):
        print(f"note: {line}")
    for row in _not_ok(study.runs).itertuples(index=False):
        print(f"note: {row.controller} on {row.scenario} (seed {row.seed}): {row.status}")
    _print_headline(study, labels)
    print(f"wrote {paths['md']}, {paths['csv']}, {paths['tex']}, {paths['summary']}, "
          f"{len(figs)} figure(s) in {out / 'figures'}, the study in {out / 'study'} "
          f"({time.perf_counter() - start:.1f} s)")
    for fmt in args.export or ():
        from ..interop.export import export_result

        print(f"wrote {export_result(study, out / 'study', fmt)}")
    return 0


def _not_ok(runs):
    """The runs that did not end ``ok``, controller by controller (the order of the table's notes)."""
    order = {c: i for i, c in enumerate(dict.fromkeys(runs["controller"]))}
    bad = runs[runs["outcome"] != "ok"]
    return bad.iloc[sorted(range(len(bad)), key=lambda i: (order[bad["controller"].iloc[i]], i))]


def _last_moves(scenarios) -> str:
    """`` (switch-none-v1: 2 → 3 m at 20 s; ...)``: the last move of every reference with more than
    one, from the scenarios that run (a changed reference says its own)."""
    moves = {}
    for sc in scenarios:
        m = sc.reference.last_move
        if m.time > 0 and m.start is not None:
            moves.setdefault(f"{m.start:g} → {m.target:g} m at {m.time:g} s", []).append(sc.name)
    if not moves:
        return ""
    return " (" + "; ".join(f"{', '.join(n)}: {text}" for text, n in moves.items()) + ")"


def _installed_plugins() -> tuple[str, ...]:
    """The installed plug-ins that load and pass the contract check; one warning line on stderr for
    each that does not: it is skipped, the comparison goes on (only a plug-in named on the command
    line is refused)."""
    from controllers.plugins import usable_plugins

    names, skipped = usable_plugins(exclude=CONTROLLER_NAMES + ABLATION_NAMES)
    for name, reason in skipped.items():
        print(f"crane compare: warning: plug-in {name!r} skipped: {reason}", file=sys.stderr, flush=True)
    return names


def _print_plugins(controllers, usable) -> None:
    """Header lines: the plug-ins that take part (with where they come from), and the usable ones
    left out of the comparison."""
    from controllers.plugins import plugin_origin

    names = {c if isinstance(c, str) else c.name for c in controllers}
    # a factory spec (a policy file's trained policy) is no plug-in: it comes from a file
    factories = {c.name for c in controllers if not isinstance(c, str) and c.factory is not None}
    joined = [n for n in names if n not in CONTROLLER_NAMES + ABLATION_NAMES and n not in factories]
    if joined:
        print("  plug-ins: " + ", ".join(f"{n} ({plugin_origin(n)})" for n in sorted(joined)))
    left = [n for n in usable if n not in names]
    if left:
        print(f"  installed plug-ins not compared: {', '.join(left)} (--with-plugins or --controllers adds them)")


def _prepare_plants(scenarios) -> None:
    """Build (or load from the compile cache) each distinct plant now, one line each on stderr.

    The runs would build them anyway; doing it here says what the first seconds are spent on.
    """
    from ocp_crane import cache_dir

    from ..run.batch import plant_for, structural_key

    seen = set()
    for sc in scenarios:
        key = (structural_key(sc.plant), sc.dt)
        if key in seen:
            continue
        seen.add(key)
        t0 = time.perf_counter()
        print(f"plant: {sc.plant.model} model, {sc.plant.n_modes} modes, dt = {sc.dt:g} s: compiling "
              f"(cached in {cache_dir()}) ...", end="", file=sys.stderr, flush=True)
        plant_for(sc.plant, sc.dt)
        print(f" {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)


def _tuned_specs(paths, *, allow_pickle: bool = False) -> list:
    """One ControllerSpec per tuned-gains file, labelled ``<controller>-tuned`` (``-tuned-2``, ...),
    or per policy file (:mod:`studies.interop.policyfile`), labelled by its name."""
    from ..experiment.gainsfile import load_gains_file
    from ..experiment.specs import ControllerSpec
    from ..interop.policyfile import is_policy_file, policy_file_spec

    specs, labels = [], set()
    for path in paths:
        if not path.exists() and any(ch in str(path) for ch in "*?["):  # the shell found no match
            raise ValueError(f"--gains {path}: no file matches this pattern (the shell passed it on as it is); "
                             f"`crane tune` writes the files of {path.parent} when the tuning has finished")
        if is_policy_file(path):
            spec = policy_file_spec(path, allow_pickle=allow_pickle)
            if spec.label in labels:
                raise ValueError(f"{path.name}: a second controller labelled {spec.label!r}: give each policy its "
                                 "own name")
            labels.add(spec.label)
            specs.append(spec)
            continue
        controller, gains, _ = load_gains_file(path)
        label, k = f"{controller}-tuned", 1
        while label in labels:
            k += 1
            label = f"{controller}-tuned-{k}"
        labels.add(label)
        specs.append(ControllerSpec(controller, label=label, gains=gains))
    return specs


def _with_twins(names) -> list[str]:
    """``names`` (versioned or not) with the other side of each headline pair, consistent first, in order."""
    from ..experiment.scenarios import HEADLINE_PAIRS, get_scenario

    out = []
    for n in names:
        full = get_scenario(n).name
        pair = next((p for p in HEADLINE_PAIRS if full in p), (full,))
        out += [m for m in pair if m not in out]
    return out


def _print_headline(study, labels) -> None:
    """The headline table (both plant variants side by side) when a headline pair's scenario ran.

    Distances to the hindsight frontier from the cache only (never a solve: tens of minutes per
    60 s scenario), validated by replay; a scenario without one is named in a note.
    """
    from ..analysis.frontier_distances import attach_frontier
    from ..analysis.headline import headline_notes, headline_pairs, headline_table
    from ..analysis.tables import to_markdown

    pairs = headline_pairs(study.runs["scenario"])
    if not pairs:
        return
    runs = attach_frontier(study, solve=False).runs.replace({"controller": labels})
    print()
    print("Headline: MSE [m²], the share of runs with a limit cycle and the excess MSE over the hindsight frontier "
          "at equal activity [-] (fast grid), consistent plant first (docs/decisions.md#sampled-data-realism)")
    print()
    print(to_markdown(headline_table(runs, pairs=pairs)))
    for line in headline_notes(runs, pairs):
        print(f"note: {line}")

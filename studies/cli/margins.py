"""``crane margins``: stability margins of the controllers with a linear form, computed and confirmed.

Writes ``margins.csv`` (one row per controller x case x input delay, units in
``margins.units.json``) and Bode and Nyquist figures of the loops with the crossings marked into
the output folder, and prints the table. The cases are the standard ones
(:data:`studies.analysis.margins.MARGIN_CASES`, :data:`~studies.analysis.margins.DAMPING_CASES`),
or one case of your own with ``--set plant.<field>=<value>`` / ``design.<field>=<value>``.
"""

from __future__ import annotations

import json
import math
import re
import sys
import time
from pathlib import Path

__all__ = ["add_commands"]


def _names(text: str) -> list[str]:
    import argparse

    from ..analysis.margins import LINEAR_FORMS

    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in LINEAR_FORMS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed: controllers with a linear form are "
                                         f"{', '.join(LINEAR_FORMS)} (comma-separated)")
    return names


def _delays(text: str) -> list[int]:
    import argparse

    from ..analysis.margins import MAX_DELAY_SAMPLES

    try:
        out = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        out = []
    if not out or not all(0 <= v <= MAX_DELAY_SAMPLES for v in out):
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed: comma-separated integers in "
                                         f"[0, {MAX_DELAY_SAMPLES}] (samples of input delay)")
    return out


def add_commands(sub) -> None:
    """Register ``margins`` on the ``crane`` subparsers."""
    from .common import FIGURE_FORMATS, float_above

    p = sub.add_parser("margins", help="stability margins of PID and LQR: both variants, mismatches, delay, damping",
                       description="Gain, phase and delay margins of the controllers with a linear form (PID, "
                                   "LQR with its Kalman filter, lq-preview's feedback part: its preview is "
                                   "feed-forward), each loop broken at the plant input: crossings "
                                   "found on the sampled loop's frequency response and checked, every gain "
                                   "margin confirmed by closed-loop eigenvalues, delay margins from loops with "
                                   "delay states (studies/analysis/margins.py). Writes margins.csv and Bode and "
                                   "Nyquist figures.")
    p.add_argument("--controllers", type=_names, default=["pid", "lqr"], metavar="NAMES",
                   help="comma-separated, among those with a linear form (default pid,lqr)")
    p.add_argument("--delays", type=_delays, default=[0, 1], metavar="N,...",
                   help="samples of input delay inside the loop, one row each (default 0,1)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="one case of your own instead of the standard ones: plant.<field>=<value> (plant and "
                        "design model) or design.<field>=<value> (design model only: a mismatch), e.g. "
                        "--set plant.model=consistent --set design.model=faithful; repeatable")
    p.add_argument("--dt", type=float_above(0.0, strict=True), default=0.1, metavar="S",
                   help="controller period [s] (default 0.1)")
    p.add_argument("--figures", choices=("nominal", "all", "none"), default="nominal",
                   help="Bode and Nyquist figures of the nominal cases (or the --set case) without delay "
                        "(default), of every row, or none")
    p.add_argument("--format", choices=FIGURE_FORMATS, default="png", help="figure format (default png)")
    p.add_argument("--out", type=Path, default=Path("results/margins"), metavar="DIR",
                   help="output folder (default results/margins)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd_margins)


def _cases(overrides):
    """The standard cases, or the one ``--set`` describes (``plant.*`` changes both models)."""
    from ..analysis.margins import DAMPING_CASES, MARGIN_CASES
    from .common import CliError, _parse_overrides

    if not overrides:
        return {**MARGIN_CASES, **DAMPING_CASES}
    from ocp_crane import CraneParams

    plant, design = _parse_overrides(overrides)
    try:
        CraneParams(**plant)
        CraneParams(**{**plant, **design})
    except (TypeError, ValueError) as exc:
        raise CliError(f"--set: {exc}") from None
    label = ", ".join([f"{k}={v}" for k, v in plant.items()] + [f"design.{k}={v}" for k, v in design.items()])
    return {label: ({**plant, **design}, plant)}


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def _num(v, fmt="{:.3g}") -> str:
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if v == math.inf:
        return "inf"
    return "-" if v != v else fmt.format(v)


def _cmd_margins(args) -> int:
    import pandas as pd

    from ..analysis.margins import MARGIN_UNITS, margin_cases
    from .common import check_output_dir

    cases = _cases(args.overrides)
    out = check_output_dir(args.out)
    start = time.perf_counter()
    if not args.quiet:
        print(f"margins of {', '.join(args.controllers)} on {len(cases)} case(s), input delays "
              f"{', '.join(map(str, args.delays))} ...", file=sys.stderr, flush=True)
    found = margin_cases(args.controllers, cases, dt=args.dt, input_delays=args.delays)
    table = pd.DataFrame([c.row() for c in found])
    path = out / "margins.csv"
    table.to_csv(path, index=False)
    (out / "margins.units.json").write_text(json.dumps(
        {"file": path.name, "units": {c: MARGIN_UNITS.get(c, "unknown") for c in table.columns}},
        indent=1, ensure_ascii=False) + "\n")
    figures = []
    if args.figures != "none":
        from ..report.margins import plot_bode, plot_nyquist

        for c in found:
            # "nominal": the exact designs without delay or extra damping, or a case of one's own without delay
            nominal = c.input_delay == 0 and (bool(args.overrides) or (c.design == c.plant
                                                                         and not c.plant.modal_damping_ratio))
            if args.figures == "all" or nominal:
                stem = f"{c.controller}_{_slug(c.case)}_delay{c.input_delay}"
                title = f"{c.controller}: {c.case}, input delay {c.input_delay}"
                for kind, plot in (("bode", plot_bode), ("nyquist", plot_nyquist)):
                    file = out / f"{kind}_{stem}.{args.format}"
                    plot(c.loop, c.margins, title=title, path=file)
                    figures.append(file)
    head = f"{'controller':<10} {'case':<36} {'delay':>5} {'stable':>6} {'GM':>7} {'GM low':>7} {'PM [deg]':>8} " \
           f"{'at [rad/s]':>10} {'DM [ms]':>8} {'DM [samples]':>12} {'confirmed':>9}"
    print(head)
    for r in table.itertuples():
        print(f"{r.controller:<10} {r.case[:36]:<36} {r.input_delay:>5} {_num(r.stable):>6} {_num(r.gain_margin):>7} "
              f"{_num(r.gain_margin_low):>7} {_num(r.phase_margin):>8} {_num(r.crossover):>10} "
              f"{_num(r.delay_margin * 1e3):>8} {_num(r.delay_margin_samples, '{:.0f}'):>12} {_num(r.confirmed):>9}"
              + ("" if r.stable else f"   stable gains {r.stable_gains}"))
    print(f"wrote {path} and {len(figures)} figure(s) in {time.perf_counter() - start:.0f} s")
    unconfirmed = table[~table["confirmed"]]
    if len(unconfirmed):
        print(f"{len(unconfirmed)} row(s) NOT confirmed by the closed-loop eigenvalues: see margins.csv",
              file=sys.stderr)
    return 0

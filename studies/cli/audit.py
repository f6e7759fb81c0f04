"""``crane audit``: the paper's table and claims beside our measured values, with verdicts."""

from __future__ import annotations

from pathlib import Path

from .common import CliError, check_output_dir, float_above, int_in, scenario_name

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register ``audit`` on the ``crane`` subparsers."""
    p = sub.add_parser("audit", help="the paper's table and claims vs our measured values, with verdicts",
                       description="Audit the paper (docs/decisions.md#audit-list): check its numbers against each other and "
                                   "physics, then run pid, lqr, proposed, hsmc and nnsmc (those available) "
                                   "and the proposed law with the printed sign e1 = x_d - x "
                                   "on the stated scenario over paired uncertain plants (a campaign), and give every "
                                   "table cell and claim a verdict: holds / does not hold / inconclusive / "
                                   "cannot be checked. Claims that compare controllers are judged on the "
                                   "campaign's paired confidence intervals with an equivalence margin.")
    p.add_argument("--scenario", type=scenario_name, default="none-v1", metavar="NAME",
                   help="scenario of the measured values (default none-v1: step to 1.2 m, no "
                        "disturbance, 20 s; the paper names none)")
    from ..experiment.campaign import MAX_DRAWS

    p.add_argument("--draws", type=int_in(2, MAX_DRAWS), default=20, metavar="N",
                   help="paired uncertain plants of the audit campaign (default 20): the table cells are "
                        "their means, the comparative claims their paired intervals")
    p.add_argument("--seed", type=int_in(0, 2**63 - 1), default=31, metavar="S",
                   help="seed of the audit campaign (its Latin hypercube and disturbance seeds; default 31)")
    p.add_argument("--margin", type=float_above(0.0, strict=False), default=0.05, metavar="M",
                   help="practical-equivalence margin on ratios (default 0.05: within +-5 %% a comparison "
                        "is 'equivalent', so an order claim does not hold)")
    p.add_argument("--confidence", type=float_above(0.0, strict=True), default=0.95, metavar="C",
                   help="confidence of the paired bootstrap intervals (default 0.95)")
    p.add_argument("--value-rtol", type=float_above(0.0, strict=True), default=0.25, metavar="R",
                   help="a table cell is reproduced within this relative tolerance (default 0.25)")
    p.add_argument("--reduction-points", type=float_above(0.0, strict=False), default=5.0, metavar="P",
                   help="a 'reduces by X %%' claim holds if ours >= X - P points (default 5)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="write audit.md, audit.csv and the campaign's runs.csv there")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_cmd_audit)



def _cmd_audit(args) -> int:
    from ..analysis.audit import AuditTolerances, run_audit

    if args.out is not None:
        check_output_dir(args.out)  # before any run: a bad folder costs no simulation
    if not args.confidence < 1 or not args.margin < 1:
        raise CliError(f"--confidence {args.confidence:g} / --margin {args.margin:g}: both must be below 1")
    if not (args.quiet or args.json):
        import sys

        print(f"audit: a paired campaign of {args.draws} uncertain plants on {args.scenario} (the audited "
              "controllers and the printed sign) ...", file=sys.stderr, flush=True)
    report = run_audit(args.scenario, draws=args.draws, seed=args.seed, margin=args.margin,
                       confidence=args.confidence,
                       tolerances=AuditTolerances(value_rtol=args.value_rtol, reduction_points=args.reduction_points))
    if args.out is not None:
        from ..units import write_units

        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "audit.md").write_text(report.to_markdown())
        frame = report.to_frame()
        frame.to_csv(args.out / "audit.csv", index=False)
        write_units(args.out / "audit.csv", frame.columns)
        report.result.write(args.out)
    if args.json:
        print(report.to_frame().to_json(orient="records", indent=2))
    else:
        c = report.campaign
        print(f"Scenario of the measured values: {report.scenario}; controllers: {', '.join(c['controllers'])}; "
              f"{c['draws']} paired uncertain plants (seed {c['seed']}), margin ±{100 * c['margin']:g} %")
        print(report.to_markdown())
    return 0

"""``crane audit``: the paper's table and claims beside our measured values, with verdicts."""

from __future__ import annotations

from pathlib import Path

from .common import float_above, int_at_least, resolve_scenarios, scenario_name

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register ``audit`` on the ``crane`` subparsers."""
    p = sub.add_parser("audit", help="the paper's table and claims vs our measured values, with verdicts",
                       description="Audit the paper (SPEC §5): check its numbers against each other and "
                                   "physics, then run pid, lqr, proposed, hsmc and nnsmc (those available) "
                                   "and the proposed law with the printed sign e1 = x_d - x "
                                   "on the stated scenario and give every table cell and claim a verdict: "
                                   "holds / does not hold / cannot be checked.")
    p.add_argument("--scenario", type=scenario_name, default="none-v1", metavar="NAME",
                   help="scenario of the measured values (default none-v1: step to 1.2 m, no "
                        "disturbance, 20 s; the paper names none)")
    p.add_argument("--seeds", type=int_at_least(1), default=1, metavar="N",
                   help="seeds per controller, averaged (default 1)")
    p.add_argument("--value-rtol", type=float_above(0.0, strict=True), default=0.25, metavar="R",
                   help="a table cell is reproduced within this relative tolerance (default 0.25)")
    p.add_argument("--reduction-points", type=float_above(0.0, strict=False), default=5.0, metavar="P",
                   help="a 'reduces by X %%' claim holds if ours >= X - P points (default 5)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="write audit.md, audit.csv and the study there")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.set_defaults(func=_cmd_audit)



def _cmd_audit(args) -> int:
    from ..analysis.audit import AUDIT_CONTROLLERS, AuditTolerances, audit_report, measured_from_runs, printed_sign_spec
    from ..experiment.specs import available_controllers
    from ..run.study import run_study

    controllers = [c for c in AUDIT_CONTROLLERS if c in available_controllers()]
    printed = printed_sign_spec()
    sc = resolve_scenarios([args.scenario], None)[0]
    study = run_study(controllers + ([printed] if printed else []), [sc], n_seeds=args.seeds, progress=False)
    report = audit_report(measured_from_runs(study.runs, sc.name), sc.name,
                   AuditTolerances(value_rtol=args.value_rtol, reduction_points=args.reduction_points))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "audit.md").write_text(report.to_markdown())
        report.to_frame().to_csv(args.out / "audit.csv", index=False)
        study.write(args.out / "study")
    if args.json:
        print(report.to_frame().to_json(orient="records", indent=2))
    else:
        print(f"Scenario of the measured values: {sc.name}: {sc.description}; "
              f"controllers: {', '.join(controllers + ([printed.name] if printed else []))}; {args.seeds} seed(s)")
        print(report.to_markdown())
    return 0

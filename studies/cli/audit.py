"""``crane audit``: the paper's table and claims beside our measured values, with verdicts."""

from __future__ import annotations

from pathlib import Path

from .common import check_output_dir, float_above, int_in, resolve_scenarios, scenario_name

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register ``audit`` on the ``crane`` subparsers."""
    p = sub.add_parser("audit", help="the paper's table and claims vs our measured values, with verdicts",
                       description="Audit the paper (docs/decisions.md#audit-list): check its numbers against each other and "
                                   "physics, then run pid, lqr, proposed, hsmc and nnsmc (those available) "
                                   "and the proposed law with the printed sign e1 = x_d - x "
                                   "on the stated scenario and give every table cell and claim a verdict: "
                                   "holds / does not hold / cannot be checked.")
    p.add_argument("--scenario", type=scenario_name, default="none-v1", metavar="NAME",
                   help="scenario of the measured values (default none-v1: step to 1.2 m, no "
                        "disturbance, 20 s; the paper names none)")
    from ..experiment.scenarios import MAX_SEEDS

    p.add_argument("--seeds", type=int_in(1, MAX_SEEDS), default=1, metavar="N",
                   help="seeds per controller, averaged (default 1)")
    p.add_argument("--value-rtol", type=float_above(0.0, strict=True), default=0.25, metavar="R",
                   help="a table cell is reproduced within this relative tolerance (default 0.25)")
    p.add_argument("--reduction-points", type=float_above(0.0, strict=False), default=5.0, metavar="P",
                   help="a 'reduces by X %%' claim holds if ours >= X - P points (default 5)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="write audit.md, audit.csv and the study there")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_cmd_audit)



def _cmd_audit(args) -> int:
    from ..analysis.audit import AUDIT_CONTROLLERS, AuditTolerances, audit_report, measured_from_runs, printed_sign_spec
    from ..experiment.specs import available_controllers
    from ..run.study import run_study

    if args.out is not None:
        check_output_dir(args.out)  # before any run: a bad folder costs no simulation
    controllers = [c for c in AUDIT_CONTROLLERS if c in available_controllers()]
    printed = printed_sign_spec()
    sc = resolve_scenarios([args.scenario], None)[0]
    quiet = args.quiet or args.json
    if not quiet:
        import sys

        n = (len(controllers) + bool(printed)) * args.seeds
        print(f"audit: running {n} runs on {sc.name} ({', '.join(controllers)}"
              f"{' and the printed sign' if printed else ''}) ...", file=sys.stderr, flush=True)
    study = run_study(controllers + ([printed] if printed else []), [sc], n_seeds=args.seeds, progress=not quiet)
    report = audit_report(measured_from_runs(study.runs, sc.name), sc.name,
                   AuditTolerances(value_rtol=args.value_rtol, reduction_points=args.reduction_points))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "audit.md").write_text(report.to_markdown())
        frame = report.to_frame()
        frame.to_csv(args.out / "audit.csv", index=False)
        from ..units import write_units

        write_units(args.out / "audit.csv", frame.columns)
        study.write(args.out / "study")
    if args.json:
        print(report.to_frame().to_json(orient="records", indent=2))
    else:
        print(f"Scenario of the measured values: {sc.name}: {sc.description}; "
              f"controllers: {', '.join(controllers + ([printed.name] if printed else []))}; {args.seeds} seed(s)")
        print(report.to_markdown())
    return 0

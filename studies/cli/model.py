"""``crane model``: the crane parameters, state layout and natural frequencies."""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, fields

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register ``model`` on the ``crane`` subparsers."""
    from ocp_crane import CraneParams

    from ..units import PARAM_UNITS

    p = sub.add_parser("model", help="print the crane parameters, state layout and natural frequencies",
                       description="Print the crane parameters, the state layout and the natural "
                                   "frequencies [Hz] of the model linearized at rest.")
    for f in fields(CraneParams):
        kind = {"int": int, "str": str}.get(f.type if isinstance(f.type, str) else f.type.__name__, float)
        p.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, type=kind, default=None,
                       metavar=f.name.upper(), help=f"override CraneParams.{f.name}"
                            + (f" [{PARAM_UNITS[f.name]}]" if PARAM_UNITS.get(f.name) else "")
                            + f" (default {f.default!r})")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd_model)


def _cmd_model(args) -> int:
    from ocp_crane import CraneModel, CraneParams

    overrides = {f.name: getattr(args, f.name) for f in fields(CraneParams) if getattr(args, f.name) is not None}
    try:
        params = CraneParams(**overrides)
    except ValueError as exc:
        print(f"crane model: error: {exc}", file=sys.stderr)
        return 2
    model = CraneModel(params)
    free = model.natural_frequencies("free")
    fixed = model.natural_frequencies("fixed")
    from ..units import PARAM_UNITS

    if args.json:
        print(json.dumps({
            "model_variant": params.model,
            "params": asdict(params),
            "units": {"params": PARAM_UNITS, "derived": {"mass_per_length": "kg/m", "added_mass_per_length": "kg/m",
                                                         "drag_coefficient": "N s²/m³"},
                      "natural_frequencies_hz": "Hz"},
            "derived": {"mass_per_length": params.mass_per_length,
                        "added_mass_per_length": params.added_mass_per_length,
                        "drag_coefficient": params.drag_coefficient},
            "state_labels": list(model.state_labels),
            "natural_frequencies_hz": {"trolley_free": free.tolist(), "trolley_fixed": fixed.tolist()},
        }, indent=2))
        return 0
    print(f"Crane model, variant: {params.model}")
    for f in fields(params):
        unit = PARAM_UNITS.get(f.name, "")
        v = getattr(params, f.name)
        text = f"{v:g}" if isinstance(v, float) else repr(v)
        print(f"  {f.name:<20} {text}" + (f" {unit}" if unit not in ("", "-") else ""))
    print(f"  {'m_a (added mass)':<20} {params.added_mass_per_length:.4g} kg/m")
    print(f"  {'k_d (drag)':<20} {params.drag_coefficient:.4g} N s^2/m^3")
    print(f"State ({model.nx}): " + ", ".join(model.state_labels))
    print("Natural frequencies [Hz]")
    print("  trolley free : " + ", ".join(f"{v:.4g}" for v in free))
    print("  trolley fixed: " + ", ".join(f"{v:.4g}" for v in fixed))
    return 0


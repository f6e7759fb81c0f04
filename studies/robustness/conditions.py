"""What a robustness matrix varies: its configuration (a ``[robustness]`` table) and its conditions.

:class:`RobustnessConfig` is every axis of the matrix (checked at construction, read from a
TOML file by :meth:`RobustnessConfig.from_toml`); :func:`conditions` turns it into the
matrix's columns (:class:`Condition`: how the plant, design, sensor and actuator differ), nominal
first, one axis at a time. :mod:`studies.robustness.matrix` runs them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

__all__ = ["RobustnessConfig", "Condition", "conditions", "BOX_PARAMETERS", "BOX_CANDIDATES"]

#: Parameters of the worst-case box (relative errors of the plant against the design).
BOX_PARAMETERS = ("C_a", "C_d", "EI", "m_t", "m_r")
#: The CraneParams fields a box may scale (non-zero at the defaults).
BOX_CANDIDATES = ("m_t", "m_r", "L", "d", "EI", "c", "rho", "C_a", "C_d")
#: Names accepted in ``parameters``: a CraneParams field, or "masses" for m_t and m_r together.
_PARAMETER_GROUPS = {"C_a": ("C_a",), "C_d": ("C_d",), "EI": ("EI",), "masses": ("m_t", "m_r"),
                     "m_t": ("m_t",), "m_r": ("m_r",), "c": ("c",), "d": ("d",)}


@dataclass(frozen=True, kw_only=True)
class RobustnessConfig:
    """What a robustness study runs (the ``[robustness]`` table of its TOML file).

    Parameters
    ----------
    controllers : tuple of str
        Registered controller names (ablations included).
    scenarios : tuple of str
        Base scenarios (:func:`studies.experiment.scenarios.get_scenario`).
    seeds : int
        Runs per controller, scenario and condition (>= 1).
    duration : float, optional
        Run length [s] replacing the scenarios' own.
    metric : str
        The metric of the relative colour and the worst case (:data:`studies.metrics.METRICS`).
    model_swap : bool
        Include the faithful <-> consistent conditions.
    design_modes : tuple of int
        Design-model mode counts against a plant with ``plant_modes``.
    plant_modes : int
        Modes of the plant in the mode conditions.
    parameters : tuple of str
        Plant parameters to perturb: ``C_a``, ``C_d``, ``EI``, ``masses`` (m_t and m_r), ...
    parameter_errors : tuple of float
        Relative errors, each applied with both signs (``0.3``: -30 % and +30 %), in (0, 1).
    noise_levels : tuple of 5-tuples
        Sensor-noise standard deviations of ``x, x', w(L), w_t(L), w_y(L)``.
    input_delays : tuple of int
        Input delays [samples], >= 1.
    rate_limits : tuple of float
        Actuator rate limits [N/s], > 0.
    modal_damping : tuple of float
        Extra modal damping ratios ``zeta`` [-] of the plant, in (0, 1) (the damping axis).
    damping_delay : bool
        Also every damping ratio with every input delay.
    latency : tuple
        ``"measured"`` or seconds: computation-latency conditions (default none: measured
        latencies make the results depend on the machine).
    worst_case_box : float
        Half-width of the worst-case box as a relative error (0: no worst case).
    worst_case_parameters : tuple of str
        The box's parameters (:data:`BOX_CANDIDATES`), default :data:`BOX_PARAMETERS`.
    worst_case_vertices : bool
        Start from the box's vertices (all ``2^k`` up to ``k = 8``, a fraction of 256 above).
    worst_case_draws : int
        Latin-hypercube draws.
    worst_case_refine : int
        How many of the worst draws the coordinate search refines.
    worst_case_rounds : int
        Rounds of the coordinate search (step ``box / 2``, halved each round).
    worst_case_seed : int
        Seed of the Latin hypercube.
    runaway : float
        A run whose largest tracking error exceeds ``runaway`` times its move has diverged.
    """

    controllers: tuple = ("pid", "lqr", "hsmc", "nnsmc", "proposed", "nmpc")
    scenarios: tuple = ("none", "random")
    seeds: int = 1
    duration: float | None = None
    metric: str = "mse"
    model_swap: bool = True
    design_modes: tuple = (1, 2, 4)
    plant_modes: int = 8
    parameters: tuple = ("C_a", "C_d", "EI", "masses")
    parameter_errors: tuple = (0.1, 0.3, 0.5)
    noise_levels: tuple = ((1e-3, 1e-3, 1e-3, 1e-3, 1e-4), (5e-3, 5e-3, 5e-3, 5e-3, 5e-4))
    input_delays: tuple = (1, 2)
    rate_limits: tuple = (1000.0, 250.0)
    modal_damping: tuple = (0.001, 0.005, 0.02)
    damping_delay: bool = True
    latency: tuple = ()
    worst_case_box: float = 0.3
    worst_case_parameters: tuple = BOX_PARAMETERS
    worst_case_vertices: bool = True
    worst_case_draws: int = 16
    worst_case_refine: int = 3
    worst_case_rounds: int = 2
    worst_case_seed: int = 0
    runaway: float = 10.0

    def __post_init__(self):
        from controllers import controller_names
        from controllers.realtime import check_latency

        from ..metrics import METRICS

        def fail(name, value, allowed):
            raise ValueError(f"[robustness] {name} = {value!r} is not allowed: {allowed}")

        def ints(name, lo, hi):  # bounded above too: a huge count passes the file and exhausts the run
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                fail(name, v, f"must be an integer in [{lo}, {hi}]")

        for name in ("controllers", "scenarios", "design_modes", "parameters", "parameter_errors",
                     "noise_levels", "input_delays", "rate_limits", "modal_damping", "latency",
                     "worst_case_parameters"):
            v = getattr(self, name)
            if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
                fail(name, v, "must be a list")
            object.__setattr__(self, name, tuple(tuple(x) if isinstance(x, list) else x for x in v))
        allowed = controller_names()
        for c in self.controllers:
            if c not in allowed:
                fail("controllers", c, f"must be among {', '.join(allowed)}")
        if not self.controllers or not self.scenarios:
            fail("controllers" if not self.controllers else "scenarios", [], "must not be empty")
        from ..experiment import get_scenario

        for s in self.scenarios:
            try:
                get_scenario(s)
            except ValueError as exc:
                fail("scenarios", s, str(exc))
        from ..experiment import LIMITS, MAX_DRAWS, MAX_PERIODS

        ints("seeds", 1, MAX_DRAWS)
        ints("plant_modes", 1, 30)
        ints("worst_case_draws", 0, 10_000)
        ints("worst_case_refine", 0, 1_000)
        ints("worst_case_rounds", 0, 30)
        ints("worst_case_seed", 0, LIMITS["integer"])
        if self.metric not in METRICS:
            fail("metric", self.metric, f"must be one of {', '.join(METRICS)}")
        if self.duration is not None and not (isinstance(self.duration, (int, float)) and
                                              not isinstance(self.duration, bool) and
                                              math.isfinite(self.duration) and self.duration > 0):
            fail("duration", self.duration, "must be a finite number of seconds > 0")
        if self.duration is not None:
            for s in self.scenarios:
                longest = MAX_PERIODS * get_scenario(s).dt
                if self.duration > longest:
                    fail("duration", self.duration, f"must be at most {longest:g} s ({MAX_PERIODS} periods of {s})")
        for m in self.design_modes:
            if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= 30:
                fail("design_modes", m, "each must be an integer in [1, 30]")
        for p in self.parameters:
            if p not in _PARAMETER_GROUPS:
                fail("parameters", p, f"each must be one of {', '.join(_PARAMETER_GROUPS)}")
        for e in self.parameter_errors:
            if isinstance(e, bool) or not isinstance(e, (int, float)) or not 0 < e < 1:
                fail("parameter_errors", e, "each must be a relative error in (0, 1)")
        for n in self.noise_levels:
            if not (isinstance(n, tuple) and len(n) == 5 and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
                    for v in n)):
                fail("noise_levels", n, "each must be 5 finite standard deviations >= 0")
        for d in self.input_delays:
            if isinstance(d, bool) or not isinstance(d, int) or not 1 <= d <= 1000:
                fail("input_delays", d, "each must be an integer number of samples in [1, 1000]")
        for r in self.rate_limits:
            if isinstance(r, bool) or not isinstance(r, (int, float)) or not (math.isfinite(r) and r > 0):
                fail("rate_limits", r, "each must be a finite rate > 0 [N/s]")
        for z in self.modal_damping:
            if isinstance(z, bool) or not isinstance(z, (int, float)) or not 0 < z < 1:
                fail("modal_damping", z, "each must be a damping ratio in (0, 1)")
        for p in self.worst_case_parameters:
            if p not in BOX_CANDIDATES:
                fail("worst_case_parameters", p, f"each must be one of {', '.join(BOX_CANDIDATES)}")
        if not self.worst_case_parameters or len(set(self.worst_case_parameters)) != len(self.worst_case_parameters):
            fail("worst_case_parameters", list(self.worst_case_parameters), "must be distinct names, at least one")
        for lat in self.latency:
            try:
                check_latency(lat)
            except ValueError as exc:
                fail("latency", lat, str(exc))
        b = self.worst_case_box
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not 0 <= b < 1:
            fail("worst_case_box", b, "must be a relative error in [0, 1) (0: no worst case)")
        if not (isinstance(self.runaway, (int, float)) and self.runaway > 1):
            fail("runaway", self.runaway, "must be a number > 1")
        for name in ("model_swap", "damping_delay", "worst_case_vertices"):
            if getattr(self, name) not in (True, False) or not isinstance(getattr(self, name), bool):
                fail(name, getattr(self, name), "must be true or false")

    @classmethod
    def from_toml(cls, path) -> "RobustnessConfig":
        """Read the ``[robustness]`` table of a TOML file (an untrusted file: every key checked,
        :mod:`studies.experiment.tomlfile`).

        Raises
        ------
        studies.experiment.tomlfile.TomlFileError
            One line: a file that is not TOML, a missing table, an unknown key or a bad value.
        """
        from ..experiment import read_toml

        path = Path(path)
        return cls.from_dict(read_toml(path, what="a robustness file is a page of TOML"), where=path.name)

    @classmethod
    def from_dict(cls, doc: dict, where: str = "config") -> "RobustnessConfig":
        """The configuration from a parsed document holding a ``[robustness]`` table."""
        from ..experiment import Checker, first_line

        ck = Checker(where)
        ck.keys("top level:", doc, {"robustness": ("table", True)})
        table = doc["robustness"]
        ck.keys("[robustness]", table, {f.name: ("any", False) for f in fields(cls)})
        for key, value in table.items():
            ck.plain("[robustness]", key, value)
        try:
            return cls(**table)
        except (TypeError, ValueError) as exc:
            ck.fail("", first_line(exc))


@dataclass(frozen=True)
class Condition:
    """One cell column of the matrix: how the plant, design, sensor and actuator differ.

    Attributes
    ----------
    label : str
        Column label, e.g. ``"C_d +30 %"``.
    axis : str
        ``nominal``, ``model``, ``modes``, ``parameter``, ``noise``, ``delay``, ``damping``,
        ``damping-delay``, ``rate``, ``latency``.
    slug : str
        Part of the scenario names (lower case).
    plant : dict
        CraneParams changes of the plant (absolute values).
    design : dict
        CraneParams changes of the design model, on the base scenario's plant.
    noise : tuple of 5 float, optional
        Sensor noise (replaces the scenario's).
    input_delay : int
        Samples.
    rate_limit : float, optional
        [N/s].
    latency : str or float
        ``"none"``, ``"measured"`` or seconds.
    """

    label: str
    axis: str
    slug: str
    plant: dict = field(default_factory=dict)
    design: dict = field(default_factory=dict)
    noise: tuple | None = None
    input_delay: int = 0
    rate_limit: float | None = None
    latency: object = "none"


def conditions(config: RobustnessConfig, nominal=None) -> list[Condition]:
    """The conditions of ``config``, nominal first, one axis at a time.

    Parameters
    ----------
    config : RobustnessConfig
    nominal : ocp_crane.CraneParams, optional
        The nominal parameters the relative errors scale (default ``CraneParams()``).
    """
    from ocp_crane import CraneParams

    p0 = nominal or CraneParams()
    out = [Condition("nominal", "nominal", "nom")]
    if config.model_swap:
        other = "consistent" if p0.model == "faithful" else "faithful"
        out += [Condition(f"{other} plant, exact design", "model", f"{other[:4]}",
                          plant={"model": other}, design={"model": other}),
                Condition(f"{p0.model} design, {other} plant", "model", f"{p0.model[:4]}-on-{other[:4]}",
                          plant={"model": other}),
                Condition(f"{other} design, {p0.model} plant", "model", f"{other[:4]}-on-{p0.model[:4]}",
                          design={"model": other})]
    n_quad = max(p0.n_quad, 2 * config.plant_modes)
    for m in config.design_modes:
        out.append(Condition(f"{m}-mode design, {config.plant_modes}-mode plant", "modes",
                             f"modes{m}-on-{config.plant_modes}",
                             plant={"n_modes": config.plant_modes, "n_quad": n_quad},
                             design={"n_modes": m, "n_quad": max(p0.n_quad, 2 * m)}))
    for group in config.parameters:
        for e in config.parameter_errors:
            for sign in (-1, 1):
                f = 1 + sign * e
                pct = f"{sign * e * 100:+.0f} %"
                out.append(Condition(f"{group} {pct}", "parameter",
                                     f"{group.lower()}{'+' if sign > 0 else 'm'}{round(e * 100)}",
                                     plant={n: getattr(p0, n) * f for n in _PARAMETER_GROUPS[group]}))
    for i, n in enumerate(config.noise_levels):
        out.append(Condition(f"noise {n[0] * 1e3:g} mm, {n[1] * 1e3:g} mm/s", "noise", f"noise{i + 1}",
                             noise=tuple(float(v) for v in n)))
    for d in config.input_delays:
        out.append(Condition(f"input delay {d}", "delay", f"delay{d}", input_delay=int(d)))
    for z in config.modal_damping:
        out.append(Condition(f"plant ζ = {100 * z:g} %", "damping", f"zeta{100 * z:g}pct",
                             plant={"modal_damping_ratio": float(z)}))
    if config.damping_delay:
        for d in config.input_delays:
            for z in config.modal_damping:
                out.append(Condition(f"input delay {d}, plant ζ = {100 * z:g} %", "damping-delay",
                                     f"delay{d}-zeta{100 * z:g}pct", plant={"modal_damping_ratio": float(z)},
                                     input_delay=int(d)))
    for r in config.rate_limits:
        out.append(Condition(f"rate limit {r:g} N/s", "rate", f"rate{r:g}", rate_limit=float(r)))
    for lat in config.latency:
        out.append(Condition(f"latency {lat}", "latency", f"latency-{lat}", latency=lat))
    return out

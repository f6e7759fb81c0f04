"""Scenarios: frozen, versioned, seeded descriptions of a closed-loop run
(docs/decisions.md#scenario-definitions).

A :class:`Scenario` fixes everything about a run except the controller: the plant's
parameters (and model variant), the parameters the controllers design with (a mismatch
is explicit: ``design`` differs from ``plant``), the reference, the disturbance, the
duration, the controller period and the seed. Its name carries a version (``"low-v1"``):
a scenario that changes gets a new version, so a published number stays traceable.

The paper's conditions are ready-made (:data:`SCENARIOS`, :func:`get_scenario`):

======================  ============================================================
name                    run
======================  ============================================================
``none-v1``             step 0 -> 1.2 m, no disturbance, 20 s
``low-v1``              step, ``-50 sin(2 pi 0.3 t)`` on the trolley, 20 s
``high-v1``             step, ``50 sin(2 pi 8 t)``, 20 s
``random-v1``           step, ``20 sin(2 pi 0.3 t) + 20 sin(2 pi 5 t) + N(0, 20^2)``, 20 s
``random-prose-v1``     step, the prose variant ``2 sin + 2 sin + N(0, 5^2)``, 20 s
``smooth-v1``           quintic rest-to-rest 0 -> 1.2 m in 5 s, no disturbance, 20 s
``switch-<d>-v1``       targets 1, 2, 3 m at 0, 10, 20 s, 30 s, disturbance ``<d>`` in
                        none, low, high, random
======================  ============================================================

The headline scenarios (:data:`HEADLINE_SCENARIOS`, docs/decisions.md#sampled-data-realism: ours,
with sampled-data realism; whether each one discriminates is the frontier's verdict,
:func:`studies.analysis.frontier_distances.discrimination`) run 60 s on the consistent plant with one sample of computation delay for every controller
(:data:`~studies.experiment.realism.SAMPLED_DATA`); each has a ``-faithful`` twin on the
paper's plant (:data:`HEADLINE_PAIRS`, the consistent one first):

======================  ============================================================
name                    run
======================  ============================================================
``sea-v1``              step 0 -> 1.2 m, then regulation under a 0.2 m/s current and
                        JONSWAP waves (4 std = 60 N, T_p = 8 s) distributed on the load
``move-<s>-v1``         step 0 -> ``s`` m, ``s`` in 0.3, 0.6, 1.2, 2, 3 (saturation is
                        not the whole story)
``actuator-v1``         step 0 -> 1.2 m through an actuator with a 0.2 s lag and a
                        1000 N/s rate limit
``sensor-v1``           step 0 -> 1.2 m, sensor noise and a 0.1 mm trolley encoder
======================  ============================================================

Each scenario names the metric its yardstick (the hindsight frontier,
:mod:`studies.analysis.frontier`) minimises and measures the runs on
(:attr:`Scenario.yardstick`): the whole-run ``mse`` by default, ``regulation_mse`` (from 10 s
after the move on) for the regulation scenarios ``sea-v1`` and its twin, where the whole run's
MSE would be the move's.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, replace
import numpy as np

from ocp_crane import CraneParams

from .disturbances import DISTURBANCES, ENTRIES, Disturbance
from .envelope import DEFAULT_ENVELOPE, ValidityEnvelope
from .realism import SAMPLED_DATA, Actuation
from .references import Quintic, Reference, Step, TargetSwitching
from .specs import run_seed
from .waves import WaveLoad

__all__ = ["Scenario", "SCENARIOS", "PAPER_CONDITIONS", "get_scenario", "HEADLINE_SCENARIOS", "HEADLINE_PAIRS",
           "MOVE_SIZES", "with_damping", "YARDSTICKS"]

#: The metrics a scenario's yardstick can use (:attr:`Scenario.yardstick`, names of
#: :mod:`studies.metrics`): the whole run's MSE, or the MSE from 10 s after the move on.
YARDSTICKS = ("mse", "regulation_mse")

#: Most controller periods in one run (``duration / dt``): 100,000 is 10,000 s at 10 Hz; a run
#: keeps its whole time series (~0.1 kB per period and run), so longer runs do not fit.
MAX_PERIODS = 100_000
#: Most seeds (runs) per (controller, scenario) of a study.
MAX_SEEDS = 10_000
#: Largest run index a seed is derived from.
MAX_SEED_INDEX = 2**32 - 1

_NAME = re.compile(r"^[a-z0-9][a-z0-9_+.-]*-v[0-9]+$")


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """Everything about a closed-loop run except the controller.

    Parameters
    ----------
    name : str
        Versioned name, ``<base>-v<N>`` (lower case), e.g. ``"low-v1"``.
    plant : ocp_crane.CraneParams
        Parameters (and ``model`` variant) of the simulated crane.
    design : ocp_crane.CraneParams, optional
        Parameters the model-based controllers design with. ``None``: the plant's (no
        mismatch).
    reference : Reference
        :class:`~studies.experiment.references.Step`, :class:`~studies.experiment.references.Quintic` or
        :class:`~studies.experiment.references.TargetSwitching`.
    disturbance : Disturbance
        The external force and where it enters.
    duration : float
        Run length [s], a whole number of periods ``dt``, at most :data:`MAX_PERIODS` periods.
    dt : float
        Controller period [s], > 0 (paper: 0.1).
    seed : int
        Base seed, >= 0; run ``i`` of a study gets :meth:`run_seeds` ``(n)[i]``.
    x0 : float
        Initial trolley position [m]; the load starts at rest, undeflected.
    u_min, u_max : float
        Input bounds [N] the controllers clip to (paper: -200, 200).
    measurement_noise : tuple of 5 float, optional
        Sensor noise standard deviations (:data:`ocp_crane.MEASUREMENT_LABELS` units); off.
    envelope : ValidityEnvelope, optional
        Physical limits of a valid run (:mod:`studies.experiment.envelope`); ``None``:
        :data:`~studies.experiment.envelope.DEFAULT_ENVELOPE` (tip deflection
        <= 0.2 L, trolley within 5 m of the reference's range). Only a non-default envelope
        enters :meth:`to_dict` (and so a campaign's hash).
    actuation : studies.experiment.realism.Actuation, optional
        Computation delay, actuator and quantizer applied to every controller
        (:meth:`actuated`); ``None``: none (the paper's ideal loop). Only a non-ideal one
        enters :meth:`to_dict`.
    description : str
        One line for tables and ``--help``.
    yardstick : str
        The tracking metric of the scenario's hindsight frontier (:data:`YARDSTICKS`): what it
        minimises and what a run's distance to it is measured on. ``"mse"``: the whole run
        (:func:`studies.metrics.mse`); ``"regulation_mse"``: from 10 s after the move on
        (:func:`studies.metrics.regulation_mse`), for a regulation scenario. An analysis choice:
        it changes no run, so it is not in :meth:`to_dict` (nor a campaign's hash); the
        frontier's key has its window.

    Raises
    ------
    ValueError
        Naming the field, the value and the allowed range.

    Examples
    --------
    >>> sc = get_scenario("low")
    >>> sc.name, sc.n_periods, sc.reference_array().shape
    ('low-v1', 200, (201, 3))
    """

    name: str
    plant: CraneParams = dataclasses.field(default_factory=CraneParams)
    design: CraneParams | None = None
    reference: Reference = dataclasses.field(default_factory=Step)
    disturbance: Disturbance = dataclasses.field(default_factory=lambda: DISTURBANCES["none"])
    duration: float = 20.0
    dt: float = 0.1
    seed: int = 0
    x0: float = 0.0
    u_min: float = -200.0
    u_max: float = 200.0
    measurement_noise: tuple | None = None
    envelope: ValidityEnvelope | None = None
    description: str = ""
    actuation: Actuation | None = None
    yardstick: str = "mse"

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            _fail("name", self.name, "must look like '<base>-v<N>', lower case, e.g. 'low-v1'")
        if not isinstance(self.plant, CraneParams):
            _fail("plant", self.plant, "must be an ocp_crane.CraneParams")
        if self.design is not None and not isinstance(self.design, CraneParams):
            _fail("design", self.design, "must be an ocp_crane.CraneParams or None")
        if not isinstance(self.reference, Reference):
            _fail("reference", self.reference, "must be a Step, Quintic or TargetSwitching")
        if not isinstance(self.disturbance, Disturbance):
            _fail("disturbance", self.disturbance, "must be a studies.experiment.disturbances.Disturbance")
        for f in ("duration", "dt"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                _fail(f, v, "must be finite and > 0")
            object.__setattr__(self, f, float(v))
        n = self.duration / self.dt
        if n > MAX_PERIODS:
            _fail("duration", self.duration, f"must be at most {MAX_PERIODS} periods dt = {self.dt} "
                                             f"({MAX_PERIODS * self.dt:g} s)")
        if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
            _fail("duration", self.duration, f"must be a whole number (>= 1) of periods dt = {self.dt}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            _fail("seed", self.seed, "must be an integer >= 0")
        for f in ("x0", "u_min", "u_max"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                _fail(f, v, "must be finite")
            object.__setattr__(self, f, float(v))
        if not self.u_min < self.u_max:
            _fail("u_max", self.u_max, f"must be > u_min = {self.u_min}")
        if self.measurement_noise is not None:
            mn = tuple(float(v) for v in self.measurement_noise)
            if len(mn) != 5 or not all(math.isfinite(v) and v >= 0 for v in mn):
                _fail("measurement_noise", self.measurement_noise, "must be 5 finite values >= 0 or None")
            object.__setattr__(self, "measurement_noise", mn)
        if self.envelope is not None and not isinstance(self.envelope, ValidityEnvelope):
            _fail("envelope", self.envelope, "must be a ValidityEnvelope or None")
        if self.envelope == DEFAULT_ENVELOPE:
            object.__setattr__(self, "envelope", None)  # one spelling of the default (and of the hash)
        if self.actuation is not None and not isinstance(self.actuation, Actuation):
            _fail("actuation", self.actuation, "must be a studies.experiment.realism.Actuation or None")
        if self.actuation is not None and self.actuation.is_ideal:
            object.__setattr__(self, "actuation", None)
        if self.yardstick not in YARDSTICKS:
            _fail("yardstick", self.yardstick, f"must be one of {YARDSTICKS}")

    # -- derived ------------------------------------------------------------------
    @property
    def base_name(self) -> str:
        """The name without its version, e.g. ``"low"``."""
        return self.name.rsplit("-v", 1)[0]

    @property
    def version(self) -> int:
        """The version number in the name."""
        return int(self.name.rsplit("-v", 1)[1])

    @property
    def design_params(self) -> CraneParams:
        """Parameters for the controllers' design model (the plant's if ``design`` is None)."""
        return self.plant if self.design is None else self.design

    @property
    def mismatch(self) -> bool:
        """True when the controllers design with parameters other than the plant's."""
        return self.design is not None and self.design != self.plant

    @property
    def validity(self) -> ValidityEnvelope:
        """The envelope of a valid run (:attr:`envelope` or :data:`DEFAULT_ENVELOPE`)."""
        return DEFAULT_ENVELOPE if self.envelope is None else self.envelope

    @property
    def n_periods(self) -> int:
        """Number of controller periods ``K = duration / dt``."""
        return int(round(self.duration / self.dt))

    @property
    def time(self) -> np.ndarray:
        """Sample times ``k dt``, ``k = 0..K``, shape (K+1,) [s]."""
        return np.arange(self.n_periods + 1) * self.dt

    def reference_array(self) -> np.ndarray:
        """``[x_d, x_d', x_d'']`` at the samples, shape (K+1, 3)."""
        return self.reference.sample(self.time)

    def run_seeds(self, n: int | None = None, *, indices=None) -> list[int]:
        """Seeds of runs ``0..n-1`` (or of the runs ``indices``): fixed by ``seed``, independent
        of the controller.

        Returns
        -------
        list of int
            :func:`~studies.experiment.specs.run_seed` ``(seed, i)`` for ``i < n`` or ``i`` in
            ``indices`` (32-bit ints).
        """
        if indices is None:
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= MAX_SEEDS:
                raise ValueError(f"n = {n!r} is not allowed: the number of seeds must be an integer in "
                                 f"[1, {MAX_SEEDS}]")
            indices = range(n)
        else:
            indices = list(indices)
            if not indices or len(indices) > MAX_SEEDS or not all(
                    not isinstance(i, bool) and isinstance(i, (int, np.integer)) and 0 <= i <= MAX_SEED_INDEX
                    for i in indices):
                raise ValueError(f"indices = {indices[:5]!r} is not allowed: must be 1 to {MAX_SEEDS} integers "
                                 f"in [0, {MAX_SEED_INDEX}]")
        return [run_seed(self.seed, int(i)) for i in indices]

    def forcing(self, seeds, n_sines: int = 3) -> np.ndarray:
        """Forcing coefficients of the runs with ``seeds``, shape (K, B, n_forcing)."""
        if isinstance(self.disturbance, WaveLoad):  # sampled at the scenario's period
            return self.disturbance.forcing(self.n_periods, seeds=seeds, n_sines=n_sines, dt=self.dt)
        return self.disturbance.forcing(self.n_periods, seeds=seeds, n_sines=n_sines)

    def actuated(self, controller):
        """``controller`` inside the scenario's :attr:`actuation` (itself when there is none)."""
        return controller if self.actuation is None else self.actuation.apply(controller)

    def with_(self, **changes) -> "Scenario":
        """A copy with ``changes`` (:func:`dataclasses.replace`); give it a new name if it is a new scenario."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """A JSON-ready description (nested dataclasses as dicts, the reference's kind named)."""
        d = dataclasses.asdict(self)
        del d["yardstick"]  # the analysis's choice, not the run's (the class docstring)
        d["reference"] = {"kind": self.reference.kind, **dataclasses.asdict(self.reference)}
        d["design"] = None if self.design is None else dataclasses.asdict(self.design)
        d["mismatch"] = self.mismatch
        if self.envelope is None:
            del d["envelope"]  # the default envelope: absent, so existing campaign hashes stand
        if self.actuation is None:
            del d["actuation"]  # likewise the ideal loop
        if isinstance(self.disturbance, WaveLoad):
            d["disturbance"]["kind"] = "jonswap"
        return d


def _fail(name, value, allowed):
    raise ValueError(f"Scenario.{name} = {value!r} is not allowed: {allowed}")


def _paper_scenarios() -> dict[str, Scenario]:
    out = {}
    step = Step(target=1.2)
    labels = {"none": "no disturbance", "low": "low-frequency disturbance",
              "high": "high-frequency disturbance", "random": "random disturbance",
              "random-prose": "random disturbance, prose variant (2 sin + 2 sin + N(0, 5²))"}
    for key in ("none", "low", "high", "random", "random-prose"):
        d = DISTURBANCES[key]
        out[f"{key}-v1"] = Scenario(name=f"{key}-v1", reference=step, disturbance=d, duration=20.0,
                                    description=f"step 0 → 1.2 m, {labels[key]}, F = {d.describe()} [N]")
    out["smooth-v1"] = Scenario(name="smooth-v1", reference=Quintic(), duration=20.0,
                                description="quintic rest-to-rest move 0 → 1.2 m in 5 s, no disturbance")
    for key in ("none", "low", "high", "random"):
        d = DISTURBANCES[key]
        out[f"switch-{key}-v1"] = Scenario(
            name=f"switch-{key}-v1", reference=TargetSwitching(), disturbance=d, duration=30.0,
            description=f"target switching 1, 2, 3 m at 0, 10, 20 s, {labels[key]}")
    return out


#: Sizes [m] of the family of moves ``move-<s>-v1``.
MOVE_SIZES = (0.3, 0.6, 1.2, 2.0, 3.0)
#: Sensor noise of ``sensor-v1``: the robustness matrix's first level (std of x [m], x' [m/s],
#: w(L) [m], w_t(L) [m/s], w_y(L) [-]).
_SENSOR_NOISE = (1e-3, 1e-3, 1e-3, 1e-3, 1e-4)
#: ``sensor-v1``'s resolutions: a 0.1 mm trolley encoder, and the speed differenced from it
#: (0.1 mm / 0.1 s = 1 mm/s); the load's sensors unquantized.
_ENCODER = (1e-4, 1e-3, 0.0, 0.0, 0.0)


def _headline_scenarios() -> dict[str, Scenario]:
    """The headline scenarios (sampled-data realism), each on the consistent plant then its faithful twin."""
    step = Step(target=1.2)
    sea = WaveLoad(name="sea", significant_force=60.0, peak_period=8.0)
    current = 0.2  # m/s: k_d L U^2 = 82 N of steady drag, 41 % of the actuator (consistent plant)
    base = [
        dict(name="sea", reference=step, disturbance=sea, current=current, yardstick="regulation_mse",
             description=f"{_words(step)}, then regulation under a {current:g} m/s current and "
                         f"{sea.describe()}; one sample of delay, 60 s"),
        *[dict(name=f"move-{s:g}", reference=Step(target=s), description=f"{_words(Step(target=s))}, no disturbance; "
                                                                            "one sample of delay, 60 s")
          for s in MOVE_SIZES],
        dict(name="actuator", reference=step, actuation=Actuation(input_delay=1, lag=0.2, rate_limit=1000.0),
             description=f"{_words(step)} through an actuator with a 0.2 s lag and a 1000 N/s rate limit; "
                         "one sample of delay, 60 s"),
        dict(name="sensor", reference=step, actuation=Actuation(input_delay=1, quantization=_ENCODER),
             noise=_SENSOR_NOISE,
             description=f"{_words(step)}, sensor noise (1 mm, 1 mm/s) and a 0.1 mm trolley encoder; "
                         "one sample of delay, 60 s"),
    ]
    out = {}
    for b in base:
        for variant, suffix in (("consistent", ""), ("faithful", "-faithful")):
            plant = CraneParams(model=variant, current_speed=b.get("current", 0.0))
            name = f"{b['name']}{suffix}-v1"
            out[name] = Scenario(name=name, plant=plant, reference=b["reference"],
                                 disturbance=b.get("disturbance", DISTURBANCES["none"]), duration=60.0,
                                 measurement_noise=b.get("noise"), actuation=b.get("actuation", SAMPLED_DATA),
                                 yardstick=b.get("yardstick", "mse"),
                                 description=b["description"] + f" ({variant} plant)")
    return out


def _words(reference) -> str:
    """A step in words, as the ready-made descriptions begin (``step 0 → 1.2 m``)."""
    return f"step {reference.start:g} → {reference.target:g} m"


def with_damping(scenario: Scenario, ratio: float) -> Scenario:
    """``scenario`` on a plant with extra modal damping ``ratio`` [-] on every flexible mode.

    The structural-damping sensitivity axis (:data:`~studies.experiment.realism.DAMPING_RATIOS`):
    the plant's ``modal_damping_ratio`` (the controllers still design with the scenario's own
    parameters, so the damping is a mismatch, as in the margins' ``DAMPING_CASES``). The name
    gets ``-zeta<percent>pct``, e.g. ``sea-zeta0.5pct-v1``.
    """
    if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or not (math.isfinite(ratio) and ratio >= 0):
        raise ValueError(f"ratio = {ratio!r} is not allowed: must be finite and >= 0 (a damping ratio [-])")
    design = scenario.design_params
    return scenario.with_(name=f"{scenario.base_name}-zeta{100 * ratio:g}pct-v{scenario.version}",
                          plant=replace(scenario.plant, modal_damping_ratio=float(ratio)), design=design,
                          description=scenario.description + f", plant ζ + {100 * ratio:g} %")


#: The ready-made scenarios, by versioned name (listed in the module docstring).
#:
#: :meta hide-value:
SCENARIOS: dict[str, Scenario] = {**_paper_scenarios(), **_headline_scenarios()}
#: The headline scenarios: ours, with sampled-data realism (consistent plant, one sample of delay, 60 s).
HEADLINE_SCENARIOS = tuple(n for n in SCENARIOS if SCENARIOS[n].actuation is not None and "-faithful" not in n)
#: The headline tables' pairs: each headline scenario on the consistent plant, then on the faithful one.
HEADLINE_PAIRS = tuple((n, n.replace("-v1", "-faithful-v1")) for n in HEADLINE_SCENARIOS)
#: The paper's conditions: the four disturbances on the step, and target switching under each.
PAPER_CONDITIONS = ("none-v1", "low-v1", "high-v1", "random-v1",
                    "switch-none-v1", "switch-low-v1", "switch-high-v1", "switch-random-v1")


def scenario_names() -> list[str]:
    """Names of the ready-made scenarios (versioned)."""
    return list(SCENARIOS)


def get_scenario(name: str, *, entry: str | None = None) -> Scenario:
    """A ready-made scenario by name, with or without version (the latest one).

    Parameters
    ----------
    name : str
        ``"low"`` or ``"low-v1"``.
    entry : {"trolley", "distributed"}, optional
        Move the disturbance to this entry point (the name gets a ``-dist`` base suffix).

    Raises
    ------
    ValueError
        Unknown name (the message lists the known ones) or entry.
    """
    given, name = name, str(name).strip().lower()  # names are lower case: "Low-V1" is "low-v1"
    if name in SCENARIOS:
        sc = SCENARIOS[name]
    else:
        versions = [s for s in SCENARIOS.values() if s.base_name == name]
        if not versions:
            import difflib

            known = list(SCENARIOS) + list(dict.fromkeys(s.base_name for s in SCENARIOS.values()))
            close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"unknown scenario {given!r}{hint}: allowed are {', '.join(SCENARIOS)} "
                             "(with or without the -vN version)")
        sc = max(versions, key=lambda s: s.version)
    if entry is not None and entry != sc.disturbance.entry:
        if entry not in ENTRIES:
            raise ValueError(f"entry = {entry!r} is not allowed: must be one of {ENTRIES}")
        sc = sc.with_(name=f"{sc.base_name}-dist-v{sc.version}", disturbance=sc.disturbance.at(entry),
                      description=sc.description + " (distributed on the load)")
    return sc

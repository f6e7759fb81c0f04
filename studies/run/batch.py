"""Running a batch of runs: the one plant cache, the one failure policy, the one metric row.

Everything that executes an experiment goes through here: :func:`studies.run.pipeline.run_campaign`
(and so :func:`studies.run.study.run_study`, its in-memory preset) simulates each chunk with
:func:`simulate_runs` and turns each result into a row with :func:`metric_row`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import threading
from functools import lru_cache

import numpy as np

from controllers import ControllerError
from ocp_crane import CraneModel, CraneParams, Plant, SimulationDiverged
from ocp_crane.model import STRUCTURAL_PARAMETERS

from ..metrics import evaluate
from ..result import Outcome, Result
from .simulation import closed_loop

__all__ = ["plant_for", "PLANTS"]

#: A run is *sensitive* when one ulp added to its first input (:func:`closed_loop`'s ``nudge``)
#: moves a metric by more than this, relatively: 1e8 times the perturbation. Measured on the
#: golden grid (docs/reproducibility.md): well-posed runs move by < 1e-11, NN-SMC's default
#: limit cycle by 1e-7 to 1e-3.
SENSITIVITY_THRESHOLD = 1e-8

#: What a failing run may raise: recorded as that run's status (``throw=False``), never a crash.
#: CasADi reports solver failures as ``RuntimeError``.
RUN_ERRORS = (ControllerError, SimulationDiverged, ValueError, ArithmeticError, RuntimeError,
              np.linalg.LinAlgError)


def structural_key(params: CraneParams) -> tuple:
    """The fields that fix a compiled plant's structure (:data:`ocp_crane.model.STRUCTURAL_PARAMETERS`)."""
    return tuple(getattr(params, f) for f in STRUCTURAL_PARAMETERS)


class PlantCache:
    """Compiled plants, built once per process and thread.

    A :class:`~ocp_crane.Plant` is compiled for a structure (length, modes, quadrature,
    model variant), a period and an integrator; the physical parameters of each run are
    passed at run time. Threads (a Dask worker with several) each get their own plant, since
    a plant keeps per-call buffers.
    """

    def __init__(self, maxsize: int = 64):
        self._build = lru_cache(maxsize=maxsize)(self._new)

    @staticmethod
    def _new(nominal: CraneParams, dt: float, method: str, substeps: int | None, thread: int) -> Plant:
        return Plant(CraneModel(nominal), dt=dt, method=method, substeps=substeps)

    def get(self, nominal: CraneParams, dt: float, *, method: str = "etdrk4", substeps: int | None = None) -> Plant:
        """The plant that simulates ``nominal`` (and parameter sets of the same structure) at period ``dt``.

        ``substeps``: the plant's substeps per period; ``None`` lets the plant choose by its rule
        (:func:`ocp_crane.substeps_for`). A campaign gives the substeps its plan chose for the
        stiffest draw of a scenario (RK4), so every chunk of the scenario runs on one plant.
        """
        return self._build(nominal, float(dt), method, substeps, threading.get_ident())

    def clear(self) -> None:
        """Forget every plant."""
        self._build.cache_clear()


#: The process's plant cache.
PLANTS = PlantCache()


def plant_for(params: CraneParams, dt: float) -> Plant:
    """The compiled plant that can simulate ``params`` at period ``dt`` (from :data:`PLANTS`).

    One plant per structure and ``dt``, built from the default physical parameters with
    ``params``' structural fields, so plants that differ in physical parameters share it;
    if ``params`` has a fastest mode too fast for that plant, a plant built from ``params``.
    """
    plant = PLANTS.get(CraneParams(**dict(zip(STRUCTURAL_PARAMETERS, structural_key(params)))), dt)
    try:
        plant.param_vector(params)
    except ValueError:
        plant = PLANTS.get(params, dt)
    return plant


def digest(a: np.ndarray) -> str:
    """Short SHA-256 of an array's float64 bytes (pairing checks between controllers)."""
    return hashlib.sha256(np.ascontiguousarray(a, dtype=float).tobytes()).hexdigest()[:16]


def simulate_runs(spec, scenario, plant: Plant, *, design, reference, forcing, x0, seeds, params,
                  throw: bool = False, nudge: bool = False, information: str = "preview") -> list:
    """Closed loops of controller ``spec`` on ``scenario``, one per seed: a Result or a failure.

    The failure policy of every study: the runs go as one batch; if the batch raises one of
    :data:`RUN_ERRORS`, each run is retried alone, and a run that still raises becomes the
    string ``"error: <type>: <message>"`` (a diverging run is a Result whose ``status`` says
    where and why, from :func:`~studies.run.simulation.closed_loop`).

    Parameters
    ----------
    spec : studies.experiment.specs.ControllerSpec
    scenario : studies.experiment.scenarios.Scenario
    plant : ocp_crane.Plant
    design : CraneParams or list of CraneParams
        The design parameters: one for the batch, or one per run (each run then gets its own
        controller).
    reference : ndarray, shape (K+1, 3)
    forcing : ndarray, shape (K, B, n_forcing)
    x0 : ndarray, shape (nx,)
    seeds : list of B int
    params : list of B CraneParams
        The simulated plant of each run.
    throw : bool
        Raise instead of recording a failure.
    nudge : bool
        Add one ulp to every run's first input (:func:`~studies.run.simulation.closed_loop`).
    information : {"preview", "sample"}
        The information setting (:func:`~studies.run.simulation.closed_loop`).

    Returns
    -------
    list of (Result or str)
        One per seed, in order.
    """
    if isinstance(design, list):  # one controller per run
        out = []
        for i in range(len(seeds)):
            out += simulate_runs(spec, scenario, plant, design=design[i], reference=reference,
                                 forcing=forcing[:, i:i + 1], x0=x0, seeds=seeds[i:i + 1],
                                 params=params[i:i + 1], throw=throw, nudge=nudge, information=information)
        return out
    move = scenario.reference.last_move
    try:
        controller = scenario.actuated(spec.build(scenario, design_params=design))  # delay, actuator, encoder
        results = closed_loop(plant, controller, reference=reference, forcing=forcing, x0=x0, seeds=seeds,
                              measurement_noise=scenario.measurement_noise, throw=throw,
                              scenario=scenario.name, label=spec.label, move=move, params=params, nudge=nudge,
                              information=information)
    except RUN_ERRORS as exc:
        if throw:
            raise
        if len(seeds) == 1:
            return [f"error: {type(exc).__name__}: {exc}"]
        return [simulate_runs(spec, scenario, plant, design=design, reference=reference,
                              forcing=forcing[:, i:i + 1], x0=x0, seeds=seeds[i:i + 1],
                              params=params[i:i + 1], nudge=nudge, information=information)[0]
                for i in range(len(seeds))]
    return [mark_validity(r, scenario) for r in results]


def mark_validity(result: Result, scenario) -> Result:
    """``result`` with :attr:`~studies.result.Result.invalid` set (and, for a run that reached
    its end, ``status`` and ``outcome`` :attr:`~studies.result.Outcome.INVALID`) when it left the
    scenario's validity envelope (:attr:`~studies.experiment.scenarios.Scenario.validity`);
    unchanged otherwise."""
    why = scenario.validity.check(result, scenario)
    if why is None:
        return result
    if not result.ok:  # stopped early: it keeps its outcome and reason
        return dataclasses.replace(result, invalid=why)
    return dataclasses.replace(result, invalid=why, status=why, outcome=Outcome.INVALID)


def run_status(result) -> str:
    """The status text of a run: its ``status``, or the failure text of :func:`simulate_runs`."""
    return result.status if isinstance(result, Result) else str(result)


def run_outcome(result) -> Outcome:
    """The :class:`~studies.result.Outcome` of a run (a failure of :func:`simulate_runs`: ``ERROR``)."""
    return result.outcome if isinstance(result, Result) else Outcome.ERROR


def metric_row(result, metrics) -> dict:
    """``{metric: value}`` of a run: its metrics if it finished (inside or outside the validity
    envelope: an invalid run keeps its values, the tables and statistics leave it out by its
    outcome), NaN for each if it failed or stopped."""
    if isinstance(result, Result) and result.outcome.finished:
        return evaluate(result, metrics)
    return {m: math.nan for m in metrics}


def metric_spread(row: dict, nudged: dict) -> float:
    """Largest relative change of a metric between a run and the same run nudged by one ulp.

    ``|a - b| / max(|a|, |b|)`` over the metrics of both rows (a metric that is 0 in both, or
    NaN in both, does not count; one finite and the other not counts as ``inf``). Above
    :data:`SENSITIVITY_THRESHOLD` the run is sensitive: its values are reproducible on another
    CPU only to about this spread, not to the bit.

    Parameters
    ----------
    row, nudged : dict
        ``{metric: value}`` of the run and of its nudged copy (:func:`metric_row`).

    Returns
    -------
    float
        The spread [-]; NaN when neither run has a metric value (a failed run).
    """
    worst, seen = 0.0, False
    for name, a in row.items():
        b = nudged.get(name, math.nan)
        a, b = float(a), float(b)
        if math.isnan(a) and math.isnan(b):
            continue
        seen = True
        if a == b:
            continue
        if not (math.isfinite(a) and math.isfinite(b)):
            return math.inf
        worst = max(worst, abs(a - b) / max(abs(a), abs(b)))
    return worst if seen else math.nan

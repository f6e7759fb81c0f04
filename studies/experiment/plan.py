"""The plan of a campaign: its chunks, each carrying everything its runs need, and what running it costs.

A :class:`Chunk` is the unit of scheduling, storage and resume
(:meth:`studies.experiment.campaign.Campaign.chunks` makes them); :func:`memory_estimate` says
how much memory running a plan on some workers needs.
"""

from __future__ import annotations

from dataclasses import dataclass

from ocp_crane import substeps_for
from ocp_crane.model import max_frequency, state_size

from .scenarios import Scenario

__all__ = ["Chunk", "memory_estimate"]


@dataclass(frozen=True, eq=False)
class Chunk:
    """The draws ``draws`` of one scenario, run by every controller: the unit of scheduling, of
    storage and of resume, carrying everything its runs need.

    The plan travels whole: the scenario resolved, every draw's seed and plant, the
    controllers and what to measure are here, so executing a chunk reads nothing back from the
    campaign (:func:`studies.run.pipeline.run_chunk`).

    Attributes
    ----------
    index : int
        Position in :meth:`Campaign.chunks`.
    name : str
        The scenario's name as the campaign gives it (the runs' ``scenario`` column).
    scenario : Scenario
        The scenario, resolved (:meth:`Campaign.scenario`: the campaign's plant overrides,
        duration and reference applied).
    draws : tuple of int
        The draw numbers, consecutive.
    seeds : tuple of int
        The run seed of each draw (:meth:`Campaign.run_seeds`).
    params : tuple of CraneParams
        The drawn plant of each draw (:meth:`Campaign.draw_params`).
    first_runs : tuple of int
        Per controller (in ``controllers`` order), the run index of the first draw; the next
        draws follow it.
    controllers : tuple of ControllerSpec
    parameters : tuple of str
        The names of the drawn parameters (the ``p_<name>`` columns).
    metrics : tuple of str
    design : {"nominal", "drawn"}
        What the controllers design with.
    integrator : {"etdrk4", "rk4"}
    substeps : int
        The plant's substeps per period (:func:`ocp_crane.substeps_for`; RK4: for the stiffest
        draw of the scenario, so every chunk of it runs on the same plant).
    sensitivity : bool
        Also run every run nudged by one ulp.
    information : {"preview", "sample"}
        What the controllers know of the reference (:attr:`Campaign.information`).
    """

    index: int
    name: str
    scenario: Scenario
    draws: tuple
    seeds: tuple
    params: tuple
    first_runs: tuple
    controllers: tuple
    parameters: tuple = ()
    metrics: tuple = ()
    design: str = "nominal"
    integrator: str = "etdrk4"
    substeps: int = 1
    sensitivity: bool = False
    information: str = "preview"


#: Numbers per stored sample of a run beyond its states: time, outputs, measurements,
#: reference, input, disturbance, controller signals and compute time (about 40 numbers).
_SAMPLE_FLOATS = 40
#: Resident size of a worker that has imported the package and compiled its plant [bytes].
_WORKER_BASE = 200 * 2**20


def memory_estimate(campaign: Campaign, workers: int) -> int:
    """Peak memory of running ``campaign`` on ``workers`` processes [bytes], an upper estimate.

    A worker holds one chunk's results for one controller at a time: ``chunk_size`` runs of
    ``K + 1`` samples of the states (:func:`ocp_crane.model.state_size` of the scenario's plant)
    and about 40 other numbers each, twice (the closed loop's buffers and the results), plus
    the imported package.
    """
    from .scenarios import MAX_PERIODS

    per_run = 0
    for name in campaign.scenario_names:
        sc = campaign.scenario(name)
        per_run = max(per_run, (state_size(sc.plant) + _SAMPLE_FLOATS) * (min(sc.n_periods, MAX_PERIODS) + 1))
    per_chunk = 2 * 8 * per_run * campaign.chunk_size
    return int(workers) * (per_chunk + _WORKER_BASE)


#: The resolved draws of the last scenarios planned (:func:`_resolved_draws`), by what they depend on.
_DRAWS: dict = {}
_DRAWS_KEPT = 16


def _resolved_draws(key: str, campaign: Campaign, sc: Scenario):
    """``(scenario, params, seeds, substeps)`` of scenario ``sc`` of ``campaign``, computed once
    per ``key`` (a hash of everything they depend on) in this process."""
    hit = _DRAWS.get(key)
    if hit is None:
        params = tuple(campaign.draw_params(sc, range(campaign.draws)))
        seeds = tuple(campaign.run_seeds(sc.name))
        omega = 0.0
        if campaign.integrator == "rk4":  # the stiffest of the nominal plant and every draw
            omega = max([max_frequency(sc.plant)] + [max_frequency(p) for p in params])
        hit = (sc, params, seeds, substeps_for(campaign.integrator, sc.dt, omega))
        if len(_DRAWS) >= _DRAWS_KEPT:
            _DRAWS.pop(next(iter(_DRAWS)), None)
        _DRAWS[key] = hit
    return hit

"""The result of one closed-loop run, and how a run ended (:class:`Outcome`)."""

from __future__ import annotations

import enum
from dataclasses import MISSING, dataclass, field

import numpy as np

__all__ = ["Result", "Move", "Outcome"]


class Outcome(enum.Enum):
    """How a run ended, one of four (diffrax's ``RESULTS`` spirit): the kind, with its meaning.

    The run's ``status`` text says the details (when, which state, which error) and is what
    the tables print; the outcome is what code decides on, so no one parses that text.

    ==============  =========================================================================
    member          the run
    ==============  =========================================================================
    ``OK``          reached its end inside its scenario's validity envelope
    ``INVALID``     reached its end, but left the validity envelope (its metrics are kept,
                    the means leave it out)
    ``DIVERGED``    stopped early: the plant left its state envelope, or the controller's
                    input was not finite
    ``ERROR``       produced no time series: building or running the controller raised
    ==============  =========================================================================
    """

    OK = "ok"
    INVALID = "invalid"
    DIVERGED = "diverged"
    ERROR = "error"

    @property
    def message(self) -> str:
        """What the outcome means, one line."""
        return _MESSAGES[self]

    @property
    def finished(self) -> bool:
        """Whether the run reached its end (its metrics have values)."""
        return self in (Outcome.OK, Outcome.INVALID)

    @classmethod
    def of_status(cls, status: str) -> "Outcome":
        """The outcome of a stored row written before rows recorded it, from its status text.

        The one reader of that text: an output folder of an earlier version still resumes, and
        its rows then have an outcome like the new ones.
        """
        text = str(status)
        if text == "ok":
            return cls.OK
        for outcome in (cls.INVALID, cls.ERROR):
            if text.startswith(outcome.value + ":"):
                return outcome
        return cls.DIVERGED


_MESSAGES = {
    Outcome.OK: "the run reached its end inside its scenario's validity envelope",
    Outcome.INVALID: "the run reached its end but left its scenario's validity envelope",
    Outcome.DIVERGED: "the run stopped early: the plant left its state envelope or the controller's input "
                      "was not finite",
    Outcome.ERROR: "the run has no time series: building or running the controller raised an error",
}


@dataclass(frozen=True)
class Move:
    """The last move of a reference: the window of the step-response metrics.

    Attributes
    ----------
    time : float
        When the move starts [s].
    start, target : float
        Reference position before and after the move [m]. ``start = None`` means "wherever
        the trolley is at ``time``" (a step applied at ``t = 0``).
    """

    time: float
    start: float | None
    target: float


@dataclass(frozen=True, eq=False)
class Result:
    """Time series of one closed-loop run, sampled at the controller rate.

    All arrays have ``K + 1`` rows, one per sample ``t_k = k dt``. The input at sample
    ``k`` is the (clipped) input applied over ``[t_k, t_k + dt)``; the last one is computed
    but not applied.

    Attributes
    ----------
    time : ndarray, shape (K+1,)
        Sample times [s].
    states : ndarray, shape (K+1, nx)
        Plant states (:attr:`ocp_crane.CraneModel.state_labels`).
    outputs : ndarray, shape (K+1, 6)
        True outputs (:data:`ocp_crane.OUTPUT_LABELS`).
    measurements : ndarray, shape (K+1, 5)
        What the controller saw (outputs plus noise, if any).
    reference : ndarray, shape (K+1, 3)
        ``x_d`` [m], ``x_d'`` [m/s], ``x_d''`` [m/s^2].
    inputs : ndarray, shape (K+1,)
        Applied input [N].
    disturbance : ndarray, shape (K+1, 2)
        ``[F_trolley, F_dist]`` [N] at the sample times (the plant sees them continuously).
    signals : dict of str to ndarray, shape (K+1,)
        The controller's internal signals (``info``), including ``u_raw``.
    compute_time : ndarray, shape (K+1,)
        Controller compute time per sample and run [s] (a batch step's time divided by B).
    controller, scenario : str
        Names.
    seed : int or None
        The run's seed (disturbance realization and controller initial state).
    status : str
        ``"ok"``, or what happened: the reason the run stopped early (then the arrays end
        there), or where it left the validity envelope.
    outcome : Outcome
        How the run ended (:class:`Outcome`); set by whoever sets ``status``.
    u_min, u_max : float
        The input bounds [N] the controller clipped to (what "at the bound" means).
    move : Move, optional
        The reference's last move, the window of the step-response metrics (``None``:
        inferred from the sampled reference, :func:`studies.metrics.last_move`).
    mse_floor : float, optional
        The smallest whole-run MSE [m²] any input within the bounds reaches on this run's
        plant, reference and disturbance realization (:mod:`studies.analysis.floors`), set by the
        pipeline when floors are requested; ``None``: not computed
        (:func:`studies.metrics.excess_mse` is then ``nan``).
    invalid : str, optional
        Why the run left its scenario's validity envelope (time and state), ``None`` when it
        stayed inside (:meth:`studies.experiment.envelope.ValidityEnvelope.check`).
    meta : dict
        Anything else worth keeping (parameters, versions).
    """

    time: np.ndarray
    states: np.ndarray
    outputs: np.ndarray
    measurements: np.ndarray
    reference: np.ndarray
    inputs: np.ndarray
    disturbance: np.ndarray
    signals: dict
    compute_time: np.ndarray
    controller: str = ""
    scenario: str = ""
    seed: int | None = None
    status: str = "ok"
    outcome: Outcome = Outcome.OK
    state_labels: tuple = ()
    output_labels: tuple = ()
    u_min: float = -200.0
    u_max: float = 200.0
    move: Move | None = None
    mse_floor: float | None = None
    invalid: str | None = None
    meta: dict = field(default_factory=dict)

    @classmethod
    def batch(cls, common: dict, runs: list) -> list:
        """One :class:`Result` per entry of ``runs``, without the per-field work of ``__init__``.

        Parameters
        ----------
        common : dict
            Fields shared by every run (the same objects in each: arrays must be read-only).
        runs : list of dict
            Each run's own fields; every dict has the same keys. ``common`` and a run's keys
            together name every field without a default (the defaults fill the rest;
            ``meta`` is a fresh dict per run unless given).

        The field names are checked once for the whole batch (ValueError naming an unknown or
        missing field), not once per run; the values are stored as given, as ``__init__``
        would store them.
        """
        if not runs:
            return []
        fields_ = cls.__dataclass_fields__
        given = set(common) | set(runs[0])
        unknown = sorted(given - set(fields_))
        missing = sorted(n for n, f in fields_.items() if n not in given and f.default is MISSING
                         and f.default_factory is MISSING)
        if unknown or missing or set(common) & set(runs[0]):
            raise ValueError(f"Result.batch fields = {sorted(given)!r} are not allowed: unknown {unknown}, "
                             f"missing {missing}, given twice {sorted(set(common) & set(runs[0]))}")
        base = {n: f.default for n, f in fields_.items() if n not in given and f.default is not MISSING}
        base.update(common)
        fresh_meta = "meta" not in given
        keys = set(runs[0])
        new = object.__new__
        out = []
        for run in runs:
            if run.keys() != keys:
                raise ValueError(f"Result.batch runs' fields = {sorted(run)!r} are not allowed: must be "
                                 f"the first run's {sorted(keys)!r}")
            r = new(cls)
            d = r.__dict__
            d.update(base)
            d.update(run)
            if fresh_meta:
                d["meta"] = {}
            out.append(r)
        return out

    @property
    def ok(self) -> bool:
        """True when the run reached its end inside the validity envelope (:attr:`Outcome.OK`)."""
        return self.outcome is Outcome.OK

    @property
    def dt(self) -> float:
        """Sample period [s]."""
        return float(self.time[1] - self.time[0]) if len(self.time) > 1 else float("nan")

    @property
    def position(self) -> np.ndarray:
        """Trolley position ``x`` [m], shape (K+1,)."""
        return self.outputs[:, 0]

    @property
    def error(self) -> np.ndarray:
        """Tracking error ``e = x - x_d`` [m], shape (K+1,)."""
        return self.outputs[:, 0] - self.reference[:, 0]

    @property
    def tip_deflection(self) -> np.ndarray:
        """Tip deflection ``w(L)`` [m], shape (K+1,)."""
        return self.outputs[:, 2]

    def to_pandas(self):
        """All time series as a DataFrame indexed by time [s]."""
        import pandas as pd

        cols = {"time": self.time}
        cols.update({lab: self.outputs[:, i] for i, lab in enumerate(self.output_labels)})
        cols.update({"x_d": self.reference[:, 0], "x_d_dot": self.reference[:, 1],
                     "x_d_ddot": self.reference[:, 2], "u": self.inputs,
                     "F_trolley": self.disturbance[:, 0], "F_dist": self.disturbance[:, 1],
                     "compute_time": self.compute_time})
        cols.update({f"meas_{lab}": self.measurements[:, i]
                     for i, lab in enumerate(self.output_labels[:5])})
        cols.update({f"state_{lab}": self.states[:, i] for i, lab in enumerate(self.state_labels)})
        cols.update({f"sig_{k}": v for k, v in self.signals.items()})
        return pd.DataFrame(cols).set_index("time")

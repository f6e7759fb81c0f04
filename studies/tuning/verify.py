"""Tuning databases verified: every finished trial sealed with the user's key, the best one re-run.

A tuning database (an SQLite file, a shared PostgreSQL) is a file a user may receive or
another user may edit: one edited value made a resumed tuning pick the worst trial and write
its gains. So:

- every finished trial carries a **seal**, the user attribute ``"seal"``: an HMAC-SHA256, under
  this user's key (:func:`ocp_crane.codegen.user_key`, purpose ``"tuning trials"``), of its
  study's name, its number, its parameters, its objective value(s) and its logged metrics
  (:func:`trial_seal`; written by :func:`seal_trial` just before the trial is told);
- on resume, and before anything is read from a finished study, every complete trial is
  checked (:func:`check_study`): one whose seal is missing or does not match (an edited value
  or parameter, a deleted attribute, a trial copied to another number or study, a database
  from another user or from before seals) **refuses the tuning**, naming the trials; Optuna
  cannot re-tell a finished trial and its sampler has read it, so nothing is repaired in
  place: start a new output folder (docs/decisions.md#stored-results-verified);
- before the tuned gains are used or written, each best trial is **re-evaluated** on the
  training draws and must reproduce its stored objective bit for bit (:func:`confirm_best`:
  the closed loops are deterministic on one machine); otherwise the gains are refused.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math

__all__ = ["TrialCheckError", "trials_key", "trial_seal", "seal_trial", "check_study", "check_studies", "confirm_best"]

TRIALS_KEY_PURPOSE = "tuning trials"
SEAL_ATTR = "seal"


class TrialCheckError(ValueError):
    """A tuning database whose trials fail their seal, or a best trial that does not reproduce (one line)."""


def trials_key() -> bytes:
    """This user's key for sealing trials (read from the key folder: a runner reads it once)."""
    from ocp_crane.codegen import user_key

    return user_key(TRIALS_KEY_PURPOSE)


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def trial_seal(key: bytes, study_name: str, number: int, params: dict, values, metrics) -> str:
    """HMAC-SHA256 (hex) of one trial under ``key``.

    Parameters
    ----------
    key : bytes
    study_name : str
    number : int
        The trial's number in its study (a copy to another number does not verify).
    params : dict
        ``{name: value}`` as the storage returns them.
    values : sequence of float
        The objective value(s) told.
    metrics : dict
        The ``"metrics"`` user attribute (JSON-able).
    """
    body = _canonical({"study": study_name, "number": int(number), "params": params,
                       "values": [float(v) for v in values], "metrics": json.loads(_canonical(metrics))})
    return hmac.new(key, body.encode(), hashlib.sha256).hexdigest()


def seal_trial(storage, trial_id: int, study_name: str, objective, *, key: bytes | None = None) -> None:
    """Seal trial ``trial_id`` before its ``objective`` (a float, or a tuple of two) is told,
    under ``key`` (default :func:`trials_key`).

    Its parameters and ``"metrics"`` attribute are read back from ``storage``, exactly what a
    later :func:`check_study` reads.
    """
    trial = storage.get_trial(trial_id)
    values = list(objective) if isinstance(objective, (tuple, list)) else [objective]
    seal = trial_seal(key or trials_key(), study_name, trial.number, trial.params, values,
                      trial.user_attrs.get("metrics", {}))
    storage.set_trial_user_attr(trial_id, SEAL_ATTR, seal)


def check_study(study, *, where: str = "") -> None:
    """Check the seal of every complete trial of ``study`` (an ``optuna.Study``).

    Raises
    ------
    TrialCheckError
        One line naming the study, the storage and the first trials that fail.
    """
    import optuna

    key = trials_key()
    bad = []
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
        seal = t.user_attrs.get(SEAL_ATTR)
        try:
            want = trial_seal(key, study.study_name, t.number, t.params, t.values or [], t.user_attrs.get("metrics", {}))
        except (TypeError, ValueError):  # a value that is not JSON: not ours either
            want = None
        if not (isinstance(seal, str) and want is not None and hmac.compare_digest(seal, want)):
            bad.append(t.number)
    if bad:
        shown = ", ".join(map(str, bad[:10])) + (f" and {len(bad) - 10} more" if len(bad) > 10 else "")
        raise TrialCheckError(
            f"tuning database{' ' + where if where else ''}: study {study.study_name!r}: trial(s) {shown} fail their "
            "seal (edited, copied, written by another user or before trials were sealed): the tuning is refused; "
            "run it into a new output folder (or --storage)")


def check_studies(tuning, storage) -> None:
    """:func:`check_study` of every study of ``tuning`` that ``storage`` holds (before its trials are read).

    ``storage``: one URL or storage for every study, or ``{(controller, seed, mode): URL}``.
    """
    import optuna

    from .trials import _storage_of, study_name

    opened = {}
    for job in tuning.jobs():
        st = _storage_of(storage, job, opened)
        name = study_name(tuning, *job)
        if name in {s.study_name for s in optuna.get_all_study_summaries(st, include_best_trial=False)}:
            check_study(optuna.load_study(study_name=name, storage=st))


def confirm_best(tuning, tuned: dict, *, evaluate) -> None:
    """Re-evaluate every best trial on the training draws: it must reproduce its stored objective.

    Parameters
    ----------
    tuning : studies.tuning.spec.Tuning
    tuned : dict
        ``{(controller, seed): (point, gains_dict, row)}`` (:func:`~studies.tuning.trials.best_trials`);
        ``row["value"]`` and ``row["number"]`` are the stored objective and trial number.
    evaluate : callable
        ``evaluate(controller, gains_dict) -> summary`` (the trials' own evaluation).

    Raises
    ------
    TrialCheckError
        The re-evaluated objective differs from the stored one (one line: which trial, both values).
    """
    for (controller, seed), (_, gains, row) in tuned.items():
        stored = float(row["value"])
        again = float(tuning.objective.value(evaluate(controller, gains)))
        if not (again == stored or (math.isnan(again) and math.isnan(stored))):
            raise TrialCheckError(
                f"the best trial ({int(row['number'])}) of {controller} seed {seed} stores objective {stored!r} but "
                f"its re-evaluation on the training draws gives {again!r}: its gains are not written (a tampered "
                "database, or one computed on another machine)")

"""The closed loop: plant, sampled controller, reference and disturbance, batch-first."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from controllers.base import Controller
from ocp_crane import Plant, SimulationDiverged
from ocp_crane.batched import matvec_rows
from ocp_crane.model import RUNTIME_PARAMETERS

from ..experiment.campaign import INFORMATION_SETTINGS
from ..result import Outcome, Result

__all__ = ["closed_loop", "MEASUREMENT_STREAM", "measurement_rng"]

#: Second word of the sensor-noise generator's seed, ``default_rng([run_seed, MEASUREMENT_STREAM])``.
MEASUREMENT_STREAM = 1


def measurement_rng(seed: int | None) -> np.random.Generator:
    """The sensor-noise generator of the run with seed ``seed``.

    At every sample ``t_k`` (``k = 0..K``) the run draws ``standard_normal(5)`` from it and
    scales by the standard deviations (``None``: fresh entropy, not reproducible).
    """
    return np.random.default_rng(None if seed is None else [int(seed), MEASUREMENT_STREAM])


def closed_loop(plant: Plant, controller: Controller, *, reference, forcing=None, x0=None,
                seeds: Sequence[int | None] | int | None = None, measurement_noise=None,
                throw: bool = True, scenario: str = "", meta: dict | None = None,
                params=None, move=None, label: str | None = None, nudge: bool = False,
                information: str = "preview") -> list[Result]:
    """Run ``B`` closed loops at once and return one :class:`Result` per run.

    At each sample ``t_k = k dt`` (``k = 0..K``) the controller sees the measurement and
    the reference and returns an input, which the plant holds over ``[t_k, t_k + dt)``
    while the disturbance acts continuously.

    Parameters
    ----------
    plant : ocp_crane.Plant
        The plant stepper; its ``dt`` is the controller period.
    controller : controllers.base.Controller
        Any controller; it is reset here with ``seeds``.
    reference : array_like, shape (K+1, 3) or (K+1, B, 3)
        ``x_d`` [m], ``x_d'`` [m/s], ``x_d''`` [m/s^2] at the samples. ``K`` sets the duration.
    forcing : array_like, shape (K, n_forcing) or (K, B, n_forcing), optional
        Forcing coefficients of each period (:func:`ocp_crane.forcing_vector`).
    x0 : array_like, shape (nx,) or (B, nx), optional
        Initial states (default: rest at ``x = 0``).
    seeds : int or sequence of B ints, optional
        Per-run seeds for the controller's initial state and the measurement noise.
        Default 0 for every run, so that a call without seeds is reproducible bit for bit.
    measurement_noise : array_like, shape (5,), optional
        Standard deviations of white measurement noise (off by default).
    throw : bool
        ``True``: a diverging run raises :class:`ocp_crane.SimulationDiverged`, a non-finite
        controller input or signal :class:`controllers.base.ControllerError`.
        ``False``: that run alone stops, and its result ends there with the time and the
        reason as ``status``; the other runs go on, with the bits they have without it.
    scenario : str
        Name recorded in the results.
    meta : dict, optional
        Recorded in every result.
    params : CraneParams or sequence of B CraneParams, optional
        Physical parameters of the simulated crane, per run (:meth:`ocp_crane.Plant.param_vector`;
        the structural fields must be the plant's). Default: the plant model's own.
    nudge : bool
        Add one ulp at the input's scale, ``spacing(max(|u_0|, u_max))``, to the first applied
        input of every run: the probe of :func:`studies.run.batch.metric_spread` (a run whose
        metrics move far more than that is sensitive, docs/reproducibility.md).
    information : {"preview", "sample"}
        What the controller knows of the reference (docs/decisions.md#information-settings).
        ``"preview"`` (default): the whole reference is handed over before the run
        (:meth:`~controllers.base.Controller.preview_reference`; NMPC and the LQ tracker use it
        over their horizon, the others ignore it). ``"sample"``: never; every controller sees
        the reference sample by sample, at the step it applies to.

    Returns
    -------
    list of Result
        One per run, in batch order.
    """
    if information not in INFORMATION_SETTINGS:
        raise ValueError(f"information = {information!r} is not allowed: must be one of {INFORMATION_SETTINGS}")
    model = plant.model
    R = np.asarray(reference, dtype=float)
    K = R.shape[0] - 1
    if K < 1 or R.shape[-1] != 3 or R.ndim not in (2, 3):
        raise ValueError(f"reference has shape {R.shape}: expected (K+1, 3) or (K+1, B, 3) with K >= 1")
    if seeds is None:
        seeds = 0
    if np.isscalar(seeds):
        B = R.shape[1] if R.ndim == 3 else (np.asarray(x0).shape[0] if x0 is not None and np.ndim(x0) == 2 else 1)
        seeds = [seeds] * B
    seeds = list(seeds)
    B = len(seeds)
    R = np.broadcast_to(R[:, None, :] if R.ndim == 2 else R, (K + 1, B, 3))
    if forcing is None:
        F = np.zeros((K, B, plant.n_forcing))
    else:
        F = np.asarray(forcing, dtype=float)
        if F.shape[0] != K or F.shape[-1] != plant.n_forcing:
            raise ValueError(f"forcing has shape {F.shape}: expected ({K}, [B,] {plant.n_forcing})")
        F = np.broadcast_to(F[:, None, :] if F.ndim == 2 else F, (K, B, plant.n_forcing))
    X = np.array(np.broadcast_to(model.rest_state() if x0 is None else x0, (B, model.nx)), dtype=float)
    noise_rngs = None
    if measurement_noise is not None:
        std = np.broadcast_to(np.asarray(measurement_noise, dtype=float), (5,))
        noise_rngs = [measurement_rng(s) for s in seeds]

    P = None
    if params is not None:
        plist = [params] * B if not isinstance(params, (list, tuple)) else list(params)
        if len(plist) != B:
            raise ValueError(f"params has {len(plist)} entries: expected one per run (B = {B})")
        vectors = {}  # one vector per distinct object (a batch often repeats one CraneParams)
        for p in plist:
            if id(p) not in vectors:
                vectors[id(p)] = plant.param_vector(p)
        P = next(iter(vectors.values())) if len(vectors) == 1 else np.stack([vectors[id(p)] for p in plist])
        if P.ndim == 2 and np.all(P == P[0]):
            # one set of the kernel's constants for every run: the same arithmetic per run,
            # less memory to stream
            P = P[0]

    C = model.output_matrix
    # every output but the root shear EI w_yyy(0) is kinematic; the shear scales with each run's EI
    shear_scale = None
    if P is not None:
        shear_scale = P[..., RUNTIME_PARAMETERS.index("EI")] / model.params.EI
    dt = plant.dt
    n_y = C.shape[0]
    # batch-major storage: each run's series is a contiguous view, no copies at the end. The
    # plant writes each new state and its outputs (the same fixed-order products as
    # matvec_rows: a run's bits do not depend on its batch) straight into these arrays.
    states = np.empty((B, K + 1, model.nx))
    outputs = np.empty((B, K + 1, n_y))
    states[:, 0] = X
    matvec_rows(X, C, out=outputs[:, 0])
    # with noise the controller sees other values than the outputs: stored apart
    meas = np.empty((B, K + 1, 5)) if noise_rngs is not None else None
    # scalar series are written batch-major, one column per sample (cheaper than a
    # time-major buffer transposed at the end: that touches twice the fresh memory)
    inputs = np.empty((B, K + 1))
    applied = np.empty((1, B))  # the input the plant holds (a stopped run's is 0)
    ctime = np.empty(K + 1)
    signals: dict[str, np.ndarray] = {}
    alive = np.ones(B, dtype=bool)
    all_alive = True
    end = np.full(B, K + 1)  # number of valid samples per run
    status = ["ok"] * B
    outcome = [Outcome.OK] * B
    dist = np.empty((B, K + 1, 2))  # [F_trolley, F_dist] at the samples, as the plant evaluates them
    by_sample = states.transpose(1, 0, 2)
    stepper = plant.bind(P, x=by_sample, u=np.broadcast_to(applied, (K, B)), forcing=F, out=by_sample[1:],
                         outputs=outputs.transpose(1, 0, 2)[1:], forces=dist.transpose(1, 0, 2))

    controller.reset(seed=seeds if B > 1 else seeds[0], batch_size=B)
    if information == "preview":
        controller.preview_reference(R)
    for k in range(K + 1):
        t = k * dt
        Ym = outputs[:, k, :5]
        if noise_rngs is not None:
            Ym = Ym + np.stack([g.standard_normal(5) for g in noise_rngs]) * std
            meas[:, k] = Ym
        u, info = controller.step(t, Ym, R[k], check=throw)
        if nudge and k == 0:
            u = u + np.spacing(np.maximum(np.abs(u), abs(controller.u_max)))
        if not throw and controller.nonfinite_:
            # this sample's input of these runs is not finite: they end here, the others go on
            for i, why in controller.nonfinite_.items():
                if alive[i]:
                    status[i] = f"controller failed: {why}"
                    outcome[i] = Outcome.DIVERGED
                    end[i] = k + 1
                    alive[i] = all_alive = False
        inputs[:, k] = u
        ctime[k] = info.get("compute_time", np.nan) / B
        for key, val in info.items():
            if key == "compute_time":
                continue
            if type(val) is not np.ndarray:
                val = np.asarray(val)
            if val.shape == (B,):
                series = signals.get(key)
                if series is None:
                    series = signals[key] = np.empty((B, K + 1), dtype=val.dtype)
                series[:, k] = val
        if k == K:
            break
        # a stopped run's input (maybe NaN) is not applied
        applied[0] = u if all_alive else np.where(alive, u, 0.0)
        if stepper.step(k, t):  # some run left the envelope or is not finite
            X_next = states[:, k + 1]
            try:
                plant.check(X_next if all_alive else X_next[alive], t + dt)
            except SimulationDiverged:
                if throw:
                    plant.check(X_next, t + dt)  # re-raise naming the run within the whole batch
                for i in np.flatnonzero(alive):
                    try:
                        plant.check(X_next[i], t + dt)
                    except SimulationDiverged as exc:
                        status[i] = str(exc)
                        outcome[i] = Outcome.DIVERGED
                        end[i] = k + 1
                        alive[i] = all_alive = False
        if not all_alive:  # a stopped run holds its last good state
            stopped = ~alive
            states[stopped, k + 1] = states[stopped, k]
            outputs[stopped, k + 1] = outputs[stopped, k]

    time_axis = np.arange(K + 1) * dt
    if shear_scale is not None and np.any(shear_scale != 1.0):  # (x * 1.0 is x: skipped)
        outputs[:, :, 5] *= np.reshape(shear_scale, (-1, 1))
    if meas is None:
        meas = outputs[:, :, :5]
    dist[:, K] = plant.force(time_axis[K], F[K - 1])  # the last sample, with the last period's forcing
    for arr in (states, outputs, meas, inputs, dist, ctime, time_axis, *signals.values()):
        arr.flags.writeable = False  # results are frozen; the runs share these buffers
    # each run's reference rows: one array for every run when the batch shares one reference
    # (broadcast), else one copy for the batch (not B strided copies)
    if R.strides[1] == 0:
        references = np.array(R[:, 0])
        references.flags.writeable = False
        references = [references] * B
    else:
        references = np.array(R.transpose(1, 0, 2))
        references.flags.writeable = False
    # per-run views made by iterating the batch axis, cut where a run stopped early
    names = list(signals)
    columns = [*map(list, (states, outputs, meas, inputs, dist)), list(references), *map(list, signals.values())]
    meta = meta or {}
    runs = []
    for n, seed, why, how, row in zip(end.tolist(), seeds, status, outcome, zip(*columns)):
        if n == K + 1:
            t_i, c_i = time_axis, ctime
        else:
            t_i, c_i, row = time_axis[:n], ctime[:n], [a[:n] for a in row]
        x_i, y_i, m_i, u_i, d_i, r_i, *s_i = row
        runs.append({"time": t_i, "states": x_i, "outputs": y_i, "measurements": m_i, "reference": r_i,
                     "inputs": u_i, "disturbance": d_i, "signals": dict(zip(names, s_i)), "compute_time": c_i,
                     "seed": seed, "status": why, "outcome": how, "meta": dict(meta)})
    common = {"controller": label or controller.name, "scenario": scenario, "state_labels": model.state_labels,
              "output_labels": model.output_labels, "u_min": controller.u_min, "u_max": controller.u_max,
              "move": move}
    return Result.batch(common, runs)

"""Model validation: the checks the Model page shows, each a table (a pandas DataFrame).

Every function computes from :class:`ocp_crane.CraneModel` and :class:`ocp_crane.Plant`
at the given parameters (default :class:`ocp_crane.CraneParams`) and returns one tidy
table; :mod:`studies.report.pages` turns them into the page, and the tests assert on the
tables themselves:

- :func:`clamped_frequencies`: the trolley held, against the Euler-Bernoulli closed form;
- :func:`variant_frequencies`: faithful and consistent variants, trolley free;
- :func:`mode_convergence`: the trolley-free frequencies against the number of modes;
- :func:`step_convergence`: the plant's state error against the integration substep;
- :func:`energy_check`: energy and momentum of both variants from a moving trolley;
- :func:`sign_convention_check`: the proposed controller with both error sign conventions.

Examples
--------
>>> df = clamped_frequencies()
>>> bool((df["rel_diff"] < 1e-6).all())
True
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ocp_crane import CraneModel, CraneParams, Plant, Sinusoid, cantilever_roots, forcing_vector
from ocp_crane.plant import RK4_MAX_OMEGA_H

__all__ = ["clamped_frequencies", "variant_frequencies", "mode_convergence", "step_convergence", "energy_check",
           "sign_convention_check"]

#: The two model variants (``CraneParams.model``), in table order.
VARIANTS = ("faithful", "consistent")


def _frame(rows: list[dict]):
    import pandas as pd

    return pd.DataFrame(rows)


def clamped_frequencies(params: CraneParams | None = None):
    """Trolley-held natural frequencies against the clamped-free beam's closed form.

    ``f_i = (beta_i L)^2 / (2 pi L^2) sqrt(EI / m_e)`` with ``1 + cos(beta L) cosh(beta L) = 0``
    and ``m_e`` the mass per length with the added mass (in water) or without (in vacuum,
    ``C_a = C_d = 0``). The cantilever modes are the exact eigenfunctions of this problem, so
    the Galerkin model must match to rounding.

    Parameters
    ----------
    params : CraneParams, optional
        Default :class:`~ocp_crane.CraneParams` ().

    Returns
    -------
    pandas.DataFrame
        One row per (medium, mode): ``medium`` ("in water", "in vacuum"), ``mode`` (1..N),
        ``beta_L`` [-], ``closed_form`` [Hz], ``model`` [Hz], ``rel_diff`` [-].
    """
    p = params or CraneParams()
    bl = cantilever_roots(p.n_modes)
    rows = []
    for medium, prm in (("in water", p), ("in vacuum", dataclasses.replace(p, C_a=0.0, C_d=0.0))):
        f_model = CraneModel(prm).natural_frequencies("fixed")
        f_exact = bl**2 / (2 * np.pi * prm.L**2) * np.sqrt(prm.EI / prm.effective_mass_per_length)
        for i in range(p.n_modes):
            rows.append({"medium": medium, "mode": i + 1, "beta_L": float(bl[i]),
                         "closed_form": float(f_exact[i]), "model": float(f_model[i]),
                         "rel_diff": float(abs(f_model[i] / f_exact[i] - 1))})
    return _frame(rows)


def variant_frequencies(params: CraneParams | None = None):
    """Natural frequencies with the trolley held and free, for both model variants.

    Parameters
    ----------
    params : CraneParams, optional
        Default :class:`~ocp_crane.CraneParams` (); its ``model`` field is overridden.

    Returns
    -------
    pandas.DataFrame
        One row per mode: ``mode``, ``held`` [Hz] (faithful, trolley fixed), ``faithful_free``
        [Hz], ``consistent_free`` [Hz].
    """
    p = params or CraneParams()
    faithful = CraneModel(dataclasses.replace(p, model="faithful"))
    consistent = CraneModel(dataclasses.replace(p, model="consistent"))
    held = faithful.natural_frequencies("fixed")
    ff, fc = faithful.natural_frequencies("free"), consistent.natural_frequencies("free")
    return _frame([{"mode": i + 1, "held": float(held[i]), "faithful_free": float(ff[i]),
                    "consistent_free": float(fc[i])} for i in range(p.n_modes)])


def mode_convergence(params: CraneParams | None = None, n_modes=(1, 2, 3, 4, 6, 8), n_ref: int = 12):
    """First two trolley-free frequencies against the number of modes N.

    Parameters
    ----------
    params : CraneParams, optional
        Default :class:`~ocp_crane.CraneParams` (); ``model``, ``n_modes`` and ``n_quad``
        are overridden (``n_quad = max(32, 2 N)``).
    n_modes : sequence of int
        The N of the rows.
    n_ref : int
        N of the reference the relative differences are taken against.

    Returns
    -------
    pandas.DataFrame
        One row per (variant, N): ``variant``, ``n_modes``, ``f1`` [Hz], ``rel_diff_f1`` [-],
        ``rel_diff_f2`` [-] (NaN for N = 1).
    """
    p = params or CraneParams()

    def free(variant, n):
        prm = dataclasses.replace(p, model=variant, n_modes=n, n_quad=max(32, 2 * n))
        return CraneModel(prm).natural_frequencies("free")

    rows = []
    for variant in VARIANTS:
        ref = free(variant, n_ref)
        for n in n_modes:
            f = free(variant, n)
            rows.append({"variant": variant, "n_modes": int(n), "f1": float(f[0]),
                         "rel_diff_f1": float(abs(f[0] / ref[0] - 1)),
                         "rel_diff_f2": float(abs(f[1] / ref[1] - 1)) if n >= 2 else math.nan})
    return _frame(rows)


#: The input and disturbance of :func:`step_convergence`: u_k = 100 sin(0.5 k) [N] and an
#: 8 Hz, 50 N sinusoid on the trolley.
_STEP_INPUT_AMPLITUDE, _STEP_INPUT_RATE = 100.0, 0.5


def step_convergence(params: CraneParams | None = None, *, dt: float = 0.1, periods: int = 30,
                     reference_factor: int = 32):
    """The plant's state error against its substep, for ETDRK4 and RK4.

    Runs ``periods`` controller periods of ``dt`` with the input ``u_k = 100 sin(0.5 k)`` [N]
    and an 8 Hz, 50 N trolley disturbance, and compares the final state with RK4 at
    ``reference_factor`` times its automatic substep count. Substep counts are half, one,
    two and four times each integrator's automatic choice; RK4 steps beyond its stability
    limit (``h omega_max > 2.5``) are skipped.

    Parameters
    ----------
    params : CraneParams, optional
        Default :class:`~ocp_crane.CraneParams` ().
    dt : float
        Controller period [s].
    periods : int
        Number of periods integrated.
    reference_factor : int
        Reference substeps = this times RK4's automatic count.

    Returns
    -------
    pandas.DataFrame
        One row per (integrator, substeps): ``integrator`` ("etdrk4", "rk4"), ``substeps``,
        ``h`` [s], ``h_omega_max`` [-], ``max_error`` (largest absolute state error, SI units of
        the states), ``observed_order`` [-] (from the previous row of the same integrator; NaN
        on the first), ``automatic`` (the plant's default for this ``dt``).
    """
    model = CraneModel(params or CraneParams())
    forcing = forcing_vector(trolley=[Sinusoid(50.0, 8.0)])
    u = _STEP_INPUT_AMPLITUDE * np.sin(np.arange(periods) * _STEP_INPUT_RATE)

    def final_state(method, substeps):
        pl = Plant(model, dt=dt, substeps=substeps, compiled=False, method=method)
        x = model.rest_state()
        for k in range(periods):
            x = pl.step(x, u[k], k * dt, forcing)
        return x

    auto = {m: Plant(model, dt=dt, compiled=False, method=m).substeps for m in ("etdrk4", "rk4")}
    ref = final_state("rk4", reference_factor * auto["rk4"])
    rows = []
    for method in ("etdrk4", "rk4"):
        prev = None
        for s in sorted({max(1, auto[method] // 2), auto[method], 2 * auto[method], 4 * auto[method]}):
            if method == "rk4" and dt / s * model.max_frequency > RK4_MAX_OMEGA_H:
                continue  # beyond RK4's stability limit
            err = float(np.max(np.abs(final_state(method, s) - ref)))
            order = math.log2(prev[1] / err) / math.log2(s / prev[0]) if prev and err > 0 else math.nan
            rows.append({"integrator": method, "substeps": int(s), "h": dt / s,
                         "h_omega_max": dt / s * model.max_frequency, "max_error": err,
                         "observed_order": order, "automatic": s == auto[method]})
            prev = (s, err)
    return _frame(rows)


def energy_check(params: CraneParams | None = None, *, dt: float = 0.01, steps: int = 100,
                 trolley_speed: float = 1.0):
    """Energy and momentum of both variants, from the trolley moving with the load at rest.

    Zero input, drag on; ``steps`` plant steps of ``dt``. The energy is the same function for
    both variants (kinetic energy of trolley, load and entrained water plus strain energy).

    Parameters
    ----------
    params : CraneParams, optional
        Default :class:`~ocp_crane.CraneParams` (); its ``model`` field is overridden.
    dt : float
        Sampling period [s].
    steps : int
        Number of periods.
    trolley_speed : float
        Initial trolley velocity [m/s].

    Returns
    -------
    pandas.DataFrame
        One row per variant: ``variant``, ``E0`` [J], ``max_rise`` [J] (largest energy increase
        over one period), ``dE`` [J] (final minus initial), ``P0`` [kg m/s], ``dP`` [kg m/s].
    """
    p = params or CraneParams()
    rows = []
    for variant in VARIANTS:
        model = CraneModel(dataclasses.replace(p, model=variant))
        pl = Plant(model, dt=dt, compiled=False)
        x = model.rest_state()
        x[model.nz] = trolley_speed  # the trolley's velocity, load at rest
        E, P = [float(model.energy(x))], [float(model.momentum(x))]
        for k in range(steps):
            x = pl.step(x, 0.0, k * dt)
            E.append(float(model.energy(x)))
            P.append(float(model.momentum(x)))
        E, P = np.array(E), np.array(P)
        rows.append({"variant": variant, "E0": E[0], "max_rise": float(np.max(np.diff(E))),
                     "dE": float(E[-1] - E[0]), "P0": P[0], "dP": float(P[-1] - P[0])})
    return _frame(rows)


def sign_convention_check(scenarios=("none-v1", "low-v1")):
    """The proposed controller at its default gains with both error sign conventions.

    ``"spec"`` is ``e1 = x - x_d``, ``"printed"`` the paper's printed ``e1 = x_d - x``;
    everything else equal, first seed of each scenario.

    Parameters
    ----------
    scenarios : sequence of str
        Scenario names (:func:`studies.experiment.scenarios.get_scenario`).

    Returns
    -------
    pandas.DataFrame
        One row per (scenario, convention): ``scenario``, ``convention``, ``ok`` (the run
        reached its end), ``duration`` [s] (time reached), ``max_abs_position`` [m],
        ``final_abs_error`` [m], ``mse`` [m²], ``saturation_fraction`` [-].
    """
    from controllers import controller_record, make_controller

    from ..experiment.scenarios import get_scenario
    from ..metrics import METRICS
    from ..run.batch import plant_for
    from ..run.simulation import closed_loop

    proposed_gains = controller_record("proposed").gains_type
    rows = []
    for name in scenarios:
        sc = get_scenario(name)
        plant = plant_for(sc.plant, sc.dt)
        seeds = sc.run_seeds(1)
        for convention in ("spec", "printed"):
            ctrl = make_controller("proposed", design_params=sc.design_params, dt=sc.dt,
                                   gains=proposed_gains(sign_convention=convention))
            [r] = closed_loop(plant, ctrl, reference=sc.reference_array(),
                              forcing=sc.forcing(seeds, n_sines=plant.n_sines), seeds=seeds,
                              throw=False, scenario=sc.name)
            rows.append({"scenario": sc.name, "convention": convention, "ok": bool(r.ok),
                         "duration": float(r.time[-1]), "max_abs_position": float(np.max(np.abs(r.position))),
                         "final_abs_error": float(abs(r.error[-1])), "mse": METRICS["mse"](r),
                         "saturation_fraction": METRICS["saturation_fraction"](r)})
    return _frame(rows)

"""Campaign plan: Latin hypercube draws, paired seeds and forcing, failing runs as rows."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import studies.run.batch
import studies.run.simulation
from studies.experiment import Campaign
from studies.experiment.specs import ControllerSpec, ParameterRange, build_gains, run_seed
from studies.run.pipeline import plan_jobs, run_chunk
from studies.experiment.disturbances import noise_rng
from studies.result import Outcome


def _campaign(**kw):
    base = dict(name="t", controllers=(ControllerSpec(name="pid"), ControllerSpec(name="proposed")),
                scenarios=("random",), parameters=(ParameterRange(name="C_a", low=0.6, high=1.0),
                                                   ParameterRange(name="EI", low=1.0e6, high=2.0e6, scale="log")),
                draws=6, seed=3, plant={"n_modes": 2}, duration=3.0, chunk_size=3, metrics=("mse", "control_energy"))
    base.update(kw)
    return Campaign(**base)


@pytest.fixture(scope="module")
def rows():
    c = _campaign()
    return c, [r for job in plan_jobs(c) for r in run_chunk(job)]


def test_latin_hypercube_one_draw_per_stratum_within_ranges():
    c = _campaign(draws=50)
    u = c.unit_draws()
    assert u.shape == (50, 2)
    for j in range(2):  # a Latin hypercube: each of the n strata holds exactly one draw
        assert sorted(np.floor(u[:, j] * 50).astype(int)) == list(range(50))
    v = c.parameter_table()
    assert np.all((v[:, 0] >= 0.6) & (v[:, 0] <= 1.0))
    assert np.all((v[:, 1] >= 1.0e6) & (v[:, 1] <= 2.0e6))
    # log scale: log(EI) is stratified uniformly
    assert sorted(np.floor((np.log(v[:, 1]) - np.log(1e6)) / np.log(2.0) * 50).astype(int)) == list(range(50))
    assert np.array_equal(v, _campaign(draws=50).parameter_table())
    assert not np.array_equal(v, _campaign(draws=50, seed=4).parameter_table())


def test_latin_hypercube_is_scipys_bit_for_bit_and_a_campaign_does_not_import_scipy_stats():
    """studies.experiment.campaign.latin_hypercube against scipy.stats.qmc.LatinHypercube (given a
    Generator, scipy draws from a spawned child: so does unit_draws), and the robustness box's
    integer seed; a fresh process builds a campaign's parameter table without scipy.stats."""
    import subprocess
    import sys

    from scipy.stats import qmc

    from studies.experiment.campaign import latin_hypercube

    for seed in (0, 3, 2**40 + 1):
        for n, d in ((1, 1), (7, 3), (64, 5)):
            child = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0x1A7]).spawn(1)[0]))
            assert np.array_equal(latin_hypercube(n, d, child),
                                  qmc.LatinHypercube(d=d, rng=np.random.default_rng([seed, 0x1A7])).random(n))
            assert np.array_equal(latin_hypercube(n, d, np.random.default_rng(seed)),
                                  qmc.LatinHypercube(d=d, seed=seed).random(n))  # the box: seed=int
    for seed in (0, 5):
        want = qmc.LatinHypercube(d=2, rng=np.random.default_rng([seed, 0x1A7])).random(30)
        assert np.array_equal(_campaign(draws=30, seed=seed).unit_draws(), want)
    code = ("import sys; sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r}); "
            "from test_campaign import _campaign; _campaign(draws=9).parameter_table(); "
            "print('scipy.stats' in sys.modules)")
    root = str(Path(__file__).resolve().parents[1])
    out = subprocess.run([sys.executable, "-c", code.format(root=root, tests=str(Path(__file__).parent))],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_run_seeds_derive_from_campaign_seed_and_draw():
    c = _campaign()
    seeds = c.run_seeds()
    assert seeds == [int(np.random.SeedSequence([3, i]).generate_state(1)[0]) for i in range(6)]
    assert len(set(seeds)) == 6 and run_seed(3, 0) == seeds[0]


def test_pairing_every_controller_sees_identical_draws_and_disturbances(rows):
    c, rs = rows
    assert sorted(r["run"] for r in rs) == list(range(c.n_runs))
    by = {(r["controller"], r["draw"]): r for r in rs}
    for d in range(c.draws):
        a, b = by["pid", d], by["proposed", d]
        for key in ("seed", "p_C_a", "p_EI", "params_digest", "forcing_digest"):
            assert a[key] == b[key], key
        assert a["status"] == b["status"] == "ok"
    # ... and the draws differ from each other
    assert len({by["pid", d]["forcing_digest"] for d in range(c.draws)}) == c.draws
    assert len({by["pid", d]["p_EI"] for d in range(c.draws)}) == c.draws
    # The forcing of draw d is the random scenario's noise drawn from the run seed, recomputed
    # independently here from the disturbance's generator: the digest must match.
    sc = c.scenario("random")
    from studies.run.batch import digest as _digest

    for d in (0, 4):
        seed = by["pid", d]["seed"]
        F = sc.forcing([seed], 3)[:, 0]
        assert _digest(F) == by["proposed", d]["forcing_digest"]
        held = F[:, 3 * 3]  # trolley channel held value
        assert np.array_equal(held, 20.0 * noise_rng(seed).standard_normal(sc.n_periods))


def test_drawn_parameters_reach_the_plant(rows):
    # The same draw run through closed_loop with an explicit CraneParams gives the same MSE.
    c, rs = rows
    r = next(x for x in rs if x["controller"] == "pid" and x["draw"] == 2)
    sc = c.scenario("random")
    params = dataclasses.replace(sc.plant, C_a=r["p_C_a"], EI=r["p_EI"])
    from studies.run import PLANTS

    chunk = c.chunks()[0]
    plant = PLANTS.get(chunk.scenario.plant, chunk.scenario.dt, substeps=chunk.substeps)
    ctrl = c.controller("pid").build(sc)
    from studies.metrics import mse

    res = studies.run.simulation.closed_loop(plant, ctrl, reference=sc.reference_array(),
                                         forcing=sc.forcing([r["seed"]], 3), seeds=[r["seed"]],
                                         throw=False, params=[params])[0]
    assert mse(res) == pytest.approx(r["mse"], rel=1e-12)
    nominal = next(x for x in rs if x["controller"] == "pid" and x["draw"] == 3)
    assert nominal["mse"] != r["mse"]


def test_failing_run_is_a_recorded_row_not_the_end(monkeypatch, rows):
    c, good = rows
    bad_seed = c.run_seeds()[1]
    real = studies.run.simulation.closed_loop

    def flaky(plant, controller, **kw):
        if bad_seed in kw["seeds"]:
            raise RuntimeError("solver failed (test)")
        return real(plant, controller, **kw)

    monkeypatch.setattr(studies.run.batch, "closed_loop", flaky)
    rs = run_chunk(plan_jobs(c, [0])[0])  # draws 0..2, pid then proposed
    assert [(r["controller"], r["draw"]) for r in rs] == [(k, d) for k in ("pid", "proposed") for d in (0, 1, 2)]
    ref = {(r["controller"], r["draw"]): r for r in good}
    for r in rs:
        if r["draw"] == 1:
            assert r["status"] == "error: RuntimeError: solver failed (test)"
            assert np.isnan(r["mse"])
        else:  # the others were rerun alone and agree with the batch
            assert r["status"] == "ok"
            assert r["mse"] == pytest.approx(ref[r["controller"], r["draw"]]["mse"], rel=1e-12)


def test_config_round_trip_and_hash():
    c = _campaign(controllers=(ControllerSpec(name="pid", label="stiff", gains={"Kp": 900.0}),))
    cfg = json.loads(json.dumps(c.to_config()))
    assert Campaign.from_config(cfg) == c
    assert Campaign.from_config(cfg).config_hash == c.config_hash
    assert _campaign().config_hash != _campaign(seed=4).config_hash
    # the hash covers the resolved scenario and the effective gains, defaults included
    r = _campaign().resolved_config()
    assert r["scenarios"]["random"]["name"] == "random-v1"
    assert r["scenarios"]["random"]["plant"]["n_modes"] == 2
    from controllers.pid import PidGains

    assert r["gains"]["pid"] == dataclasses.asdict(PidGains())
    assert c.resolved_config()["gains"]["stiff"]["Kp"] == 900.0


def test_chunks_cover_every_run_once_and_hold_every_controller():
    c = _campaign(draws=7, chunk_size=3)
    chunks = c.chunks()
    assert [ch.draws for ch in chunks] == [(0, 1, 2), (3, 4, 5), (6,)] and c.n_chunks == len(chunks)
    runs = [c.run_index(ch.name, lab, d) for ch in chunks for lab in c.labels for d in ch.draws]
    assert sorted(runs) == list(range(c.n_runs))
    # the chunk carries the plan: its run indices, seeds and drawn plants are the campaign's
    assert sorted(first + j for ch in chunks for first in ch.first_runs for j in range(len(ch.draws))) == sorted(runs)
    seeds = c.run_seeds()
    assert [s for ch in chunks for s in ch.seeds] == seeds
    sc = c.scenario(c.scenario_names[0])
    assert [p for ch in chunks for p in ch.params] == c.draw_params(sc, range(c.draws))


@pytest.mark.parametrize("kw, match", [
    (dict(draws=0), "Campaign.draws = 0"),
    (dict(seed=-1), "Campaign.seed = -1"),
    (dict(design="plant"), "Campaign.design = 'plant'"),
    (dict(plant={"n_modez": 2}), "Campaign.plant"),
    (dict(controllers=(ControllerSpec(name="pid"), ControllerSpec(name="pid"))), "unique"),
])
def test_bad_campaign_fields(kw, match):
    with pytest.raises(ValueError, match=match):
        _campaign(**kw)


def test_bad_ranges_and_gains():
    with pytest.raises(ValueError, match="ParameterRange.name = 'L'"):
        ParameterRange(name="L", low=5.0, high=10.0)  # structural: would need a recompile
    with pytest.raises(ValueError, match="high = 0.5 is not allowed: must be > low"):
        ParameterRange(name="C_a", low=0.8, high=0.5)
    with pytest.raises(ValueError, match="CraneParams.EI"):
        ParameterRange(name="EI", low=-1.0, high=1e6)
    with pytest.raises(ValueError, match="PidGains has no gain 'kp'"):
        build_gains("pid", {"kp": 1.0})
    assert build_gains("pid", {"Kp": 900.0}).Kp == 900.0


def test_design_drawn_runs_one_controller_per_draw(rows):
    # PID ignores its design model, so "drawn" (one closed loop per run) must reproduce the
    # batched "nominal" rows: a batch gives the same numbers as its runs one by one.
    c, good = rows
    drawn = _campaign(design="drawn", controllers=(ControllerSpec(name="pid"),))
    rs = run_chunk(plan_jobs(drawn, [1])[0])
    ref = {r["draw"]: r for r in good if r["controller"] == "pid"}
    assert [r["draw"] for r in rs] == [3, 4, 5]
    for r in rs:
        assert r["mse"] == pytest.approx(ref[r["draw"]]["mse"], rel=1e-12)
        assert r["forcing_digest"] == ref[r["draw"]]["forcing_digest"]


def test_figures_one_box_per_controller_and_campaign_in_title(rows):
    import matplotlib

    matplotlib.use("Agg")
    import pandas as pd

    from studies.report import comparison_figure, distribution_figure
    from studies.analysis import compare_controllers

    c, rs = rows
    table = pd.DataFrame(rs).assign(campaign=c.name, config_hash=c.config_hash)
    fig = distribution_figure(table, "mse", scenario="random")
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["pid", "proposed"]
    assert c.config_hash[:12] in ax.get_title()
    comp = compare_controllers(table, metrics=["mse", "control_energy"], baseline="pid", n_resamples=200)
    fig2 = comparison_figure(comp, tag=c.name)
    assert len(fig2.axes[0].get_yticklabels()) == 2


def test_diverged_run_keeps_its_reason_and_gets_nan_metrics(monkeypatch, rows):
    c, _ = rows
    real = studies.run.simulation.closed_loop
    reason = "simulation diverged at t = 1.2000 s: state q1 = 1e+03 left the envelope |q1| <= 100"

    def diverge_second(plant, controller, **kw):
        out = real(plant, controller, **kw)
        return [dataclasses.replace(r, status=reason, outcome=Outcome.DIVERGED) if i == 1 else r
                for i, r in enumerate(out)]

    monkeypatch.setattr(studies.run.batch, "closed_loop", diverge_second)
    rs = run_chunk(plan_jobs(c, [1])[0])  # draws 3..5
    bad = [r for r in rs if r["draw"] == 4]
    assert [r["status"] for r in bad] == [reason, reason] and {r["outcome"] for r in bad} == {"diverged"}
    assert all(np.isnan(r["mse"]) and np.isnan(r["control_energy"]) for r in bad)
    assert all(r["status"] == "ok" and np.isfinite(r["mse"]) for r in rs if r["draw"] != 4)

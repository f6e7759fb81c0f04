"""The LQ preview tracker (against a condensed QP and the Riccati identity) and the information settings."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg

from controllers.base import Controller
from controllers.lq_preview import LqPreviewController, LqPreviewGains, design_lq_preview
from controllers.lqr import discretize
from ocp_crane import CraneModel, CraneParams
from studies.experiment import Campaign, ControllerSpec, StudyFileError, parse_study_file
from studies.run import closed_loop

DT = 0.1


@pytest.fixture(scope="module")
def sampled():
    """ZOH model and NMPC's state weight on the default design model."""
    model = CraneModel(CraneParams())
    lin = model.linearize()
    Ad, Bd = discretize(lin.A, lin.B, DT)
    return model, Ad, Bd, LqPreviewGains().weights.state_weight(model)


def condensed_first_input(Ad, Bd, Q, r, r_du, P, H, x0, u_prev, refs):
    """``u_0`` of the same problem solved as one least-squares problem in the stacked inputs."""
    n = Ad.shape[0]
    Phi = np.vstack([np.linalg.matrix_power(Ad, k) for k in range(H + 1)])
    Gam = np.zeros(((H + 1) * n, H))
    for k in range(1, H + 1):
        for j in range(k):
            Gam[k * n:(k + 1) * n, j] = (np.linalg.matrix_power(Ad, k - 1 - j) @ Bd)[:, 0]
    W = scipy.linalg.block_diag(*([DT * Q] * H + [np.zeros((n, n)) if P is None else P]))
    D = np.eye(H) - np.eye(H, k=-1)
    e0 = np.eye(H)[0]
    Hm = Gam.T @ W @ Gam + DT * r * np.eye(H) + r_du / DT * D.T @ D
    g = Gam.T @ W @ (Phi @ x0 - refs.reshape(-1)) - r_du / DT * D.T @ e0 * u_prev
    return -np.linalg.solve(Hm, g)[0]


@pytest.mark.parametrize("H", [1, 7, 20])
@pytest.mark.parametrize("terminal", [True, False], ids=["terminal", "no-terminal"])
def test_law_is_the_condensed_qp_solution(sampled, H, terminal):
    model, Ad, Bd, Q = sampled
    g = LqPreviewGains()
    P = scipy.linalg.solve_continuous_are(model.linearize().A, model.linearize().B, Q, [[g.input]]) if terminal else None
    d = design_lq_preview(Ad, Bd, Q, input_weight=g.input, input_rate_weight=g.input_rate, terminal=P, horizon=H,
                          dt=DT)
    rng = np.random.default_rng(H)
    for _ in range(3):
        x0, u_prev, refs = rng.standard_normal(model.nx), 100 * rng.standard_normal(), rng.standard_normal((H + 1, model.nx))
        u = -d.Kx @ x0 - d.Ku * u_prev + np.sum(d.G * refs[1:])
        expected = condensed_first_input(Ad, Bd, Q, g.input, g.input_rate, P, H, x0, u_prev, refs)
        assert u == pytest.approx(expected, rel=1e-9, abs=1e-9 * abs(expected) + 1e-9)
    # at rest on a held reference the plan is to do nothing: the position gains cancel
    assert np.sum(d.G[:, 0]) == pytest.approx(d.Kx[0], rel=1e-9)


def test_with_the_discrete_riccati_terminal_the_law_is_the_infinite_horizon_lqr(sampled):
    """Bellman: with the stationary cost-to-go as terminal cost every horizon gives the dlqr gain."""
    _, Ad, Bd, Q = sampled
    r = LqPreviewGains().input
    K, P, _ = control.dlqr(Ad, Bd, DT * Q, [[DT * r]])
    for H in (1, 5, 40):
        d = design_lq_preview(Ad, Bd, Q, input_weight=r, input_rate_weight=0.0, terminal=P, horizon=H, dt=DT)
        np.testing.assert_allclose(d.Kx, K[0], rtol=1e-7, atol=1e-7 * np.abs(K).max())
        assert d.Ku == 0.0


def test_gains_are_nmpcs_and_checked():
    from controllers.nmpc import NmpcOptions

    g, nmpc = LqPreviewGains(), NmpcOptions()
    assert g.horizon == nmpc.horizon and g.weights == nmpc.weights and g.terminal == nmpc.terminal
    with pytest.raises(ValueError, match=r"LqPreviewGains\.horizon = 0 is not allowed"):
        LqPreviewGains(horizon=0)
    with pytest.raises(ValueError, match=r"LqPreviewGains\.input = 0\.0 is not allowed"):
        LqPreviewGains(input=0.0)
    with pytest.raises(ValueError, match=r"LqPreviewGains\.terminal = .* is not allowed"):
        LqPreviewGains(terminal="dare")
    with pytest.raises(ValueError, match=r"LqPreviewGains\.preview"):
        LqPreviewGains(preview="yes")


def _switching():
    from studies.experiment import get_scenario

    return get_scenario("switch-none-v1")


@pytest.fixture(scope="module")
def tracker():
    return LqPreviewController()


def test_preview_batch_equals_single_runs_bit_for_bit(plant, tracker):
    """Three runs with their own previewed references, in one batch and alone."""
    R = _switching().reference_array()[95:150]  # across the switch at 10 s
    refs = np.stack([R, 0.5 * R, np.roll(R, 7, axis=0)], axis=1)  # (K+1, 3, 3)
    batch = closed_loop(plant, tracker, reference=refs, seeds=[0, 1, 2])
    for i in range(3):
        [alone] = closed_loop(plant, tracker, reference=refs[:, i], seeds=[i])
        assert np.array_equal(batch[i].inputs, alone.inputs)
        assert np.array_equal(batch[i].states, alone.states)


def test_preview_setting_changes_the_switching_mse_and_sample_is_the_held_reference(plant, tracker):
    import studies.metrics as M

    R = _switching().reference_array()[:151]  # the first 15 s: the switch from 1 to 2 m at 10 s
    runs = {info: closed_loop(plant, tracker, reference=R, information=info)[0] for info in ("preview", "sample")}
    [held] = closed_loop(plant, LqPreviewController(gains=LqPreviewGains(preview=False)), reference=R)
    mse = {k: M.mse(v) for k, v in runs.items()}
    assert mse["preview"] < 0.8 * mse["sample"], mse
    assert np.array_equal(runs["sample"].inputs, held.inputs)  # no preview handed over: the held law


class Recorder(Controller):
    """A controller that records what it was given: the previewed reference and every step's."""

    name = "recorder"
    log: list = []

    def _reset(self, rngs):
        self.log.append(("reset", len(rngs)))

    def preview_reference(self, reference):
        self.log.append(("preview", np.array(reference)))

    def _step(self, t, y, r):
        self.log.append(("step", self.k_, r.copy()))
        return np.zeros(len(r)), {}


def test_sample_setting_gives_no_controller_a_future_reference(plant):
    R = _switching().reference_array()[:150]
    for info, previews in (("sample", 0), ("preview", 1)):
        Recorder.log = []
        closed_loop(plant, Recorder(), reference=R, information=info)
        assert sum(e[0] == "preview" for e in Recorder.log) == previews
        steps = [e for e in Recorder.log if e[0] == "step"]
        assert len(steps) == len(R) and all(np.array_equal(r[0], R[k]) for _, k, r in steps)
    # and through a whole campaign (the pipeline every study and tuning uses)
    from studies.run import execute_campaign

    Recorder.log = []
    camp = Campaign(name="info", controllers=(ControllerSpec("recorder", lambda sc: Recorder(dt=sc.dt)),),
                    scenarios=("switch-none-v1",), draws=2, duration=3.0, information="sample")
    execute_campaign(camp)
    assert Recorder.log and not any(e[0] == "preview" for e in Recorder.log)
    with pytest.raises(ValueError, match="information = 'hindsight' is not allowed"):
        closed_loop(plant, Recorder(), reference=R, information="hindsight")


def _study_doc(**study):
    return {"study": {"name": "s", "seed": 1, "draws": 2, "scenarios": ["none"], **study},
            "controllers": [{"name": "lq-preview"}]}


def test_information_is_a_campaign_and_study_file_setting_outside_the_default_hash():
    default = parse_study_file(_study_doc()).campaign
    sample = parse_study_file(_study_doc(information="sample")).campaign
    assert default.information == "preview" and sample.information == "sample"
    assert "information" not in default.to_config()  # the hash of every earlier campaign is unchanged
    assert sample.to_config()["information"] == "sample" and sample.config_hash != default.config_hash
    assert Campaign.from_config(sample.to_config()) == sample
    assert parse_study_file(_study_doc(information="preview")).campaign.config_hash == default.config_hash
    with pytest.raises(StudyFileError, match=r'\[study\] information = "future" is not allowed: must be one of '
                                             "preview, sample"):
        parse_study_file(_study_doc(information="future"))
    with pytest.raises(ValueError, match="Campaign.information"):
        Campaign(name="c", controllers=(ControllerSpec("pid"),), scenarios=("none",), information="all")


def test_results_pages_say_which_information_setting_they_show():
    from studies.analysis import run_campaign
    from studies.report import comparison_page

    for info, text in (("preview", "*H-step preview*"), ("sample", "no controller sees the future reference")):
        camp = Campaign(name="info", controllers=(ControllerSpec("pid"),), scenarios=("none-v1",), draws=1,
                        duration=1.0, metrics=("mse",), information=info)
        page = comparison_page(run_campaign(camp))
        assert text in page and f"run(s), {info} information setting" in page and f"- **information**: {info}" in page


def test_passes_the_controller_contract_bit_exact():
    """check_controller: among others, a batch equals its runs alone, bit for bit."""
    from controllers import check_controller, make_controller

    report = check_controller(lambda: make_controller("lq-preview", gains=LqPreviewGains(horizon=7)))
    assert report.name == "lq-preview" and "batch = single runs" in report.properties

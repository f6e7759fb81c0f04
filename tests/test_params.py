"""CraneParams: defaults from the paper and docs/decisions.md, every bad value rejected with a clear message."""

import dataclasses
import math

import pytest

from ocp_crane import CraneModel, CraneParams, Plant, forcing_vector, Sinusoid


def test_defaults_are_the_paper_and_spec_values():
    p = CraneParams()
    assert (p.m_t, p.m_r, p.c, p.d, p.rho, p.C_a, p.C_d) == (100, 50, 10, 0.5, 1025, 0.8, 0.8)
    assert (p.L, p.EI, p.n_modes, p.n_quad, p.model) == (10, 1.5e6, 4, 32, "faithful")
    # docs/decisions.md#defaults-we-chose: m_a = 161.0 kg/m, k_d = 205 N s^2/m^3
    assert p.added_mass_per_length == pytest.approx(0.25 * math.pi * 1025 * 0.8 * 0.25)
    assert round(p.added_mass_per_length, 1) == 161.0
    assert p.drag_coefficient == pytest.approx(205.0)
    assert p.mass_per_length == 5.0


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        CraneParams().m_t = 1.0


BAD = [
    ("m_t", 0.0, "> 0"), ("m_t", -1.0, "> 0"), ("m_r", 0.0, "> 0"), ("L", -10.0, ">= 0.01"),
    ("d", 0.0, "> 0"), ("EI", -1.5e6, "> 0"), ("rho", 0.0, "> 0"), ("L", 0.0, ">= 0.01"),
    ("c", -1.0, ">= 0"), ("C_a", -0.1, ">= 0"), ("C_d", -0.8, ">= 0"),
    ("modal_damping_ratio", -0.01, ">= 0"),
    ("m_t", float("nan"), "finite"), ("EI", float("inf"), "finite"), ("c", float("inf"), "finite"),
    ("current_speed", float("nan"), "finite"),
    ("n_modes", 0, "[1, 30]"), ("n_modes", 31, "[1, 30]"), ("n_modes", 2.0, "integer"),
    ("n_quad", 3, "[8, 1000]"), ("n_quad", 7, "[8, 1000]"),
    ("model", "physical", "faithful"), ("m_t", "100", "real number"), ("n_modes", True, "integer"),
]


@pytest.mark.parametrize("field,value,allowed", BAD)
def test_bad_values_name_field_value_and_range(field, value, allowed):
    with pytest.raises(ValueError) as err:
        CraneParams(**{field: value})
    msg = str(err.value)
    assert f"CraneParams.{field} = {value!r}" in msg
    assert allowed in msg


def test_too_few_quadrature_points_depend_on_modes():
    CraneParams(n_modes=12, n_quad=24)
    with pytest.raises(ValueError, match=r"n_quad = 20 .*\[24, 1000\]"):
        CraneParams(n_modes=12, n_quad=20)


def test_vacuum_and_no_drag_are_allowed():
    p = CraneParams(C_a=0.0, C_d=0.0)
    assert p.added_mass_per_length == 0.0 and p.drag_coefficient == 0.0


def test_plant_and_model_arguments_are_checked(model):
    with pytest.raises(ValueError, match="params must be a CraneParams"):
        CraneModel({"m_t": 1})
    with pytest.raises(ValueError, match="model must be a CraneModel"):
        Plant("crane")
    with pytest.raises(ValueError, match=r"dt = -0.1 is not allowed"):
        Plant(model, dt=-0.1)
    with pytest.raises(ValueError, match=r"substeps = 0 is not allowed"):
        Plant(model, substeps=0)
    with pytest.raises(ValueError, match=r"omega_h = 3.0 is not allowed"):
        Plant(model, omega_h=3.0)
    with pytest.raises(ValueError, match=r"method = 'euler' is not allowed"):
        Plant(model, method="euler")
    with pytest.raises(ValueError, match="at most n_sines = 3"):
        forcing_vector([Sinusoid(1, 1)] * 4)
    with pytest.raises(ValueError, match="derivative = 4"):
        model.modes.shape([1.0], 4)
    with pytest.raises(ValueError, match="trolley = 'held'"):
        model.natural_frequencies("held")


def test_plant_step_shapes_are_checked_before_casadi(plant):
    nx = plant.model.nx
    with pytest.raises(ValueError, match=r"x has shape \(3,\)"):
        plant.step([0.0, 0.0, 0.0], 0.0, 0.0)
    with pytest.raises(ValueError, match="forcing has shape"):
        plant.step([0.0] * nx, 0.0, 0.0, [0.0] * 3)
    with pytest.raises(ValueError, match="u has shape"):
        plant.step([[0.0] * nx] * 2, [1.0, 2.0, 3.0], 0.0)
    with pytest.raises(ValueError, match="params has shape"):
        plant.step([0.0] * nx, 0.0, 0.0, None, [1.0])


def test_structural_parameters_cannot_change_at_run_time(plant):
    with pytest.raises(ValueError, match="CraneParams.n_modes = 3 is not allowed here: it is structural"):
        plant.param_vector(CraneParams(n_modes=3))
    with pytest.raises(ValueError, match="too fast for this plant's RK4 substep"):
        Plant(plant.model, method="rk4").param_vector(CraneParams(EI=1e8))
    plant.param_vector(CraneParams(EI=1e8))  # ETDRK4: the stiff part is exact, any EI works

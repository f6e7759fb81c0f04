"""The symbolic model against closed forms and independent methods."""

import dataclasses

import numpy as np
import pytest

from ocp_crane import CantileverModes, CraneModel, CraneParams, cantilever_roots

DOC_ROOTS = [1.875104, 4.694091, 7.854757, 10.995541, 14.137168]
DOC_B_OVER_L = [0.78299, 0.43394, 0.25443, 0.18190]
# docs/decisions.md#defaults-we-chose: natural frequencies [Hz] at the defaults
DOC_CLAMPED = [0.532, 3.334, 9.334, 18.29]
DOC_FAITHFUL = [0.596, 3.474, 9.476, 18.44]
DOC_CONSISTENT = [0.813, 4.345, 10.80, 20.36]


def test_cantilever_roots_match_spec_and_the_characteristic_equation():
    roots = cantilever_roots(12)
    np.testing.assert_allclose(roots[:5], DOC_ROOTS, atol=1e-6)
    residual = 1 + np.cos(roots) * np.cosh(roots)
    np.testing.assert_allclose(residual / np.cosh(roots), 0.0, atol=1e-14)
    # asymptotically beta_i L -> (2i - 1) pi / 2
    assert abs(roots[-1] - 23 * np.pi / 2) < 1e-9


def test_coupling_integrals_closed_form_match_spec_and_quadrature():
    modes = CantileverModes(12, 10.0)
    np.testing.assert_allclose(modes.coupling[:4] / 10.0, DOC_B_OVER_L, atol=1e-5)
    y, w = modes.quadrature(200)
    np.testing.assert_allclose(w @ modes.shape(y), modes.coupling, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("n", [1, 4, 8, 12])
def test_orthonormality_by_quadrature(n):
    L = 10.0
    modes = CantileverModes(n, L)
    y, w = modes.quadrature(120)
    phi = modes.shape(y)
    gram = (phi * w[:, None]).T @ phi
    np.testing.assert_allclose(gram, L * np.eye(n), atol=1e-9 * L)
    # stiffness: int phi_i'' phi_j'' = beta_i^4 L delta_ij
    d2 = modes.shape(y, 2)
    np.testing.assert_allclose((d2 * w[:, None]).T @ d2, np.diag(modes.stiffness),
                               rtol=1e-9, atol=1e-9 * modes.stiffness.max())


def test_mode_shapes_satisfy_clamped_free_conditions_without_cancellation():
    modes = CantileverModes(20, 10.0)  # beta L up to ~61: the naive form loses every digit
    assert np.all(np.isfinite(modes.shape(np.linspace(0, 10, 101))))
    np.testing.assert_allclose(modes.shape([0.0])[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(modes.shape([0.0], 1)[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(modes.shape([10.0], 2)[0] / modes.beta**2, 0.0, atol=1e-10)
    np.testing.assert_allclose(modes.shape([10.0], 3)[0] / modes.beta**3, 0.0, atol=1e-10)
    np.testing.assert_allclose(np.abs(modes.shape([10.0])[0]), 2.0, rtol=1e-12)


@pytest.mark.parametrize("k", [0, 1, 2])
def test_mode_derivatives_against_finite_differences(k):
    modes = CantileverModes(8, 10.0)
    y = np.linspace(0.5, 9.5, 7)
    h = 1e-6
    fd = (modes.shape(y + h, k) - modes.shape(y - h, k)) / (2 * h)
    exact = modes.shape(y, k + 1)
    np.testing.assert_allclose(fd, exact, rtol=1e-6, atol=1e-6 * np.abs(exact).max())


def test_natural_frequencies_match_spec_table(model, consistent_model):
    np.testing.assert_allclose(model.natural_frequencies("free"), DOC_FAITHFUL, rtol=5e-3)
    np.testing.assert_allclose(consistent_model.natural_frequencies("free"), DOC_CONSISTENT, rtol=5e-3)
    np.testing.assert_allclose(model.natural_frequencies("fixed"), DOC_CLAMPED, rtol=5e-3)
    np.testing.assert_allclose(consistent_model.natural_frequencies("fixed"), DOC_CLAMPED, rtol=5e-3)


@pytest.mark.parametrize("variant", ["faithful", "consistent"])
def test_vacuum_clamped_frequencies_equal_the_closed_form(variant):
    p = CraneParams(C_a=0.0, C_d=0.0, model=variant, n_modes=6)
    model = CraneModel(p)
    bl = cantilever_roots(6)
    closed = (bl / p.L) ** 2 * np.sqrt(p.EI / p.mass_per_length) / (2 * np.pi)
    np.testing.assert_allclose(model.natural_frequencies("fixed"), closed, rtol=1e-6)


def _fd_jacobian(model, x, u, F=(0.0, 0.0), h=1e-6):
    f = lambda xx, uu: np.array(model.rhs(xx, uu, *F)).ravel()
    A = np.empty((model.nx, model.nx))
    for i in range(model.nx):
        e = np.zeros(model.nx)
        e[i] = h
        A[:, i] = (f(x + e, u) - f(x - e, u)) / (2 * h)
    hu = 1.0  # f is affine in u: a large step has no truncation error, less round-off
    B = ((f(x, u + hu) - f(x, u - hu)) / (2 * hu))[:, None]
    return A, B


@pytest.mark.parametrize("variant", ["faithful", "consistent"])
@pytest.mark.parametrize("at_rest", [True, False])
def test_linearization_equals_central_finite_differences(variant, at_rest):
    model = CraneModel(CraneParams(model=variant))
    rng = np.random.default_rng(3)
    x = model.rest_state(0.4) if at_rest else rng.normal(0, 0.3, model.nx)  # moving: drag has slope
    lin = model.linearize(x, 12.0)
    A_fd, B_fd = _fd_jacobian(model, x, 12.0)
    scale = np.abs(lin.A).max()
    np.testing.assert_allclose(lin.A, A_fd, rtol=1e-6, atol=1e-6 * scale)
    np.testing.assert_allclose(lin.B, B_fd, rtol=1e-6, atol=1e-9 * np.abs(lin.B).max())
    if not at_rest:  # the drag's slope 2 k_d |v| really appears off rest
        assert np.abs(lin.A - model.linearize().A).max() > 1.0


def test_statespace_matches_numpy_and_python_control_poles(model):
    lin = model.linearize()
    sys_ = lin.to_statespace()
    np.testing.assert_array_equal(sys_.A, lin.A)
    poles = np.sort_complex(sys_.poles())
    np.testing.assert_allclose(poles, np.sort_complex(np.linalg.eigvals(lin.A)), rtol=1e-9, atol=1e-9)
    # one rigid-body double pole at 0 (position and velocity of the free trolley)
    assert np.sum(np.abs(poles) < 1e-9) == 2
    # C picks the trolley position and velocity
    np.testing.assert_array_equal(lin.C[0], np.eye(model.nx)[0])
    np.testing.assert_array_equal(lin.C[1], np.eye(model.nx)[model.nz])


def test_outputs_tip_quantities_from_mode_shapes(model):
    rng = np.random.default_rng(0)
    x = rng.normal(size=model.nx)
    y = model.output(x)
    q, qd = x[1:model.nz], x[model.nz + 1:]
    L = model.params.L
    assert y[2] == pytest.approx(model.modes.shape([L])[0] @ q)
    assert y[3] == pytest.approx(model.modes.shape([L])[0] @ qd)
    assert y[4] == pytest.approx(model.modes.shape([L], 1)[0] @ q)
    assert y[5] == pytest.approx(model.params.EI * model.modes.shape([0.0], 3)[0] @ q)
    assert model.output(np.stack([x, x])).shape == (2, 6)


def test_faithful_mass_matrix_is_non_symmetric_consistent_is_symmetric(model, consistent_model):
    M = model.mass_matrix
    assert not np.allclose(M, M.T)
    Mc = consistent_model.mass_matrix
    np.testing.assert_array_equal(Mc, Mc.T)
    assert np.all(np.linalg.eigvalsh(Mc) > 0)


def test_import_ocp_crane_does_not_import_torch(fresh_imports):
    assert "torch" not in fresh_imports["ocp_crane"], fresh_imports


@pytest.mark.parametrize("variant", ["faithful", "consistent"])
def test_casadi_rhs_equals_an_independent_numpy_implementation(variant):
    from ocp_crane.reference import numpy_rhs

    p = CraneParams(model=variant, current_speed=0.2, modal_damping_ratio=0.01)
    model = CraneModel(p)
    f = numpy_rhs(p)
    rng = np.random.default_rng(5)
    for _ in range(5):
        x = rng.normal(0, 0.5, model.nx)
        u, Ft, Fd = rng.normal(0, 100, 3)
        expected = f(0.0, x, u, Ft, Fd)
        got = np.array(model.rhs(x, u, Ft, Fd)).ravel()
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10 * np.abs(expected).max())


def test_output_matrix_is_the_exact_linear_output_map(model):
    rng = np.random.default_rng(8)
    X = rng.normal(size=(4, model.nx))
    np.testing.assert_allclose(X @ model.output_matrix.T, model.output(X), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(model.output_matrix, model.linearize(X[0]).C)


def _count_linearizations(monkeypatch) -> list:
    """Patch ``CraneModel._linearization`` to record each Jacobian evaluation."""
    calls = []
    original = CraneModel._linearization

    def counted(self, x_eq, u_eq):
        calls.append(self)
        return original(self, x_eq, u_eq)

    monkeypatch.setattr(CraneModel, "_linearization", counted)
    return calls


def test_linearization_at_rest_is_computed_once_and_read_only(monkeypatch):
    model = CraneModel(CraneParams(n_modes=2))
    calls = _count_linearizations(monkeypatch)
    lin = model.linearize()
    assert model.linearize() is lin and model.linearize(None, 0.0) is lin and len(calls) == 1
    with pytest.raises(ValueError, match="read-only"):
        lin.A[0, 0] = 1.0
    # the cached values are those of an explicit (uncached) evaluation at the rest state
    again = model.linearize(model.rest_state(), 0.0)
    assert again is not lin and len(calls) == 2
    for field in ("A", "B", "Bd", "C", "D"):
        assert np.array_equal(getattr(again, field), getattr(lin, field)), field
    # off rest nothing is cached
    x = model.rest_state(0.4)
    model.linearize(x, 12.0)
    model.linearize(x, 12.0)
    assert len(calls) == 4


@pytest.mark.parametrize("name", ["lqr", "nmpc"])
def test_building_a_model_based_controller_linearizes_once(name, monkeypatch):
    """The design model is built once and its linearization at rest shared (NMPC used to take six)."""
    from controllers import make_controller

    calls = _count_linearizations(monkeypatch)
    make_controller(name, design_params=CraneParams(n_modes=2))
    assert len(calls) == 1, f"{name}: {len(calls)} linearizations"

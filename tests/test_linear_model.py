"""The design model against the plant equations (finite differences) and the contract's figures."""

from __future__ import annotations

import numpy as np
import pytest

from heli3dof.errors import DesignError
from heli3dof.model.equations import derivatives
from heli3dof.model.linear import augmented_system, extended_system, linear_model
from heli3dof.model.params import load_parameter_set

PERTURBED = {"M_f": 0.81, "M_b": 0.81, "M_w": 2.05, "L_a": 0.62, "L_h": 0.19, "L_w": 0.43, "K_t": 0.135}


def _jacobian(p, u0: float, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Central differences of the plant equations at hover: d(first 6 rates)/d(x, V, w_d)."""
    x0 = np.zeros(8)
    v0 = np.array([u0, u0, 0.0, 0.0, 0.0])

    def f(x: np.ndarray, v: np.ndarray) -> np.ndarray:
        return derivatives(x, v, p)[:6]

    A = np.empty((6, 6))
    for j in range(6):
        dx = np.zeros(8)
        dx[j] = h
        A[:, j] = (f(x0 + dx, v0) - f(x0 - dx, v0)) / (2 * h)
    BD = np.empty((6, 3))
    for j in range(3):
        dv = np.zeros(5)
        dv[j] = h
        BD[:, j] = (f(x0, v0 + dv) - f(x0, v0 - dv)) / (2 * h)
    return A, BD[:, :2], BD[:, 2:3]


@pytest.mark.parametrize("overrides", [{}, PERTURBED, {**PERTURBED, "b_e": 0.4, "b_p": 0.02, "b_t": 0.3},
                                       {"model": 0}])
def test_design_model_is_the_jacobian_of_the_plant_at_hover(overrides):
    p = load_parameter_set("nominal", overrides={"tau_m": 0.0, **overrides})
    assert p["M_f"] == p["M_b"]
    m = linear_model(p)
    # hover is an equilibrium of the plant
    np.testing.assert_allclose(derivatives(np.zeros(8), np.array([m.u0, m.u0, 0, 0, 0]), p.values)[:6],
                               0.0, atol=1e-12)
    A, B, D = _jacobian(p.values, m.u0)
    np.testing.assert_allclose(m.A, A, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(m.B, B, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(m.B_w, D, rtol=1e-7, atol=1e-8)


def test_nominal_figures_of_the_contract():
    m = linear_model(load_parameter_set("nominal"))
    assert m.u0 == pytest.approx(4.204, abs=5e-4)
    assert m.J_e == pytest.approx(1.0335, abs=5e-5)
    assert m.J_p == pytest.approx(0.0441, abs=5e-5)
    # paper Eq. 2-6 entries written out by hand
    J_e = 1.44 * 0.66**2 + 1.92 * 0.46**2
    J_p = 1.44 * 0.175**2
    u0 = (1.44 * 0.66 - 1.92 * 0.46) * 9.81 / (2 * 0.1188 * 0.66)
    assert m.A[5, 1] == pytest.approx(-2 * u0 * 0.1188 * 0.66 / J_e, rel=1e-12)
    assert m.B[3, 0] == pytest.approx(0.1188 * 0.66 / J_e, rel=1e-12)
    assert m.B[4, 1] == pytest.approx(-0.1188 * 0.175 / J_p, rel=1e-12)
    assert m.B_w[3, 0] == pytest.approx(-1 / J_e, rel=1e-12)


def test_negative_hover_is_refused_unless_asked():
    p = load_parameter_set("quanser-catalog")
    with pytest.raises(DesignError, match=r"u0 = -7.45\d V.*allow_negative_hover=True"):
        linear_model(p)
    m = linear_model(p, allow_negative_hover=True)
    assert m.u0 == pytest.approx(-7.46, abs=0.01)
    assert m.A[5, 1] > 0.0  # the travel coupling changes sign with the thrust


def test_extended_and_augmented_systems():
    m = linear_model(load_parameter_set("nominal"))
    A_e, B_e = extended_system(m)
    x = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6])
    xe = np.concatenate([[7.0, 8.0], x])
    dxe = A_e @ xe
    np.testing.assert_allclose(dxe[:2], [-0.1, -0.3])  # g_dot = r - y with r = 0
    np.testing.assert_allclose(dxe[2:], m.A @ x)
    np.testing.assert_allclose(B_e[2:], m.B)
    np.testing.assert_array_equal(B_e[:2], 0.0)

    A_d, B_d, C_d = augmented_system(m)
    xd = np.concatenate([x, [0.647]])
    dxd = A_d @ xd
    np.testing.assert_allclose(dxd[:6], m.A @ x + m.B_w[:, 0] * 0.647)
    assert dxd[3] == pytest.approx(-0.647 / m.J_e + m.A[3] @ x)  # w_d > 0 pushes down
    assert dxd[6] == 0.0
    np.testing.assert_array_equal(B_d[6], 0.0)
    np.testing.assert_array_equal(C_d @ xd, x[:3])

"""The FMU integrates the contract's equations: against DOP853 (nonlinear), the matrix
exponential (linear), at many communication steps, and its Jacobian at hover is the paper's."""

from __future__ import annotations

import numpy as np
import pytest

from heli3dof.model.params import load_parameter_set

from .reference import linear_reference, paper_matrices, zoh_reference

STATES = ["elevation", "pitch", "travel", "elevation_rate", "pitch_rate", "travel_rate"]
INPUTS = ["V_f", "V_b", "w_d", "w_p", "w_t"]
U0 = load_parameter_set("nominal").u0


def exciting_inputs(t: float) -> np.ndarray:
    """Voltages about hover and small torques: every axis moves, nothing runs away in 10 s."""
    return np.array([U0 + 0.4 * np.sin(1.3 * t) + 0.2, U0 + 0.4 * np.cos(0.9 * t),
                     0.05 * np.sin(0.7 * t), 0.002 * np.cos(1.1 * t), 0.01 * np.sin(0.5 * t)])


def run_fmu(h, params: dict[str, float], times: np.ndarray, inputs) -> np.ndarray:  # noqa: ANN001
    """Step the FMU through `times` with inputs set at each time (zero-order hold)."""
    h.initialize({**params, **dict(zip(INPUTS, inputs(times[0]), strict=True))}, start_time=times[0])
    out = np.empty((len(times), 6))
    out[0] = h.get(STATES)
    for k in range(len(times) - 1):
        h.set(dict(zip(INPUTS, inputs(times[k]), strict=True)))
        h.do_step(times[k], times[k + 1] - times[k])
        out[k + 1] = h.get(STATES)
    assert h.get(["time"])[0] == times[-1]
    return out


CASES = {
    "paper": {},
    "lag-friction-saturation": {"tau_m": 0.08, "b_e": 0.3, "b_p": 0.02, "b_t": 0.1, "V_max": 4.5,
                                "eps0": -0.2, "rho0": 0.1, "eps_dot0": 0.05},
    "unequal-motors": {"M_f": 0.75, "M_b": 0.70, "K_t": 0.14},
}


@pytest.mark.parametrize("case", CASES)
def test_nonlinear_matches_dop853(open_plant, version: int, case: str) -> None:
    """10 s at a 10 ms communication step: within 1e-8 rad of DOP853 (rtol 1e-12)."""
    params = CASES[case]
    p = load_parameter_set("nominal", params).values
    times = np.round(np.arange(0, 1001) * 0.01, 12)
    fmu = run_fmu(open_plant(version), params, times, exciting_inputs)
    ref = zoh_reference(p, times, exciting_inputs)[:, :6]
    assert np.abs(ref[-1, :3]).max() > 0.05, "the test must move the plant"
    assert np.abs(fmu[:, :3] - ref[:, :3]).max() < 1e-8
    assert np.abs(fmu[:, 3:] - ref[:, 3:]).max() < 1e-7


def test_linear_matches_matrix_exponential(open_plant, version: int) -> None:
    """model = 0: within 1e-10 of the matrix-exponential solution of the paper's Eq. (4)/(11)."""
    params = {"model": 0, "rho0": 0.01, "eps_dot0": 0.02}
    p = load_parameter_set("nominal", params).values
    times = np.round(np.arange(0, 1001) * 0.01, 12)

    def inputs(t: float) -> np.ndarray:  # the paper's model has the wind torque only
        return exciting_inputs(t) * np.array([1, 1, 1, 0, 0])

    fmu = run_fmu(open_plant(version), params, times, inputs)
    ref = linear_reference(p, times, inputs)
    assert np.abs(ref[-1, :3]).max() > 0.05
    assert np.abs(fmu - ref).max() < 1e-10


@pytest.mark.parametrize("step", [1e-4, 1e-3, 3.7e-3, 5e-2])
def test_any_communication_step(open_plant, step: float) -> None:
    """Steps smaller than, equal to, not a multiple of and larger than the internal step all
    advance time exactly and agree with the reference."""
    n = int(round(2.0 / step)) if step >= 1e-3 else 2000  # 0.2 s at 0.1 ms keeps it fast
    times = np.round(np.arange(0, n + 1) * step, 12)
    p = load_parameter_set("nominal").values
    fmu = run_fmu(open_plant(2), {}, times, exciting_inputs)
    ref = zoh_reference(p, times, exciting_inputs)[:, :6]
    assert np.abs(fmu[:, :3] - ref[:, :3]).max() < 1e-8


def fmu_jacobian(h, n_in: int = 2) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """Central differences of the Model Exchange derivatives at hover (x = 0, V = u0)."""
    vr_u0 = h.get(["u0"])[0]
    x0 = np.zeros(8)
    u_h = np.array([vr_u0, vr_u0, 0.0, 0.0, 0.0])

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        h.set(dict(zip(INPUTS, u, strict=True)))
        h.fmu.setContinuousStates(np.ascontiguousarray(x).ctypes.data_as(_ptr()), 8)
        dx = np.zeros(8)
        h.fmu.getDerivatives(dx.ctypes.data_as(_ptr()), 8)
        return dx[:6]

    d = 1e-6
    A = np.column_stack([(f(x0 + d * e, u_h) - f(x0 - d * e, u_h)) / (2 * d) for e in np.eye(8)[:6]])
    B = np.column_stack([(f(x0, u_h + d * e) - f(x0, u_h - d * e)) / (2 * d) for e in np.eye(5)[:n_in]])
    return A, B


def _ptr():  # noqa: ANN202
    import ctypes

    return ctypes.POINTER(ctypes.c_double)


def test_jacobian_at_hover_is_the_papers(open_plant) -> None:
    """The nonlinear model linearised at hover gives exactly the paper's A and B (Eq. 4-6) and D."""
    h = open_plant(2, "me")
    h.initialize({"V_f": U0, "V_b": U0})
    h.fmu.enterContinuousTimeMode()
    A, B = fmu_jacobian(h, n_in=3)
    A_p, B_p, D_p = paper_matrices(load_parameter_set("nominal").values)
    assert np.allclose(A, A_p, atol=1e-8)
    assert np.allclose(B[:, :2], B_p, atol=1e-8)
    assert np.allclose(B[:, 2], D_p, atol=1e-8)
    assert abs(A[5, 1]) > 0.5  # the one non-trivial entry of A (-0.638 1/s2) is really there

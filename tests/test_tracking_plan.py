"""The tracking planner against independent references: the contract's equations integrated at
high accuracy, numerical derivatives, closed-form move times, a numerical convolution, the
project's discrete rate limiter; its limits, chunked evaluation and its refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.polynomial import polynomial as npoly
from scipy.integrate import quad, solve_ivp

from heli3dof.blocks.signals import RateLimited, Steps
from heli3dof.controller.flatness import gravity_torque
from heli3dof.controller.profiles import pieces
from heli3dof.controller.tracking import DEFAULT_VOLTAGE_MARGIN, Command, Move, plan
from heli3dof.errors import DesignError
from heli3dof.model import equations
from heli3dof.model.params import load_parameter_set

TS = 1e-3
NOMINAL = load_parameter_set("nominal")
P_NOM = dict(NOMINAL.values)
SMOOTH = [0, 0, 0, 0, 0, 126, -420, 540, -315, 70]  # the smoothstep, written out again here


def _peak_s2() -> float:
    x = np.linspace(0.0, 1.0, 200001)
    return float(np.abs(npoly.polyval(x, npoly.polyder(SMOOTH, 2))).max())


@pytest.fixture(scope="module")
def combined():
    """Elevation up, travel out while it is up, a ramp back, elevation down during the ramp."""
    return plan(NOMINAL, Command.steps([0.5, 9.0], [0.2, 0.05]),
                Command(0.0, (Move(1.0, 1.5), Move(8.0, 0.5, 3.0))), 20.0)


def test_inverse_reproduces_the_plan_through_the_contract_equations(combined):
    """The design plant (equations.py, DOP853 at rtol 1e-12) driven by the plan's voltages from
    the plan's initial state follows the planned angles."""
    def f(t: float, x: np.ndarray) -> np.ndarray:
        v = combined.voltages(np.array([t]))[0]
        return equations.derivatives(np.concatenate([x, [0.0, 0.0]]), np.array([v[0], v[1], 0, 0, 0]),
                                     P_NOM)[:6]

    x0 = combined.state(np.array([0.0]))[0]
    sol = solve_ivp(f, (0.0, 20.0), x0, method="DOP853", rtol=1e-12, atol=1e-13, max_step=0.01,
                    dense_output=True)
    t = np.linspace(0.0, 20.0, 4001)
    err = np.abs(sol.sol(t).T - combined.state(t)).max(axis=0)
    assert err[:3].max() < 1e-8, err
    assert err[3:].max() < 1e-8, err


def test_accelerations_of_the_plan_match_the_equations(combined):
    """equations.accelerations at (x_ref, V) equals the plan's angles differentiated twice
    numerically (central differences, no integration involved; h balances the truncation error
    against the rounding of the angles, ~3e-13 rad)."""
    h = 3e-4
    t = np.linspace(0.3, 14.0, 301)
    x = combined.state(t)
    v = combined.voltages(t)
    num = (combined.state(t + h)[:, :3] - 2 * x[:, :3] + combined.state(t - h)[:, :3]) / h ** 2
    for k in range(t.size):
        acc, _ = equations.accelerations(np.concatenate([x[k], [0, 0]]), np.array([*v[k], 0, 0, 0]), P_NOM)
        np.testing.assert_allclose(acc, num[k], rtol=0, atol=2e-5)


def test_rates_are_the_derivatives_of_the_angles(combined):
    h = 1e-5
    t = np.linspace(0.0, 16.0, 1601)
    x = combined.state(t)
    num = (combined.state(t + h)[:, :3] - combined.state(t - h)[:, :3]) / (2 * h)
    np.testing.assert_allclose(x[:, 3:], num, rtol=0, atol=1e-7)
    assert combined.reference(t).tolist() == x[:, [0, 2]].tolist()


def test_feedforward_is_the_inverse_half_a_sample_ahead(combined):
    t = np.arange(0, 4000) * TS
    np.testing.assert_array_equal(combined.feedforward(t),
                                  combined.voltages(t + TS / 2) - NOMINAL.u0)


def test_feedforward_is_continuous(combined):
    """No jump anywhere, also at the moves' starts and ends: the voltage changes over 1 us by
    less than its largest rate times 1 us (with room)."""
    t = np.arange(0.0, 20.0, 1e-6 * 997)
    v = combined.voltages(t)
    rate = np.abs(np.diff(v, axis=0)).max() / (t[1] - t[0])
    edges = np.array([[m.start, m.start + m.ramp, m.end] for m in combined.moves]).ravel()
    for e in edges:
        dv = np.abs(combined.voltages(np.array([e + 1e-7])) - combined.voltages(np.array([e - 1e-7])))
        assert dv.max() < 2e-7 * max(rate, 1.0), (e, dv)


@pytest.mark.parametrize("pitch_limit, margin", [(0.5, 8.0), (0.3, 4.0), (0.2, 14.0)])
def test_limits_hold_on_a_fine_grid(pitch_limit, margin):
    tr = plan(NOMINAL, Command.steps([0.5, 6.0], [0.3, -0.2]), Command.steps([0.2, 7.0], [2.0, -1.0]), 40.0,
              pitch_limit=pitch_limit, voltage_margin=margin)
    t = np.arange(0.0, 45.0, 2e-4)
    x = tr.state(t)
    v = tr.voltages(t)
    assert np.abs(x[:, 1]).max() <= pitch_limit
    assert np.abs(v).max() <= NOMINAL["V_max"] - margin
    assert x[:, 0].min() >= NOMINAL["eps_min"] + 0.05 and x[:, 0].max() <= NOMINAL["eps_max"] - 0.05
    # as short as the limits allow: one of them is used (almost) fully
    use = max(np.abs(x[:, 1]).max() / pitch_limit, np.abs(v).max() / (NOMINAL["V_max"] - margin))
    assert use > 0.99


def test_travel_move_time_is_the_closed_form():
    """At eps = 0 without friction tan(rho) = -J lam'' / G, so the pitch limit bounds lam'' and
    the blend of a step h is sqrt(peak|s''| h J / (G tan(pitch_limit)))."""
    for h, pl in ((1.0, 0.5), (math.pi, 0.5), (0.3, 0.2)):
        tr = plan(NOMINAL, Command(), Command.steps([1.0], [h]), 30.0, pitch_limit=pl)
        (m,) = tr.moves
        T = math.sqrt(_peak_s2() * h * NOMINAL.J_e / (gravity_torque(P_NOM) * math.tan(pl)))
        assert T <= m.blend <= T * 1.003, (h, pl, m.blend, T)


def test_elevation_move_time_is_the_voltage_limit():
    """A small elevation step at eps = 0: both motors at (J_e eps'' + G) / (2 L_a K_t), so the
    voltage limit bounds eps''; the cos(eps) of the weight changes that by O(h^2) only."""
    h, margin = 0.01, 10.0
    tr = plan(NOMINAL, Command.steps([1.0], [h]), Command(), 10.0, voltage_margin=margin)
    (m,) = tr.moves
    v_lim = NOMINAL["V_max"] - margin
    a = (2 * NOMINAL["L_a"] * NOMINAL["K_t"] * v_lim - gravity_torque(P_NOM)) / NOMINAL.J_e
    T = math.sqrt(_peak_s2() * h / a)
    assert T * 0.999 <= m.blend <= T * 1.004


def test_ramp_is_the_command_delayed_by_half_the_blend():
    tr = plan(NOMINAL, Command(), Command.ramp(1.0, 9.0, 0.4, initial=0.5), 20.0, start=(0.0, 0.5))
    (m,) = tr.moves
    assert m.ramp == 8.0
    t = np.linspace(1.0 + m.blend, 9.0, 500)
    np.testing.assert_allclose(tr.state(t)[:, 2], 0.5 + 0.4 * (t - 1.0 - m.blend / 2), rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.state(t)[:, 5], 0.4, rtol=0, atol=1e-12)
    assert tr.state(np.array([m.end + 1.0]))[0, 2] == pytest.approx(0.5 + 3.2, abs=1e-13)


@pytest.mark.parametrize("ramp, blend", [(0.0, 1.3), (0.4, 1.0), (2.5, 0.7), (1e-7, 1.0)])
def test_blend_shape_is_the_ramp_convolved_with_the_kernel(ramp, blend):
    """pieces() against a numerical convolution of the ramp with s'(t/T)/T (scipy quad)."""
    breaks, coeffs = pieces(ramp, blend)

    def integrand(tau: float, t: float) -> float:
        r = min(max((t - tau) / ramp, 0.0), 1.0) if ramp > 0 else float(t - tau >= 0)
        return float(r * npoly.polyval(tau / blend, npoly.polyder(SMOOTH)) / blend)

    for t in np.linspace(-0.1, ramp + blend + 0.1, 37):
        kinks = [x for x in (t, t - ramp) if 0.0 < x < blend]
        ref = quad(integrand, 0.0, blend, args=(t,), points=kinks or None, epsabs=1e-13, epsrel=1e-12)[0]
        if t < 0:
            val = 0.0
        elif t >= breaks[-1]:
            val = 1.0
        else:
            k = int(np.searchsorted(breaks, t, side="right")) - 1
            val = npoly.polyval(t - breaks[k], coeffs[k])
        assert val == pytest.approx(ref, abs=1e-11), t


def test_chunked_evaluation_is_bitwise_the_whole(combined):
    t = np.arange(0, 21000) * TS
    whole = combined.sample(t)
    for size in (4096, 1000, 7):
        parts = np.vstack([combined.sample(t[i:i + size]) for i in range(0, t.size, size)])
        assert parts.tobytes() == whole.tobytes()


def test_storage_follows_the_moves_not_the_run():
    """200 steps over a day: a few pieces per move, and the last chunk of the day evaluates."""
    times = np.arange(1, 201) * 400.0
    tr = plan(NOMINAL, Command(), Command.steps(times, np.cos(times) * 2.0), 86400.0)
    assert len(tr.moves) == 200
    assert tr._lam.c.shape[1] <= 2 * 200 + 2  # noqa: SLF001 (a step has one piece)
    t = 86400.0 - 4096 * TS + np.arange(4096) * TS
    assert np.all(np.isfinite(tr.sample(t)))
    np.testing.assert_allclose(tr.state(t)[:, 2], 2.0 * math.cos(80000.0), atol=1e-12)


def test_a_move_during_another_superposes_where_there_is_room_else_waits():
    """The documented rule: a move starts at its command time if the sum keeps the limits, else
    when the moves before it are over, whichever ends first. A travel move runs at the pitch
    limit near a quarter and three quarters of its blend: an elevation step around its middle
    fits in; a reversal or a small correction of the travel itself must wait."""
    cross = plan(NOMINAL, Command.steps([3.2], [0.05]), Command.steps([1.0], [1.0]), 20.0)
    assert cross.moves[1].axis == "elevation" and cross.moves[1].start == 3.2
    back = plan(NOMINAL, Command(), Command.steps([1.0, 2.0], [1.0, 0.0]), 20.0)
    small = plan(NOMINAL, Command(), Command.steps([1.0, 2.0], [1.0, 1.01]), 20.0)
    for tr in (back, small):
        assert tr.moves[1].start == tr.moves[0].end
    for tr, final in ((cross, 1.0), (back, 0.0), (small, 1.01)):
        t = np.arange(0.0, 20.0, 1e-3)
        x = tr.state(t)
        assert np.abs(x[:, 1]).max() <= 0.5
        assert np.abs(tr.voltages(t)).max() <= NOMINAL["V_max"] - DEFAULT_VOLTAGE_MARGIN
        assert x[-1, 2] == pytest.approx(final, abs=1e-12)


def test_a_travel_move_during_an_elevation_move_keeps_both_limits():
    tr = plan(NOMINAL, Command.steps([1.0], [0.3]), Command.steps([1.2], [1.0]), 20.0)
    t = np.arange(0.0, 20.0, 1e-3)
    assert np.abs(tr.state(t)[:, 1]).max() <= 0.5
    assert np.abs(tr.voltages(t)).max() <= NOMINAL["V_max"] - DEFAULT_VOLTAGE_MARGIN
    assert tr.moves[1].start >= 1.2


def test_rate_limited_command_matches_the_discrete_rate_limiter():
    cmd = Command.steps([1.0, 2.0, 6.0], [0.5, -0.2, 0.1])
    limited = cmd.rate_limited(0.25)
    t = np.arange(0.0, 12.0, TS)
    discrete = RateLimited(Steps([1.0, 2.0, 6.0], [0.5, -0.2, 0.1]), 0.25, initial=0.0).sample(t)
    np.testing.assert_allclose(limited.value(t), discrete, rtol=0, atol=0.25 * TS + 1e-12)


def test_grid_rounds_the_targets_to_encoder_codes():
    q = 2 * math.pi / 4096
    tr = plan(NOMINAL, Command.steps([1.0], [0.2]), Command(), 5.0, grid=(q, 2 * math.pi / 8192))
    end = tr.state(np.array([4.0]))[0, 0]
    assert end == pytest.approx(round(0.2 / q) * q, abs=1e-15)
    assert tr.command(np.array([4.0]))[0, 0] == 0.2


def test_start_off_the_command_is_reached_by_a_move_at_zero():
    tr = plan(NOMINAL, Command.constant(0.1), Command(), 5.0)
    (m,) = tr.moves
    assert (m.axis, m.start, m.height) == ("elevation", 0.0, pytest.approx(0.1))


@pytest.mark.parametrize("kwargs, words", [
    ({"pitch_limit": 0.0}, "pitch_limit"),
    ({"pitch_limit": -0.1}, "pitch_limit"),
    ({"pitch_limit": 0.56}, "pitch stops"),
    ({"pitch_limit": math.nan}, "pitch_limit"),
    ({"voltage_margin": 24.0}, "voltage_margin"),
    ({"voltage_margin": -1.0}, "voltage_margin"),
    ({"voltage_margin": 20.0}, "no authority"),
    ({"stop_margin": 0.6}, "stop_margin"),
    ({"sample_time": 0.0}, "sample_time"),
    ({"stop_time": -1.0}, "stop_time"),
])
def test_bad_limits_are_refused(kwargs, words):
    args = {"stop_time": 10.0, **kwargs}
    with pytest.raises(DesignError, match=words):
        plan(NOMINAL, Command.steps([1.0], [0.2]), Command(), **args)


def test_targets_beyond_the_stops_are_refused():
    with pytest.raises(DesignError, match=r"elevation target 0\.53 rad \(at 2 s\)"):
        plan(NOMINAL, Command.steps([1.0, 2.0], [0.2, 0.53]), Command(), 10.0)
    with pytest.raises(DesignError, match="elevation target"):
        plan(NOMINAL, Command.constant(-0.6), Command(), 10.0)


def test_a_counterweight_heavier_than_the_body_is_refused():
    with pytest.raises(DesignError, match="heavier than its counterweight"):
        plan(load_parameter_set("quanser-catalog"), Command(), Command(), 10.0)


@pytest.mark.parametrize("make, words", [
    (lambda: Command.steps([2.0, 1.0], [0.1, 0.2]), "strictly increasing"),
    (lambda: Command.steps([1.0], [0.1, 0.2]), "one value per time"),
    (lambda: Command(0.0, (Move(2.0, 0.1), Move(1.0, 0.2))), "non-decreasing"),
    (lambda: Move(-1.0, 0.1), "move time"),
    (lambda: Move(1.0, math.inf), "move target"),
    (lambda: Move(1.0, 0.1, -2.0), "move duration"),
    (lambda: Command.ramp(2.0, 1.0, 0.1), "ramp stop"),
    (lambda: Command().rate_limited(0.0), "rate"),
])
def test_bad_commands_are_refused(make, words):
    with pytest.raises(DesignError, match=words):
        make()

"""A scenario's closed loop: its design (design set and overrides, Q, R, observer) and every
block of the run, wired as a `Loop` for the master (`heli3dof.sim.master`)."""

from __future__ import annotations

import math

import numpy as np

from ..blocks.control import Compensator, DisturbanceObserver, LQServo, Saturation
from ..blocks.controllers import PythonController, StateSpaceController, TrackingServo
from ..blocks.signals import (
    PRBS,
    Chirp,
    Constant,
    Gusts,
    PiecewiseLinear,
    RateLimited,
    Reference,
    Sensor,
    Signal,
    Steps,
    Sum,
)
from ..config.scenario import DISTURBANCE_INPUTS, Scenario, SignalSpec
from ..controller.compensation import compensation_gain
from ..controller.design import Design
from ..controller.observer import disturbance_observer
from ..controller.servo import lq_servo
from ..controller.tracking import Command, Trajectory, plan
from ..controller.tracking_servo import TrackingServoDesign
from ..errors import ConfigError, DesignError
from ..model.linear import linear_model
from ..model.params import ParameterSet
from ..sim.loop import Loop, n_samples
from ..sim.metrics import MetricsSpec, reference_spec


def signal(spec: SignalSpec, stop_time: float, plant: ParameterSet | None = None) -> Signal:
    """The block of a signal spec; a clay mass needs the plant's g and L_a."""
    s: Signal
    if spec.type == "constant":
        s = Constant(spec.value)
    elif spec.type == "steps":
        s = Steps(spec.times, spec.values, spec.initial)
    elif spec.type == "step":
        s = Steps([spec.time], [spec.value])
    elif spec.type == "ramp":  # without a stop it rises to the end of the run
        stop = spec.stop if math.isfinite(spec.stop) else max(stop_time, spec.start + 1.0)
        end = spec.initial + spec.slope * (stop - spec.start)
        s = PiecewiseLinear([spec.start, stop], [spec.initial, end])
    elif spec.type == "chirp":
        s = Chirp(spec.amplitude, spec.f0, spec.f1, spec.duration, spec.start)
    elif spec.type == "prbs":
        s = PRBS(spec.amplitude, spec.bit_time, spec.duration, spec.start, seed=spec.seed)
    elif spec.type == "gust":
        s = Gusts(spec.amplitude, spec.duration, spec.rate, stop_time, seed=spec.seed, mean=spec.mean)
    elif spec.type == "clay":
        if plant is None:
            raise ValueError("a clay mass needs the plant parameter set")
        s = Steps([spec.time], [spec.mass * plant["g"] * plant["L_a"]])
    else:
        raise ValueError(f"unknown signal type {spec.type!r}")
    if spec.rate_limit is not None:
        s = RateLimited(s, spec.rate_limit)
    return s


def scenario_design(scenario: Scenario) -> Design:
    """The scenario's design: its design set (with overrides), Q, R, sample time, method and
    observer (designed even when `observer.enabled = false`, for reports). For the tracking
    servo these are the gains of its deviation servo and observer (`tracking_servo`)."""
    c, o = scenario.controller, scenario.observer
    try:
        model = linear_model(c.design_parameters, allow_negative_hover=c.allow_negative_hover)
        servo = lq_servo(model, Q=np.array(c.Q), R=np.array(c.R), sample_time=c.sample_time, method=c.method)
        observer = disturbance_observer(
            model, sample_time=c.sample_time, method=o.method, poles=o.poles,
            process_noise=o.process_noise, measurement_noise=o.measurement_noise)
    except DesignError as exc:
        raise DesignError(f"{scenario.file or scenario.name}: {exc}") from None
    return Design(model, servo, observer, compensation=scenario.compensation if o.enabled else "off",
                  observer_enabled=o.enabled, derivative_time_constant=c.derivative_time_constant,
                  source=str(scenario.file or scenario.name))


def build_loop(scenario: Scenario) -> Loop:
    """Design the controller from the design set and build every block of the run."""
    c = scenario.controller
    d = scenario_design(scenario)
    model = d.model
    plant = scenario.plant.parameters
    observer = None
    if scenario.observer.enabled:  # its prior: hover, or the plant's initial state
        prior = (np.array([plant[k] for k in ("eps0", "rho0", "lambda0", "eps_dot0", "rho_dot0",
                                              "lambda_dot0")] + [0.0])
                 if scenario.observer.start_at_plant_state else None)
        observer = DisturbanceObserver(d.observer, prior)
    s = scenario.sensor
    disturbances: dict[str, Signal] = {}
    for channel in DISTURBANCE_INPUTS:
        parts = [signal(d.signal, scenario.stop_time, plant)
                 for d in scenario.disturbances if d.input == channel]
        if parts:
            disturbances[channel] = parts[0] if len(parts) == 1 else Sum(parts)
    excitation: dict[str, Signal] = {}
    for motor in ("V_f", "V_b"):  # a "both" entry gives each motor a block of its own
        parts = [signal(e.signal, scenario.stop_time)
                 for e in scenario.excitations if e.input in (motor, "both")]
        if parts:
            excitation[motor] = parts[0] if len(parts) == 1 else Sum(parts)
    return Loop(
        sample_time=c.sample_time, stop_time=scenario.stop_time, u0=model.u0,
        controller=controller_block(scenario, d),
        observer=observer, compensator=Compensator(model, scenario.compensation),
        saturation=Saturation(plant["V_max"]),
        sensor=Sensor(s.counts if s.quantise else None, noise_std=s.noise_std, seed=s.seed),
        reference=reference(scenario),
        disturbances=disturbances, excitation=excitation, max_angle=scenario.max_angle,
        max_rate=scenario.max_rate, integrator_hold_below=_hold_below(scenario),
        motors_off_at=c.motors_off_at, stops=plant_stops(plant), delay_samples=c.delay_samples)


def reference(scenario: Scenario) -> Reference:
    """The scenario's reference commands (elevation, travel)."""
    stop = scenario.stop_time
    return Reference(signal(scenario.elevation, stop), signal(scenario.travel, stop))


def scenario_metrics_spec(scenario: Scenario) -> MetricsSpec:
    """What the scenario's figures measure against (its run's `metrics_spec`, without designing)."""
    ts = scenario.controller.sample_time
    t_stop = (n_samples(scenario.stop_time, ts) - 1) * ts
    return reference_spec(reference(scenario), t_stop, plant_stops(scenario.plant.parameters))


def plant_stops(plant: ParameterSet) -> tuple[float, float, float, float]:
    """The stop angles of a plant set (rad: eps_min, eps_max, rho_min, rho_max), for the figures."""
    lo_e, hi_e, lo_p, hi_p = (float(plant[name]) for name in ("eps_min", "eps_max", "rho_min", "rho_max"))
    return lo_e, hi_e, lo_p, hi_p


def controller_block(scenario: Scenario,
                     d: Design) -> LQServo | StateSpaceController | PythonController | TrackingServo:
    """The scenario's controller: the LQ servo of the design, the state space, or the Python
    object (the one given to the API, or a new instance of `controller.entry` with its `args`:
    this imports and runs the user's code)."""
    c = scenario.controller
    if c.type == "state-space":
        assert c.linear is not None
        return StateSpaceController(c.linear)
    if c.type == "tracking":
        gain = compensation_gain(d.model, d.compensation)
        design = TrackingServoDesign(d.servo, d.observer, gain, d.model.u0, d.model.V_max)
        return TrackingServo(design, tracking_plan(scenario))
    if c.type == "python":
        from ..errors import Heli3DoFError
        from .entry import build_instance

        where = scenario.file or scenario.name
        obj = c.instance if c.instance is not None else build_instance(c.entry, c.args, where)
        try:
            return PythonController(obj, c.describe())
        except Heli3DoFError as exc:
            raise ConfigError(where, "controller.entry", c.entry or type(obj).__name__, str(exc)) from None
    return LQServo(d.servo, derivative_time_constant=c.derivative_time_constant)


def command(spec: SignalSpec, stop_time: float) -> Command:
    """A reference signal as the planner's command (a ramp without a stop ends with the run)."""
    if spec.type == "constant":
        cmd = Command.constant(spec.value)
    elif spec.type == "steps":
        cmd = Command.steps(spec.times, spec.values, spec.initial)
    else:
        stop = spec.stop if math.isfinite(spec.stop) else max(stop_time, spec.start + 1.0)
        cmd = Command.ramp(spec.start, stop, spec.slope, spec.initial)
    return cmd.rate_limited(spec.rate_limit) if spec.rate_limit is not None else cmd


def tracking_plan(scenario: Scenario) -> Trajectory:
    """The tracking servo's trajectory for the scenario's references, on its design set, within
    its limits; targets on encoder codes when the encoders quantise (`tracking.plan`)."""
    c, s = scenario.controller, scenario.sensor
    grid = (2.0 * math.pi / s.counts[0], 2.0 * math.pi / s.counts[2]) if s.quantise else None
    try:
        return plan(c.design_parameters, command(scenario.elevation, scenario.stop_time),
                    command(scenario.travel, scenario.stop_time), scenario.stop_time,
                    pitch_limit=c.pitch_limit, voltage_margin=c.voltage_margin, stop_margin=c.stop_margin,
                    sample_time=c.sample_time, grid=grid)
    except DesignError as exc:
        raise DesignError(f"{scenario.file or scenario.name}: the tracking servo's plan: {exc}") from None


def _hold_below(scenario: Scenario) -> float:
    """The measured elevation (rad) at or below which the integrators hold: the design set's lower
    stop plus one encoder count (the reading of an arm resting on it), or -inf."""
    c = scenario.controller
    if not c.hold_integrators_on_stop:
        return -math.inf
    s = scenario.sensor
    count = 2.0 * math.pi / s.counts[0] if s.quantise else 0.0
    return float(c.design_parameters["eps_min"]) + count

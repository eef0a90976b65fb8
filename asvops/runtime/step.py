"""One control cycle as a pure function (DESIGN "One control cycle"):

    step(params, state, inputs, t) → (state, output)

inputs are the measurements that arrived since the last tick, with their arrival times; t is the tick time.
Inside: gate fixes on quality → estimator → reference p_d(t) → adaptive controller (20), (19) → allocation
(24)-(25) → thrust per thruster. Nothing in here reads a clock, a port or a global, so the same code runs the
loop on the water, ``asvops sim`` faster than real time, and ``replay log --rerun`` bit for bit.

Safety lives here too, so a replay reproduces it: whenever the inputs cannot be trusted (no estimate yet, a
position or heading older than the profile's limits) every thruster gets zero and adaptation is frozen, with
the reason in the output; leaving the geofence or passing the time limit aborts the run, and so does a
tracking error beyond the mission's abort limits (:mod:`asvops.runtime.alarms`, which also warns).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from asvops.core.allocation import AllocationResult, Allocator
from asvops.core.control import ControllerParams, ControllerState, ControlOutput, control_step, initial_state
from asvops.core.estimation import EstimatorParams, StateEstimate, UpdateResult
from asvops.core.model import wrap_angle
from asvops.core.trajectory import Phase, Reference, ReferenceSample
from asvops.runtime.alarms import NO_ALARMS, AlarmLimits, AlarmState, after_hold, check_alarms

_EMPTY: tuple = ()
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


# The records of a cycle, here and in core (an estimate, a reference sample, the control output, an allocation),
# are frozen msgspec Structs rather than frozen dataclasses: a frozen dataclass sets each field through
# object.__setattr__, so building the twelve fields of a StepOutput took 1.3 µs against 0.14 µs, and a cycle
# builds about ten records. gc=False: they hold numbers, strings, arrays and each other, never a cycle, so the
# collector has nothing to find in them.
class Fix(msgspec.Struct, frozen=True, gc=False):
    """A position measurement as the step sees it: arrival time, NED metres in the mission frame, quality, and
    the receiver's own standard deviations north and east (m, from GST) where it sends them."""

    t: float
    north: float
    east: float
    quality: int = 1
    satellites: int | None = None
    hdop: float | None = None
    sigma_north: float | None = None
    sigma_east: float | None = None


class HeadingFix(msgspec.Struct, frozen=True, gc=False):
    """A heading measurement: arrival time and ψ in radians in the mission frame."""

    t: float
    psi: float


class Inputs(msgspec.Struct, frozen=True, gc=False):
    """What arrived since the last tick, in arrival order within each kind."""

    fixes: tuple[Fix, ...] = _EMPTY
    headings: tuple[HeadingFix, ...] = _EMPTY
    hold: str | None = None  # a reason from outside the step to zero thrust (loop overruns, a motor fault)
    manual: tuple[float, float, float] | None = None  # the operator's τ_net (body frame: N, N, N·m), joystick


@dataclass(frozen=True)
class FixRequirements:
    """What makes a GPS fix usable (the profile's [safety])."""

    min_quality: int = 1
    min_satellites: int = 0
    max_hdop: float = math.inf

    def problem(self, fix: Fix) -> str | None:
        if fix.quality < self.min_quality:
            return f"fix quality {fix.quality} < {self.min_quality}"
        if fix.satellites is not None and fix.satellites < self.min_satellites:
            return f"{fix.satellites} satellites < {self.min_satellites}"
        if fix.hdop is not None and fix.hdop > self.max_hdop:
            return f"HDOP {fix.hdop:g} > {self.max_hdop:g}"
        return None


@dataclass(frozen=True, eq=False)
class StepParams:
    """Everything constant over a run (or until a re-plan)."""

    controller: ControllerParams
    reference: Reference
    allocator: Allocator  # the solver; its warm start is passed explicitly from StepState, so it holds no state
    estimator: EstimatorParams
    t_start: float  # tick time at which the reference's t = 0
    sigma_pos_m: float = 1.0  # a fix's σ per axis without the receiver's own: this × its HDOP (× 1 without one)
    requirements: FixRequirements = FixRequirements()
    max_position_age_s: float = 3.0
    max_heading_age_s: float = 1.0
    max_frozen_heading_s: float = math.inf  # the same heading, to the last bit, for longer: the compass is stuck
    geofence_radius_m: float = math.inf
    time_limit_s: float = math.inf
    freeze_when_unattainable: bool = True
    unattainable_residual: float = 1e-6  # N: above this the demand was not met, so d̂ must not learn from it
    alarms: AlarmLimits = AlarmLimits()


class StepState(msgspec.Struct, frozen=True, eq=False, gc=False):
    """What the step remembers between ticks."""

    estimator: Any  # the estimator's own state (params.estimator.initial_state())
    controller: ControllerState
    tau: np.ndarray  # last allocation: the next one's warm start
    t_prev: float | None = None
    hold: str | None = "waiting for the first position and heading"  # why thrust is zero, or None
    last_fix_problem: str | None = None
    heading_run: tuple[float, float, float, int] | None = None  # identical readings: ψ, first, last, count
    alarms: AlarmState = NO_ALARMS


class StepOutput(msgspec.Struct, frozen=True, eq=False, gc=False):
    """One tick's results. ``tau`` is what goes to the thrusters (zeros whenever ``hold`` or ``abort``)."""

    t: float
    tau: np.ndarray
    estimate: StateEstimate | None
    reference: ReferenceSample
    phase: Phase
    control: ControlOutput | None
    allocation: AllocationResult | None
    hold: str | None
    abort: str | None
    events: tuple[tuple[str, str], ...]  # (level, text): holds starting and ending, rejected fixes, aborts
    fixes_rejected: int
    adapted: bool


FROZEN_MIN_READINGS = 10  # a slow compass repeating itself a few times by chance is not frozen
_NUMBER = re.compile(r"\d+(\.\d*)?")


def _kind(hold: str | None) -> str | None:
    """A hold reason without its numbers: "position is 3.2 s old" and "… 3.3 s old" are one hold."""
    return None if hold is None else _NUMBER.sub("#", hold)


def initial_step_state(params: StepParams, d_hat0: np.ndarray) -> StepState:
    """The state before the first tick: no measurements, d̂ = ``d_hat0``."""
    return StepState(estimator=params.estimator.initial_state(), controller=initial_state(params.controller, d_hat0),
                     tau=np.zeros(params.allocator.n))


def step(params: StepParams, state: StepState, inputs: Inputs, t: float) -> tuple[StepState, StepOutput]:
    """One control cycle at tick time ``t`` (see the module docstring)."""
    ep = params.estimator
    est = state.estimator
    events: list[tuple[str, str]] = []
    rejected = 0
    fix_problem = state.last_fix_problem

    for fix in inputs.fixes:
        problem = params.requirements.problem(fix)
        if problem is None and not (math.isfinite(fix.north) and math.isfinite(fix.east)):
            problem = "non-finite position"
        if problem is None:
            sn, se = fix.sigma_north, fix.sigma_east
            if sn is None or se is None:  # the receiver gave no accuracy of its own: the profile's σ × HDOP
                sn = se = params.sigma_pos_m * (fix.hdop if fix.hdop is not None and fix.hdop > 0 else 1.0)
            est, result = ep.update_position(est, fix.t, fix.north, fix.east, sn, se)
            if result is UpdateResult.REJECTED:
                problem = "position jump rejected by the innovation gate"
            elif result is UpdateResult.RESET:
                events.append(("warning", "position estimate reset after repeated gate rejections"))
        if problem is not None:
            rejected += 1
            if problem != fix_problem:
                events.append(("warning", f"GPS fix rejected: {problem}"))
        elif fix_problem is not None:
            events.append(("info", f"GPS fixes accepted again (were rejected: {fix_problem})"))
        fix_problem = problem
    run = state.heading_run
    for h in inputs.headings:
        if math.isfinite(h.psi):
            est, _ = ep.update_heading(est, h.t, h.psi)
            run = (run[0], run[1], h.t, run[3] + 1) if run is not None and run[0] == h.psi else (h.psi, h.t, h.t, 1)

    est, estimate = ep.estimate(est, t)
    tr = t - params.t_start
    reference = params.reference.sample(tr)
    phase = params.reference.phase(tr)

    hold: str | None = None
    abort: str | None = None
    if estimate is None:
        hold = "waiting for the first position and heading"
    elif estimate.position_age > params.max_position_age_s:
        why = f"; last fix: {fix_problem}" if fix_problem else ""
        hold = f"position is {estimate.position_age:.1f} s old (limit {params.max_position_age_s:g} s){why}"
    elif estimate.heading_age > params.max_heading_age_s:
        hold = f"heading is {estimate.heading_age:.1f} s old (limit {params.max_heading_age_s:g} s)"
    elif run is not None and run[2] - run[1] > params.max_frozen_heading_s and run[3] >= FROZEN_MIN_READINGS:
        # a real compass jitters in its last digit; one that repeats itself exactly has stopped measuring
        hold = (f"compass frozen: {math.degrees(run[0]) % 360:.1f}° unchanged for {run[2] - run[1]:.1f} s "
                f"(limit {params.max_frozen_heading_s:g} s)")
    if hold is None and inputs.hold is not None:
        hold = inputs.hold
    if estimate is not None:
        px, py, ppsi = estimate.p.tolist()
    if estimate is not None and math.hypot(px, py) > params.geofence_radius_m:
        abort = (f"left the geofence: {math.hypot(px, py):.1f} m from the origin "
                 f"(limit {params.geofence_radius_m:g} m)")
    elif tr > params.time_limit_s:
        abort = f"mission time limit of {params.time_limit_s:g} s exceeded"

    dt = 0.0 if state.t_prev is None else max(0.0, t - state.t_prev)
    control = allocation = None
    ctrl_state = state.controller
    tau_prev = state.tau
    adapted = False
    if estimate is not None:
        # compute the allocation even when holding: the record shows what the loop would have done
        frozen = hold is not None or abort is not None
        if inputs.manual is None:
            ctrl_state, control = control_step(params.controller, state.controller, estimate.p, estimate.nu,
                                               reference, dt, freeze=frozen)
        else:  # joystick: the operator's demand replaces the tracking law; d̂ is kept as it is
            control = ControlOutput(np.array(inputs.manual, dtype=np.float64), _ZERO3, _ZERO3, _ZERO3,
                                    state.controller.d_hat, False)
        allocation = params.allocator.solve(control.tau_net, tau0=state.tau)
        if (params.freeze_when_unattainable and not frozen and control.adapted
                and allocation.residual > params.unattainable_residual):
            ctrl_state = state.controller  # the demand was not met: do not learn from this cycle
        adapted = ctrl_state is not state.controller
        tau_prev = allocation.tau
    alarms = state.alarms
    if hold is None and state.hold is not None and state.t_prev is not None:
        alarms = after_hold(alarms, t)  # thrust resumes: what drifted meanwhile is not a tracking failure
    if estimate is not None and hold is None and abort is None and allocation is not None and inputs.manual is None:
        xd, yd, psid = reference.p_d.tolist()
        alarms, alarm_events, abort = check_alarms(params.alarms, alarms, t, tr, math.hypot(px - xd, py - yd),
                                                   abs(wrap_angle(ppsi - psid)),
                                                   allocation.residual > params.unattainable_residual)
        events.extend(alarm_events)
    if hold is not None or abort is not None or allocation is None:
        tau = np.zeros(params.allocator.n)
    else:
        tau = allocation.tau

    if hold != state.hold and _kind(hold) != _kind(state.hold):  # a new reason, not the same with a larger age
        if hold is not None:
            events.append(("warning", f"thrust zeroed: {hold}"))
        elif state.hold is not None:
            events.append(("info", f"inputs good again, thrust resumed (was: {state.hold})"))
    if abort is not None:
        events.append(("error", f"abort: {abort}"))

    est = ep.thrust(est, t, tau)  # what the thrusters get from now on, for an observer that models them
    new_state = StepState(est, ctrl_state, tau_prev, t, hold, fix_problem, run, alarms)
    return new_state, StepOutput(t, tau, estimate, reference, phase, control, allocation, hold, abort,
                                 tuple(events), rejected, adapted)

"""From a profile and a mission to the core's parameter objects: the one place that knows both sides.

:func:`build_run` is the one way a run is set up, whether it runs on the water (``run mission``), in
simulation (``sim``) or again from a recording (``replay log --rerun``): it plans the reference from the start
pose and returns the step's parameters and its initial state. :func:`replan` is the one re-plan after a
thruster loss. Each caller keeps only what differs: where the start pose and the frame come from.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace

import msgspec
import numpy as np

from asvops.core.allocation import Allocator
from asvops.core.control import ControllerParams
from asvops.core.estimation import EstimatorParams, KalmanParams, LowPassParams
from asvops.core.observer import ModelObserverParams
from asvops.core.thrusters import positively_spans
from asvops.core.trajectory import Reference, VesselLimits, Waypoint, plan_reference
from asvops.errors import AsvopsError, InputError
from asvops.profiles import Mission, Profile
from asvops.runtime.alarms import AlarmLimits
from asvops.runtime.step import FixRequirements, StepParams, StepState, initial_step_state


def vessel_limits(profile: Profile, tau_max: np.ndarray | None = None) -> VesselLimits:
    """What the planner needs: M, d̄, B, τ_max (optionally reduced, e.g. with a thruster lost) and s."""
    return VesselLimits(profile.body, profile.drag_bound, profile.B,
                        profile.tau_max if tau_max is None else tau_max, profile.safety_factor)


def controller_params(profile: Profile) -> ControllerParams:
    g = profile.gains
    return ControllerParams(profile.body, g.kp, g.k, g.gamma, profile.drag_bound)


def estimator_params(profile: Profile) -> EstimatorParams:
    e = profile.estimation
    if e.method == "lowpass":
        return LowPassParams(cutoff_hz=e.lowpass_cutoff_hz)
    kwargs = {} if e.gate else {"gate_pos": None, "gate_psi": None}
    if e.method == "model":
        return ModelObserverParams(profile.body, profile.drag, profile.B, profile.tau_max, e.thruster_lag_s,
                                   sigma_pos=e.sigma_pos_m, sigma_psi=math.radians(e.sigma_heading_deg),
                                   q_accel=e.q_accel, q_yaw=e.q_yaw, q_bias_force=e.q_bias_force,
                                   q_bias_moment=e.q_bias_moment, **kwargs)
    return KalmanParams(sigma_pos=e.sigma_pos_m, sigma_psi=math.radians(e.sigma_heading_deg), q_pos=e.q_pos,
                        q_psi=e.q_heading, **kwargs)


def plan_mission(profile: Profile, waypoints_ned: np.ndarray, holds: list[float], start_pose: np.ndarray,
                 method: str = "feasible", tau_max: np.ndarray | None = None) -> Reference:
    """The multi-leg reference from ``start_pose`` (the measured pose, Remark 4.9) through the waypoints."""
    wps = [Waypoint(row, hold) for row, hold in zip(waypoints_ned, holds)]
    return plan_reference(vessel_limits(profile, tau_max), np.asarray(start_pose, float), wps, method)


def make_allocator(profile: Profile, method: str = "active_set", tau_max: np.ndarray | None = None) -> Allocator:
    """The profile's allocator: (24) with its row weights (ones: the paper's unweighted problem); ``tau_max``
    replaces the profile's bounds (0 for a thruster that is lost)."""
    w = profile.gains.allocation_weights
    return Allocator(profile.B, 0.0, profile.tau_max if tau_max is None else tau_max, method=method,
                     weights=None if np.all(w == 1.0) else w)


def make_allocator_aside(profile: Profile) -> Callable[[], Allocator]:
    """:func:`make_allocator` of ``profile`` on a thread started now; the function returned waits for it and gives
    the allocator (or raises what building it raised). The CLI starts it while the mock vessel starts, which
    the loop would otherwise wait out idle: loading the compiled kernels takes a quarter to half a second (a
    first run after an install compiles them, which takes a while)."""
    box: list = []

    def build() -> None:
        try:
            box.append(make_allocator(profile))
        except BaseException as exc:  # handed to whoever waits: the pre-flight reports it as before
            box.append(exc)

    thread = threading.Thread(target=build, name="allocator", daemon=True)
    thread.start()

    def result() -> Allocator:
        thread.join()
        if isinstance(box[0], BaseException):
            raise box[0]
        return box[0]

    return result


def reduced_tau_max(profile: Profile, disabled: Iterable[int]) -> np.ndarray:
    """τ_max with the ``disabled`` thrusters' bounds at 0."""
    tau_max = np.array(profile.tau_max, dtype=float)
    tau_max[list(disabled)] = 0.0
    return tau_max


def remaining_mission(phase_kind: str, phase_index: int, phase_t_end: float, tr: float,
                      holds: Sequence[float]) -> tuple[int, list[float]]:
    """What is left of a mission at reference time ``tr`` in phase (kind, index): the first waypoint still to
    reach or hold, and the holds from there (the current hold shortened by the time already held)."""
    holds = [float(h) for h in holds[phase_index:]]
    if phase_kind == "hold":
        holds[0] = max(0.0, float(phase_t_end) - tr)
    return phase_index, holds


def step_params(profile: Profile, mission: Mission, reference: Reference, t_start: float, *,
                allocator: Allocator | None = None) -> StepParams:
    """The step's parameters for a run of ``mission`` with ``profile``."""
    s = profile.safety
    return StepParams(
        controller=controller_params(profile),
        reference=reference,
        allocator=allocator or make_allocator(profile),
        estimator=estimator_params(profile),
        t_start=t_start,
        sigma_pos_m=profile.estimation.sigma_pos_m,
        requirements=FixRequirements(s.min_fix_quality, s.min_satellites, s.max_hdop),
        max_position_age_s=s.max_position_age_s,
        max_heading_age_s=s.max_heading_age_s,
        max_frozen_heading_s=s.max_frozen_heading_s,
        geofence_radius_m=mission.geofence_radius_m,
        time_limit_s=mission.time_limit_s,
        alarms=alarm_limits(mission),
    )


def alarm_limits(mission: Mission) -> AlarmLimits:
    """The mission's tracking and thrust-limit alarm limits, in the step's units."""
    return AlarmLimits(warn_m=mission.warn_error_m, abort_m=mission.abort_error_m,
                       warn_rad=math.radians(mission.warn_error_deg), abort_rad=math.radians(mission.abort_error_deg),
                       saturation_s=mission.saturation_warn_s)


STATION_KEEPING_S = 1e9  # the hold of a station-keeping reference: until the run is stopped


def station_keeping(profile: Profile, params: StepParams, pose: np.ndarray, t_start: float, *,
                    method: str = "feasible") -> StepParams:
    """The step's parameters holding ``pose`` from ``t_start`` on with the tracking controller (station
    keeping, as DP's), with the thrusters the allocation has now and no time limit."""
    pose = np.asarray(pose, dtype=np.float64)
    reference = plan_mission(profile, pose[None, :], [STATION_KEEPING_S], pose, method,
                             tau_max=params.allocator.tau_max)
    return replace(params, reference=reference, t_start=t_start, time_limit_s=math.inf)


def initial_d_hat(profile: Profile, spec: str | np.ndarray = "profile") -> np.ndarray:
    """d̂(0): ``"profile"`` (the profile's drag, clipped to d̄), ``"zero"``, or ten numbers."""
    if isinstance(spec, str):
        if spec == "profile":
            return np.minimum(profile.drag, profile.drag_bound)
        if spec == "zero":
            return np.zeros(10)
        raise InputError(f"d_hat0: expected 'profile', 'zero' or ten numbers, got {spec!r}")
    return np.asarray(spec, dtype=np.float64)


def _capability(profile: Profile, lost: Iterable[int]) -> np.ndarray | None:
    """τ_max without the ``lost`` thrusters (None: none lost), checked against Assumption 4."""
    lost = sorted(set(lost))
    if not lost:
        return None
    tau_max = reduced_tau_max(profile, lost)
    if not positively_spans(profile.B, tau_max):
        names = ", ".join(profile.thrusters[i].name for i in lost)
        left = ", ".join(t.name for i, t in enumerate(profile.thrusters) if i not in lost) or "none"
        raise AsvopsError(f"without {names} the thrusters left ({left}) no longer positively span R³ "
                          "(Assumption 4): some net force or moment could not be produced")
    return tau_max


def build_run(profile: Profile, mission: Mission, start_pose: np.ndarray, *, waypoints_ned: np.ndarray | None = None,
              holds: Sequence[float] | None = None, t_start: float = 0.0, method: str = "feasible",
              allocator_method: str = "active_set", disabled: Iterable[int] = (),
              d_hat0: str | np.ndarray = "profile", allocator: Allocator | None = None
              ) -> tuple[StepParams, StepState]:
    """The step's parameters and initial state for a run of ``mission`` with ``profile``.

    The reference is planned (§6, (26)-(33)) from ``start_pose`` (the measured pose, Remark 4.9) through
    ``waypoints_ned`` (default: the mission's in its own frame) with ``holds`` (default: the mission's), with
    the ``disabled`` thrusters' bounds at 0 in the planner and the allocator; d̂(0) is ``d_hat0`` (see
    :func:`initial_d_hat`). ``allocator`` is an already built (and warmed) allocator to use as is.

    Raises:
        AsvopsError: the thrusters left do not positively span R³, or the plan is infeasible.
        InputError: a malformed ``d_hat0``.
    """
    tau_max = _capability(profile, disabled)
    waypoints = mission.waypoints_ned() if waypoints_ned is None else waypoints_ned
    holds = [float(w.hold_s) for w in mission.waypoints] if holds is None else [float(h) for h in holds]
    reference = plan_mission(profile, waypoints, holds, start_pose, method, tau_max=tau_max)
    if allocator is None:
        allocator = make_allocator(profile, allocator_method, tau_max=tau_max)
    params = step_params(profile, mission, reference, t_start, allocator=allocator)
    return params, initial_step_state(params, initial_d_hat(profile, d_hat0))


def replan(profile: Profile, params: StepParams, state: StepState, *, waypoints_ned: np.ndarray,
           holds: Sequence[float], start_pose: np.ndarray, t_start: float, time_limit_s: float,
           lost: Iterable[int], method: str = "feasible", allocator_method: str = "active_set"
           ) -> tuple[StepParams, StepState]:
    """The step's parameters and state after a thruster loss, as dynamic positioning handles it: the ``lost``
    thrusters get τ_max = 0 in a new allocator, what is left of the mission (``waypoints_ned`` with ``holds``)
    is planned from ``start_pose`` with that capability, the plan starts at ``t_start`` with ``time_limit_s``
    left, and the warm-start τ is clipped to the new bounds.

    Raises:
        AsvopsError: the thrusters left do not positively span R³ (Assumption 4), or the plan is infeasible.
    """
    tau_max = _capability(profile, lost)
    try:
        reference = plan_mission(profile, waypoints_ned, [float(h) for h in holds], start_pose, method,
                                 tau_max=tau_max)
    except AsvopsError as exc:
        names = ", ".join(profile.thrusters[i].name for i in sorted(set(lost)))
        raise AsvopsError(f"the rest of the mission cannot be planned without {names}: {exc}") from None
    params = replace(params, reference=reference, t_start=t_start, time_limit_s=time_limit_s,
                     allocator=make_allocator(profile, allocator_method, tau_max=tau_max))
    if tau_max is not None:
        state = msgspec.structs.replace(state, tau=np.minimum(state.tau, tau_max))
    return params, state

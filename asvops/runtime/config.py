"""From a profile and a mission to the core's parameter objects: the one place that knows both sides."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from asvops.core.allocation import Allocator
from asvops.core.control import ControllerParams
from asvops.core.estimation import KalmanParams, LowPassParams
from asvops.core.trajectory import Reference, VesselLimits, Waypoint, plan_reference
from asvops.profiles import Mission, Profile
from asvops.runtime.step import FixRequirements, StepParams


def vessel_limits(profile: Profile, tau_max: np.ndarray | None = None) -> VesselLimits:
    """What the planner needs: M, d̄, B, τ_max (optionally reduced, e.g. with a thruster lost) and s."""
    return VesselLimits(profile.body, profile.drag_bound, profile.B,
                        profile.tau_max if tau_max is None else tau_max, profile.safety_factor)


def controller_params(profile: Profile) -> ControllerParams:
    g = profile.gains
    return ControllerParams(profile.body, g.kp, g.k, g.gamma, profile.drag_bound)


def estimator_params(profile: Profile) -> KalmanParams | LowPassParams:
    e = profile.estimation
    if e.method == "lowpass":
        return LowPassParams(cutoff_hz=e.lowpass_cutoff_hz)
    kwargs = {} if e.gate else {"gate_pos": None, "gate_psi": None}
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
        requirements=FixRequirements(s.min_fix_quality, s.min_satellites, s.max_hdop),
        max_position_age_s=s.max_position_age_s,
        max_heading_age_s=s.max_heading_age_s,
        max_frozen_heading_s=s.max_frozen_heading_s,
        geofence_radius_m=mission.geofence_radius_m,
        time_limit_s=mission.time_limit_s,
    )

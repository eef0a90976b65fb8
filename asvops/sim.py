"""Closed-loop simulation, much faster than real time: the truth plant driven by the loop's own step function.

Each control period: sample the truth (with optional GPS and compass noise, at their own rates) → the pure
step (estimator → reference → controller → allocator) → hold the thrust command over the period while the
plant integrates (RK4, thruster lag, current, wind). No I/O: the caller decides what to print or write.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from asvops.core.model import RigidBody, wrap_angle
from asvops.core.plant import PlantParams, initial_state
from asvops.core.plant import step as plant_step
from asvops.errors import InputError
from asvops.profiles import Mission, Profile
from asvops.runtime.config import build_run
from asvops.runtime.step import Fix, HeadingFix, Inputs, step
from asvops.runtime.summary import tracking_errors


@dataclass(frozen=True)
class SimOptions:
    """What differs from the profile's model: the truth, the environment, the sensors."""

    method: str = "feasible"  # trajectory planner: "feasible" or "paper"
    rate_hz: float | None = None  # control loop rate; None: the profile's
    gps_rate_hz: float | None = None  # None: every control cycle
    compass_rate_hz: float | None = None
    gps_noise_m: float = 0.0  # RMS per axis
    gps_noise_tau_s: float = 0.0  # correlation time of the GPS error (first-order Gauss-Markov); 0: white
    compass_noise_deg: float = 0.0
    current_ned: tuple[float, float] = (0.0, 0.0)
    wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    truth_drag: np.ndarray | None = None  # None: the profile's drag
    truth_mass_scale: float = 1.0
    thruster_lag_s: float = 0.0
    d_hat0: str | np.ndarray = "profile"  # "profile" (its drag), "zero", or ten numbers
    extra_time_s: float = 0.0  # run on after the reference's last hold
    seed: int = 0
    allocator_method: str = "active_set"


@dataclass(frozen=True, eq=False)
class SimResult:
    """Per-cycle arrays (row k at time t[k]) and the run's summary."""

    t: np.ndarray
    pose: np.ndarray  # truth (n, 3)
    pose_d: np.ndarray  # reference (n, 3)
    estimate: np.ndarray  # estimated pose (n, 3), NaN before the first estimate
    tau_net: np.ndarray  # (n, 3) demanded
    achieved: np.ndarray  # (n, 3) B τ
    tau: np.ndarray  # (n, N) commanded
    residual: np.ndarray
    saturated: np.ndarray  # (n,) any thruster at its bound
    solve_time_s: np.ndarray
    d_hat: np.ndarray  # (n, 10)
    hold: np.ndarray  # (n,) bool: thrust zeroed
    tau_bar_net: float
    tau_max: np.ndarray
    wall_s: float
    legs: tuple = field(default=())
    events: tuple[tuple[float, str, str], ...] = ()  # (t, level, text), as the loop records them in /events
    abort: str | None = None  # why the step aborted the run (geofence, time limit, a tracking limit)
    within_tolerance: bool | None = None  # the final error against the mission's tolerance

    @property
    def error(self) -> np.ndarray:
        """Truth minus reference: north m, east m, heading rad (wrapped to (−π, π])."""
        e = self.pose - self.pose_d
        e[:, 2] = np.pi - (np.pi - e[:, 2]) % (2 * np.pi)
        return e

    def summary(self) -> dict:
        duration = float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0
        rate = (len(self.t) - 1) / duration if duration > 0 else math.inf
        return {
            "duration_s": duration,
            "wall_s": self.wall_s,
            "speedup": duration / self.wall_s if self.wall_s > 0 else math.inf,
            "cycles": int(len(self.t)),
            **tracking_errors(self.error, rate).as_dict(),  # as run mission and replay log summarise
            "max_thrust": float(np.max(self.tau)) if self.tau.size else 0.0,
            "saturated_fraction": float(np.mean(self.saturated)),
            "max_residual": float(np.max(self.residual)),
            "allocation_time_s": {"mean": float(np.mean(self.solve_time_s)), "max": float(np.max(self.solve_time_s))},
            "tau_bar_net": self.tau_bar_net,
            "final_d_hat": self.d_hat[-1].tolist(),
            "hold_fraction": float(np.mean(self.hold)),
            "abort": self.abort,
            "within_tolerance": self.within_tolerance,
            "warnings": [text for _, level, text in self.events if level != "info"],
        }


def simulate(profile: Profile, mission: Mission, options: SimOptions = SimOptions()) -> SimResult:
    """Run ``mission`` with ``profile`` on a simulated truth vessel; see :class:`SimOptions`."""
    rate = options.rate_hz or profile.rate_hz
    if not rate > 0:
        raise InputError(f"rate_hz: expected > 0, got {rate}")
    dt = 1.0 / rate
    rng = np.random.default_rng(options.seed)
    start = np.array([mission.start[0], mission.start[1], math.radians(mission.start[2])])
    params, state = build_run(profile, mission, start, method=options.method,
                              allocator_method=options.allocator_method, d_hat0=options.d_hat0)
    reference = params.reference

    body = profile.body
    k = options.truth_mass_scale
    truth_body = RigidBody(body.m_u * k, body.m_v * k, body.m_rv * k, body.I_r * k)
    truth_drag = profile.drag if options.truth_drag is None else np.asarray(options.truth_drag, float)
    plant = PlantParams(truth_body, truth_drag, profile.B, profile.tau_max, lag_s=options.thruster_lag_s,
                        current_ned=options.current_ned, wind_ned=options.wind_ned)
    truth = initial_state(plant, tuple(start))

    duration = reference.duration + options.extra_time_s
    n = int(math.floor(duration / dt + 1e-9)) + 1
    N = profile.B.shape[1]
    rec = {name: np.full((n, w), np.nan) for name, w in (("pose", 3), ("pose_d", 3), ("estimate", 3),
                                                          ("tau_net", 3), ("achieved", 3), ("tau", N),
                                                          ("d_hat", 10))}
    residual, solve_time = np.zeros(n), np.zeros(n)
    saturated, hold = np.zeros(n, bool), np.zeros(n, bool)
    gps_period = 1.0 / options.gps_rate_hz if options.gps_rate_hz else dt
    compass_period = 1.0 / options.compass_rate_hz if options.compass_rate_hz else dt
    next_gps = next_compass = 0.0
    sigma_psi = math.radians(options.compass_noise_deg)
    gps_error = np.zeros(2)
    if options.gps_noise_m > 0 and options.gps_noise_tau_s > 0:
        gps_error = rng.normal(0.0, options.gps_noise_m, 2)  # start in the stationary distribution

    events: list[tuple[float, str, str]] = []
    abort = None
    wall0 = time.perf_counter()
    pose, pose_d, est, tau_net, achieved, tau, d_hat = (rec[k] for k in (
        "pose", "pose_d", "estimate", "tau_net", "achieved", "tau", "d_hat"))
    for i in range(n):
        t = i * dt
        fixes: tuple = ()
        headings: tuple = ()
        x, y, psi = truth.p.tolist()
        if t + 1e-9 >= next_gps:
            if options.gps_noise_m > 0:
                if options.gps_noise_tau_s > 0:  # exact discretisation of the Gauss-Markov process
                    phi = math.exp(-gps_period / options.gps_noise_tau_s)
                    gps_error = phi * gps_error + rng.normal(0.0, options.gps_noise_m * math.sqrt(1 - phi * phi), 2)
                else:
                    gps_error = rng.normal(0.0, options.gps_noise_m, 2)
            fixes = (Fix(t, x + float(gps_error[0]), y + float(gps_error[1]), 1, 10, 1.0),)
            next_gps += gps_period
        if t + 1e-9 >= next_compass:
            noise = rng.normal(0.0, sigma_psi) if sigma_psi > 0 else 0.0
            headings = (HeadingFix(t, wrap_angle(psi + noise)),)
            next_compass += compass_period
        state, out = step(params, state, Inputs(fixes, headings), t)
        pose[i] = truth.p
        pose_d[i] = out.reference.p_d
        tau[i] = out.tau
        hold[i] = out.hold is not None
        if out.estimate is not None:
            est[i] = out.estimate.p
        if out.control is not None:
            tau_net[i] = out.control.tau_net
            d_hat[i] = out.control.d_hat
        if out.allocation is not None:
            a = out.allocation
            achieved[i] = a.tau_net_achieved
            residual[i] = a.residual
            saturated[i] = a.saturated.any()
            solve_time[i] = a.solve_time_s
        if out.events:
            events.extend((t, level, text) for level, text in out.events)
        if out.abort is not None:
            abort = out.abort
            n = i + 1
            break
        truth = plant_step(plant, truth, out.tau, dt)
    wall = time.perf_counter() - wall0
    cut = slice(0, n)
    tracked = tracking_errors(rec["pose"][cut] - rec["pose_d"][cut], rate)
    within = None if tracked is None or abort is not None else tracked.within(mission.tolerance_m,
                                                                              mission.tolerance_deg)
    return SimResult(events=tuple(events), abort=abort, within_tolerance=within,t=np.arange(n) * dt, residual=residual[cut], saturated=saturated[cut],
                     solve_time_s=solve_time[cut], hold=hold[cut], tau_bar_net=profile.tau_bar_net,
                     tau_max=profile.tau_max, wall_s=wall, legs=reference.legs,
                     **{k2: v[cut] for k2, v in rec.items()})

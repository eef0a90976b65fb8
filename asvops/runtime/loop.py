"""``run mission``: pre-flight, the real-time loop from serial sensors to thruster commands, the safe stop.

Threads: one reader per sensor port (the drivers), one writer per motor controller (the drivers), the
recorder's writer, and this loop on the calling thread, on a monotonic deadline schedule (tick k at
A + k·T, never drifting; a tick that is already past is skipped and counted as missed). The loop never waits
on the recorder or on a port: it drains what the readers queued, runs the pure step, hands the command to
the motor drivers and the records to the recorder.

Latency from a GPS fix to the thrusters: the anchor A follows the fixes' arrival phase (clock.PhaseAligner),
so each fix arrives an eighth of a period before a tick, and a fix arriving in the last 3/8 of a period before
its tick starts the tick at once (the tick time is then the start time, which the recording keeps, so a rerun
is unchanged). Without that, a fix would wait up to a whole period for its tick.

Safety: whenever the step holds (stale or bad inputs), an external reason holds (a streak of overruns, a
motor fault), or the run stops for any reason, every thruster gets zero in that same cycle, and an event
says why. Ctrl-C / SIGTERM go through :meth:`MissionRun.request_stop`, which wakes the loop at once.
"""

from __future__ import annotations

import gc
import logging
import math
import queue
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from asvops import __version__
from asvops.capability import redundancy
from asvops.clock import WallClock
from asvops.core.allocation import Allocator
from asvops.core.model import wrap_angle
from asvops.core.thrusters import positively_spans, tau_bar_net
from asvops.devices.compass import CompassDriver
from asvops.devices.gps import GpsDriver
from asvops.devices.motors import Motors, open_motors
from asvops.devices.nmea import Fix as NmeaFix
from asvops.devices.nmea import Heading as NmeaHeading
from asvops.devices.port import Received
from asvops.errors import AsvopsError, DeviceError
from asvops.geo import LocalFrame, geodesic_distance_m
from asvops.profiles import Mission, Profile
from asvops.runtime import records
from asvops.runtime.clock import PhaseAligner
from asvops.runtime.lockstep import LockstepClock, share_one_cpu
from asvops.runtime.config import (STATION_KEEPING_S, build_run, make_allocator, remaining_mission, replan,
                                   station_keeping, vessel_limits)
from asvops.runtime.operator import MANUAL, STOP, Operator
from asvops.runtime.intake import EpochCollector, LineWatch, ReceiverContext, heading_fix, position_fix
from asvops.runtime.summary import tracking_errors
from asvops.runtime.views import RunView
from asvops.runtime.step import Inputs, StepOutput, step

log = logging.getLogger(__name__)

EXIT_COMPLETED = 0
EXIT_ABORTED = 1  # the loop stopped the vessel itself: geofence, time limit, motor fault, recording failure
EXIT_PREFLIGHT = 3  # a device did not answer as it must before the start
EXIT_OUT_OF_TOLERANCE = 4  # the mission reached its end, but its final error is outside the tolerance
EXIT_SIGINT = 130
EXIT_SIGTERM = 143
MOTOR_FAULT_GRACE_S = 0.5  # a motor fault that lasts this long (clock s) aborts the run
MOTOR_FAULT_GRACE_WALL_S = 0.25  # and at least this long in wall time, for a mock run K× faster on a busy host
# the motor drivers' events that are also run events (the rest, per attempt, stay on /motors/ack)
MOTOR_EVENT_LEVELS = {"not_responding": "warning", "responding": "info", "watchdog": "warning", "reset": "warning",
                      "failed": "warning", "wdt": "warning", "err": "warning", "faults": "warning"}
SWITCH_INTERVAL_S = 2e-4  # see MissionRun.execute


@dataclass(frozen=True)
class Ports:
    """Where the devices are: the profile's URLs, or a mock vessel's ptys."""

    gps: str
    compass: str
    motors: tuple[str, ...]
    wiring: str  # "roboteq" or "rabbit"

    @classmethod
    def from_profile(cls, profile: Profile, wiring: str | None = None) -> "Ports":
        d = profile.devices
        kind = wiring or d.motors
        if kind == "rabbit":
            if d.rabbit is None:
                raise AsvopsError(f"{profile.source}: no [devices.rabbit] port for the hub wiring")
            motors = (d.rabbit.url,)
        else:
            motors = tuple(p.url for p in d.roboteq)
        return cls(d.gps.url, d.compass.url, motors, kind)

    @classmethod
    def from_mock(cls, paths: dict) -> "Ports":
        """From a mock vessel's ports file: {"gps": …, "compass": …, "roboteq": [...]} or "rabbit": …."""
        if "rabbit" in paths:
            return cls(paths["gps"], paths["compass"], (paths["rabbit"],), "rabbit")
        return cls(paths["gps"], paths["compass"], tuple(paths["roboteq"]), "roboteq")


@dataclass(frozen=True)
class RunConfig:
    mission: Mission
    profile: Profile
    ports: Ports
    log_path: Path
    log_file: object | None = None  # an already opened file for the recording (see open_in_log_dir)
    mock: bool = False
    speed: float = 1.0  # mock only: the pace, K× wall time (math.inf: as fast as the CPU allows, lockstep only)
    lockstep: LockstepClock | None = None  # mock only: the vessel's virtual clock; None: the wall clock, K× faster
    method: str = "feasible"
    preflight_timeout_s: float = 20.0  # clock seconds for the GPS and compass checks
    recorder_factory: Callable[..., object] | None = None  # None: the MCAP recorder
    align_to_gps: bool = True  # move the tick schedule's phase to just after the GPS fixes (PhaseAligner)
    require_redundancy: bool = False  # refuse a plan that could not be finished after a motor-controller loss
    operator: Operator | None = None  # joystick mode: the operator's demand or station keeping, no mission plan
    hold_at_end: bool = False  # keep station at the last waypoint until stopped, instead of ending the run
    live: object | None = None  # the live view (asvops.recording.live.LiveView): gets what the recorder writes
    # the profile's allocator, being built aside (runtime.config.make_allocator_aside); None: built by the pre-flight
    allocator: Callable[[], Allocator] | None = None


@dataclass
class Status:
    """A snapshot for the dashboard (the CLI draws it; the library never prints)."""

    t: float = 0.0
    phase: str = "pre-flight"
    hold: str | None = None
    pose: tuple[float, float, float] | None = None
    error: tuple[float, float, float] | None = None
    tau_net: tuple[float, float, float] | None = None
    tau_bar_net: float = 0.0
    tau: tuple[float, ...] = ()
    tau_max: tuple[float, ...] = ()
    d_hat: tuple[float, ...] = ()
    gps: str = ""
    gps_age: float | None = None
    compass_age: float | None = None
    alloc_us: float | None = None
    jitter_ms: float = 0.0
    step_us: float = 0.0
    missed: int = 0
    faults: list[str] = field(default_factory=list)
    degraded: str | None = None  # thrusters lost: what capability is left
    recording: str = ""
    recording_bytes: int = 0
    operator: str = ""  # joystick mode: the demand (with its limit) or station keeping
    mission_t: float | None = None  # s since the mission (its first plan) started; None in pre-flight
    step_cpu_us: float = 0.0  # the step's CPU time on the loop's thread (step_us is its wall time)


@dataclass
class RunSummary:
    exit_code: int
    reason: str
    duration_s: float
    cycles: int
    missed_cycles: int
    max_abs_error: dict
    rms_error: dict
    final_abs_error: dict | None
    saturated_fraction: float
    hold_fraction: float
    faults: list[str]
    recording: str
    recording_bytes: int
    within_tolerance: bool | None
    # from a GPS epoch (the receiver starting the fix's sentence) to the last command it changed reaching its
    # controller, by the ports' line speeds: median, max, count of fixes (None: no fix changed a command)
    command_latency_s: dict | None = None
    clock: str = "wall"  # the clock the run ran on: "lockstep" (a mock vessel's virtual time) or "wall"
    outcome: str = ""  # one word for the exit code: see OUTCOMES


OUTCOMES = {EXIT_COMPLETED: "completed", EXIT_ABORTED: "aborted", EXIT_PREFLIGHT: "preflight_failed",
            EXIT_OUT_OF_TOLERANCE: "out_of_tolerance", EXIT_SIGINT: "stopped", EXIT_SIGTERM: "stopped"}


class MissionRun:
    """One run of a mission. ``on_progress(step, detail, ok)`` reports pre-flight steps; ``on_status`` gets a
    :class:`Status` a few times a second; ``confirm(question)`` (hardware only) may refuse the start.

    A callback that raises is switched off with an event in the recording, and the run goes on: what shows
    the run must never stop it. ``on_status`` is called on the loop's thread, so it must not block."""

    def __init__(self, config: RunConfig, *, on_progress: Callable[[str, str, bool], None] = lambda *a: None,
                 on_status: Callable[[Status], None] = lambda s: None,
                 confirm: Callable[[str], bool] | None = None, status_period_s: float = 0.25) -> None:
        self.config = config
        self.on_progress = self._guarded(on_progress, "the pre-flight report")
        self.on_status = self._guarded(on_status, "the status display")
        self.confirm = confirm
        self.status_period_s = status_period_s
        ls = config.lockstep
        # the loop's clock; the drivers get the same virtual clock in lockstep, else the monotonic clock itself
        # (their timeouts are wall seconds; only the loop's schedule and the time stamps are K× faster)
        self.clock = ls if ls is not None else WallClock(config.speed)
        self._k = 1.0 if ls is not None else config.speed  # clock seconds per wall second, on the wall clock
        self._last_status_wall = -math.inf
        self._stop = self.clock.event()
        self._wake = self.clock.event()  # set by a stop request and by every new GPS fix
        self._stop_reason: tuple[str, int] | None = None
        self.gps: GpsDriver | None = None
        self.compass: CompassDriver | None = None
        self.motors: Motors | None = None
        self.recorder = None
        self.status = Status(tau_bar_net=config.profile.tau_bar_net,
                             tau_max=tuple(config.profile.tau_max.tolist()))
        self.frame: LocalFrame | None = None
        # log time: the wall's UTC at the clock's present (a K× wall clock is slowed back down); in lockstep the
        # virtual clock from here on, so a run at any pace has the same log times but for this start
        self._epoch_ns = time.time_ns() - int(round(self.clock.now() / self._k * 1e9))
        self._epochs = EpochCollector()
        self._command_seq = 0
        self._preflight_arrivals: list[float] = []
        self._view: RunView | None | bool = None  # the Map's and the 3D panel's channels (False: switched off)

    def _guarded(self, callback: Callable, what: str) -> Callable:
        def call(*args) -> None:
            nonlocal callback
            if callback is None:
                return
            try:
                callback(*args)
            except Exception as exc:
                callback = None
                self.note("warning", f"{what} failed ({type(exc).__name__}: {exc}) and is switched off; "
                          "the run goes on")
        return call

    # -- control from outside (signal handlers, the terminal) ------------------------------------------------
    def note(self, level: str, text: str) -> None:
        """An event from outside the loop (any thread): into the recording at the clock's present time."""
        self._event(level, text)

    def request_stop(self, reason: str, exit_code: int) -> None:
        """Stop as soon as possible: the loop wakes, zeroes every thruster and closes the recording."""
        if self._stop_reason is None:
            self._stop_reason = (reason, exit_code)
        self._stop.set()
        self._wake.set()
        motors = self.motors
        if motors is not None:  # do not wait for the loop to wake: zero now
            try:
                motors.command(np.zeros(motors.n))
            except Exception:
                pass

    # -- time ------------------------------------------------------------------------------------------------
    def _ns(self, t: float) -> int:
        """A clock time as the recording's log time: ns since the Unix epoch (see ``_epoch_ns``)."""
        return self._epoch_ns + int(round(t / self._k * 1e9))

    def _write(self, topic: str, t: float, message: dict, measured: float | None = None) -> None:
        """Record ``message`` at clock time ``t``; ``measured``: when what it holds was measured, if earlier."""
        if self.recorder is not None:
            self.recorder.write(topic, self._ns(t), message, None if measured is None else self._ns(min(measured, t)))

    def _measured(self, item, device) -> float:
        """When a sentence began on the line (its arrival minus its characters' time): the measurement's time."""
        return item.time - (len(item.sentence.raw) + 2) * device.settings.char_time_s * self._k  # + CR LF

    def _tap(self, device: str):
        topics = {d: records.raw_topic(device, d) for d in ("rx", "tx")}

        def tap(direction: str, data: bytes) -> None:
            if self.recorder is not None:  # the message is built on the writer's thread, off the reader's
                t, data = self.clock.now(), bytes(data)
                self.recorder.write_later(self._ns(t), lambda: (
                    (topics[direction], records.raw_bytes(device, direction, t, data)),))
        return tap

    def _event(self, level: str, text: str, t: float | None = None) -> None:
        t = self.clock.now() if t is None else t
        (log.warning if level in ("warning", "error") else log.info)("%s", text)
        self._write(records.EVENTS, t, records.event(self._ns(t), level, text))

    # -- the run ---------------------------------------------------------------------------------------------
    def execute(self) -> RunSummary:
        cfg = self.config
        from asvops.recording.writer import Recorder

        factory = cfg.recorder_factory or Recorder
        start_utc = datetime.now(timezone.utc)
        attachments = []
        for path, media in ((cfg.profile.source, "application/toml"), (cfg.mission.source, "application/toml")):
            try:
                attachments.append((Path(path).name, Path(path).read_bytes(), media))
            except OSError:
                pass
        o = cfg.mission.origin
        metadata = {"asvops_version": __version__, "mission": cfg.mission.name, "profile": cfg.profile.name,
                    "origin": "first_fix" if o.first_fix else f"{o.lat!r},{o.lon!r}",
                    "start_time": start_utc.isoformat(), "mode": "mock" if cfg.mock else "hardware",
                    "speed": "max" if math.isinf(cfg.speed) else repr(cfg.speed),
                    "clock": "lockstep" if cfg.lockstep is not None else "wall",
                    "log_time": ("virtual: the mock vessel's lockstep clock in ns, from the run's wall start"
                                 if cfg.lockstep is not None else "wall clock UTC, ns since the Unix epoch"),
                    "publish_time": "when a measurement began on its line (a sentence's first byte); else the "
                                    "log time", "wiring": cfg.ports.wiring, "rate_hz": repr(cfg.profile.rate_hz)}
        if cfg.hold_at_end:
            metadata["hold_at_end"] = "true"  # the rerun goes on past the mission's end, as this run did
        if cfg.operator is not None:
            metadata["mode_of_control"] = "joystick"
        self.recorder = factory(cfg.log_file if cfg.log_file is not None else cfg.log_path, metadata=metadata,
                                attachments=attachments, clock=lambda: self._ns(self.clock.now()),
                                **({"tee": cfg.live.publish} if cfg.live is not None else {}))
        self.status.recording = str(cfg.log_path)
        # CPython hands the interpreter lock to a waiting thread only after this interval (default 5 ms): the
        # recorder's encoding would then hold up the motor writers and the loop by up to that much
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        restore_cpus = None
        if cfg.lockstep is not None:
            cfg.lockstep.attach()
            link = cfg.lockstep.link
            if link is not None and link.pid is not None:
                restore_cpus = share_one_cpu([link.pid])
        try:
            try:
                reference_args = self._preflight()
            except (DeviceError, AsvopsError) as exc:
                self._event("error", f"pre-flight failed: {exc}")
                self._stop_everything()
                return self._finish(EXIT_PREFLIGHT, f"pre-flight failed: {exc}", [], 0, 0)
            if self._stop.is_set():
                reason, code = self._stop_reason or ("stopped", EXIT_SIGINT)
                self._stop_everything()
                return self._finish(code, reason, [], 0, 0)
            # what is alive now (the modules, the plan, the compiled kernels) lives for the whole run: out of the
            # garbage collector's sight, so that a collection during the loop scans only the run's new objects
            # (it stops every thread while it runs: whole milliseconds otherwise)
            gc.collect()
            gc.freeze()
            try:
                return self._loop(*reference_args)
            finally:
                gc.unfreeze()
        except BaseException as exc:  # the vessel must be stopped whatever went wrong
            self._event("error", f"internal error, thrusters stopped: {exc!r}")
            self._stop_everything()
            raise
        finally:
            self._close_devices()
            if cfg.lockstep is not None:
                cfg.lockstep.detach()
            if restore_cpus is not None:
                restore_cpus()
            sys.setswitchinterval(switch_interval)

    def _preflight(self):
        cfg, prof = self.config, self.config.profile
        dev = prof.devices
        timeout = cfg.preflight_timeout_s
        progress = self.on_progress
        # build (load the compiled kernel of) the allocator before any port is open: it holds the interpreter
        # for a moment, which the motor drivers' threads must not have to wait out
        # (numba compiles it on the first run after an install, which takes a while: say so if it does)
        t0 = time.perf_counter()
        notice = threading.Timer(1.0, progress, ("allocator", "compiling the allocator (first run only) …", True))
        notice.daemon = True
        notice.start()
        self._allocator = cfg.allocator() if cfg.allocator is not None else make_allocator(prof)
        self._allocator.solve(np.zeros(3))
        vessel_limits(prof)  # and the planner's kernel, which the plan needs once the ports are open
        notice.cancel()
        if time.perf_counter() - t0 > 1.0:
            progress("allocator", f"compiled in {time.perf_counter() - t0:.0f} s; kept for the next runs", True)

        ls = cfg.lockstep
        # lockstep: the readers block until the vessel delivers bytes (close() wakes them), on its clock
        # a port that is not there yet is retried, and reported with the others below (fail_fast off)
        reading = (dict(clock=ls, opener=ls.opener, read_timeout=None) if ls is not None
                   else dict(clock=self.clock.now))
        reading["fail_fast"] = False
        self.gps = GpsDriver(cfg.ports.gps, baudrate=dev.gps.baudrate, bytesize=dev.gps.bytesize,
                             parity=dev.gps.parity, stopbits=dev.gps.stopbits, name="gps",
                             require_checksum=dev.gps_require_checksum, queue_size=4096, tap=self._tap("gps"),
                             reconnect_interval=0.5, on_receive=self._on_gps, **reading)
        self.compass = CompassDriver(cfg.ports.compass, baudrate=dev.compass.baudrate, bytesize=dev.compass.bytesize,
                                     parity=dev.compass.parity, stopbits=dev.compass.stopbits, name="compass",
                                     queue_size=4096, tap=self._tap("compass"), reconnect_interval=0.5, **reading)
        self.gps.start()
        self.compass.start()
        progress("ports", f"GPS {cfg.ports.gps}, compass {cfg.ports.compass}", True)
        # every device is checked, and the pre-flight fails once with all that is wrong (a field crew with
        # three unplugged cables should not find them one run at a time)
        problems: list[str] = []
        try:
            if ls is not None:
                self.motors = open_motors(prof, cfg.ports.wiring, cfg.ports.motors, tap_for=self._tap, clock=ls,
                                          opener=ls.opener, virtual_time=True)
            else:
                self.motors = open_motors(prof, cfg.ports.wiring, cfg.ports.motors, tap_for=self._tap,
                                          time_scale=cfg.speed)
        except DeviceError as exc:
            self._problem(problems, f"motors: {exc}")
            progress("motors", str(exc), False)
        if self.motors is not None:
            if self.motors.stop_all(wait=1.0):  # the drivers' seconds: nothing moves yet, a busy host is slow
                progress("motors", f"{cfg.ports.wiring}: {len(cfg.ports.motors)} port(s) echo and acknowledge", True)
            else:
                text = (f"the motor controllers ({cfg.ports.wiring}: {', '.join(cfg.ports.motors)}) did not "
                        "acknowledge a zero command")
                self._problem(problems, f"motors: {text}")
                progress("motors", text, False)

        # the GPS: fixes of the required quality at the expected rate
        req = prof.safety
        t0 = self.clock.now()
        good: list[tuple[float, NmeaFix]] = []
        window = max(3.0 / dev.gps_rate_hz, 2.0)
        while self.clock.now() - t0 < timeout and not self._stop.is_set():
            for item in self._drain(self.gps):
                m = item.message
                if isinstance(m, NmeaFix) and not m.repeat and m.has_fix and m.quality >= req.min_fix_quality \
                        and (m.satellites is None or m.satellites >= req.min_satellites) \
                        and (m.hdop is None or m.hdop <= req.max_hdop):
                    good.append((item.time, m))
            recent = [g for g in good if g[0] >= self.clock.now() - window]
            if len(recent) >= 3 and self.clock.now() - t0 >= window:
                break
            if not self.gps.connected and self.gps.last_error and self.clock.now() - t0 >= window:
                break  # no such port (yet): a GPS plugged in during the window is still found
            self._keep_zero()
            self._stop.wait(0.05)
        recent = [g for g in good if g[0] >= self.clock.now() - window]
        if self._stop.is_set():
            return None
        rate = (len(recent) - 1) / (recent[-1][0] - recent[0][0]) if len(recent) >= 2 and recent[-1][0] > recent[0][0] else 0.0
        if len(recent) < 3 or rate < 0.5 * dev.gps_rate_hz:
            if not self.gps.connected and self.gps.last_error:
                text = self.gps.last_error
            else:
                text = (f"GPS on {cfg.ports.gps}: {len(recent)} good fixes in {window:.1f} s ({rate:.2f}/s; "
                        f"expected {dev.gps_rate_hz:g}/s with quality >= {req.min_fix_quality}, "
                        f">= {req.min_satellites} satellites, HDOP <= {req.max_hdop:g}); reader counts "
                        f"{self.gps.counts}")
            self._problem(problems, f"gps: {text}")
            progress("gps", text, False)
        else:
            last = recent[-1][1]
            progress("gps", f"{rate:.1f} fixes/s, quality {last.quality}, {last.satellites} satellites, "
                     f"HDOP {last.hdop}", True)

        # the compass: fresh
        self.clock.settle()
        sample = self.compass.latest()
        deadline = self.clock.now() + max(2.0, 3.0 / dev.compass_rate_hz)
        while (sample is None or sample.age > req.max_heading_age_s) and self.clock.now() < deadline:
            self._keep_zero()
            self._stop.wait(0.05)
            self.clock.settle()
            sample = self.compass.latest()
        if sample is None or sample.age > req.max_heading_age_s:
            if not self.compass.connected and self.compass.last_error:
                text = self.compass.last_error
            else:
                text = f"compass on {cfg.ports.compass}: no heading newer than {req.max_heading_age_s:g} s"
            self._problem(problems, f"compass: {text}")
            progress("compass", text, False)
        else:
            progress("compass", f"{sample.value.degrees:.1f}° {sample.value.reference}, {sample.age:.2f} s old",
                     True)
        if self._stop.is_set():
            return None
        if problems:
            raise DeviceError(problems[0] if len(problems) == 1 else
                              f"{len(problems)} devices failed: " + "; ".join(problems))
        last = recent[-1][1]

        if not positively_spans(prof.B, prof.tau_max):
            raise AsvopsError("the thrusters do not positively span R³")
        progress("thrusters", f"positively span R³, τ̄_net = {prof.tau_bar_net:.1f} N", True)

        # the origin and the frame, then the plan from the measured pose (Remark 4.9)
        m = cfg.mission
        if m.origin.first_fix:
            m.check_geofence(last.lat, last.lon)  # the waypoints, now that the origin is known
            self.frame = m.frame(last.lat, last.lon)
        else:
            self.frame = m.frame()
            far = geodesic_distance_m(self.frame.lat0, self.frame.lon0, last.lat, last.lon)
            if far > m.geofence_radius_m:  # the tangent plane alone would put the far side of the planet near
                raise DeviceError(f"the GPS puts the vessel at ({last.lat:.6f}, {last.lon:.6f}), {far:,.0f} m from "
                                  f"the mission's origin ({self.frame.lat0}, {self.frame.lon0}): outside its "
                                  f"geofence of {m.geofence_radius_m:g} m")
        # the start of the plan: the mean of the pre-flight's recent fixes (a single 1 Hz fix with 1 m noise
        # would start the reference up to metres away from where the estimate settles)
        psi = self.frame.heading(float(sample.value.degrees), sample.value.reference)
        ned = np.array([(p.north, p.east) for p in (position_fix(self.frame, f, t, psi, dev.lever_arm_m)
                                                      for t, f in recent)])
        start = np.array([float(ned[:, 0].mean()), float(ned[:, 1].mean()), psi])
        self._waypoints = m.waypoints_ned(self.frame)
        self._holds = self._holds_now = [float(w.hold_s) for w in m.waypoints]
        self._first = 0  # the first mission waypoint of the current plan
        if cfg.operator is None:
            params, state = build_run(prof, m, start, waypoints_ned=self._waypoints, holds=self._holds,
                                      method=cfg.method, allocator=self._allocator)
        else:  # joystick: no mission to plan; 'h' keeps station wherever the operator has driven the vessel
            params, state = build_run(prof, m, start, waypoints_ned=start[None, :], holds=[STATION_KEEPING_S],
                                      method=cfg.method, allocator=self._allocator)
            params = replace(params, time_limit_s=math.inf)
        reference = params.reference
        if cfg.operator is not None:
            progress("joystick", f"at ({start[0]:.1f} m, {start[1]:.1f} m, {math.degrees(start[2]):.0f}°); the "
                     "operator drives, zero thrust until a key", True)
        else:
            progress("plan", f"{len(reference.legs)} legs, {reference.duration:.0f} s, from ({start[0]:.1f} m, "
                     f"{start[1]:.1f} m, {math.degrees(start[2]):.0f}°)", True)
        check = redundancy(prof, reference) if cfg.operator is None else None  # joystick: no plan to check
        if check is None:
            pass
        elif check.ok:
            progress("redundancy", check.text(prof), True)
        elif cfg.require_redundancy:
            raise AsvopsError(f"{check.text(prof)}; --require-redundancy refuses to start")
        else:
            progress("redundancy", f"{check.text(prof)} (warning; --require-redundancy refuses)", False)
            self._event("warning", f"not redundant: {check.text(prof)}")
        if not cfg.mock and self.confirm is not None:
            if not self.confirm(f"Start {m.name} on the water with {prof.name}?"):
                raise AsvopsError("start not confirmed")
        self._preflight_arrivals = [t for t, _ in recent]
        return params, state, start

    def _station_keep(self, params, pose: np.ndarray, tick: float, why: str):
        """Hold ``pose`` from ``tick`` on with the tracking controller (station keeping), with the thrusters
        the allocation has now, recorded as a plan."""
        cfg, f = self.config, self.frame
        params = station_keeping(cfg.profile, params, pose, tick, method=cfg.method)
        lost = [i for i, x in enumerate(params.allocator.tau_max) if x == 0.0]
        self._write(records.PLAN, tick, records.plan(tick, pose.tolist(), cfg.method, f.lat0, f.lon0, f.north,
                                                     f.declination_deg, params.reference.duration, reason=why,
                                                     holds_s=[STATION_KEEPING_S], disabled_thrusters=lost,
                                                     station_keeping=True))
        self._record_view(tick, plan=pose, station_keeping=True)
        self._event("info", f"station keeping at ({pose[0]:.1f} m, {pose[1]:.1f} m, "
                    f"{math.degrees(pose[2]) % 360:.0f}°): {why}", tick)
        return params

    def _problem(self, problems: list[str], text: str) -> None:
        problems.append(text)
        self._event("error", f"pre-flight: {text}")

    def _keep_zero(self) -> None:
        if self.motors is not None:
            self.motors.keep_zero()

    def _drain(self, device) -> list[Received]:
        self.clock.settle()  # lockstep: whatever arrived by now has been read and queued
        out = []
        q = device.queue
        while True:
            try:
                item = q.get_nowait()
            except queue.Empty:
                return out
            if isinstance(item, Received):
                out.append(item)

    def _loop(self, params, state, start) -> RunSummary:
        cfg, prof = self.config, self.config.profile
        period = 1.0 / prof.rate_hz
        t_start = self.clock.now()
        self._mission_t0 = t_start
        params = replace(params, t_start=t_start)
        reference = params.reference
        frame = self.frame
        arm = prof.devices.lever_arm_m
        self._write(records.PLAN, t_start, records.plan(t_start, start.tolist(), cfg.method,
                                                         frame.lat0, frame.lon0, frame.north, frame.declination_deg,
                                                         reference.duration, holds_s=self._holds,
                                                         time_limit_s=params.time_limit_s))
        self._record_view(t_start, plan=start, station_keeping=cfg.operator is not None)
        self._event("info", f"mission {cfg.mission.name} started: {len(reference.legs)} legs, "
                    f"{reference.duration:.0f} s planned")
        errors: list[np.ndarray] = []
        saturated = held = cycles = missed = overrun_streak = 0
        last_psi: float | None = start[2]
        last_fix_info = ""
        faults: list[str] = []
        last_status = -math.inf
        fault_since: float | None = None
        lost: set[int] = set()  # thrusters dropped from the allocation for the rest of the run
        last_out: StepOutput | None = None
        gps_watch, compass_watch = LineWatch("GPS"), LineWatch("compass")
        stalled_until, stall_text = -math.inf, ""
        k = 0
        # GPS epoch → the commands it caused at their controllers: (epoch, tick) awaiting, and the latencies
        awaiting: tuple[float, float] | None = None
        latencies: list[float] = []
        epoch: float | None = None
        last_commands: np.ndarray | None = None
        exit_code, reason = EXIT_COMPLETED, "mission complete"
        zero = np.zeros(prof.B.shape[1])
        operator = cfg.operator
        holds_asked = 0  # the operator's 'h' presses acted on
        holding_at_end: float | None = None  # --hold-at-end: when the mission was done and station keeping began
        # the schedule is t_k = anchor + k·T; only the anchor moves, to put ticks just after the fixes arrive
        anchor = t_start
        # a fix arriving within aligner.early (3/8 of a period) before its tick starts the tick
        # (_wait_for_tick); the aligner keeps the fixes an eighth of a period early, so a late fix still makes it
        receiver = ReceiverContext()
        aligner = PhaseAligner(period, period / 8) if cfg.align_to_gps else None
        if aligner is not None:  # lock on from the first tick: the pre-flight already saw the fixes' phase
            for a in self._preflight_arrivals:
                aligner.observe(a)
            anchor += aligner.shift(anchor) or 0.0
        # what only the recording needs waits until the thrusters have their command (_record_inputs)
        epochs_done: list = []
        heading_items: list = []
        while True:
            scheduled = anchor + k * period
            if self._wait_for_tick(scheduled, aligner.early if aligner is not None else 0.0):
                break
            wall_start = self.clock.now()
            tick = min(scheduled, wall_start)  # a fix that arrives just before its tick starts it at once
            jitter = wall_start - scheduled
            # measurements since the last tick
            fixes, headings = [], []
            for item in self._drain(self.gps):
                msg = item.message
                if not isinstance(msg, NmeaFix):
                    continue
                epochs_done += self._epochs.offer(msg, item.time, self._measured(item, self.gps))
                if msg.repeat:
                    receiver.observe(msg, item.time)
                else:  # what the epoch's first sentence lacks (satellites, HDOP, GST) from the receiver's latest
                    fix = position_fix(frame, receiver.complete(msg, item.time), item.time, last_psi, arm)
                    fixes.append(fix)
                    if aligner is not None:
                        aligner.observe(item.time)
                    # the epoch: when the receiver began the sentence, its characters' time on the line earlier
                    epoch = self._measured(item, self.gps)
                    last_fix_info = f"q{msg.quality} {msg.satellites} sats HDOP {msg.hdop}"
            for item in self._drain(self.compass):
                msg = item.message
                if isinstance(msg, NmeaHeading):
                    h = heading_fix(frame, msg, item.time)
                    headings.append(h)
                    last_psi = h.psi
                    heading_items.append((item, h))
            if awaiting is not None:  # the last fix's commands have reached the controllers by now
                reached = self.motors.last_change()
                if reached is not None and cfg.lockstep is None:  # the drivers' monotonic clock → the loop's
                    reached = self.clock.from_monotonic(reached)
                if reached is not None and reached >= awaiting[1]:
                    latencies.append(reached - awaiting[0])
                awaiting = None
            if cfg.lockstep is not None and cfg.lockstep.truth is not None:
                x = cfg.lockstep.truth
                self._write(records.MOCK_TRUTH, tick, records.mock_truth(tick, x[:3], x[3:]))
            hold = None
            motor_faults = self.motors.faults()
            failing = [i for i, f in enumerate(motor_faults) if f and i not in lost]
            # a starved loop cannot judge its controllers (their answers wait for it, not it for them): the grace
            # time counts only while the loop itself runs on time
            starved = overrun_streak > 0 or jitter > prof.safety.max_position_age_s or tick < stalled_until
            if failing:
                # one missed echo is not a dead controller: act when the fault has lasted the grace time
                fault_since = tick if fault_since is None or starved else fault_since
                names = ", ".join(prof.thrusters[i].name for i in failing)
                text = f"motor controller fault: thrusters {names} not answering"
                if tick - fault_since < max(MOTOR_FAULT_GRACE_S, MOTOR_FAULT_GRACE_WALL_S * self._k):
                    hold = text
                else:
                    fault_since = None
                    faults.append(text)
                    lost.update(failing)
                    replanned = self._replan(params, state, last_out, tick, lost, text)
                    if isinstance(replanned, str):
                        exit_code, reason = EXIT_ABORTED, f"{text}; {replanned}"
                        self._event("error", f"abort: {reason}", tick)
                        self.motors.stop_all(wait=0.0)
                        break
                    params, state = replanned
            else:
                fault_since = None
            if overrun_streak >= prof.safety.overrun_streak:
                hold = f"{overrun_streak} loop overruns in a row"
            if jitter > prof.safety.max_position_age_s:
                # the whole process was away (stopped, swapped out): what the readers hand over now was
                # buffered meanwhile and carries the time it was read, not the time it was measured
                stalled_until = tick + prof.safety.max_position_age_s
                stall_text = f"the loop stalled for {jitter:.1f} s"
            if tick < stalled_until:
                hold = f"{stall_text}: inputs not trusted for {prof.safety.max_position_age_s:g} s"
            if cfg.lockstep is not None and cfg.lockstep.error is not None:
                exit_code, reason = EXIT_ABORTED, f"lockstep with the mock vessel lost: {cfg.lockstep.error}"
                self.motors.stop_all(wait=0.0)
                self._event("error", f"abort: {reason}", tick)
                break
            if self.recorder is not None and getattr(self.recorder, "failed", False):
                exit_code, reason = EXIT_ABORTED, f"recording failed: {self.recorder.error}"
                self.motors.stop_all(wait=0.0)
                self._event("error", f"abort: {reason}", tick)
                break
            manual = None
            if operator is not None:
                command = operator.poll()
                if command.mode == STOP:
                    reason = "stopped by the operator"
                    self._event("info", reason, tick)
                    break
                if command.hold_count != holds_asked:
                    holds_asked = command.hold_count
                    here = last_out.estimate.p if last_out is not None and last_out.estimate is not None else start
                    params = self._station_keep(params, np.array(here, dtype=float), tick, "the operator pressed h")
                if command.mode == MANUAL:
                    manual = command.demand
                    self.status.operator = (f"manual: surge {manual[0]:+.1f} N, sway {manual[1]:+.1f} N, yaw "
                                            f"{manual[2]:+.1f} N·m (τ̄_net {prof.tau_bar_net:.1f} N)")
                else:
                    p_d = params.reference.sample(0.0).p_d
                    self.status.operator = (f"station keeping at N {p_d[0]:.1f} m, E {p_d[1]:.1f} m, "
                                            f"ψ {math.degrees(p_d[2]) % 360:.0f}°")
            inputs = Inputs(tuple(fixes), tuple(headings), hold, manual)
            t0, cpu0 = time.perf_counter(), time.thread_time()
            state, out = step(params, state, inputs, tick)
            step_s = time.perf_counter() - t0
            # the step's own CPU time: the wall time also holds what other threads (the recorder's writer, the
            # drivers) ran meanwhile, the interpreter being one at a time
            step_cpu_s = time.thread_time() - cpu0
            self.status.step_cpu_us = step_cpu_s * 1e6
            last_out = out
            tau = out.tau if out.abort is None else zero
            commands = self.motors.command(tau)
            # the drivers' writer threads were just woken: hand them the interpreter now, so the command is on
            # its way while this thread records the cycle, not a switch interval later (0.6 → 0.3–0.5 ms median)
            time.sleep(0)
            if fixes and epoch is not None and (last_commands is None or not np.array_equal(commands, last_commands)):
                awaiting = (epoch, tick)
            last_commands = commands
            self._record_inputs(tick, epochs_done, heading_items)
            epochs_done, heading_items = [], []
            for watch, device in ((gps_watch, self.gps), (compass_watch, self.compass)):
                change = watch.update(tick, device.counts)
                if change is not None:
                    self._event(*change, tick)
                    if change[0] == "warning" and f"{watch.device} input damaged" not in faults:
                        faults.append(f"{watch.device} input damaged")
            self._record_tick(k, tick, wall_start, inputs, out, tau, commands, step_s, jitter, overrun_streak > 0,
                              step_cpu_s)
            for level, text in out.events:
                self._event(level, text, tick)
                if level != "info" and text not in faults and "rejected" not in text:
                    faults.append(text)
            for ev in self.motors.events():
                self._write(records.MOTOR_ACK, tick, records.motor_ack(tick, ev.device, ev.kind, ev.detail))
                level = MOTOR_EVENT_LEVELS.get(ev.kind)
                if level is not None:  # a controller going away, coming back, or stopping its motors itself
                    self._event(level, f"{ev.device}: {ev.kind.replace('_', ' ')}: {ev.detail}", tick)
            cycles += 1
            held += out.hold is not None
            if out.allocation is not None and np.any(out.allocation.saturated):
                saturated += 1
            if out.estimate is not None and manual is None:
                e = out.estimate.p - out.reference.p_d
                e[2] = wrap_angle(float(e[2]))
                errors.append(e)
            if out.abort is not None:
                exit_code, reason = EXIT_ABORTED, out.abort
                self.motors.stop_all(wait=0.0)
                break
            if out.phase.kind == "done":
                if not cfg.hold_at_end:
                    break
                holding_at_end = tick
                params = self._station_keep(params, np.array(out.reference.p_d, dtype=float), tick,
                                            "the mission is done (--hold-at-end): until stopped")
            # timing: an overrun is a cycle whose work ran past the next tick
            done = self.clock.now()
            if done > scheduled + period:
                overrun_streak += 1
                skipped = int((done - scheduled) // period)
                missed += skipped
                k += skipped
            else:
                overrun_streak = 0
            shift = aligner.shift(anchor) if aligner is not None and fixes else None
            if shift is not None:
                anchor += shift
                if abs(shift) > period / 8:  # the small moves that follow arrival jitter are not news
                    self._event("info", f"tick phase moved {shift / self._k * 1e3:+.1f} ms to follow the GPS "
                                "fix arrivals", tick)
            if done - last_status >= self.status_period_s * self._k and self._status_due():
                last_status = done
                self._update_status(out, last_fix_info, jitter, step_s, missed, faults)
                self.on_status(self.status)
            k += 1
        if self._stop.is_set() and self._stop_reason is not None:
            reason, exit_code = self._stop_reason
            if holding_at_end is not None and exit_code in (EXIT_SIGINT, EXIT_SIGTERM):
                # stopping the final station keeping is how such a run ends: the mission's verdict stands
                self._event("info", f"station kept at the last waypoint for {tick - holding_at_end:.1f} s, "
                            f"then {reason}", tick)
                exit_code, reason = EXIT_COMPLETED, "mission complete"
        if epochs_done or heading_items:  # a cycle that ended before its command
            self._record_inputs(tick, epochs_done, heading_items)
        for done in self._epochs.flush():  # the last receiver epoch, as far as it came
            self._record_fix(self.clock.now(), *done)
        self._stop_everything()
        if exit_code == EXIT_COMPLETED and operator is None:
            exit_code, reason = self._verdict(errors)
        self._event("info" if exit_code == 0 else "warning", f"run ended: {reason}")
        return self._finish(exit_code, reason, errors, cycles, missed, saturated, held, faults, latencies)

    def _replan(self, params, state, last_out: StepOutput | None, tick: float, lost: set[int],
                why: str):
        """Thruster loss, as dynamic positioning handles it: leave the ``lost`` thrusters out of the allocation
        and, if the rest still positively span R³, plan what is left of the mission from the current estimate
        with the reduced capability. Returns (params, state) for this tick on, or the reason it cannot go on."""
        cfg, prof = self.config, self.config.profile
        names = ", ".join(prof.thrusters[i].name for i in sorted(lost))
        if last_out is None or last_out.estimate is None:
            return "no position estimate to re-plan from"
        tr = tick - params.t_start
        ph = params.reference.phase(tr)
        first, holds = remaining_mission(ph.kind, ph.index, ph.t_end, tr, self._holds_now)
        start = np.array(last_out.estimate.p, dtype=float)
        time_left = params.time_limit_s - tr
        try:
            params, state = replan(prof, params, state, waypoints_ned=self._waypoints[self._first + first:],
                                   holds=holds, start_pose=start, t_start=tick, time_limit_s=time_left, lost=lost,
                                   method=cfg.method)
        except AsvopsError as exc:
            return str(exc)
        reference = params.reference
        self._first += first
        self._holds_now = holds
        was, now = prof.tau_bar_net, tau_bar_net(prof.B, params.allocator.tau_max)
        f = self.frame
        self._write(records.PLAN, tick, records.plan(tick, start.tolist(), cfg.method, f.lat0, f.lon0, f.north,
                                                     f.declination_deg, reference.duration,
                                                     first_waypoint=self._first, holds_s=holds,
                                                     disabled_thrusters=lost, time_limit_s=time_left,
                                                     reason=why))
        self._record_view(tick, plan=start)
        self._event("warning", f"{why}: {names} left out of the allocation; the rest of the mission "
                    f"({len(reference.legs)} legs, {reference.duration:.0f} s) re-planned from "
                    f"({start[0]:.1f} m, {start[1]:.1f} m) with τ̄_net {now:.1f} N (was {was:.1f} N)", tick)
        self.status.tau_bar_net = now
        self.status.degraded = f"without {names}: τ̄_net {now:.1f} of {was:.1f} N"
        return params, state

    def _wait_for_tick(self, tick: float, early: float) -> bool:
        """Sleep until clock time ``tick``, or until a GPS fix arrives within ``early`` of it (then return at
        once, so the fix is used the moment it is there). True when the run was told to stop."""
        while True:
            left = tick - self.clock.now()
            if self._stop.is_set() or left <= 0:
                break
            if self._wake.wait(left):
                self._wake.clear()
                if not self._stop.is_set() and self.clock.now() >= tick - early:
                    break
        self.clock.settle()  # lockstep: everything due by now is handled before the tick reads its inputs
        return self._stop.is_set()

    def _status_due(self) -> bool:
        """In lockstep at any pace the dashboard still changes at most a few times a wall second: it is for a
        person (nothing recorded depends on it)."""
        if self.config.lockstep is None:
            return True
        wall = time.monotonic()
        if wall - self._last_status_wall < self.status_period_s:
            return False
        self._last_status_wall = wall
        return True

    def _on_gps(self, item) -> None:
        if isinstance(item, Received) and isinstance(item.message, NmeaFix) and not item.message.repeat:
            self._wake.set()

    def _record_inputs(self, tick: float, epochs: list, heading_items: list) -> None:
        """A cycle's receiver epochs and compass headings, recorded at ``tick`` once its command is out. A
        fix → command path that also built these records would be that much slower: after the loop has slept,
        the caches are cold and each record costs tens of µs."""
        for done in epochs:
            self._record_fix(tick, *done)
        for item, h in heading_items:
            msg = item.message
            self._write(records.HEADING, tick, records.heading(item.time, msg.degrees, msg.reference, h.psi, msg.mode),
                        self._measured(item, self.compass))

    def _record_fix(self, t: float, fix: NmeaFix, arrival: float, measured: float) -> None:
        """A receiver epoch, merged from all its sentences, recorded at ``t`` (it was measured at ``measured``)."""
        self._write(records.GPS_DETAIL, t, records.gps_detail(arrival, fix), measured)
        if fix.has_fix:
            sigma = (fix.hdop or 1.0) * self.config.profile.estimation.sigma_pos_m
            self._write(records.LOCATION_FIX, t, records.location_fix(self._ns(measured), fix, sigma), measured)

    def _record_tick(self, index: int, tick: float, started: float, inputs: Inputs, out: StepOutput,
                     tau: np.ndarray, commands: np.ndarray, step_s: float, jitter: float, overrun: bool,
                     step_cpu_s: float) -> None:
        """A cycle's messages, built on the recorder's thread from the cycle's own values: the inputs and the
        step's output are frozen, ``tau`` and ``commands`` are not changed after the cycle."""
        self._command_seq = index + 1
        if self.recorder is None:
            return
        t_ns, wiring = self._ns(tick), self.config.ports.wiring

        def build() -> list:
            return [*records.tick_messages(index, tick, t_ns, started, inputs, out, tau, commands, wiring, step_s,
                                           jitter, overrun, step_cpu_s), *self._view_messages(tick, t_ns, out=out,
                                                                                               tau=tau)]

        self.recorder.write_later(t_ns, build)

    def _record_view(self, t: float, *, plan=None, station_keeping: bool = False) -> None:
        """The Map's and the 3D panel's channels of a plan, from the pose ``plan`` (to the waypoints from
        self._first on), built on the recorder's thread like a tick's."""
        if self.recorder is None:
            return
        t_ns, first = self._ns(t), self._first
        self.recorder.write_later(t_ns, lambda: self._view_messages(t, t_ns, plan=plan, first=first,
                                                                    station_keeping=station_keeping))

    def _view_messages(self, t: float, t_ns: int, *, out: StepOutput | None = None, tau=None, plan=None,
                       first: int = 0, station_keeping: bool = False) -> list:
        """The Map's and the 3D panel's messages (asvops.runtime.views), on the recorder's thread only. They only
        show the run: if they fail, they are switched off with an event, and the run goes on."""
        if self._view is False:
            return []
        try:
            if self._view is None:
                self._view = RunView(self.config.profile, self.config.mission, self.frame)
            return (self._view.plan(t_ns, plan, first, station_keeping) if plan is not None
                    else self._view.tick(t, t_ns, out, tau))
        except Exception as exc:
            self._view = False
            text = (f"the map and 3D view channels failed ({type(exc).__name__}: {exc}) and are switched off; "
                    "the run goes on")
            log.warning("%s", text)
            return [(records.EVENTS, records.event(t_ns, "warning", text))]

    def _update_status(self, out: StepOutput, gps_info: str, jitter: float, step_s: float, missed: int,
                       faults: list[str]) -> None:
        s = self.status
        s.t = out.t
        s.mission_t = out.t - self._mission_t0
        ph = out.phase
        s.phase = ph.text if self.config.operator is None else "joystick"
        s.hold = out.hold
        if out.estimate is not None:
            p = out.estimate.p
            s.pose = (float(p[0]), float(p[1]), float(p[2]))
            e = p - out.reference.p_d
            manual = self.config.operator is not None and self.config.operator.poll().mode == MANUAL
            s.error = None if manual else (float(e[0]), float(e[1]), wrap_angle(float(e[2])))  # no reference
            s.gps_age = out.estimate.position_age
            s.compass_age = out.estimate.heading_age
        if out.control is not None:
            s.tau_net = tuple(out.control.tau_net.tolist())
            s.d_hat = tuple(out.control.d_hat.tolist())
        if out.allocation is not None:
            s.alloc_us = out.allocation.solve_time_s * 1e6
        s.tau = tuple(out.tau.tolist())
        s.gps = gps_info
        s.jitter_ms = jitter / self._k * 1e3
        s.step_us = step_s * 1e6
        s.missed = missed
        s.faults = list(faults[-5:])
        if self.recorder is not None:
            try:
                s.recording_bytes = int(self.recorder.size_bytes())
            except Exception:
                pass

    def _stop_everything(self) -> None:
        motors = self.motors
        if motors is not None:
            try:
                acked = motors.stop_all(wait=max(0.2, 1.0 / self._k))
                t = self.clock.now()
                zero = np.zeros(motors.n)
                self._write(records.COMMAND, t, records.motor_command(t, zero, np.zeros(motors.n, dtype=int),
                                                                      self.config.ports.wiring, self._command_seq))
                self._event("info" if acked else "warning",
                            "all thrusters zeroed" + ("" if acked else " (not every zero was acknowledged)"), t)
            except Exception as exc:
                log.error("stopping the motors failed: %s", exc)

    def _close_devices(self) -> None:
        for dev in (self.gps, self.compass):
            if dev is not None:
                try:
                    dev.close()
                except Exception:
                    pass
        if self.motors is not None:
            try:
                self.motors.close()
            except Exception:
                pass

    def _verdict(self, errors: list) -> tuple[int, str]:
        """A mission that reached its end: complete only when its final error is within the tolerance."""
        m = self.config.mission
        tracked = tracking_errors(errors, self.config.profile.rate_hz)
        if tracked is None or tracked.within(m.tolerance_m, m.tolerance_deg):
            return EXIT_COMPLETED, "mission complete"
        n, e, _ = tracked.final_mean
        return EXIT_OUT_OF_TOLERANCE, (f"mission ended outside its tolerance: final error {math.hypot(n, e):.2f} m, "
                                       f"{tracked.final_abs_error['heading']:.1f}° (tolerance {m.tolerance_m:g} m, "
                                       f"{m.tolerance_deg:g}°)")

    def _finish(self, exit_code: int, reason: str, errors: list, cycles: int, missed: int, saturated: int = 0,
                held: int = 0, faults: list | None = None, latencies: list | None = None) -> RunSummary:
        tracked = tracking_errors(errors, self.config.profile.rate_hz)
        if tracked is not None:
            max_err, rms, final = tracked.max_abs_error, tracked.rms_error, tracked.final_abs_error
            within = tracked.within(self.config.mission.tolerance_m, self.config.mission.tolerance_deg)
        else:
            max_err = rms = {a: None for a in ("north", "east", "heading")}
            final, within = None, None
        period = 1.0 / self.config.profile.rate_hz
        summary = RunSummary(exit_code=exit_code, reason=reason, duration_s=cycles * period, cycles=cycles,
                             missed_cycles=missed, max_abs_error=max_err, rms_error=rms, final_abs_error=final,
                             saturated_fraction=saturated / cycles if cycles else 0.0,
                             hold_fraction=held / cycles if cycles else 0.0, faults=list(faults or []),
                             recording=str(self.config.log_path), recording_bytes=0, within_tolerance=within,
                             command_latency_s=({"median": float(np.median(latencies)), "max": float(max(latencies)),
                                                 "count": len(latencies)} if latencies else None),
                             clock="lockstep" if self.config.lockstep is not None else "wall",
                             outcome=OUTCOMES.get(exit_code, "stopped"))
        rec = self.recorder
        if rec is not None:
            try:
                rec.close(records.summary(summary), log_time_ns=self._ns(self.clock.now()))
                summary.recording_bytes = int(Path(self.config.log_path).stat().st_size)
            except Exception as exc:
                log.error("closing the recording failed: %s", exc)
        return summary

"""A simulated vessel behind pseudo-terminals: the truth plant, moved by what the motor emulators are told, seen
through an emulated GPS and compass.

    vessel = MockVessel("usna-sim", "paper-sim-move", VesselOptions(speed=10, gps_rate_hz=10))
    paths = vessel.start()   # {"gps": "/dev/pts/5", "compass": "/dev/pts/6", "roboteq": ["/dev/pts/7", …]}
    ...                      # open the paths with the real drivers
    vessel.truth()           # where the vessel really is (simulated time, pose, velocity, thrust)
    vessel.stop()            # closes the ptys, removes the symlinks and the ports file

One device per pty: the GPS, the compass, and either one AX3500 per controller (as many as the profile's
``[[devices.roboteq.ports]]``, or as the thrusters' ``controller`` indices need) or one Rabbit hub (``wiring``;
default the profile's ``devices.motors``).

**One scaled clock.** Simulated time is ``speed`` × the wall time since :meth:`MockVessel.start`. The plant, the
GPS epochs, the compass output and every emulator's timers (the AX3500's 1 s serial watchdog, the hub's
watchdog and status period) run on it, so at ``speed=10`` a 1 s watchdog lasts 0.1 s of wall time and a driver
must command at least that often.

**One thread.** It steps the plant (:mod:`asvops.core.plant`, with the thruster lag) in fixed simulated steps
(``step_s``, 10 ms), emits each GPS epoch and compass sentence as the plant passes its time (positions
interpolated within the step), and services every pty master with ``select`` and non-blocking I/O: output
nobody reads is dropped once the pty buffer is full, as a real device's would be; nothing ever blocks.

**From commands to thrust.** Per thruster, the power applied on its wired channel (AX3500: signed −1..1; with
``forward_upper`` a positive value is forward thrust, and the reverse direction of a unidirectional thruster
makes no thrust; hub: its per-mille share) goes through the thruster's thrust map (its measured ``curve``, or
linear up to ``tau_max``) to newtons, the ``tau_cmd`` of the plant.

**What the sensors say.** The GPS reports the antenna (the profile's ``lever_arm_m``) in lat/lon through the
mission's :class:`~asvops.geo.LocalFrame` (so a magnetic-north frame is rotated by the declination), as GGA,
RMC, VTG and GST with real checksums (or any of GGA, RMC, GLL, GNS, VTG, GST: ``gps_sentences``). The compass
sends HDM (magnetic: the frame heading turned back to magnetic degrees, ``true = frame + rotation``,
``magnetic = true − declination``) or HDT, as the profile's ``compass_reference`` says (or THS, true, as a
gyro would: ``compass_sentence``), and answers the C100's ``=``-commands.

**GPS noise default.** Gaussian noise, per axis, in metres RMS, time-correlated as a first-order Gauss-Markov
process with ``gps_noise_tau_s`` (default 0: white noise, fix to fix; differential GPS errors really drift over
minutes, e.g. 60 s). Unless given, it is
:data:`DEFAULT_GPS_NOISE_M` for the profile's name (1.0 m for ``usna-openwater``, the Pathfinder's ±1 m) and 0
for every other profile, so tests and the simulation profiles see exact positions. It is deliberately not taken
from ``estimation.sigma_pos_m``: that is what the estimator *assumes*, and a mock that always agreed with it
could not show a mistuned filter.

Faults (:mod:`mock_devices.faults`) start and end at their simulated times; each start and end is logged (the
``mock_devices.vessel`` logger, and as JSON lines to ``log_path``) and kept in :attr:`MockVessel.events`.

**Ports file** (``ports_file``): ``{"gps": PATH, "compass": PATH, "roboteq": [PATH, …]}`` (or ``"rabbit": PATH``
instead of ``"roboteq"``) plus ``"pid"`` and ``"speed"``, written atomically (a temp file renamed over it), so a
reader polling for it never sees half a file. **Link dir** (``link_dir``): one symlink per device, ``gps``,
``compass``, ``roboteq0``…, ``rabbit``, so a profile can name stable paths. A ``port_close`` fault removes the
device's symlink while the port is gone (as udev does for an unplugged adapter) and points it at the new pty
when the port comes back; the ports file keeps the old path until then and is rewritten with the new one. Both
are removed by :meth:`MockVessel.stop`.

Every pty's line speed is parked on 50 baud between clients (:meth:`_Device.guard_termios`): Linux refuses a
``tcsetattr`` whose only changes are ones a pty cannot make (7 bits, parity), so without it a second open of
an AX3500 port at 7E1 fails.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import os
import select
import termios
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from asvops.core.model import RigidBody
from asvops.core.plant import PlantParams, PlantState, initial_state
from asvops.core.plant import step as plant_step
from asvops.devices.thrust_map import ThrustMap
from asvops.errors import InputError
from asvops.geo import LocalFrame
from asvops.profiles import Mission, Profile, load_mission, load_profile
from mock_devices.faults import Fault, FaultSchedule, make_fault
from mock_devices.nmea_emulators import SENTENCES as GPS_SENTENCES
from mock_devices.nmea_emulators import GpsEmulator, GpsFormat, GpsState, KvhC100Emulator
from mock_devices.ptys import Pty, append_capped, open_pty
from mock_devices.rabbit import RabbitHubEmulator
from mock_devices.roboteq import AX3500Emulator

__all__ = ["DEFAULT_GPS_NOISE_M", "MockVessel", "Truth", "VesselOptions", "compass_reading"]

log = logging.getLogger(__name__)

#: GPS noise (m RMS per axis) by profile name when none is given; every other profile gets 0.
DEFAULT_GPS_NOISE_M: dict[str, float] = {"usna-openwater": 1.0}

_MAX_STEPS = 500  # plant steps per loop pass before the steps get longer (catching up after a stall)


def compass_reading(psi: float, frame: LocalFrame, reference: str) -> float:
    """What a compass reads, in degrees [0, 360), for the heading ``psi`` (radians) in ``frame``.

    The frame's x axis lies ``rotation`` clockwise of true north (the declination for a magnetic-north frame,
    else 0), so true = ψ + rotation; magnetic north lies ``declination`` clockwise of true north, so
    magnetic = true − declination. The inverse of :meth:`LocalFrame.heading`.
    """
    rotation = frame.declination_deg if frame.north == "magnetic" else 0.0
    true_deg = math.degrees(psi) + rotation
    if reference == "magnetic":
        return (true_deg - frame.declination_deg) % 360.0
    if reference == "true":
        return true_deg % 360.0
    raise InputError(f"reference: expected 'magnetic' or 'true', got {reference!r}")


@dataclass(frozen=True)
class VesselOptions:
    """How the mock vessel differs from its profile, and how it is served. Everything has a default.

    Truth: ``truth_drag`` (ten coefficients) or ``truth_drag_scale`` × the profile's, ``truth_mass_scale``,
    ``lag_s`` (thruster time constant), ``current_ned`` (m/s), ``wind_ned`` (N, N, N·m). Sensors:
    ``gps_noise_m`` (None: :data:`DEFAULT_GPS_NOISE_M`), ``compass_noise_deg``, rates (None: the profile's
    ``devices`` rates), the GPS sentences and the minute decimals they print (6: 2 mm, so quantisation never
    hides a tank-sized motion), the fix quality/satellites/HDOP, ``compass_sentence`` (None: HDM for a
    magnetic ``compass_reference``, else HDT; THS is a true heading as HDT). Geometry: ``origin`` (lat, lon;
    required when there is no mission or the mission's origin is the first fix), ``declination_deg`` (without
    a mission), ``start`` (north m, east m, heading deg; default the mission's). Serving: ``wiring``, ``speed``,
    ``step_s`` (simulated), ``poll_s`` (wall), ``faults``, ``ports_file``, ``link_dir``, ``log_path``,
    ``io_log_path`` (every byte in and out, one line per chunk: ``monotonic_ns device rx|tx hex``, for latency
    measurements: the monotonic clock is the one every process on the machine shares), ``utc0`` (GPS time at
    t = 0; default the wall clock at start).
    """

    wiring: str | None = None
    speed: float = 1.0
    step_s: float = 0.01
    poll_s: float = 0.002
    truth_drag: tuple[float, ...] | None = None
    truth_drag_scale: float = 1.0
    truth_mass_scale: float = 1.0
    lag_s: float = 0.2
    current_ned: tuple[float, float] = (0.0, 0.0)
    wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gps_noise_m: float | None = None
    gps_noise_tau_s: float = 0.0
    compass_noise_deg: float = 0.1  # a C100 jitters in its last digit (0.1°); a frozen one does not
    gps_rate_hz: float | None = None
    compass_rate_hz: float | None = None
    gps_sentences: tuple[str, ...] = ("GGA", "RMC", "VTG", "GST")
    gps_minute_decimals: int = 6
    gps_quality: int = 2
    gps_satellites: int = 9
    gps_hdop: float = 0.9
    compass_sentence: str | None = None
    seed: int = 0
    origin: tuple[float, float] | None = None
    declination_deg: float = 0.0
    start: tuple[float, float, float] | None = None
    utc0: _dt.datetime | None = None
    n_roboteq: int | None = None
    ax3500_boot_mode: str = "serial"
    faults: tuple[Fault, ...] = ()
    ports_file: Path | str | None = None
    link_dir: Path | str | None = None
    log_path: Path | str | None = None
    io_log_path: Path | str | None = None


@dataclass(frozen=True)
class Truth:
    """A snapshot of the truth: simulated time ``t``, pose ``p`` (north m, east m, heading rad in the mission
    frame), body velocity over ground ``nu``, the thrust each thruster makes (``tau``, after the lag) and is
    commanded (``tau_cmd``), the centre of mass in ``lat``/``lon`` and what a noise-free compass would read."""

    t: float
    p: np.ndarray
    nu: np.ndarray
    tau: np.ndarray
    tau_cmd: np.ndarray
    lat: float
    lon: float
    heading_deg: float
    compass_deg: float


class _Device:
    """One pty-served device: its current pty (None while closed), byte logs, counters."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.pty: Pty | None = None
        self.rx = bytearray()
        self.tx = bytearray()
        self.dropped = 0
        self.paths: list[str] = []  # every path it had, the current one last
        self.on_io: Callable[[str, str, bytes], object] | None = None  # (device, "rx"|"tx", bytes), as it happens
        # lockstep (mock_devices.lockstep): output goes onto the simulated wire, and reaches the pty (put) when
        # its last bit would have
        self.schedule: Callable[[bytes], object] | None = None

    @property
    def path(self) -> str | None:
        return self.pty.path if self.pty is not None else None

    def open(self) -> None:
        self.pty = open_pty()
        os.set_blocking(self.pty.master, False)
        self.paths.append(self.pty.path)
        self.guard_termios()

    def close(self) -> None:
        if self.pty is not None:
            self.pty.close()
            self.pty = None

    def guard_termios(self) -> None:
        """Park the slave's line speed on 50 baud after each client has configured it.

        A pty silently ignores byte size and parity, and Linux then refuses (EINVAL) a later ``tcsetattr`` whose
        only requested changes are ones it cannot make: without this, a second open of an AX3500 port at 7E1
        (a reconnect, ``devices check`` then the loop) fails in pyserial. With the speed parked on a value no
        client asks for, every client's settings include a real change. Speed means nothing on a pty."""
        if self.pty is None:
            return
        try:
            attrs = termios.tcgetattr(self.pty.slave)
            if attrs[4] != termios.B50 or attrs[5] != termios.B50:
                attrs[4] = attrs[5] = termios.B50
                attrs[2] = (attrs[2] & ~termios.CBAUD) | termios.B50
                termios.tcsetattr(self.pty.slave, termios.TCSANOW, attrs)
        except (termios.error, OSError):
            pass

    def read(self) -> bytes:
        if self.pty is None:
            return b""
        data = self.pty.read()
        append_capped(self.rx, data)
        if self.on_io is not None and data:
            self.on_io(self.name, "rx", data)
        return data

    def write(self, data: bytes) -> None:
        if not data:
            return
        if self.pty is None:
            self.dropped += len(data)
            return
        if self.schedule is not None:
            self.schedule(data)
            return
        self.put(data)

    def put(self, data: bytes) -> int:
        """Write ``data`` to the pty now; returns how many bytes it took (the rest is dropped)."""
        if self.pty is None:
            self.dropped += len(data)
            return 0
        append_capped(self.tx, data)
        if self.on_io is not None:
            self.on_io(self.name, "tx", data)
        n = self.pty.write(data)
        self.dropped += len(data) - n  # a full buffer (nobody reading): the rest is lost, as on a UART
        return n


def _check_options(o: VesselOptions) -> None:
    def need(ok: bool, name: str, expected: str, value: object) -> None:
        if not ok:
            raise InputError(f"{name}: expected {expected}, got {value!r}")

    need(o.wiring in (None, "roboteq", "rabbit"), "wiring", "'roboteq' or 'rabbit'", o.wiring)
    need(0 < o.speed <= 1000, "speed", "a factor in (0, 1000]", o.speed)
    need(0 < o.step_s <= 0.1, "step_s", "a simulated step in (0, 0.1] s", o.step_s)
    need(0 < o.poll_s <= 0.1, "poll_s", "a wall-clock poll period in (0, 0.1] s", o.poll_s)
    need(0 < o.truth_drag_scale < 100, "truth_drag_scale", "a factor in (0, 100)", o.truth_drag_scale)
    need(0 < o.truth_mass_scale < 100, "truth_mass_scale", "a factor in (0, 100)", o.truth_mass_scale)
    need(o.lag_s >= 0 and math.isfinite(o.lag_s), "lag_s", "a time constant >= 0", o.lag_s)
    if o.truth_drag is not None:
        need(len(o.truth_drag) == 10 and all(math.isfinite(x) and x >= 0 for x in o.truth_drag),
             "truth_drag", "ten drag coefficients >= 0", o.truth_drag)
    need(len(o.current_ned) == 2 and all(map(math.isfinite, o.current_ned)), "current_ned",
         "(north, east) in m/s", o.current_ned)
    need(len(o.wind_ned) == 3 and all(map(math.isfinite, o.wind_ned)), "wind_ned", "(N, N, N·m)", o.wind_ned)
    for name in ("gps_noise_m", "compass_noise_deg"):
        v = getattr(o, name)
        need(v is None or (v >= 0 and math.isfinite(v)), name, "a noise level >= 0", v)
    for name in ("gps_rate_hz", "compass_rate_hz"):
        v = getattr(o, name)
        need(v is None or 0.01 <= v <= 50, name, "a rate in [0.01, 50] Hz", v)
    need(bool(o.gps_sentences) and all(s in GPS_SENTENCES for s in o.gps_sentences),
         "gps_sentences", f"some of {', '.join(GPS_SENTENCES)}", o.gps_sentences)
    need(0 <= o.gps_minute_decimals <= 8, "gps_minute_decimals", "0..8", o.gps_minute_decimals)
    need(1 <= o.gps_quality <= 8, "gps_quality", "a GGA quality 1..8", o.gps_quality)
    need(0 <= o.gps_satellites <= 99, "gps_satellites", "0..99", o.gps_satellites)
    need(0 < o.gps_hdop <= 99.9, "gps_hdop", "an HDOP in (0, 99.9]", o.gps_hdop)
    need(o.compass_sentence in (None, "HDM", "HDT", "THS"), "compass_sentence", "'HDM', 'HDT' or 'THS'",
         o.compass_sentence)
    need(o.ax3500_boot_mode in ("serial", "rc"), "ax3500_boot_mode", "'serial' or 'rc'", o.ax3500_boot_mode)
    need(o.n_roboteq is None or 1 <= o.n_roboteq <= 64, "n_roboteq", "1..64 controllers", o.n_roboteq)
    if o.start is not None:
        need(len(o.start) == 3 and all(map(math.isfinite, o.start)), "start", "(north m, east m, heading deg)",
             o.start)


class MockVessel:
    """The simulated vessel (module notes). ``profile``: a Profile or a profile name/path (None: the
    mission's); ``mission``: a Mission, a name/path or None (then ``options.origin`` is required)."""

    def __init__(self, profile: Profile | str | Path | None, mission: Mission | str | Path | None = None,
                 options: VesselOptions | None = None, *,
                 on_event: Callable[[dict], object] | None = None) -> None:
        options = options or VesselOptions()
        _check_options(options)
        if isinstance(mission, (str, Path)):
            mission = load_mission(mission)
        if profile is None:
            if mission is None:
                raise InputError("a mock vessel needs a profile or a mission")
            profile = mission.profile()
        elif isinstance(profile, (str, Path)):
            profile = load_profile(profile)
        self.profile: Profile = profile
        self.mission: Mission | None = mission
        self.options = options
        self.on_event = on_event
        self.frame = self._make_frame()
        self.wiring = options.wiring or profile.devices.motors
        self.speed = float(options.speed)

        # the truth plant
        body = profile.body
        k = options.truth_mass_scale
        truth_body = RigidBody(body.m_u * k, body.m_v * k, body.m_rv * k, body.I_r * k)
        drag = (np.array(options.truth_drag, float) if options.truth_drag is not None
                else np.asarray(profile.drag, float) * options.truth_drag_scale)
        self.params = PlantParams(truth_body, drag, np.asarray(profile.B, float), np.asarray(profile.tau_max, float),
                                  lag_s=options.lag_s, current_ned=tuple(options.current_ned),
                                  wind_ned=tuple(options.wind_ned))
        start = options.start or (mission.start if mission is not None else (0.0, 0.0, 0.0))
        self.start_pose = (float(start[0]), float(start[1]), math.radians(float(start[2])))
        self._state: PlantState = initial_state(self.params, self.start_pose)
        self._prev: PlantState = self._state
        self.maps: list[ThrustMap | None] = []
        for t in profile.thrusters:
            if t.curve is not None:
                self.maps.append(ThrustMap(np.array(t.curve.duty), np.array(t.curve.thrust_n)))
            elif t.tau_max_n > 0:
                self.maps.append(ThrustMap.linear(t.tau_max_n))
            else:
                self.maps.append(None)
        self._tau_cmd = np.zeros(len(profile.thrusters))
        self._duty_key: tuple | None = None
        self._power_state: tuple | None = None

        # the sensors
        name = profile.name
        self.gps_noise_m = (options.gps_noise_m if options.gps_noise_m is not None
                            else DEFAULT_GPS_NOISE_M.get(name, 0.0))
        self.gps_rate_hz = float(options.gps_rate_hz or profile.devices.gps_rate_hz)
        sentence = options.compass_sentence or ("HDM" if profile.devices.compass_reference == "magnetic" else "HDT")
        self.compass_reference = "magnetic" if sentence == "HDM" else "true"
        compass_rate = float(options.compass_rate_hz or profile.devices.compass_rate_hz)
        per_minute = min(600, max(1, round(compass_rate * 60.0)))
        if per_minute != round(compass_rate * 60.0):
            log.warning("compass rate %g Hz is outside the C100's 1..600 per minute: using %d per minute",
                        compass_rate, per_minute)
        self._rng = np.random.default_rng([options.seed, 0])
        self._fault_rng = np.random.default_rng([options.seed, 1])
        utc0 = options.utc0 or _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0)
        self.gps = GpsEmulator(self._gps_state, rate_hz=self.gps_rate_hz, utc0=utc0,
                               fmt=GpsFormat(sentences=tuple(options.gps_sentences),
                                             minute_decimals=options.gps_minute_decimals))
        self.compass = KvhC100Emulator(self._compass_heading, sentence=sentence, rate_per_minute=per_minute,
                                       baudrate=profile.devices.compass.baudrate
                                       if profile.devices.compass.baudrate in (4800, 9600) else 4800)
        self._gps_next = 0
        self._last_heading: float | None = None
        self._frozen: float | None = None
        self._jumps_done: set[int] = set()

        # the motors
        n_ctl = max([len(profile.devices.roboteq), max(t.controller for t in profile.thrusters) + 1,
                     options.n_roboteq or 0])
        self.roboteq: list[AX3500Emulator] = []
        self.hub: RabbitHubEmulator | None = None
        if self.wiring == "roboteq":
            self.roboteq = [AX3500Emulator(boot_mode=options.ax3500_boot_mode) for _ in range(n_ctl)]
        else:
            self.hub = RabbitHubEmulator(n_motors=len(profile.thrusters))

        self.devices: dict[str, _Device] = {"gps": _Device("gps"), "compass": _Device("compass")}
        for i in range(len(self.roboteq)):
            self.devices[f"roboteq{i}"] = _Device(f"roboteq{i}")
        if self.hub is not None:
            self.devices["rabbit"] = _Device("rabbit")

        self.schedule = FaultSchedule()
        for f in options.faults:
            self._check_fault(f)
            self.schedule.add(f)

        self.events: deque[dict] = deque(maxlen=10000)
        self.error: BaseException | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wall0: float | None = None
        self._stopped = False
        self._log_file = None
        self._io_log = None
        self._links: dict[str, Path] = {}
        self._made_link_dir = False
        self.ports_file = Path(options.ports_file) if options.ports_file is not None else None
        self.link_dir = Path(options.link_dir) if options.link_dir is not None else None
        #: the io log's time stamps: the monotonic clock every process shares (lockstep: virtual ns)
        self.io_clock_ns: Callable[[], int] = time.monotonic_ns
        #: simulated time when someone else keeps it (lockstep); None: ``speed`` × the wall time since start
        self.virtual_now: Callable[[], float] | None = None

    # ---- set-up ------------------------------------------------------------------------------------------

    def _make_frame(self) -> LocalFrame:
        m, o = self.mission, self.options
        if m is None:
            if o.origin is None:
                raise InputError("origin: a mock vessel without a mission needs an origin (--origin LAT,LON)")
            return LocalFrame(float(o.origin[0]), float(o.origin[1]), "true", float(o.declination_deg))
        if o.origin is not None:
            return m.frame(float(o.origin[0]), float(o.origin[1]))
        if m.origin.first_fix:
            raise InputError(f"{m.source}: the mission's origin is the first fix, so the mock vessel needs to be "
                             "told where it is: give an origin (--origin LAT,LON)")
        return m.frame()

    def _check_fault(self, f: Fault) -> None:
        if f.kind == "port_close" and f.device not in self.devices:
            raise InputError(f"fault {f}: this vessel has no device {f.device!r} (it has "
                             f"{', '.join(self.devices)})")
        if f.kind in ("motor_reject", "motor_silent"):
            if not self.roboteq:
                raise InputError(f"fault {f}: needs the roboteq wiring (this vessel uses the hub)")
            if f.controller >= len(self.roboteq):
                raise InputError(f"fault {f}: controller {f.controller} does not exist (this vessel has "
                                 f"{len(self.roboteq)} AX3500s, 0..{len(self.roboteq) - 1})")
        if f.kind in ("hub_motor_fault", "hub_silent") and self.hub is None:
            raise InputError(f"fault {f}: needs the rabbit wiring (this vessel uses AX3500s)")

    # ---- lifetime ----------------------------------------------------------------------------------------

    def start(self, *, serve: bool = True) -> dict:
        """Open the ptys (and links, ports file, log), start the clock and the thread; returns :meth:`paths`.
        ``serve=False``: no thread and no wall clock; the caller serves the ptys (lockstep)."""
        with self._lock:
            if self._wall0 is not None:
                return self.paths()
            try:
                if self.options.log_path is not None:
                    self._log_file = open(self.options.log_path, "w", encoding="utf-8")
                if self.options.io_log_path is not None:
                    self._io_log = open(self.options.io_log_path, "w", encoding="ascii")
                    for dev in self.devices.values():
                        dev.on_io = self._log_io
                for dev in self.devices.values():
                    dev.open()
                if self.link_dir is not None:
                    if not self.link_dir.exists():
                        self.link_dir.mkdir(parents=True)
                        self._made_link_dir = True
                    for dev in self.devices.values():
                        self._update_link(dev)
                self._wall0 = time.monotonic()
                for i, emu in enumerate(self.roboteq):
                    self.devices[f"roboteq{i}"].write(emu.boot(0.0))
                if self.hub is not None:
                    self.devices["rabbit"].write(self.hub.boot(0.0))
                self._write_ports_file()
                self._event("started", paths=self.paths(), speed=self.speed, wiring=self.wiring,
                            profile=self.profile.name, mission=self.mission.name if self.mission else None,
                            origin=[self.frame.lat0, self.frame.lon0],
                            links={k: str(v) for k, v in self._links.items()})
                for f in self.schedule.faults:
                    self._event("fault_scheduled", **f.describe())
                if serve:
                    self._thread = threading.Thread(target=self._run, name="mock vessel", daemon=True)
                    self._thread.start()
            except BaseException:
                self.stop()
                raise
            return self.paths()

    def stop(self) -> None:
        """Stop the thread, close every pty, remove the symlinks and the ports file. Safe to call twice."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(2.0)
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
            for dev in self.devices.values():
                dev.close()
            for link in self._links.values():
                try:
                    link.unlink()
                except FileNotFoundError:
                    pass
            self._links.clear()
            if self._made_link_dir and self.link_dir is not None:
                try:
                    self.link_dir.rmdir()
                except OSError:
                    pass
            if self.ports_file is not None and self._wall0 is not None:
                try:
                    self.ports_file.unlink()
                except FileNotFoundError:
                    pass
            if self._wall0 is not None:
                self._event("stopped")
            if self._log_file is not None:
                self._log_file.close()
                self._log_file = None
            if self._io_log is not None:
                self._io_log.close()
                self._io_log = None

    def _log_io(self, device: str, direction: str, data: bytes) -> None:
        self._io_log.write(f"{self.io_clock_ns()} {device} {direction} {data.hex()}\n")

    def __enter__(self) -> MockVessel:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ---- what tests and tools read -----------------------------------------------------------------------

    def sim_time(self) -> float:
        """Simulated seconds since :meth:`start` (0 before)."""
        if self.virtual_now is not None:
            return self.virtual_now()
        if self._wall0 is None:
            return 0.0
        return self.speed * (time.monotonic() - self._wall0)

    def wait_until(self, t_sim: float, timeout: float | None = None) -> bool:
        """Sleep until simulated time ``t_sim`` (at most ``timeout`` wall seconds); True if it was reached."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = (t_sim - self.sim_time()) / self.speed
            if left <= 0:
                return True
            if deadline is not None:
                if time.monotonic() >= deadline:
                    return False
                left = min(left, deadline - time.monotonic())
            self._stop.wait(max(min(left, 0.05), 0.0005))
            if self._stop.is_set():
                return self.sim_time() >= t_sim

    def paths(self) -> dict:
        """Device paths in the ports-file form: ``gps``, ``compass`` and ``roboteq`` (a list) or ``rabbit``.
        A device whose port is closed by a fault keeps its last path until the new pty exists."""
        def last(name: str) -> str | None:
            dev = self.devices[name]
            return dev.paths[-1] if dev.paths else None

        out: dict = {"gps": last("gps"), "compass": last("compass")}
        if self.roboteq:
            out["roboteq"] = [last(f"roboteq{i}") for i in range(len(self.roboteq))]
        else:
            out["rabbit"] = last("rabbit")
        return out

    def link(self, device: str) -> Path | None:
        """The stable symlink of ``device`` (``gps``, ``compass``, ``roboteq0``…, ``rabbit``) in ``link_dir``."""
        return None if self.link_dir is None else self.link_dir / device

    def truth(self) -> Truth:
        with self._lock:
            s = self._state
            lat, lon = self.frame.to_latlon(s.p[0], s.p[1])
            return Truth(t=s.t, p=s.p.copy(), nu=s.nu.copy(), tau=s.tau.copy(), tau_cmd=self._tau_cmd.copy(),
                         lat=float(lat), lon=float(lon), heading_deg=math.degrees(s.p[2]) % 360.0,
                         compass_deg=compass_reading(s.p[2], self.frame, self.compass_reference))

    def applied_thrust(self) -> np.ndarray:
        """Newtons per thruster that the motor emulators' applied powers command now."""
        with self._lock:
            return self._command_thrust().copy()

    @property
    def lock(self) -> threading.RLock:
        """Hold it to poke the emulators (``vessel.roboteq[i].faults``, ``vessel.hub.faults``…) safely."""
        return self._lock

    def inject(self, kind: str, *, at_s: float | None = None, duration_s: float | None = None, **args) -> Fault:
        """Schedule a fault while running (``at_s`` None: now); returns it."""
        with self._lock:
            f = make_fault(kind, self.sim_time() if at_s is None else at_s, duration_s, **args)
            self._check_fault(f)
            self.schedule.add(f)
            self._event("fault_scheduled", **f.describe())
            return f

    # ---- events, links, ports file -----------------------------------------------------------------------

    def _event(self, event: str, t: float | None = None, **fields: object) -> None:
        """Record an event at simulated time ``t`` (default: now)."""
        record = {"event": event, "sim_time": round(self.sim_time() if t is None else t, 6), **fields}
        self.events.append(record)
        if self._log_file is not None:
            self._log_file.write(json.dumps(record) + "\n")
            self._log_file.flush()
        details = " ".join(f"{k}={v}" for k, v in fields.items())
        log.info("t=%.3f s %s %s", record["sim_time"], event, details)
        if self.on_event is not None:
            try:
                self.on_event(record)
            except Exception:
                log.exception("on_event callback failed")

    def _update_link(self, dev: _Device) -> None:
        if self.link_dir is None:
            return
        link = self.link_dir / dev.name
        if dev.path is None:
            try:
                link.unlink()
            except FileNotFoundError:
                pass
            return
        tmp = self.link_dir / f".{dev.name}.{os.getpid()}.tmp"
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        os.symlink(dev.path, tmp)
        os.replace(tmp, link)
        self._links[dev.name] = link

    def _write_ports_file(self) -> None:
        if self.ports_file is None:
            return
        data = {**self.paths(), "pid": os.getpid(), "speed": self.speed, "devices": list(self.devices)}
        tmp = self.ports_file.with_name(f".{self.ports_file.name}.{os.getpid()}.tmp")
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.ports_file)

    # ---- the loop ----------------------------------------------------------------------------------------

    def _run(self) -> None:
        next_guard = 0.0
        try:
            while not self._stop.is_set():
                with self._lock:
                    fds = {d.pty.master: d for d in self.devices.values() if d.pty is not None}
                ready: list[int] = []
                if fds:
                    try:
                        ready = select.select(list(fds), [], [], self._timeout())[0]
                    except (OSError, ValueError):
                        ready = []
                else:
                    self._stop.wait(self.options.poll_s)
                with self._lock:
                    if self._stop.is_set():
                        break
                    now = self.sim_time()
                    self._advance(now)
                    for fd in ready:
                        dev = fds[fd]
                        if dev.pty is None or dev.pty.master != fd:
                            continue
                        data = dev.read()
                        if data:
                            self._feed(dev, data, now)
                    self._tick(now)
                    self._transitions(now)
                    wall = time.monotonic()
                    if wall >= next_guard:
                        next_guard = wall + 0.02
                        for dev in self.devices.values():
                            dev.guard_termios()
        except BaseException as e:  # noqa: BLE001 - recorded for the owner, who decides
            self.error = e
            log.exception("mock vessel loop failed")

    def _timeout(self) -> float:
        """Wall seconds to wait for input: the poll period, or less to wake for the next GPS epoch (a real
        receiver's output is locked to its PPS, so the mock's should not jitter by a poll period)."""
        if self._wall0 is None:
            return self.options.poll_s
        # the epoch goes out on the first plant step at or past it, and a step needs a whole dt behind us
        t_sim = max(self._gps_next / self.gps_rate_hz, self._state.t + self.options.step_s)
        wake = self._wall0 + t_sim / self.speed
        return min(self.options.poll_s, max(0.0, wake - time.monotonic()))

    def _advance(self, now: float) -> None:
        """Step the plant up to ``now`` in fixed steps, emitting sensor output as it passes each epoch."""
        dt = self.options.step_s
        while True:
            behind = now - self._state.t
            if behind < dt - 1e-12:
                return
            h = dt if behind < _MAX_STEPS * dt else behind / _MAX_STEPS
            t_next = self._state.t + h
            self._transitions(t_next)
            self._prev = self._state
            self._state = plant_step(self.params, self._state, self._tau_cmd, h)
            self._emit_gps(self._state.t)
            self._emit_compass(self._state.t)

    def _feed(self, dev: _Device, data: bytes, now: float) -> None:
        name = dev.name
        if name == "gps":
            self.gps.feed(data, now)
            return
        if name == "compass":
            if not self.schedule.active("compass_silent", now):
                dev.write(self.compass.feed(data, now))
            return
        emu = self.hub if name == "rabbit" else self.roboteq[int(name[7:])]
        dev.write(emu.feed(data, now))
        if b"\r" in data or b"\n" in data:  # a controller acts on a command at its line end, not before
            self._tau_cmd = self._command_thrust()

    def _tick(self, now: float) -> None:
        for i, emu in enumerate(self.roboteq):
            self.devices[f"roboteq{i}"].write(emu.tick(now))
        if self.hub is not None:
            self.devices["rabbit"].write(self.hub.tick(now))
        self._tau_cmd = self._command_thrust()

    def _command_thrust(self) -> np.ndarray:
        # what the controllers' applied powers are made of, cheap to compare: asked at every physics step
        if self.hub is not None:
            state = (self.hub.faults.fault_bits, *self.hub.commands)
        else:
            state = tuple(p for emu in self.roboteq for p in emu.power.values())
        if state == self._power_state:
            return self._tau_cmd
        self._power_state = state
        if self.hub is not None:
            duties = tuple(self.hub.applied(i) for i in range(len(self.profile.thrusters)))
        else:
            duties = []
            for t in self.profile.thrusters:
                a = self.roboteq[t.controller].applied(t.channel)
                duties.append(max(0.0, a if t.forward_upper else -a))
            duties = tuple(duties)
        if duties != self._duty_key:
            self._duty_key = duties
            self._tau_cmd = np.array([m.thrust_for(d) if m is not None else 0.0
                                      for m, d in zip(self.maps, duties)], dtype=float)
        return self._tau_cmd

    # ---- faults ------------------------------------------------------------------------------------------

    def _transitions(self, t: float) -> None:
        if self.schedule.next_time() > t:
            return
        for phase, f in self.schedule.transitions(t):
            self._event(f"fault_{phase}", t, **f.describe(), scheduled_s=f.at_s if phase == "start" else f.end_s)
            self._apply(f, t)

    def _apply(self, f: Fault, t: float) -> None:
        """Bring the target of ``f`` to what the schedule says at ``t``."""
        def on(kind: str, **match: object) -> list[Fault]:
            return [g for g in self.schedule.active(kind, t) if all(getattr(g, k) == v for k, v in match.items())]

        if f.kind == "port_close":
            dev = self.devices[f.device]
            closed = bool(on("port_close", device=f.device))
            if closed and dev.pty is not None:
                dev.close()
                self._update_link(dev)
                self._event("port_closed", t, device=dev.name, path=dev.paths[-1])
            elif not closed and dev.pty is None and not self._stop.is_set():
                dev.open()
                self._update_link(dev)
                self._write_ports_file()
                self._event("port_opened", t, device=dev.name, path=dev.path)
        elif f.kind in ("motor_reject", "motor_silent"):
            emu = self.roboteq[f.controller]
            emu.faults.reject_all = bool(on("motor_reject", controller=f.controller))
            emu.faults.silent = bool(on("motor_silent", controller=f.controller))
        elif f.kind == "hub_motor_fault":
            bits = 0
            for g in on("hub_motor_fault"):
                bits |= g.bits
            self.hub.faults.fault_bits = bits
            self._tau_cmd = self._command_thrust()
        elif f.kind == "hub_silent":
            self.hub.faults.silent = bool(on("hub_silent"))
        elif f.kind == "compass_freeze" and not on("compass_freeze"):
            self._frozen = None

    # ---- the sensors -------------------------------------------------------------------------------------

    def _pose_at(self, t: float) -> tuple[float, float, float]:
        a, b = self._prev, self._state
        if b.t <= a.t or t >= b.t:
            return float(b.p[0]), float(b.p[1]), float(b.p[2])
        if t <= a.t:
            return float(a.p[0]), float(a.p[1]), float(a.p[2])
        w = (t - a.t) / (b.t - a.t)
        dpsi = math.remainder(float(b.p[2] - a.p[2]), 2 * math.pi)
        return (float(a.p[0] + w * (b.p[0] - a.p[0])), float(a.p[1] + w * (b.p[1] - a.p[1])),
                float(a.p[2] + w * dpsi))

    def _gps_state(self, t: float) -> GpsState:
        o = self.options
        x, y, psi = self._pose_at(t)
        c, s = math.cos(psi), math.sin(psi)
        lx, ly = self.profile.devices.lever_arm_m
        north, east = x + c * lx - s * ly, y + s * lx + c * ly
        for i, f in enumerate(self.schedule.faults):
            if f.kind != "gps_jump":
                continue
            hit = f.active(t)
            if f.duration_s == 0 and i not in self._jumps_done and t >= f.at_s:
                self._jumps_done.add(i)
                hit = True
                self._event("gps_jump_fix", t, metres=f.metres, bearing_deg=f.bearing_deg)
            if hit:
                b = math.radians(f.bearing_deg)
                north += f.metres * math.cos(b)
                east += f.metres * math.sin(b)
        if self.gps_noise_m > 0:
            tau = self.options.gps_noise_tau_s
            last = getattr(self, "_noise_t", None)
            if tau > 0 and last is not None:  # exact discretisation of the Gauss-Markov process
                phi = math.exp(-max(0.0, t - last) / tau)
                self._noise = phi * self._noise + self._rng.normal(0.0, self.gps_noise_m * math.sqrt(1 - phi * phi), 2)
            else:
                self._noise = self._rng.normal(0.0, self.gps_noise_m, 2)
            self._noise_t = t
            dn, de = self._noise
            north, east = north + dn, east + de
        lat, lon = self.frame.to_latlon(north, east)
        u, v = float(self._state.nu[0]), float(self._state.nu[1])
        vn, ve = c * u - s * v, s * u + c * v
        rotation = self.frame.declination_deg if self.frame.north == "magnetic" else 0.0
        speed = math.hypot(vn, ve)
        course = (math.degrees(math.atan2(ve, vn)) + rotation) % 360.0 if speed > 1e-6 else 0.0
        quality, sats, hdop = o.gps_quality, o.gps_satellites, o.gps_hdop
        low = self.schedule.active("gps_low_quality", t)
        if low:
            quality, sats, hdop = low[-1].quality, low[-1].satellites, low[-1].hdop
        if self.schedule.active("gps_no_fix", t):
            return GpsState(lat=0.0, lon=0.0, quality=0, satellites=0)
        std = max(self.gps_noise_m, 0.01)
        return GpsState(lat=float(lat), lon=float(lon), altitude=0.5, geoid_separation=0.0, quality=quality,
                        satellites=sats, hdop=hdop, speed=speed, course=course, std_lat=std, std_lon=std,
                        std_alt=2 * std)

    def _emit_gps(self, t: float) -> None:
        rate = self.gps_rate_hz
        last = math.floor(t * rate + 1e-9)
        if last - self._gps_next > 100:  # far behind (a stall): skip ahead rather than flood
            self._gps_next = last - 100
        while self._gps_next <= last:
            te = self._gps_next / rate
            self._gps_next += 1
            self._emit_epoch(te)

    def _emit_epoch(self, te: float) -> None:
        """The GPS epoch at time ``te``: its sentences, with the faults active then."""
        dev = self.devices["gps"]
        if dev.pty is None or self.schedule.active("gps_dropout", te):
            return
        dev.write(self._mangle(self.gps.epoch(te), te))

    def _mangle(self, data: bytes, t: float) -> bytes:
        """The byte-level GPS faults active at epoch time ``t``, applied sentence by sentence."""
        kinds = ("gps_bad_checksum", "gps_truncated", "gps_glued", "gps_garbage")
        rates = {k: max((f.rate for f in self.schedule.active(k, t)), default=0.0) for k in kinds}
        if not any(rates.values()):
            return data
        rng = self._fault_rng
        out = bytearray()
        for line in data.split(b"\r\n")[:-1]:
            s = bytearray(line)
            if rates["gps_bad_checksum"] and rng.random() < rates["gps_bad_checksum"]:
                good = int(s[-2:], 16)
                s[-2:] = b"%02X" % (good ^ int(rng.integers(1, 256)))
            if rates["gps_truncated"] and rng.random() < rates["gps_truncated"]:
                s = s[:int(rng.integers(7, max(8, len(s) - 4)))]
            end = b"\r\n"
            if rates["gps_glued"] and rng.random() < rates["gps_glued"]:
                end = b""
            if rates["gps_garbage"] and rng.random() < rates["gps_garbage"]:
                junk = bytes(int(b) for b in rng.integers(0, 256, int(rng.integers(3, 30)))
                             if b not in b"$!*\r\n")
                out += junk + b"\r\n"
                for _ in range(int(rng.integers(1, 4))):  # NULs inside the sentence: a framer drops them
                    at = int(rng.integers(1, len(s)))
                    s[at:at] = b"\x00"
            out += s + end
        return bytes(out)

    def _compass_heading(self, t: float) -> float:
        if self.schedule.active("compass_freeze", t):
            if self._frozen is None:
                self._frozen = self._last_heading if self._last_heading is not None else 0.0
            return self._frozen
        self._frozen = None
        psi = self._pose_at(t)[2]
        deg = compass_reading(psi, self.frame, self.compass_reference)
        if self.options.compass_noise_deg > 0:
            deg = (deg + float(self._rng.normal(0.0, self.options.compass_noise_deg))) % 360.0
        self._last_heading = deg
        return deg

    def _emit_compass(self, t: float) -> None:
        out = self.compass.tick(t)
        if out and not self.schedule.active("compass_silent", t):
            self.devices["compass"].write(out)

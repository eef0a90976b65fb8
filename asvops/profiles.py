"""Vessel profiles: TOML files loaded into frozen dataclasses, validated on load.

A profile holds everything about one vessel: mass properties, the ten drag coefficients and their upper
bounds d̄, the thrusters in order (α, r, θ in degrees, τ_max in N), controller gains and the safety factor.
Every error names the file, the key path, the value and what was expected.
"""

from __future__ import annotations

import math
import urllib.parse
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from asvops import catalog
from asvops._toml_schema import Table, load_toml
from asvops.core.model import DRAG_NAMES, RigidBody
from asvops.core.thrusters import positively_spans, tau_bar_net, thrust_matrix
from asvops.errors import ConfigError, InputError
from asvops.geo import geodesic_distance_m

#: The shipped profiles (package data); names are looked up in the user's folder first (:mod:`asvops.catalog`).
PROFILES_DIR = catalog.shipped_folder()


def _frozen(values: tuple[float, ...] | list[float] | np.ndarray) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class ThrustCurve:
    """Measured thrust against duty (0..1) for one thruster, both rising from 0; a deadband in newtons."""

    duty: tuple[float, ...]
    thrust_n: tuple[float, ...]
    deadband_n: float = 0.0


@dataclass(frozen=True)
class Thruster:
    """One unidirectional thruster: pushes along α from the bow, sits at polar (r, θ) on the hull.

    Wiring: on AX3500s, ``controller`` (index into the profile's roboteq ports), ``channel`` ("A" or "B") and
    which letter case drives it forward; on the hub, its place in the thruster list.
    """

    name: str
    alpha_deg: float
    r_m: float
    theta_deg: float
    tau_max_n: float
    controller: int = 0
    channel: str = "A"
    forward_upper: bool = True
    curve: ThrustCurve | None = None  # None: thrust proportional to duty


@dataclass(frozen=True)
class SerialPort:
    """A serial device: a pyserial URL (a device path, a pty, ``socket://…``) and its line settings."""

    url: str
    baudrate: int
    bytesize: int
    parity: str
    stopbits: float


@dataclass(frozen=True)
class Devices:
    """The vessel's serial devices, and which motor wiring the loop uses by default."""

    gps: SerialPort
    gps_rate_hz: float  # expected fixes per second
    gps_require_checksum: bool
    lever_arm_m: tuple[float, float]  # GPS antenna in the body frame: forward, starboard (m)
    compass: SerialPort
    compass_rate_hz: float
    compass_reference: str  # "magnetic" or "true"
    motors: str  # "roboteq" or "rabbit"
    roboteq: tuple[SerialPort, ...]
    rabbit: SerialPort | None


@dataclass(frozen=True)
class Gains:
    """Controller gains (15), (19): diagonals of K_p (1/s), K (N·s/m, N·m·s) and Γ (one per drag coefficient)."""

    kp: np.ndarray
    k: np.ndarray
    gamma: np.ndarray
    allocation_weights: np.ndarray  # w of min ‖diag(w)(Bτ − τ_net)‖²; ones: the paper's (24)


@dataclass(frozen=True)
class Estimation:
    """How the loop estimates p and ν from fixes and headings (§7): the paper's low-pass, a constant-velocity
    Kalman filter, or the observer that predicts with the vessel's model and the commanded thrust."""

    method: str  # "kalman", "lowpass" or "model"
    sigma_pos_m: float
    sigma_heading_deg: float
    q_pos: float  # white-acceleration spectral density, m²/s³ (kalman)
    q_heading: float  # rad²/s³ (kalman)
    gate: bool  # innovation gating of fixes and headings (kalman and model)
    lowpass_cutoff_hz: float
    # the model observer's: the acceleration its model does not explain, and the random walk of its bias
    q_accel: float = 0.002  # m²/s³, surge and sway
    q_yaw: float = 0.005  # rad²/s³
    q_bias_force: float = 1.0  # N²/s
    q_bias_moment: float = 1.0  # (N·m)²/s
    thruster_lag_s: float = 0.0  # the thrusters' time constant the model assumes


@dataclass(frozen=True)
class Safety:
    """When the loop stops trusting its inputs: thrust goes to zero until they are good again."""

    max_position_age_s: float
    max_heading_age_s: float
    min_fix_quality: int
    min_satellites: int
    max_hdop: float
    overrun_streak: int  # this many overrun cycles in a row is a fault
    max_frozen_heading_s: float = 5.0  # the compass repeating one reading exactly for longer: it is stuck


@dataclass(frozen=True)
class Profile:
    """A validated vessel profile."""

    name: str
    description: str
    source: str
    body: RigidBody
    drag: np.ndarray
    drag_bound: np.ndarray
    thrusters: tuple[Thruster, ...]
    gains: Gains
    safety_factor: float
    rate_hz: float
    estimation: Estimation
    safety: Safety
    devices: Devices
    B: np.ndarray = field(repr=False)

    @property
    def M(self) -> np.ndarray:
        return self.body.M

    @property
    def tau_max(self) -> np.ndarray:
        return np.array([t.tau_max_n for t in self.thrusters])

    @property
    def tau_bar_net(self) -> float:
        """τ̄_net of (26) for this profile's thrusters."""
        return tau_bar_net(self.B, self.tau_max)


# Plausibility bounds. They are far outside any real vessel, and exist so that a hostile or mistyped value (1e308
# kg, a subnormal inertia, a gain of 1e300) is refused by name here instead of overflowing to inf or nan
# somewhere inside the planner or the loop.
_MAX_MASS_KG = 1e9
_MIN_MASS_KG = 1e-3
_MAX_INERTIA = 1e12
_MIN_INERTIA = 1e-6
_MAX_DRAG = 1e9
_MIN_TAU_BAR_NET_N = 1e-6


def _read_drag(table: Table, *, expected: str) -> np.ndarray:
    values = [table.number(name, 0.0, check=lambda x: 0.0 <= x <= _MAX_DRAG, expected=f"{expected}, at most 1e9")
              for name in DRAG_NAMES]
    table.finish()
    return _frozen(values)


def _read_curve(t: Table, tau_max: float) -> ThrustCurve | None:
    if not t.has("thrust_curve"):
        return None
    c = t.table("thrust_curve")
    duty = c.numbers("duty", None, check=lambda x: 0.0 <= x <= 1.0, expected="duty fractions in [0, 1]")
    thrust = c.numbers("thrust_N", None, check=lambda x: x >= 0.0, expected="thrusts in newtons, >= 0")
    deadband = c.number("deadband_N", 0.0, check=lambda x: x >= 0.0, expected="a deadband in newtons, >= 0")
    c.finish()
    if len(duty) != len(thrust) or len(duty) < 2:
        raise c.error("duty", f"got {len(duty)} duty values and {len(thrust)} thrusts; expected two equal-length "
                      "arrays of at least two points")
    if duty[0] != 0.0 or duty[-1] != 1.0 or any(b <= a for a, b in zip(duty, duty[1:])):
        raise c.error("duty", f"got {list(duty)}; expected strictly rising values from 0 to 1")
    if thrust[0] != 0.0 or any(b < a for a, b in zip(thrust, thrust[1:])) or thrust[-1] <= 0.0:
        raise c.error("thrust_N", f"got {list(thrust)}; expected values rising from 0 to a positive maximum")
    if abs(thrust[-1] - tau_max) > 1e-9 * max(1.0, tau_max):
        raise c.error("thrust_N", f"ends at {thrust[-1]!r} N; expected the thruster's tau_max_N = {tau_max!r} at "
                      "full duty")
    return ThrustCurve(duty, thrust, deadband)


def _read_thruster(t: Table, index: int) -> Thruster:
    thruster = Thruster(
        name=t.string("name", f"T{index + 1}"),
        alpha_deg=t.number("alpha_deg", check=lambda x: -360.0 <= x <= 360.0,
                           expected="the push direction in degrees from the bow, clockwise, in [-360, 360]"),
        r_m=t.number("r_m", check=lambda x: 0.0 <= x <= 1000.0,
                     expected="the distance from the centre of mass in metres, in [0, 1000]"),
        theta_deg=t.number("theta_deg", check=lambda x: -360.0 <= x <= 360.0,
                           expected="the polar angle of the position in degrees, clockwise, in [-360, 360]"),
        tau_max_n=t.number("tau_max_N", check=lambda x: 0.0 <= x <= 1e7,
                           expected="the maximum thrust in newtons, in [0, 1e7]"),
        controller=t.integer("controller", index // 2, check=lambda x: 0 <= x < 64,
                             expected="the index of its AX3500 in [devices.roboteq] ports, 0..63"),
        channel=t.string("channel", "AB"[index % 2], choices=("A", "B")),
        forward_upper=t.string("forward", "upper", choices=("upper", "lower")) == "upper",
    )
    thruster = replace(thruster, curve=_read_curve(t, thruster.tau_max_n))
    t.finish()
    return thruster


_PARITIES = ("N", "E", "O", "M", "S")

# pyserial's URL handlers (serial.serial_for_url). A profile is data, so a URL may open a port and nothing else:
# spy://'s "file=" option would make the profile name a file for pyserial to overwrite, and is refused.
_URL_SCHEMES = ("loop", "socket", "rfc2217", "spy", "hwgrep", "alt", "cp2110")


def _check_url(t: Table, url: str) -> None:
    if not url.strip():
        raise t.error("url", "got an empty string; expected a serial port")
    if "://" not in url:
        return  # a device path, e.g. /dev/ttyUSB0, COM3 or a pty
    scheme = url.split("://", 1)[0]
    if scheme.lower() not in _URL_SCHEMES:
        raise t.error("url", f"got {url!r}: unknown URL scheme {scheme!r}; expected a device path or a pyserial URL "
                      f"({', '.join(s + '://' for s in _URL_SCHEMES)})")
    # the options exactly as pyserial's handlers read them (percent-decoded query keys)
    try:
        options = urllib.parse.parse_qs(urllib.parse.urlsplit(url).query, keep_blank_values=True)
    except ValueError as exc:
        raise t.error("url", f"got {url!r}: not a valid URL ({exc})") from None
    if any(key.strip().lower() == "file" for key in options):
        raise t.error("url", f"got {url!r}: the 'file' option makes pyserial write a file named by the profile; "
                      "expected a URL that only opens a port (asvops records the raw bytes itself)")


def _read_port(t: Table, baudrate: int, bytesize: int = 8, parity: str = "N") -> SerialPort:
    port = SerialPort(
        url=t.string("url", expected="a serial port: a device path or a pyserial URL"),
        baudrate=t.integer("baudrate", baudrate, check=lambda x: 50 <= x <= 4_000_000,
                           expected="a baud rate, e.g. 4800, 9600, 115200"),
        bytesize=t.integer("bytesize", bytesize, check=lambda x: x in (5, 6, 7, 8), expected="5, 6, 7 or 8"),
        parity=t.string("parity", parity, choices=_PARITIES),
        stopbits=t.number("stopbits", 1, check=lambda x: x in (1, 1.5, 2), expected="1, 1.5 or 2"),
    )
    _check_url(t, port.url)
    return port


def _read_devices(top: Table, thrusters: tuple[Thruster, ...]) -> Devices:
    dev = top.table("devices", {})
    gps_t = dev.table("gps", {"url": "/dev/ttyUSB0"})
    gps = _read_port(gps_t, 4800)
    gps_rate = gps_t.number("rate_hz", 1.0, check=lambda x: 0.05 <= x <= 50, expected="fixes per second, 0.05..50")
    require = gps_t.boolean("require_checksum", True)
    arm = gps_t.numbers("lever_arm_m", 2, [0.0, 0.0], check=lambda x: abs(x) <= 100,
                        expected="offsets in metres (forward, starboard) of the antenna")
    gps_t.finish()
    comp_t = dev.table("compass", {"url": "/dev/ttyUSB1"})
    compass = _read_port(comp_t, 4800)
    comp_rate = comp_t.number("rate_hz", 10.0, check=lambda x: 0.05 <= x <= 50,
                              expected="headings per second, 0.05..50")
    reference = comp_t.string("reference", "magnetic", choices=("magnetic", "true"))
    comp_t.finish()
    motors = dev.string("motors", "roboteq", choices=("roboteq", "rabbit"))
    n_controllers = max(t.controller for t in thrusters) + 1
    default_ports = [{"url": f"/dev/ttyUSB{2 + i}"} for i in range(n_controllers)]
    rq = dev.table("roboteq", {"ports": default_ports})
    port_tables = rq.tables("ports", min_count=1) if rq.has("ports") else []
    ports = []
    for p in port_tables:
        ports.append(_read_port(p, 9600, 7, "E"))
        p.finish()
    rq.finish()
    if ports and n_controllers > len(ports):
        bad = next(i for i, t in enumerate(thrusters) if t.controller >= len(ports))
        raise ConfigError(top.file, f"thrusters[{bad}].controller",
                          f"got {thrusters[bad].controller}; expected an index below the {len(ports)} "
                          "[[devices.roboteq.ports]]")
    used = [(t.controller, t.channel) for t in thrusters]
    for i, wire in enumerate(used):
        if used.index(wire) != i:
            raise ConfigError(top.file, f"thrusters[{i}].channel",
                              f"controller {wire[0]} channel {wire[1]} already drives thruster "
                              f"{thrusters[used.index(wire)].name}; expected one thruster per channel")
    rabbit = None
    if dev.has("rabbit"):
        rb = dev.table("rabbit")
        rabbit = _read_port(rb, 115200)
        rb.finish()
    elif motors == "rabbit":
        raise dev.error("motors", 'is "rabbit" but there is no [devices.rabbit] table with the hub\'s url')
    dev.finish()
    return Devices(gps=gps, gps_rate_hz=gps_rate, gps_require_checksum=require, lever_arm_m=arm, compass=compass,
                   compass_rate_hz=comp_rate, compass_reference=reference, motors=motors, roboteq=tuple(ports),
                   rabbit=rabbit)


def parse_profile(data: dict, source: str) -> Profile:
    """Validate an already-parsed TOML document as a profile (``source`` names it in errors)."""
    top = Table(data, "", source)
    name = top.string("name", Path(source).stem)
    description = top.string("description", "", text=True)

    mass = top.table("mass")
    positive = "a positive number"

    def in_kg(x: float) -> bool:
        return _MIN_MASS_KG <= x <= _MAX_MASS_KG

    m_u = mass.number("m_u", check=in_kg, expected=f"{positive} (kg, surge mass incl. added mass, 1e-3..1e9)")
    m_v = mass.number("m_v", check=in_kg, expected=f"{positive} (kg, sway mass incl. added mass, 1e-3..1e9)")
    m_rv = mass.number("m_rv", 0.0, check=lambda x: abs(x) <= _MAX_MASS_KG,
                       expected="a number (kg·m, sway-yaw coupling, within ±1e9)")
    I_r = mass.number("I_r", check=lambda x: _MIN_INERTIA <= x <= _MAX_INERTIA,
                      expected=f"{positive} (kg·m², yaw inertia incl. added mass, 1e-6..1e12)")
    mass.finish()
    try:
        body = RigidBody(m_u, m_v, m_rv, I_r)
    except InputError:
        raise mass.error("m_rv", f"got {m_rv!r}; expected m_rv² < m_v·I_r = {m_v * I_r!r} so that M is "
                         "positive definite") from None

    drag = _read_drag(top.table("drag"), expected="a drag coefficient >= 0")
    bound_table = top.table("drag_bound")
    drag_bound = _read_drag(bound_table, expected="an upper bound >= 0 on the drag coefficient")
    for i, key in enumerate(DRAG_NAMES):
        if drag_bound[i] < drag[i]:
            raise bound_table.error(key, f"got {drag_bound[i]!r}; expected an upper bound >= drag.{key} = {drag[i]!r}")

    thrusters = tuple(_read_thruster(t, i) for i, t in enumerate(top.tables("thrusters", min_count=1)))
    names = [t.name for t in thrusters]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise top.error("thrusters", f"thruster name {dup!r} is used twice; expected unique names")

    control = top.table("control")
    gains = Gains(
        kp=_frozen(control.numbers("kp", 3, check=lambda x: 0 < x <= 1e4, expected="positive gains (1/s), at most 1e4",
                                   scalar_ok=True)),
        k=_frozen(control.numbers("k", 3, check=lambda x: 0 < x <= 1e9, expected="positive gains, at most 1e9",
                                  scalar_ok=True)),
        gamma=_frozen(control.numbers("gamma", 10, 1.0, check=lambda x: 0 < x <= 1e9,
                                      expected="positive adaptation gains, at most 1e9", scalar_ok=True)),
        allocation_weights=_frozen(control.numbers("allocation_weights", 3, [1.0, 1.0, 1.0],
                                                   check=lambda x: 1e-6 <= x <= 1e6,
                                                   expected="positive weights on surge, sway and yaw, 1e-6..1e6")),
    )
    safety = control.number("safety_factor", 0.9, check=lambda x: 0 < x <= 1, expected="a number in (0, 1]")
    rate = control.number("rate_hz", 10.0, check=lambda x: 0.1 <= x <= 1000,
                          expected="the control loop rate in Hz, in [0.1, 1000]")
    control.finish()

    est = top.table("estimation", {})
    estimation = Estimation(
        method=est.string("method", "kalman", choices=("kalman", "lowpass", "model")),
        # lower bounds keep σ² and q well away from underflow, where the filter's innovation covariance is singular
        sigma_pos_m=est.number("sigma_pos_m", 1.0, check=lambda x: 1e-6 <= x <= 1e4,
                               expected="a position noise σ in m, > 0 (1e-6..1e4)"),
        sigma_heading_deg=est.number("sigma_heading_deg", 1.0, check=lambda x: 1e-6 <= x <= 180,
                                     expected="a heading noise σ in degrees, > 0 (1e-6..180)"),
        q_pos=est.number("q_pos", 0.05, check=lambda x: 1e-12 <= x <= 1e6,
                         expected="an acceleration spectral density, m²/s³, > 0 (1e-12..1e6)"),
        q_heading=est.number("q_heading", 0.01, check=lambda x: 1e-12 <= x <= 1e6,
                             expected="a yaw acceleration spectral density, rad²/s³, > 0 (1e-12..1e6)"),
        gate=est.boolean("gate", True),
        lowpass_cutoff_hz=est.number("lowpass_cutoff_hz", 0.5, check=lambda x: 0 < x <= 1000,
                                     expected="a cutoff frequency in Hz, > 0 (at most 1000)"),
        q_accel=est.number("q_accel", 0.002, check=lambda x: 0 <= x <= 1e6,
                           expected="the model's unexplained acceleration, m²/s³, >= 0 (at most 1e6)"),
        q_yaw=est.number("q_yaw", 0.005, check=lambda x: 0 <= x <= 1e6,
                         expected="the model's unexplained yaw acceleration, rad²/s³, >= 0 (at most 1e6)"),
        q_bias_force=est.number("q_bias_force", 1.0, check=lambda x: 0 <= x <= 1e8,
                                expected="the bias force's random walk, N²/s, >= 0 (at most 1e8)"),
        q_bias_moment=est.number("q_bias_moment", 1.0, check=lambda x: 0 <= x <= 1e8,
                                 expected="the bias moment's random walk, (N·m)²/s, >= 0 (at most 1e8)"),
        thruster_lag_s=est.number("thruster_lag_s", 0.0, check=lambda x: 0 <= x <= 60,
                                  expected="the thrusters' time constant in s, 0..60"),
    )
    est.finish()

    saf = top.table("safety", {})
    limits = Safety(
        max_position_age_s=saf.number("max_position_age_s", 3.0, check=lambda x: x > 0,
                                      expected="the oldest position the loop acts on, in s, > 0"),
        max_heading_age_s=saf.number("max_heading_age_s", 1.0, check=lambda x: x > 0,
                                     expected="the oldest heading the loop acts on, in s, > 0"),
        min_fix_quality=saf.integer("min_fix_quality", 1, check=lambda x: 1 <= x <= 8,
                                    expected="the lowest GGA fix quality accepted, 1..8"),
        min_satellites=saf.integer("min_satellites", 4, check=lambda x: 0 <= x <= 64,
                                   expected="the fewest satellites accepted, 0..64"),
        max_hdop=saf.number("max_hdop", 5.0, check=lambda x: x > 0, expected="the largest HDOP accepted, > 0"),
        overrun_streak=saf.integer("overrun_streak", 5, check=lambda x: x >= 1,
                                   expected="overrun cycles in a row that make a fault, >= 1"),
        max_frozen_heading_s=saf.number("max_frozen_heading_s", 5.0, check=lambda x: x > 0,
                                        expected="how long the compass may repeat one reading exactly, in s, "
                                                 "> 0 (inf: never a fault)"),
    )
    saf.finish()
    devices = _read_devices(top, thrusters)
    top.finish()

    B = thrust_matrix(np.radians([t.alpha_deg for t in thrusters]), [t.r_m for t in thrusters],
                      np.radians([t.theta_deg for t in thrusters]))
    B.setflags(write=False)
    tau_max = np.array([t.tau_max_n for t in thrusters])
    if not positively_spans(B, tau_max):
        raise ConfigError(source, "thrusters",
                          f"the {len(thrusters)} thrusters do not positively span R³ (Assumption 4): some net "
                          f"force or moment cannot be produced (τ̄_net = {tau_bar_net(B, tau_max):.3g} N); "
                          "expected at least four thrusters whose forces surround the origin")
    capability = tau_bar_net(B, tau_max)
    if not capability >= _MIN_TAU_BAR_NET_N:
        raise ConfigError(source, "thrusters",
                          f"the thrusters span R³ but their isotropic capability τ̄_net = {capability:.3g} N is too "
                          f"small to plan with; expected τ̄_net >= {_MIN_TAU_BAR_NET_N:g} N (check tau_max_N)")
    return Profile(name=name, description=description, source=source, body=body, drag=drag,
                   drag_bound=drag_bound, thrusters=thrusters, gains=gains, safety_factor=safety,
                   rate_hz=rate, estimation=estimation, safety=limits, devices=devices, B=B)


def _named_or_path(path_or_name: str | Path, kind: str) -> Path:
    """A path as given, or a name looked up in the user's profiles folder, then in the shipped ones: see
    :func:`asvops.catalog.resolve`."""
    return catalog.resolve(kind, path_or_name)


def load_profile(path_or_name: str | Path) -> Profile:
    """Load and validate a profile file, or a profile by name (the user's folder, then the shipped ones)."""
    path = _named_or_path(path_or_name, "profile")
    return parse_profile(load_toml(path), str(path))



# ---------------------------------------------------------------------------------------------------------
# Missions
# ---------------------------------------------------------------------------------------------------------

#: The shipped missions (package data).
MISSIONS_DIR = PROFILES_DIR / "missions"
_MAX_ORIGIN_DISTANCE_M = 100_000.0  # a local tangent plane is no place for a waypoint farther than this


@dataclass(frozen=True)
class Waypoint:
    """A target pose, either local (north_m, east_m) or geographic (lat, lon), held for ``hold_s`` seconds."""

    heading_deg: float
    hold_s: float
    north_m: float | None = None
    east_m: float | None = None
    lat: float | None = None
    lon: float | None = None

    @property
    def geographic(self) -> bool:
        return self.lat is not None


@dataclass(frozen=True)
class Origin:
    """The mission frame's origin: a given lat/lon, or None for "the first good fix"."""

    lat: float | None
    lon: float | None

    @property
    def first_fix(self) -> bool:
        return self.lat is None


@dataclass(frozen=True)
class Mission:
    """A validated mission: a vessel profile, a frame, waypoints and limits."""

    name: str
    description: str
    source: str
    profile_path: Path
    origin: Origin
    north: str  # the frame's x axis: "true" or "magnetic" north
    declination_deg: float
    waypoints: tuple[Waypoint, ...]
    start: tuple[float, float, float]  # where a simulated vessel starts: north m, east m, heading deg
    time_limit_s: float
    geofence_radius_m: float
    tolerance_m: float
    tolerance_deg: float
    # tracking alarms on the estimate minus the reference (asvops.runtime.alarms); defaults from the tolerance
    warn_error_m: float = math.inf
    abort_error_m: float = math.inf
    warn_error_deg: float = math.inf
    abort_error_deg: float = math.inf
    saturation_warn_s: float = math.inf

    def profile(self) -> Profile:
        return load_profile(self.profile_path)

    def frame(self, lat0: float | None = None, lon0: float | None = None):
        """The mission's LocalFrame, at its origin or (for a first-fix origin) at the given fix."""
        from asvops.geo import LocalFrame

        lat = self.origin.lat if lat0 is None else lat0
        lon = self.origin.lon if lon0 is None else lon0
        if lat is None or lon is None:
            raise InputError("the mission's origin is the first fix: give the fix's lat/lon")
        return LocalFrame(lat, lon, self.north, self.declination_deg)

    def check_geofence(self, lat0: float | None = None, lon0: float | None = None) -> np.ndarray:
        """The waypoints as :meth:`waypoints_ned` gives them, in the frame at the origin (for a first-fix origin,
        at the fix ``lat0``, ``lon0``), once every one is found inside the geofence.

        A geographic waypoint is measured twice: by its geodesic distance from the origin on the WGS84 ellipsoid,
        and by its distance in the tangent plane. The first is needed because the plane's horizontal distance
        collapses for points far round the globe (the origin's antipode lies a few tens of km from the plane's
        foot), so a waypoint on the other side of the planet would otherwise pass. Raises ConfigError naming the
        mission file and the waypoint.
        """
        frame = self.frame(lat0, lon0)
        fence = self.geofence_radius_m
        distances = {i: _geodesic_m(frame.lat0, frame.lon0, w.lat, w.lon)
                     for i, w in enumerate(self.waypoints) if w.geographic}
        for i, d in distances.items():
            if d > fence:
                w = self.waypoints[i]
                origin_ok = any(dj <= fence for dj in distances.values())  # then the origin is not the one swapped
                hint = _swap_hint(frame.lat0, frame.lon0, w, fence, d, origin_ok)
                raise ConfigError(self.source, f"waypoints[{i}]",
                                  f"waypoint {i + 1} ({w.lat}, {w.lon}) lies {_distance_text(d)} from the origin "
                                  f"({frame.lat0}, {frame.lon0}), outside the geofence of {fence:g} m "
                                  f"([limits] geofence_radius_m){hint}")
        ned = self.waypoints_ned(frame)
        for i, row in enumerate(ned):
            distance = float(np.hypot(row[0], row[1]))
            if distance > fence:
                raise ConfigError(self.source, f"waypoints[{i}]", _outside(i, row, distance, fence))
        return ned

    def waypoints_ned(self, frame=None) -> np.ndarray:
        """The waypoints as an (n, 3) array of (north m, east m, heading rad) in the mission frame."""
        rows = []
        for w in self.waypoints:
            if w.geographic:
                if frame is None:
                    frame = self.frame()
                n, e = frame.to_ned(w.lat, w.lon)
                rows.append((float(n), float(e), np.radians(w.heading_deg)))
            else:
                rows.append((w.north_m, w.east_m, np.radians(w.heading_deg)))
        return np.array(rows)


_geodesic_m = geodesic_distance_m


def _distance_text(metres: float) -> str:
    return f"{metres / 1000.0:.1f} km" if metres >= 10_000.0 else f"{metres:.1f} m"


def _swap_hint(lat0: float, lon0: float, w: Waypoint, limit: float, distance: float, origin_ok: bool = False) -> str:
    """Why a geographic waypoint may be so far off: lat and lon swapped (in the waypoint or the origin; not the
    origin when ``origin_ok``, i.e. other waypoints lie near it)."""
    waypoint = -90.0 <= w.lon <= 90.0 and _geodesic_m(lat0, lon0, w.lon, w.lat) <= limit
    origin = not origin_ok and -90.0 <= lon0 <= 90.0 and _geodesic_m(lon0, lat0, w.lat, w.lon) <= limit
    if waypoint and origin:
        return "; lat and lon look swapped, in the waypoint or in the origin (either swapped back, it lies inside)"
    if waypoint:
        return "; the waypoint's lat and lon look swapped (swapped back, it lies inside)"
    if origin:
        return "; the origin's lat and lon look swapped (swapped back, the waypoint lies inside)"
    if distance > _MAX_ORIGIN_DISTANCE_M:
        return ("; a local frame is meaningless that far: check the coordinates (lat and lon swapped, a sign "
                "dropped, the other side of the planet?)")
    return ""


def _outside(i: int, row: np.ndarray, distance: float, fence: float) -> str:
    where = f"({row[0]:.1f} m north, {row[1]:.1f} m east)"
    return (f"waypoint {i + 1} lies {distance:.1f} m from the origin {where}, outside the geofence of {fence:g} m "
            "([limits] geofence_radius_m)")


def _read_waypoint(t: Table) -> Waypoint:
    heading = t.number("heading_deg", check=lambda x: -360.0 <= x <= 360.0,
                       expected="a heading in degrees clockwise from the frame's north, in [-360, 360]")
    hold = t.number("hold_s", 0.0, check=lambda x: 0.0 <= x <= 86400.0, expected="a hold time in seconds, 0..86400")
    local = t.has("north_m") or t.has("east_m")
    geographic = t.has("lat") or t.has("lon")
    if local and geographic:
        raise t.error(None, "give either north_m/east_m or lat/lon, not both")
    if geographic:
        w = Waypoint(heading, hold,
                     lat=t.number("lat", check=lambda x: -90.0 <= x <= 90.0, expected="a latitude in degrees, -90..90"),
                     lon=t.number("lon", check=lambda x: -180.0 <= x <= 180.0,
                                  expected="a longitude in degrees, -180..180"))
    else:
        big = "metres from the origin, within ±100 km"
        w = Waypoint(heading, hold,
                     north_m=t.number("north_m", check=lambda x: abs(x) <= _MAX_ORIGIN_DISTANCE_M, expected=big),
                     east_m=t.number("east_m", check=lambda x: abs(x) <= _MAX_ORIGIN_DISTANCE_M, expected=big))
    t.finish()
    return w


def _resolve_profile_ref(ref: str, mission_file: Path, table: Table) -> Path:
    """A mission's ``profile``: a profile name (the user's folder, then the shipped ones), or a path relative to
    the mission file."""
    named = catalog.is_name(ref)
    if named:
        found = catalog.find("profile", ref)
        if found is not None:
            return found
    expected = "expected a profile name or a profile file relative to the mission file"
    try:
        path = (mission_file.parent / ref).resolve()
        is_file = path.is_file()
    except (OSError, ValueError) as exc:  # a NUL in the name, a name too long, a symlink loop
        raise table.error("profile", f"got {ref!r}, which is not a usable path ({exc}); {expected}") from None
    if not is_file:
        if named:
            raise table.error("profile", f"got {ref!r}: no profile of that name, and no file at {path}; "
                              f"{catalog.suggest('profile', ref)}")
        raise table.error("profile", f"got {ref!r}; {expected} (no file at {path})")
    try:
        itself = path == mission_file.resolve()
    except (OSError, ValueError):
        itself = False
    if itself:
        raise table.error("profile", f"got {ref!r}, which is this mission file itself; {expected}")
    return path


def parse_mission(data: dict, source: str) -> Mission:
    """Validate an already-parsed TOML document as a mission (``source`` is its file path)."""
    top = Table(data, "", source)
    name = top.string("name", Path(source).stem)
    description = top.string("description", "", text=True)
    profile_path = _resolve_profile_ref(top.string("profile", expected="a profile name or path"), Path(source), top)

    frame = top.table("frame", {})
    north = frame.string("north", "true", choices=("true", "magnetic"))
    declination = frame.number("declination_deg", 0.0, check=lambda x: abs(x) <= 90.0,
                               expected="the magnetic declination in degrees, east positive, within ±90")
    origin_raw = frame.raw("origin", "first_fix", expected='"first_fix" or { lat = …, lon = … }')
    if origin_raw == "first_fix":
        origin = Origin(None, None)
    elif isinstance(origin_raw, dict):
        o = frame.table("origin")
        origin = Origin(o.number("lat", check=lambda x: -90.0 <= x <= 90.0, expected="a latitude in degrees, -90..90"),
                        o.number("lon", check=lambda x: -180.0 <= x <= 180.0,
                                 expected="a longitude in degrees, -180..180"))
        o.finish()
    else:
        raise frame.error("origin", f'got {origin_raw!r}; expected "first_fix" or a table {{ lat = …, lon = … }}')
    frame.finish()

    limits = top.table("limits", {})
    time_limit = limits.number("time_limit_s", 3600.0, check=lambda x: 0 < x <= 7 * 86400.0,
                               expected="the mission's time limit in seconds, > 0")
    fence = limits.number("geofence_radius_m", 500.0, check=lambda x: 0 < x <= _MAX_ORIGIN_DISTANCE_M,
                          expected="the geofence radius around the origin in metres, > 0")
    tol_m = limits.number("tolerance_m", 1.0, check=lambda x: x > 0, expected="a position tolerance in metres, > 0")
    tol_deg = limits.number("tolerance_deg", 5.0, check=lambda x: 0 < x <= 180,
                            expected="a heading tolerance in degrees, in (0, 180]")
    # the alarm limits' defaults (README "Alarms"): a warning at 3× the tolerance, an abort at 10×
    warn_m = limits.number("warn_error_m", 3.0 * tol_m, check=lambda x: x > 0, expected="metres, > 0")
    abort_m = limits.number("abort_error_m", max(10.0 * tol_m, warn_m), check=lambda x: x >= warn_m,
                            expected=f"metres, >= warn_error_m ({warn_m:g})")
    warn_deg = limits.number("warn_error_deg", min(3.0 * tol_deg, 90.0), check=lambda x: 0 < x <= 180,
                             expected="degrees, in (0, 180]")
    abort_deg = limits.number("abort_error_deg", max(min(10.0 * tol_deg, 180.0), warn_deg),
                              check=lambda x: warn_deg <= x <= 180,
                              expected=f"degrees, from warn_error_deg ({warn_deg:g}) to 180")
    sat_s = limits.number("saturation_warn_s", 10.0, check=lambda x: x > 0,
                          expected="seconds of unmet thrust demand before a warning, > 0")
    limits.finish()

    start_t = top.table("start", {})
    start = (start_t.number("north_m", 0.0, check=lambda x: abs(x) <= fence, expected="metres, inside the geofence"),
             start_t.number("east_m", 0.0, check=lambda x: abs(x) <= fence, expected="metres, inside the geofence"),
             start_t.number("heading_deg", 0.0, check=lambda x: -360 <= x <= 360, expected="degrees, in [-360, 360]"))
    start_t.finish()
    start_distance = float(np.hypot(start[0], start[1]))
    if start_distance > fence:
        raise start_t.error(None, f"the start ({start[0]:g} m north, {start[1]:g} m east) lies {start_distance:.1f} m "
                            f"from the origin, outside the geofence of {fence:g} m ([limits] geofence_radius_m)")

    tables = top.tables("waypoints", min_count=1)
    waypoints = tuple(_read_waypoint(t) for t in tables)
    top.finish()

    mission = Mission(name=name, description=description, source=source, profile_path=profile_path,
                      origin=origin, north=north, declination_deg=declination, waypoints=waypoints, start=start,
                      time_limit_s=time_limit, geofence_radius_m=fence, tolerance_m=tol_m, tolerance_deg=tol_deg,
                      warn_error_m=warn_m, abort_error_m=abort_m, warn_error_deg=warn_deg, abort_error_deg=abort_deg,
                      saturation_warn_s=sat_s)

    if origin.first_fix:
        # the frame is not known until the first fix. Local waypoints are relative to it and are checked as they
        # are; geographic ones are checked against each other: two points farther apart than the fence's diameter
        # cannot both lie inside it, wherever the first fix falls. The run checks them again against the origin it
        # measures (Mission.check_geofence).
        geo = [i for i, w in enumerate(waypoints) if w.geographic]
        first = waypoints[geo[0]] if geo else None
        for i in geo:
            w = waypoints[i]
            apart = _geodesic_m(first.lat, first.lon, w.lat, w.lon)
            if apart > 2 * fence:
                raise tables[i].error(None, f"waypoint {i + 1} ({w.lat}, {w.lon}) lies {_distance_text(apart)} "
                                      f"from waypoint {geo[0] + 1} ({first.lat}, {first.lon}): no origin puts both "
                                      f"inside the geofence of {fence:g} m ([limits] geofence_radius_m)"
                                      f"{_swap_hint(first.lat, first.lon, w, 2 * fence, apart, origin_ok=True)}")
        # the geographic ones in a frame at the first of them: good enough to compare neighbours below
        ned = mission.waypoints_ned(mission.frame(first.lat, first.lon) if first else None)
        for i, w in enumerate(waypoints):
            distance = float(np.hypot(ned[i, 0], ned[i, 1]))
            if not w.geographic and distance > fence:
                raise tables[i].error(None, _outside(i, ned[i], distance, fence))
    else:
        ned = mission.check_geofence()
    previous = np.array([start[0], start[1], np.radians(start[2])])
    for i, (t, row) in enumerate(zip(tables, ned)):
        turn = abs((row[2] - previous[2] + np.pi) % (2 * np.pi) - np.pi)
        # A waypoint that repeats the one before (same position, same heading) is refused rather than run as a
        # zero-length leg: the planner would simply hold there for both hold times, which one waypoint with a longer
        # hold_s says plainly, so a repeat is almost always a copied block whose coordinates were never edited, and
        # running it would silently skip the leg that was meant. A repeat with a new heading is a turn on the spot.
        if i > 0 and np.hypot(*(row[:2] - previous[:2])) < 1e-6 and turn < 1e-9:
            raise t.error(None, f"waypoint {i + 1} repeats waypoint {i} (same position and heading); "
                          "expected a move, or a longer hold_s on the previous one")
        previous = row
    return mission


def load_mission(path_or_name: str | Path) -> Mission:
    """Load and validate a mission file (or a mission by name: the user's folder, then the shipped ones), and the
    profile it names."""
    path = _named_or_path(path_or_name, "mission")
    mission = parse_mission(load_toml(path), str(path))
    mission.profile()  # validate the named profile now, so a bad one is reported before anything starts
    return mission

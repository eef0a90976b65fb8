"""Vessel profiles: TOML files loaded into frozen dataclasses, validated on load.

A profile holds everything about one vessel: mass properties, the ten drag coefficients and their upper
bounds d̄, the thrusters in order (α, r, θ in degrees, τ_max in N), controller gains and the safety factor.
Every error names the file, the key path, the value and what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from asvops._toml_schema import Table, load_toml
from asvops.core.model import DRAG_NAMES, RigidBody
from asvops.core.thrusters import positively_spans, tau_bar_net, thrust_matrix
from asvops.errors import ConfigError, InputError

PROFILES_DIR = Path(__file__).resolve().parent.parent / "profiles"


def _frozen(values: tuple[float, ...] | list[float] | np.ndarray) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Thruster:
    """One unidirectional thruster: pushes along α from the bow, sits at polar (r, θ) on the hull."""

    name: str
    alpha_deg: float
    r_m: float
    theta_deg: float
    tau_max_n: float


@dataclass(frozen=True)
class Gains:
    """Controller gains (15), (19): diagonals of K_p (1/s), K (N·s/m, N·m·s) and Γ (one per drag coefficient)."""

    kp: np.ndarray
    k: np.ndarray
    gamma: np.ndarray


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


def _read_drag(table: Table, *, expected: str) -> np.ndarray:
    values = [table.number(name, 0.0, check=lambda x: x >= 0.0, expected=expected) for name in DRAG_NAMES]
    table.finish()
    return _frozen(values)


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
    )
    t.finish()
    return thruster


def parse_profile(data: dict, source: str) -> Profile:
    """Validate an already-parsed TOML document as a profile (``source`` names it in errors)."""
    top = Table(data, "", source)
    name = top.string("name", Path(source).stem)
    description = top.string("description", "")

    mass = top.table("mass")
    positive = "a positive number"
    m_u = mass.number("m_u", check=lambda x: x > 0, expected=f"{positive} (kg, surge mass incl. added mass)")
    m_v = mass.number("m_v", check=lambda x: x > 0, expected=f"{positive} (kg, sway mass incl. added mass)")
    m_rv = mass.number("m_rv", 0.0, expected="a number (kg·m, sway-yaw coupling)")
    I_r = mass.number("I_r", check=lambda x: x > 0, expected=f"{positive} (kg·m², yaw inertia incl. added mass)")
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
        kp=_frozen(control.numbers("kp", 3, check=lambda x: x > 0, expected="positive gains (1/s)", scalar_ok=True)),
        k=_frozen(control.numbers("k", 3, check=lambda x: x > 0, expected="positive gains", scalar_ok=True)),
        gamma=_frozen(control.numbers("gamma", 10, 1.0, check=lambda x: x > 0,
                                      expected="positive adaptation gains", scalar_ok=True)),
    )
    safety = control.number("safety_factor", 0.9, check=lambda x: 0 < x <= 1, expected="a number in (0, 1]")
    rate = control.number("rate_hz", 10.0, check=lambda x: 0.1 <= x <= 1000,
                          expected="the control loop rate in Hz, in [0.1, 1000]")
    control.finish()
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
    return Profile(name=name, description=description, source=source, body=body, drag=drag,
                   drag_bound=drag_bound, thrusters=thrusters, gains=gains, safety_factor=safety,
                   rate_hz=rate, B=B)


def resolve_profile_path(path_or_name: str | Path) -> Path:
    """A path as given, or the name of a shipped profile (``usna-sim`` → ``profiles/usna-sim.toml``)."""
    p = Path(path_or_name)
    if p.exists() or p.suffix or "/" in str(path_or_name):
        return p
    shipped = PROFILES_DIR / f"{path_or_name}.toml"
    return shipped if shipped.exists() else p


def load_profile(path_or_name: str | Path) -> Profile:
    """Load and validate a profile file (or a shipped profile by name)."""
    path = resolve_profile_path(path_or_name)
    return parse_profile(load_toml(path), str(path))


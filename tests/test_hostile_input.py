"""Hostile profiles and missions: every malformed file is one clear message, exit code 2, no traceback, nothing
written.

Each case is a file (or a path) built in a temporary folder, the substring naming what is wrong (the key path)
and the substring saying how. Every case goes through the loader (for breadth) and through the commands that
take the file, in-process through ``asvops.cli.main`` (the real entry point, with its AsvopsError → exit 2
handling), with an output file or log folder that must stay empty. Two cases also run as real subprocesses, to
see the console script itself print no traceback.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from pyproj import Geod

from asvops.errors import ConfigError
from asvops.geo import LocalFrame
from asvops.profiles import MISSIONS_DIR, PROFILES_DIR, load_mission, load_profile

from _helpers import run_cli

SIM = (PROFILES_DIR / "usna-sim.toml").read_text()
MOVE = (MISSIONS_DIR / "paper-sim-move.toml").read_text()
MILL = (MISSIONS_DIR / "mill-creek.toml").read_text()
MILL_ORIGIN = "origin = { lat = 38.9921135, lon = -76.45382535 }"
WGS84 = Geod(ellps="WGS84")


def edit(text: str, old: str, new: str, count: int = 1) -> str:
    assert old in text, old
    return text.replace(old, new, count)


def top(text: str, lines: str) -> str:
    """``lines`` as top-level keys: before the first table header (a key after one would belong to it)."""
    i = text.index("\n[")
    return text[:i] + "\n" + lines + "\n" + text[i:]


def without_thrusters(text: str) -> str:
    return text[: text.index("[[thrusters]]")]


def thrusters(*specs: tuple[float, float, float, float]) -> str:
    return "".join(f"[[thrusters]]\nname = 'T{i + 1}'\nalpha_deg = {a}\nr_m = {r}\ntheta_deg = {th}\ntau_max_N = {f}\n"
                   for i, (a, r, th, f) in enumerate(specs))


# ------------------------------------------------------------------------------------------------ the cases

Build = Callable[[Path], Path]


@dataclass(frozen=True)
class Case:
    build: Build  # writes the hostile file(s) into the folder and returns the path to hand over
    key: str  # names what is wrong (a key path, or the file for file-level problems)
    says: str  # says how it is wrong
    file_named: bool = True  # the message names the path handed over (False: it names another file)


def text(content: str, name: str = "bad.toml") -> Build:
    def build(d: Path) -> Path:
        (d / name).write_text(content, encoding="utf-8")
        return d / name
    build.content = content
    return build


def data(content: bytes, name: str = "bad.toml") -> Build:
    def build(d: Path) -> Path:
        (d / name).write_bytes(content)
        return d / name
    return build


def nothing(d: Path) -> Path:
    return d / "no-such-file.toml"


def folder(d: Path) -> Path:
    (d / "a-folder.toml").mkdir()
    return d / "a-folder.toml"


def fifo(d: Path) -> Path:
    os.mkfifo(d / "pipe.toml")  # opening it would block: the loader must refuse it without opening
    return d / "pipe.toml"


def dangling(d: Path) -> Path:
    (d / "link.toml").symlink_to(d / "gone.toml")
    return d / "link.toml"


def loop(d: Path) -> Path:
    (d / "a.toml").symlink_to(d / "b.toml")
    (d / "b.toml").symlink_to(d / "a.toml")
    return d / "a.toml"


def huge(d: Path) -> Path:
    (d / "huge.toml").write_text(SIM + ("# padding\n" * 120_000))
    return d / "huge.toml"


def long_name(d: Path) -> Path:
    return d / ("x" * 5000 + ".toml")


DEEP_ARRAY = "deep = " + "[" * 5000 + "]" * 5000 + "\n"
DEEP_TABLE = "deep = " + "{ a = " * 3000 + "1" + " }" * 3000 + "\n"
DEEP_DOTTED = "a" + ".a" * 20_000 + " = 1\n"
DEEP_HEADER = "[a" + '."a"' * 20_000 + "]\n"
TILTED = (1e-12, 1e-12)

ALL_FORWARD = without_thrusters(SIM) + thrusters(*[(0.0, 1.0, th, 25.0) for th in (0, 60, 120, 180, 240, 300)])
THREE = without_thrusters(SIM) + thrusters((0.0, 1.0, 180.0, 25.0), (120.0, 1.0, 300.0, 25.0), (240.0, 1.0, 60.0, 25.0))
FEEBLE = SIM.replace("tau_max_N = 25.0", "tau_max_N = 1e-12")

PROFILES: dict[str, Case] = {
    # missing, unknown and mistyped keys
    "missing mass key": Case(text(edit(SIM, "m_v = 35.2", "")), "mass.m_v", "missing"),
    "missing drag table": Case(text(edit(SIM, "[drag]\n", "[drag_old]\n")), "drag", "missing"),
    "unknown top key": Case(text(top(SIM, "colour = 'red'")), "colour", "unknown key"),
    "unknown thruster key": Case(text(edit(SIM, "r_m = 0.57\ntheta_deg = 275.0", "r_m = 0.57\ntheta = 275.0")),
                                 "thrusters[2].theta_deg", "is 'theta' a typo"),
    "case of a key": Case(text(edit(SIM, "tau_max_N = 25.0", "tau_max_n = 25.0")), "thrusters[0].tau_max_N",
                          "is 'tau_max_n' a typo"),
    "homoglyph key": Case(text(edit(SIM, "alpha_deg = 10.0", '"\u0430lpha_deg" = 10.0')),
                          "thrusters[0].alpha_deg", "U+0430 cyrillic small letter a"),
    "zero-width key": Case(text(edit(SIM, "m_u = 19.0", '"m_u\u200b" = 19.0')), "mass.m_u", "U+200B zero width space"),
    "bidi key": Case(text(SIM + '\n"\u202eevil" = 1\n'), '"\\u202eevil"', "U+202E right-to-left override"),
    # wrong types
    "string mass": Case(text(edit(SIM, "m_u = 19.0", 'm_u = "19 kg"')), "mass.m_u", "got a string '19 kg'"),
    "date mass": Case(text(edit(SIM, "I_r = 4.2", "I_r = 1979-05-27")), "mass.I_r", "got a date"),
    "bool drag": Case(text(edit(SIM, "X_u = 4.0", "X_u = true")), "drag.X_u", "got a boolean"),
    "array for a number": Case(text(edit(SIM, "safety_factor = 0.9", "safety_factor = [0.9]")),
                               "control.safety_factor", "got an array"),
    "string for an array": Case(text(edit(SIM, 'url = "/dev/ttyUSB0"', 'url = "/dev/ttyUSB0"\nlever_arm_m = "bow"')),
                                "devices.gps.lever_arm_m", "expected an array of 2"),
    "mass as array of tables": Case(text(edit(SIM, "[mass]\n", "[[mass]]\n")), "mass",
                                    "expected a table, got an array"),
    "thrusters as a number": Case(text(top(without_thrusters(SIM), "thrusters = 6")), "thrusters",
                                  "expected an array of tables"),
    "thrusters as numbers": Case(text(top(without_thrusters(SIM), "thrusters = [1, 2]")), "thrusters[0]",
                                 "expected a table, got an integer"),
    "no thrusters": Case(text(top(without_thrusters(SIM), "thrusters = []")), "thrusters", "at least 1"),
    "float baud rate": Case(text(edit(SIM, "baudrate = 38400", "baudrate = 9600.5")),
                            "devices.gps.baudrate", "got a number 9600.5"),
    # non-finite and out-of-range numbers
    "nan mass": Case(text(edit(SIM, "m_u = 19.0", "m_u = nan")), "mass.m_u", "finite"),
    "-inf drag": Case(text(edit(SIM, "Y_v = 10.0", "Y_v = -inf")), "drag.Y_v", "finite"),
    "nan in an array": Case(text(edit(SIM, "kp = [5.0, 5.0, 5.0]", "kp = [5.0, nan, 5.0]")), "control.kp[1]",
                            "finite"),
    "negative mass": Case(text(edit(SIM, "m_v = 35.2", "m_v = -35.2")), "mass.m_v", "positive"),
    "negative thrust": Case(text(edit(SIM, "tau_max_N = 25.0", "tau_max_N = -25.0")), "thrusters[0].tau_max_N",
                            "newtons"),
    "astronomical mass": Case(text(edit(SIM, "m_u = 19.0", "m_u = 1e308")), "mass.m_u", "1e-3..1e9"),
    "subnormal inertia": Case(text(edit(SIM, "I_r = 4.2", "I_r = 1e-320")), "mass.I_r", "1e-6..1e12"),
    "integer of 400 digits": Case(text(edit(SIM, "m_u = 19.0", "m_u = 1" + "0" * 400)), "mass.m_u",
                                  "too large for a number"),
    "integer of 5000 digits": Case(text(edit(SIM, "m_u = 19.0", "m_u = 1" + "0" * 5000)), "bad.toml",
                                   "not usable TOML"),
    "gain of 1e300": Case(text(edit(SIM, "k = [1.0, 1.0, 1.0]", "k = [1.0, 1e300, 1.0]")), "control.k[1]",
                          "at most 1e9"),
    "stop bits 3": Case(text(edit(SIM, 'url = "/dev/ttyUSB1"', 'url = "/dev/ttyUSB1"\nstopbits = 3')),
                        "devices.compass.stopbits", "1, 1.5 or 2"),
    # thrusters that cannot do the job
    "all push forward": Case(text(ALL_FORWARD), "thrusters", "do not positively span"),
    "three thrusters": Case(text(THREE), "thrusters", "do not positively span"),
    "zero thrust": Case(text(SIM.replace("tau_max_N = 25.0", "tau_max_N = 0.0")), "thrusters",
                        "do not positively span"),
    "feeble thrust": Case(text(FEEBLE), "thrusters", "too small to plan with"),
    "duplicate thruster names": Case(text(edit(SIM, 'name = "T2"', 'name = "T1"')), "thrusters", "used twice"),
    "two thrusters on one channel": Case(text(edit(SIM, 'name = "T2"', 'name = "T2"\ncontroller = 0\nchannel = "A"')),
                                         "thrusters[1].channel", "already drives"),
    "hub wiring without a hub": Case(text(edit(SIM, "[devices.gps]", '[devices]\nmotors = "rabbit"\n\n[devices.gps]')),
                                     "devices.motors", 'is "rabbit" but there is no'),
    # strings: ports, names, unicode
    "escape in the name": Case(text(edit(SIM, 'name = "usna-sim"', 'name = "usna\\u001b[2Jsim"')), "name",
                               "U+001B"),
    "bidi override in the name": Case(text(edit(SIM, 'name = "usna-sim"', 'name = "usna\\u202esim"')), "name",
                                      "U+202E"),
    "zero-width thruster name": Case(text(edit(SIM, 'name = "T1"', 'name = "T\\u200b1"')), "thrusters[0].name",
                                     "U+200B"),
    "a name of 100 000 characters": Case(text(edit(SIM, 'name = "usna-sim"', 'name = "' + "n" * 100_000 + '"')),
                                         "name", "at most 200 characters"),
    "an array of 100 000 gains": Case(text(edit(SIM, "kp = [5.0, 5.0, 5.0]", "kp = [" + "1," * 100_000 + "1]")),
                                      "control.kp", "got 100001 values"),
    "NUL in a port": Case(text(edit(SIM, 'url = "/dev/ttyUSB0"', 'url = "/dev/tty\\u0000USB0"')), "devices.gps.url",
                          "U+0000"),
    "empty port": Case(text(edit(SIM, 'url = "/dev/ttyUSB0"', 'url = "  "')), "devices.gps.url", "empty"),
    "unknown URL scheme": Case(text(edit(SIM, 'url = "/dev/ttyUSB0"', 'url = "ftp://example.com/gps"')),
                               "devices.gps.url", "unknown URL scheme"),
    "spy URL writing a file": Case(text(edit(SIM, 'url = "/dev/ttyUSB1"', 'url = "spy:///dev/ttyUSB1?file=/tmp/x"')),
                                   "devices.compass.url", "'file' option"),
    # files that are not profiles at all
    "not TOML": Case(text("this is not toml {\n"), "bad.toml", "not valid TOML"),
    "duplicate key": Case(text(SIM + "\n[mass]\nm_u = 1.0\n"), "bad.toml", "not valid TOML"),
    "empty file": Case(text(""), "bad.toml", "the file is empty"),
    "only whitespace": Case(text(" \n\t\n"), "bad.toml", "the file is empty"),
    "only a comment": Case(text("# nothing here\n"), "mass", "missing"),
    "binary (PNG)": Case(data(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00"), "bad.toml", "contains NUL bytes"),
    "binary (no NUL)": Case(data(bytes(range(128, 256)) * 4), "bad.toml", "not UTF-8"),
    "UTF-16 text": Case(data(SIM.encode("utf-16")), "bad.toml", "UTF-16 byte-order mark"),
    "Latin-1 text": Case(data(SIM.replace("kg·m²", "kg m2").encode("utf-8").replace(b"Pettersen", "Pettersén".encode(
        "latin-1"))), "bad.toml", "not UTF-8"),
    "huge file": Case(huge, "huge.toml", "at most 1048576"),
    "nested arrays": Case(text(top(SIM, DEEP_ARRAY)), "bad.toml", "nested too deeply"),
    "nested inline tables": Case(text(top(SIM, DEEP_TABLE)), "bad.toml", "nested too deeply"),
    # tomllib is quadratic in the parts of a dotted name: these two would take minutes to parse
    "a dotted key of 20 000 parts": Case(text(top(SIM, DEEP_DOTTED)), "bad.toml",
                                         f"line {top(SIM, DEEP_DOTTED).splitlines().index(DEEP_DOTTED.strip()) + 1} "
                                         "has more than 32 parts"),
    "a table name of 20 000 parts": Case(text(SIM + DEEP_HEADER), "bad.toml", "has more than 32 parts"),
    "a mission instead of a profile": Case(text(MOVE), "mass", "missing"),
    # paths that are not files
    "no such path": Case(nothing, "no-such-file.toml", "no such file"),
    "a folder": Case(folder, "a-folder.toml", "not a regular file"),
    "a named pipe": Case(fifo, "pipe.toml", "not a regular file"),
    "a dangling symlink": Case(dangling, "link.toml", "no such file"),
    "a symlink loop": Case(loop, "a.toml", "cannot be opened"),
    "a name too long": Case(long_name, "xxxx", "cannot be opened"),
}

WP = "[[waypoints]]\nnorth_m = 30.0\neast_m = -30.0\nheading_deg = 90.0\nhold_s = 150.0\n"
MILL_WP1 = "[[waypoints]]\nlat = 38.99205\nlon = -76.45345\nheading_deg = 0.0\nhold_s = 30.0\n"


def far(metres: float, bearing: float = 45.0) -> tuple[float, float]:
    """The point ``metres`` from the Mill Creek origin along ``bearing`` (geodesic, WGS84)."""
    lon, lat, _ = WGS84.fwd(-76.45382535, 38.9921135, bearing, metres)
    return lat, lon


def mill_with_waypoint(lat: float, lon: float, *, fence: float = 150.0) -> str:
    t = edit(MILL, "lat = 38.99205\nlon = -76.45345", f"lat = {lat!r}\nlon = {lon!r}")
    return edit(t, "geofence_radius_m = 150.0", f"geofence_radius_m = {fence!r}")


def first_fix_pair(apart: float) -> str:
    """mill-creek with a first-fix origin and its two waypoints ``apart`` metres from each other."""
    lat, lon = far(apart, 90.0)
    t = edit(MILL, MILL_ORIGIN, 'origin = "first_fix"')
    return edit(t, "lat = 38.99205\nlon = -76.45345", f"lat = {lat!r}\nlon = {lon!r}")


def mission_naming(profile_ref: str, extra: Callable[[Path], None] | None = None) -> Build:
    def build(d: Path) -> Path:
        if extra is not None:
            extra(d)
        (d / "m.toml").write_text(edit(MOVE, 'profile = "usna-sim"', f"profile = {profile_ref}"))
        return d / "m.toml"
    return build


def junk_profile(d: Path) -> None:
    (d / "junk.toml").write_text("GIF89a this is not a profile\n")


def bad_profile(d: Path) -> None:
    (d / "vessel.toml").write_text(edit(SIM, "m_u = 19.0", "m_u = -1.0"))


ANTIPODE = edit(edit(MILL, MILL_ORIGIN, "origin = { lat = -38.99205, lon = 103.54655 }"),
                "geofence_radius_m = 150.0", "geofence_radius_m = 50000.0")

MISSIONS: dict[str, Case] = {
    "missing profile key": Case(text(edit(MOVE, 'profile = "usna-sim"', "")), "profile", "missing"),
    "no waypoints": Case(text(MOVE[: MOVE.index("[[waypoints]]")]), "waypoints", "missing"),
    "empty waypoints": Case(text(top(MOVE[: MOVE.index("[[waypoints]]")], "waypoints = []")), "waypoints",
                            "at least 1"),
    "waypoints as a string": Case(text(top(MOVE[: MOVE.index("[[waypoints]]")], "waypoints = 'home'")), "waypoints",
                                  "array of tables"),
    "waypoints as one table": Case(text(edit(MOVE, "[[waypoints]]", "[waypoints]")), "waypoints", "array of tables"),
    "unknown waypoint key": Case(text(edit(MOVE, "hold_s = 150.0", "hold_s = 150.0\nspeed_mps = 2")),
                                 "waypoints[0].speed_mps", "unknown key"),
    "hold as a string": Case(text(edit(MOVE, "hold_s = 150.0", 'hold_s = "150"')), "waypoints[0].hold_s",
                             "got a string"),
    "only a latitude": Case(text(MILL.replace("lon = -76.45345\n", "")), "waypoints[0].lon", "missing"),
    "local and geographic": Case(text(edit(MOVE, "hold_s = 150.0", "hold_s = 150.0\nlat = 38.98\nlon = -76.48")),
                                 "waypoints[0]", "not both"),
    "nan north": Case(text(edit(MOVE, "north_m = 30.0", "north_m = nan")), "waypoints[0].north_m", "finite"),
    "inf heading": Case(text(edit(MOVE, "heading_deg = 90.0", "heading_deg = inf")), "waypoints[0].heading_deg",
                        "finite"),
    "heading out of range": Case(text(edit(MOVE, "heading_deg = 90.0", "heading_deg = 3600")),
                                 "waypoints[0].heading_deg", "[-360, 360]"),
    "hold of 30 years": Case(text(edit(MOVE, "hold_s = 150.0", "hold_s = 1e9")), "waypoints[0].hold_s", "0..86400"),
    "nan origin": Case(text(edit(MOVE, "lat = 38.9821", "lat = nan")), "frame.origin.lat", "finite"),
    "origin latitude 98": Case(text(edit(MOVE, "lat = 38.9821", "lat = 98.9821")), "frame.origin.lat", "-90..90"),
    "origin longitude -276": Case(text(edit(MOVE, "lon = -76.4867", "lon = -276.4867")), "frame.origin.lon",
                                  "-180..180"),
    "origin without lon": Case(text(edit(MOVE, "lat = 38.9821, lon = -76.4867", "lat = 38.9821")),
                               "frame.origin.lon", "missing"),
    "origin 'first-fix'": Case(text(edit(MOVE, "origin = { lat = 38.9821, lon = -76.4867 }", 'origin = "first-fix"')),
                               "frame.origin", "first_fix"),
    "declination 200": Case(text(edit(MILL, "declination_deg = -11.0", "declination_deg = 200")),
                            "frame.declination_deg", "±90"),
    "nan geofence": Case(text(edit(MOVE, "geofence_radius_m = 200.0", "geofence_radius_m = nan")),
                         "limits.geofence_radius_m", "finite"),
    "negative geofence": Case(text(edit(MOVE, "geofence_radius_m = 200.0", "geofence_radius_m = -200.0")),
                              "limits.geofence_radius_m", "> 0"),
    "zero heading tolerance": Case(text(edit(MOVE, "tolerance_deg = 1.0", "tolerance_deg = 0")),
                                   "limits.tolerance_deg", "(0, 180]"),
    "local waypoint outside the geofence": Case(text(edit(MOVE, "north_m = 30.0", "north_m = 250.0")),
                                                "waypoints[0]", "outside the geofence"),
    "geographic waypoint outside the geofence": Case(text(mill_with_waypoint(*far(160.0))), "waypoints[0]",
                                                     "outside the geofence"),
    "start in the corner of the fence": Case(text(edit(edit(MOVE, "north_m = 0.0", "north_m = 190.0"),
                                                       "east_m = 0.0", "east_m = 190.0")), "start",
                                             "outside the geofence"),
    "repeated waypoint": Case(text(MOVE + WP), "waypoints[1]", "repeats waypoint 1"),
    "repeated geographic waypoint": Case(text(edit(MILL, MILL_WP1, MILL_WP1 + MILL_WP1)), "waypoints[1]",
                                         "repeats waypoint 1"),
    "origin lat and lon swapped": Case(text(edit(MILL, MILL_ORIGIN, "origin = { lat = -76.45382535, lon = 38.99211 }")),
                                       "waypoints[0]", "look swapped"),
    "waypoint lat and lon swapped": Case(text(mill_with_waypoint(-76.45345, 38.99205)), "waypoints[0]",
                                         "the waypoint's lat and lon look swapped"),
    "origin on the antipode": Case(text(ANTIPODE), "waypoints[0]", "a local frame is meaningless that far"),
    "waypoint 500 km away": Case(text(mill_with_waypoint(*far(500_000.0), fence=100_000.0)), "waypoints[0]",
                                 "500.0 km from the origin"),
    "first-fix waypoints too far apart": Case(text(first_fix_pair(400.0)), "waypoints[1]", "no origin puts both"),
    "escape in the name": Case(text(edit(MOVE, 'name = "paper-sim-move"', 'name = "x\\u001b]0;pwned\\u0007"')), "name",
                               "U+001B"),
    "profile named with a NUL": Case(mission_naming('"usna\\u0000sim"'), "profile", "U+0000"),
    "profile that does not exist": Case(mission_naming('"no-such-vessel"'), "profile", "no file at"),
    "profile that is a folder": Case(mission_naming('"."'), "profile", "no file at"),
    "profile that is the mission": Case(mission_naming('"m.toml"'), "profile", "this mission file itself"),
    "profile that is a number": Case(mission_naming("5"), "profile", "got an integer"),
    "profile that is not TOML": Case(mission_naming('"junk.toml"', junk_profile), "junk.toml", "not valid TOML",
                                     file_named=False),
    "profile that is wrong": Case(mission_naming('"vessel.toml"', bad_profile), "mass.m_u", "positive",
                                  file_named=False),
    "a profile instead of a mission": Case(text(SIM), "profile", "missing"),
    "empty mission": Case(text(""), "bad.toml", "the file is empty"),
    "binary mission": Case(data(b"\x7fELF\x02\x01\x01\x00\x00\x00"), "bad.toml", "contains NUL"),
    "mission folder": Case(folder, "a-folder.toml", "not a regular file"),
    "mission that does not exist": Case(nothing, "no-such-file.toml", "no such file"),
    "deeply nested mission": Case(text(top(MOVE, DEEP_ARRAY)), "bad.toml", "nested too deeply"),
}


def check_message(message: str, case: Case, path: Path) -> None:
    assert "Traceback" not in message, message
    if case.file_named:
        assert str(path) in message, message
    assert case.key in message, message
    assert case.says in message, message


# ------------------------------------------------------------------------------------------------ the loaders

@pytest.mark.parametrize("name", sorted(PROFILES))
def test_load_profile_refuses(tmp_path, name):
    case = PROFILES[name]
    path = case.build(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_profile(path)
    check_message(str(info.value), case, path)
    if case.file_named:
        assert str(info.value).startswith(str(path)), "the message must begin with the file"


@pytest.mark.parametrize("name", sorted(MISSIONS))
def test_load_mission_refuses(tmp_path, name):
    case = MISSIONS[name]
    path = case.build(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    check_message(str(info.value), case, path)


def test_a_path_with_a_nul_is_refused_by_name(tmp_path):
    # argv cannot carry a NUL, but a library caller can: the loaders must not leak ValueError
    for load in (load_profile, load_mission):
        with pytest.raises(ConfigError, match="NUL"):
            load(str(tmp_path / "a\x00b.toml"))


# ------------------------------------------------------------------------------------------------ the commands

def cli(*args: str) -> tuple[int, str]:
    """``asvops ARGS`` in-process through the console entry point; (exit code, stdout + stderr)."""
    result = run_cli(*args)
    return result.exit_code, result.output


@pytest.fixture
def no_mock_vessel(monkeypatch):
    """A run that got past validation would start the mock vessel: that is a test failure, not a 12 s run."""
    import asvops.cli.run as run_cli

    class Refused:
        def __init__(self, *a, **k):
            raise AssertionError("the hostile input was accepted: the mock vessel was about to start")

    monkeypatch.setattr(run_cli, "MockVessel", Refused)


def check_cli(code: int, output: str, case: Case, path: Path) -> None:
    assert code == 2, output
    assert output.count("error:") == 1, output
    check_message(output, case, path)


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_profile_check_refuses(tmp_path, name):
    case = PROFILES[name]
    path = case.build(tmp_path)
    png = tmp_path / "out" / "polar.png"
    check_cli(*cli("profile", "check", str(path), "--plot", str(png)), case, path)
    assert not png.exists()


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_plan_with_a_hostile_profile_refuses(tmp_path, name):
    case = PROFILES[name]
    path = case.build(tmp_path)
    png = tmp_path / "out" / "plan.png"
    check_cli(*cli("plan", "paper-sim-move", "--profile", str(path), "--plot", str(png)), case, path)
    assert not png.exists()


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_run_mission_with_a_hostile_profile_records_nothing(tmp_path, no_mock_vessel, name):
    case = PROFILES[name]
    path = case.build(tmp_path)
    logs = tmp_path / "logs"
    check_cli(*cli("run", "mission", "tank-setpoint", "--profile", str(path), "--mock", "--speed", "10",
                   "--no-dashboard", "--log-dir", str(logs)), case, path)
    assert not list(tmp_path.rglob("*.mcap"))


@pytest.mark.parametrize("name", sorted(MISSIONS))
def test_plan_refuses(tmp_path, name):
    case = MISSIONS[name]
    path = case.build(tmp_path)
    png = tmp_path / "out" / "plan.png"
    check_cli(*cli("plan", str(path), "--plot", str(png)), case, path)
    assert not png.exists()


@pytest.mark.parametrize("name", sorted(MISSIONS))
def test_sim_refuses(tmp_path, name):
    case = MISSIONS[name]
    path = case.build(tmp_path)
    csv = tmp_path / "out.csv"
    check_cli(*cli("sim", str(path), "--csv", str(csv)), case, path)
    assert not csv.exists()


@pytest.mark.parametrize("name", sorted(MISSIONS))
def test_run_mission_refuses_and_records_nothing(tmp_path, no_mock_vessel, name):
    case = MISSIONS[name]
    path = case.build(tmp_path)
    logs = tmp_path / "logs"
    check_cli(*cli("run", "mission", str(path), "--profile", "usna-sim", "--mock", "--speed", "10",
                   "--no-dashboard", "--log-dir", str(logs)), case, path)
    assert not list(tmp_path.rglob("*.mcap"))


# ------------------------------------------------------------------------------------------------ as a user runs it

def asvops(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "asvops", *args], capture_output=True, text=True, timeout=120)


def test_the_console_script_refuses_a_deeply_nested_profile(tmp_path):
    path = text(top(SIM, DEEP_ARRAY))(tmp_path)
    proc = asvops("profile", "check", str(path))
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert str(path) in proc.stderr and "nested too deeply" in proc.stderr


def test_the_console_script_refuses_a_swapped_origin_and_records_nothing(tmp_path):
    path = text(edit(MILL, MILL_ORIGIN, "origin = { lat = -76.45382535, lon = 38.9921135 }"))(tmp_path)
    logs = tmp_path / "logs"
    proc = asvops("run", "mission", str(path), "--mock", "--speed", "10", "--no-dashboard", "--log-dir", str(logs))
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert "waypoints[0]" in proc.stderr and "look swapped" in proc.stderr
    assert not list(tmp_path.rglob("*.mcap"))


# ------------------------------------------------------------------------------------------------ what is accepted

def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    # Windows editors write it in front of UTF-8; it carries nothing, so the profile is the same profile
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + SIM.encode())
    a, b = load_profile(path), load_profile("usna-sim")
    assert np.array_equal(a.B, b.B) and np.array_equal(a.M, b.M) and np.array_equal(a.drag, b.drag)


def test_a_turn_on_the_spot_is_not_a_repeat(tmp_path):
    # same position, new heading: a real leg (a pure rotation), unlike a waypoint repeated whole
    turn = WP.replace("heading_deg = 90.0", "heading_deg = 180.0")
    mission = load_mission(text(MOVE + turn)(tmp_path))
    assert np.allclose(mission.waypoints_ned()[:, 2], [np.pi / 2, np.pi])


@pytest.mark.parametrize("seed", range(6))
def test_the_geofence_is_the_geodesic_distance(tmp_path, seed):
    # points placed at a known geodesic distance (pyproj's forward geodesic, independent of the local frame):
    # just inside the fence is accepted, just outside refused, anywhere on the globe and for fences up to 100 km
    rng = np.random.default_rng(seed)
    lat0, lon0 = float(rng.uniform(-70, 70)), float(rng.uniform(-180, 180))
    fence = float(10 ** rng.uniform(1, 5))
    bearing = float(rng.uniform(0, 360))
    base = edit(MILL, MILL_ORIGIN, f"origin = {{ lat = {lat0!r}, lon = {lon0!r} }}")
    base = edit(base, "geofence_radius_m = 150.0", f"geofence_radius_m = {fence!r}")
    for factor, accepted in ((0.995, True), (1.005, False)):
        lon, lat, _ = WGS84.fwd(lon0, lat0, bearing, fence * factor)
        body = base.replace("lat = 38.99205\nlon = -76.45345", f"lat = {lat!r}\nlon = {lon!r}")
        body = body.replace("lat = 38.9921135\nlon = -76.45382535", f"lat = {lat0!r}\nlon = {lon0!r}")
        path = text(body, f"m{factor}.toml")(tmp_path)
        if accepted:
            ned = load_mission(path).waypoints_ned()
            assert np.hypot(*ned[0, :2]) <= fence
        else:
            with pytest.raises(ConfigError, match=r"waypoints\[0\]: .*outside the geofence"):
                load_mission(path)


def test_the_antipode_is_refused_although_the_tangent_plane_puts_it_near(tmp_path):
    # why the geodesic check exists: in the tangent plane the far side of the planet lies within tens of km
    origin = LocalFrame(-38.99205, 103.54655)
    n, e = origin.to_ned(38.99205, -76.45345)
    assert np.hypot(n, e) < 50_000.0
    assert WGS84.inv(103.54655, -38.99205, -76.45345, 38.99205)[2] > 19_000_000.0
    with pytest.raises(ConfigError, match="meaningless that far"):
        load_mission(text(ANTIPODE)(tmp_path))


def test_first_fix_waypoints_are_checked_against_each_other_and_then_the_fix(tmp_path):
    # 250 m apart inside a 150 m fence: an origin between them holds both, so the file is fine ...
    mission = load_mission(text(first_fix_pair(250.0))(tmp_path))
    assert mission.origin.first_fix
    midway_lon, midway_lat, _ = WGS84.fwd(-76.45382535, 38.9921135, 90.0, 125.0)
    ned = mission.check_geofence(midway_lat, midway_lon)
    assert np.all(np.hypot(ned[:, 0], ned[:, 1]) <= 150.0)
    # ... but a first fix at one of them leaves the other outside, and a fix far away leaves both outside
    with pytest.raises(ConfigError, match=r"waypoints\[0\]: waypoint 1 .*outside the geofence"):
        mission.check_geofence(38.9921135, -76.45382535)
    with pytest.raises(ConfigError, match=r"waypoints\[0\].*km from the origin"):
        mission.check_geofence(-38.99, 103.55)


@pytest.mark.parametrize("kind, name", [("profile", "negative mass"), ("profile", "nested arrays"),
                                        ("mission", "repeated waypoint"), ("mission", "origin on the antipode")])
def test_the_loaders_leave_the_files_alone(tmp_path, kind, name):
    # validation only reads: a refused file is neither rewritten nor given company
    case, load = (PROFILES[name], load_profile) if kind == "profile" else (MISSIONS[name], load_mission)
    path = case.build(tmp_path)
    before = path.read_bytes()
    with pytest.raises(ConfigError):
        load(path)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [path.name]


PARSER_CASES = {"not TOML", "duplicate key", "integer of 5000 digits", "nested arrays", "nested inline tables",
                "a dotted key of 20 000 parts", "a table name of 20 000 parts",
                "deeply nested mission", "empty file", "only whitespace", "empty mission"}


TEXT_CASES = [(kind, name) for kind, cases in (("profile", PROFILES), ("mission", MISSIONS)) for name, case in
              sorted(cases.items()) if hasattr(case.build, "content") and name not in PARSER_CASES]


@pytest.mark.parametrize("kind, name", TEXT_CASES)
def test_key_level_cases_are_valid_toml(kind, name):
    # a case about a key must reach validation, not die in the parser (else it tests nothing about the key)
    case = (PROFILES if kind == "profile" else MISSIONS)[name]
    assert isinstance(tomllib.loads(case.build.content), dict)


# ------------------------------------------------------------------------------------------------ messages verbatim

def test_a_value_that_looks_like_markup_is_reported_verbatim(tmp_path):
    # the terminal layer must print a message as text: a "[/]" in a value is no closing tag
    path = text(edit(MOVE, 'north = "true"', 'north = "[/]"'))(tmp_path)
    code, output = cli("plan", str(path))
    assert code == 2 and "frame.north: got '[/]'" in output, output


def test_a_message_keeps_its_bracketed_table_names(tmp_path):
    path = text(edit(MOVE, "north_m = 30.0", "north_m = 250.0"))(tmp_path)
    code, output = cli("plan", str(path))
    assert code == 2 and "[limits] geofence_radius_m" in output, output


def test_a_profile_named_like_markup_is_printed(tmp_path):
    path = text(edit(SIM, 'name = "usna-sim"', 'name = "[/x]"'))(tmp_path)
    code, output = cli("profile", "check", str(path))
    assert code == 0 and "[/x]" in output, output

"""Missions: the shipped ones load with the paper's numbers; malformed ones are refused with clear messages."""

from pathlib import Path

import numpy as np
import pytest

from asvops.errors import ConfigError
from asvops.profiles import MISSIONS_DIR, PROFILES_DIR, load_mission

MILL = (MISSIONS_DIR / "mill-creek.toml").read_text()
SIM = (MISSIONS_DIR / "paper-sim-move.toml").read_text()


def test_shipped_missions():
    sim = load_mission("paper-sim-move")
    assert sim.profile().name == "usna-sim"
    assert np.allclose(sim.waypoints_ned(), [[30.0, -30.0, np.pi / 2]])
    assert sim.start == (0.0, 0.0, 0.0)
    tank = load_mission("tank-setpoint")
    assert tank.start == (4.64, 0.93, 205.40)
    assert np.allclose(tank.waypoints_ned(), [[2.0, 3.0, np.pi]])
    mill = load_mission(MISSIONS_DIR / "mill-creek.toml")
    assert mill.origin.lat == 38.9921135 and mill.origin.lon == -76.45382535
    assert [(w.lat, w.lon) for w in mill.waypoints] == [(38.99205, -76.45345), (38.9921135, -76.45382535)]
    ned = mill.waypoints_ned()
    assert np.hypot(*ned[0, :2]) == pytest.approx(33.3, abs=0.2)  # ~33 m out
    assert np.allclose(ned[1], 0.0, atol=1e-9)  # and back to the origin


def put(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "m.toml"
    path.write_text(text)
    return path


def change(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


BAD = {
    "missing profile key": (change(SIM, 'profile = "usna-sim"', ""), "profile", "missing"),
    "unknown profile": (change(SIM, '"usna-sim"', '"no-such-vessel"'), "profile", "no file at"),
    "no waypoints": (SIM[: SIM.index("[[waypoints]]")], "waypoints", "missing"),
    "waypoint typo": (change(SIM, "hold_s = 150.0", "hold = 150.0"), "waypoints[0].hold", "unknown key"),
    "waypoint both kinds": (change(SIM, "hold_s = 150.0", "hold_s = 150.0\nlat = 1.0\nlon = 1.0"), "waypoints[0]",
                            "not both"),
    "heading string": (change(SIM, "heading_deg = 90.0", 'heading_deg = "east"'), "waypoints[0].heading_deg",
                       "got a string"),
    "negative hold": (change(SIM, "hold_s = 150.0", "hold_s = -1"), "waypoints[0].hold_s", "hold time"),
    "nan north": (change(SIM, "north_m = 30.0", "north_m = nan"), "waypoints[0].north_m", "finite"),
    "outside geofence": (change(SIM, "north_m = 30.0", "north_m = 300.0"), "waypoints[0]", "outside the geofence"),
    "duplicate waypoint": (SIM + SIM[SIM.index("[[waypoints]]"):], "waypoints[1]", "repeats waypoint 1"),
    "bad north": (change(SIM, 'north = "true"', 'north = "grid"'), "frame.north", "'true', 'magnetic'"),
    "bad origin": (change(SIM, "origin = { lat = 38.9821, lon = -76.4867 }", "origin = 5"), "frame.origin",
                   "first_fix"),
    "origin lat out of range": (change(SIM, "lat = 38.9821", "lat = 98.9821"), "frame.origin.lat", "latitude"),
    "antipodal origin": (change(MILL, "origin = { lat = 38.9921135, lon = -76.45382535 }",
                                "origin = { lat = -38.99, lon = 103.55 }"), "waypoints[0]", "outside the geofence"),
    "geographic waypoint out of range": (change(MILL, "lat = 38.99205", "lat = 138.99205"), "waypoints[0].lat",
                                         "latitude"),
    "time limit zero": (change(SIM, "time_limit_s = 300.0", "time_limit_s = 0"), "limits.time_limit_s", "> 0"),
    "limits typo": (change(SIM, "tolerance_m = 0.05", "tolerence_m = 0.05"), "limits.tolerence_m",
                    "did you mean 'tolerance_m'"),
    "start outside fence": (change(SIM, "north_m = 0.0", "north_m = 5000.0"), "start.north_m", "geofence"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_malformed_missions(tmp_path, case):
    text, key, expected = BAD[case]
    path = put(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    message = str(info.value)
    assert message.startswith(str(path)) and key in message and expected in message, message


def test_profile_path_is_relative_to_the_mission_file(tmp_path):
    (tmp_path / "vessels").mkdir()
    (tmp_path / "vessels" / "mine.toml").write_text((PROFILES_DIR / "usna-sim.toml").read_text())
    mission = load_mission(put(tmp_path, change(SIM, '"usna-sim"', '"vessels/mine.toml"')))
    assert mission.profile_path == (tmp_path / "vessels" / "mine.toml").resolve()


def test_a_bad_profile_named_by_a_mission_is_reported(tmp_path):
    (tmp_path / "broken.toml").write_text("[mass]\nm_u = 1\n")
    with pytest.raises(ConfigError, match="broken.toml"):
        load_mission(put(tmp_path, change(SIM, '"usna-sim"', '"broken.toml"')))


def test_first_fix_origin_defers_the_frame(tmp_path):
    text = change(MILL, "origin = { lat = 38.9921135, lon = -76.45382535 }", 'origin = "first_fix"')
    mission = load_mission(put(tmp_path, text))
    assert mission.origin.first_fix
    frame = mission.frame(38.9921135, -76.45382535)
    assert np.allclose(mission.waypoints_ned(frame), load_mission("mill-creek").waypoints_ned(), atol=1e-9)

"""Vessel profiles: the shipped ones carry the paper's numbers; every kind of bad file gets a clear error."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from asvops.errors import ConfigError
from asvops.profiles import PROFILES_DIR, load_profile

SIM = PROFILES_DIR / "usna-sim.toml"


def test_simulation_profile_has_the_papers_numbers():
    p = load_profile("usna-sim")
    assert np.array_equal(p.M, np.diag([19.0, 35.2, 4.2]))
    assert p.drag[[0, 1, 4]].tolist() == [4.0, 10.0, 1.0] and np.count_nonzero(p.drag) == 3
    assert [t.alpha_deg for t in p.thrusters] == [10, 75, 100, 180, 250, 272]
    assert [t.r_m for t in p.thrusters] == [1.4, 0.87, 0.57, 1.7, 0.87, 0.57]
    assert [t.theta_deg for t in p.thrusters] == [190, 205, 275, 17, 125, 94]
    assert p.tau_max.tolist() == [25.0] * 6
    assert p.gains.kp.tolist() == [5.0] * 3 and p.gains.k.tolist() == [1.0] * 3
    assert p.safety_factor == 0.9
    assert np.all(p.drag_bound >= p.drag)


def test_tank_profile_has_the_papers_numbers():
    p = load_profile("usna-tank")
    assert np.array_equal(p.M, np.diag([15.5, 15.5, 1.5]))
    assert p.drag[[0, 1, 4]].tolist() == [0.0495, 1.521, 0.112]
    assert [t.alpha_deg for t in p.thrusters] == [0, 90, 90, 180, 250, 270]
    assert [t.r_m for t in p.thrusters] == [1.346, 0.873, 0.571, 1.702, 0.873, 0.571]
    assert [t.theta_deg for t in p.thrusters] == [180, 225, 270, 0, 135, 90]
    assert p.gains.kp.tolist() == [0.5] * 3 and p.gains.k.tolist() == [0.3] * 3


def test_openwater_profile_has_the_papers_numbers():
    p = load_profile(PROFILES_DIR / "usna-openwater.toml")
    assert np.array_equal(p.M, np.diag([218.0, 218.0, 25.0]))
    assert p.tau_max.tolist() == [133.0] * 6
    assert p.gains.kp.tolist() == [0.5, 0.5, 5.0] and p.gains.k.tolist() == [30.0, 30.0, 40.0]
    # the physical surge fit stands for the paper's tow-tank curve 27u² − 4.2u + 0.57 within 10 % at 1 m/s+
    for u in (1.0, 1.3, 1.6):
        fit = p.drag[0] * u + p.drag[5] * u * u
        assert fit == pytest.approx(27 * u * u - 4.2 * u + 0.57, rel=0.1)


def test_profiles_are_frozen():
    p = load_profile("usna-sim")
    with pytest.raises(Exception):
        p.safety_factor = 1.0
    with pytest.raises(ValueError):
        p.drag[0] = 1.0


SIM_TEXT = SIM.read_text()


def write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def edit(old: str, new: str) -> str:
    assert old in SIM_TEXT, old
    return SIM_TEXT.replace(old, new, 1)


BAD = {
    "unknown top key": (SIM_TEXT + "\nspeling = 1\n", "speling", "unknown key"),
    "typo in mass": (edit("m_u = 19.0", "mu = 19.0"), "mass.m_u", "is 'mu' a typo"),
    "typo in drag": (edit("X_u = 4.0", "Xu = 4.0"), "drag.Xu", "did you mean 'X_u'"),
    "typo in thruster": (edit("alpha_deg = 10.0", "alpha = 10.0"), "thrusters[0].alpha_deg", "is 'alpha' a typo"),
    "typo in optional key": (edit("N_r = 1.5", "Nr = 1.5"), "drag_bound.Nr", "did you mean 'N_r'"),
    "missing mass": (edit("m_v = 35.2", ""), "mass.m_v", "missing"),
    "negative mass": (edit("m_u = 19.0", "m_u = -19.0"), "mass.m_u", "positive"),
    "zero inertia": (edit("I_r = 4.2", "I_r = 0"), "mass.I_r", "positive"),
    "nan mass": (edit("m_u = 19.0", "m_u = nan"), "mass.m_u", "finite"),
    "inf thrust": (edit("tau_max_N = 25.0", "tau_max_N = inf"), "thrusters[0].tau_max_N", "finite"),
    "string mass": (edit("m_u = 19.0", 'm_u = "heavy"'), "mass.m_u", "got a string"),
    "bool mass": (edit("m_u = 19.0", "m_u = true"), "mass.m_u", "got a boolean"),
    "indefinite M": (edit("m_rv = 0.0", "m_rv = 100.0"), "mass.m_rv", "positive definite"),
    "negative drag": (edit("X_u = 4.0", "X_u = -4.0"), "drag.X_u", ">= 0"),
    "bound below drag": (edit("X_u = 6.0", "X_u = 3.0"), "drag_bound.X_u", "upper bound >= drag.X_u"),
    "angle out of range": (edit("alpha_deg = 10.0", "alpha_deg = 1000.0"), "thrusters[0].alpha_deg", "degrees"),
    "negative radius": (edit("r_m = 1.4", "r_m = -1.4"), "thrusters[0].r_m", "metres"),
    "negative thrust": (edit("tau_max_N = 25.0", "tau_max_N = -25.0"), "thrusters[0].tau_max_N", "newtons"),
    "kp wrong length": (edit("kp = [5.0, 5.0, 5.0]", "kp = [5.0, 5.0]"), "control.kp", "array of 3"),
    "kp negative": (edit("kp = [5.0, 5.0, 5.0]", "kp = [5.0, -5.0, 5.0]"), "control.kp[1]", "positive"),
    "kp table": (edit("kp = [5.0, 5.0, 5.0]", "kp = { x = 1 }"), "control.kp", "array of 3"),
    "gamma wrong length": (edit("gamma = 1.0", "gamma = [1.0, 2.0]"), "control.gamma", "array of 10"),
    "safety factor > 1": (edit("safety_factor = 0.9", "safety_factor = 1.5"), "control.safety_factor", "(0, 1]"),
    "rate zero": (edit("rate_hz = 10.0", "rate_hz = 0"), "control.rate_hz", "Hz"),
    "mass not a table": (edit("[mass]\n", "mass = 3\n[massx]\n"), "mass", "expected a table"),
    "duplicate names": (edit('name = "T2"', 'name = "T1"'), "thrusters", "used twice"),
    "no thrusters": (SIM_TEXT[: SIM_TEXT.index("[[thrusters]]")], "thrusters", "missing"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_malformed_profile_is_refused_naming_file_key_and_value(tmp_path, case):
    text, key, expected = BAD[case]
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_profile(path)
    message = str(info.value)
    assert message.startswith(str(path)), message
    assert key in message, message
    assert expected in message, message


def non_spanning_text() -> str:
    doc = tomllib.loads(SIM_TEXT)
    # drop thruster 1 (see test_thrusters: configuration (34) without it cannot positively span)
    lines = SIM_TEXT.split("[[thrusters]]")
    return "[[thrusters]]".join([lines[0]] + lines[2:]) if doc else ""


def test_non_spanning_thrusters_are_refused(tmp_path):
    path = write(tmp_path, non_spanning_text())
    with pytest.raises(ConfigError, match=r"thrusters: .*do not positively span"):
        load_profile(path)


@pytest.mark.parametrize(
    "content, expected",
    [
        (b"", "empty"),
        (b"   \n\n", "empty"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "not a text file"),
        (b"\xff\xfe\xfa garbage", "not UTF-8"),
        (b"[mass\nm_u = 1", "not valid TOML"),
        (b"name = 'x'\nname = 'y'\n", "not valid TOML"),
    ],
)
def test_unreadable_files(tmp_path, content, expected):
    path = tmp_path / "p.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=expected):
        load_profile(path)


def test_missing_path_and_directory(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_profile(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not a regular file"):
        load_profile(tmp_path)


def test_defaults_fill_optional_keys(tmp_path):
    text = edit("gamma = 1.0             # Γ = I, as in the paper\n", "")
    p = load_profile(write(tmp_path, text))
    assert p.gains.gamma.tolist() == [1.0] * 10
    assert math.isclose(p.tau_bar_net, load_profile("usna-sim").tau_bar_net)

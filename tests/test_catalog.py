"""Finding profiles and missions by name: the user's folder first, then the shipped ones (package data)."""

from __future__ import annotations

import fnmatch
import os
import tomllib
from pathlib import Path

import pytest

import asvops
from asvops import catalog
from asvops.errors import ConfigError
from asvops.profiles import MISSIONS_DIR, PROFILES_DIR, load_mission, load_profile

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def user(tmp_path, monkeypatch) -> Path:
    """An empty user profiles folder, in use."""
    folder = tmp_path / "user-profiles"
    monkeypatch.setenv("ASVOPS_PROFILES", str(folder))
    return folder


def test_the_shipped_files_are_package_data(user):
    package = Path(asvops.__file__).resolve().parent
    assert catalog.shipped_folder().resolve() == package / "data" / "profiles" == PROFILES_DIR.resolve()
    assert MISSIONS_DIR.resolve() == package / "data" / "profiles" / "missions"
    assert catalog.shipped_names("profile") == ["usna-openwater", "usna-sim", "usna-tank"]
    assert catalog.shipped_names("mission") == ["mill-creek", "paper-sim-move", "tank-setpoint"]
    for name in catalog.shipped_names("profile"):
        assert load_profile(name).source == str(PROFILES_DIR / f"{name}.toml")
    for name in catalog.shipped_names("mission"):
        mission = load_mission(name)
        assert mission.source == str(MISSIONS_DIR / f"{name}.toml")
        assert mission.profile_path.parent == PROFILES_DIR  # by name: the shipped profile


def test_every_shipped_file_is_declared_as_package_data():
    # what pyproject.toml's [tool.setuptools.package-data] puts into the wheel covers every file that is there
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    data = REPO / "asvops" / "data"
    files = [p for p in data.rglob("*") if p.is_file() and "__pycache__" not in p.parts]
    assert files
    for path in files:
        package = ".".join(path.parent.relative_to(REPO).parts)
        patterns = config.get(package, [])
        assert any(fnmatch.fnmatch(path.name, pattern) for pattern in patterns), f"{path} is not package data"


def test_the_user_folder_comes_first_and_missions_find_profiles_there(user):
    (user / "missions").mkdir(parents=True)
    tank = (PROFILES_DIR / "usna-tank.toml").read_text()
    (user / "usna-tank.toml").write_text(tank.replace('name = "usna-tank"', 'name = "our-tank"'))
    (user / "boat.toml").write_text(tank.replace('name = "usna-tank"', 'name = "boat"'))
    mission = (MISSIONS_DIR / "tank-setpoint.toml").read_text()
    (user / "missions" / "ours.toml").write_text(mission.replace('profile = "usna-tank"', 'profile = "boat"'))
    (user / "missions" / "mine-rel.toml").write_text(mission.replace('profile = "usna-tank"',
                                                                     'profile = "../boat.toml"'))
    assert load_profile("usna-tank").name == "our-tank"  # the user's copy replaces the shipped one
    assert load_profile("usna-sim").source == str(PROFILES_DIR / "usna-sim.toml")
    assert load_mission("ours").profile().name == "boat"  # by name
    assert load_mission("mine-rel").profile().name == "boat"  # by a path relative to the mission file
    assert load_mission("tank-setpoint").profile().name == "our-tank"  # a shipped mission, the user's profile
    assert catalog.names("profile") == ["boat", "usna-openwater", "usna-sim", "usna-tank"]
    assert catalog.names("mission") == ["mill-creek", "mine-rel", "ours", "paper-sim-move", "tank-setpoint"]
    assert "yours (" in catalog.unknown("profile", "bot") and "did you mean boat?" in catalog.unknown("profile", "bot")


def test_the_user_folder_defaults_to_the_config_home(monkeypatch, tmp_path):
    monkeypatch.delenv("ASVOPS_PROFILES", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "cfg"))
    assert catalog.user_folder() == tmp_path / "cfg" / "asvops" / "profiles"
    monkeypatch.delenv("XDG_CONFIG_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert catalog.user_folder() == tmp_path / "home" / ".config" / "asvops" / "profiles"


def test_paths_are_paths_and_a_file_here_wins_over_a_name(user, tmp_path, monkeypatch):
    here = tmp_path / "here"
    here.mkdir()
    monkeypatch.chdir(here)
    (here / "usna-sim").write_text((PROFILES_DIR / "usna-tank.toml").read_text())  # a file named like a profile
    assert load_profile("usna-sim").name == "usna-tank"
    with pytest.raises(ConfigError, match="no such file") as info:
        load_profile("usna-sim.toml")  # an extension: a path, never a name
    assert "did you mean" not in str(info.value)
    with pytest.raises(ConfigError, match="no such file"):
        load_mission(os.path.join("sub", "mill-creek"))


@pytest.mark.parametrize("text,expected", [("usna-sim", True), ("mill-creek", True), ("a/b", False),
                                           ("a.toml", False), ("", False), (".", False), ("..", False),
                                           ("a\\b", False), ("a\x00b", False)])
def test_what_reads_as_a_name(text, expected):
    assert catalog.is_name(text) is expected


def test_unknown_names_suggest_close_ones_and_list_the_shipped(user):
    with pytest.raises(ConfigError) as info:
        load_mission("mill-crek")
    assert str(info.value) == ("no mission named mill-crek (and no such file); did you mean mill-creek? shipped "
                               "missions: mill-creek, paper-sim-move, tank-setpoint")
    with pytest.raises(ConfigError, match=r"did you mean usna-sim\? "):
        load_profile("usna-sm")
    assert catalog.closest("usna", catalog.names("profile")) == ["usna-sim", "usna-tank"]  # as close as each other
    assert catalog.closest("tank", catalog.names("mission")) == ["tank-setpoint"]  # a part of it
    with pytest.raises(ConfigError) as info:
        load_profile("qqq")
    assert "did you mean" not in str(info.value) and "shipped profiles: usna-openwater" in str(info.value)


def test_completion_helpers(user):
    assert catalog.complete_mission("") == ["mill-creek", "paper-sim-move", "tank-setpoint"]
    assert catalog.complete_profile("usna-s") == ["usna-sim"]
    assert catalog.complete_profile("/abs") == []

"""``asvops profile check`` as a user runs it: a real process, real exit codes, no tracebacks."""

import json
import subprocess
import sys

import numpy as np
import pytest

from _helpers import run_cli

from asvops.capability import failure_groups
from asvops.core.thrusters import PURE_AXES, reach, tau_bar_net
from asvops.profiles import PROFILES_DIR, load_profile


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "asvops", *args], capture_output=True, text=True, timeout=120)


def test_check_json_reports_geometry_and_capability(tmp_path):
    png = tmp_path / "polar.png"
    proc = run("profile", "check", "usna-sim", "--json", "--plot", str(png))
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    profile = load_profile("usna-sim")
    assert report["positive_span"] is True
    assert np.allclose(report["B"], profile.B)
    assert report["tau_bar_net"] == pytest.approx(profile.tau_bar_net)
    assert [t["alpha_deg"] for t in report["thrusters"]] == [10, 75, 100, 180, 250, 272]
    assert report["max_pure"]["surge_forward_N"] == pytest.approx(reach(profile.B, profile.tau_max, np.array([1, 0, 0])))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_check_prints_tables():
    proc = run("profile", "check", "usna-tank")
    assert proc.returncode == 0, proc.stderr
    assert "Positively spans" in proc.stdout and "τ̄_net" in proc.stdout


@pytest.mark.parametrize("content", ["[mass]\nm_u = -1\n", "not toml at all [", ""])
def test_invalid_profile_is_one_message_and_exit_2(tmp_path, content):
    path = tmp_path / "broken.toml"
    path.write_text(content)
    proc = run("profile", "check", str(path))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert str(path) in proc.stderr and proc.stderr.count("error:") == 1


def test_missing_profile_and_bad_arguments():
    proc = run("profile", "check", "no-such-profile")
    assert proc.returncode == 2 and "no such file" in proc.stderr and "Traceback" not in proc.stderr
    proc = run("profile", "check")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    proc = run("profile", "check", "usna-sim", "--plot", "/nonexistent-dir/x.png")
    assert proc.returncode == 2 and "cannot write the plot" in proc.stderr


# ---- single failures (in-process, through the console entry point) ----

def profile_with_thrusters(tmp_path, thrusters: list[tuple[str, float, float, float, float]]) -> str:
    """usna-sim's hull and settings with other thrusters (name, α°, r m, θ°, τ_max N), wired two per controller."""
    text = (PROFILES_DIR / "usna-sim.toml").read_text()
    text = text[:text.index("[[thrusters]]")].replace('name = "usna-sim"', 'name = "test-vessel"')
    for name, alpha, r, theta, tau in thrusters:
        text += (f'[[thrusters]]\nname = "{name}"\nalpha_deg = {alpha}\nr_m = {r}\ntheta_deg = {theta}\n'
                 f"tau_max_N = {tau}\n\n")
    path = tmp_path / "test-vessel.toml"
    path.write_text(text)
    return str(path)


def test_check_json_reports_every_single_failure():
    result = run_cli("profile", "check", "usna-sim", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    sf = report["single_failure"]
    profile = load_profile("usna-sim")
    assert [c["name"] for c in sf["thrusters"]] == [f"thruster T{i}" for i in range(1, 7)]
    assert [c["name"] for c in sf["controllers"]] == ["controller 0", "controller 1", "controller 2"]
    assert [c["lost"] for c in sf["controllers"]] == [["T1", "T2"], ["T3", "T4"], ["T5", "T6"]]
    assert sf["intact_tau_bar_net"] == pytest.approx(report["tau_bar_net"])
    for case in sf["thrusters"] + sf["controllers"]:
        left = profile.tau_max.copy()
        for name in case["lost"]:
            left[[t.name for t in profile.thrusters].index(name)] = 0.0
        assert set(case) == {"name", "lost", "positive_span", "tau_bar_net", "max_pure"}
        assert case["max_pure"].keys() == report["max_pure"].keys()
        assert case["tau_bar_net"] == pytest.approx(tau_bar_net(profile.B, left) if case["positive_span"] else 0.0)
        assert case["positive_span"] == (case["tau_bar_net"] > 0)
        for key, u in PURE_AXES:
            assert case["max_pure"][key] == pytest.approx(reach(profile.B, left, np.array(u)), abs=1e-9), key
    cases = sf["thrusters"] + sf["controllers"]
    worst = min(cases, key=lambda c: c["tau_bar_net"])  # min keeps the first of equals (here several are 0)
    assert sf["worst"] == {"kind": "thruster", **worst}
    assert sf["worst"]["name"] == "thruster T1" and sf["worst"]["positive_span"] is False


def test_check_text_names_the_worst_single_failure():
    result = run_cli("profile", "check", "usna-sim")
    assert result.exit_code == 0, result.output
    assert "Single failures" in result.stdout and "controller 1" in result.stdout
    assert "worst single failure: thruster T1 leaves the vessel unable to positively span R³" in result.stdout


def test_redundant_vessel_reports_the_worst_remaining_capability(tmp_path):
    # configuration (34) twice over, the copies on other controllers: no single failure breaks the span
    config = [(10, 1.4, 190), (75, 0.87, 205), (100, 0.57, 275), (180, 1.7, 17), (250, 0.87, 125), (272, 0.57, 94)]
    path = profile_with_thrusters(tmp_path, [(f"T{i + 1}{copy}", a, r, th, 25.0)
                                             for copy in "ab" for i, (a, r, th) in enumerate(config)])
    result = run_cli("profile", "check", path, "--json")
    assert result.exit_code == 0, result.output
    sf = json.loads(result.stdout)["single_failure"]
    assert len(sf["thrusters"]) == 12 and len(sf["controllers"]) == 6
    assert all(c["positive_span"] for c in sf["thrusters"] + sf["controllers"])
    worst = sf["worst"]
    # losing T6a costs as much as losing its controller (T5a, T6a): the first of equals is reported
    assert worst["name"] == "thruster T6a" and worst["kind"] == "thruster"
    controller_2 = next(c for c in sf["controllers"] if c["name"] == "controller 2")
    assert worst["tau_bar_net"] == pytest.approx(controller_2["tau_bar_net"], rel=1e-9)
    assert worst["tau_bar_net"] == pytest.approx(min(c["tau_bar_net"] for c in sf["thrusters"] + sf["controllers"]))
    assert 0 < worst["tau_bar_net"] < sf["intact_tau_bar_net"]
    text = run_cli("profile", "check", path)
    assert text.exit_code == 0, text.output
    line = (f"worst single failure: {worst['name']}: τ̄_net {worst['tau_bar_net']:.2f} N of "
            f"{sf['intact_tau_bar_net']:.2f} N")
    assert line in text.stdout


def test_a_vessel_that_loses_the_span_with_any_one_thruster_says_so(tmp_path):
    # four thrusters (the fewest that can positively span R³): losing any one leaves three, which never can
    path = profile_with_thrusters(tmp_path, [("F1", 45, 1, 0, 10), ("F2", 315, 1, 0, 10), ("A1", 135, 1, 180, 10),
                                             ("A2", 225, 1, 180, 10)])
    result = run_cli("profile", "check", path, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["positive_span"] is True and report["tau_bar_net"] == pytest.approx(10.0)
    sf = report["single_failure"]
    assert [(c["name"], c["positive_span"], c["tau_bar_net"]) for c in sf["thrusters"]] == [
        (f"thruster {n}", False, 0.0) for n in ("F1", "F2", "A1", "A2")]
    assert sf["worst"]["name"] == "thruster F1" and sf["worst"]["positive_span"] is False
    text = run_cli("profile", "check", path)
    assert text.exit_code == 0, text.output
    assert "worst single failure: thruster F1 leaves the vessel unable to positively span R³" in text.stdout
    broken = "thruster F1, thruster F2, thruster A1, thruster A2, controller 0, controller 1"
    assert broken in " ".join(text.stdout.split())


def test_failure_groups_follow_the_wiring():
    for name in ("usna-sim", "usna-tank", "usna-openwater"):
        profile = load_profile(name)
        groups = failure_groups(profile)
        assert list(groups)[:6] == [f"thruster {t.name}" for t in profile.thrusters]
        assert {k: v for k, v in groups.items() if k.startswith("controller")} == {
            "controller 0": (0, 1), "controller 1": (2, 3), "controller 2": (4, 5)}

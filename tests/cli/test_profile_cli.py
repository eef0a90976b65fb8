"""``asvops profile check`` as a user runs it: a real process, real exit codes, no tracebacks."""

import json
import subprocess
import sys

import numpy as np
import pytest

from asvops.core.thrusters import reach
from asvops.profiles import load_profile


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

"""Pre-flight without the hardware: every missing device is named at once, the recording says the mission did
not start, and ``replay log`` reports that instead of rates over a few milliseconds."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from _helpers import run_cli
from asvops.profiles import load_mission
from asvops.recording import topics as T
from asvops.recording.reader import open_recording


def unplugged_mission(tmp: Path) -> Path:
    """tank-setpoint with every port of its profile pointing where nothing is plugged in."""
    mission = load_mission("tank-setpoint")
    controllers = "".join(f'[[devices.roboteq.ports]]\nurl = "/dev/ttyUSB{2 + i}"\n' for i in range(3))
    profile_text = Path(mission.profile().source).read_text() + "\n" + controllers
    profile_text = profile_text.replace("/dev/ttyUSB", str(tmp / "unplugged-ttyUSB"))
    profile = tmp / "tank.toml"
    profile.write_text(profile_text)
    text = Path(mission.source).read_text().replace('profile = "usna-tank"', f'profile = "{profile}"')
    path = tmp / "unplugged.toml"
    path.write_text(text)
    return path


def test_every_missing_device_is_named_at_once_and_the_recording_says_the_mission_did_not_start(tmp_path):
    logs = tmp_path / "logs"
    proc = subprocess.run([sys.executable, "-m", "asvops", "run", "mission", str(unplugged_mission(tmp_path)),
                           "--no-dashboard", "--json", "--log-dir", str(logs)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 3, proc.stderr[-2000:]
    summary = json.loads(proc.stdout)
    assert summary["outcome"] == "preflight_failed" and summary["cycles"] == 0
    reason = summary["reason"]
    assert reason.startswith("pre-flight failed: 3 devices failed: motors: ")
    for device in ("unplugged-ttyUSB0", "unplugged-ttyUSB1", "unplugged-ttyUSB2"):
        assert device in reason
    for line in ("✗ motors", "✗ gps", "✗ compass"):
        assert line in proc.stderr
    (path,) = logs.glob("*.mcap")
    rec = open_recording(path)
    assert rec.complete
    problems = [m["message"] for _, _, m in rec.messages([T.EVENTS]) if m["message"].startswith("pre-flight: ")]
    assert [p.split(":")[1].strip() for p in problems] == ["motors", "gps", "compass"]

    result = run_cli("replay", "log", path)
    assert result.exit_code == 0
    text = result.output
    assert "ended: pre-flight failed (exit 3)" in text and "the mission did not start" in text
    assert all(p[len("pre-flight: "):] in " ".join(text.split()) for p in problems)
    assert "rate (Hz)" not in text and "saturated" not in text


def test_require_redundancy_refuses_a_plan_a_controller_loss_would_end(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "asvops", "run", "mission", "tank-setpoint", "--mock", "--speed",
                           "max", "--no-dashboard", "--json", "--log-dir", str(tmp_path), "--require-redundancy"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stderr[-2000:]
    summary = json.loads(proc.stdout)
    assert summary["outcome"] == "preflight_failed" and summary["cycles"] == 0
    assert summary["reason"] == ("pre-flight failed: losing controller 0 (P1, P2) would leave thrusters that do not "
                                 "positively span R³: the mission could not be finished after it; "
                                 "--require-redundancy refuses to start")

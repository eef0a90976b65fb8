"""The alarms and honest outcomes on the mock vessel in lockstep: a current beyond the vessel's capability aborts
on the tracking limit with every thruster zeroed, and a mission that ends outside its tolerance says so with its
own exit code, in the summary, the recording and ``replay log``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from _helpers import run_cli
from asvops.recording import topics as T
from asvops.recording.reader import open_recording

ROOT = Path(__file__).resolve().parents[2]


def mock_run(tmp: Path, mission: str, *mock_args: str) -> tuple[int, dict, Path, str]:
    logs = tmp / "logs"
    cmd = [sys.executable, "-m", "asvops", "run", "mission", mission, "--mock", "--speed", "max", "--no-dashboard",
           "--json", "--log-dir", str(logs), "--mock-arg=--utc0=2026-06-01T12:00:00Z",
           *(f"--mock-arg={a}" for a in mock_args)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert "Traceback" not in proc.stderr, proc.stderr
    (path,) = logs.glob("*.mcap")
    return proc.returncode, json.loads(proc.stdout), path, proc.stderr


def test_a_current_beyond_the_vessel_aborts_on_the_tracking_limit_with_thrust_zeroed_first(tmp_path):
    code, summary, path, stderr = mock_run(tmp_path, "mill-creek", "--current=3,0")
    assert code == 1, (summary["reason"], stderr[-2000:])
    assert summary["reason"].startswith("tracking error") and "abort limit 30 m" in summary["reason"]
    rec = open_recording(path)
    assert rec.complete
    events = [m["message"] for _, _, m in rec.messages([T.EVENTS])]
    warned = next(i for i, e in enumerate(events) if "above the warning limit 9 m" in e)
    aborted = next(i for i, e in enumerate(events) if e.startswith("abort: tracking error"))
    zeroed = next(i for i, e in enumerate(events) if "all thrusters zeroed" in e)
    assert warned < aborted < zeroed
    assert any("thrust limit: the demand has exceeded" in e for e in events)
    commands = [m for _, _, m in rec.messages([T.MOTORS_COMMAND])]
    assert np.all(np.array(commands[-1]["tau_N"]) == 0)
    assert [m for _, _, m in rec.messages([T.RUN_SUMMARY])][-1]["exit_code"] == 1


def test_a_mission_that_ends_outside_its_tolerance_has_its_own_exit_code(tmp_path):
    text = (ROOT / "profiles" / "missions" / "tank-setpoint.toml").read_text()
    text = text.replace('profile = "usna-tank"', f'profile = "{ROOT / "profiles" / "usna-tank.toml"}"')
    text = text.replace("tolerance_m = 0.1", "tolerance_m = 0.0001\nwarn_error_m = 0.3\nabort_error_m = 1.0")
    text = text.replace("hold_s = 60.0", "hold_s = 10.0")
    mission = tmp_path / "tight.toml"
    mission.write_text(text)
    code, summary, path, stderr = mock_run(tmp_path, str(mission))
    assert code == 4, (summary["reason"], stderr[-2000:])
    assert summary["within_tolerance"] is False and summary["exit_code"] == 4
    assert summary["reason"].startswith("mission ended outside its tolerance: final error")
    rec = open_recording(path)
    assert any(m["level"] == 3 and "outside its tolerance" in m["message"]  # foxglove.Log WARNING
               for _, _, m in rec.messages([T.EVENTS]))
    result = run_cli("replay", "log", path)
    assert "outside its tolerance" in result.output and "exit 4" in result.output

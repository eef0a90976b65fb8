"""The alarms and honest outcomes on the mock vessel in lockstep: a current beyond the vessel's capability aborts
on the tracking limit with every thruster zeroed, and a mission that ends outside its tolerance says so with its
own exit code, in the summary, the recording and ``replay log``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from _helpers import run_cli
from asvops.profiles import load_mission
from asvops.recording import topics as T
from asvops.recording.reader import open_recording


def mock_run(tmp: Path, mission: str, *mock_args: str, env: dict | None = None) -> tuple[int, dict, Path, str]:
    logs = tmp / "logs"
    cmd = [sys.executable, "-m", "asvops", "run", "mission", mission, "--mock", "--speed", "max", "--no-dashboard",
           "--json", "--log-dir", str(logs), "--mock-arg=--utc0=2026-06-01T12:00:00Z",
           *(f"--mock-arg={a}" for a in mock_args)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                          env=None if env is None else {**os.environ, **env})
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
    assert events[0].startswith("not redundant: losing controller 0 (M1, M2)")  # pre-flight warned
    commands = [m for _, _, m in rec.messages([T.MOTORS_COMMAND])]
    assert np.all(np.array(commands[-1]["tau_N"]) == 0)
    assert [m for _, _, m in rec.messages([T.RUN_SUMMARY])][-1]["exit_code"] == 1


def test_a_mission_that_ends_outside_its_tolerance_has_its_own_exit_code_and_a_first_run_says_it_compiles(tmp_path):
    shipped = load_mission("tank-setpoint")
    text = Path(shipped.source).read_text()
    text = text.replace('profile = "usna-tank"', f'profile = "{shipped.profile().source}"')
    text = text.replace("tolerance_m = 0.1", "tolerance_m = 0.0001\nwarn_error_m = 0.3\nabort_error_m = 1.0")
    text = text.replace("hold_s = 60.0", "hold_s = 10.0")
    mission = tmp_path / "tight.toml"
    mission.write_text(text)
    # an empty kernel cache, as on the first run after an install: the compile is announced before the ports open
    code, summary, path, stderr = mock_run(tmp_path, str(mission), env={"NUMBA_CACHE_DIR": str(tmp_path / "nc")})
    assert code == 4, (summary["reason"], stderr[-2000:])
    lines = stderr.splitlines()
    compiling = next(i for i, line in enumerate(lines) if "compiling the allocator (first run only)" in line)
    compiled = next(i for i, line in enumerate(lines) if "allocator  compiled in" in line)
    ports = next(i for i, line in enumerate(lines) if "✓ ports" in line)
    assert compiling < compiled < ports
    assert summary["within_tolerance"] is False and summary["exit_code"] == 4
    assert summary["reason"].startswith("mission ended outside its tolerance: final error")
    rec = open_recording(path)
    assert any(m["level"] == 3 and "outside its tolerance" in m["message"]  # foxglove.Log WARNING
               for _, _, m in rec.messages([T.EVENTS]))
    result = run_cli("replay", "log", path)
    assert "outside its tolerance" in result.output and "exit 4" in result.output


def test_hold_at_end_keeps_station_at_the_last_waypoint_until_ctrl_c_then_ends_with_the_missions_verdict(tmp_path):
    import re
    import signal

    from _helpers import wait_until

    logs = tmp_path / "logs"
    proc = subprocess.Popen([sys.executable, "-m", "asvops", "run", "mission", "tank-setpoint", "--mock", "--speed",
                             "max", "--no-dashboard", "--hold-at-end", "--log-dir", str(logs),
                             "--mock-arg=--utc0=2026-06-01T12:00:00Z"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    lines: list[str] = []

    def past(t: float) -> bool:  # the plain status lines: "t=   75.1s …"
        line = proc.stdout.readline()
        lines.append(line)
        m = re.match(r"t= *([0-9.]+)s", line)
        return bool(m) and float(m.group(1)) > t

    try:
        wait_until(lambda: past(120.0), timeout=300, message=lambda: "".join(lines[-20:]))  # the plan is 85 s
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, (stdout[-2000:], stderr[-2000:])
    (path,) = logs.glob("*.mcap")
    rec = open_recording(path)
    events = [m["message"] for _, _, m in rec.messages([T.EVENTS])]
    keeping = [e for e in events if e.startswith("station keeping at") and "--hold-at-end" in e]
    assert len(keeping) == 1
    assert any(e.startswith("station kept at the last waypoint for ") and e.endswith("then stopped by SIGINT")
               for e in events)
    assert events[-1] == "run ended: mission complete"
    plans = [m for _, _, m in rec.messages([T.RUN_PLAN])]
    assert plans[-1]["station_keeping"] is True
    assert np.allclose(plans[-1]["start_pose"][:2], [2.0, 3.0])  # the last waypoint, not where the vessel was

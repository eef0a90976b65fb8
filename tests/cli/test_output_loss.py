"""What shows a run never stops it: a closed stdout (``| head -1``), a terminal that hangs up (SIGHUP) and a
closed stderr leave the mission to end as it would have, with its own exit code and a complete recording that
says the dashboard went off. ``devices monitor … | head`` ends quietly with exit 0."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

from _helpers import wait_until
from asvops.recording import topics as T
from asvops.recording.reader import open_recording

RUN = [sys.executable, "-m", "asvops", "run", "mission", "tank-setpoint", "--mock", "--speed", "max",
       "--mock-arg=--utc0=2026-06-01T12:00:00Z"]


def judge(logs: Path, code: int, lost: str) -> None:
    (path,) = logs.glob("*.mcap")
    rec = open_recording(path)
    assert rec.complete
    (summary,) = [m for _, _, m in rec.messages([T.RUN_SUMMARY])]
    assert summary["exit_code"] == code == 0, summary["reason"]
    assert summary["reason"] == "mission complete" and summary["cycles"] > 700
    events = [m["message"] for _, _, m in rec.messages([T.EVENTS])]
    off = [e for e in events if e.startswith("dashboard switched off")]
    assert len(off) == 1 and lost in off[0] and off[0].endswith("the mission goes on"), off
    assert "all thrusters zeroed" in events[-2] and events[-1] == "run ended: mission complete"


def test_a_closed_stdout_ends_the_display_not_the_mission(tmp_path):
    proc = subprocess.Popen([*RUN, "--no-dashboard", "--log-dir", str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    first = proc.stdout.readline()  # `| head -1`
    proc.stdout.close()
    _, stderr = proc.communicate(timeout=600)
    assert first.startswith("✓ ports".encode())
    assert stderr == b"", stderr.decode()[-2000:]  # no traceback, no "Exception ignored"
    judge(tmp_path, proc.returncode, "stdout closed (broken pipe)")


def test_a_closed_stderr_ends_the_progress_lines_not_the_mission(tmp_path):
    # with --json the pre-flight lines go to stderr and the summary to stdout
    proc = subprocess.Popen([*RUN, "--json", "--log-dir", str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stderr.close()
    stdout, _ = proc.communicate(timeout=600)
    judge(tmp_path, proc.returncode, "stderr closed (broken pipe)")
    assert json.loads(stdout)["exit_code"] == 0


def test_a_terminal_that_hangs_up_ends_the_display_not_the_mission(tmp_path):
    proc = subprocess.Popen([*RUN, "--no-dashboard", "--log-dir", str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        assert proc.stdout.readline().startswith("✓ ports".encode())
        proc.send_signal(signal.SIGHUP)
        _, stderr = proc.communicate(timeout=600)
    finally:
        proc.kill()
    assert b"Traceback" not in stderr, stderr.decode()[-2000:]
    judge(tmp_path, proc.returncode, "the terminal hung up (SIGHUP)")


def _ports(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):  # not there yet, or half written
        return {}


def test_devices_monitor_into_head_ends_quietly_with_exit_0(tmp_path):
    ports_file = tmp_path / "ports.json"
    mock = subprocess.Popen([sys.executable, "-m", "mock_devices", "--mission", "mill-creek", "--ports-file",
                             str(ports_file)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        gps = wait_until(lambda: _ports(ports_file).get("gps"), timeout=60)
        for extra in ([], ["--json"]):
            proc = subprocess.Popen([sys.executable, "-m", "asvops", "devices", "monitor", gps, "--kind", "gps",
                                     "--baud", "38400", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            line = proc.stdout.readline()
            proc.stdout.close()
            _, stderr = proc.communicate(timeout=60)
            assert line and proc.returncode == 0 and stderr == b"", (extra, proc.returncode, stderr.decode())
    finally:
        mock.terminate()
        mock.wait(10)

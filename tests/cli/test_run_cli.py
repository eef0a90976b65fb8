"""``asvops run mission --mock`` end to end, as a subprocess over real ptys; the recording is then judged."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from asvops.profiles import PROFILES_DIR
from asvops.recording import topics as T
from asvops.recording.reader import open_recording

EVERY_TOPIC = {T.GPS_FIX, T.GPS_FIX_DETAIL, T.COMPASS_HEADING, T.STATE_ESTIMATE, T.STATE_POSE, T.CONTROL_REFERENCE,
               T.CONTROL_TRACKING, T.ALLOCATION, T.MOTORS_COMMAND, T.LOOP_TIMING, T.LOOP_INPUTS, T.EVENTS,
               T.RUN_SUMMARY, T.RUN_PLAN, "/raw/gps/rx", "/raw/compass/rx", "/raw/roboteq0/tx", "/raw/roboteq0/rx"}


def start(tmp_path: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "asvops", "run", "mission", "tank-setpoint", "--mock",
                             "--speed", "max", "--no-dashboard", "--log-dir", str(tmp_path), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def the_recording(tmp_path: Path):
    files = list(tmp_path.glob("*.mcap"))
    assert len(files) == 1, files
    return open_recording(files[0])


@pytest.fixture(scope="module")
def completed_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("run")
    proc = start(tmp, "--json")
    stdout, stderr = proc.communicate(timeout=240)
    return proc.returncode, stdout, stderr, tmp


def test_mission_completes_on_the_mock(completed_run):
    code, stdout, stderr, _ = completed_run
    assert code == 0, stderr
    summary = json.loads(stdout)
    assert summary["reason"] == "mission complete" and summary["within_tolerance"] is True
    assert "Traceback" not in stderr


def test_the_recording_has_every_topic_and_valid_fixes(completed_run):
    rec = the_recording(completed_run[3])
    assert rec.complete and not rec.truncated
    topics = rec.topics()
    assert EVERY_TOPIC <= set(topics), EVERY_TOPIC - set(topics)
    schema = T.SCHEMAS[T.LOCATION_FIX]
    fixes = [m for _, _, m in rec.messages([T.GPS_FIX])]
    assert len(fixes) > 100
    for m in fixes[:50]:
        jsonschema.validate(m, schema)
    assert {"mission", "profile", "asvops_version", "start_time", "mode"} <= set(rec.metadata)
    assert rec.metadata["mode"] == "mock"
    assert {"usna-tank.toml", "tank-setpoint.toml"} <= set(rec.attachments)


def test_commands_reach_every_thruster_and_end_at_zero(completed_run):
    rec = the_recording(completed_run[3])
    commands = [m for _, _, m in rec.messages([T.MOTORS_COMMAND])]
    tau = np.array([m["tau_N"] for m in commands])
    assert np.all(tau.max(axis=0) > 0), "some thruster was never commanded"
    assert np.all(tau[-1] == 0) and np.all(np.array(commands[-1]["commands"]) == 0)
    # on the wire: the last command to every AX3500 channel is zero
    for i in range(3):
        sent = b"".join(T.raw_data(m) for _, _, m in rec.messages([f"/raw/roboteq{i}/tx"]))
        for ch in (b"!A", b"!B"):
            last = sent.rfind(ch)
            assert last >= 0 and sent[last + 2:last + 4] == b"00", (i, ch, sent[-40:])


def test_final_error_within_the_missions_tolerance(completed_run):
    rec = the_recording(completed_run[3])
    est = [m for _, _, m in rec.messages([T.STATE_ESTIMATE])][-1]
    ref = [m for _, _, m in rec.messages([T.CONTROL_REFERENCE])][-1]
    e = np.array(est["p"]) - np.array(ref["p_d"])
    assert np.hypot(e[0], e[1]) < 0.1  # tank-setpoint: tolerance_m = 0.1


def test_sigint_zeroes_every_thruster_and_closes_the_recording(tmp_path):
    proc = start(tmp_path, "--speed", "2")  # paced, so the signal comes on the way to the waypoint
    deadline = time.monotonic() + 120
    seen = ""
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        seen += line
        if "leg 1 of 1" in line:  # the loop is running and thrusting
            break
    else:
        proc.kill()
        pytest.fail(f"the run never started: {seen}")
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "stopped by SIGINT" in stdout and "Traceback" not in stderr
    rec = the_recording(tmp_path)
    assert rec.complete
    summary = rec.summary_message
    assert summary["exit_code"] == 130
    commands = [m for _, _, m in rec.messages([T.MOTORS_COMMAND])]
    assert np.all(np.array(commands[-1]["tau_N"]) == 0)
    events = [m["message"] for _, _, m in rec.messages([T.EVENTS])]
    assert any("all thrusters zeroed" in e for e in events)


def test_unplugged_hardware_fails_preflight_clearly(tmp_path):
    text = (PROFILES_DIR / "usna-tank.toml").read_text()
    text = text.replace('url = "/dev/ttyUSB0"', f'url = "{tmp_path}/no-gps"')
    (tmp_path / "boat.toml").write_text(text)
    proc = subprocess.run([sys.executable, "-m", "asvops", "run", "mission", "tank-setpoint", "--profile",
                           str(tmp_path / "boat.toml"), "--no-dashboard", "--log-dir", str(tmp_path / "logs")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3
    assert "pre-flight failed" in proc.stderr and f"{tmp_path}/no-gps" in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout


def test_bad_arguments_are_usage_errors(tmp_path):
    for args in (["--speed", "0", "--mock"], ["--speed", "5"], ["--wiring", "can"], ["--method", "x"]):
        proc = subprocess.run([sys.executable, "-m", "asvops", "run", "mission", "tank-setpoint", *args,
                               "--log-dir", str(tmp_path)], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, (args, proc.stderr)


def test_a_vessel_far_from_the_missions_origin_fails_preflight(tmp_path):
    # the mock vessel on the far side of the planet from tank-setpoint's origin (38.98 N, 76.48 W)
    proc = subprocess.run([sys.executable, "-m", "asvops", "run", "mission", "tank-setpoint", "--mock", "--speed",
                           "5", "--no-dashboard", "--log-dir", str(tmp_path), "--mock-arg=--origin=-38.98,103.5"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stderr
    assert "outside its geofence" in proc.stderr and "Traceback" not in proc.stderr + proc.stdout

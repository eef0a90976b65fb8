"""``asvops devices monitor`` and ``asvops devices check`` as a user runs them, against the mock vessel."""

from __future__ import annotations

import datetime as dt
import json
import subprocess
import sys
from pathlib import Path

import pytest

from mock_devices.faults import parse_fault_spec
from mock_devices.vessel import MockVessel, VesselOptions

REPO = Path(__file__).resolve().parents[2]
ORIGIN = (38.9821, -76.4867)


def run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "asvops", "devices", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


@pytest.fixture(scope="module")
def vessel(tmp_path_factory):
    """One mock vessel (AX3500 wiring, 5× real time) for the tests that only read from it."""
    ports = tmp_path_factory.mktemp("mock") / "ports.json"
    v = MockVessel("usna-sim", "paper-sim-move", VesselOptions(speed=5.0, gps_rate_hz=5.0, ports_file=ports,
                                                               compass_noise_deg=0.2))
    v.start()
    yield v
    v.stop()


def json_lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def test_monitor_gps_json_fixes_on_stdout_rejections_on_stderr():
    v = MockVessel("usna-sim", "paper-sim-move", VesselOptions(
        speed=5.0, gps_rate_hz=5.0, faults=(parse_fault_spec("0:gps_bad_checksum::0.3"),
                                            parse_fault_spec("0:gps_garbage::0.2"))))
    with v:
        proc = run("monitor", v.paths()["gps"], "--kind", "gps", "--json", "--count", "12")
    assert proc.returncode == 0, proc.stderr
    records = json_lines(proc.stdout)
    assert len(records) == 12
    for r in records:
        assert {"time", "lat", "lon", "quality", "sats", "hdop"} <= set(r)
        assert r["lat"] == pytest.approx(ORIGIN[0], abs=1e-6) and r["lon"] == pytest.approx(ORIGIN[1], abs=1e-6)
        # a fix whose GGA was garbled by the injected faults comes from the RMC alone: no satellites or HDOP
        assert r["quality"] == 2 and r["sats"] in (9, None) and r["hdop"] in (0.9, None)
        assert r["time"] is not None
        if "T" in r["time"]:
            assert dt.datetime.fromisoformat(r["time"]).tzinfo is not None
        else:
            dt.time.fromisoformat(r["time"])  # before the first RMC: no date yet
    assert any((r["sats"], r["hdop"]) == (9, 0.9) for r in records)
    rejects = json_lines(proc.stderr)
    reasons = {r["reason"] for r in rejects}
    assert "checksum" in reasons and reasons <= {"checksum", "garbage", "partial", "truncated"}
    assert all(isinstance(r["raw"], str) and r["raw"] for r in rejects)
    assert any(r["raw"].startswith("$GP") for r in rejects if r["reason"] == "checksum")


def test_monitor_compass_json(vessel):
    proc = run("monitor", vessel.paths()["compass"], "--kind", "compass", "--json", "--count", "3")
    assert proc.returncode == 0, proc.stderr
    records = json_lines(proc.stdout)
    assert len(records) == 3
    for r in records:
        assert r["reference"] == "magnetic" and abs((r["heading_deg"] + 180) % 360 - 180) < 1.5


def test_monitor_roboteq_plain_and_rabbit_json(vessel):
    proc = run("monitor", vessel.paths()["roboteq"][2], "--kind", "roboteq", "--count", "2", "--interval", "0.05")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()  # not a TTY: plain lines, one per message
    assert len(lines) == 2 and all(line.startswith("power=(0, 0) amps=(0, 0) battery=24.") for line in lines)
    hub = MockVessel("usna-sim", "paper-sim-move", VesselOptions(speed=5.0, wiring="rabbit"))
    with hub:
        proc = run("monitor", hub.paths()["rabbit"], "--kind", "rabbit", "--json", "--count", "2")
    assert proc.returncode == 0, proc.stderr
    assert json_lines(proc.stdout) == [{"type": "hub_status", "battery_volts": 24.0, "fault_bits": 0}] * 2


def test_monitor_missing_port(tmp_path):
    proc = run("monitor", str(tmp_path / "ttyUSB9"), "--kind", "gps", "--count", "1")
    assert proc.returncode == 2 and "not found" in proc.stderr and "Traceback" not in proc.stderr


def test_check_against_a_running_mock(vessel):
    proc = run("check", "--profile", "usna-sim", "--ports-file", str(vessel.ports_file), "--window", "1")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert "all 5 devices answer" in out
    for name in ("gps", "compass", "roboteq0", "roboteq1", "roboteq2"):
        assert any(line.startswith(name) and "answers" in line for line in out.splitlines()), out
    assert "quality 2 (DGPS), 9 satellites" in out and "echo + '+'" in out


def test_check_json_hub_wiring_and_a_silent_controller(tmp_path):
    ports = tmp_path / "ports.json"
    hub = MockVessel("usna-openwater", "mill-creek", VesselOptions(speed=5.0, ports_file=ports))
    with hub:
        proc = run("check", "--profile", "usna-openwater", "--ports-file", str(ports), "--window", "1", "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(proc.stdout)
    assert report["ok"] and report["wiring"] == "rabbit"
    devices = {d["device"]: d for d in report["devices"]}
    assert set(devices) == {"gps", "compass", "rabbit"}
    assert devices["gps"]["rate_hz"] == pytest.approx(1.0, rel=0.3)  # per simulated second
    assert devices["compass"]["reference"] == "magnetic" and devices["rabbit"]["fault_bits"] == 0

    ports2 = tmp_path / "ports2.json"
    v = MockVessel("usna-sim", "paper-sim-move", VesselOptions(
        speed=5.0, ports_file=ports2, faults=(parse_fault_spec("0:motor_silent::1"),)))
    with v:
        proc = run("check", "--profile", "usna-sim", "--ports-file", str(ports2), "--window", "0.5", "--json")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    verdicts = {d["device"]: (d["ok"], d["verdict"]) for d in json.loads(proc.stdout)["devices"]}
    assert verdicts["roboteq1"] == (False, "no answer")
    assert all(ok for name, (ok, _) in verdicts.items() if name != "roboteq1")


def test_check_unplugged_ports_say_not_found(tmp_path):
    text = (REPO / "profiles" / "usna-sim.toml").read_text()
    text = text[: text.index("[devices.gps]")] + text[text.index("# Configuration (34)"):]  # drop its mock ports
    text += f"""
[devices]
motors = "roboteq"
[devices.gps]
url = "{tmp_path}/gps"
[devices.compass]
url = "{tmp_path}/compass"
[[devices.roboteq.ports]]
url = "{tmp_path}/ax0"
[[devices.roboteq.ports]]
url = "{tmp_path}/ax1"
[[devices.roboteq.ports]]
url = "{tmp_path}/ax2"
"""
    profile = tmp_path / "boat.toml"
    profile.write_text(text)
    proc = run("check", "--profile", str(profile))
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = [line for line in proc.stdout.splitlines() if "not found" in line]
    assert len(lines) == 5 and f"{tmp_path}/ax1" in proc.stdout
    assert "5 of 5 devices do not answer" in proc.stdout


def test_check_bad_ports_file_is_a_user_error(tmp_path):
    bad = tmp_path / "ports.json"
    bad.write_text("{not json")
    proc = run("check", "--profile", "usna-sim", "--ports-file", str(bad))
    assert proc.returncode == 2 and str(bad) in proc.stderr and "Traceback" not in proc.stderr

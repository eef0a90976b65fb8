"""``asvops devices monitor`` and ``asvops devices check`` as a user runs them, against the mock vessel."""

from __future__ import annotations

import datetime as dt
import json
import subprocess
import sys
from pathlib import Path

import pytest

from asvops.profiles import PROFILES_DIR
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
    text = (PROFILES_DIR / "usna-sim.toml").read_text()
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


# ------------------------------------------------------------------------------------------------ GPS epochs
# A receiver sends several sentences per epoch (GGA, RMC, VTG, GST); the monitor prints one fix per epoch, the
# epoch's sentences merged, its time with the date as soon as one of them (the RMC) told it.

CAPTURES = REPO / "tests" / "data" / "nmea-captures"  # gpsd's regression captures (BSD-2, COPYING.gpsd)
CAPTURE_FILES = ("nmea-rtk.log", "hemi.log", "saab-r4.log", "firefly-II.log", "pypilot.log", "polarx2.log")


def test_monitor_gps_one_fix_per_epoch_with_its_date(vessel):
    proc = run("monitor", vessel.paths()["gps"], "--kind", "gps", "--json", "--count", "6")
    assert proc.returncode == 0, proc.stderr
    records = json_lines(proc.stdout)
    assert len(records) == 6
    times = [dt.datetime.fromisoformat(r["time"]) for r in records]  # every one with its date: "T" and a zone
    assert all(t.tzinfo is not None for t in times)
    assert all(b - a == dt.timedelta(seconds=0.2) for a, b in zip(times, times[1:]))  # 5 Hz: one line per epoch
    for r in records[1:]:  # (the first may have begun mid-epoch)
        assert r["sentences"] == ["GGA", "RMC", "VTG", "GST"], r
        assert r["speed"] is not None and r["course"] is not None and r["std_lat"] is not None
    proc = run("monitor", vessel.paths()["gps"], "--kind", "gps", "--count", "3")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 3 and all(line.startswith("fix 20") and "T" in line.split()[1] for line in lines), lines
    assert all("m/s" in line and "(GGA+RMC+VTG+GST)" in line for line in lines[1:]), lines


class _ChunkPort:
    """A stand-in for a serial port: the capture's bytes in chunks of random sizes, a quiet read (b"") now
    and then, as a real line goes quiet between epochs, then Ctrl-C."""

    def __init__(self, data: bytes, seed: int) -> None:
        import random

        rng = random.Random(seed)
        self.chunks: list[bytes] = []
        i = 0
        while i < len(data):
            n = rng.randint(1, 300)
            self.chunks.append(data[i:i + n])
            if rng.random() < 0.2:
                self.chunks.append(b"")
            i += n
        self.in_waiting = 0

    def read(self, n: int = 1) -> bytes:
        if not self.chunks:
            raise KeyboardInterrupt
        return self.chunks.pop(0)


def _capture_bytes(name: str) -> bytes:
    path = CAPTURES / name
    if not path.is_file():
        raise FileNotFoundError(f"NMEA captures missing from the repository: {CAPTURES}")
    return b"".join(line for line in path.read_bytes().splitlines(keepends=True) if not line.startswith(b"#"))


@pytest.mark.parametrize("name", CAPTURE_FILES)
def test_monitor_epochs_on_real_receiver_captures(name, monkeypatch):
    """Each real capture through the monitor's loop: exactly one record per epoch, each equal to the last
    (fully merged) Fix the decoder made of that epoch, so VTG and RMC refine the epoch's line instead of
    repeating it; the date, once any RMC or ZDA told one, is on every later fix, the epoch's first included."""
    from asvops.cli import devices as D
    from asvops.devices.nmea import Fix, Heading, NmeaReader

    data = _capture_bytes(name)
    # the oracle: the library's decoder, sentence by sentence; an epoch ends where the next one's first Fix begins
    epochs: list[Fix] = []
    headings = 0
    for d in NmeaReader().feed(data):
        headings += isinstance(d.message, Heading)
        if isinstance(d.message, Fix):
            if d.message.repeat and epochs:
                epochs[-1] = d.message
            else:
                epochs.append(d.message)
    records: list[dict] = []
    lines: list[str] = []
    stats = D._Stats("gps", name)
    output = D._Output(stats, as_json=True, count=None)
    monkeypatch.setattr(D, "print_json", records.append)
    monkeypatch.setattr(output, "reject", lambda reason, raw: None)
    with pytest.raises(KeyboardInterrupt):
        D._monitor_nmea(_ChunkPort(data, seed=len(name)), "gps", output, deadline=float("inf"))
    assert stats.messages == len(records) == len(epochs) + headings > 0
    assert sum(r["type"] == "heading" for r in records) == headings  # headings pass through, one line each
    records = [r for r in records if r["type"] == "fix"]
    assert records == [D.fix_record(f) for f in epochs]
    for r in records:
        assert {"GGA", "RMC"} & set(r["sentences"]), r  # an epoch has a position: never a VTG alone
        assert len(set(r["sentences"])) == len(r["sentences"])
    dated = [i for i, r in enumerate(records) if r["time"] and "T" in r["time"]]
    if dated:
        assert all(r["time"] is None or "T" in r["time"] for r in records[dated[0]:])  # no date lost later
        first_rmc = next(i for i, r in enumerate(records) if "RMC" in r["sentences"] or "T" in (r["time"] or ""))
        assert dated[0] <= first_rmc  # the epoch of the first RMC shows its date, though its GGA came first
    lines.extend(D.fix_line(f) for f in epochs)
    assert all(line.startswith("fix ") and line.endswith(")") for line in lines)


def test_monitor_over_a_pty_prints_one_line_per_epoch_of_a_capture():
    """polarx2 (GGA, RMC, VTG, GSA, GST, … per epoch) written into a pty the monitor reads, as a subprocess."""
    from mock_devices.ptys import open_pty

    from asvops.devices.nmea import Fix, NmeaReader

    data = _capture_bytes("polarx2.log")
    expected = sum(1 for d in NmeaReader().feed(data) if isinstance(d.message, Fix) and not d.message.repeat)
    pty = open_pty()
    try:
        proc = subprocess.Popen([sys.executable, "-m", "asvops", "devices", "monitor", pty.path, "--kind", "gps",
                                 "--json", "--duration", "20", "--count", str(expected)], cwd=REPO,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        import os
        import time

        time.sleep(4.0)  # the monitor opens the port (a slow machine imports for a while)
        for i in range(0, len(data), 512):
            os.write(pty.master, data[i:i + 512])
            time.sleep(0.02)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        pty.close()
    assert proc.returncode == 0, stderr
    records = json_lines(stdout)
    assert len(records) == expected, (len(records), expected)
    assert all({"GGA", "RMC"} & set(r["sentences"]) for r in records)
    times = [r["time"] for r in records]
    assert len(times) == len(set(times))  # one line per epoch, never a position repeated as a new fix


def test_an_epoch_is_printed_once_the_line_has_been_quiet():
    """Without a next epoch (the last one, or a slow receiver), the epoch's line comes once the port has been
    quiet for 0.5 s, not before: a short pause inside the epoch's burst does not split it."""
    from asvops.cli import devices as D
    from asvops.devices.nmea import NmeaReader, frame

    now = [0.0]
    printed = []

    class Out:
        def message(self, record, line):
            printed.append(record)

    epochs = D._Epochs(Out(), clock=lambda: now[0])
    reader = NmeaReader()
    gga = frame("GPGGA,120000.00,3859.526806,N,07627.229068,W,2,09,0.9,0.5,M,0.0,M,,")
    rmc = frame("GPRMC,120000.00,A,3859.526806,N,07627.229068,W,1.0,45.0,171226,,,D")
    vtg = frame("GPVTG,45.0,T,,M,1.0,N,1.9,K,D")
    for sentence, pause in ((gga, 0.2), (rmc, 0.3), (vtg, 0.0)):
        for d in reader.feed(sentence):
            epochs.add(d.message)
        now[0] += pause
        epochs.quiet()
    assert printed == []  # 0.3 s at most between the epoch's sentences: still the same epoch
    now[0] += 0.5
    epochs.quiet()
    assert len(printed) == 1
    r = printed[0]
    assert r["sentences"] == ["GGA", "RMC", "VTG"] and r["time"] == "2026-12-17T12:00:00+00:00"
    assert r["speed"] == pytest.approx(1.0 * 1852 / 3600) and r["course"] == 45.0

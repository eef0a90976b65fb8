"""The mock vessel: it closes the loop through the real drivers over ptys, its compass and GPS say what the plant
does, its ports file / links / shutdown behave, and every fault does what it says on the wire, on time."""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import re
import select
import signal
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from asvops.devices.compass import CompassDriver
from asvops.devices.gps import GpsDriver
from asvops.devices.nmea import Fix, Heading, NmeaReader
from asvops.devices.rabbit import RabbitHub
from asvops.profiles import PROFILES_DIR
from asvops.devices.roboteq import AX3500, MotorBank, ThrusterWiring
from asvops.errors import DeviceError, InputError
from asvops.geo import LocalFrame
from asvops.profiles import load_profile
from mock_devices.faults import parse_fault_spec
from mock_devices.vessel import MockVessel, VesselOptions, compass_reading

from _helpers import wait_until

REPO = Path(__file__).resolve().parents[2]
UTC0 = dt.datetime(2024, 6, 1, 12, 0, 0, tzinfo=dt.timezone.utc)
ORIGIN = (38.99, -76.45)


def seconds(t: dt.datetime | dt.time) -> float:
    """A fix's UTC time as simulated seconds (the mock's GPS time is UTC0 + simulated time)."""
    if isinstance(t, dt.time):
        t = dt.datetime.combine(UTC0.date(), t, tzinfo=t.tzinfo or dt.timezone.utc)
    return (t - UTC0).total_seconds()


@pytest.fixture
def make_vessel():
    made: list[MockVessel] = []

    def make(profile="usna-sim", mission=None, *, faults=(), **kw) -> MockVessel:
        kw.setdefault("utc0", UTC0)
        kw.setdefault("speed", 10.0)
        if mission is None:
            kw.setdefault("origin", ORIGIN)
        faults = tuple(parse_fault_spec(f) if isinstance(f, str) else f for f in faults)
        v = MockVessel(profile, mission, VesselOptions(faults=faults, **kw))
        made.append(v)
        v.start()
        return v

    yield make
    for v in made:
        v.stop()


class Capture:
    """Every byte a device's pty sends, in chunks stamped with the vessel's simulated time on arrival."""

    def __init__(self, vessel: MockVessel, path: str) -> None:
        self.vessel = vessel
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        self.chunks: list[tuple[float, bytes]] = []
        self.error: OSError | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not select.select([self.fd], [], [], 0.01)[0]:
                continue
            try:
                data = os.read(self.fd, 65536)
            except BlockingIOError:
                continue
            except OSError as e:
                self.error = e
                return
            if not data:
                self.error = OSError("end of file")
                return
            self.chunks.append((self.vessel.sim_time(), data))

    def write(self, data: bytes) -> None:
        os.write(self.fd, data)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        os.close(self.fd)

    def data(self, t0: float = -math.inf, t1: float = math.inf) -> bytes:
        return b"".join(d for t, d in self.chunks if t0 <= t < t1)

    def decode(self) -> tuple[list[tuple[float, object]], list[tuple[float, str]], NmeaReader]:
        """(arrival, message) for every decoded Fix/Heading, (arrival, reason) for every rejection."""
        reader = NmeaReader(prompts=b">")
        messages, rejects = [], []
        for t, data in self.chunks:
            before = Counter(reader.counts)
            for d in reader.feed(data):
                if d.message is not None:
                    messages.append((t, d.message))
            after = Counter(reader.counts)
            for reason in ("checksum", "truncated", "garbage", "too_long", "malformed"):
                rejects.extend([(t, reason)] * (after[reason] - before[reason]))
        return messages, rejects, reader


_SENTENCE = re.compile(rb"\$(GP[A-Z]{3}),([^*\r\n$]*)\*([0-9A-Fa-f]{2})(\r\n)?")


def raw_sentences(raw: bytes) -> list[dict]:
    """Every complete ``$GP…*HH`` in the raw stream with its epoch time (a VTG takes its epoch's), whether its
    checksum is right and whether CR LF followed it: judged by content, not by when it arrived."""
    out, epoch = [], None
    for m in _SENTENCE.finditer(raw):
        kind, fields = m[1][2:].decode(), m[2].decode()
        if kind in ("GGA", "RMC", "GST") and fields[:9].replace(".", "").isdigit():
            hh, mm, ss = int(fields[0:2]), int(fields[2:4]), float(fields[4:9])
            epoch = seconds(dt.time(hh, mm)) + ss
        if epoch is None:
            continue  # the tail of an epoch begun before the capture opened
        body = m[1] + b"," + m[2]
        x = 0
        for b in body:
            x ^= b
        out.append({"type": kind, "epoch": epoch, "checksum_ok": x == int(m[3], 16), "crlf": bool(m[4])})
    return out


def gps_fixes(messages, sentence="GGA") -> list[Fix]:
    return [m for _, m in messages if isinstance(m, Fix) and m.sentence == sentence]


def event(vessel: MockVessel, name: str, **match) -> dict:
    for e in vessel.events:
        if e["event"] == name and all(e.get(k) == v for k, v in match.items()):
            return e
    raise AssertionError(f"no {name} {match} event in {list(vessel.events)}")


# ----------------------------------------------------------------------------------------------------------
# The loop is closed


def model(profile, tau_cmd: np.ndarray, lag_s: float, t_end: float):
    """The 3-DOF vessel of the paper, M ν̇ + C(ν)ν + D(ν)ν = Bτ, ṗ = R(ψ)ν, τ̇ = (τ_cmd − τ)/T, from rest at the
    origin with heading 0, integrated with scipy (written out here independently of asvops.core.plant)."""
    b, d, B = profile.body, np.asarray(profile.drag), np.asarray(profile.B)
    M = np.array([[b.m_u, 0, 0], [0, b.m_v, b.m_rv], [0, b.m_rv, b.I_r]])
    n = B.shape[1]

    def f(t, y):
        psi, nu, tau = y[2], y[3:6], y[6:]
        u, v, r = nu
        C = np.array([[0, 0, -(b.m_v * v + b.m_rv * r)], [0, 0, b.m_u * u], [b.m_v * v + b.m_rv * r, -b.m_u * u, 0]])
        V = np.array([[u, 0, 0, 0, 0, abs(u) * u, 0, 0, 0, 0],
                      [0, v, r, 0, 0, 0, abs(v) * v, abs(v) * r, 0, 0],
                      [0, 0, 0, v, r, 0, 0, 0, abs(v) * v, abs(v) * r]])
        nu_dot = np.linalg.solve(M, B @ tau - C @ nu - V @ d)
        R = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
        return np.concatenate([R @ nu, nu_dot, (tau_cmd - tau) / lag_s])

    return solve_ivp(f, (0.0, t_end), np.zeros(6 + n), dense_output=True, rtol=1e-9, atol=1e-9).sol


@pytest.mark.parametrize("wiring", ["roboteq", "rabbit"])
def test_constant_thrust_moves_the_gps_north_at_the_model_speed(make_vessel, wiring):
    # usna-openwater: m_u = m_v (no Munk moment), and thruster M1 pushes straight ahead on the centreline
    profile = load_profile("usna-openwater")
    # 2.5×: a 1 s watchdog is 0.4 s of wall time, which a driver thread starved on a busy machine still makes
    v = make_vessel(profile, wiring=wiring, speed=2.5, gps_rate_hz=10.0, gps_noise_m=0.0, lag_s=0.2)
    paths = v.paths()
    fixes: list[Fix] = []

    def on_receive(item) -> None:
        m = getattr(item, "message", None)
        if isinstance(m, Fix) and not m.repeat and m.has_fix:
            fixes.append(m)

    gps = GpsDriver(paths["gps"], queue_size=0, on_receive=on_receive)
    gps.start()
    stop = threading.Event()
    try:
        if wiring == "roboteq":
            # keep-alives every 60 ms of wall time (0.15 s of the vessel's) against that 0.4 s
            wires = [ThrusterWiring(t.controller, t.channel, t.forward_upper) for t in profile.thrusters]
            bank = MotorBank.open(paths["roboteq"], wires, ok_timeout=0.05, reply_timeout=0.15,
                                  keepalive_period=0.06, retry_backoff=0.02)
            bank.command_counts([64, 0, 0, 0, 0, 0])
            tau_cmd = np.array([133.0 * 64 / 127, 0, 0, 0, 0, 0])
            trips = lambda: sum(e.watchdog_trips for e in v.roboteq)  # noqa: E731
        else:
            hub = RabbitHub(paths["rabbit"], 6, ack_timeout=0.5)

            def send() -> None:
                while not stop.is_set():
                    hub.send([500, 0, 0, 0, 0, 0])
                    stop.wait(0.02)

            sender = threading.Thread(target=send, daemon=True)
            sender.start()
            tau_cmd = np.array([66.5, 0, 0, 0, 0, 0])
            trips = lambda: v.hub.watchdog_trips  # noqa: E731
        wait_until(lambda: np.allclose(v.applied_thrust(), tau_cmd), interval=0.001,
                   message=lambda: f"the command to reach the vessel's motors: {v.applied_thrust()} != {tau_cmd}")
        t0 = v.sim_time()
        trips0 = trips()
        assert v.wait_until(t0 + 14.0, timeout=20)
        assert trips() == trips0, "a watchdog stopped the motors during the run"
    finally:
        stop.set()
        if wiring == "roboteq":
            bank.close()
        else:
            sender.join(1)
            hub.close()
        gps.close()

    frame = LocalFrame(*ORIGIN)  # the frame from the origin alone, not the vessel's own
    t = np.array([seconds(f.time) for f in fixes]) - t0
    north, east = (np.array(a) for a in frame.to_ned([f.lat for f in fixes], [f.lon for f in fixes]))
    sol = model(profile, tau_cmd, 0.2, 15.0)
    window = (t > 7.0) & (t < 13.0)
    assert window.sum() >= 50
    gps_speed = np.polyfit(t[window], north[window], 1)[0]
    model_speed = (sol(13.0)[0] - sol(7.0)[0]) / 6.0
    print(f"\n{wiring}: GPS north speed {gps_speed:.4f} m/s, model {model_speed:.4f} m/s, "
          f"ratio {gps_speed / model_speed:.4f}")
    assert model_speed > 1.0
    assert gps_speed == pytest.approx(model_speed, rel=0.03)
    assert np.max(np.abs(east)) < 0.01  # straight north: heading 0 in a true-north frame
    assert np.max(np.abs(north[window] - sol(t[window])[0])) < 0.3  # and where the model says, all along
    assert abs(math.remainder(v.truth().heading_deg, 360.0)) < 1e-6


def test_applied_power_respects_wiring_and_unidirectional_thrusters(make_vessel):
    v = make_vessel("usna-openwater", wiring="roboteq", speed=1.0)
    with v.lock:
        emu = v.roboteq[0]
        emu.power = {"A": 64, "B": -127}  # thruster M1 forward, M2 asked to reverse
        assert v.applied_thrust()[:2] == pytest.approx([133 * 64 / 127, 0.0])
        emu.power = {"A": -64, "B": 127}
        assert v.applied_thrust()[:2] == pytest.approx([0.0, 133.0])


def test_lower_case_forward_and_thrust_curve(tmp_path, make_vessel):
    text = (PROFILES_DIR / "usna-sim.toml").read_text()
    # thruster 1 forward on the lower-case letter, with a measured curve
    text = text.replace('tau_max_N = 25.0', 'tau_max_N = 25.0\nforward = "lower"\n'
                        'thrust_curve = { duty = [0.0, 0.2, 1.0], thrust_N = [0.0, 0.0, 25.0] }', 1)
    path = tmp_path / "curve.toml"
    path.write_text(text)
    v = make_vessel(str(path), speed=1.0)
    with v.lock:
        v.roboteq[0].power = {"A": -int(0.6 * 127), "B": 0}
        assert v.applied_thrust()[0] == pytest.approx(25.0 * (0.6 * 127 // 1 / 127 - 0.2) / 0.8, rel=1e-6)
        v.roboteq[0].power = {"A": 100, "B": 0}
        assert v.applied_thrust()[0] == 0.0


# ----------------------------------------------------------------------------------------------------------
# What the compass and GPS say


@pytest.mark.parametrize("north, declination", [("true", 0.0), ("true", 10.0), ("true", -11.0),
                                                ("magnetic", 10.0), ("magnetic", -11.0)])
@pytest.mark.parametrize("reference", ["magnetic", "true"])
def test_compass_reading_is_the_inverse_of_frame_heading(north, declination, reference):
    frame = LocalFrame(*ORIGIN, north=north, declination_deg=declination)
    for psi_deg in (0.0, 30.0, 179.0, -90.0, 355.0):
        reading = compass_reading(math.radians(psi_deg), frame, reference)
        assert 0.0 <= reading < 360.0
        back = math.degrees(frame.heading(reading, reference))
        assert math.remainder(back - psi_deg, 360.0) == pytest.approx(0.0, abs=1e-9)


def write_mission(tmp_path: Path, north: str, declination: float, heading: float, origin: str | None = None) -> Path:
    origin = origin or f"{{ lat = {ORIGIN[0]}, lon = {ORIGIN[1]} }}"
    origin_line = f'origin = "{origin}"' if origin == "first_fix" else f"origin = {origin}"
    path = tmp_path / f"m-{north}-{declination}-{heading}.toml"
    path.write_text(f"""profile = "usna-sim"
[frame]
north = "{north}"
declination_deg = {declination}
{origin_line}
[start]
north_m = 0.0
east_m = 0.0
heading_deg = {heading}
[[waypoints]]
north_m = 10.0
east_m = 0.0
heading_deg = 0.0
""")
    return path


@pytest.mark.parametrize("north, declination, heading, sentence, expected", [
    ("true", 10.0, 30.0, "HDM", 20.0),       # true frame: magnetic = true − declination
    ("true", 10.0, 30.0, "HDT", 30.0),
    ("true", -11.0, 5.0, "HDM", 16.0),
    ("magnetic", -11.0, 30.0, "HDM", 30.0),  # magnetic frame (the paper's): the compass reads the frame heading
    ("magnetic", -11.0, 30.0, "HDT", 19.0),
])
def test_compass_sends_the_plant_heading_in_its_reference(tmp_path, make_vessel, north, declination, heading,
                                                          sentence, expected):
    mission = write_mission(tmp_path, north, declination, heading)
    v = make_vessel(None, str(mission), compass_sentence=sentence, speed=5.0, compass_noise_deg=0.0)
    with CompassDriver(v.paths()["compass"]) as compass:
        assert compass.wait_for(lambda: compass.latest() is not None, 3.0)
        h = compass.latest().value
    assert h.sentence == sentence and h.reference == ("magnetic" if sentence == "HDM" else "true")
    assert h.degrees == pytest.approx(expected, abs=0.051)
    assert math.degrees(v.frame.heading(h.degrees, h.reference)) == pytest.approx(heading, abs=0.051)


def test_compass_follows_a_turning_vessel(tmp_path, make_vessel):
    mission = write_mission(tmp_path, "true", 10.0, 0.0)
    # a steady wind moment turns the vessel clockwise, towards N / N_r = 0.1 rad/s
    v = make_vessel(None, str(mission), speed=4.0, wind_ned=(0.0, 0.0, 0.1), compass_rate_hz=10.0,
                    compass_noise_deg=0.0)
    pairs = []

    def on_receive(item) -> None:
        if isinstance(getattr(item, "message", None), Heading):
            truth = v.truth()
            pairs.append((item.message.degrees, truth.compass_deg, truth.t))

    with CompassDriver(v.paths()["compass"], on_receive=on_receive, queue_size=0):
        assert v.wait_until(6.0, timeout=10)
        # the driver's thread may lag the vessel on a busy machine: wait for the sentences themselves
        wait_until(lambda: len(pairs) > 40, timeout=20.0, message="40 headings through the driver")
    turned = np.ptp(np.degrees(np.unwrap(np.radians([b for _, b, _ in pairs]))))
    assert turned > 5.0
    # each heading is the plant's when it was sent (0.05° rounding): never ahead of the truth when it arrives,
    # and behind it only by the turn during the delivery
    behind = [math.remainder(truth - sent, 360.0) for sent, truth, _ in pairs]
    assert min(behind) >= -0.051
    # the sentences sent before the driver opened the port wait in the pty and arrive at once, as old as the
    # driver's start took (up to seconds of vessel time on a busy machine): judge the delivery after them
    settled = [b for b, (_, _, t) in zip(behind, pairs) if t >= pairs[0][2] + 1.0]
    assert len(settled) > 10
    assert np.median(settled) < 0.3 and np.percentile(settled, 90) < 1.5


def test_gps_reports_position_speed_and_course_in_the_frame(tmp_path, make_vessel):
    # a magnetic frame: moving along its x axis is moving along magnetic north, i.e. course = declination
    mission = write_mission(tmp_path, "magnetic", -11.0, 0.0)
    v = make_vessel("usna-openwater", str(mission), wiring="rabbit", speed=5.0, gps_rate_hz=5.0, gps_noise_m=0.0,
                    lag_s=0.0)
    with v.lock:
        v.hub.commands = [1000, 0, 0, 0, 0, 0]  # M1 full ahead (the hub's watchdog is armed only by a frame)
    with GpsDriver(v.paths()["gps"]) as gps:
        assert v.wait_until(6.0, timeout=5)
        # the driver's thread may lag the vessel on a busy machine: wait for a fix from after the start
        assert gps.wait_for(lambda: gps.latest() is not None and seconds(gps.latest().value.time) > 5.0, 10.0)
        fix = gps.latest().value
    truth = v.truth()
    n, e = v.frame.to_ned(fix.lat, fix.lon)
    assert truth.p[0] > 3.0 and abs(float(e)) < 0.01
    lag = truth.t - seconds(fix.time)  # the snapshot is later than the fix by this much simulated time
    assert 0 <= truth.p[0] - float(n) <= truth.nu[0] * lag + 0.01
    assert fix.course == pytest.approx(360.0 - 11.0, abs=0.01)
    assert fix.speed == pytest.approx(truth.nu[0], rel=0.05)
    assert fix.quality == 2 and fix.satellites == 9


def test_first_fix_mission_needs_an_origin(tmp_path, make_vessel):
    mission = write_mission(tmp_path, "true", 0.0, 0.0, origin="first_fix")
    with pytest.raises(InputError, match="origin"):
        MockVessel(None, str(mission))
    v = make_vessel(None, str(mission), origin=(10.5, 20.25), speed=5.0)
    with GpsDriver(v.paths()["gps"]) as gps:
        assert gps.wait_for(lambda: gps.latest() is not None, 3.0)
        fix = gps.latest().value
    assert (fix.lat, fix.lon) == pytest.approx((10.5, 20.25), abs=1e-7)


def test_gps_noise_default_per_profile():
    assert MockVessel("usna-openwater", options=VesselOptions(origin=ORIGIN)).gps_noise_m == 1.0
    assert MockVessel("usna-sim", options=VesselOptions(origin=ORIGIN)).gps_noise_m == 0.0
    assert MockVessel("usna-openwater", options=VesselOptions(origin=ORIGIN, gps_noise_m=0.0)).gps_noise_m == 0.0


def test_gps_noise_has_the_rms_asked(make_vessel):
    v = make_vessel("usna-sim", gps_noise_m=0.5, gps_rate_hz=20.0, speed=20.0)
    fixes: list[Fix] = []

    def collect() -> bool:  # drained as they arrive: on a busy machine the driver's thread may lag the vessel
        while not gps.queue.empty():
            m = gps.queue.get_nowait().message
            if isinstance(m, Fix) and m.sentence == "GGA":
                fixes.append(m)
        return len(fixes) >= 200

    with GpsDriver(v.paths()["gps"], queue_size=4096) as gps:
        wait_until(collect, timeout=30.0, interval=0.02, message="200 GGA fixes through the driver")
    n, e = v.frame.to_ned([f.lat for f in fixes], [f.lon for f in fixes])
    assert np.std(n) == pytest.approx(0.5, rel=0.2) and np.std(e) == pytest.approx(0.5, rel=0.2)


def test_bad_options_and_faults_for_the_wrong_wiring():
    with pytest.raises(InputError, match="speed"):
        MockVessel("usna-sim", options=VesselOptions(origin=ORIGIN, speed=0))
    with pytest.raises(InputError, match="origin"):
        MockVessel("usna-sim")
    with pytest.raises(InputError, match="rabbit wiring"):
        MockVessel("usna-sim", options=VesselOptions(origin=ORIGIN, faults=(parse_fault_spec("1:hub_silent"),)))
    with pytest.raises(InputError, match="controller 3 does not exist"):
        MockVessel("usna-sim", options=VesselOptions(origin=ORIGIN, faults=(parse_fault_spec("1:motor_reject:1:3"),)))
    with pytest.raises(InputError, match="no device 'rabbit'"):
        MockVessel("usna-sim", options=VesselOptions(origin=ORIGIN, faults=(parse_fault_spec("1:port_close:1:rabbit"),)))


# ----------------------------------------------------------------------------------------------------------
# As a process: ports file, links, signals


def mock_process(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mock_devices", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def wait_for_file(path: Path, timeout: float = 20.0) -> dict:
    wait_until(path.exists, timeout=timeout, interval=0.02, message=f"{path} to appear")
    return json.loads(path.read_text())  # written atomically: never half a file


def test_process_writes_ports_file_and_links_and_cleans_up_on_sigterm(tmp_path):
    ports, links, log = tmp_path / "ports.json", tmp_path / "dev", tmp_path / "events.jsonl"
    proc = mock_process("--mission", "paper-sim-move", "--speed", "5", "--gps-rate", "5", "--ports-file",
                        str(ports), "--link-dir", str(links), "--json", "--log", str(log))
    try:
        data = wait_for_file(ports)
        assert set(data) == {"gps", "compass", "roboteq", "pid", "speed", "devices"} and data["pid"] == proc.pid
        assert len(data["roboteq"]) == 3 and data["speed"] == 5.0
        printed = json.loads(proc.stdout.readline())
        assert printed == {k: data[k] for k in ("gps", "compass", "roboteq")}
        names = {"gps": data["gps"], "compass": data["compass"],
                 **{f"roboteq{i}": p for i, p in enumerate(data["roboteq"])}}
        assert sorted(os.listdir(links)) == sorted(names)
        for name, path in names.items():
            assert os.readlink(links / name) == path and os.path.exists(path)
        with GpsDriver(str(links / "gps")) as gps:  # the profile can point at the stable name
            assert gps.wait_for(lambda: gps.latest() is not None, 5.0)
            assert gps.latest().value.lat == pytest.approx(38.9821, abs=1e-6)
        with AX3500(str(links / "roboteq1"), reply_timeout=0.2) as ctl:
            assert ctl.enter_serial_mode(0.1) == "already"
    finally:
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(10)
    assert rc == 0, proc.stderr.read()
    assert not ports.exists() and not links.exists()
    events = [json.loads(line)["event"] for line in log.read_text().splitlines()]
    assert events[0] == "started" and events[-1] == "stopped"


def test_process_hub_wiring_and_sigint(tmp_path):
    ports = tmp_path / "ports.json"
    proc = mock_process("--profile", "usna-sim", "--origin", "38.98,-76.48", "--wiring", "rabbit", "--speed", "10",
                        "--ports-file", str(ports), "--quiet")
    try:
        data = wait_for_file(ports)
        assert set(data) == {"gps", "compass", "rabbit", "pid", "speed", "devices"}
        with RabbitHub(data["rabbit"], 6) as hub:
            assert hub.stop_all(wait=1.0)
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    assert not ports.exists()


def test_process_exits_with_its_parent_and_after_its_duration(tmp_path):
    ports = tmp_path / "ports.json"
    cmd = (f"{sys.executable} -m mock_devices --mission paper-sim-move --speed 5 --quiet --exit-with-parent "
           f"--duration 1000 --ports-file {ports} >/dev/null 2>&1 & "
           f"while [ ! -f {ports} ]; do sleep 0.05; done; sleep 0.3")
    shell = subprocess.Popen(["sh", "-c", cmd], cwd=REPO)
    data = wait_for_file(ports, 20)
    assert shell.wait(20) == 0  # the parent is gone
    wait_until(lambda: not ports.exists(), message="the orphaned mock to remove its ports file")
    status = Path(f"/proc/{data['pid']}/status")

    def gone() -> bool:
        try:
            return "zombie" in status.read_text()
        except FileNotFoundError:
            return True

    wait_until(gone, message=f"the orphaned mock (pid {data['pid']}) to exit")
    proc = mock_process("--mission", "paper-sim-move", "--speed", "50", "--duration", "20", "--quiet")
    assert proc.wait(20) == 0


@pytest.mark.parametrize("args, words", [
    (["--mission", "paper-sim-move", "--fault", "1:gps_dropot"], ["--fault", "did you mean 'gps_dropout'"]),
    (["--profile", "usna-sim"], ["origin"]),
    (["--mission", "paper-sim-move", "--faults", "FAULTS"], ["FAULTS", "fault[0].duraton_s"]),
])
def test_process_bad_arguments_exit_2_without_traceback(tmp_path, args, words):
    bad = tmp_path / "faults.toml"
    bad.write_text('[[fault]]\nat_s = 1\nkind = "gps_dropout"\nduraton_s = 2\n')
    proc = mock_process(*[a.replace("FAULTS", str(bad)) for a in args])
    _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "Traceback" not in stderr and stderr.count("error:") == 1
    for w in words:
        assert w.replace("FAULTS", str(bad)) in stderr


# ----------------------------------------------------------------------------------------------------------
# Faults on the wire


def gps_run(make_vessel, faults, until=3.0, **kw):
    kw.setdefault("gps_rate_hz", 10.0)
    v = make_vessel("usna-sim", faults=faults, **kw)
    cap = Capture(v, v.paths()["gps"])
    assert v.wait_until(until, timeout=10)
    cap.stop()
    return v, cap


def assert_on_time(v: MockVessel, kind: str, start: float, end: float | None) -> None:
    s = event(v, "fault_start", kind=kind)
    assert s["sim_time"] == pytest.approx(start, abs=0.011) and s["scheduled_s"] == start
    if end is not None:
        e = event(v, "fault_end", kind=kind)
        assert e["sim_time"] == pytest.approx(end, abs=0.011) and e["scheduled_s"] == end


def test_gps_dropout_sends_nothing_for_its_duration(make_vessel, tmp_path):
    log = tmp_path / "events.jsonl"
    v, cap = gps_run(make_vessel, ["1:gps_dropout:1"], log_path=str(log), speed=5.0)
    epochs = sorted({round(x["epoch"], 2) for x in raw_sentences(cap.data())})
    assert not [t for t in epochs if 1.0 <= t < 2.0]  # not a sentence of those epochs, of any type
    assert [t for t in epochs if 0.5 <= t < 1.0] and [t for t in epochs if 2.0 <= t < 2.5]
    arrivals = [t for t, _ in cap.chunks]
    assert max(b - a for a, b in zip(arrivals, arrivals[1:])) > 0.8  # and no bytes meanwhile
    assert_on_time(v, "gps_dropout", 1.0, 2.0)
    logged = [json.loads(line) for line in log.read_text().splitlines()]
    assert [e["event"] for e in logged if e["event"].startswith("fault_")] == [
        "fault_scheduled", "fault_start", "fault_end"]


def test_gps_no_fix_sends_quality_0_with_empty_fields(make_vessel):
    v, cap = gps_run(make_vessel, ["1:gps_no_fix:1"])
    fixes = gps_fixes(cap.decode()[0])
    inside = [f for f in fixes if 1.0 <= seconds(f.time) < 2.0]
    outside = [f for f in fixes if not 1.0 <= seconds(f.time) < 2.0]
    assert len(inside) == 10 and outside
    assert all(f.quality == 0 and f.lat is None and f.lon is None and not f.has_fix for f in inside)
    assert all(f.quality == 2 and f.has_fix for f in outside)
    raw = cap.data(1.1, 1.9)
    assert re.search(rb"\$GPGGA,\d{6}\.\d\d,,,,,0,00,,,M,,M,,\*[0-9A-F]{2}\r\n", raw)
    assert re.search(rb"\$GPRMC,\d{6}\.\d\d,V,,,,,,,\d{6},,,N\*", raw)
    assert_on_time(v, "gps_no_fix", 1.0, 2.0)


def test_gps_low_quality(make_vessel):
    v, cap = gps_run(make_vessel, ["1:gps_low_quality:1:3"])
    fixes = gps_fixes(cap.decode()[0])
    inside = [f for f in fixes if 1.0 <= seconds(f.time) < 2.0]
    assert len(inside) == 10
    assert all((f.quality, f.satellites, f.hdop) == (1, 3, 9.9) and f.has_fix for f in inside)
    assert all((f.quality, f.satellites) == (2, 9) for f in fixes if seconds(f.time) >= 2.0)


def test_gps_bad_checksum_rate(make_vessel):
    v, cap = gps_run(make_vessel, ["0.5:gps_bad_checksum:2:0.5"], until=3.5)
    sentences = raw_sentences(cap.data())
    inside = [x for x in sentences if 0.5 <= x["epoch"] < 2.5]
    outside = [x for x in sentences if not 0.5 <= x["epoch"] < 2.5]
    assert len(inside) == 80 and len(outside) > 20
    assert all(x["checksum_ok"] for x in outside)
    fraction = sum(not x["checksum_ok"] for x in inside) / len(inside)
    assert 0.3 < fraction < 0.7, fraction
    messages, rejects, reader = cap.decode()
    assert reader.counts["checksum"] == sum(not x["checksum_ok"] for x in sentences)  # what a driver sees
    assert reader.counts["malformed"] == 0  # a wrong checksum, never a damaged body


def test_gps_garbage_and_nuls_do_not_stop_the_fixes(make_vessel):
    v, cap = gps_run(make_vessel, ["0.5:gps_garbage:2:1.0"], until=3.0)
    messages, rejects, reader = cap.decode()
    assert b"\x00" in cap.data()
    assert len([t for t, r in rejects if r == "garbage"]) > 20
    assert not [t for t, r in rejects if t < 0.45]  # none before the fault (arrival is never early)
    assert reader.counts["dropped_bytes"] > 20
    epochs = {round(seconds(f.time), 1) for f in gps_fixes(messages)}
    assert {round(0.6 + 0.1 * k, 1) for k in range(18)} <= epochs  # every epoch still decodes


def test_gps_truncated_sentences(make_vessel):
    v, cap = gps_run(make_vessel, ["0.5:gps_truncated:2:0.5"], until=3.2)
    messages, rejects, _ = cap.decode()
    cut = [t for t, r in rejects if r == "truncated"]
    assert len(cut) > 20 and min(cut) >= 0.45
    fixes = gps_fixes(messages)
    assert [f for f in fixes if 0.5 <= seconds(f.time) < 2.5]  # the rest still decode
    complete = {}
    for _, m in messages:
        if isinstance(m, Fix):
            complete.setdefault(round(seconds(m.time), 1), set()).add(m.sentence)
    for k in range(6):  # after the fault, every epoch is whole again
        assert complete[round(2.5 + 0.1 * k, 1)] == {"GGA", "RMC", "VTG", "GST"}
    assert re.search(rb"\$GP[A-Z]{3},[^*\r\n]*\r\n", cap.data())  # a sentence with no checksum


def test_gps_glued_sentences(make_vessel):
    v, cap = gps_run(make_vessel, ["0.5:gps_glued:2"], until=3.0)
    sentences = raw_sentences(cap.data())
    assert not [x for x in sentences if 0.5 <= x["epoch"] < 2.5 and x["crlf"]]
    assert all(x["crlf"] for x in sentences if x["epoch"] < 0.5 or x["epoch"] >= 2.5)
    assert re.search(rb"\*[0-9A-F]{2}\$GP", cap.data())
    messages, rejects, _ = cap.decode()
    assert not rejects  # glued but complete: nothing lost
    epochs = {round(seconds(f.time), 1) for f in gps_fixes(messages)}
    assert {round(0.6 + 0.1 * k, 1) for k in range(18)} <= epochs


def test_gps_jump_offsets_one_fix(make_vessel):
    v, cap = gps_run(make_vessel, ["1.05:gps_jump::25"], until=2.0)
    fixes = {round(seconds(f.time), 1): f for f in gps_fixes(cap.decode()[0])}
    north = {t: float(v.frame.to_ned(f.lat, f.lon)[0]) for t, f in fixes.items()}
    assert north[1.1] == pytest.approx(25.0, abs=0.01)
    assert [t for t, n in north.items() if abs(n) > 0.01] == [1.1]
    assert event(v, "gps_jump_fix")["sim_time"] == pytest.approx(1.1, abs=1e-6)


def test_compass_freeze_repeats_the_last_heading(make_vessel):
    v = make_vessel("usna-sim", faults=["1:compass_freeze:1"], compass_noise_deg=2.0, compass_rate_hz=10.0)
    cap = Capture(v, v.paths()["compass"])
    assert v.wait_until(3.0, timeout=10)
    cap.stop()
    values = [m.degrees for _, m in cap.decode()[0] if isinstance(m, Heading)]
    runs, n = [], 1
    for a, b in zip(values, values[1:]):
        if a == b:
            n += 1
        else:
            runs.append(n)
            n = 1
    runs.append(n)
    longest = max(runs)
    assert 9 <= longest <= 12  # one second at 10 Hz: the same value, again and again
    assert sorted(runs)[-2] <= 3  # with 2° of noise, never otherwise
    assert_on_time(v, "compass_freeze", 1.0, 2.0)


def test_compass_silent_sends_and_answers_nothing(make_vessel):
    v = make_vessel("usna-sim", faults=["1:compass_silent:1"], speed=2.0, compass_rate_hz=10.0)
    cap = Capture(v, v.paths()["compass"])
    assert v.wait_until(1.2, timeout=5)
    cap.write(b"=i,d\r")
    written_at = v.sim_time()
    assert v.wait_until(2.2, timeout=5)
    cap.write(b"=r,600\r")
    assert v.wait_until(2.6, timeout=5)
    cap.stop()
    arrivals = [t for t, _ in cap.chunks]
    assert max(b - a for a, b in zip(arrivals, arrivals[1:])) > 0.8
    assert cap.data(0.0, 1.0) and cap.data(2.0, 2.6)
    if written_at < 1.95:  # (on a very busy machine the first command may only go out after the fault)
        assert cap.data().count(b">") == 1 and v.compass.commands == ["=r,600"]


def test_port_close_and_a_new_pty_behind_the_same_link(make_vessel, tmp_path):
    links, ports = tmp_path / "dev", tmp_path / "ports.json"
    v = make_vessel("usna-sim", faults=["1:port_close:2:gps"], speed=5.0, gps_rate_hz=10.0, link_dir=str(links),
                    ports_file=str(ports))
    old = v.paths()["gps"]
    assert os.readlink(links / "gps") == old
    holder = os.open(old, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)  # keeps the old pty number from reuse
    try:
        with GpsDriver(str(links / "gps"), reconnect_interval=0.05) as gps:
            assert gps.wait_for(lambda: gps.latest() is not None, 3.0)
            assert v.wait_until(1.3, timeout=5)
            assert not (links / "gps").exists()  # unplugged: the stable name is gone, as with udev
            assert select.select([holder], [], [], 0)[0]
            try:  # reads on the old path fail: end of file (or EIO), as for an unplugged adapter
                assert os.read(holder, 100) == b""
            except OSError:
                pass
            assert v.wait_until(3.4, timeout=5)
            new = v.paths()["gps"]
            assert new != old and os.readlink(links / "gps") == new
            assert json.loads(ports.read_text())["gps"] == new
            assert gps.wait_for(lambda: gps.latest() is not None and gps.latest().age < 0.1, 3.0)
            assert gps.disconnects >= 1 and gps.open_count >= 2  # the driver found it again by the link
            assert seconds(gps.latest().value.time) > 3.0
    finally:
        os.close(holder)
    assert event(v, "port_closed", device="gps")["sim_time"] == pytest.approx(1.0, abs=0.011)
    assert event(v, "port_opened", device="gps", path=new)["sim_time"] == pytest.approx(3.0, abs=0.011)


def test_motor_reject_answers_minus(make_vessel):
    v = make_vessel("usna-sim", faults=["1:motor_reject:2:1"], speed=2.0)
    paths = v.paths()["roboteq"]
    with AX3500(paths[1], reply_timeout=0.1, retries=0) as ctl, AX3500(paths[0], reply_timeout=0.1) as other:
        ctl.send("A", 0x10)
        assert v.wait_until(1.2, timeout=5)
        with pytest.raises(DeviceError, match="not acknowledged"):
            ctl.send("A", 0x20)
        assert ctl.status.rejects == 1 and ctl.responding  # it echoed, then '-'
        assert v.roboteq[1].power["A"] != 0x20  # not applied (0x10, or 0 if its watchdog tripped meanwhile)
        other.send("B", 0x30)  # the other controllers are fine
        assert v.roboteq[0].power["B"] == 0x30
        assert v.wait_until(3.1, timeout=5)
        ctl.send("A", 0x20)
        assert v.roboteq[1].power["A"] == 0x20
    assert b"!A20\r-\r" in bytes(v.devices["roboteq1"].tx)
    assert_on_time(v, "motor_reject", 1.0, 3.0)


def test_motor_silent_stops_echoing(make_vessel):
    v = make_vessel("usna-sim", faults=["1:motor_silent:2:0"], speed=2.0)
    with AX3500(v.paths()["roboteq"][0], reply_timeout=0.05, retries=0) as ctl:
        ctl.send("A", 1)
        assert v.wait_until(1.2, timeout=5)
        with pytest.raises(DeviceError):
            ctl.send("A", 2)
        assert not ctl.responding and ctl.status.timeouts == 1
        assert v.wait_until(3.1, timeout=5)
        ctl.send("A", 3)
        assert ctl.responding and v.roboteq[0].power["A"] == 3


def hub_sender(hub: RabbitHub, values, stop: threading.Event) -> threading.Thread:
    def run() -> None:
        while not stop.is_set():
            hub.send(values)
            stop.wait(0.02)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def test_hub_motor_fault_bits(make_vessel):
    v = make_vessel("usna-sim", wiring="rabbit", faults=["1:hub_motor_fault:2:5"], speed=2.0)
    stop = threading.Event()
    with RabbitHub(v.paths()["rabbit"], 6) as hub:
        sender = hub_sender(hub, [500] * 6, stop)
        try:
            assert v.wait_until(2.2, timeout=5)
            assert hub.status.fault_bits == 5 and hub.status.faulty == (True, False, True, False, False, False)
            assert v.applied_thrust() == pytest.approx([0, 12.5, 0, 12.5, 12.5, 12.5])
            assert v.wait_until(4.6, timeout=5)
            assert hub.status.fault_bits == 0
            assert v.applied_thrust() == pytest.approx([12.5] * 6)
        finally:
            stop.set()
            sender.join(1)
    assert_on_time(v, "hub_motor_fault", 1.0, 3.0)


def test_hub_silent(make_vessel):
    v = make_vessel("usna-sim", wiring="rabbit", faults=["1:hub_silent:2"], speed=2.0)
    with RabbitHub(v.paths()["rabbit"], 6) as hub:
        assert hub.stop_all(wait=0.5)
        assert v.wait_until(1.1, timeout=5)
        assert not hub.stop_all(wait=0.2)
        assert v.wait_until(3.1, timeout=5)
        assert hub.stop_all(wait=0.5)


def test_inject_while_running(make_vessel):
    v = make_vessel("usna-sim", speed=10.0, gps_rate_hz=10.0)
    cap = Capture(v, v.paths()["gps"])
    assert v.wait_until(0.5, timeout=5)
    f = v.inject("gps_dropout", duration_s=1.0)
    assert v.wait_until(f.end_s + 0.5, timeout=5)
    cap.stop()
    times = [seconds(x.time) for x in gps_fixes(cap.decode()[0])]
    assert not [t for t in times if f.at_s + 0.05 <= t < f.end_s - 0.05]
    assert [t for t in times if t > f.end_s]

"""GPS driver over real ptys (and loop://, socket://): arrival timestamps, latest + age, the stream and its
bound, port settings, port loss and reconnection, clean shutdown."""

from __future__ import annotations

import datetime as dt
import os
import socket
import time

import pytest
import serial

from asvops.devices.gps import GpsDriver
from asvops.devices.nmea import Fix, Heading, NmeaReader, frame
from asvops.devices.port import Received, Sent, SerialSettings, open_port
from asvops.errors import DeviceError
from mock_devices.nmea_emulators import GpsEmulator, GpsFormat, GpsState
from mock_devices.ptys import PtyServer

GGA = b"$GNGGA,132819.60,4134.49795459,N,09345.03431408,W,2,10,0.9,278.161,M,-31.442,M,6.6,0133*6A\r\n"
RMC = b"$GNRMC,132819.60,A,4134.49795459,N,09345.03431408,W,0.148,124.888,180320,11.5985,E,D*3F\r\n"


def hdm(i: int) -> bytes:
    return frame(f"HCHDM,{i % 360:05.1f},M")


def drain(q) -> list:
    items = []
    while not q.empty():
        items.append(q.get_nowait())
    return items


def test_timestamps_on_arrival_latest_and_age(pty, fake_clock, wait_until):
    with GpsDriver(pty.path, clock=fake_clock) as gps:
        assert gps.latest() is None
        fake_clock.now = 50.0
        os.write(pty.master, GGA)
        assert wait_until(lambda: gps.latest() is not None)
        fake_clock.now = 51.0
        os.write(pty.master, RMC)
        assert wait_until(lambda: gps.latest().value.sentence == "RMC")
        fake_clock.now = 53.5
        sample = gps.latest()
        items = drain(gps.queue)
    expected = [d.message for d in NmeaReader().feed(GGA + RMC)]
    assert sample.value == expected[1]
    assert sample.time == 51.0 and sample.age == pytest.approx(2.5)
    assert [(i.time, i.sentence.raw + b"\r\n", i.message) for i in items] == [
        (50.0, GGA, expected[0]),
        (51.0, RMC, expected[1]),
    ]
    assert all(isinstance(i, Received) and i.device == "GPS" for i in items)
    assert sample.value.time == dt.datetime(2020, 3, 18, 13, 28, 19, 600000, tzinfo=dt.timezone.utc)


def test_heading_from_a_gps_compass_is_kept_apart(pty, wait_until):
    with GpsDriver(pty.path) as gps:
        os.write(pty.master, GGA + b"$GPHDT,274.07,T*03\r\n")
        assert wait_until(lambda: gps.latest_heading() is not None)
        assert isinstance(gps.latest().value, Fix)
        assert gps.latest_heading().value == Heading(274.07, "true", "HDT", "GP")


def test_queue_is_bounded_drops_oldest(pty, wait_until):
    with GpsDriver(pty.path, queue_size=3) as gps:
        os.write(pty.master, b"".join(hdm(i) for i in range(10)))
        assert wait_until(lambda: gps.counts["accepted"] == 10)
        items = drain(gps.queue)
        assert [i.message.degrees for i in items] == [7.0, 8.0, 9.0]
        assert gps.dropped == 7 and gps.counts["queue_dropped"] == 7


def test_callback_sees_everything_and_its_errors_do_not_stop_the_reader(pty, wait_until):
    seen = []

    def callback(item):
        seen.append(item)
        if len(seen) == 1:
            raise RuntimeError("slow consumer blew up")

    with GpsDriver(pty.path, on_receive=callback, queue_size=0) as gps:
        assert gps.queue is None
        os.write(pty.master, b"".join(hdm(i) for i in range(5)))
        assert wait_until(lambda: len(seen) == 5)
        assert gps.callback_errors == 1


def test_rejections_counted_through_the_driver(pty, wait_until):
    with GpsDriver(pty.path) as gps:
        os.write(pty.master, GGA + b"junk\r\n" + GGA[:-4] + b"00\r\n" + GGA[:30] + b"\r\n" + RMC)
        assert wait_until(lambda: gps.counts["accepted"] == 2)
        c = gps.counts
        assert (c["garbage"], c["checksum"], c["truncated"]) == (1, 1, 1)
        assert {r for r, _ in gps.recent_rejects} == {"garbage", "checksum", "truncated"}


def test_loop_url_round_trip(wait_until):
    with GpsDriver("loop://") as gps:
        gps.write(GGA)
        assert wait_until(lambda: gps.latest() is not None)
        assert gps.latest().value.quality == 2
        kinds = [type(i) for i in drain(gps.queue)]
        assert kinds == [Sent, Received]


def test_socket_url(wait_until):
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    try:
        with GpsDriver(f"socket://127.0.0.1:{port}") as gps:
            conn, _ = server.accept()
            with conn:
                conn.sendall(GGA + RMC)
                assert wait_until(lambda: gps.counts["accepted"] == 2)
    finally:
        server.close()


def test_port_settings_are_applied():
    port = open_port("loop://", SerialSettings(9600, 7, "E", 1))
    try:
        assert (port.baudrate, port.bytesize, port.parity, port.stopbits) == (9600, 7, "E", 1)
    finally:
        port.close()
    with GpsDriver("loop://", baudrate=9600, bytesize=8, parity="O", stopbits=2) as gps:
        p = gps._port
        assert (p.baudrate, p.bytesize, p.parity, p.stopbits) == (9600, 8, "O", 2)
        assert str(gps.settings) == "9600 8O2"


def test_real_pty_gets_the_settings_asked_for(pty):
    port = open_port(pty.path, SerialSettings(4800, 8, "O", 1))
    try:  # a pty ignores parity on the wire, but the driver must still ask for it
        assert (port.baudrate, port.parity) == (4800, serial.PARITY_ODD)
    finally:
        port.close()


@pytest.mark.parametrize(
    "url, settings, words",
    [
        ("/nonexistent/ttyUSB9", SerialSettings(), ["/nonexistent/ttyUSB9", "4800 8N1", "cannot open"]),
        ("loop://", SerialSettings(parity="X"), ["parity", "'X'"]),
        ("loop://", SerialSettings(bytesize=9), ["loop://", "cannot open"]),
        ("nosuchscheme://x", SerialSettings(), ["nosuchscheme://x"]),
    ],
)
def test_open_errors_are_device_errors_naming_the_port(url, settings, words):
    with pytest.raises(DeviceError) as e:
        open_port(url, settings, device="GPS")
    for w in words:
        assert w in str(e.value)


def test_fail_fast_start_raises():
    gps = GpsDriver("/nonexistent/ttyUSB9")
    with pytest.raises(DeviceError, match="GPS on '/nonexistent/ttyUSB9'"):
        gps.start()
    gps.close()


def test_port_lost_then_back_via_repointed_symlink(tmp_path, make_pty, wait_until):
    first, second = make_pty(), make_pty()
    link = tmp_path / "gps"
    link.symlink_to(first.path)
    with GpsDriver(str(link), reconnect_interval=0.05) as gps:
        os.write(first.master, hdm(1))
        assert wait_until(lambda: gps.latest() is None and gps.latest_heading() is not None)
        first.close()  # the USB adapter is pulled: the pending read fails
        assert wait_until(lambda: not gps.connected)
        assert gps.disconnects == 1 and "gps" in gps.last_error
        assert gps._thread.is_alive()
        tmp = tmp_path / "gps.new"
        tmp.symlink_to(second.path)
        os.replace(tmp, link)  # it comes back (as another tty)
        assert wait_until(lambda: gps.connected and gps.open_count == 2)
        os.write(second.master, hdm(2))
        assert wait_until(lambda: gps.latest_heading().value.degrees == 2.0)


def test_url_that_fails_then_succeeds(tmp_path, pty, wait_until):
    link = tmp_path / "later"
    gps = GpsDriver(str(link), reconnect_interval=0.05, fail_fast=False)
    gps.start()
    try:
        assert wait_until(lambda: "cannot open" in (gps.last_error or ""))
        assert not gps.connected
        link.symlink_to(pty.path)
        assert wait_until(lambda: gps.connected)
        os.write(pty.master, GGA)
        assert wait_until(lambda: gps.latest() is not None)
    finally:
        gps.close()


def test_partial_first_line_after_open_is_discarded(pty, wait_until):
    os.write(pty.master, GGA[:50])  # bytes already waiting when the port is opened
    with GpsDriver(pty.path) as gps:
        os.write(pty.master, GGA[50:] + RMC)
        assert wait_until(lambda: gps.counts["accepted"] == 1)
        assert gps.latest().value.sentence == "RMC"


def test_close_stops_the_thread_quickly(pty):
    gps = GpsDriver(pty.path, read_timeout=1.0)
    gps.start()
    thread = gps._thread
    t0 = time.monotonic()
    gps.close()
    assert time.monotonic() - t0 < 0.5
    assert not thread.is_alive() and not gps.connected
    gps.close()  # twice is fine
    with pytest.raises(DeviceError, match="not connected"):
        gps.write(b"x")


def test_against_the_emulator_at_10_hz(wait_until):
    state = GpsState(lat=38.98, lon=-76.48, altitude=3.2, quality=2, satellites=9, hdop=0.8, speed=1.2,
                     course=45.0)
    emulator = GpsEmulator(state, rate_hz=10.0, fmt=GpsFormat(sentences=("GGA", "RMC", "VTG"), minute_decimals=6))
    with PtyServer(emulator) as server, GpsDriver(server.path) as gps:
        assert wait_until(lambda: gps.counts["accepted"] >= 9)
        fix = gps.latest().value
        assert fix.has_fix and fix.quality == 2 and fix.satellites == 9
        assert fix.lat == pytest.approx(38.98, abs=1e-8) and fix.lon == pytest.approx(-76.48, abs=1e-8)
        assert fix.speed == pytest.approx(1.2, abs=1e-3) and fix.course == 45.0
        assert gps.counts["decoded"] == gps.counts["accepted"]
        assert gps.latest().age < 1.0

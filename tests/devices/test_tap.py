"""A tapped port hands every byte both ways to the tap, and is otherwise the port it wraps."""

import serial

from asvops.devices.port import TappedPort, tapped_opener
from asvops.devices.gps import GpsDriver
from asvops.devices.nmea import frame

from _helpers import wait_until


def test_tapped_loop_port_sees_both_directions():
    seen = []
    port = tapped_opener(lambda d, b: seen.append((d, b)))("loop://", timeout=0.1)
    assert isinstance(port, TappedPort)
    port.write(b"\x00garbage$GPGGA")
    assert port.read(100) == b"\x00garbage$GPGGA"
    port.baudrate = 9600  # attributes go through to the real port
    assert port.baudrate == 9600 and port._port.baudrate == 9600
    assert seen == [("tx", b"\x00garbage$GPGGA"), ("rx", b"\x00garbage$GPGGA")]
    port.close()


def test_a_failing_tap_does_not_break_the_port():
    def broken(direction, data):
        raise RuntimeError("disk full")

    port = TappedPort(serial.serial_for_url("loop://", timeout=0.1), broken)
    port.write(b"abc")
    assert port.read(3) == b"abc"


def test_nmea_reader_taps_raw_bytes_including_garbage(pty):
    import os

    seen = []
    gps = GpsDriver(pty.path, tap=lambda d, b: seen.append((d, b)))
    with gps:
        sentence = frame("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")
        os.write(pty.master, b"\x00\xffjunk\r\n" + sentence)
        wait_until(lambda: b"".join(b for d, b in list(seen) if d == "rx").endswith(sentence),
                   message="the whole sentence to reach the tap")
    raw = b"".join(b for d, b in seen if d == "rx")
    assert raw == b"\x00\xffjunk\r\n" + sentence

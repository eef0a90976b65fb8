"""Hostile bytes at the drivers, over a real pty: whatever a GPS or an AX3500 sends, the driver neither raises
anything but DeviceError nor stops working, and a good sentence or answer after the junk still gets through."""

from __future__ import annotations

import os
import threading
import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from asvops.devices.gps import GpsDriver
from asvops.devices.nmea import Fix
from asvops.devices.roboteq import AX3500, command_bytes
from asvops.errors import DeviceError
from mock_devices.ptys import open_pty

GGA = b"$GPGGA,123519.00,4807.0380,N,01131.0000,E,1,08,0.9,545.4,M,46.9,M,,*76\r\n"
hostile = st.lists(st.one_of(st.binary(max_size=200), st.sampled_from(
    [b"\x00" * 50, b"$GPGGA,1,2,3", b"\r\n" * 10, b"$" * 90, GGA[:40], GGA.replace(b"*76", b"*77"),
     b"$GPRMC,,V,,,,,,,,,,N*53\r\n", bytes(range(256))])), max_size=8)


def _checksum_ok(line: bytes) -> bytes:
    body = line[1:line.index(b"*")]
    c = 0
    for b in body:
        c ^= b
    return line[:line.index(b"*") + 1] + f"{c:02X}".encode() + b"\r\n"


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(chunks=hostile)
def test_the_gps_reader_survives_any_bytes_and_decodes_the_next_good_sentence(chunks):
    pty = open_pty()
    good = _checksum_ok(GGA)
    fixes: list[Fix] = []
    done = threading.Event()

    def on_receive(item) -> None:
        m = getattr(item, "message", None)
        if isinstance(m, Fix) and m.sentence == "GGA" and m.lat is not None:  # junk may hold valid no-fix RMCs
            fixes.append(m)
            done.set()

    gps = GpsDriver(pty.path, on_receive=on_receive, queue_size=0)
    try:
        gps.start()
        for chunk in chunks:
            os.write(pty.master, chunk)
        os.write(pty.master, b"\r\n" + good)  # a line end first: the junk may have left a sentence open
        assert done.wait(5.0), f"no fix after the junk; counts {gps.counts}"
        assert fixes[-1].lat is not None and abs(fixes[-1].lat - 48.1173) < 1e-3
    finally:
        gps.close()
        pty.close()


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(replies=st.lists(st.binary(max_size=40), min_size=1, max_size=4))
def test_the_ax3500_driver_survives_any_answer_and_a_good_one_still_works(replies):
    pty = open_pty()
    stop = threading.Event()
    answers = list(replies)

    def controller() -> None:  # answers each command line with the next hostile reply, then properly
        buf = b""
        while not stop.is_set():
            try:
                data = os.read(pty.master, 256)
            except (BlockingIOError, OSError):
                time.sleep(0.002)
                continue
            buf += data
            while b"\r" in buf:
                line, buf = buf.split(b"\r", 1)
                reply = answers.pop(0) if answers else line + b"\r+\r"
                os.write(pty.master, reply)

    os.set_blocking(pty.master, False)
    thread = threading.Thread(target=controller, daemon=True)
    thread.start()
    ctl = AX3500(pty.path, reply_timeout=0.05, retry_backoff=0.01, retries=len(replies) + 1)
    try:
        try:
            ctl.send("A", 0x20)  # the hostile answers are used up by the first tries; the last try is answered
        except DeviceError:
            pass  # a refusal named as such is allowed; anything else is a bug
        answers.clear()
        ctl.send("B", 0x10)  # a well-behaved controller again: the driver must still work
        assert ctl.responding
    finally:
        stop.set()
        ctl.close(stop_motors=False)
        thread.join(1.0)
        pty.close()


def test_the_command_bytes_used_above_are_the_real_ones():
    assert command_bytes("A", 0x20) == b"!A20\r"

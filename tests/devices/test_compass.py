"""KVH C100 driver over real ptys: exact command bytes on the wire, ``>`` acknowledged (also in the middle of
the heading stream), timeouts, and the emulator's behaviour changing with the commands."""

from __future__ import annotations

import os
import select
import threading
import time

import pytest

from asvops.devices.compass import CompassDriver
from asvops.devices.nmea import Heading
from asvops.devices.port import Sent
from asvops.errors import DeviceError, InputError
from mock_devices.nmea_emulators import KvhC100Emulator, hdm
from mock_devices.ptys import PtyServer


class Responder:
    """The device end of a pty, scripted: records every CR-terminated line the driver writes and answers it
    with ``answer(line) -> bytes``."""

    def __init__(self, pty, answer):
        self.pty = pty
        self.answer = answer
        self.lines: list[bytes] = []
        self.raw = bytearray()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(1.0)

    def _run(self):
        line = bytearray()
        while not self._stop.is_set():
            ready, _, _ = select.select([self.pty.master], [], [], 0.01)
            if not ready:
                continue
            data = os.read(self.pty.master, 1024)
            self.raw += data
            for b in data:
                line.append(b)
                if b == 0x0D:
                    self.lines.append(bytes(line))
                    reply = self.answer(bytes(line))
                    line = bytearray()
                    if reply:
                        os.write(self.pty.master, reply)


COMMANDS = [
    (lambda c: c.set_output_format(0), b"=t,0\r"),
    (lambda c: c.set_output_format(1), b"=t,1\r"),
    (lambda c: c.set_rate(600), b"=r,600\r"),
    (lambda c: c.set_rate(60), b"=r,60\r"),
    (lambda c: c.set_baudrate(9600), b"=b,96\r"),
    (lambda c: c.set_baudrate(4800), b"=b,48\r"),
    (lambda c: c.set_units_degrees(), b"=i,d\r"),
    (lambda c: c.start_output(), b"s\r"),
    (lambda c: c.restart(), b"zap\r"),
    (lambda c: c.start_calibration(), b"=ce1\r"),
    (lambda c: c.advance_calibration(), b"=ce1\r"),
    (lambda c: c.calibration_point(90), b"=ce4,90\r"),
    (lambda c: c.calibration_point(359.6), b"=ce4,0\r"),
    (lambda c: c.abort_calibration(), b"=cez\r"),
]


@pytest.mark.parametrize("call, wire", COMMANDS)
def test_exact_bytes_and_prompt(pty, call, wire):
    with Responder(pty, lambda line: b">") as dev, CompassDriver(pty.path, command_timeout=1.0) as compass:
        call(compass)
        assert bytes(dev.raw) == wire
        sent = [i for i in list(compass.queue.queue) if isinstance(i, Sent)]
        assert [s.raw for s in sent] == [wire]


def test_baud_change_switches_the_port(pty):
    with Responder(pty, lambda line: b">"), CompassDriver(pty.path) as compass:
        compass.set_baudrate(9600)
        assert compass.settings.baudrate == 9600 and compass._port.baudrate == 9600


def test_no_prompt_is_a_device_error(pty):
    with Responder(pty, lambda line: b"") as dev, CompassDriver(pty.path, command_timeout=0.15) as compass:
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match=r"no '>' reply to '=r,600' within 0.15 s"):
            compass.set_rate(600)
        assert 0.14 < time.monotonic() - t0 < 1.0
        assert dev.lines == [b"=r,600\r"]


def test_prompt_in_the_middle_of_the_heading_stream(pty, wait_until):
    # the device answers while sending headings: ">" between (and glued to) sentences
    def answer(line):
        return hdm(10.0)[:-2] + b">" + hdm(11.0) + b"\r\n" + hdm(12.0)

    with Responder(pty, answer), CompassDriver(pty.path) as compass:
        compass.set_rate(120)
        assert wait_until(lambda: compass.counts["accepted"] == 3)
        assert compass.latest().value == Heading(12.0, "magnetic", "HDM", "HC")
        assert compass.counts["garbage"] == 0 and compass.counts["truncated"] == 0


def test_start_output_is_also_answered_by_a_heading(pty):
    with Responder(pty, lambda line: hdm(5.0)), CompassDriver(pty.path, command_timeout=0.5) as compass:
        compass.start_output()  # no ">" but output started
        with pytest.raises(DeviceError):
            compass.set_rate(60)  # an "=" command still needs its ">"


def test_bad_arguments_are_input_errors(pty):
    with CompassDriver(pty.path) as compass:
        for call in (
            lambda: compass.set_rate(0),
            lambda: compass.set_rate(601),
            lambda: compass.set_rate(1.5),
            lambda: compass.set_baudrate(19200),
            lambda: compass.set_output_format(4),
            lambda: compass.calibration_point(-1),
            lambda: compass.calibration_point("north"),
            lambda: compass.command("=r,6\r=r,600"),
            lambda: compass.command(""),
        ):
            with pytest.raises(InputError):
                call()


def test_command_while_disconnected_is_a_device_error():
    compass = CompassDriver("/nonexistent/ttyS9", fail_fast=False, reconnect_interval=10.0)
    compass.start()
    try:
        with pytest.raises(DeviceError, match="not connected"):
            compass.set_rate(60)
    finally:
        compass.close()


# ----------------------------------------------------------------------------------------------------------
# against the emulator


@pytest.fixture
def kvh():
    emulator = KvhC100Emulator(heading=93.8, rate_per_minute=600)
    with PtyServer(emulator) as server, CompassDriver(server.path, command_timeout=1.0) as compass:
        yield emulator, compass


def test_headings_flow_and_commands_change_the_emulator(kvh, wait_until):
    emulator, compass = kvh
    assert wait_until(lambda: compass.latest() is not None)
    assert compass.latest().value == Heading(93.8, "magnetic", "HDM", "HC")

    compass.set_rate(60)
    assert emulator.rate_per_minute == 60
    compass.set_units_degrees()
    compass.set_baudrate(9600)
    assert emulator.baudrate == 9600 and compass.settings.baudrate == 9600

    compass.set_rate(600)  # 10 Hz, so that output going on would show within the wait below
    compass.set_output_format(1)  # not NMEA: output stops
    n = compass.counts["accepted"]
    time.sleep(0.5)  # nothing should come: the wait is the thing under test (5 headings if output went on)
    assert compass.counts["accepted"] <= n + 1  # (one may have been on the line when the command went)
    compass.set_output_format(0)
    n = compass.counts["accepted"]
    assert wait_until(lambda: compass.counts["accepted"] >= n + 3)


def test_calibration_sequence(kvh):
    emulator, compass = kvh
    compass.start_calibration()
    assert emulator.calibration.kind == "8-point"
    for _ in range(8):
        compass.advance_calibration()
    assert emulator.calibration is None and emulator.calibrations_done == 1
    compass.calibration_point(0)
    compass.calibration_point(120)
    assert emulator.calibration.points == [0.0, 120.0]
    compass.abort_calibration()
    assert emulator.calibration is None and emulator.calibrations_done == 1


def test_start_and_restart(kvh, wait_until):
    emulator, compass = kvh
    emulator.output_on = False
    # answered by ">" or by a heading, and one sent before output stopped may still be on its way: the command
    # reaches the emulator, but not necessarily before start_output() returns
    compass.start_output()
    assert wait_until(lambda: emulator.output_on)
    compass.restart()
    assert wait_until(lambda: emulator.restarts == 1)
    assert wait_until(lambda: compass.latest() is not None)


def test_unknown_command_gets_no_prompt(kvh):
    emulator, compass = kvh
    with pytest.raises(DeviceError, match="no '>'"):
        compass.command("=q,1", timeout=0.2)
    assert emulator.rejected == ["=q,1"]

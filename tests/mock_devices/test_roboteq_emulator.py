"""The AX3500 emulator as a pure state machine (feed/tick), and served over a pty."""

import os
import select
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mock_devices.ptys import PtyServer
from mock_devices.roboteq import AX3500Emulator


def booted(**kw):
    emu = AX3500Emulator(**kw)
    emu.boot(0.0)
    return emu


def test_boot_in_serial_mode_prints_ok():
    emu = AX3500Emulator()
    assert emu.boot(0.0) == b"OK\r"
    assert emu.serial_mode


def test_command_is_echoed_then_plus_and_applied():
    emu = booted()
    assert emu.feed(b"!A40\r", 0.1) == b"!A40\r+\r"
    assert emu.applied("A") == pytest.approx(64 / 127)
    assert emu.feed(b"!b7F\r", 0.2) == b"!b7F\r+\r"
    assert emu.applied("B") == -1.0
    assert emu.feed(b"!a0a\r", 0.3) == b"!a0a\r+\r"  # lower-case hex digits are accepted too
    assert emu.power["A"] == -10
    assert list(emu.lines) == [b"!A40\r", b"!b7F\r", b"!a0a\r"]


def test_echo_is_per_character():
    emu = booted()
    assert emu.feed(b"!A", 0.1) == b"!A"
    assert emu.feed(b"4", 0.1) == b"4"
    assert emu.feed(b"0\r", 0.1) == b"0\r+\r"


@pytest.mark.parametrize("line", [b"!A80\r", b"!AFF\r", b"!C00\r", b"!A4\r", b"!A400\r", b"!AG0\r", b"hello\r",
                                  b"?x\r", b"%rrrrrr\r"])
def test_bad_commands_get_minus(line):
    emu = booted()
    assert emu.feed(line, 0.1) == line + b"-\r"
    assert emu.power == {"A": 0, "B": 0}


def test_bare_cr_is_only_echoed():
    emu = booted()
    assert emu.feed(b"\r", 0.1) == b"\r"


def test_queries_reply_two_hex_lines():
    emu = booted()
    emu.feed(b"!A40\r!b20\r", 0.1)
    assert emu.feed(b"?v\r", 0.2) == b"?v\r40\rE0\r"  # signed: -0x20 → E0
    reply = emu.feed(b"?a\r", 0.3)
    assert reply.startswith(b"?a\r") and reply.count(b"\r") == 3
    amps_a, amps_b = (int(x, 16) for x in reply[3:].split(b"\r")[:2])
    assert amps_a == round(emu.amps("A")) and amps_a > amps_b > 0
    reply = emu.feed(b"?E\r", 0.4)
    main, internal = (int(x, 16) for x in reply[3:].split(b"\r")[:2])
    assert 22.0 < main * 55 / 256 < 24.2 and internal * 28.5 / 256 == pytest.approx(12.0, abs=0.1)
    assert emu.feed(b"?m\r", 0.5) == b"?m\r80\r80\r"


def test_rc_mode_needs_ten_consecutive_crs():
    emu = AX3500Emulator(boot_mode="rc")
    assert emu.boot(0.0) == b""
    assert emu.feed(b"!A40\r", 0.1) == b""  # no echo in R/C mode (its CR is the first of a run)
    assert emu.feed(b"\r" * 8 + b"x", 0.2) == b""  # interrupted at nine: the count starts again
    assert emu.feed(b"\r" * 9, 0.3) == b""
    assert emu.feed(b"\r", 0.4) == b"OK\r"
    assert emu.serial_mode
    assert emu.feed(b"!A01\r", 0.5) == b"!A01\r+\r"


def test_watchdog_stops_motors_and_sends_w_every_second():
    emu = booted()
    emu.feed(b"!A40\r!B40\r", 1.0)
    assert emu.tick(1.5) == b"" and emu.tick(2.0) == b""
    assert emu.tick(2.01) == b"W"
    assert emu.power == {"A": 0, "B": 0}
    assert emu.tick(2.5) == b"" and emu.tick(3.0) == b""
    assert emu.tick(3.02) == b"W"
    assert emu.watchdog_trips == 2
    emu.feed(b"!A10\r", 3.5)  # any character resets it
    assert emu.tick(4.4) == b"" and emu.power["A"] == 0x10
    assert emu.tick(4.6) == b"W"


def test_watchdog_not_armed_in_rc_mode_but_armed_after_entering_serial_mode():
    emu = AX3500Emulator(boot_mode="rc")
    emu.boot(0.0)
    assert emu.tick(5.0) == b""
    emu.feed(b"\r" * 10, 5.0)
    assert emu.tick(6.1) == b"W"


def test_fault_silent():
    emu = booted()
    emu.faults.silent = True
    assert emu.feed(b"!A40\r", 0.1) == b""
    assert emu.tick(5.0) == b""
    assert emu.power["A"] == 0
    assert bytes(emu.received) == b"!A40\r"


def test_fault_reject_all_and_reject_next():
    emu = booted()
    emu.faults.reject_all = True
    assert emu.feed(b"!A40\r", 0.1) == b"!A40\r-\r"
    assert emu.feed(b"?v\r", 0.1) == b"?v\r-\r"
    emu.faults.reject_all = False
    emu.faults.reject_next = 1
    assert emu.feed(b"!A40\r", 0.2) == b"!A40\r-\r"
    assert emu.feed(b"!A40\r", 0.3) == b"!A40\r+\r"
    assert emu.power["A"] == 0x40


def test_fault_corrupt_echo_still_applies():
    emu = booted()
    emu.faults.corrupt_echo_next = 1
    assert emu.feed(b"!B22\r", 0.1) == b"!B22#+\r"
    assert emu.power["B"] == 0x22
    assert emu.feed(b"!B23\r", 0.2) == b"!B23\r+\r"


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=80), st.sampled_from(["serial", "rc"]))
def test_any_bytes_never_break_the_state_machine(data, mode):
    emu = AX3500Emulator(boot_mode=mode)
    emu.boot(0.0)
    out = emu.feed(data, 0.1) + emu.tick(2.0)
    assert isinstance(out, bytes)
    assert all(-127 <= p <= 127 for p in emu.power.values())


def test_runner_serves_over_a_pty():
    emu = AX3500Emulator()
    with PtyServer(emu, tick_period=0.005) as runner:
        fd = os.open(runner.path, os.O_RDWR | os.O_NOCTTY)
        try:
            os.write(fd, b"!A7F\r")
            got = b""
            end = time.monotonic() + 1.0
            while b"+\r" not in got and time.monotonic() < end:
                if select.select([fd], [], [], 0.05)[0]:
                    got += os.read(fd, 100)
            assert got.endswith(b"!A7F\r+\r")
            assert emu.applied("A") == 1.0
            assert bytes(runner.rx) == b"!A7F\r"
        finally:
            os.close(fd)


def test_a_silent_controller_stops_its_motors_after_its_watchdog_time_without_a_word():
    """A dead serial line: nothing arrives, so the controller's 1 s watchdog stops the motors; its 'W' cannot be
    heard either."""
    emu = AX3500Emulator()
    emu.boot(0.0)
    assert emu.feed(b"!A40\r", 0.1) == b"!A40\r+\r" and emu.applied("A") == pytest.approx(0x40 / 127)
    emu.faults.silent = True
    assert emu.feed(b"!A50\r", 0.5) == b"" and emu.applied("A") == pytest.approx(0x40 / 127)
    assert emu.tick(1.05) == b"" and emu.applied("A") == pytest.approx(0x40 / 127)  # 0.95 s since the last byte
    assert emu.tick(1.15) == b"" and emu.applied("A") == 0.0

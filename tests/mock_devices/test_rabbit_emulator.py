"""The hub emulator as a pure state machine (feed/tick), and served over a pty."""

import os
import select
import time
from functools import reduce

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mock_devices.ptys import PtyServer
from mock_devices.rabbit import RabbitHubEmulator


def sentence(body: str) -> bytes:
    return b"$" + body.encode() + b"*" + b"%02X" % reduce(lambda a, b: a ^ b, body.encode(), 0) + b"\r\n"


def hub(n=3, **kw):
    emu = RabbitHubEmulator(n_motors=n, **kw)
    emu.boot(0.0)
    return emu


def test_valid_frame_is_applied_and_acknowledged():
    emu = hub()
    assert emu.feed(sentence("PASVT,42,0,500,1000"), 0.1) == sentence("PASVA,42,OK")
    assert emu.applied_permille == (0, 500, 1000)
    assert emu.applied(1) == 0.5 and emu.last_seq == 42


def test_lower_case_checksum_and_cr_only_line_ends_are_accepted():
    emu = hub(n=1)
    s = sentence("PASVT,1,7")
    assert emu.feed(s[:-4] + s[-4:-2].lower() + b"\r", 0.1) == sentence("PASVA,1,OK")


def test_split_feeds_and_glued_sentences():
    emu = hub(n=1)
    s = sentence("PASVT,5,9")
    assert emu.feed(s[:4], 0.1) == b"" and emu.feed(s[4:], 0.1) == sentence("PASVA,5,OK")
    cut = b"$PASVT,6,1"  # cut off, then the next sentence starts
    assert emu.feed(cut + sentence("PASVT,7,2"), 0.2) == sentence("PASVA,7,OK")
    assert emu.applied_permille == (2,)


@pytest.mark.parametrize("raw, reply", [
    (b"$PASVT,3,1,2,3*00\r\n", "PASVA,3,ERR,CHECKSUM"),
    (b"$PASVT,3,1,2,3\r\n", "PASVA,3,ERR,CHECKSUM"),
    (b"$PASVT,x,1,2,3*00\r\n", "PASVA,,ERR,CHECKSUM"),
    (sentence("PASVT,10000,1,2,3"), "PASVA,10000,ERR,SYNTAX"),
    (sentence("PASVT,,1,2,3"), "PASVA,,ERR,SYNTAX"),
    (sentence("PASVT,3,1,2"), "PASVA,3,ERR,COUNT"),
    (sentence("PASVT,3,1,2,3,4"), "PASVA,3,ERR,COUNT"),
    (sentence("PASVT,3,1,2,1001"), "PASVA,3,ERR,RANGE"),
    (sentence("PASVT,3,1,-2,3"), "PASVA,3,ERR,RANGE"),
    (sentence("PASVT,3,1,2.5,3"), "PASVA,3,ERR,RANGE"),
])
def test_bad_frames_get_err_and_change_nothing(raw, reply):
    emu = hub()
    emu.feed(sentence("PASVT,1,9,9,9"), 0.0)
    assert emu.feed(raw, 0.1) == sentence(reply)
    assert emu.applied_permille == (9, 9, 9)


def test_other_sentences_and_noise_are_ignored():
    emu = hub()
    assert emu.feed(sentence("GPGGA,1,2") + b"garbage\r\n\x00\xff\r\n" + b"x" * 600 + b"\n", 0.1) == b""


def test_status_once_per_period_with_fault_bits():
    emu = hub(n=6, battery_volts=23.46)
    emu.faults.fault_bits = 0b010010
    assert emu.tick(0.5) == b""
    assert emu.tick(1.0) == sentence("PASVS,23.5,18")
    assert emu.tick(1.5) == b""
    assert emu.tick(2.0) == sentence("PASVS,23.5,18")
    assert emu.tick(7.3) == sentence("PASVS,23.5,18")  # one, not a burst after a stall
    assert emu.tick(7.5) == b""


def test_faulty_motors_get_no_power():
    emu = hub(n=3)
    emu.faults.fault_bits = 0b010
    emu.feed(sentence("PASVT,1,100,200,300"), 0.1)
    assert emu.applied_permille == (100, 0, 300)


def test_watchdog_armed_by_first_frame_reports_last_seq_once():
    emu = hub(n=2, status_period=100.0)
    assert emu.tick(5.0) == b""  # not armed before any frame
    emu.feed(sentence("PASVT,7,100,100"), 5.0)
    emu.feed(sentence("PASVT,8,1001,100"), 5.5)  # invalid: does not feed the watchdog
    assert emu.tick(6.0) == b""
    assert emu.tick(6.01) == sentence("PASVA,7,WDT")
    assert emu.applied_permille == (0, 0)
    assert emu.tick(8.0) == b"" and emu.watchdog_trips == 1
    emu.feed(sentence("PASVT,9,5,5"), 8.0)
    assert emu.tick(9.1) == sentence("PASVA,9,WDT")


def test_fault_corrupt_checksums_and_silent():
    emu = hub(n=1)
    emu.faults.corrupt_checksum_next = 1
    bad = emu.feed(sentence("PASVT,1,1"), 0.1)
    assert bad.startswith(b"$PASVA,1,OK*") and bad != sentence("PASVA,1,OK")
    assert emu.feed(sentence("PASVT,2,1"), 0.2) == sentence("PASVA,2,OK")
    emu.faults.corrupt_checksums = True
    assert emu.feed(sentence("PASVT,3,1"), 0.3) != sentence("PASVA,3,OK")
    emu.faults.silent = True
    assert emu.feed(sentence("PASVT,4,1"), 0.4) == b"" and emu.tick(10.0) == b""


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=120))
def test_any_bytes_never_break_the_state_machine(data):
    emu = hub(n=2)
    out = emu.feed(data, 0.1) + emu.tick(3.0)
    assert isinstance(out, bytes)
    assert all(0 <= c <= 1000 for c in emu.commands)


def test_served_over_a_pty():
    emu = RabbitHubEmulator(n_motors=2, status_period=0.05)
    with PtyServer(emu) as runner:
        fd = os.open(runner.path, os.O_RDWR | os.O_NOCTTY)
        try:
            os.write(fd, sentence("PASVT,0,250,750"))
            got = b""
            end = time.monotonic() + 1.0
            while b"$PASVS" not in got or b"$PASVA" not in got:
                assert time.monotonic() < end
                if select.select([fd], [], [], 0.05)[0]:
                    got += os.read(fd, 200)
            assert sentence("PASVA,0,OK") in got and sentence("PASVS,24.0,0") in got
            assert emu.applied_permille == (250, 750)
        finally:
            os.close(fd)

"""Rabbit hub driver against the emulator over a real pty: frames, seq matching, ERR, WDT, status."""

import time
from functools import reduce

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from asvops.devices.rabbit import Ack, HubReport, RabbitHub, command_frame, parse_line
from asvops.devices.thrust_map import ThrustMap
from asvops.errors import DeviceError, InputError, ShapeError
from mock_devices.ptys import PtyServer
from mock_devices.rabbit import RabbitHubEmulator

from _helpers import wait_until


def xor_frame(body: str) -> bytes:
    """Independent of asvops.devices.nmea: $body*HH CR LF."""
    return b"$" + body.encode() + b"*" + b"%02X" % reduce(lambda a, b: a ^ b, body.encode(), 0) + b"\r\n"


@pytest.fixture
def rig():
    made = []

    def make(n=6, hub_n=None, **kw):
        emu = RabbitHubEmulator(n_motors=n if hub_n is None else hub_n, status_period=kw.pop("status_period", 1.0))
        runner = PtyServer(emu).start()
        hub = RabbitHub(runner.path, n, **{"ack_timeout": 0.1, **kw})
        made.append((runner, hub))
        return emu, runner, hub

    yield make
    for runner, hub in made:
        hub.close(stop_motors=False)
        runner.close()


def test_port_settings_default_115200_8n1(rig):
    _, _, hub = rig()
    s = hub.serial
    assert (s.baudrate, s.bytesize, s.parity, s.stopbits) == (115200, 8, "N", 1)
    assert not s.xonxoff and not s.rtscts


def test_port_settings_configurable_and_open_errors():
    hub = RabbitHub("loop://", 2, baudrate=38400, parity=serial.PARITY_ODD)
    try:
        assert (hub.serial.baudrate, hub.serial.parity) == (38400, "O")
    finally:
        hub.close(stop_motors=False)
    with pytest.raises(DeviceError, match="/dev/no-such-hub"):
        RabbitHub("/dev/no-such-hub", 6)


def test_command_frame_bytes():
    assert command_frame(0, [0, 500, 1000]) == xor_frame("PASVT,0,0,500,1000")
    with pytest.raises(InputError, match="seq"):
        command_frame(10000, [0])
    with pytest.raises(InputError, match=r"permille\[1\]"):
        command_frame(1, [0, 1001])


def test_send_writes_exact_frame_and_gets_matched_ok(rig):
    emu, runner, hub = rig()
    seq = hub.send([0, 100, 200, 300.4, 999.6, 1000])
    assert seq == 0
    assert wait_until(lambda: hub.status.acked == 1)
    assert bytes(runner.rx) == xor_frame("PASVT,0,0,100,200,300,1000,1000")
    assert emu.sent[-1] == xor_frame("PASVA,0,OK")
    s = hub.status
    assert s.last_acked_seq == 0 and s.responding and s.lost == 0 and 0 < s.last_latency_s < 0.1
    assert emu.applied_permille == (0, 100, 200, 300, 1000, 1000)


def test_send_clamps_and_checks_shape(rig):
    emu, runner, hub = rig(n=3)
    hub.send([-5, float("nan"), 5000])
    assert wait_until(lambda: hub.status.acked == 1)
    assert bytes(runner.rx) == xor_frame("PASVT,0,0,0,1000")
    with pytest.raises(ShapeError, match="permille"):
        hub.send([1, 2])


def test_send_thrust_through_maps(rig):
    emu, _, hub = rig(n=2)
    hub.send_thrust([66.5, 133.0], [ThrustMap.linear(133.0)] * 2)
    assert wait_until(lambda: emu.applied_permille == (500, 1000))


def test_seq_counts_and_wraps_and_acks_match(rig):
    emu, runner, hub = rig(n=1, first_seq=9998)
    seqs = []
    for _ in range(4):
        seqs.append(hub.send([1]))
        time.sleep(0.01)
    assert seqs == [9998, 9999, 0, 1]
    assert wait_until(lambda: hub.status.acked == 4)
    assert hub.status.last_acked_seq == 1 and hub.status.unmatched == 0
    assert b"$PASVT,9999,1*" in bytes(runner.rx) and b"$PASVT,0,1*" in bytes(runner.rx)


def test_acks_are_matched_by_seq_not_by_order():
    hub = RabbitHub("loop://", 2, ack_timeout=5.0)
    try:
        a, b = hub.send([0, 0]), hub.send([0, 0])
        now = time.monotonic()
        hub.handle_line(xor_frame(f"PASVA,{b},OK"), now)  # the later frame answered: the earlier is lost
        s = hub.status
        assert s.acked == 1 and s.last_acked_seq == b and s.lost == 1
        hub.handle_line(xor_frame(f"PASVA,{a},OK"), now)  # too late, nobody waits for it
        assert hub.status.unmatched == 1
        hub.handle_line(xor_frame("PASVA,1234,OK"), now)
        assert hub.status.unmatched == 2
        assert [e.kind for e in hub.events()] == ["lost", "unmatched", "unmatched"]
    finally:
        hub.close(stop_motors=False)


class FrozenClock:
    """A clock that never moves: every frame is written at the same instant (as in a lockstep tick)."""

    def now(self) -> float:
        return 5.0

    def __getattr__(self, name):
        from asvops.clock import MONOTONIC
        return getattr(MONOTONIC, name)


def test_two_frames_written_at_the_same_instant_are_both_acknowledged_in_order():
    # the loop's last command and the stop's zero in one tick: acknowledging the first must not count the
    # second as lost because it carries the same write time (it did, and the stop was never acknowledged)
    hub = RabbitHub("loop://", 2, ack_timeout=5.0, clock=FrozenClock())
    try:
        a, b = hub.send([500, 500]), hub.send([0, 0])
        hub.handle_line(xor_frame(f"PASVA,{a},OK"), 5.0)
        hub.handle_line(xor_frame(f"PASVA,{b},OK"), 5.0)
        s = hub.status
        assert (s.acked, s.lost, s.unmatched, s.last_acked_seq) == (2, 0, 0, b)
    finally:
        hub.close(stop_motors=False)


def test_err_reply_is_reported(rig):
    emu, _, hub = rig(n=6, hub_n=5)  # profile says 6 thrusters, the hub has 5 motors
    seq = hub.send([1, 2, 3, 4, 5, 6])
    assert wait_until(lambda: hub.status.errors == 1)
    s = hub.status
    assert "COUNT" in s.last_error and s.lost == 0 and s.acked == 0
    ev = [e for e in hub.events() if e.kind == "err"]
    assert ev and ev[0].seq == seq and "COUNT" in ev[0].detail


def test_bad_checksum_from_hub_is_counted_and_frame_lost(rig):
    emu, _, hub = rig()
    emu.faults.corrupt_checksum_next = 1
    hub.send([0] * 6)
    assert wait_until(lambda: hub.status.lost == 1)
    s = hub.status
    assert s.bad_lines == 1 and s.acked == 0 and not s.responding
    hub.send([0] * 6)
    assert wait_until(lambda: hub.status.acked == 1)
    assert hub.status.responding


def test_silent_hub_marks_not_responding_and_send_never_blocks(rig):
    emu, _, hub = rig()
    emu.faults.silent = True
    worst = 0.0
    for _ in range(20):
        t = time.perf_counter()
        hub.send([500] * 6)
        worst = max(worst, time.perf_counter() - t)
        time.sleep(0.01)
    assert worst < 0.02  # no I/O in the caller: microseconds, with slack for a loaded machine
    assert wait_until(lambda: not hub.status.responding and hub.status.lost >= 10)


def test_hub_watchdog_trip_is_reported(rig):
    emu, _, hub = rig()
    seq = hub.send([300] * 6)
    assert wait_until(lambda: emu.applied_permille == (300,) * 6)
    assert wait_until(lambda: hub.status.watchdog_trips >= 1)
    assert hub.status.watchdog_trips == 1
    assert emu.applied_permille == (0,) * 6
    wdt = [e for e in hub.events() if e.kind == "wdt"]
    assert len(wdt) == 1 and wdt[0].seq == seq


def test_one_frame_per_cycle_keeps_the_hub_watchdog_quiet(rig):
    emu, _, hub = rig()
    end = time.monotonic() + 1.3
    while time.monotonic() < end:
        hub.send([250] * 6)
        time.sleep(0.1)
    assert hub.status.watchdog_trips == 0 and emu.watchdog_trips == 0
    assert emu.applied_permille == (250,) * 6
    assert hub.status.lost == 0


def test_status_decoding(rig):
    emu, _, hub = rig(status_period=0.05)
    emu.battery_volts = 23.46
    emu.faults.fault_bits = 0b100101
    assert wait_until(lambda: hub.status.fault_bits == 0b100101)
    s = hub.status
    assert s.battery_volts == pytest.approx(23.5)
    assert s.faulty == (True, False, True, False, False, True)
    assert s.status_age_s < 0.2
    assert any(e.kind == "faults" and "[0, 2, 5]" in e.detail for e in hub.events())
    emu.faults.fault_bits = 0
    assert wait_until(lambda: hub.status.faulty == (False,) * 6)


def test_stop_all_zeroes_every_motor(rig):
    emu, _, hub = rig()
    hub.send([700] * 6)
    assert wait_until(lambda: emu.applied_permille == (700,) * 6)
    assert hub.stop_all()
    assert emu.applied_permille == (0,) * 6
    assert emu.frames[-1].startswith(b"$PASVT,1,0,0,0,0,0,0*")


# ---- parser robustness ----------------------------------------------------------------------------------


def test_parse_line_cases():
    assert parse_line(xor_frame("PASVA,17,OK")) == Ack(17, "OK")
    assert parse_line(xor_frame("PASVA,17,ERR,RANGE")) == Ack(17, "ERR", "RANGE")
    assert parse_line(xor_frame("PASVA,,ERR,CHECKSUM")) == Ack(None, "ERR", "CHECKSUM")
    assert parse_line(xor_frame("PASVA,9,WDT")) == Ack(9, "WDT")
    assert parse_line(xor_frame("PASVS,24.1,5")) == HubReport(24.1, 5)
    assert parse_line(b"$PASVA,9,OK*" + xor_frame("PASVA,9,OK")[-4:-2].lower() + b"\r\n") == Ack(9, "OK")
    assert parse_line(xor_frame("GPGGA,1,2")) is None
    assert parse_line(b"\r\n") is None
    for bad in [b"PASVA,1,OK*00\r\n", b"$PASVA,1,OK\r\n", b"$PASVA,1,OK*00\r\n", xor_frame("PASVA,x,OK"),
                xor_frame("PASVA,10000,OK"), xor_frame("PASVA,1,MAYBE"), xor_frame("PASVS,nan,0"),
                xor_frame("PASVS,24,-1"), xor_frame("PASVS,24"), xor_frame("PASVA,1"), b"$\xff*00\r\n"]:
        with pytest.raises(DeviceError):
            parse_line(bad)


GOOD = [xor_frame(b) for b in ("PASVA,17,OK", "PASVA,3,ERR,COUNT", "PASVA,9999,WDT", "PASVS,24.0,63")]


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=60))
def test_parse_line_on_random_bytes_raises_only_device_error(data):
    try:
        parse_line(data)
    except DeviceError:
        pass


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(GOOD), st.data())
def test_parse_line_on_mangled_sentences_raises_only_device_error(good, data):
    assert parse_line(good) is not None
    m = bytearray(good)
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(m) - 1)) if m else 0
        op = data.draw(st.sampled_from(["flip", "drop", "insert"]))
        if op == "flip" and m:
            m[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "drop" and m:
            del m[i]
        else:
            m.insert(i, data.draw(st.integers(0, 255)))
    try:
        parse_line(bytes(m))
    except DeviceError:
        pass


@settings(max_examples=100, deadline=None)
@given(st.lists(st.binary(max_size=30), max_size=8))
def test_reader_path_survives_any_byte_stream(chunks):
    hub = RabbitHub("loop://", 2)
    try:
        for c in chunks:
            for line in hub._lines(c + b"\n" if len(c) % 3 == 0 else c):
                hub.handle_line(line, time.monotonic())
        hub.status  # noqa: B018
    finally:
        hub.close(stop_motors=False)

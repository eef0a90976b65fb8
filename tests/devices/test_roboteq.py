"""AX3500 driver against the emulator over a real pty: bytes on the wire, acks, retries, watchdog, MotorBank."""

import time

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from asvops.devices.roboteq import (AX3500, BAD, INCOMPLETE, OK, REJECTED, MotorBank, ThrusterWiring,
                                    command_bytes, paired_wiring, parse_reply, query_bytes)
from asvops.devices.thrust_map import ThrustMap
from asvops.errors import DeviceError, InputError, ShapeError
from mock_devices.ptys import PtyServer
from mock_devices.roboteq import AX3500Emulator

from _helpers import wait_until

FAST = dict(reply_timeout=0.1, retry_backoff=0.1)  # generous: a loaded CI machine is slow to schedule


@pytest.fixture
def rig():
    """(emulator, runner, driver) on one pty; everything closed afterwards."""
    made = []

    def make(boot_mode="serial", **kw):
        emu = AX3500Emulator(boot_mode=boot_mode)
        runner = PtyServer(emu).start()
        ctl = AX3500(runner.path, **{**FAST, **kw})
        made.append((runner, ctl))
        return emu, runner, ctl

    yield make
    for runner, ctl in made:
        ctl.close(stop_motors=False)
        runner.close()


# ---- port settings (a pty ignores them, so assert what the driver asked for) ---------------------------------


def test_port_settings_are_9600_7e1_no_flow_control(rig):
    _, _, ctl = rig()
    s = ctl.serial
    assert (s.baudrate, s.bytesize, s.parity, s.stopbits) == (9600, serial.SEVENBITS, serial.PARITY_EVEN,
                                                               serial.STOPBITS_ONE)
    assert not s.xonxoff and not s.rtscts and not s.dsrdtr


def test_port_settings_passed_to_the_opener():
    seen = {}

    def opener(url, **kw):
        seen.update(kw, url=url)
        return serial.serial_for_url("loop://", **kw)

    ctl = AX3500("/dev/ttyUSB7", opener=opener)
    ctl.close(stop_motors=False)
    assert seen["url"] == "/dev/ttyUSB7"
    assert (seen["baudrate"], seen["bytesize"], seen["parity"], seen["stopbits"]) == (9600, 7, "E", 1)
    assert seen["xonxoff"] is False and seen["rtscts"] is False


def test_open_failure_names_the_port():
    with pytest.raises(DeviceError, match="/dev/no-such-ax3500"):
        AX3500("/dev/no-such-ax3500")


# ---- start-up --------------------------------------------------------------------------------------------


def test_enter_serial_mode_from_rc_mode_sends_a_cr_then_ten(rig):
    emu, _, ctl = rig(boot_mode="rc")
    assert ctl.enter_serial_mode(ok_timeout=0.05) == "entered"
    assert bytes(emu.received) == b"\r" * 11
    assert emu.serial_mode and ctl.responding


def test_enter_serial_mode_when_already_in_serial_mode_probes(rig):
    emu, _, ctl = rig()
    assert ctl.enter_serial_mode(ok_timeout=0.2) == "already"
    assert bytes(emu.received) == b"\r" * 11 + b"?e\r"


class _OkOnCr(AX3500Emulator):
    def _execute(self, cmd):
        return b"OK\r" if not cmd else super()._execute(cmd)


def test_enter_serial_mode_ok_after_one_cr():
    emu = _OkOnCr()
    with PtyServer(emu) as runner:
        ctl = AX3500(runner.path, **FAST)
        try:
            assert ctl.enter_serial_mode(ok_timeout=0.05) == "ok"
            assert bytes(emu.received) == b"\r"
        finally:
            ctl.close(stop_motors=False)


def test_enter_serial_mode_with_nothing_answering_raises_naming_the_port(rig):
    emu, runner, ctl = rig()
    emu.faults.silent = True
    t = time.monotonic()
    with pytest.raises(DeviceError, match=runner.path):
        ctl.enter_serial_mode(ok_timeout=0.05)
    assert time.monotonic() - t < 0.5
    assert not ctl.responding


# ---- commands: exact bytes, acks, retries ----------------------------------------------------------------


def test_command_bytes_are_exact():
    assert command_bytes("A", 0x40) == b"!A40\r"
    assert command_bytes("B", 127, reverse=True) == b"!b7F\r"
    assert command_bytes("A", 0) == b"!A00\r"
    assert command_bytes("B", 10) == b"!B0A\r"  # upper-case hex digits
    assert query_bytes("v") == b"?v\r"
    for bad in (128, -1, 1.5, True, "40"):
        with pytest.raises(InputError, match="value"):
            command_bytes("A", bad)
    with pytest.raises(InputError, match="channel"):
        command_bytes("C", 1)


def test_send_puts_exact_bytes_on_the_wire_and_gets_plus(rig):
    emu, runner, ctl = rig()
    ctl.send("A", 0x40)
    assert bytes(emu.received) == b"!A40\r"
    assert bytes(runner.tx).endswith(b"!A40\r+\r")
    assert emu.applied("A") == pytest.approx(64 / 127)
    ctl.send("B", 0x7F, reverse=True)
    assert emu.lines[-1] == b"!b7F\r" and emu.applied("B") == -1.0
    st_ = ctl.status
    assert st_.acks == 2 and st_.commands == 2 and st_.failures == 0 and st_.responding
    assert st_.applied == {"A": 64, "B": -127}


def test_resend_after_minus(rig):
    emu, _, ctl = rig()
    emu.faults.reject_next = 1
    ctl.send("A", 0x22)
    assert list(emu.lines) == [b"!A22\r", b"!A22\r"]
    assert ctl.status.rejects == 1 and ctl.status.acks == 1 and emu.power["A"] == 0x22
    assert any(e.kind == "rejected" for e in ctl.events())


def test_resend_after_corrupted_echo(rig):
    emu, runner, ctl = rig()
    emu.faults.corrupt_echo_next = 1
    ctl.send("B", 0x11)
    assert list(emu.lines) == [b"!B11\r", b"!B11\r"]
    assert bytes(runner.tx) == b"OK\r" + b"!B11#+\r" + b"!B11\r+\r"
    assert ctl.status.bad_echoes == 1 and ctl.status.acks == 1


def test_bounded_retries_then_device_error(rig):
    emu, runner, ctl = rig(retries=2)
    emu.faults.reject_all = True
    with pytest.raises(DeviceError, match=runner.path):
        ctl.send("A", 5)
    assert len(emu.lines) == 3
    s = ctl.status
    assert s.rejects == 3 and s.failures == 1 and s.responding and s.failing
    assert not ctl.healthy
    with pytest.raises(DeviceError, match="rejecting"):
        ctl.check()
    emu.faults.reject_all = False
    ctl.send("A", 5)
    assert ctl.healthy


def test_silent_controller_fails_fast_and_is_marked_not_responding(rig):
    emu, runner, ctl = rig()
    ctl.send("A", 1)
    emu.faults.silent = True
    t = time.monotonic()
    with pytest.raises(DeviceError, match="no echo"):
        ctl.send("A", 2)
    assert time.monotonic() - t < 0.19  # one reply_timeout (0.1 s), no retries into a dead line
    assert not ctl.responding and ctl.status.timeouts == 1
    with pytest.raises(DeviceError, match=runner.path):
        ctl.check()
    emu.faults.silent = False
    ctl.send("A", 3)
    assert ctl.responding
    kinds = [e.kind for e in ctl.events()]
    assert "not_responding" in kinds and kinds[-1] == "responding"


def test_queries_are_parsed(rig):
    emu, _, ctl = rig()
    ctl.send("A", 0x40)
    ctl.send("B", 0x20, reverse=True)
    assert ctl.power() == (0x40, -0x20)
    amps = ctl.amps()
    assert amps[0] > amps[1] > 0
    main, internal = ctl.volts()
    assert 22.0 < main < 24.5 and 11.5 < internal < 12.5
    assert list(emu.lines)[-3:] == [b"?v\r", b"?a\r", b"?e\r"]
    t = ctl.telemetry()
    assert t.power == (0x40, -0x20) and ctl.status.telemetry == t


# ---- watchdog and keep-alive -----------------------------------------------------------------------------


def test_no_command_for_a_second_trips_the_controller_watchdog(rig):
    emu, runner, ctl = rig()
    sent = time.monotonic()  # before the command: the emulator's last byte came after this
    ctl.send("A", 0x40)
    seen = []  # (when, trips, power A), read under the emulator's lock

    def tripped() -> bool:
        with runner.lock:
            seen.append((time.monotonic(), emu.watchdog_trips, emu.power["A"]))
        return seen[-1][1] >= 1

    wait_until(tripped, message="the AX3500's watchdog to trip after a second without a command")
    # not before the second is up: seen tripped no sooner than 1 s after the command (a late look only makes
    # this later), and until then still running the command
    assert seen[-1][0] - sent > 1.0, seen[-1][0] - sent
    assert all(power == 0x40 for _, trips, power in seen if trips == 0)
    assert emu.power["A"] == 0
    # the emulator counts the trip before its runner writes the 'W' to the port: wait for the byte to arrive
    seen_w = [0]

    def w_read() -> bool:
        seen_w[0] += ctl.poll()
        return seen_w[0] >= 1

    wait_until(w_read, message="the controller's 'W' to reach the driver")
    assert ctl.status.watchdog_trips >= 1
    assert any(e.kind == "watchdog" for e in ctl.events())


def test_writer_keepalive_prevents_the_watchdog(rig):
    emu, _, ctl = rig(keepalive_period=0.25)
    ctl.start()
    ctl.set("A", 0x40)
    ctl.set("B", 0x10)
    t0 = time.monotonic()
    time.sleep(1.5)  # longer than the controller's 1 s watchdog: the thing under test
    assert emu.watchdog_trips == 0 and ctl.status.watchdog_trips == 0
    assert emu.power == {"A": 0x40, "B": 0x10}
    refreshes = [ln for ln in emu.lines if ln == b"!A40\r"]
    elapsed = time.monotonic() - t0  # >= 1.5 s, more on a busy machine
    assert 4 <= len(refreshes) <= elapsed / 0.25 + 2, (len(refreshes), elapsed)  # every 0.25 s, not flooded


def test_writer_latest_command_wins_and_set_never_blocks(rig):
    emu, _, ctl = rig()
    ctl.start()
    for v in range(0, 100, 3):
        ctl.set("A", v)
    assert wait_until(lambda: emu.power["A"] == 99)
    assert len([ln for ln in emu.lines if ln.startswith(b"!A")]) < 20  # not every value was queued
    emu.faults.silent = True
    worst = 0.0
    for v in range(50):
        t = time.perf_counter()
        ctl.set("B", v)
        worst = max(worst, time.perf_counter() - t)
        time.sleep(0.004)
    assert worst < 0.02  # no I/O in the caller: microseconds, with slack for a loaded machine
    assert wait_until(lambda: not ctl.responding)
    emu.faults.silent = False
    assert wait_until(lambda: ctl.responding and emu.power["B"] == 49)


def test_stop_all_zeroes_both_channels(rig):
    emu, _, ctl = rig()
    ctl.send("A", 0x30)
    ctl.send("B", 0x31, reverse=True)
    assert ctl.stop_all()
    assert emu.power == {"A": 0, "B": 0}
    assert list(emu.lines)[-2:] == [b"!A00\r", b"!b00\r"]  # zero in the channel's own letter case
    ctl.start()
    ctl.set("A", 0x50)
    assert wait_until(lambda: emu.power["A"] == 0x50)
    assert ctl.stop_all(wait=0.3)
    assert emu.power == {"A": 0, "B": 0}


def test_writer_polls_telemetry_when_asked(rig):
    emu, _, ctl = rig(telemetry_period=0.05)
    ctl.start()
    ctl.set("A", 0x40)
    assert wait_until(lambda: ctl.status.telemetry is not None and ctl.status.telemetry.power == (0x40, 0))
    t = ctl.status.telemetry
    assert t.amps[0] > 0 and 20.0 < t.battery_volts < 24.5


def test_writer_survives_an_unplugged_port(rig):
    emu, runner, ctl = rig()
    ctl.start()
    ctl.set("A", 7)
    assert wait_until(lambda: emu.power["A"] == 7)
    runner.close()  # the other end goes away, like a USB adapter pulled out
    assert wait_until(lambda: not ctl.responding)
    assert ctl.running


# ---- MotorBank: six thrusters on three controllers ------------------------------------------------------


@pytest.fixture
def bank():
    emus = [AX3500Emulator(boot_mode=mode) for mode in ("serial", "rc", "serial")]
    runners = [PtyServer(e).start() for e in emus]
    wiring = list(paired_wiring(6))
    wiring[3] = ThrusterWiring(1, "B", forward_upper=False)  # thruster 4 wired reversed
    maps = [ThrustMap.linear(133.0)] * 6
    b = MotorBank.open([r.path for r in runners], wiring, maps, ok_timeout=0.05, **FAST)
    yield b, emus
    b.close()
    for r in runners:
        r.close()


def test_bank_maps_thrusts_to_controller_channel_and_letter(bank):
    b, emus = bank
    counts = b.command([133.0, 66.5, 0.0, 133.0, -5.0, float("nan")])
    assert counts.tolist() == [127, 64, 0, 127, 0, 0]
    assert wait_until(lambda: emus[0].power == {"A": 127, "B": 64} and emus[1].power["B"] == -127)
    assert emus[1].lines[-1] == b"!b7F\r"
    assert emus[2].power == {"A": 0, "B": 0}
    assert b.faults() == (False,) * 6


def test_bank_stop_all_zeroes_every_channel_at_the_emulators(bank):
    b, emus = bank
    b.command_counts([10, 20, 30, 40, 50, 60])
    assert wait_until(lambda: [abs(e.power[c]) for e in emus for c in "AB"] == [10, 20, 30, 40, 50, 60])
    assert b.stop_all()
    assert [e.power[c] for e in emus for c in "AB"] == [0] * 6


def test_bank_reports_faulty_thrusters_of_a_dead_controller(bank):
    b, emus = bank
    emus[2].faults.silent = True
    b.command_counts([1, 2, 3, 4, 5, 6])
    assert wait_until(lambda: b.faults() == (False, False, False, False, True, True))
    assert not b.stop_all(wait=0.1)
    assert [e.power[c] for e in emus[:2] for c in "AB"] == [0] * 4


def test_bank_validates_wiring_and_shapes():
    ctl = AX3500("loop://", **FAST)
    try:
        with pytest.raises(InputError, match=r"wiring\[1\]"):
            MotorBank([ctl], [ThrusterWiring(0, "A"), ThrusterWiring(0, "A")])
        with pytest.raises(InputError, match=r"wiring\[0\].controller"):
            MotorBank([ctl], [ThrusterWiring(1, "A")])
        b = MotorBank([ctl], paired_wiring(2))
        with pytest.raises(ShapeError, match="counts"):
            b.command_counts([1, 2, 3])
        with pytest.raises(InputError, match="maps"):
            b.command([1.0, 2.0])
    finally:
        ctl.close(stop_motors=False)


# ---- the reply parser never raises ----------------------------------------------------------------------


def test_parse_reply_cases():
    cmd = b"!A40\r"
    assert parse_reply(cmd, b"").status == INCOMPLETE and parse_reply(cmd, b"").noise_only
    assert parse_reply(cmd, b"!A4").status == INCOMPLETE
    assert parse_reply(cmd, b"!A40\r").status == INCOMPLETE
    assert parse_reply(cmd, b"!A40\r+").status == OK
    assert parse_reply(cmd, b"W\rW!A40\r+\r").watchdog == 2
    assert parse_reply(cmd, b"!A40\r-\r").status == REJECTED
    assert parse_reply(cmd, b"!A4O\r").status == INCOMPLETE  # wrong echo: wait for the end of the answer
    assert parse_reply(cmd, b"!A4O\r-\r").status == BAD
    assert parse_reply(cmd, b"!A40\rX").status == BAD
    q = b"?v\r"
    assert parse_reply(q, b"?v\r7F\r", 2).status == INCOMPLETE
    r = parse_reply(q, b"?v\r7F\r\n81\r", 2)
    assert r.status == OK and r.values == (0x7F, 0x81)
    assert parse_reply(q, b"?v\r7G\r00\r", 2).status == BAD
    assert parse_reply(q, b"?v\r123\r", 2).status == BAD
    assert parse_reply(q, b"?v\r-\r", 2).status == REJECTED


SENT = st.one_of(
    st.builds(command_bytes, st.sampled_from("AB"), st.integers(0, 127), reverse=st.booleans()),
    st.sampled_from([b"?v\r", b"?a\r", b"?e\r", b"?m\r"]),
)


@settings(max_examples=400, deadline=None)
@given(SENT, st.binary(max_size=40), st.integers(0, 3))
def test_parse_reply_on_random_bytes_never_raises(sent, junk, n_values):
    r = parse_reply(sent, junk, n_values)
    assert r.status in (OK, REJECTED, BAD, INCOMPLETE)
    if r.status == OK:
        assert len(r.values) == n_values


@settings(max_examples=400, deadline=None)
@given(SENT, st.data())
def test_parse_reply_on_mangled_replies_never_raises(sent, data):
    n_values = 2 if sent.startswith(b"?") else 0
    good = sent + (b"3A\r0F\r" if n_values else b"+\r")
    assert parse_reply(sent, good, n_values).status == OK
    mangled = bytearray(good)
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "drop", "insert", "cut"]))
        i = data.draw(st.integers(0, max(0, len(mangled) - 1)))
        if op == "flip" and mangled:
            mangled[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "drop" and mangled:
            del mangled[i]
        elif op == "insert":
            mangled.insert(i, data.draw(st.integers(0, 255)))
        elif op == "cut":
            del mangled[i:]
    r = parse_reply(sent, bytes(mangled), n_values)
    assert r.status in (OK, REJECTED, BAD, INCOMPLETE)
    if r.status == OK and n_values:
        assert all(0 <= v <= 255 for v in r.values)


def test_driver_counts_w_seen_before_an_echo():
    ctl = AX3500("loop://", **FAST)  # loopback: every byte comes straight back, like a perfect echo
    try:
        ctl.serial.write(b"W")
        assert wait_until(lambda: ctl.serial.in_waiting) and ctl.poll() == 1
        with pytest.raises(DeviceError):  # the echo is perfect but no '+' ever comes
            ctl.send("A", 1)
        assert ctl.status.bad_echoes == 3 and ctl.status.watchdog_trips == 1
    finally:
        ctl.close(stop_motors=False)

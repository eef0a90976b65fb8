"""The lockstep clock on its own (no vessel: time jumps to the earliest deadline), and the vessel's wire timing
through real ptys against its closed form."""

from __future__ import annotations

import os
import threading

import pytest

from asvops.devices.gps import GpsDriver
from asvops.devices.nmea import NmeaReader
from asvops.devices.roboteq import AX3500
from asvops.runtime.lockstep import LockstepClock, MockLink
from mock_devices.faults import parse_fault_spec
from mock_devices.lockstep import LockstepServer, char_ns
from mock_devices.vessel import MockVessel, VesselOptions


def test_time_moves_only_when_every_thread_waits_and_then_to_the_earliest_deadline():
    clock = LockstepClock()
    clock.attach()
    seen = []

    def worker(name: str, period: float, n: int) -> None:
        for _ in range(n):
            clock.sleep(period)
            seen.append((clock.now_ns(), name))

    threads = [clock.start_thread(lambda: worker("a", 0.3, 4), "a"), clock.start_thread(lambda: worker("b", 0.5, 3), "b")]
    for t in threads:
        clock.join(t, 10.0)
    clock.detach()
    assert sorted(seen) == [(300_000_000, "a"), (500_000_000, "b"), (600_000_000, "a"), (900_000_000, "a"),
                            (1_000_000_000, "b"), (1_200_000_000, "a"), (1_500_000_000, "b")]
    assert clock.now_ns() == 1_500_000_000


def test_a_notified_waiter_runs_at_the_same_virtual_time_and_timeouts_count_virtual_seconds():
    clock = LockstepClock()
    clock.attach()
    cond = clock.condition()
    box = []

    def consumer() -> None:
        with cond:
            box.append(("waited", cond.wait_for(lambda: "item" in box, 5.0), clock.now_ns()))
            box.append(("timed out", cond.wait(0.25), clock.now_ns()))

    t = clock.start_thread(consumer, "consumer")
    clock.sleep(1.0)
    with cond:
        box.append("item")
        cond.notify_all()
    clock.join(t, 10.0)
    clock.detach()
    assert box[1] == ("waited", True, 1_000_000_000)
    assert box[2] == ("timed out", False, 1_250_000_000)


def test_settle_returns_once_everyone_else_is_idle_and_outsiders_cannot_wait():
    clock = LockstepClock()
    clock.attach()
    ev = clock.event()
    order = []

    def busy() -> None:
        order.append("worker started")
        ev.wait(None)

    t = clock.start_thread(busy, "worker")
    clock.settle()  # the worker is counted from start_thread on: settle waits for it to block
    order.append("settled")
    assert order == ["worker started", "settled"] and clock.now_ns() == 0
    ev.set()
    clock.join(t, 1.0)
    clock.detach()
    failures = []
    outsider = threading.Thread(target=lambda: failures.append(pytest.raises(RuntimeError, clock.sleep, 0.1)))
    outsider.start()
    outsider.join(5)
    assert failures


@pytest.fixture
def served_vessel(request):
    """A tank vessel served in lockstep over pipes, with the loop's clock bound to its ptys (parametrise it
    indirectly with fault specs to give it faults)."""
    faults = tuple(parse_fault_spec(f) for f in getattr(request, "param", ()))
    vessel = MockVessel("usna-tank", "tank-setpoint", VesselOptions(utc0=None, faults=faults))
    to_vessel_r, to_vessel_w = os.pipe()
    to_loop_r, to_loop_w = os.pipe()
    server = LockstepServer(vessel, to_vessel_r, to_loop_w)
    paths = vessel.start(serve=False)
    stop = threading.Event()
    serving = threading.Thread(target=server.serve, args=(stop,), daemon=True)
    serving.start()
    devices = list(vessel.devices)
    clock = LockstepClock(MockLink(to_loop_r, to_vessel_w, devices))
    index = {paths["gps"]: 0, paths["compass"]: 1, **{p: 2 + i for i, p in enumerate(paths["roboteq"])}}
    clock.bind_paths(index)
    clock.attach()
    yield vessel, clock, paths
    clock.detach()
    clock.link.close()
    stop.set()
    serving.join(5)
    vessel.stop()
    for fd in (to_vessel_r, to_loop_w):
        os.close(fd)


def test_an_ax3500_exchange_takes_its_characters_time_on_a_9600_7e1_line(served_vessel):
    vessel, clock, paths = served_vessel
    c = char_ns(9600, 7, "E", 1)
    assert c == 1_041_667  # 10 bits at 9600 baud
    port = clock.opener(paths["roboteq"][0], baudrate=9600, bytesize=7, parity="E", stopbits=1, timeout=0.5)
    assert port.read(16) == b"OK\r"  # the power-up banner, 3 characters after t = 0
    assert clock.now_ns() == 3 * c
    t0 = clock.now_ns()
    port.write(b"!A3F\r")
    reply = b""
    while not reply.endswith(b"+\r"):
        reply += port.read(16)
    # each character is echoed as it arrives (c, 2c … 5c, each echo one c later); '+\r' follows the echoed CR
    assert reply == b"!A3F\r+\r"
    assert clock.now_ns() - t0 == 8 * c
    assert vessel.roboteq[0].applied("A") == pytest.approx(0x3F / 127)
    port.close()


def test_a_gps_sentence_arrives_when_its_last_character_is_through(served_vessel):
    vessel, clock, paths = served_vessel
    port = clock.opener(paths["gps"], timeout=None)
    reader = NmeaReader()
    arrivals = []
    while len(arrivals) < 3:
        data = port.read(4096)
        for d in reader.feed(data):
            arrivals.append((clock.now_ns(), d.sentence.raw))
    c = char_ns(38400)  # usna-tank's GPS port: 10 epochs a second need more than 4800 baud
    (t1, s1), (t2, s2), _ = arrivals
    # raw is the sentence without its CR LF
    assert t1 == (len(s1) + 2) * c  # the first epoch starts at t = 0, PPS-locked
    assert t2 == t1 + (len(s2) + 2) * c  # the next sentence of the burst follows back to back
    port.close()


def test_an_ax3500_driver_answers_in_virtual_time(served_vessel):
    vessel, clock, paths = served_vessel
    ctl = AX3500(paths["roboteq"][1], opener=clock.opener, clock=clock, poll_interval=0.05)
    assert ctl.enter_serial_mode() in ("ok", "entered", "already")
    t0 = clock.now_ns()
    ctl.send("B", 20)
    assert clock.now_ns() - t0 == 8 * char_ns(9600, 7, "E", 1)
    assert vessel.roboteq[1].applied("B") == pytest.approx(20 / 127)
    ctl.close(stop_motors=False)


@pytest.mark.parametrize("served_vessel", [["1:port_close:1:gps"]], indirect=True)
def test_a_closed_port_comes_back_on_the_vessels_new_pty_wherever_the_kernel_put_it(served_vessel):
    vessel, clock, paths = served_vessel
    # holding the first pty's slave keeps its number taken, so the new one gets another path: what happens
    # whenever another process on the machine takes the freed number first
    held = os.open(paths["gps"], os.O_RDWR | os.O_NOCTTY)
    gps = GpsDriver(paths["gps"], clock=clock, opener=clock.opener, read_timeout=None)
    try:
        gps.start()
        back = gps.wait_for(lambda: (s := gps.latest()) is not None and s.time > 2.0, 5.0)
        assert vessel.devices["gps"].paths[-1] != paths["gps"]
        assert back, f"no fix since the port came back at 2 s: {gps.last_error}"
        assert gps.open_count == 2 and gps.disconnects == 1
    finally:
        gps.close()
        os.close(held)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs a system that pins threads, and two CPUs to choose from")
def test_share_one_cpu_pins_both_processes_every_thread_and_restores_this_ones(wait_until):
    import subprocess
    import sys

    from asvops.runtime.lockstep import share_one_cpu

    original = os.sched_getaffinity(0)
    partner = subprocess.Popen([sys.executable, "-c", "import threading, time; threading.Thread(target=time.sleep, "
                                "args=(60,), daemon=True).start(); time.sleep(60)"])
    hold = threading.Event()
    helper = threading.Thread(target=hold.wait, daemon=True)
    helper.start()
    try:
        # wait for the partner's second thread, so that pinning "every thread" is tested
        assert wait_until(lambda: len(os.listdir(f"/proc/{partner.pid}/task")) == 2, 20)
        restore = share_one_cpu([partner.pid])
        cpus = {frozenset(os.sched_getaffinity(int(t))) for pid in (os.getpid(), partner.pid)
                for t in os.listdir(f"/proc/{pid}/task")}
        assert len(cpus) == 1 and len(next(iter(cpus))) == 1 and next(iter(cpus)) <= original
        restore()
        assert {frozenset(os.sched_getaffinity(int(t))) for t in os.listdir("/proc/self/task")} == {frozenset(original)}
    finally:
        hold.set()
        partner.kill()
        partner.wait()

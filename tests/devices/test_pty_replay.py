"""Recorded bytes replayed into ptys: read back exactly and in order, on the recording's time scale (checked on
a fake clock, so no wall-clock assertions), never hanging when nobody reads, fresh for a reader that comes
late, stoppable, and the GPS bytes of a real mock run decoding to the same NMEA sentences as recorded."""

import math
import os
import select
import threading
import time
from itertools import pairwise

import numpy as np
import pytest
import serial

from asvops.devices.nmea import NmeaReader
from asvops.devices.pty_replay import PtyReplay
from asvops.errors import DeviceError, InputError

from _helpers import wait_until


def random_stream(rng, n: int, t0: float = 0.0, span: float = 5.0, max_len: int = 60) -> list[tuple[float, bytes]]:
    times = np.sort(rng.uniform(t0, t0 + span, n))
    times[rng.random(n) < 0.1] = times[0]  # some equal times
    times.sort()
    return [(float(t), rng.integers(0, 256, int(rng.integers(0, max_len))).astype(np.uint8).tobytes())
            for t in times]


def joined(stream) -> bytes:
    return b"".join(d for _, d in stream)


class FakeTime:
    """``clock`` and ``sleep`` for the replay: sleeping advances the clock (plus a random oversleep of up to
    ``jitter`` s), after calling ``on_sleep(now)``."""

    def __init__(self, now: float = 1000.0, jitter: float = 0.0, seed: int = 0) -> None:
        self.now = now
        self.jitter = jitter
        self.rng = np.random.default_rng(seed)
        self.on_sleep = None
        self.sleeps = 0

    def clock(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds > 0
        self.sleeps += 1
        if self.on_sleep is not None:
            self.on_sleep(self.now)
        self.now += seconds + (self.rng.uniform(0, self.jitter) if self.jitter else 0.0)


class SyncReader:
    """Called at each fake sleep: reads every byte the replay has written to ``name`` so far and stamps each
    byte with the fake time (the time it was written: the clock does not move between a write and the sleep).
    What it waits for, written − dropped, is what is in the pty as long as the replay never had to give up
    bytes it could not write (true for the small streams it is used with)."""

    def __init__(self, replay: PtyReplay, name: str, start_at: float = -math.inf) -> None:
        self.fd = os.open(replay.paths[name], os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        self.replay, self.name, self.start_at = replay, name, start_at
        self.data = bytearray()
        self.times: list[float] = []

    def __call__(self, now: float) -> None:
        if now < self.start_at:
            return
        want = self.replay.written[self.name] - self.replay.dropped[self.name]
        while len(self.data) < want:
            ready, _, _ = select.select([self.fd], [], [], 5.0)
            assert ready, "bytes written to the pty never became readable"
            chunk = os.read(self.fd, 65536)
            self.data += chunk
            self.times += [now] * len(chunk)

    def close(self) -> None:
        os.close(self.fd)


def read_all(path: str, size: int, out: bytearray, use_pyserial: bool, opened: threading.Event) -> None:
    """A reader thread: pyserial or a plain fd, until ``size`` bytes arrived or 20 s passed. ``opened`` is set
    once the port is open (a port opened later than the replay's first bytes would see a fresh line)."""
    deadline = time.monotonic() + 20
    if use_pyserial:
        port = serial.serial_for_url(path, baudrate=4800, timeout=0.05)
        opened.set()
        try:
            while len(out) < size and time.monotonic() < deadline:
                out += port.read(4096)
        finally:
            port.close()
    else:
        fd = os.open(path, os.O_RDONLY | os.O_NOCTTY)
        opened.set()
        try:
            while len(out) < size and time.monotonic() < deadline:
                if select.select([fd], [], [], 0.05)[0]:
                    out += os.read(fd, 4096)
        finally:
            os.close(fd)


@pytest.mark.parametrize("seed", range(3))
def test_bytes_come_back_exactly_and_in_order(seed):
    rng = np.random.default_rng(seed)
    streams = {"gps": random_stream(rng, 300), "compass": random_stream(rng, 200), "roboteq0": random_stream(rng, 50)}
    with PtyReplay(streams, speed=math.inf) as replay:
        got = {name: bytearray() for name in streams}
        opened = {name: threading.Event() for name in streams}
        threads = [threading.Thread(target=read_all, args=(replay.paths[n], replay.sizes[n], got[n], i % 2 == 0,
                                                           opened[n]))
                   for i, n in enumerate(streams)]
        for th in threads:
            th.start()
        wait_until(lambda: all(e.is_set() for e in opened.values()), message="the readers to open their ports")
        replay.run()
        for th in threads:
            th.join(25)
        for name, stream in streams.items():
            assert bytes(got[name]) == joined(stream), name
            assert replay.written[name] == replay.sizes[name] == len(joined(stream))
            assert replay.dropped[name] == 0


@pytest.mark.parametrize("speed, jitter", [(1.0, 0.0), (4.0, 0.0), (0.5, 0.0), (3.0, 0.004)])
def test_each_chunk_is_written_at_its_scaled_time(speed, jitter):
    """Deadline schedule: chunk k goes out at start + (t_k - t_first)/speed, late only by the oversleep of the
    wait before it (never by the sum of earlier ones)."""
    rng = np.random.default_rng(int(speed * 10))
    streams = {"a": random_stream(rng, 60, t0=50.0, span=4.0), "b": random_stream(rng, 30, t0=50.5, span=3.0)}
    t_first = min(streams["a"][0][0], streams["b"][0][0])
    fake = FakeTime(jitter=jitter, seed=int(speed))
    start = fake.now
    progress = []
    with PtyReplay(streams, speed=speed, clock=fake.clock, sleep=fake.sleep) as replay:
        readers = {n: SyncReader(replay, n) for n in streams}
        fake.on_sleep = lambda now: [r(now) for r in readers.values()]
        replay.run(on_progress=lambda pos, total: progress.append((pos, total)))
        for r in readers.values():
            r(fake.now)
        for name, stream in streams.items():
            r = readers[name]
            assert bytes(r.data) == joined(stream)
            offset = 0
            for t, data in stream:
                if data:
                    late = r.times[offset] - (start + (t - t_first) / speed)
                    assert -1e-9 <= late <= jitter + 1e-9, (name, t, late)
                offset += len(data)
            r.close()
    duration = max(s[-1][0] for s in streams.values()) - t_first
    assert progress[-1] == (duration, duration)
    assert all(a[0] <= b[0] for a, b in pairwise(progress))


def test_nobody_reading_ends_the_run_and_counts_the_loss():
    """Far more than a pty holds, nobody reading, on a fake clock: run() ends at most twice max_delay after the
    last chunk is due, and every byte is counted as dropped."""
    rng = np.random.default_rng(7)
    stream = [(i * 0.001, rng.integers(0, 256, 1000).astype(np.uint8).tobytes()) for i in range(300)]
    fake = FakeTime()
    start = fake.now
    with PtyReplay({"gps": stream}, speed=1.0, max_delay_s=0.5, clock=fake.clock, sleep=fake.sleep) as replay:
        replay.run()  # it returns: the test would hang otherwise
        assert replay.dropped["gps"] == replay.sizes["gps"] == 300_000
        assert replay.written["gps"] < 300_000  # the pty was full: some was never written at all
        assert 0.5 <= fake.now - start <= 0.3 + 2 * 0.5 + 0.1  # last due + twice max_delay + a few polls


def test_nobody_reading_real_clock_is_bounded(tmp_path):
    """The same on the real clock (no timing assertion: only that it ends), with links."""
    stream = [(i * 0.002, bytes([65 + i % 26]) * 2000) for i in range(100)]
    with PtyReplay({"gps": stream, "compass": stream[:3]}, speed=2.0, link_dir=tmp_path / "ports",
                   max_delay_s=0.2) as replay:
        th = threading.Thread(target=replay.run, daemon=True)
        th.start()
        th.join(20)
        assert not th.is_alive(), "run() hung with nobody reading"
        assert replay.dropped == replay.sizes


def test_a_late_reader_gets_fresh_bytes_not_a_burst_of_old_ones():
    """Nobody reads for the first 5 s: what waited then is discarded (max_delay 0.5 s), so the reader that opens
    at 5 s starts with bytes at most about max_delay old, and everything else reaches it exactly."""
    stream = [(i * 0.1, b"$GPGGA,%06d*00\r\n" % i) for i in range(100)]
    fake = FakeTime()
    start = fake.now
    with PtyReplay({"gps": stream}, speed=1.0, max_delay_s=0.5, clock=fake.clock, sleep=fake.sleep) as replay:
        reader = SyncReader(replay, "gps", start_at=start + 5.0)
        fake.on_sleep = reader
        replay.run()
        reader(fake.now)
        text = bytes(reader.data)
        first = int(text[text.index(b",") + 1:text.index(b"*")])
        assert 4.0 <= first * 0.1 <= 5.0 + 1e-9, first
        assert text.endswith(b"%06d*00\r\n" % 99)
        assert len(text) == replay.sizes["gps"] - replay.dropped["gps"]
        assert text == joined(stream)[-len(text):]
        reader.close()


def test_stop_before_and_during_the_run():
    stream = [(float(i), b"x" * 10) for i in range(100)]
    with PtyReplay({"gps": stream}) as replay:
        stop = threading.Event()
        stop.set()
        replay.run(stop)
        assert replay.written["gps"] == 0
    fake = FakeTime()
    with PtyReplay({"gps": stream}, clock=fake.clock, sleep=fake.sleep) as replay:
        stop = threading.Event()
        reader = SyncReader(replay, "gps")

        def on_sleep(now):
            reader(now)
            if now >= fake_start + 10.0:
                stop.set()

        fake_start = fake.now
        fake.on_sleep = on_sleep
        replay.run(stop)
        assert 10 * 10 <= replay.written["gps"] <= 12 * 10
        reader.close()


def test_stop_and_close_from_another_thread_on_the_real_clock():
    stream = [(float(i), b"y" * 10) for i in range(1000)]  # 1000 s long
    with PtyReplay({"gps": stream}) as replay:
        stop = threading.Event()
        th = threading.Thread(target=replay.run, args=(stop,), daemon=True)
        th.start()
        stop.set()
        th.join(10)
        assert not th.is_alive()
    replay = PtyReplay({"gps": stream})
    th = threading.Thread(target=replay.run, daemon=True)
    th.start()
    wait_until(lambda: replay.written["gps"] > 0, message="the replay to write its first chunk")  # running
    replay.close()
    th.join(10)
    assert not th.is_alive()
    with pytest.raises(DeviceError, match="closed"):
        replay.run()


def test_what_readers_write_is_drained():
    """A reader that writes to the port (commands to a device) is never blocked, whatever it writes."""
    stream = [(0.0, b"a"), (1000.0, b"b")]
    with PtyReplay({"roboteq0": stream}) as replay:
        stop = threading.Event()
        th = threading.Thread(target=replay.run, args=(stop,), daemon=True)
        th.start()
        fd = os.open(replay.paths["roboteq0"], os.O_RDWR | os.O_NOCTTY)
        writer = threading.Thread(target=lambda: [os.write(fd, b"!A00\r" * 1000) for _ in range(40)], daemon=True)
        writer.start()
        writer.join(20)
        assert not writer.is_alive(), "the reader's writes blocked"
        wait_until(lambda: replay.received["roboteq0"] >= 200_000, timeout=20,
                   message=lambda: f"the replay to drain the reader's 200000 bytes (got {replay.received['roboteq0']})")
        assert replay.received["roboteq0"] == 200_000
        stop.set()
        th.join(10)
        os.close(fd)


def test_links_point_at_the_ports_and_are_removed(tmp_path):
    links = tmp_path / "ports"
    links.mkdir()
    os.symlink("/nonexistent/old-port", links / "gps")  # stale link from an earlier replay: replaced
    with PtyReplay({"gps": [(0.0, b"1")], "compass": []}, link_dir=links) as replay:
        for name in ("gps", "compass"):
            assert os.readlink(links / name) == replay.paths[name]
            assert os.path.realpath(links / name) == os.path.realpath(replay.paths[name])
        port = serial.serial_for_url(str(links / "gps"), timeout=5)
        th = threading.Thread(target=replay.run, daemon=True)
        th.start()
        assert port.read(1) == b"1"
        th.join(10)
        port.close()
    assert not any(links.iterdir())
    (links / "gps").write_text("not a link")
    with pytest.raises(DeviceError, match="not a symlink"):
        PtyReplay({"gps": []}, link_dir=links)
    assert (links / "gps").read_text() == "not a link"


@pytest.mark.parametrize("streams, speed, match", [
    ({"../gps": []}, 1.0, "stream name"),
    ({"a/b": []}, 1.0, "stream name"),
    ({"": []}, 1.0, "stream name"),
    ({".hidden": []}, 1.0, "stream name"),
    ({"gps": []}, 0.0, "speed"),
    ({"gps": []}, -2.0, "speed"),
    ({"gps": []}, math.nan, "speed"),
    ({"gps": [(math.nan, b"x")]}, 1.0, "finite"),
    ({"gps": [(0.0, "text")]}, 1.0, r"streams\['gps'\]\[0\]"),
    ({"gps": [(0.0,)]}, 1.0, r"streams\['gps'\]\[0\]"),
])
def test_bad_arguments_are_named(streams, speed, match):
    with pytest.raises(InputError, match=match):
        PtyReplay(streams, speed=speed)


def test_a_stream_whose_clock_steps_back_keeps_its_byte_order():
    stream = [(0.0, b"a"), (2.0, b"b"), (1.0, b"c"), (3.0, b"d")]
    fake = FakeTime()
    with PtyReplay({"s": stream}, clock=fake.clock, sleep=fake.sleep) as replay:
        reader = SyncReader(replay, "s")
        fake.on_sleep = reader
        replay.run()
        reader(fake.now)
        assert bytes(reader.data) == b"abcd"
        assert reader.times[2] == reader.times[1]  # "c" right after "b"
        reader.close()


def test_replayed_gps_bytes_decode_to_the_recorded_sentences(mock_run):
    from asvops.recording import open_recording
    from asvops.recording import topics as T

    rec = open_recording(mock_run)
    stream = [(m["t_arrival"], T.raw_data(m)) for _, _, m in rec.messages("/raw/gps/rx")]
    recorded = b"".join(d for _, d in stream)
    expected = NmeaReader().feed(recorded)
    assert sum(d.message is not None for d in expected) > 100
    with PtyReplay({"gps": stream}, speed=math.inf) as replay:
        got = bytearray()
        opened = threading.Event()
        th = threading.Thread(target=read_all, args=(replay.paths["gps"], len(recorded), got, True, opened))
        th.start()
        wait_until(opened.is_set, message="the reader to open its port")
        replay.run()
        th.join(25)
    assert bytes(got) == recorded
    reader = NmeaReader()
    decoded = []
    for i in range(0, len(got), 97):  # chunked differently from the recording: same sentences
        decoded += reader.feed(bytes(got[i:i + 97]))
    assert [d.sentence.raw for d in decoded] == [d.sentence.raw for d in expected]
    assert [d.message for d in decoded] == [d.message for d in expected]

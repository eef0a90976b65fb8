"""The recorder: round trip on every topic, durability under SIGKILL, write failures, stalls, log-folder safety."""

import contextlib
import errno
import gc
import json
import os
import random
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest
from jsonschema import Draft202012Validator

from asvops.errors import RecordingError
from asvops.recording import Recorder, open_in_log_dir, open_recording, run_file_name
from asvops.recording import topics as T

from _helpers import wait_until

REPO = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000_000_000_000
META = {"origin": "38.9786,-76.4812", "mode": "mock", "mission": "square", "profile": "usna-sim"}


def same(a, b) -> bool:
    """Equal, with floats compared bit for bit and types kept (1 is not 1.0)."""
    if isinstance(a, float) or isinstance(b, float):
        return type(a) is type(b) and struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def messages_for(i: int, rng: random.Random) -> list[tuple[str, int, dict]]:
    """One cycle's worth of messages on every topic, with awkward floats."""
    t = 100.0 + i * 0.02 + rng.random() * 1e-9
    t_ns = T0 + i * 20_000_000
    f = [rng.uniform(-1e6, 1e6) * rng.choice([1.0, 1e-300, 1e300 / 1e6]) for _ in range(40)]
    f[0] = -0.0
    f[1] = 5e-324
    return [
        (T.raw_topic("gps", "rx"), t_ns - 3, T.raw_bytes("gps", "rx", t, rng.randbytes(rng.randrange(0, 80)))),
        (T.raw_topic("roboteq1", "tx"), t_ns + 5, T.raw_bytes("roboteq1", "tx", t, b"!A7F\r")),
        (T.GPS_FIX, t_ns, T.location_fix(t_ns, 38.9 + f[2] * 1e-9, -76.4, 1.0, 0.5, 0.6, 1.5)),
        (T.GPS_FIX_DETAIL, t_ns, T.gps_fix(t, 38.9, -76.4, f[3], quality=2, satellites=11, hdop=f[4])),
        (T.COMPASS_HEADING, t_ns + 1, T.heading(t, 359.9, "true", psi=f[5])),
        (T.STATE_ESTIMATE, t_ns, T.state_estimate(t, f[6:9], f[9:12], np.array(f[:36]).reshape(6, 6), f[12], 0.0)),
        (T.STATE_POSE, t_ns, T.frame_transform(t_ns, f[13], f[14], f[15] % 6.28)),
        (T.CONTROL_REFERENCE, t_ns, T.reference(t, f[16:19], f[19:22], f[22:25], "accelerate", i % 4)),
        (T.CONTROL_TRACKING, t_ns, T.tracking(t, f[0:3], f[3:6], f[6:9], f[9:12], f[12:22], i % 2 == 0,
                                              None if i % 3 else "heading is old")),
        (T.ALLOCATION, t_ns, T.allocation(t, f[22:28], f[28:31], f[31], [x > 0 for x in f[22:28]], i % 7,
                                          "optimal", 2.5e-6)),
        (T.MOTORS_COMMAND, t_ns, T.motor_command(t, f[22:28], [rng.randrange(-127, 128) for _ in range(6)],
                                                 "roboteq", i)),
        (T.MOTORS_ACK, t_ns + 2, T.motor_ack(t, "roboteq0", i % 5 != 0, "+" if i % 5 else "-")),
        (T.LOOP_TIMING, t_ns, T.loop_timing(i, t, t + 1e-4, 1.2e-3, 1e-4, False)),
        (T.LOOP_INPUTS, t_ns, T.step_inputs(t, [(t - 0.01, f[32], f[33], 1, 9, 0.8)], [(t, f[34])])),
        (T.EVENTS, t_ns, T.log_message(t_ns, "info", f"cycle {i} ünïcødé")),
    ]


def test_round_trip_every_topic_from_producer_threads(tmp_path):
    path = tmp_path / "run.mcap"
    profile = b"[vessel]\nname = 'barge'\n" * 20
    mission = bytes(range(256))
    rec = Recorder(path, metadata=META, attachments=[("profile.toml", profile, "application/toml"),
                                                     ("mission.toml", mission, "application/toml")],
                   chunk_size=16 * 1024, fsync=False)
    sent: list[tuple[str, int, dict]] = []
    lock = threading.Lock()

    def producer(seed: int, start: int) -> None:
        rng = random.Random(seed)
        for i in range(start, start + 150):
            for m in messages_for(i, rng):
                assert rec.write(*m)
                with lock:
                    sent.append(m)

    threads = [threading.Thread(target=producer, args=(s, s * 150)) for s in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    rec.close(T.run_summary(6.0, "mission complete", 0, {"ticks": 300}))
    assert not rec.failed and rec.error is None and rec.dropped == 0
    assert rec.messages_written == len(sent) + 1 >= 4000
    assert rec.size_bytes() == path.stat().st_size

    r = open_recording(path)
    assert r.complete and not r.truncated and r.salvage_note.startswith("complete")
    assert r.metadata["mission"] == "square" and r.metadata["mode"] == "mock"
    assert r.metadata["asvops_version"] and r.metadata["start_time"].endswith("Z")
    assert r.attachments == {"profile.toml": profile, "mission.toml": mission}
    assert r.summary_message["reason"] == "mission complete" and r.summary_message["exit_code"] == 0
    assert r.summary_message["recorder"]["messages_written"] == len(sent)
    got = list(r.messages())
    assert len(got) == len(sent) + 1
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)
    # the same multiset, message for message, floats bit for bit
    assert got[-1][0] == T.RUN_SUMMARY

    def key(m):
        return m[1], m[0], json.dumps(m[2], sort_keys=True)

    for a, b in zip(sorted(sent, key=key), sorted(got[:-1], key=key), strict=True):
        assert a[0] == b[0] and a[1] == b[1] and same(a[2], b[2]), (a, b)
    validators = {name: Draft202012Validator(s) for name, s in T.SCHEMAS.items()}
    topics = r.topics()
    for topic, _, msg in got:
        validators[T.schema_for_topic(topic)].validate(msg)
    assert topics[T.GPS_FIX] == ("foxglove.LocationFix", 300)
    assert topics["/raw/gps/rx"] == ("asvops.RawBytes", 300)
    assert topics[T.RUN_SUMMARY] == ("asvops.Summary", 1)
    assert len(topics) == 16


def test_unknown_topics_bad_times_and_non_finite_values(tmp_path, caplog):
    path = tmp_path / "odd.mcap"
    with Recorder(path, metadata=META, fsync=False) as rec:
        rec.write("/not/a/topic", T0, {"x": 1})
        rec.write(T.LOOP_TIMING, -5, T.loop_timing(0, 0, 0, 0, 0, False))
        rec.write(T.LOOP_TIMING, 1.5, T.loop_timing(0, 0, 0, 0, 0, False))
        rec.write(T.EVENTS, T0, {"unserialisable": object()})
        rec.write(T.STATE_ESTIMATE, T0 + 1, {"t": 1.0, "p": np.array([1.0, np.inf, 3.0]),
                                             "nu": [np.float32(0.5), np.int64(2), 0.0], "cov": None,
                                             "position_age": np.float64(0.25), "heading_age": float("nan")})
        rec.event("error", "something", T0 + 2)
    assert rec.rejected == 4 and not rec.failed
    r = open_recording(path)
    msgs = list(r.messages())
    assert [m[0] for m in msgs] == [T.STATE_ESTIMATE, T.EVENTS, T.RUN_SUMMARY]
    est = msgs[0][2]
    assert est["heading_age"] is None and est["p"] == [1.0, None, 3.0] and est["nu"] == [0.5, 2, 0.0]
    assert est["position_age"] == 0.25
    # the last resort keeps the message as strict JSON, and is counted: the builders leave such numbers out
    # instead (the schemas have no null), so a valid recording never needs it
    assert not Draft202012Validator(T.SCHEMAS[T.STATE_ESTIMATE_SCHEMA]).is_valid(est)
    assert r.summary_message["recorder"]["nonfinite_replaced"] == 1
    assert "error" not in r.summary_message["recorder"] and "exit_code" not in r.summary_message
    assert msgs[1][2]["level"] == 4
    assert "unknown topic '/not/a/topic'" in caplog.text


def test_live_file_is_readable_after_one_flush_interval(tmp_path):
    path = tmp_path / "live.mcap"
    rec = Recorder(path, metadata=META, flush_interval_s=0.2, fsync=True)
    try:
        for i in range(100):
            rec.write(T.LOOP_TIMING, T0 + i, T.loop_timing(i, i, i, 0, 0, False))
        written = time.monotonic()

        def all_readable():
            try:
                live = open_recording(path)
                return live if live.message_count >= 100 else None
            except RecordingError:  # nothing flushed yet: not a recording so far
                return None

        live = wait_until(all_readable, message="the 100 messages to be readable from the live file")
        # within a few flush intervals (0.2 s), well before the default interval of 1 s, even on a busy machine
        assert time.monotonic() - written < 0.8, time.monotonic() - written
        assert live.truncated and not live.complete
        assert [m["tick"] for _, _, m in live.messages()] == list(range(100))
        assert live.metadata["mission"] == "square"
        assert rec.size_bytes() > 0
    finally:
        rec.close()
    assert open_recording(path).complete


# ------------------------------------------------------------------------------------------------ failures

@contextlib.contextmanager
def no_gc_pauses():
    """While write() is timed: a full collection of a long test session's heap takes ~0.1 s, several times that
    on a busy machine, and is not the recorder blocking."""
    enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


class FullDisk:
    """A file that takes ``limit`` bytes and then fails like a full disk (a short write, then ENOSPC)."""

    def __init__(self, limit: int) -> None:
        self.limit, self.buf = limit, bytearray()

    def write(self, b) -> int:
        room = self.limit - len(self.buf)
        self.buf += bytes(b)[:max(0, room)]
        if len(b) > room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return len(b)

    def tell(self) -> int:
        return len(self.buf)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_write_failure_is_reported_not_raised(tmp_path):
    disk = FullDisk(20_000)
    rec = Recorder(disk, metadata=META, flush_interval_s=0.05, fsync=True, compression="none", chunk_size=2000)
    deadline = time.monotonic() + 10
    i = 0
    worst = 0.0
    with no_gc_pauses():
        while not rec.failed and time.monotonic() < deadline:
            t = time.perf_counter()
            rec.write(T.LOOP_TIMING, T0 + i, T.loop_timing(i, i, i, 0, 0, False))
            worst = max(worst, time.perf_counter() - t)
            i += 1
            if i % 50 == 0:
                time.sleep(0.01)
        assert rec.failed and "No space left on device" in rec.error
        t = time.perf_counter()
        for _ in range(1000):
            assert rec.write(T.LOOP_TIMING, T0, T.loop_timing(0, 0, 0, 0, 0, False)) is False
        assert time.perf_counter() - t < 0.1 and worst < 0.05
    assert rec.dropped >= 1000
    rec.close(T.run_summary(1.0, "recording failed", 2))  # must not raise
    rec.close()
    assert rec.failed
    # what reached the "disk" is a salvageable recording
    path = tmp_path / "full.mcap"
    path.write_bytes(bytes(disk.buf))
    r = open_recording(path)
    assert r.truncated and r.message_count > 0 and r.metadata["mission"] == "square"
    ticks = [m["tick"] for _, _, m in r.messages()]
    assert ticks == list(range(len(ticks)))


def test_a_disk_full_from_the_start_fails_in_the_constructor():
    with pytest.raises(RecordingError, match="No space left"):
        Recorder(FullDisk(10), metadata=META, fsync=False)


def test_an_existing_file_is_never_overwritten(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(RecordingError, match="x.mcap"):
        Recorder(path, metadata=META)
    assert path.read_bytes() == b"precious"


class Stalled:
    """A disk that hangs until ``go`` is set."""

    def __init__(self) -> None:
        self.go = threading.Event()
        self.buf = bytearray()
        self.stalls = 0

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass

    def write(self, b) -> int:
        if self.buf and not self.go.is_set():
            self.stalls += 1
            self.go.wait()
        self.buf += b
        return len(b)

    def tell(self) -> int:
        return len(self.buf)


def test_write_never_blocks_on_a_stalled_disk_and_drops_are_counted(tmp_path):
    disk = Stalled()
    disk.go.set()
    rec = Recorder(disk, metadata=META, queue_size=200, flush_interval_s=0.05, fsync=False, chunked=False)
    disk.go.clear()
    rec.write(T.LOOP_TIMING, T0, T.loop_timing(0, 0, 0, 0, 0, False))
    wait_until(lambda: disk.stalls > 0, message="the writer thread to be stuck in write()")
    assert disk.stalls == 1
    times = []
    with no_gc_pauses():
        for i in range(1, 2000):
            t = time.perf_counter()
            rec.write(T.LOOP_TIMING, T0 + i, T.loop_timing(i, i, i, 0, 0, False))
            times.append(time.perf_counter() - t)
    assert max(times) < 0.05, max(times)
    assert sorted(times)[len(times) // 2] < 1e-4
    assert rec.dropped == 2000 - 1 - 200
    dropped = rec.dropped
    disk.go.set()
    rec.close(T.run_summary(1.0, "done", 0))
    assert not rec.failed
    path = tmp_path / "stalled.mcap"
    path.write_bytes(bytes(disk.buf))
    r = open_recording(path)
    assert r.complete
    warnings = [m for _, _, m in r.messages([T.EVENTS]) if "dropped" in m["message"]]
    assert warnings and warnings[0]["level"] == 3 and f"total {dropped}" in warnings[-1]["message"]
    assert r.summary_message["recorder"]["dropped"] == dropped
    assert r.topics()[T.LOOP_TIMING][1] == 2000 - dropped


def test_default_queue_absorbs_a_second_of_a_busy_loop(tmp_path):
    disk = Stalled()
    disk.go.set()
    rec = Recorder(disk, metadata=META, fsync=False)
    disk.go.clear()
    msg = T.loop_timing(0, 0, 0, 0, 0, False)
    for i in range(50 * 20 * 5):  # 5 s of 50 Hz x 20 messages with the disk hung
        rec.write(T.LOOP_TIMING, T0 + i, msg)
    assert rec.dropped == 0
    disk.go.set()
    rec.close()
    assert rec.messages_written == 5000 + 1 and not rec.failed


# ------------------------------------------------------------------------------------------------ file names

def test_run_file_name():
    start = datetime(2024, 5, 1, 14, 3, 9, tzinfo=timezone.utc)
    assert run_file_name(start, "square") == "20240501-140309-square.mcap"
    assert run_file_name(start, "Harbour Square #2 / v1.toml") == "20240501-140309-Harbour_Square_2_v1_toml.mcap"
    assert run_file_name(start, "../../etc/passwd") == "20240501-140309-etc_passwd.mcap"
    assert run_file_name(start, "") == "20240501-140309-run.mcap"
    est = timezone(timedelta(hours=-4))
    assert run_file_name(datetime(2024, 5, 1, 10, 3, 9, tzinfo=est), "a") == "20240501-140309-a.mcap"
    assert run_file_name(datetime(2024, 5, 1, 14, 3, 9), "a") == "20240501-140309-a.mcap"


def test_open_in_log_dir_creates_the_folder_and_never_overwrites(tmp_path):
    logs = tmp_path / "logs" / "deep"
    paths = []
    for _ in range(3):
        with open_in_log_dir(logs, "20240501-140309-a.mcap") as f:
            f.write(b"x")
            paths.append(Path(f.name))
    assert [p.name for p in paths] == ["20240501-140309-a.mcap", "20240501-140309-a-1.mcap",
                                       "20240501-140309-a-2.mcap"]
    assert all(p.parent == logs.resolve() for p in paths)
    with open_in_log_dir(logs, str(logs / "abs.mcap")) as f:  # an absolute name inside is fine
        assert Path(f.name) == logs.resolve() / "abs.mcap"


@pytest.mark.parametrize("name", ["../x.mcap", "a/../../x.mcap", "sub/x.mcap", "..", "", "/etc/x.mcap"])
def test_open_in_log_dir_refuses_names_outside(tmp_path, name):
    logs = tmp_path / "logs"
    with pytest.raises(RecordingError):
        open_in_log_dir(logs, name)
    assert not (tmp_path / "x.mcap").exists()


def test_open_in_log_dir_does_not_follow_symlinks_out(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    outside = tmp_path / "outside"
    outside.mkdir()
    target = outside / "victim.mcap"
    target.write_bytes(b"keep")
    (logs / "run.mcap").symlink_to(target)
    (logs / "dangling.mcap").symlink_to(outside / "new.mcap")
    with open_in_log_dir(logs, "run.mcap") as f:
        f.write(b"data")
        assert Path(f.name).name == "run-1.mcap"
    with open_in_log_dir(logs, "dangling.mcap") as f:
        assert Path(f.name).name == "dangling-1.mcap"
    assert target.read_bytes() == b"keep" and not (outside / "new.mcap").exists()
    with pytest.raises(RecordingError):  # an absolute path into the outside folder via the log folder's name
        open_in_log_dir(logs, str(outside / "other.mcap"))
    # a log folder that is itself a symlink is resolved and used
    link = tmp_path / "logs-link"
    link.symlink_to(logs)
    with open_in_log_dir(link, "via-link.mcap") as f:
        assert Path(f.name) == logs.resolve() / "via-link.mcap"


def test_recorder_writes_into_a_stream_from_open_in_log_dir(tmp_path):
    start = datetime(2024, 5, 1, 14, 3, 9, tzinfo=timezone.utc)
    stream = open_in_log_dir(tmp_path, run_file_name(start, "square"))
    with Recorder(stream, metadata=META, fsync=True) as rec:
        rec.write(T.EVENTS, T0, T.log_message(T0, "info", "hello"))
    assert rec.path == tmp_path.resolve() / "20240501-140309-square.mcap"
    r = open_recording(rec.path)
    assert r.complete and [m[2]["message"] for m in r.messages(T.EVENTS)] == ["hello"]


# ------------------------------------------------------------------------------------------------ SIGKILL

CHILD = textwrap.dedent("""
    import sys, time
    from asvops.recording import Recorder, topics as T
    rec = Recorder(sys.argv[1], metadata={"mission": "kill", "mode": "mock"}, flush_interval_s=1.0)
    i = 0
    next_t = time.monotonic()
    last_print = 0.0
    while True:
        t_ns = time.time_ns()
        rec.write(T.LOOP_TIMING, t_ns, T.loop_timing(i, next_t, time.monotonic(), 1e-4, 0.0, False))
        rec.write(T.raw_topic("gps", "rx"), t_ns, T.raw_bytes("gps", "rx", next_t, b"$GPGGA,%d\\r\\n" % i))
        i += 1
        now = time.monotonic()
        if now - last_print >= 0.1:
            print(i - 1, t_ns, flush=True)
            last_print = now
        next_t += 0.01
        time.sleep(max(0.0, next_t - time.monotonic()))
""")


def test_sigkill_loses_at_most_about_one_flush_interval(tmp_path):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    rng = random.Random(20240501)
    runs = []
    for k in range(3):
        path = tmp_path / f"killed-{k}.mcap"
        proc = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE, text=True, env=env)
        runs.append((path, proc, rng.uniform(1.3, 3.0)))
    kills = []
    for path, proc, delay in runs:  # each child is killed `delay` after it started writing
        line = proc.stdout.readline()
        assert line, f"child for {path} died at start"
        kills.append((time.monotonic() + delay, proc))
    for when, proc in sorted(kills, key=lambda k: k[0]):
        time.sleep(max(0.0, when - time.monotonic()))
        proc.send_signal(signal.SIGKILL)
    losses = []
    for path, proc, delay in runs:
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == -signal.SIGKILL
        last_tick, last_t = map(int, out.split()[-2:])
        r = open_recording(path)
        assert r.truncated and not r.complete and r.metadata["mission"] == "kill"
        ticks = [m["tick"] for _, _, m in r.messages([T.LOOP_TIMING])]
        assert ticks == list(range(len(ticks)))  # nothing missing before the loss
        assert r.topics()["/raw/gps/rx"][1] >= len(ticks) - 1
        lost_s = (last_t - r.end_ns) / 1e9
        losses.append(lost_s)
        assert lost_s < 1.5, (path, r.salvage_note, last_tick, len(ticks))
    print("seconds lost before SIGKILL (from the last handed-over time printed):", [f"{x:.2f}" for x in losses])


def test_messages_built_on_the_writer_thread(tmp_path):
    """write_later: the builder runs on the writer thread (not the caller's) and its messages are recorded at
    the given log time; a builder that raises loses only its own messages, with an error on /events."""
    path = tmp_path / "built.mcap"
    callers: list[str] = []

    def build(i: int):
        callers.append(threading.current_thread().name)
        return [(T.LOOP_TIMING, T.loop_timing(i, 0.0, 0.0, 0.0, 0.0, False)),
                (T.MOCK_TRUTH, T.mock_truth(float(i), [i, 0, 0], [0, 0, 0]))]

    def broken():
        raise ValueError("no such field")

    rec = Recorder(path, metadata=META, fsync=False, clock=lambda: T0)
    for i in range(10):
        assert rec.write_later(T0 + i * 1000, lambda i=i: build(i))
    assert rec.write_later(T0 + 20_000, broken)
    rec.close(log_time_ns=T0 + 30_000)
    assert set(callers) == {"asvops-recorder"}
    r = open_recording(path)
    got = [(topic, t, m.get("tick", m.get("t"))) for topic, t, m in r.messages([T.LOOP_TIMING, T.MOCK_TRUTH])]
    assert got == [x for i in range(10) for x in ((T.LOOP_TIMING, T0 + i * 1000, i), (T.MOCK_TRUTH, T0 + i * 1000, i))]
    events = [m["message"] for _, _, m in r.messages([T.EVENTS])]
    assert any("could not be built" in e and "no such field" in e for e in events)
    summary = next(m for _, _, m in r.messages([T.RUN_SUMMARY]))
    assert summary["recorder"]["rejected"] == 1 and summary["recorder"]["messages_written"] == 21

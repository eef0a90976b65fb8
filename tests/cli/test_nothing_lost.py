"""Nothing lost: signals zero every thruster at the mock within a cycle, a SIGKILL anywhere leaves a recording
salvageable to about a second before it, and a recording that cannot be written stops the vessel."""

from __future__ import annotations

import json
import random
import resource
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from asvops.recording import topics as T
from asvops.recording.reader import open_recording

from _helpers import wait_until

ROOT = Path(__file__).resolve().parents[2]


def command(tmp: Path, speed: float | str, *extra: str, clock: str = "lockstep") -> list[str]:
    return [sys.executable, "-m", "asvops", "run", "mission", "tank-setpoint", "--mock", "--speed", str(speed),
            "--clock", clock, "--no-dashboard", "--log-dir", str(tmp / "logs"), *extra]


def wait_for_loop(proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Until the run prints its first status line (the loop is running)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("t="):
            return
        if not line and proc.poll() is not None:
            raise AssertionError(f"the run ended before its loop started: {proc.stderr.read()[-2000:]}")
    raise AssertionError("the loop did not start")


def io_log(path: Path, complete_lines_only: bool = False) -> list[tuple[int, str, str, bytes]]:
    """The mock's io log as (ns, device, direction, bytes); while the mock still writes it, only its complete
    lines (``complete_lines_only``)."""
    rows = []
    text = path.read_text() if path.exists() else ""
    if complete_lines_only:
        text = text[:text.rfind("\n") + 1]
    for line in text.splitlines():
        ns, device, direction, data = line.split()
        rows.append((int(ns), device, direction, bytes.fromhex(data)))
    return rows


def last_commands(rows, after_ns: int | None = None) -> dict[tuple[str, str], tuple[int, int]]:
    """Per (AX3500, channel letter A/B) the last command value the controller received and when (ns)."""
    out: dict[tuple[str, str], tuple[int, int]] = {}
    buf: dict[str, bytes] = {}
    for ns, device, direction, data in rows:
        if not device.startswith("roboteq") or direction != "rx":
            continue
        buf[device] = buf.get(device, b"") + data
        *lines, buf[device] = buf[device].split(b"\r")
        for line in lines:
            if len(line) == 4 and line[:1] == b"!" and line[1:2] in b"AaBb":
                out[(device, line[1:2].decode().upper())] = (int(line[2:], 16), ns)
    return out


@pytest.mark.parametrize("sig,code,clock", [pytest.param(signal.SIGINT, 130, "wall", marks=pytest.mark.realtime),
                                            pytest.param(signal.SIGTERM, 143, "wall", marks=pytest.mark.realtime),
                                            (signal.SIGINT, 130, "lockstep")])
def test_a_signal_zeroes_every_thruster_at_the_mock_within_a_cycle(tmp_path, sig, code, clock):
    """On the wall clock (real time, ``realtime``) the zeros reach the mock within a cycle of the signal, by the
    machine's monotonic clock; in lockstep the mock's io log is in virtual time, so there only the zeros and
    the complete recording are judged."""
    io = tmp_path / "io.log"
    proc = subprocess.Popen(command(tmp_path, 1.0, f"--mock-arg=--io-log={io}", clock=clock), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_for_loop(proc)
        # on the way to the waypoint: thrusters on (the mock's io log says so, once its buffer reaches the file)
        wait_until(lambda: any(v > 0 for v, _ in last_commands(io_log(io, complete_lines_only=True)).values()),
                   timeout=60, interval=0.05, message="a thruster command above zero in the mock's io log")
    except BaseException:
        proc.kill()
        proc.communicate()
        raise
    sent_ns = time.monotonic_ns()
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code and "Traceback" not in stderr, stderr
    rows = io_log(io)
    after = last_commands(rows)
    assert set(after) == {(f"roboteq{i}", ch) for i in range(3) for ch in "AB"}
    assert all(value == 0 for value, _ in after.values()), after
    if clock == "wall":
        before = last_commands([r for r in rows if r[0] < sent_ns])
        assert any(v > 0 for v, _ in before.values()), "no thruster was on: the test proves nothing"
        for key, (value, ns) in after.items():
            if before.get(key, (0, 0))[0] > 0:  # it had to change: within one cycle (0.1 s) of the signal
                assert ns - sent_ns < 100e6, (key, (ns - sent_ns) / 1e6)
    (path,) = (tmp_path / "logs").glob("*.mcap")
    rec = open_recording(path)
    assert rec.complete and rec.summary_message["exit_code"] == code


def killed_run(tmp: Path, seed: int) -> tuple[float, float, str]:
    """One run killed at a random moment of its loop; returns (seconds between the last recorded tick and the
    kill, in wall time; how long after the loop's start the kill came; the salvage note)."""
    speed = 5.0
    for attempt in range(4):
        # what is under test is the kill; a wall-clock pre-flight that a starved machine fails (the mock's
        # AX3500s answering too late) is not, so such a run is started again
        proc = subprocess.Popen(command(tmp / f"try{attempt}", speed, clock="wall"), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            wait_for_loop(proc)
            break
        except AssertionError as e:
            proc.kill()
            proc.communicate()
            if "pre-flight failed" not in str(e) or attempt == 3:
                raise
    tmp = tmp / f"try{attempt}"
    delay = random.Random(seed).uniform(0.0, 2.5)
    time.sleep(delay)
    killed_at = time.time()
    proc.kill()
    proc.communicate(timeout=30)
    (path,) = (tmp / "logs").glob("*.mcap")
    rec = open_recording(path)
    # a wall-clock run's log times are the wall's UTC (at any --speed): the last message salvaged was logged then
    assert rec.metadata["log_time"].startswith("wall clock UTC")
    return killed_at - rec.end_ns / 1e9, delay, rec.salvage_note


@pytest.mark.realtime  # the flush is every second of wall time: the clock the loss is measured on
def test_sigkill_at_random_moments_loses_at_most_about_a_second(tmp_path):
    with ThreadPoolExecutor(max_workers=2) as pool:  # two at a time: the machine may have two busy cores
        results = list(pool.map(lambda i: killed_run(tmp_path / f"run{i}", i), range(14)))
    lost = [r[0] for r in results]
    # about a second on a quiet machine (the recorder's chunks; measured 0.8-1.3 s); a margin for a busy
    # two-core one, where the writer thread lags the loop (1.9 s with two CPU hogs beside the suite)
    assert max(lost) <= 2.5, [(round(a, 2), round(b, 2), note) for a, b, note in results]


def test_a_recording_that_cannot_be_written_stops_the_vessel_and_says_why(tmp_path):
    """A full disk, simulated by a file-size limit on the run (writes past 600 kB fail with EFBIG)."""
    io = tmp_path / "io.log"

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # fail the write instead of killing the process
        resource.setrlimit(resource.RLIMIT_FSIZE, (600_000, 600_000))

    proc = subprocess.run(command(tmp_path, "max", "--json", f"--mock-arg=--io-log={io}"), capture_output=True,
                          text=True, timeout=240, preexec_fn=limit)
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["reason"].startswith("recording failed") and "File too large" in summary["reason"], summary
    after = last_commands(io_log(io))
    assert after and all(v == 0 for v, _ in after.values()), after
    (path,) = (tmp_path / "logs").glob("*.mcap")
    rec = open_recording(path)  # what was written before the disk filled is still there
    assert rec.topics().get(T.LOOP_TIMING, ("", 0))[1] > 0

"""How ``run mission --mock`` starts and ends its mock vessel: the readiness pipe (``--ready-fd``), a vessel that
dies before it serves, one that is slow, and the end of a lockstep vessel when its channel closes."""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time

from asvops.cli.run import MockProcess


def test_a_mock_that_dies_before_it_serves_is_a_clear_error_at_once(run_cli, tmp_path):
    started = time.monotonic()
    result = run_cli("run", "mission", "tank-setpoint", "--mock", "--speed", "max", "--no-dashboard", "--log-dir",
                     tmp_path, "--mock-arg=--gps-rate=-1")
    elapsed = time.monotonic() - started
    message = " ".join(result.stderr.split())
    assert result.exit_code == 2, result.output
    # why, in the vessel's own words (its log's tail), not a wait for a ports file that never comes
    assert "the mock vessel exited with code 2" in message and "--gps-rate" in message, message
    assert "Traceback" not in result.output
    assert elapsed < 20, f"{elapsed:.1f} s: the error waited for a timeout"  # the wait gives up after 30 s
    assert not list(tmp_path.glob("*.mcap"))


def test_a_mock_that_is_not_ready_in_time_is_an_error_and_is_ended(tmp_path):
    process = MockProcess(None, "tank-setpoint", 10.0, None, [], lockstep=True)
    try:
        started = time.monotonic()
        try:
            process.ready(timeout=0.01)  # no interpreter starts that fast
        except Exception as exc:
            assert "did not publish its ports within 0.01 s" in str(exc)
        else:
            raise AssertionError("ready() returned before the vessel could be up")
        assert time.monotonic() - started < 1.0
    finally:
        process.close()
    assert process.proc.returncode is not None and not process.dir.exists()


def test_a_lockstep_vessel_ends_by_itself_when_its_channel_closes():
    process = MockProcess(None, "tank-setpoint", float("inf"), None, [], lockstep=True)
    try:
        paths = process.ready()
        assert {"gps", "compass", "devices"} <= set(paths) and paths["devices"][:2] == ["gps", "compass"]
        started = time.monotonic()
    finally:
        process.close()  # closes the lockstep pipes: the vessel must leave on its own, not by a signal
    assert process.proc.returncode == 0, process.failure
    assert time.monotonic() - started < 2.0
    assert process.failure is None


def test_the_ready_fd_carries_the_ports_file_as_one_line(tmp_path):
    read, write = os.pipe()
    ports_file = tmp_path / "ports.json"
    proc = subprocess.Popen([sys.executable, "-m", "mock_devices", "--mission", "tank-setpoint", "--speed", "10",
                             "--duration", "0.5", "--quiet", "--ports-file", str(ports_file), "--ready-fd",
                             str(write)], pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    os.close(write)
    try:
        assert select.select([read], [], [], 60)[0], "no readiness within 60 s"
        line = b""
        while not line.endswith(b"\n"):
            chunk = os.read(read, 4096)
            assert chunk, f"the pipe closed after {line!r}"
            line += chunk
        ready = json.loads(line)
        on_file = json.loads(ports_file.read_text())
        assert ready["devices"] == on_file["devices"]
        assert {k: ready[k] for k in ("gps", "compass")} == {k: on_file[k] for k in ("gps", "compass")}
        assert os.read(read, 1) == b"", "the vessel keeps the pipe open after it said it serves"
    finally:
        os.close(read)
        _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr


def test_a_bad_ready_fd_is_refused():
    proc = subprocess.run([sys.executable, "-m", "mock_devices", "--mission", "tank-setpoint", "--ready-fd", "987"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--ready-fd" in proc.stderr and "open file descriptor" in proc.stderr

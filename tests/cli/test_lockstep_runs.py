"""Lockstep mock runs are deterministic: the same mission, options and seed give the same inputs, tracking,
allocation, commands and serial bytes at any pace and with the machine's cores busy with other work."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader

from _helpers import MOCK_RUN_ARGS

# every payload that must be identical; /allocation less the solve time it measured
COMPARED = ("/loop/inputs", "/control/tracking", "/allocation", "/motors/command", "/mock/truth")


def _run(folder: Path, *args: str) -> Path:
    """The session's shared mock mission (a thruster loss and a re-plan in it; the GPS's UTC clock fixed, the
    one input that is the wall time otherwise) with ``args`` added (a later ``--speed`` wins)."""
    proc = subprocess.run([sys.executable, "-m", "asvops", *MOCK_RUN_ARGS, "--log-dir", str(folder), *args],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (path,) = folder.glob("*.mcap")
    return path


def _payloads(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            topic = channel.topic
            if topic in COMPARED or topic.startswith("/raw/"):
                d = json.loads(message.data)
                d.pop("solve_time_s", None)
                out.setdefault(topic, []).append(d)
    return out


def _assert_same(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for topic in COMPARED:
        assert topic in a, f"{topic} not recorded"
    assert any(t.startswith("/raw/roboteq") for t in a), "no motor bytes recorded"
    for topic in a:
        assert len(a[topic]) == len(b[topic]), topic
        for i, (x, y) in enumerate(zip(a[topic], b[topic])):
            assert x == y, f"{topic} message {i} differs:\n{x}\n{y}"


def test_a_run_beside_two_cpu_bound_processes_is_the_same_run(mock_run, tmp_path):
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        busy = _run(tmp_path, "--speed", "max")
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    _assert_same(_payloads(mock_run), _payloads(busy))


def test_a_paced_run_is_the_same_run_as_one_at_full_speed(mock_run, tmp_path):
    # --speed 20: virtual time held back to 20× the wall (74 s of mission in about 4 s)
    paced = _run(tmp_path, "--speed", "20")
    _assert_same(_payloads(mock_run), _payloads(paced))


def test_the_recording_says_which_clock_it_ran_on_and_the_wire_latency(mock_run):
    with open(mock_run, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        summary = [json.loads(m.data) for _s, _c, m in reader.iter_messages(topics=["/run/summary"])][0]
    (fields,) = [v for v in meta.values() if "mission" in v]
    assert fields["clock"] == "lockstep" and fields["speed"] == "max"
    assert summary["clock"] == "lockstep"
    lat = summary["command_latency_s"]
    # a 10 Hz epoch's GGA at 38400 baud (~75 characters, ~20 ms), then a 5-character AX3500 command at 9600 7E1
    # (5.2 ms), the second channel one exchange (8.3 ms) later: tens of milliseconds, never zero
    assert 0.02 < lat["median"] < 0.05 and lat["median"] <= lat["max"] < 0.1 and lat["count"] > 50

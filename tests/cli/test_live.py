"""The live view (``run mission … --live``), seen by an independent client of the Foxglove WebSocket protocol
(the ``websockets`` package): it advertises the run's channels, streams what is recorded, refuses anything a
viewer sends, and a viewer that stops reading changes nothing in the run."""

from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
import threading

import pytest
from websockets.sync.client import connect

from asvops.errors import InputError
from asvops.recording import open_recording
from asvops.recording import topics as T
from asvops.recording.live import is_loopback, parse_address

from _helpers import MOCK_RUN_ARGS

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
RUN_TIMEOUT_S = 300


class LiveRun:
    """``asvops …`` with ``--live 127.0.0.1:0`` in a subprocess; ``url`` is read from its stderr."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "asvops", *args, "--live", "127.0.0.1:0"],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.stderr: list[str] = []
        self.url = None
        for line in self.proc.stderr:  # the line comes before the pre-flight starts
            self.stderr.append(line)
            m = re.search(r"live view: (ws://\S+)", line)
            if m:
                self.url = m.group(1)
                break
        self._rest = threading.Thread(target=lambda: self.stderr.extend(self.proc.stderr), daemon=True)
        self._rest.start()

    def wait(self) -> tuple[int, str]:
        out, _ = self.proc.communicate(timeout=RUN_TIMEOUT_S)
        self._rest.join(5)
        return self.proc.returncode, out + "".join(self.stderr)


def recv_json(ws, op: str, timeout: float = 60.0) -> dict:
    """The next text message with this ``op`` (binary messages and other ops are skipped)."""
    while True:
        msg = ws.recv(timeout=timeout)
        if isinstance(msg, str):
            d = json.loads(msg)
            if d.get("op") == op:
                return d


def test_a_viewer_sees_the_channels_and_gets_fixes_and_cannot_send(tmp_path):
    run = LiveRun(["run", "mission", "tank-setpoint", "--mock", "--speed", "5", "--no-dashboard",
                   "--log-dir", str(tmp_path)])
    try:
        assert run.url is not None and run.url.startswith("ws://127.0.0.1:"), run.stderr
        with connect(run.url, subprotocols=SUBPROTOCOLS, open_timeout=60) as ws:
            assert ws.subprotocol in SUBPROTOCOLS
            info = recv_json(ws, "serverInfo")
            assert info["capabilities"] == []  # no clientPublish, services, parameters, time or playback
            channels: dict[str, dict] = {}
            while not {T.GPS_FIX, T.TF_STATIC} <= set(channels):
                for ch in recv_json(ws, "advertise")["channels"]:
                    channels[ch["topic"]] = ch
            fix = channels[T.GPS_FIX]
            assert fix["encoding"] == "json" and fix["schemaName"] == "foxglove.LocationFix"
            assert fix["schemaEncoding"] == "jsonschema" and json.loads(fix["schema"]) == T.SCHEMAS[fix["schemaName"]]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": fix["id"]}, {"id": 2, "channelId": channels[T.TF_STATIC]["id"]}]}))
            # try to publish to the vessel: the server refuses (it never advertised clientPublish)
            ws.send(json.dumps({"op": "advertise", "channels": [
                {"id": 9, "topic": T.MOTORS_COMMAND, "encoding": "json", "schemaName": T.MOTOR_COMMAND}]}))
            ws.send(b"\x01" + struct.pack("<I", 9) + b'{"commands":[1000,1000,1000,1000,1000,1000]}')
            got: dict[int, list] = {1: [], 2: []}
            refusals = []
            while len(got[1]) < 5 or not got[2] or not refusals:
                msg = ws.recv(timeout=60)
                if isinstance(msg, bytes):
                    assert msg[0] == 0x01  # message data: subscription id, log time, payload
                    sub, log_time = struct.unpack_from("<IQ", msg, 1)
                    got[sub].append((log_time, json.loads(msg[13:])))
                else:
                    d = json.loads(msg)
                    if d.get("op") == "status" and d.get("level") == 2 and "clientPublish" in d.get("message", ""):
                        refusals.append(d)
        for _, m in got[1]:
            assert {"latitude", "longitude", "position_covariance"} <= set(m)
        # the transform tree was written before the viewer came: it is sent again on subscribing
        assert {t["child_frame_id"] for t in got[2][0][1]["transforms"]} >= {"ned", "gps"}
        code, output = run.wait()
        assert code == 0, output
        # and nothing a viewer sent reached the vessel: the commands are all the run's own
        rec = open_recording(next(tmp_path.glob("*.mcap")))
        assert all(m.get("sequence") is not None for _, _, m in rec.messages([T.MOTORS_COMMAND]))
        assert max(abs(c) for _, _, m in rec.messages([T.MOTORS_COMMAND]) for c in m["commands"]) < 1000
    finally:
        if run.proc.poll() is None:
            run.proc.kill()


def test_a_viewer_that_stops_reading_changes_nothing(tmp_path, mock_run):
    """The session's mock run (lockstep, full speed, a controller lost half-way) again with a viewer subscribed
    to every channel that never reads: the same commands, nothing dropped from the recording."""
    run = LiveRun([*MOCK_RUN_ARGS, "--log-dir", str(tmp_path)])
    try:
        with connect(run.url, subprotocols=SUBPROTOCOLS, open_timeout=60, max_queue=1) as ws:
            recv_json(ws, "serverInfo")
            subscribed: list[str] = []
            # every channel, as they are advertised, until the loop's own are among them; then stop reading
            while not {T.GPS_FIX, T.MOTORS_COMMAND, T.LOOP_INPUTS, T.SCENE_VESSEL} <= set(subscribed):
                chans = recv_json(ws, "advertise")["channels"]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": len(subscribed) + i, "channelId": c["id"]} for i, c in enumerate(chans)]}))
                subscribed += [c["topic"] for c in chans]
            code, output = run.wait()
        assert code == 0, output
    finally:
        if run.proc.poll() is None:
            run.proc.kill()
    live = open_recording(next(tmp_path.glob("*.mcap")))
    alone = open_recording(mock_run)

    def commands(rec):
        return [(m["t"], m["commands"]) for _, _, m in rec.messages([T.MOTORS_COMMAND])]

    assert commands(live) == commands(alone)
    summary = next(m for _, _, m in live.messages([T.RUN_SUMMARY]))
    assert summary["recorder"]["dropped"] == 0 and summary["recorder"]["late"] == 0


@pytest.mark.parametrize("text, host, port", [("8765", "127.0.0.1", 8765), ("localhost:0", "localhost", 0),
                                              ("0.0.0.0:9000", "0.0.0.0", 9000), ("[::1]:8765", "::1", 8765)])
def test_addresses(text, host, port):
    a = parse_address(text)
    assert (a.host, a.port) == (host, port)


@pytest.mark.parametrize("text", ["", "x", ":8765", "host:99999", "::1:8765", "[::1]8765", "host:-1"])
def test_bad_addresses_name_the_problem(text):
    with pytest.raises(InputError, match="--live"):
        parse_address(text)


def test_loopback():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.10")


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "asvops", *args], capture_output=True, text=True, timeout=120)


def test_a_public_address_needs_live_public(tmp_path):
    r = run_cli("run", "mission", "tank-setpoint", "--mock", "--live", "0.0.0.0:0", "--log-dir", str(tmp_path))
    assert r.returncode == 2 and "--live-public" in r.stderr and "Traceback" not in r.stderr
    assert not list(tmp_path.glob("*.mcap"))
    r = run_cli("run", "mission", "tank-setpoint", "--mock", "--live-public", "--log-dir", str(tmp_path))
    assert r.returncode == 2 and "--live" in r.stderr


def test_a_port_in_use_is_refused_before_the_run(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = run_cli("run", "mission", "tank-setpoint", "--mock", "--live", str(port), "--log-dir", str(tmp_path))
    assert r.returncode == 2 and f"127.0.0.1:{port}" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not list(tmp_path.glob("*.mcap"))


def test_without_live_nothing_listens():
    """No --live, no server: the SDK is not even imported by a run's modules."""
    code = ("import sys, asvops.cli.run, asvops.runtime.loop, asvops.recording.writer; "
            "print('foxglove' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == "False", r.stderr


def test_closing_does_not_wait_for_a_viewer_that_stopped_reading():
    # the SDK's own stop waits for every connection to close; a viewer that reads nothing more (its socket's
    # buffers full) held a finished run for most of a minute
    import time

    from asvops.recording.live import LiveView

    view = LiveView(parse_address("127.0.0.1:0"))
    payload = json.dumps({"text": "x" * 60_000}).encode()
    with connect(view.url, subprotocols=SUBPROTOCOLS, open_timeout=60, max_queue=1, close_timeout=1) as ws:
        recv_json(ws, "serverInfo")
        view.publish(T.EVENTS, 1, payload)
        ch = next(c for c in recv_json(ws, "advertise")["channels"] if c["topic"] == T.EVENTS)
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": ch["id"]}]}))
        for i in range(2000):  # far more than the sockets hold (120 MB): the viewer reads none of it
            view.publish(T.EVENTS, 2 + i, payload)
        started = time.monotonic()
        view.close()  # the SDK's stop alone took 40 s here
        waited = time.monotonic() - started
    assert waited < 20.0, f"close() waited {waited:.0f} s for the viewer"

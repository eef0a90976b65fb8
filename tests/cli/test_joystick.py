"""Joystick mode in a real terminal (a pty, as tmux gives one) against the mock vessel: ``w`` held for a few
seconds moves the vessel north, ``h`` keeps station there within the tolerance for 30 s, ``x`` exits 0 with zero
thrust last. The keys go in as a person types them; the time waited is the run's own (read off the dashboard)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading

import numpy as np

from _helpers import wait_until
from asvops.profiles import load_mission
from asvops.recording import topics as T
from asvops.recording.reader import open_recording

_T = re.compile(rb"t = +([0-9.]+) s")


class Terminal:
    """A child on a pty, its screen collected by a thread (a pty nobody reads would block the child)."""

    def __init__(self, cmd: list[str], cwd) -> None:
        master, slave = os.openpty()
        self.master = master
        self.proc = subprocess.Popen(cmd, stdin=slave, stdout=slave, stderr=slave, cwd=cwd, close_fds=True,
                                     start_new_session=True, env={**os.environ, "COLUMNS": "120", "LINES": "50"})
        os.close(slave)
        self.screen = bytearray()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self.master, 4096)
            except OSError:
                return
            if not data:
                return
            self.screen += data

    def type(self, keys: str) -> None:
        os.write(self.master, keys.encode())

    def run_time(self) -> float:
        """The run's time on the dashboard's last title line."""
        found = _T.findall(bytes(self.screen))
        return float(found[-1]) if found else -1.0

    def wait_run_time(self, t: float, timeout: float = 120) -> None:
        wait_until(lambda: self.run_time() >= t, timeout=timeout,
                   message=lambda: f"run time {t} s (now {self.run_time()}); screen: {bytes(self.screen[-800:])!r}")


def test_joystick_drives_north_keeps_station_and_stops_with_zero_thrust(tmp_path):
    # a 0.1 m GPS (an RTK-class receiver): with the open-water profile's 1 m at 1 Hz, station keeping on the
    # constant-velocity estimate wanders by ±4 m, more than the 3 m tolerance (the model-aided observer's task)
    term = Terminal([sys.executable, "-m", "asvops", "run", "joystick", "--mock", "--speed", "4", "--log-dir",
                     str(tmp_path), "--mock-arg=--utc0=2026-06-01T12:00:00Z", "--mock-arg=--gps-noise=0.1"], tmp_path)
    try:
        wait_until(lambda: b"JOYSTICK" in term.screen, timeout=120, message=lambda: bytes(term.screen[-2000:]))
        t0 = term.run_time()
        term.type("wwwww")  # surge: five steps of τ̄_net / 10
        term.wait_run_time(t0 + 6.0)
        term.type("h")
        t_hold = term.run_time()
        term.wait_run_time(t_hold + 46.0)
        term.type("x")
        code = term.proc.wait(timeout=120)
    finally:
        if term.proc.poll() is None:
            term.proc.kill()
    assert code == 0, bytes(term.screen[-3000:]).decode(errors="replace")

    (path,) = tmp_path.glob("*-joystick.mcap")
    rec = open_recording(path)
    assert rec.complete
    manual = {m["t"]: m["manual"] for _, _, m in rec.messages([T.LOOP_INPUTS]) if "manual" in m}
    pushed = sorted(t for t, d in manual.items() if d[0] > 0)
    assert pushed and all(d[1] == 0 and d[2] == 0 for d in manual.values())
    truth = {m["t"]: np.array(m["p"]) for _, _, m in rec.messages([T.MOCK_TRUTH])}
    times = np.array(sorted(truth))
    at = lambda t: truth[times[np.argmin(np.abs(times - t))]]  # noqa: E731
    moved = at(pushed[-1])[:2] - at(pushed[0])[:2]
    assert moved[0] > 1.0 and abs(moved[1]) < 0.5 * moved[0], moved  # north, not sideways

    (keep,) = [m for _, _, m in rec.messages([T.RUN_PLAN]) if m.get("station_keeping")]
    tolerance = load_mission("mill-creek").tolerance_m
    # the hold is where the estimate put the vessel when h was pressed; moving at about 1 m/s then, it brakes
    # and comes back: from 10 s on it stays there, truth and estimate, for 30 s
    settled = keep["t_start"] + 10.0
    held = times[(times >= settled) & (times <= settled + 30.0)]
    assert held[-1] - held[0] > 29.0
    here = np.array(keep["start_pose"][:2])
    drift = max(float(np.hypot(*(at(t)[:2] - here))) for t in held)
    assert drift < tolerance, f"the vessel was {drift:.2f} m from the held position (tolerance {tolerance} m)"
    tracking = [m for _, _, m in rec.messages([T.CONTROL_TRACKING]) if settled <= m["t"] <= settled + 30.0]
    assert tracking and all(np.hypot(*m["e_p"][:2]) < tolerance for m in tracking)

    commands = [m for _, _, m in rec.messages([T.MOTORS_COMMAND])]
    assert np.all(np.array(commands[-1]["tau_N"]) == 0)
    events = [m["message"] for _, _, m in rec.messages([T.EVENTS])]
    assert "stopped by the operator" in events and events[-1] == "run ended: stopped by the operator"

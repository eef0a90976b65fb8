"""An emulated RoboteQ AX3500 (the controller side of the protocol in PROTOCOLS.md), and a pty runner.

:class:`AX3500Emulator` is a pure state machine: ``boot(now)``, ``feed(data, now) -> reply bytes`` and
``tick(now) -> bytes`` (the watchdog's ``W``). Nothing in it reads a clock or a port. Byte for byte:

- RS232 mode: every received character is echoed at once; on CR the line is judged: ``!A``/``!a``/``!B``/``!b``
  + two hex digits 00-7F → applied, ``+\\r``; ``?v``/``?a``/``?e``/``?m`` → two values, ``HH\\r`` each; a bare CR
  → echo only; anything else → ``-\\r``.
- R/C (or analog) mode: nothing is echoed; ten consecutive CRs switch to RS232 mode and print ``OK\\r``, which
  also arms the serial watchdog. Booting in RS232 mode prints ``OK\\r``.
- Watchdog: with no character received for more than ``watchdog_s`` both motors go to zero and ``W`` is sent,
  then once every ``watchdog_s`` until a character arrives.

Fault hooks (:class:`AX3500Faults`, mutable while running): ``silent`` (a dead serial line: no echo, nothing
processed, and the watchdog stops the motors 1 s after the last character, without a ``W`` anyone hears), ``reject_all`` (echo, then ``-`` to everything), ``reject_next`` / ``corrupt_echo_next`` (the next N
commands are answered ``-`` / have their echoed CR corrupted on the way back, though the controller
applies them and answers ``+``).

:class:`PtyRunner` serves any such emulator on a pty master in a thread (``path`` is what a driver opens).
"""

from __future__ import annotations

import errno
import os
import select
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

from mock_devices.ptys import Pty, open_pty

FULL_SCALE = 127
_HEX = b"0123456789ABCDEFabcdef"


@dataclass
class AX3500Faults:
    silent: bool = False
    reject_all: bool = False
    reject_next: int = 0
    corrupt_echo_next: int = 0


@dataclass
class AX3500Emulator:
    """One emulated AX3500. ``boot_mode``: ``"serial"`` (RS232 mode at power-up) or ``"rc"``.

    ``applied(ch)`` is the power the motor gets, signed fraction −1..1 (negative: lower-case letter, the
    controller's reverse; which way that pushes is the vessel's wiring). Amps follow the applied power
    (``full_amps`` at 100 %), the battery sags by ``battery_ohms`` per amp.
    """

    boot_mode: str = "serial"
    watchdog_s: float = 1.0
    battery_volts: float = 24.0
    battery_ohms: float = 0.01
    full_amps: float = 40.0
    faults: AX3500Faults = field(default_factory=AX3500Faults)

    def __post_init__(self) -> None:
        if self.boot_mode not in ("serial", "rc"):
            raise ValueError(f"boot_mode: expected 'serial' or 'rc', got {self.boot_mode!r}")
        self.serial_mode = False
        self.watchdog_armed = False
        self.power = {"A": 0, "B": 0}       # signed counts −127..127
        self.received = bytearray()         # bytes that reached the controller (faults included; latest 64 KiB)
        self.lines: deque[bytes] = deque(maxlen=4096)   # complete lines received in RS232 mode, CR included
        self.watchdog_trips = 0             # 'W' characters sent
        self._line = bytearray()
        self._crs = 0
        self._last_rx = 0.0
        self._next_w: float | None = None
        self._booted = False

    # ---- what the mock vessel reads ----------------------------------------------------------------------

    def applied(self, channel: str) -> float:
        return self.power[channel] / FULL_SCALE

    def amps(self, channel: str) -> float:
        return self.full_amps * abs(self.applied(channel)) ** 1.5

    # ---- the state machine -------------------------------------------------------------------------------

    def boot(self, now: float) -> bytes:
        self._booted = True
        self._last_rx = now
        self.power = {"A": 0, "B": 0}
        if self.boot_mode == "serial":
            self.serial_mode = True
            self.watchdog_armed = True
            self._next_w = None
            return b"OK\r"
        self.serial_mode = False
        self.watchdog_armed = False
        return b""

    def feed(self, data: bytes, now: float) -> bytes:
        if not self._booted:
            self.boot(now)
        _append_capped(self.received, data)
        if self.faults.silent or not data:
            return b""
        self._last_rx = now
        self._next_w = None
        out = bytearray()
        for b in data:
            if not self.serial_mode:
                self._crs = self._crs + 1 if b == 0x0D else 0
                if self._crs >= 10:
                    self._crs = 0
                    self.serial_mode = self.watchdog_armed = True
                    out += b"OK\r"
                continue
            self._line.append(b)
            if b != 0x0D:
                if len(self._line) > 32:  # runaway line: drop it
                    self._line.clear()
                    out += b"-\r"
                    continue
                out.append(b)
                continue
            line = bytes(self._line)
            self._line.clear()
            self.lines.append(line)
            reply = self._execute(line[:-1])
            if reply == b"+\r" and self.faults.corrupt_echo_next > 0:
                self.faults.corrupt_echo_next -= 1
                out += b"#"  # the echo of the CR arrives garbled; the command was applied all the same
            else:
                out += b"\r"
            out += reply
        return bytes(out)

    def _execute(self, cmd: bytes) -> bytes:
        if not cmd:
            return b""
        if self.faults.reject_all:
            return b"-\r"
        if len(cmd) == 4 and cmd[0:1] == b"!" and cmd[1:2] in (b"A", b"a", b"B", b"b") \
                and all(c in _HEX for c in cmd[2:]):
            if self.faults.reject_next > 0:
                self.faults.reject_next -= 1
                return b"-\r"
            value = int(cmd[2:].decode("ascii"), 16)
            if value > FULL_SCALE:
                return b"-\r"
            letter = chr(cmd[1])
            self.power[letter.upper()] = -value if letter.islower() else value
            return b"+\r"
        if len(cmd) == 2 and cmd[0:1] == b"?":
            q = chr(cmd[1]).lower()
            if self.faults.reject_next > 0:
                self.faults.reject_next -= 1
                return b"-\r"
            if q == "v":
                vals = [self.power["A"] & 0xFF, self.power["B"] & 0xFF]
            elif q == "a":
                vals = [round(self.amps("A")), round(self.amps("B"))]
            elif q == "e":
                sag = self.battery_ohms * (self.amps("A") + self.amps("B"))
                vals = [round((self.battery_volts - sag) * 256 / 55.0), round(12.0 * 256 / 28.5)]
            elif q == "m":
                vals = [0x80, 0x80]
            else:
                return b"-\r"
            return b"".join(f"{min(max(v, 0), 255):02X}\r".encode("ascii") for v in vals)
        return b"-\r"

    def tick(self, now: float) -> bytes:
        if not self._booted:
            self.boot(now)
        if self.faults.silent:
            # its serial line is dead both ways: nothing arrives, so its watchdog stops the motors, unheard
            if self.serial_mode and self.watchdog_armed and now - self._last_rx > self.watchdog_s:
                self.power = {"A": 0, "B": 0}
            return b""
        if not (self.serial_mode and self.watchdog_armed):
            return b""
        if self._next_w is None:
            if now - self._last_rx <= self.watchdog_s:
                return b""
            self._next_w = now
        if now < self._next_w:
            return b""
        self.power = {"A": 0, "B": 0}
        self._next_w = now + self.watchdog_s
        self.watchdog_trips += 1
        return b"W"


def _append_capped(log: bytearray, data: bytes, cap: int = 1 << 16) -> None:
    log += data
    if len(log) > 2 * cap:
        del log[:-cap]


class Emulator(Protocol):
    def boot(self, now: float) -> bytes: ...
    def feed(self, data: bytes, now: float) -> bytes: ...
    def tick(self, now: float) -> bytes: ...


class PtyRunner:
    """Serve one emulator on a pty in a daemon thread: bytes from the master go to ``feed``, replies and
    ``tick`` output go back. ``tx``/``rx`` log every byte. Writes never block: if nobody reads the other end
    and the pty fills up, bytes are dropped (as a UART would overrun)."""

    def __init__(self, emulator: Emulator, *, tick_period: float = 0.005, pty: Pty | None = None) -> None:
        self.emulator = emulator
        self.tick_period = tick_period
        self.pty = pty or open_pty()
        self.path = self.pty.path
        self.lock = threading.Lock()
        self.rx = bytearray()
        self.tx = bytearray()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        os.set_blocking(self.pty.master, False)

    def start(self) -> PtyRunner:
        with self.lock:
            self._write(self.emulator.boot(time.monotonic()))
        self._thread = threading.Thread(target=self._run, name=f"pty-{type(self.emulator).__name__}", daemon=True)
        self._thread.start()
        return self

    def _write(self, data: bytes) -> None:
        if not data:
            return
        _append_capped(self.tx, data)
        try:
            os.write(self.pty.master, data)
        except OSError as e:
            if e.errno not in (errno.EAGAIN, errno.EIO):
                raise

    def _run(self) -> None:
        fd = self.pty.master
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([fd], [], [], self.tick_period)
            except (OSError, ValueError):
                return
            data = b""
            if ready:
                try:
                    data = os.read(fd, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:
                    return
            with self.lock:
                now = time.monotonic()
                if data:
                    _append_capped(self.rx, data)
                    self._write(self.emulator.feed(data, now))
                self._write(self.emulator.tick(now))

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None

    def close(self) -> None:
        self.stop()
        self.pty.close()

    def __enter__(self) -> PtyRunner:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve(emulator: Emulator, **kw: object) -> PtyRunner:
    """A started :class:`PtyRunner` for ``emulator``."""
    return PtyRunner(emulator, **kw).start()

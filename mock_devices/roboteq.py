"""An emulated RoboteQ AX3500: the controller side of the protocol in PROTOCOLS.md.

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
processed, and the watchdog stops the motors 1 s after the last character, without a ``W`` anyone hears),
``reject_all`` (echo, then ``-`` to everything), ``reject_next`` / ``corrupt_echo_next`` (the next N
commands are answered ``-`` / have their echoed CR corrupted on the way back, though the controller
applies them and answers ``+``).

The protocol's numbers (channel and query letters, watchdog time, the ten CRs, the volts formulas; the full scale
127, which the thrust maps share) are the driver's, :mod:`asvops.devices.roboteq` and
:mod:`asvops.devices.thrust_map`, so the two sides cannot drift apart. Serve it on a pty with
:class:`mock_devices.ptys.PtyServer` (``path`` is what a driver opens).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from asvops.devices.roboteq import (CHANNELS, INTERNAL_VOLTS_FULL_SCALE, MAIN_VOLTS_FULL_SCALE, QUERIES,
                                    SERIAL_MODE_CRS, WATCHDOG_S)
from asvops.devices.thrust_map import AX3500_FULL_SCALE
from mock_devices.ptys import append_capped

_HEX = b"0123456789ABCDEFabcdef"
_LETTERS = tuple(c.encode("ascii") for ch in CHANNELS for c in (ch, ch.lower()))  # upper: forward, lower: reverse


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
    watchdog_s: float = WATCHDOG_S
    battery_volts: float = 24.0
    battery_ohms: float = 0.01
    full_amps: float = 40.0
    faults: AX3500Faults = field(default_factory=AX3500Faults)

    def __post_init__(self) -> None:
        if self.boot_mode not in ("serial", "rc"):
            raise ValueError(f"boot_mode: expected 'serial' or 'rc', got {self.boot_mode!r}")
        self.serial_mode = False
        self.watchdog_armed = False
        self.power = dict.fromkeys(CHANNELS, 0)  # signed counts −127..127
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
        return self.power[channel] / AX3500_FULL_SCALE

    def amps(self, channel: str) -> float:
        return self.full_amps * abs(self.applied(channel)) ** 1.5

    # ---- the state machine -------------------------------------------------------------------------------

    def boot(self, now: float) -> bytes:
        self._booted = True
        self._last_rx = now
        self.power = dict.fromkeys(CHANNELS, 0)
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
        append_capped(self.received, data)
        if self.faults.silent or not data:
            return b""
        self._last_rx = now
        self._next_w = None
        out = bytearray()
        for b in data:
            if not self.serial_mode:
                self._crs = self._crs + 1 if b == 0x0D else 0
                if self._crs >= SERIAL_MODE_CRS:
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
        if len(cmd) == 4 and cmd[0:1] == b"!" and cmd[1:2] in _LETTERS \
                and all(c in _HEX for c in cmd[2:]):
            if self.faults.reject_next > 0:
                self.faults.reject_next -= 1
                return b"-\r"
            value = int(cmd[2:].decode("ascii"), 16)
            if value > AX3500_FULL_SCALE:
                return b"-\r"
            letter = chr(cmd[1])
            self.power[letter.upper()] = -value if letter.islower() else value
            return b"+\r"
        if len(cmd) == 2 and cmd[0:1] == b"?":
            q = chr(cmd[1]).lower()
            if self.faults.reject_next > 0:
                self.faults.reject_next -= 1
                return b"-\r"
            if q not in QUERIES:
                return b"-\r"
            if q == "v":
                vals = [self.power["A"] & 0xFF, self.power["B"] & 0xFF]
            elif q == "a":
                vals = [round(self.amps("A")), round(self.amps("B"))]
            elif q == "e":
                sag = self.battery_ohms * (self.amps("A") + self.amps("B"))
                vals = [round((self.battery_volts - sag) * 256 / MAIN_VOLTS_FULL_SCALE),
                        round(12.0 * 256 / INTERNAL_VOLTS_FULL_SCALE)]
            else:  # "m"
                vals = [0x80, 0x80]
            return b"".join(f"{min(max(v, 0), 255):02X}\r".encode("ascii") for v in vals)
        return b"-\r"

    def tick(self, now: float) -> bytes:
        if not self._booted:
            self.boot(now)
        if self.faults.silent:
            # its serial line is dead both ways: nothing arrives, so its watchdog stops the motors, unheard
            if self.serial_mode and self.watchdog_armed and now - self._last_rx > self.watchdog_s:
                self.power = dict.fromkeys(CHANNELS, 0)
            return b""
        if not (self.serial_mode and self.watchdog_armed):
            return b""
        if self._next_w is None:
            if now - self._last_rx <= self.watchdog_s:
                return b""
            self._next_w = now
        if now < self._next_w:
            return b""
        self.power = dict.fromkeys(CHANNELS, 0)
        self._next_w = now + self.watchdog_s
        self.watchdog_trips += 1
        return b"W"

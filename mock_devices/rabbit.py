"""An emulated Rabbit 3000 thruster hub (the firmware side of the asvops hub protocol in PROTOCOLS.md).

:class:`RabbitHubEmulator` is a pure state machine, ``boot(now)``, ``feed(data, now) -> bytes``,
``tick(now) -> bytes``; serve it on a pty with :class:`mock_devices.ptys.PtyServer`. The protocol's numbers
(sequence modulus, longest line, watchdog time, per-mille full scale) and the checksum are the driver's
(:mod:`asvops.devices.rabbit`, :mod:`asvops.devices.thrust_map`, :mod:`asvops.devices.nmea`). Byte for byte:

- input is split into sentences at CR or LF (empty ones ignored); a ``$`` starts a new sentence, so a cut-off
  sentence glued to the next costs only itself; lines over 256 bytes are dropped;
- ``$PASVT,<seq>,<c1>,…,<cN>*HH``: a bad or missing checksum → ``$PASVA,<seq>,ERR,CHECKSUM``; a seq that is not
  0..9999 → ``ERR,SYNTAX``; not N commands → ``ERR,COUNT``; a command that is not an integer 0..1000 →
  ``ERR,RANGE``; else the commands go out to the N motors and ``$PASVA,<seq>,OK``. ``<seq>`` is echoed when it
  reads as a number, else left empty. Other sentences are ignored;
- every ``status_period`` s: ``$PASVS,<battery volts, one decimal>,<fault bits, decimal>``;
- watchdog (armed by the first valid frame): no valid ``$PASVT`` for ``watchdog_s`` → motors to zero and one
  ``$PASVA,<last seq>,WDT`` (again only after frames resume and stop again).

A motor whose fault bit is set has a controller that does not answer the hub: it gets no command
(``applied`` 0). Fault hooks: ``fault_bits`` (settable), ``corrupt_checksum_next`` / ``corrupt_checksums`` (wrong
``*HH`` on the next N / every outgoing sentence), ``silent`` (answers nothing, applies nothing).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from asvops.devices.nmea import checksum
from asvops.devices.rabbit import MAX_LINE, SEQ_MODULO, WATCHDOG_S
from asvops.devices.thrust_map import PERMILLE_FULL_SCALE


@dataclass
class HubFaults:
    fault_bits: int = 0
    corrupt_checksum_next: int = 0
    corrupt_checksums: bool = False
    silent: bool = False


@dataclass
class RabbitHubEmulator:
    """The hub with ``n_motors`` motors. ``applied(i)`` is motor i's power, fraction 0..1 (forward only)."""

    n_motors: int = 6
    watchdog_s: float = WATCHDOG_S
    status_period: float = 1.0
    battery_volts: float = 24.0
    faults: HubFaults = field(default_factory=HubFaults)

    def __post_init__(self) -> None:
        self.commands = [0] * self.n_motors      # per-mille, as last commanded (before faults)
        self.frames: deque[bytes] = deque(maxlen=4096)   # complete sentences received (the latest 4096)
        self.sent: deque[bytes] = deque(maxlen=4096)     # sentences sent (the latest 4096)
        self.last_seq: int | None = None
        self.watchdog_trips = 0
        self._buf = bytearray()
        self._last_valid: float | None = None
        self._tripped = False
        self._next_status: float | None = None

    # ---- what the mock vessel reads ----------------------------------------------------------------------

    def applied(self, motor: int) -> float:
        if self.faults.fault_bits >> motor & 1:
            return 0.0
        return self.commands[motor] / PERMILLE_FULL_SCALE

    @property
    def applied_permille(self) -> tuple[int, ...]:
        return tuple(round(self.applied(i) * PERMILLE_FULL_SCALE) for i in range(self.n_motors))

    # ---- the state machine -------------------------------------------------------------------------------

    def boot(self, now: float) -> bytes:
        self._next_status = now + self.status_period
        return b""

    def _sentence(self, body: str) -> bytes:
        cs = checksum(body)
        if self.faults.corrupt_checksums or self.faults.corrupt_checksum_next > 0:
            if self.faults.corrupt_checksum_next > 0:
                self.faults.corrupt_checksum_next -= 1
            cs = f"{int(cs, 16) ^ 0x5A:02X}"
        out = f"${body}*{cs}\r\n".encode("ascii")
        self.sent.append(out)
        return out

    def feed(self, data: bytes, now: float) -> bytes:
        if self._next_status is None:
            self.boot(now)
        if self.faults.silent:
            return b""
        out = bytearray()
        for b in data:
            if b in (0x0D, 0x0A):
                if self._buf:
                    out += self._handle(bytes(self._buf), now)
                    self._buf.clear()
                continue
            if b == 0x24:  # '$' starts a sentence
                self._buf.clear()
            if len(self._buf) >= MAX_LINE:
                continue  # keep dropping until the line ends; a '$' restarts
            self._buf.append(b)
        if len(self._buf) >= MAX_LINE:
            self._buf.clear()
        return bytes(out)

    def _handle(self, sentence: bytes, now: float) -> bytes:
        if not sentence.startswith(b"$"):
            return b""
        self.frames.append(sentence)
        try:
            text = sentence.decode("ascii")
        except UnicodeDecodeError:
            return b""
        star = text.rfind("*")
        body = text[1:star] if star >= 0 else text[1:]
        fields = body.split(",")
        if fields[0] != "PASVT":
            return b""
        seq_text = fields[1] if len(fields) > 1 else ""
        seq_ok = seq_text.isascii() and seq_text.isdigit() and int(seq_text) < SEQ_MODULO
        seq_echo = str(int(seq_text)) if seq_text.isascii() and seq_text.isdigit() and len(seq_text) <= 5 else ""
        if star < 0 or len(text) - star != 3 or text[star + 1:].upper() != checksum(body):
            return self._sentence(f"PASVA,{seq_echo},ERR,CHECKSUM")
        if not seq_ok:
            return self._sentence(f"PASVA,{seq_echo},ERR,SYNTAX")
        values = fields[2:]
        if len(values) != self.n_motors:
            return self._sentence(f"PASVA,{seq_echo},ERR,COUNT")
        if not all(v.isascii() and v.isdigit() and int(v) <= PERMILLE_FULL_SCALE for v in values):
            return self._sentence(f"PASVA,{seq_echo},ERR,RANGE")
        self.commands = [int(v) for v in values]
        self.last_seq = int(seq_text)
        self._last_valid = now
        self._tripped = False
        return self._sentence(f"PASVA,{self.last_seq},OK")

    def tick(self, now: float) -> bytes:
        if self._next_status is None:
            self.boot(now)
        if self.faults.silent:
            return b""
        out = bytearray()
        if self._last_valid is not None and not self._tripped and now - self._last_valid > self.watchdog_s:
            self._tripped = True
            self.watchdog_trips += 1
            self.commands = [0] * self.n_motors
            out += self._sentence(f"PASVA,{self.last_seq},WDT")
        if now >= self._next_status:
            # skip missed periods rather than bursting (e.g. after a stall)
            while self._next_status <= now:
                self._next_status += self.status_period
            out += self._sentence(f"PASVS,{self.battery_volts:.1f},{self.faults.fault_bits}")
        return bytes(out)


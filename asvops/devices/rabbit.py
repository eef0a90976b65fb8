"""The Rabbit 3000 thruster hub: all N commands in one NMEA-framed sentence per control cycle.

Protocol (asvops's own, PROTOCOLS.md), every sentence ``$…*HH`` CR LF with the NMEA XOR checksum:

- host → hub, once per cycle: ``$PASVT,<seq>,<c1>,…,<cN>``, ``seq`` 0..9999 wrapping, ``ci`` per-mille 0..1000;
- hub → host, per frame: ``$PASVA,<seq>,OK`` or ``$PASVA,<seq>,ERR,<reason>`` (the emulator's reasons:
  ``CHECKSUM``, ``COUNT``, ``RANGE``, ``SYNTAX``; the seq field is empty when it could not be read);
- hub → host, once a second: ``$PASVS,<battery_volts>,<fault_bits>`` (decimal; bit i set: thruster i's
  controller is not answering);
- hub watchdog: no valid ``$PASVT`` for 1.0 s → all motors to zero and ``$PASVA,<last seq>,WDT``.

Threads and timing: :class:`RabbitHub` writes a frame from the caller's thread (:meth:`~RabbitHub.send`, one
short write that the kernel buffers; bounded by ``write_timeout``) and reads everything the hub says in one
reader thread, which matches acknowledgements to frames by sequence number and decodes status. The loop calls
:meth:`~RabbitHub.send` (or :meth:`~RabbitHub.send_thrust`) once per cycle and reads :attr:`~RabbitHub.status`
and :meth:`~RabbitHub.events`; neither ever waits on the hub.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections import OrderedDict, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import serial

from asvops.clock import MONOTONIC, Clock
from asvops.devices.nmea import checksum, frame
from asvops.devices.thrust_map import PERMILLE_FULL_SCALE, ThrustMap
from asvops.devices.port import open_url, read_some
from asvops.errors import DeviceError, InputError, ShapeError

log = logging.getLogger(__name__)

# The protocol (the emulator, mock_devices.rabbit, speaks it from these same definitions; the per-mille full
# scale is thrust_map.PERMILLE_FULL_SCALE).
#: ``seq`` counts 0..SEQ_MODULO - 1 and wraps.
SEQ_MODULO = 10000
#: Longest line either side keeps, in bytes: anything longer is dropped whole.
MAX_LINE = 256
#: No valid ``$PASVT`` for longer than this: the hub stops every motor and reports ``WDT``.
WATCHDOG_S = 1.0


def command_frame(seq: int, permille: Sequence[int]) -> bytes:
    """``$PASVT,<seq>,<c1>,…*HH\\r\\n``."""
    if not 0 <= seq < SEQ_MODULO:
        raise InputError(f"seq: expected 0..{SEQ_MODULO - 1}, got {seq!r}")
    for i, c in enumerate(permille):
        if not 0 <= int(c) <= PERMILLE_FULL_SCALE:
            raise InputError(f"permille[{i}]: expected 0..{PERMILLE_FULL_SCALE}, got {c!r}")
    return frame(",".join(["PASVT", str(seq), *(str(int(c)) for c in permille)]))


def _split(line: bytes) -> list[str]:
    """Fields of one ``$…*HH`` sentence (CR/LF stripped, checksum verified); :class:`DeviceError` if not."""
    text = line.strip(b"\r\n")
    if not text.startswith(b"$"):
        raise DeviceError(f"hub sentence does not start with '$': {line[:80]!r}")
    star = text.rfind(b"*")
    if star < 0 or len(text) - star != 3:
        raise DeviceError(f"hub sentence without a '*HH' checksum: {line[:80]!r}")
    body, given = text[1:star], text[star + 1:]
    try:
        body_text, given_text = body.decode("ascii"), given.decode("ascii")
    except UnicodeDecodeError:
        raise DeviceError(f"hub sentence is not ASCII: {line[:80]!r}") from None
    if given_text.upper() != checksum(body):
        raise DeviceError(f"hub sentence checksum {given_text!r}, computed {checksum(body)!r}: {line[:80]!r}")
    return body_text.split(",")


@dataclass(frozen=True)
class Ack:
    """``$PASVA``: ``result`` is ``OK``, ``ERR`` or ``WDT``; ``seq`` None when the hub left it empty."""

    seq: int | None
    result: str
    reason: str = ""


@dataclass(frozen=True)
class HubReport:
    """``$PASVS``: battery volts and the motor fault bits."""

    battery_volts: float
    fault_bits: int


def parse_line(line: bytes) -> Ack | HubReport | None:
    """Decode one line from the hub. None for an empty line or a valid sentence that is not ours; raises
    :class:`DeviceError` (and nothing else) for anything malformed."""
    if not line.strip(b"\r\n\x00 "):
        return None
    fields = _split(line.strip(b"\x00 "))
    kind = fields[0]
    if kind == "PASVA":
        if len(fields) < 3:
            raise DeviceError(f"$PASVA with {len(fields) - 1} fields: {line[:80]!r}")
        seq = _seq(fields[1], line)
        result = fields[2]
        if result == "OK" and len(fields) == 3:
            return Ack(seq, "OK")
        if result == "WDT" and len(fields) == 3:
            return Ack(seq, "WDT")
        if result == "ERR":
            return Ack(seq, "ERR", ",".join(fields[3:]))
        raise DeviceError(f"$PASVA with unknown result {','.join(fields[2:])!r}: {line[:80]!r}")
    if kind == "PASVS":
        if len(fields) != 3:
            raise DeviceError(f"$PASVS with {len(fields) - 1} fields, expected 2: {line[:80]!r}")
        try:
            volts = float(fields[1])
        except ValueError:
            raise DeviceError(f"$PASVS battery volts {fields[1]!r} is not a number") from None
        if not math.isfinite(volts):
            raise DeviceError(f"$PASVS battery volts {fields[1]!r} is not finite")
        if not fields[2].isdigit() or not fields[2].isascii():
            raise DeviceError(f"$PASVS fault bits {fields[2]!r}: expected a decimal integer >= 0")
        return HubReport(volts, int(fields[2]))
    return None


def _seq(text: str, line: bytes) -> int | None:
    if text == "":
        return None
    if not (text.isascii() and text.isdigit()) or int(text) >= SEQ_MODULO:
        raise DeviceError(f"hub sequence number {text!r}: expected 0..{SEQ_MODULO - 1}: {line[:80]!r}")
    return int(text)


@dataclass(frozen=True)
class HubStatus:
    """A snapshot of the hub link, cheap to read from the loop."""

    port: str
    sent: int                      # frames written
    acked: int                     # OK acknowledgements matched to a frame
    errors: int                    # ERR replies
    last_error: str                # the last ERR reason (or link problem)
    watchdog_trips: int            # WDT reports
    lost: int                      # frames with no acknowledgement within ack_timeout
    unmatched: int                 # acknowledgements for no outstanding frame
    bad_lines: int                 # malformed or bad-checksum lines from the hub
    last_acked_seq: int | None
    last_latency_s: float | None   # frame written → its OK read
    responding: bool               # the last frame due an answer got one
    battery_volts: float | None
    fault_bits: int
    faulty: tuple[bool, ...]       # per thruster, from fault_bits
    status_age_s: float | None     # since the last $PASVS


@dataclass(frozen=True)
class HubEvent:
    time: float
    kind: str      # "err", "wdt", "lost", "unmatched", "bad_line", "faults", "write_failed", "read_failed"
    seq: int | None
    detail: str


_open = open_url


class RabbitHub:
    """The hub on ``url`` driving ``n_thrusters``. Opens the port and starts the reader thread at once.

    ``ack_timeout``: a frame not acknowledged within it counts as lost and marks the hub not responding.
    ``write_timeout``: the most :meth:`send` may block on a stuck port (a healthy port never blocks).
    ``first_seq``: the sequence number of the first frame (0 by default).
    """

    def __init__(self, url: str, n_thrusters: int, *, name: str | None = None, baudrate: int = 115200,
                 bytesize: int = serial.EIGHTBITS, parity: str = serial.PARITY_NONE,
                 stopbits: float = serial.STOPBITS_ONE, ack_timeout: float = 0.25, write_timeout: float = 0.01,
                 read_timeout: float | None = 0.02, first_seq: int = 0,
                 opener: Callable[..., serial.SerialBase] | None = None, clock: Clock = MONOTONIC) -> None:
        if n_thrusters < 1:
            raise InputError(f"n_thrusters: expected >= 1, got {n_thrusters!r}")
        self.url = url
        self.name = name or url
        self.n = int(n_thrusters)
        self.ack_timeout = float(ack_timeout)
        self.clock = clock
        self.serial = (opener or _open)(url, baudrate=baudrate, bytesize=bytesize, parity=parity,
                                        stopbits=stopbits, xonxoff=False, rtscts=False, dsrdtr=False,
                                        timeout=read_timeout, write_timeout=write_timeout)
        self._lock = clock.condition()
        if not 0 <= first_seq < SEQ_MODULO:
            raise InputError(f"first_seq: expected 0..{SEQ_MODULO - 1}, got {first_seq!r}")
        self._seq = int(first_seq)
        self._pending: OrderedDict[int, float] = OrderedDict()   # seq → write time, oldest first
        self._events: deque[HubEvent] = deque(maxlen=256)
        self._counts = dict(sent=0, acked=0, errors=0, watchdog_trips=0, lost=0, unmatched=0, bad_lines=0)
        self._last_error = ""
        self._last_acked: int | None = None
        self._last_latency: float | None = None
        self._responding = False
        self._battery: float | None = None
        self._fault_bits = 0
        self._status_time: float | None = None
        self._closing = False
        self._buf = bytearray()
        self.char_time_s = (1 + int(bytesize) + (str(parity).upper() != "N") + float(stopbits)) / baudrate
        self.last_sent_at: float | None = None  # when the newest frame had reached the hub (line speed)
        self.last_frame: tuple[float, tuple[int, ...]] | None = None  # (time written, values) of the newest frame
        self._thread = clock.start_thread(self._read_loop, f"hub-{self.name}")

    # ---- the loop's side ---------------------------------------------------------------------------------

    def send(self, permille: object) -> int:
        """Write one ``$PASVT`` frame (values rounded and clamped to 0..1000, NaN → 0); returns its seq.
        Raises :class:`ShapeError` for the wrong count, :class:`DeviceError` if the port is gone."""
        c = np.asarray(permille, dtype=np.float64)
        if c.shape != (self.n,):
            raise ShapeError(f"permille: expected shape ({self.n},), got {c.shape}")
        c = np.where(np.isnan(c), 0.0, np.clip(c, 0, PERMILLE_FULL_SCALE))
        values = [int(v) for v in np.floor(c + 0.5)]
        with self._lock:
            seq = self._seq
            self._seq = (seq + 1) % SEQ_MODULO
            data = command_frame(seq, values)
            self.last_frame = (self.clock.now(), tuple(values))
            self._expire(self.clock.now())
            self._pending[seq] = self.clock.now()
            self._pending.move_to_end(seq)
            self._counts["sent"] += 1
        try:
            n = self.serial.write(data)
        except serial.SerialTimeoutException:
            self._note("write_failed", seq, f"write of frame {seq} timed out")
            return seq
        except (serial.SerialException, OSError) as e:
            with self._lock:
                self._responding = False
                self._last_error = f"write failed: {e}"
            raise DeviceError(f"{self.name}: write failed: {e}") from None
        if n is not None and n != len(data):
            self._note("write_failed", seq, f"frame {seq}: wrote {n} of {len(data)} bytes")
        self.last_sent_at = self.clock.now() + len(data) * self.char_time_s
        return seq

    def send_thrust(self, thrust_n: object, maps: Sequence[ThrustMap]) -> int:
        """Thrust in newtons per thruster through the thrust maps; returns the seq."""
        t = np.asarray(thrust_n, dtype=np.float64)
        if t.shape != (self.n,) or len(maps) != self.n:
            raise ShapeError(f"thrust_n/maps: expected {self.n} of each, got shape {t.shape} and {len(maps)} maps")
        return self.send([m.permille_for(x) for m, x in zip(maps, t)])

    def stop_all(self, wait: float = 0.2) -> bool:
        """One all-zero frame; waits up to ``wait`` s for its OK. True when acknowledged; never raises."""
        try:
            seq = self.send([0] * self.n)
        except DeviceError as e:
            log.warning("%s", e)
            return False
        with self._lock:
            return self._lock.wait_for(lambda: self._last_acked == seq and seq not in self._pending, timeout=wait)

    @property
    def status(self) -> HubStatus:
        now = self.clock.now()
        with self._lock:
            self._expire(now)
            return HubStatus(port=self.name, last_error=self._last_error, last_acked_seq=self._last_acked,
                             last_latency_s=self._last_latency, responding=self._responding,
                             battery_volts=self._battery, fault_bits=self._fault_bits,
                             faulty=self.faulty_from_bits(self._fault_bits),
                             status_age_s=None if self._status_time is None else now - self._status_time,
                             **self._counts)

    def faulty_from_bits(self, bits: int) -> tuple[bool, ...]:
        return tuple(bool(bits >> i & 1) for i in range(self.n))

    def events(self) -> list[HubEvent]:
        """Everything noteworthy since the last call (bounded: the oldest are dropped past 256)."""
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    # ---- the reader thread -------------------------------------------------------------------------------

    def _note(self, kind: str, seq: int | None, detail: str) -> None:
        self._events.append(HubEvent(self.clock.now(), kind, seq, detail))
        (log.warning if kind in ("err", "wdt", "faults", "write_failed") else log.debug)("%s: %s", self.name, detail)

    def _expire(self, now: float) -> None:
        """(lock held) Frames older than ack_timeout are lost."""
        while self._pending:
            seq, t = next(iter(self._pending.items()))
            if now - t <= self.ack_timeout:
                break
            del self._pending[seq]
            self._counts["lost"] += 1
            self._responding = False
            self._last_error = f"no acknowledgement of frame {seq} within {self.ack_timeout * 1000:.0f} ms"
            self._note("lost", seq, self._last_error)

    def _read_loop(self) -> None:
        while not self._closing:
            try:
                data = read_some(self.serial)
            except (serial.SerialException, OSError, TypeError, AttributeError) as e:
                if self._closing:
                    return
                with self._lock:
                    self._responding = False
                    self._last_error = f"read failed: {e}"
                self._note("read_failed", None, f"read failed: {e}")
                self.clock.sleep(0.1)
                continue
            now = self.clock.now()
            for line in self._lines(data):
                self.handle_line(line, now)
            with self._lock:
                self._expire(now)

    def _lines(self, data: bytes) -> list[bytes]:
        self._buf += data
        out = []
        while True:
            i = self._buf.find(b"\n")
            if i < 0:
                break
            line = bytes(self._buf[:i + 1])
            del self._buf[:i + 1]
            d = line.rfind(b"$")  # resynchronise on the last '$' (a cut-off sentence glued to the next)
            out.append(line[d:] if d > 0 else line)
        if len(self._buf) > MAX_LINE:
            self._buf.clear()
            self._count_bad(f"line longer than {MAX_LINE} bytes discarded")
        return out

    def _count_bad(self, detail: str) -> None:
        with self._lock:
            self._counts["bad_lines"] += 1
        self._note("bad_line", None, detail)

    def handle_line(self, line: bytes, now: float) -> None:
        """Apply one line from the hub (the reader thread calls this; public so it can be tested directly)."""
        try:
            msg = parse_line(line)
        except DeviceError as e:
            self._count_bad(str(e))
            return
        if msg is None:
            return
        with self._lock:
            if isinstance(msg, HubReport):
                if msg.fault_bits != self._fault_bits:
                    faulty = [i for i, f in enumerate(self.faulty_from_bits(msg.fault_bits)) if f]
                    self._note("faults", None, f"hub reports the controllers of thrusters (0-based) {faulty} not "
                               "answering" if faulty
                               else "hub reports all thruster controllers answering")
                self._battery, self._fault_bits, self._status_time = msg.battery_volts, msg.fault_bits, now
            elif msg.result == "OK":
                # the frames written before the one acknowledged (the pending dict keeps write order: two
                # frames written at the same instant are still one before the other) will not be answered
                older = list(itertools.takewhile(lambda s: s != msg.seq, self._pending))
                sent = self._pending.pop(msg.seq, None) if msg.seq is not None else None
                if sent is None:
                    self._counts["unmatched"] += 1
                    self._note("unmatched", msg.seq, f"OK for frame {msg.seq}, which is not outstanding")
                else:
                    for old in older:
                        del self._pending[old]
                        self._counts["lost"] += 1
                        self._note("lost", old, f"frame {old} not acknowledged before frame {msg.seq}")
                    self._counts["acked"] += 1
                    self._last_acked, self._last_latency = msg.seq, now - sent
                    self._responding = True
            elif msg.result == "ERR":
                if msg.seq is not None:
                    self._pending.pop(msg.seq, None)
                self._counts["errors"] += 1
                self._responding = True
                self._last_error = f"hub rejected frame {msg.seq}: {msg.reason or '?'}"
                self._note("err", msg.seq, self._last_error)
            else:  # WDT
                self._counts["watchdog_trips"] += 1
                self._last_error = (f"hub watchdog: no valid frame for {WATCHDOG_S:g} s after frame {msg.seq}; "
                                    "motors stopped")
                self._note("wdt", msg.seq, self._last_error)
            self._lock.notify_all()

    # ---- lifetime ----------------------------------------------------------------------------------------

    def close(self, *, stop_motors: bool = True) -> None:
        if stop_motors and self.serial.is_open:
            self.stop_all()
        self._closing = True
        try:
            self.serial.cancel_read()
        except (AttributeError, NotImplementedError, serial.SerialException, OSError):
            pass
        self.clock.join(self._thread, 1.0)
        try:
            self.serial.close()
        except (serial.SerialException, OSError):
            pass

    def __enter__(self) -> RabbitHub:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

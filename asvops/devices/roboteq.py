"""RoboteQ AX3500 dual-channel motor controller over RS232 (9600 baud, 7E1, no flow control).

Wire protocol (see PROTOCOLS.md): the host sends ``!A``/``!a``/``!B``/``!b`` + two upper-case hex digits
``00``..``7F`` + CR (upper case = the controller's forward, lower = reverse); the controller echoes every
character, then answers ``+`` (done) or ``-`` (bad command, resend). Queries ``?v``/``?a``/``?e``/``?m`` + CR are
echoed and answered with two values, each two hex digits on its own CR-terminated line. With no character for
more than 1 s the controller stops its motors and sends ``W`` once a second.

Threads and timing (what the control loop sees):

- :class:`AX3500` owns one port. Its synchronous methods (:meth:`~AX3500.enter_serial_mode`,
  :meth:`~AX3500.send`, :meth:`~AX3500.query`) block for one exchange (about 8 ms per command at 9600 baud,
  at most ``reply_timeout`` per attempt) and are for start-up, tools and tests.
- :meth:`~AX3500.start` starts one writer thread per controller. From then on the loop only calls
  :meth:`~AX3500.set` (or :meth:`MotorBank.command`), which stores the latest value per channel and returns at
  once: latest command wins, nothing is queued. The writer sends a channel when its value changes and refreshes
  it every ``keepalive_period`` (0.25 s, well inside the 1 s watchdog), checks each echo and ``+``/``-``, resends
  on ``-`` or a bad echo (``retries`` times), and reads idle bytes to count ``W`` watchdog trips.
- Health is a flag, never a blocking call: :attr:`~AX3500.status` is a frozen snapshot (``responding``, counters,
  last error); :meth:`~AX3500.check` raises :class:`DeviceError` naming the port when the controller is not
  answering; :meth:`~AX3500.events` drains a bounded list of what happened (watchdog, rejects, timeouts, resets).
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import serial

from asvops.clock import MONOTONIC, Clock
from asvops.devices.thrust_map import AX3500_FULL_SCALE, ThrustMap
from asvops.devices.port import open_url, read_some
from asvops.errors import DeviceError, InputError, ShapeError

log = logging.getLogger(__name__)

# The protocol (the emulator, mock_devices.roboteq, speaks it from these same definitions).
CR = b"\r"
CHANNELS = ("A", "B")
#: Query letter → what the two values are.
QUERIES = {"v": "power applied (signed)", "a": "motor amps", "e": "battery and internal volts",
           "m": "heatsink thermistors"}
#: With no character received for longer than this the controller stops its motors and sends ``W``.
WATCHDOG_S = 1.0
#: Consecutive CRs that take the controller from R/C or analog mode into RS232 mode.
SERIAL_MODE_CRS = 10
#: ``?e`` values n read as volts = full scale · n / 256 (AX-series formulas): main battery, internal 12 V.
MAIN_VOLTS_FULL_SCALE = 55.0
INTERNAL_VOLTS_FULL_SCALE = 28.5
_NOISE = b"\r\n\x00"

# Reply statuses of the pure parser.
OK = "ok"
REJECTED = "rejected"
BAD = "bad"
INCOMPLETE = "incomplete"


def command_bytes(channel: str, value: int, *, reverse: bool = False) -> bytes:
    """``!Ann\\r`` for channel ``A``/``B``, value 0..127; lower-case letter when ``reverse``."""
    if channel not in CHANNELS:
        raise InputError(f"channel: expected 'A' or 'B', got {channel!r}")
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
            or not 0 <= int(value) <= AX3500_FULL_SCALE:
        raise InputError(f"value: expected an integer in 0..{AX3500_FULL_SCALE}, got {value!r}")
    letter = channel.lower() if reverse else channel
    return f"!{letter}{int(value):02X}\r".encode("ascii")


def query_bytes(what: str) -> bytes:
    """``?v\\r`` etc."""
    if what not in QUERIES:
        raise InputError(f"what: expected one of {sorted(QUERIES)}, got {what!r}")
    return f"?{what}\r".encode("ascii")


@dataclass(frozen=True)
class Reply:
    """What the bytes received after sending ``sent`` say so far.

    ``status``: ``ok`` (echo matched, then ``+``, or all values of a query), ``rejected`` (echo matched, then
    ``-``), ``bad`` (wrong echo or a malformed value: resend once the line is quiet), ``incomplete`` (wait for
    more). ``echo_ok``: the whole echo arrived and matched. ``watchdog``: ``W`` characters seen before the echo.
    ``values``: the query values, in order.
    """

    status: str
    echo_ok: bool = False
    watchdog: int = 0
    values: tuple[int, ...] = ()
    noise_only: bool = False


def parse_reply(sent: bytes, received: bytes, n_values: int = 0) -> Reply:
    """Judge the controller's answer to ``sent`` (a command when ``n_values == 0``, else a query returning
    ``n_values`` lines). Pure and total: any bytes give a :class:`Reply`, it never raises."""
    i, w = 0, 0
    while i < len(received) and (received[i] in _NOISE or received[i] == 0x57):  # CR LF NUL and 'W'
        w += received[i] == 0x57
        i += 1
    noise_only = i == len(received)
    echo = received[i:i + len(sent)]
    if echo != sent[:len(echo)]:
        # a bad echo is final once the controller has finished answering (its + or -); else wait for that
        rest = received[i + next(k for k in range(len(echo)) if echo[k] != sent[k]):]
        done = b"+" in rest or b"-" in rest
        return Reply(BAD if done else INCOMPLETE, watchdog=w)
    if len(echo) < len(sent):
        return Reply(INCOMPLETE, watchdog=w, noise_only=noise_only)
    tail = received[i + len(sent):]
    if n_values == 0:
        for b in tail:
            if b in _NOISE:
                continue
            if b == 0x2B:  # '+'
                return Reply(OK, echo_ok=True, watchdog=w)
            if b == 0x2D:  # '-'
                return Reply(REJECTED, echo_ok=True, watchdog=w)
            return Reply(BAD, echo_ok=True, watchdog=w)
        return Reply(INCOMPLETE, echo_ok=True, watchdog=w)
    values: list[int] = []
    line = bytearray()
    for b in tail:
        if b in _NOISE:
            if b == 0x0D and line:  # CR ends a value line; LF and NUL are ignored
                if len(line) != 2:
                    return Reply(BAD, echo_ok=True, watchdog=w)
                values.append(int(line.decode("ascii"), 16))
                line.clear()
                if len(values) == n_values:
                    return Reply(OK, echo_ok=True, watchdog=w, values=tuple(values))
            continue
        if b == 0x2D and not line and not values:
            return Reply(REJECTED, echo_ok=True, watchdog=w)
        if b not in b"0123456789ABCDEFabcdef" or len(line) >= 2:
            return Reply(BAD, echo_ok=True, watchdog=w)
        line.append(b)
    return Reply(INCOMPLETE, echo_ok=True, watchdog=w, values=tuple(values))


def _signed8(v: int) -> int:
    return v - 256 if v >= 128 else v


@dataclass(frozen=True)
class Telemetry:
    """Decoded ``?v``/``?a``/``?e`` values. Power is signed counts (−127..127, negative = lower-case letter);
    volts use the AX-series formulas (main = 55·n/256, internal = 28.5·n/256)."""

    time: float
    power: tuple[int, int]
    amps: tuple[int, int]
    battery_volts: float
    internal_volts: float


def decode_power(values: tuple[int, int]) -> tuple[int, int]:
    return _signed8(values[0]), _signed8(values[1])


def decode_volts(values: tuple[int, int]) -> tuple[float, float]:
    return MAIN_VOLTS_FULL_SCALE * values[0] / 256.0, INTERNAL_VOLTS_FULL_SCALE * values[1] / 256.0


@dataclass(frozen=True)
class ControllerStatus:
    """A snapshot of one controller's health, cheap to read from the loop."""

    port: str
    responding: bool
    failing: bool            # a channel's latest command was given up on (e.g. '-' to every resend)
    commands: int            # command exchanges attempted (each resend counts)
    acks: int                # '+' received
    rejects: int             # '-' received
    bad_echoes: int          # wrong or partial echoes / malformed values
    timeouts: int            # attempts with no answer at all
    failures: int            # commands given up on after all retries
    watchdog_trips: int      # 'W' characters received
    resets: int              # 'OK' seen outside start-up (the controller rebooted)
    last_ack: float | None   # monotonic time of the last '+'
    last_error: str
    applied: dict[str, int | None]   # last acknowledged signed value per channel
    telemetry: Telemetry | None


@dataclass(frozen=True)
class ControllerEvent:
    time: float
    kind: str     # "watchdog", "rejected", "bad_echo", "timeout", "failed", "not_responding", "responding", "reset"
    detail: str


@dataclass
class _Channel:
    target: tuple[int, bool] | None = None    # (value, reverse) the loop wants
    applied: tuple[int, bool] | None = None   # last acknowledged
    due: float = 0.0                          # when the writer must send it next
    hold_until: float = 0.0                   # back-off after a failure
    reverse_default: bool = False             # letter case used for zeros
    failed: bool = False                      # the latest command was given up on
    acked_at: float = 0.0                     # monotonic time of the last '+' for this channel
    changed_at: float | None = None           # when the last new value had reached the controller (line speed)


_open = open_url


class AX3500:
    """One AX3500 on ``url`` (anything ``serial_for_url`` opens). The port is opened at construction.

    ``reply_timeout``: how long one attempt waits for echo + ``+``/``-`` (a 5-character command needs about
    8 ms at 9600 baud). ``retries``: resends after ``-`` or a bad echo. An attempt that gets no byte at all marks
    the controller not responding and is not retried until ``retry_backoff`` later (so a dead controller costs
    the writer thread one ``reply_timeout`` per back-off, and the loop nothing). ``telemetry_period``: when set,
    the writer also polls ``?v``, ``?a``, ``?e`` that often into :attr:`status` ``.telemetry``.
    """

    def __init__(self, url: str, *, name: str | None = None, baudrate: int = 9600,
                 bytesize: int = serial.SEVENBITS, parity: str = serial.PARITY_EVEN,
                 stopbits: float = serial.STOPBITS_ONE, reply_timeout: float = 0.05, retries: int = 2,
                 keepalive_period: float = 0.25, retry_backoff: float = 0.1, poll_interval: float = 0.002,
                 telemetry_period: float | None = None, opener: Callable[..., serial.SerialBase] | None = None,
                 clock: Clock = MONOTONIC, idle_poll: float = 0.02) -> None:
        if not 0.0 < keepalive_period < WATCHDOG_S:
            raise InputError(f"keepalive_period: expected a period in (0, {WATCHDOG_S:g}) s (the watchdog is "
                             f"{WATCHDOG_S:g} s), got {keepalive_period!r}")
        if retries < 0:
            raise InputError(f"retries: expected >= 0, got {retries!r}")
        self.url = url
        self.name = name or url
        self.reply_timeout = float(reply_timeout)
        self.retries = int(retries)
        self.keepalive_period = float(keepalive_period)
        self.retry_backoff = float(retry_backoff)
        self.telemetry_period = telemetry_period
        self.clock = clock
        self.idle_poll = float(idle_poll)
        # a character's time on the line: start, data, parity and stop bits
        self.char_time_s = (1 + int(bytesize) + (str(parity).upper() != "N") + float(stopbits)) / baudrate
        self._wrote_at = 0.0
        self.serial = (opener or _open)(url, baudrate=baudrate, bytesize=bytesize, parity=parity,
                                        stopbits=stopbits, xonxoff=False, rtscts=False, dsrdtr=False,
                                        timeout=poll_interval, write_timeout=max(0.1, reply_timeout))
        self._io = threading.RLock()
        self._cond = clock.condition()
        self._channels = {ch: _Channel() for ch in CHANNELS}
        self._events: deque[ControllerEvent] = deque(maxlen=256)
        self._thread: threading.Thread | None = None
        self._closing = False
        self._responding = False
        self._counts = dict(commands=0, acks=0, rejects=0, bad_echoes=0, timeouts=0, failures=0,
                            watchdog_trips=0, resets=0)
        self._last_ack: float | None = None
        self._last_error = ""
        self._telemetry: Telemetry | None = None
        self._next_telemetry = 0.0

    # ---- status ------------------------------------------------------------------------------------------

    @property
    def status(self) -> ControllerStatus:
        with self._cond:
            applied = {ch: None if c.applied is None else (-c.applied[0] if c.applied[1] else c.applied[0])
                       for ch, c in self._channels.items()}
            failing = any(c.failed for c in self._channels.values())
            return ControllerStatus(port=self.name, responding=self._responding, failing=failing,
                                    last_ack=self._last_ack,
                                    last_error=self._last_error, applied=applied, telemetry=self._telemetry,
                                    **self._counts)

    @property
    def responding(self) -> bool:
        """The controller answered its last exchange (echo seen)."""
        return self._responding

    @property
    def healthy(self) -> bool:
        """Answering, and no channel's latest command was given up on."""
        with self._cond:
            return self._responding and not any(c.failed for c in self._channels.values())

    def check(self) -> None:
        """Raise :class:`DeviceError` naming the port if the controller is not answering or not taking
        commands."""
        if not self.healthy:
            state = "not responding" if not self._responding else "rejecting commands"
            raise DeviceError(f"{self.name}: AX3500 {state} ({self._last_error or 'no answer yet'})")

    def events(self) -> list[ControllerEvent]:
        """Everything noteworthy since the last call (bounded: the oldest are dropped past 256)."""
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    def _event(self, kind: str, detail: str) -> None:
        self._events.append(ControllerEvent(self.clock.now(), kind, detail))
        if kind in ("failed", "not_responding", "reset"):
            log.warning("%s: %s: %s", self.name, kind, detail)
        else:
            log.debug("%s: %s: %s", self.name, kind, detail)

    def _bump(self, key: str, n: int = 1) -> None:
        with self._cond:
            self._counts[key] += n

    def _set_responding(self, ok: bool, why: str = "") -> None:
        if ok != self._responding:
            self._event("responding" if ok else "not_responding", why)
        self._responding = ok
        if not ok:
            self._last_error = why

    # ---- raw I/O -----------------------------------------------------------------------------------------

    def _read_available(self) -> bytes:
        try:
            n = self.serial.in_waiting
            return self.serial.read(n) if n else b""
        except (serial.SerialException, OSError) as e:
            raise DeviceError(f"{self.name}: read failed: {e}") from None

    def poll(self) -> int:
        """Read whatever the controller sent unprompted (non-blocking); count ``W`` and ``OK``. Returns the
        number of ``W`` seen now."""
        with self._io:
            data = self._read_available()
        return self._note_unprompted(data)

    def _note_unprompted(self, data: bytes) -> int:
        w = data.count(b"W")
        if w:
            self._bump("watchdog_trips", w)
            self._event("watchdog", f"{w} 'W' from the controller: its {WATCHDOG_S:g} s serial watchdog stopped "
                        "the motors")
        if b"OK" in data:
            self._bump("resets")
            self._event("reset", "'OK' from the controller: it restarted, motors were stopped")
        return w

    def _exchange(self, sent: bytes, n_values: int) -> Reply:
        """One attempt: drain, write, read until the parser is done or ``reply_timeout``."""
        self._note_unprompted(self._read_available())
        try:
            self.serial.write(sent)
        except (serial.SerialException, OSError) as e:
            raise DeviceError(f"{self.name}: write failed: {e}") from None
        self._wrote_at = self.clock.now() + len(sent) * self.char_time_s
        buf = bytearray()
        deadline = self.clock.now() + self.reply_timeout
        while True:
            r = parse_reply(sent, bytes(buf), n_values)
            if r.status != INCOMPLETE:
                break
            if self.clock.now() >= deadline:
                # the answer may have been waiting while this thread was not scheduled (a busy machine, another
                # thread holding the interpreter): look once more before calling the controller silent
                buf += self._read_available()
                r = parse_reply(sent, bytes(buf), n_values)
                break
            try:
                buf += read_some(self.serial)
            except (serial.SerialException, OSError) as e:
                raise DeviceError(f"{self.name}: read failed: {e}") from None
        if r.watchdog:
            self._note_unprompted(b"W" * r.watchdog)
        if r.status == BAD or (r.status == INCOMPLETE and not r.noise_only):
            self._settle()
        return r

    def _settle(self) -> None:
        """After a garbled answer: discard bytes until the line is quiet for a few character times (so the
        rest of that answer is not taken for the answer to the resend)."""
        quiet, cap = 0.004, self.clock.now() + self.reply_timeout
        last = self.clock.now()
        while True:
            now = self.clock.now()
            if now - last >= quiet or now >= cap:
                return
            if self._read_available():
                last = self.clock.now()
            else:
                self.clock.sleep(0.001)

    def _transact(self, sent: bytes, n_values: int = 0) -> Reply:
        """Send with retries; returns the final reply (status ok, or the last failure)."""
        r = Reply(INCOMPLETE, noise_only=True)
        for attempt in range(self.retries + 1):
            self._bump("commands")
            r = self._exchange(sent, n_values)
            if r.status == OK:
                with self._cond:
                    self._counts["acks"] += 1
                    self._last_ack = self.clock.now()
                self._set_responding(True, "answered")
                return r
            if not r.noise_only or r.status != INCOMPLETE:
                self._set_responding(True, "answered")  # '-' or garbled: the controller is there
            if r.status == REJECTED:
                self._bump("rejects")
                self._event("rejected", f"'-' to {sent!r} (attempt {attempt + 1})")
            elif r.status == INCOMPLETE and r.noise_only:
                self._bump("timeouts")
                self._event("timeout", f"no echo of {sent!r} within {self.reply_timeout * 1000:.0f} ms")
                self._set_responding(False, f"no echo of {sent!r} within {self.reply_timeout * 1000:.0f} ms")
                break  # a silent controller: do not hammer it, the next keep-alive tries again
            else:
                self._bump("bad_echoes")
                self._event("bad_echo", f"bad or partial answer to {sent!r} (attempt {attempt + 1})")
        self._bump("failures")
        if r.status != INCOMPLETE or not r.noise_only:
            self._last_error = f"{sent!r} failed after {self.retries + 1} attempts (last: {r.status})"
            self._event("failed", self._last_error)
        return r

    # ---- synchronous API (start-up, tools, tests) --------------------------------------------------------

    def enter_serial_mode(self, ok_timeout: float = 0.25) -> str:
        """Bring the controller into RS232 mode. Sends a CR and looks for ``OK``; without it sends ten CRs
        (the way in from R/C or analog mode) and looks again; without ``OK`` still, probes with ``?e`` (a
        controller already in RS232 mode only echoes a bare CR). Returns ``"ok"``, ``"entered"`` or
        ``"already"``; raises :class:`DeviceError` when nothing answers."""
        with self._io:
            self._read_available()
            for how, burst in (("ok", CR), ("entered", CR * SERIAL_MODE_CRS)):
                try:
                    self.serial.write(burst)
                except (serial.SerialException, OSError) as e:
                    raise DeviceError(f"{self.name}: write failed: {e}") from None
                seen = bytearray()
                deadline = self.clock.now() + ok_timeout
                while b"OK" not in seen and self.clock.now() < deadline:
                    try:
                        seen += read_some(self.serial)
                    except (serial.SerialException, OSError) as e:
                        raise DeviceError(f"{self.name}: read failed: {e}") from None
                if b"OK" in seen:
                    self._set_responding(True, "OK")
                    return how
            r = self._transact(query_bytes("e"), 2)
            if r.status == OK:
                return "already"
        raise DeviceError(f"{self.name}: AX3500 does not answer: no 'OK' after a CR and after ten CRs, no answer "
                          "to ?e (controller off, not in RS232 mode, wrong port or not 9600 7E1)")

    def send(self, channel: str, value: int, *, reverse: bool = False) -> None:
        """Send one command now and wait for its ``+`` (with retries); :class:`DeviceError` if it fails."""
        cmd = command_bytes(channel, value, reverse=reverse)
        with self._io:
            r = self._transact(cmd)
        if r.status != OK:
            with self._cond:
                self._channels[channel].failed = True
            raise DeviceError(f"{self.name}: {cmd!r} not acknowledged: {self._last_error}")
        with self._cond:
            c = self._channels[channel]
            c.applied, c.acked_at, c.failed = (int(value), reverse), self.clock.now(), False
            c.reverse_default = reverse

    def query(self, what: str) -> tuple[int, int]:
        """Raw values of ``?v``/``?a``/``?e``/``?m`` (two unsigned bytes); :class:`DeviceError` if no valid
        answer."""
        q = query_bytes(what)
        with self._io:
            r = self._transact(q, 2)
        if r.status != OK:
            raise DeviceError(f"{self.name}: no valid answer to {q!r}: {self._last_error}")
        return r.values[0], r.values[1]

    def power(self) -> tuple[int, int]:
        """Power applied per channel, signed counts −127..127."""
        return decode_power(self.query("v"))

    def amps(self) -> tuple[int, int]:
        return self.query("a")

    def volts(self) -> tuple[float, float]:
        """(main battery, internal 12 V) in volts."""
        return decode_volts(self.query("e"))

    def telemetry(self) -> Telemetry:
        p, a, e = self.power(), self.amps(), self.volts()
        t = Telemetry(self.clock.now(), p, a, e[0], e[1])
        with self._cond:
            self._telemetry = t
        return t

    # ---- the writer thread (what the loop uses) ----------------------------------------------------------

    def start(self) -> None:
        """Start the writer thread. Both channels start commanded to zero, so the watchdog stays fed."""
        if self._thread is not None:
            return
        with self._cond:
            for c in self._channels.values():
                if c.target is None:
                    c.target = (0, c.reverse_default)
                c.due = 0.0
        self._thread = self.clock.start_thread(self._run, f"ax3500-{self.name}")

    def set(self, channel: str, value: int, *, reverse: bool = False) -> None:
        """Latest command for ``channel`` (non-blocking; the writer sends it). Values are clamped to 0..127."""
        if channel not in CHANNELS:
            raise InputError(f"channel: expected 'A' or 'B', got {channel!r}")
        v = int(min(max(int(value), 0), AX3500_FULL_SCALE))
        with self._cond:
            c = self._channels[channel]
            c.reverse_default = reverse
            if c.target != (v, reverse):
                c.target = (v, reverse)
                c.due = c.hold_until  # at once, unless backing off after a failure
                self._cond.notify()

    def stop_all(self, wait: float = 0.2) -> bool:
        """Command zero on both channels. With the writer running, waits up to ``wait`` s for both ``+``;
        otherwise sends synchronously. Returns True when both zeros were acknowledged; never raises."""
        if not self.running:
            ok = True
            for ch, c in self._channels.items():
                try:
                    self.send(ch, 0, reverse=c.reverse_default)
                except DeviceError as e:
                    log.warning("%s", e)
                    ok = False
            return ok
        return self.wait_stopped(self.request_stop(), wait)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def request_stop(self) -> float:
        """Non-blocking half of :meth:`stop_all` (writer running): zero targets, send at once. Returns the
        request time for :meth:`wait_stopped`."""
        with self._cond:
            t = self.clock.now()
            for c in self._channels.values():
                c.target = (0, c.reverse_default)
                c.due = c.hold_until = 0.0
            self._cond.notify_all()
            return t

    def last_change(self) -> float | None:
        """When the newest changed (not keep-alive) command had reached the controller, by the line speed
        (the time its write ended plus its characters' time on the line), or None."""
        with self._cond:
            times = [c.changed_at for c in self._channels.values() if c.changed_at is not None]
        return max(times, default=None)

    def wait_stopped(self, since: float, wait: float) -> bool:
        """Wait up to ``wait`` s until both channels acknowledged zero after ``since``."""
        with self._cond:
            return self._cond.wait_for(lambda: all(c.applied is not None and c.applied[0] == 0 and c.acked_at > since
                                                   for c in self._channels.values()), timeout=wait)

    def _run(self) -> None:
        while True:
            with self._cond:
                if self._closing:
                    return
                now = self.clock.now()
                work = [(ch, c.target) for ch, c in self._channels.items()
                        if c.target is not None and now >= c.due]
                if not work:
                    nxt = min((c.due for c in self._channels.values() if c.target is not None), default=now + 0.05)
                    self._cond.wait(timeout=min(max(nxt - now, 0.0), self.idle_poll))
            try:
                if not work:
                    self.poll()
                    if self.telemetry_period and self.clock.now() >= self._next_telemetry:
                        self._next_telemetry = self.clock.now() + self.telemetry_period
                        try:
                            self.telemetry()
                        except DeviceError:
                            pass
                    continue
                for ch, (value, reverse) in work:
                    with self._io:
                        r = self._transact(command_bytes(ch, value, reverse=reverse))
                    self._after_send(ch, (value, reverse), r.status == OK)
            except Exception as e:  # the port itself failed (unplugged adapter): keep trying, slowly
                if not isinstance(e, DeviceError):
                    log.exception("%s: writer error", self.name)
                self._set_responding(False, str(e))
                with self._cond:
                    for c in self._channels.values():
                        c.due = c.hold_until = self.clock.now() + self.retry_backoff
                    self._cond.wait(timeout=self.retry_backoff)

    def _after_send(self, ch: str, sent: tuple[int, bool], ok: bool) -> None:
        now = self.clock.now()
        with self._cond:
            c = self._channels[ch]
            c.failed = not ok
            if ok:
                if c.applied != sent:
                    c.changed_at = self._wrote_at
                c.applied = sent
                c.acked_at = now
                c.hold_until = 0.0
                c.due = now if c.target != sent else now + self.keepalive_period
            else:
                c.hold_until = now + self.retry_backoff
                c.due = c.hold_until
            self._cond.notify_all()

    # ---- lifetime ----------------------------------------------------------------------------------------

    def close(self, *, stop_motors: bool = True) -> None:
        """Stop the writer (sending zeros first when ``stop_motors``) and close the port."""
        if stop_motors and self.serial.is_open:
            self.stop_all(wait=min(0.2, 4 * self.reply_timeout))
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread is not None:
            self.clock.join(self._thread, 1.0)
            self._thread = None
        with self._io:
            try:
                self.serial.close()
            except (serial.SerialException, OSError):
                pass

    def __enter__(self) -> AX3500:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---- several controllers driving N thrusters -----------------------------------------------------------------


@dataclass(frozen=True)
class ThrusterWiring:
    """Where thruster i is wired: controller index, channel ``A``/``B``, and whether the upper-case letter is
    this thruster's forward (wiring decides)."""

    controller: int
    channel: str
    forward_upper: bool = True


def paired_wiring(n_thrusters: int) -> tuple[ThrusterWiring, ...]:
    """Thrusters 1,2 on controller 0 (A, B), 3,4 on controller 1, …: the paper's boat is ``paired_wiring(6)``."""
    return tuple(ThrusterWiring(i // 2, CHANNELS[i % 2]) for i in range(n_thrusters))


@dataclass
class MotorBank:
    """N unidirectional thrusters on several AX3500s. The loop calls :meth:`command` (newtons) or
    :meth:`command_counts` once per cycle; both return at once (the controllers' writer threads do the I/O)."""

    controllers: Sequence[AX3500]
    wiring: Sequence[ThrusterWiring]
    maps: Sequence[ThrustMap] | None = None

    def __post_init__(self) -> None:
        seen: set[tuple[int, str]] = set()
        for i, w in enumerate(self.wiring):
            if not 0 <= w.controller < len(self.controllers):
                raise InputError(f"wiring[{i}].controller: expected 0..{len(self.controllers) - 1}, "
                                 f"got {w.controller!r}")
            if w.channel not in CHANNELS:
                raise InputError(f"wiring[{i}].channel: expected 'A' or 'B', got {w.channel!r}")
            if (w.controller, w.channel) in seen:
                raise InputError(f"wiring[{i}]: controller {w.controller} channel {w.channel} is already used")
            seen.add((w.controller, w.channel))
        if self.maps is not None and len(self.maps) != len(self.wiring):
            raise ShapeError(f"maps: expected {len(self.wiring)} thrust maps (one per thruster), got {len(self.maps)}")
        for w in self.wiring:  # zeros before the first command use each thruster's forward letter
            self.controllers[w.controller].set(w.channel, 0, reverse=not w.forward_upper)

    @classmethod
    def open(cls, urls: Sequence[str], wiring: Sequence[ThrusterWiring] | None = None,
             maps: Sequence[ThrustMap] | None = None, *, ok_timeout: float = 0.25, **kw: object) -> MotorBank:
        """Open every controller, enter serial mode, start the writers. On any failure closes what it opened
        and raises :class:`DeviceError`."""
        opened: list[AX3500] = []
        try:
            for url in urls:
                ctl = AX3500(url, **kw)
                opened.append(ctl)
                ctl.enter_serial_mode(ok_timeout)
            bank = cls(opened, wiring if wiring is not None else paired_wiring(2 * len(urls)), maps)
            bank.start()
            return bank
        except BaseException:
            for ctl in opened:
                ctl.close(stop_motors=False)
            raise

    @property
    def n(self) -> int:
        return len(self.wiring)

    def start(self) -> None:
        for ctl in self.controllers:
            ctl.start()

    def command_counts(self, counts: object) -> None:
        """One AX3500 value (0..127) per thruster, each sent in that thruster's forward letter."""
        c = np.asarray(counts)
        if c.shape != (self.n,):
            raise ShapeError(f"counts: expected shape ({self.n},), got {c.shape}")
        c = np.where(np.isfinite(c.astype(float)), c.astype(float), 0.0)
        for w, v in zip(self.wiring, c):
            self.controllers[w.controller].set(w.channel, int(round(v)), reverse=not w.forward_upper)

    def command(self, thrust_n: object) -> np.ndarray:
        """Thrust in newtons per thruster, through the thrust maps; returns the counts sent."""
        if self.maps is None:
            raise InputError("maps: this MotorBank was built without thrust maps; use command_counts")
        t = np.asarray(thrust_n, dtype=np.float64)
        if t.shape != (self.n,):
            raise ShapeError(f"thrust_n: expected shape ({self.n},), got {t.shape}")
        counts = np.array([m.counts_for(x) for m, x in zip(self.maps, t)], dtype=np.int64)
        self.command_counts(counts)
        return counts

    def faults(self) -> tuple[bool, ...]:
        """Per thruster: True when its controller is not answering or not taking commands."""
        healthy = [ctl.healthy for ctl in self.controllers]
        return tuple(not healthy[w.controller] for w in self.wiring)

    def statuses(self) -> list[ControllerStatus]:
        return [ctl.status for ctl in self.controllers]

    def stop_all(self, wait: float = 0.2) -> bool:
        """Zero on every channel of every controller: all requested first, then waited for together (up to
        ``wait`` s). True if every zero was acknowledged; never raises."""
        running = [ctl for ctl in self.controllers if ctl.running]
        since = {id(ctl): ctl.request_stop() for ctl in running}
        ok = all([ctl.stop_all(wait) for ctl in self.controllers if not ctl.running])
        clock = self.controllers[0].clock if self.controllers else MONOTONIC
        deadline = clock.now() + wait
        for ctl in running:
            ok = ctl.wait_stopped(since[id(ctl)], max(0.0, deadline - clock.now())) and ok
        return ok

    def close(self) -> None:
        self.stop_all()
        for ctl in self.controllers:
            ctl.close(stop_motors=False)

    def __enter__(self) -> MotorBank:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

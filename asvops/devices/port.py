"""Serial ports for the drivers: opening any pyserial URL, and a reader thread for NMEA devices.

:func:`open_port` opens a device path, a pty, ``loop://``, ``socket://host:port`` or ``spy://…`` alike with
``serial.serial_for_url`` and turns every failure into a :class:`~asvops.errors.DeviceError` naming the
device, the port and the settings.

:class:`NmeaPortReader` is the part the GPS and compass drivers share: one reader thread per port that
timestamps every chunk on arrival with an injectable clock (:data:`asvops.clock.MONOTONIC` by default, or a
plain function of time), feeds an
:class:`~asvops.devices.nmea.NmeaReader`, keeps the latest value of each message class with its arrival time,
and hands every accepted sentence (and every command written) to an optional callback and a bounded queue.
Neither ever blocks the reader: the callback runs in the reader thread (keep it quick; its exceptions are
logged and counted), and a full queue drops its oldest item (counted in ``dropped``).

A port that fails (``SerialException``/``OSError`` on read, e.g. an unplugged USB adapter or a closed pty)
does not end the thread: the error is recorded, the device is marked disconnected, and opening the same URL is
retried every ``reconnect_interval`` seconds of the clock, so a port that comes back is used again. The partial line and epoch in progress are discarded on every (re)open.
"""

from __future__ import annotations

import logging
import queue
import termios
import threading
from dataclasses import dataclass, replace
from typing import Callable, Generic, TypeVar

import serial

from asvops.clock import MONOTONIC, Clock
from asvops.devices.nmea import DEFAULT_MAX_LENGTH, Fix, Heading, NmeaReader, Sentence
from asvops.errors import DeviceError

__all__ = [
    "NmeaPortReader",
    "Received",
    "Sample",
    "Sent",
    "SerialSettings",
    "TappedPort",
    "tapped_opener",
    "open_port",
    "open_url",
]

log = logging.getLogger(__name__)

T = TypeVar("T")

_PARITIES = {"N": serial.PARITY_NONE, "E": serial.PARITY_EVEN, "O": serial.PARITY_ODD,
             "M": serial.PARITY_MARK, "S": serial.PARITY_SPACE}


@dataclass(frozen=True)
class SerialSettings:
    """Line settings of a serial port: ``baudrate``, ``bytesize`` (5-8), ``parity`` (N, E, O, M, S) and
    ``stopbits`` (1, 1.5, 2). ``str()`` gives the usual short form, e.g. ``4800 8N1``."""

    baudrate: int = 4800
    bytesize: int = 8
    parity: str = "N"
    stopbits: float = 1

    @property
    def char_time_s(self) -> float:
        """Seconds one character takes on the line: start bit, data bits, parity bit, stop bits."""
        return (1 + self.bytesize + (self.parity.upper() != "N") + float(self.stopbits)) / self.baudrate

    def __str__(self) -> str:
        stop = int(self.stopbits) if float(self.stopbits).is_integer() else self.stopbits
        return f"{self.baudrate} {self.bytesize}{self.parity}{stop}"


def open_url(url: str, **kw: object) -> serial.SerialBase:
    """``serial_for_url(url, **kw)`` with every failure as a DeviceError naming the port (the motor drivers'
    opener; :func:`open_port` is the same with typed settings)."""
    try:
        return serial.serial_for_url(url, **kw)
    except (serial.SerialException, ValueError, OSError, termios.error) as e:
        # termios.error: Linux refuses line settings a port (e.g. a pty left in another mode) cannot take
        raise DeviceError(f"{url}: cannot open serial port: {e}") from None


def open_port(
    url: str,
    settings: SerialSettings = SerialSettings(),
    *,
    timeout: float | None = 0.1,
    write_timeout: float | None = 1.0,
    device: str = "serial device",
    opener: Callable[..., serial.SerialBase] = serial.serial_for_url,
) -> serial.SerialBase:
    """Open ``url`` with ``settings`` (through ``opener``, ``serial_for_url`` by default); raises DeviceError
    (naming ``device``, the URL and the settings) on any failure, including settings the port does not
    accept."""
    where = f"{device} on {url!r} ({settings})"
    parity = _PARITIES.get(str(settings.parity).upper())
    if parity is None:
        raise DeviceError(f"{where}: parity must be one of {', '.join(_PARITIES)}, not {settings.parity!r}")
    try:
        return opener(
            url,
            baudrate=settings.baudrate,
            bytesize=settings.bytesize,
            parity=parity,
            stopbits=settings.stopbits,
            timeout=timeout,
            write_timeout=write_timeout,
        )
    except (serial.SerialException, OSError, ValueError, termios.error) as e:
        raise DeviceError(f"{where}: cannot open: {e}") from e


Tap = Callable[[str, bytes], object]
"""Called with ("rx" or "tx", bytes) for every byte that crosses a tapped port (for the recording)."""


class TappedPort:
    """A serial port that hands a copy of every byte read or written to ``tap``, like pyserial's ``spy://``
    but to a callback. Everything else is the wrapped port's (attributes are read and set through)."""

    def __init__(self, port: serial.SerialBase, tap: Tap) -> None:
        object.__setattr__(self, "_port", port)
        object.__setattr__(self, "_tap", tap)

    def read(self, size: int = 1) -> bytes:
        data = self._port.read(size)
        if data:
            self._safe_tap("rx", data)
        return data

    def read_some(self) -> bytes:
        """:func:`read_some` of the wrapped port, tapped as one chunk."""
        data = read_some(self._port)
        if data:
            self._safe_tap("rx", data)
        return data

    def write(self, data: bytes) -> int | None:
        n = self._port.write(data)
        self._safe_tap("tx", bytes(data))
        return n

    def _safe_tap(self, direction: str, data: bytes) -> None:
        try:
            self._tap(direction, data)
        except Exception:  # a recording problem must never break the device
            log.exception("tap failed")

    def __getattr__(self, name: str):
        return getattr(self._port, name)

    def __setattr__(self, name: str, value: object) -> None:
        setattr(self._port, name, value)


def read_some(port: serial.SerialBase) -> bytes:
    """Wait (up to the port's timeout) for a byte, then take everything waiting with it: one chunk, however
    the port hands it over. A port may have its own ``read_some`` that does this in one go."""
    own = getattr(port, "read_some", None)
    if own is not None:
        return own()
    waiting = port.in_waiting
    data = port.read(waiting if waiting > 0 else 1)
    if data and not waiting:
        more = port.in_waiting
        if more:
            data += port.read(more)
    return data


def tapped_opener(tap: Tap | None, opener: Callable[..., serial.SerialBase] = open_url):
    """An ``opener`` for the motor drivers that wraps the port they open in a :class:`TappedPort`."""
    if tap is None:
        return opener

    def open_tapped(url: str, **kw: object):
        return TappedPort(opener(url, **kw), tap)

    return open_tapped


@dataclass(frozen=True)
class Sample(Generic[T]):
    """The latest value of some kind, when it arrived (``time``, the driver's clock) and how old it is now."""

    value: T
    time: float
    age: float


@dataclass(frozen=True)
class Received:
    """One accepted sentence, timestamped on arrival: ``sentence.raw`` is its bytes, ``message`` what it
    decoded to (``None`` if nothing). ``device`` is the driver's name."""

    time: float
    device: str
    sentence: Sentence
    message: Fix | Heading | None


@dataclass(frozen=True)
class Sent:
    """Bytes a driver wrote to its port (for the recorder's transmit side)."""

    time: float
    device: str
    raw: bytes


class NmeaPortReader:
    """Reader thread + latest-value store + bounded stream for an NMEA device (see the module notes).

    ``queue_size`` bounds :attr:`queue` (0: no queue); ``on_receive`` is called with every :class:`Received`
    and :class:`Sent` (from the reader thread, or for Sent from the writing thread). ``fail_fast`` makes :meth:`start` raise DeviceError when the first open fails; without
    it the thread keeps retrying as after a disconnect. ``tap`` sees every raw byte both ways, garbage and
    rejected sentences included (the recording keeps them all). Use as a context manager or call
    :meth:`start` and :meth:`close`.
    """

    kind = "NMEA device"

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 4800,
        bytesize: int = 8,
        parity: str = "N",
        stopbits: float = 1,
        name: str | None = None,
        require_checksum: bool = True,
        max_length: int = DEFAULT_MAX_LENGTH,
        clock: Clock | Callable[[], float] = MONOTONIC,
        queue_size: int = 1024,
        on_receive: Callable[[Received | Sent], object] | None = None,
        reconnect_interval: float = 1.0,
        read_timeout: float | None = 0.05,
        fail_fast: bool = True,
        prompts: bytes = b"",
        tap: Tap | None = None,
        opener: Callable[..., serial.SerialBase] = serial.serial_for_url,
    ) -> None:
        self.url = url
        self.tap = tap
        self.settings = SerialSettings(baudrate, bytesize, parity, stopbits)
        self.name = name or self.kind
        # a Clock times and paces everything; a bare function of time (tests) only stamps arrivals
        self._sched: Clock = clock if hasattr(clock, "condition") else MONOTONIC
        self.clock: Callable[[], float] = clock.now if hasattr(clock, "condition") else clock
        self.opener = opener
        self.reconnect_interval = float(reconnect_interval)
        self.read_timeout = None if read_timeout is None else float(read_timeout)  # None: close() cancels
        self.fail_fast = fail_fast
        self.on_receive = on_receive
        self.queue: queue.Queue[Received | Sent] | None = queue.Queue(queue_size) if queue_size > 0 else None
        self._reader = NmeaReader(require_checksum=require_checksum, max_length=max_length, prompts=prompts)
        self._changed = self._sched.condition()  # notified after every chunk that was read
        self._lock = self._changed
        self._write_lock = threading.Lock()
        self._publish_lock = threading.Lock()
        self._stop = self._sched.event()
        self._thread: threading.Thread | None = None
        self._port: serial.SerialBase | None = None
        self._latest: dict[type, tuple[object, float]] = {}
        self.dropped = 0
        self.callback_errors = 0
        self.open_count = 0
        self.disconnects = 0
        self.last_error: str | None = None

    # -- lifecycle ------------------------------------------------------------------------------------------
    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Open the port (raising DeviceError if ``fail_fast`` and it cannot be opened) and start reading."""
        if self._thread is not None:
            return
        self._stop.clear()
        if self.fail_fast:
            self._open()
        self._thread = self._sched.start_thread(self._run, f"{self.name} reader")

    def close(self, timeout: float = 2.0) -> None:
        """Stop the reader thread and close the port. Safe to call twice."""
        self._stop.set()
        port = self._port
        if port is not None:
            try:
                port.cancel_read()
            except Exception:
                pass
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            self._sched.join(thread, timeout)
            if thread.is_alive():
                log.warning("%s: reader thread did not stop within %.1f s", self.name, timeout)
        self._close_port()

    # -- state ----------------------------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._port is not None

    @property
    def counts(self) -> dict[str, int]:
        """Framer and decoder counts (see :class:`~asvops.devices.nmea.NmeaReader`), plus queue drops."""
        with self._lock:
            c = self._reader.counts
        c["queue_dropped"] = self.dropped
        return c

    @property
    def recent_rejects(self) -> tuple[tuple[str, bytes], ...]:
        with self._lock:
            return self._reader.recent_rejects

    def latest_of(self, cls: type[T]) -> Sample[T] | None:
        """The newest message of class ``cls`` with its arrival time and current age, or None."""
        with self._lock:
            item = self._latest.get(cls)
        if item is None:
            return None
        value, t = item
        return Sample(value, t, self.clock() - t)  # type: ignore[arg-type]

    def wait_for(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait (clock seconds) until ``predicate()`` holds, re-checking after every chunk read; True if it
        did."""
        with self._changed:
            return bool(self._changed.wait_for(predicate, timeout))

    # -- writing --------------------------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        """Write ``data`` to the port (raises DeviceError if it is not open or the write fails)."""
        port = self._port
        if port is None:
            raise DeviceError(f"{self.name} on {self.url!r}: not connected ({self.last_error or 'not open'})")
        try:
            with self._write_lock:
                port.write(data)
        except (serial.SerialException, OSError, ValueError) as e:
            raise DeviceError(f"{self.name} on {self.url!r}: write failed: {e}") from e
        self._publish(Sent(self.clock(), self.name, bytes(data)))

    def _set_baudrate(self, baudrate: int) -> None:
        """Use ``baudrate`` from now on, on the open port and for every reopen."""
        self.settings = replace(self.settings, baudrate=baudrate)
        port = self._port
        if port is not None:
            try:
                port.baudrate = baudrate
            except (serial.SerialException, OSError, ValueError) as e:
                raise DeviceError(f"{self.name} on {self.url!r}: cannot set {baudrate} baud: {e}") from e

    # -- the reader thread ----------------------------------------------------------------------------------
    def _open(self) -> None:
        port = open_port(self.url, self.settings, timeout=self.read_timeout, device=self.name, opener=self.opener)
        if self.tap is not None:
            port = TappedPort(port, self.tap)
        with self._lock:
            self._reader.reset()
            self._port = port
            self.open_count += 1
        if self.open_count > 1:
            log.info("%s: port %r reopened", self.name, self.url)

    def _close_port(self) -> None:
        with self._lock:
            port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:
                pass

    def _run(self) -> None:
        while not self._stop.is_set():
            port = self._port
            if port is None:
                try:
                    self._open()
                except DeviceError as e:
                    self.last_error = str(e)
                    self._stop.wait(self.reconnect_interval)
                continue
            try:
                data = read_some(port)
            except (serial.SerialException, OSError, TypeError, AttributeError) as e:
                # TypeError/AttributeError: pyserial's fd was closed under it by close()
                if self._stop.is_set():
                    break
                self._disconnected(e)
                continue
            if data:
                self._handle(data, self.clock())
        self._close_port()

    def _disconnected(self, error: Exception) -> None:
        self.last_error = f"{self.name} on {self.url!r}: {error}"
        self.disconnects += 1
        log.warning("%s: port lost (%s); retrying every %.1f s", self.name, error, self.reconnect_interval)
        self._close_port()
        with self._changed:
            self._changed.notify_all()
        self._stop.wait(self.reconnect_interval)

    def _handle(self, data: bytes, t: float) -> None:
        # line by line, so the first sentence of a burst (a GPS epoch's GGA) is out before the rest is parsed
        start = 0
        while start < len(data):
            end = data.find(b"\n", start) + 1 or len(data)
            with self._changed:
                decoded = self._reader.feed(data[start:end])
                for d in decoded:
                    if d.message is not None:
                        self._latest[type(d.message)] = (d.message, t)
                self._on_chunk(decoded, t)
                self._changed.notify_all()
            for d in decoded:
                self._publish(Received(t, self.name, d.sentence, d.message))
            start = end

    def _on_chunk(self, decoded: list, t: float) -> None:
        """Hook for subclasses, called under the lock after each chunk."""

    def _publish(self, item: Received | Sent) -> None:
        q = self.queue
        if q is not None:
            with self._publish_lock:
                while True:
                    try:
                        q.put_nowait(item)
                        break
                    except queue.Full:
                        try:
                            q.get_nowait()
                            self.dropped += 1
                        except queue.Empty:
                            pass
        cb = self.on_receive
        if cb is not None:
            try:
                cb(item)
            except Exception:
                self.callback_errors += 1
                log.exception("%s: on_receive callback failed", self.name)

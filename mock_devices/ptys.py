"""Pseudo-terminal pairs, and the one server that puts an emulator behind one.

The emulator holds the raw master end, a driver opens the slave path like a port. Every emulator in
:mod:`mock_devices` is a pure state machine with the same three calls (:class:`Emulator`), so one
:class:`PtyServer` serves any of them; the mock vessel (:mod:`mock_devices.vessel`) serves several in its own
loop but reads and writes its masters with the same :meth:`Pty.read` / :meth:`Pty.write`.
"""

from __future__ import annotations

import errno
import os
import select
import threading
import time
import tty
from dataclasses import dataclass
from typing import Callable, Protocol

__all__ = ["Emulator", "Pty", "PtyServer", "append_capped", "open_pty"]

LOG_CAP = 1 << 16  # bytes of a byte log kept (the latest)


def append_capped(log: bytearray, data: bytes, cap: int = LOG_CAP) -> None:
    """Append ``data`` to ``log``, keeping the latest ``cap`` bytes once it passes twice that (trimming in
    halves keeps appends cheap while a long run cannot grow the log without bound)."""
    log += data
    if len(log) > 2 * cap:
        del log[:-cap]


@dataclass
class Pty:
    """One pty pair. ``path`` is what a driver opens (``serial_for_url(path)``); ``master`` is the emulator's fd.

    :meth:`read` and :meth:`write` are for a master set non-blocking (``os.set_blocking(master, False)``): an
    emulator must never wait on a driver."""

    master: int
    slave: int
    path: str

    def read(self, n: int = 4096) -> bytes:
        """What the driver has written, up to ``n`` bytes; ``b""`` when there is nothing, and also on EIO, which a
        master reports while no slave is open (nothing can have been written then)."""
        try:
            return os.read(self.master, n)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as e:
            if e.errno == errno.EIO:
                return b""
            raise

    def write(self, data: bytes) -> int:
        """Write ``data`` without waiting; returns how many bytes the pty took. The rest is the caller's to drop:
        a full buffer means nobody is reading, and a real device's UART would overrun the same way (EIO: no
        slave open, nobody to read it at all)."""
        try:
            return os.write(self.master, data)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError as e:
            if e.errno in (errno.EIO, errno.EAGAIN):
                return 0
            raise

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def open_pty() -> Pty:
    """A new pty pair with both ends raw, so no echo and no CR/LF translation corrupt the bytes."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    return Pty(master=master, slave=slave, path=os.ttyname(slave))


class Emulator(Protocol):
    """A device as a pure state machine, on its caller's clock (seconds; it reads no clock and no port).

    ``boot(now)``: power-up, returns what the device prints then. ``feed(data, now)``: bytes the host wrote,
    returns the device's reply. ``tick(now)``: returns what the device sends of its own accord by ``now``
    (periodic output, watchdog reports)."""

    def boot(self, now: float) -> bytes: ...

    def feed(self, data: bytes, now: float) -> bytes: ...

    def tick(self, now: float) -> bytes: ...


class PtyServer:
    """Serve one emulator on the master end of a pty in a daemon thread; a driver opens :attr:`path`.

    :meth:`start` boots the emulator at t = 0; then the thread polls the master every ``tick_period`` s: bytes
    the driver wrote go to ``feed`` and its reply is written back, then ``tick``'s output is written, with t =
    ``clock()`` minus the start time (so a GPS's epochs fall at t = 0, 1/rate, …, and its UTC time is its
    ``utc0`` + t). Writes never block: output nobody reads is dropped once the pty buffer is full and counted
    in :attr:`dropped_bytes`, as a UART would overrun, rather than stalling the emulator.

    ``rx`` / ``tx`` log the latest 64 KiB the driver wrote / the emulator sent (dropped bytes included).
    :attr:`lock` is held while the emulator runs: hold it to read or change the emulator's state consistently
    (e.g. fault hooks). ``pty``: serve on this pty (default: a new one, closed by :meth:`close`).
    """

    def __init__(self, emulator: Emulator, *, pty: Pty | None = None, clock: Callable[[], float] = time.monotonic,
                 tick_period: float = 0.005) -> None:
        self.emulator = emulator
        self.pty = pty or open_pty()
        self._own_pty = pty is None
        self.clock = clock
        self.tick_period = tick_period
        self.lock = threading.Lock()
        self.rx = bytearray()
        self.tx = bytearray()
        self.dropped_bytes = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = 0.0
        os.set_blocking(self.pty.master, False)

    @property
    def path(self) -> str:
        return self.pty.path

    def start(self) -> PtyServer:
        """Boot the emulator and start serving (once; later calls do nothing). Returns the server."""
        if self._thread is not None:
            return self
        with self.lock:
            self._t0 = self.clock()
            self._write(self.emulator.boot(0.0))
        self._thread = threading.Thread(target=self._run, name=f"pty-{type(self.emulator).__name__}", daemon=True)
        self._thread.start()
        return self

    def _write(self, data: bytes) -> None:
        if data:
            append_capped(self.tx, data)
            self.dropped_bytes += len(data) - self.pty.write(data)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready = select.select([self.pty.master], [], [], self.tick_period)[0]
                data = self.pty.read() if ready else b""
            except (OSError, ValueError):  # the pty is gone (closed under us)
                return
            if ready and not data:  # readable yet empty: no slave open (EIO); do not spin on it
                self._stop.wait(self.tick_period)
            with self.lock:
                now = self.clock() - self._t0
                if data:
                    append_capped(self.rx, data)
                    self._write(self.emulator.feed(data, now))
                self._write(self.emulator.tick(now))

    def stop(self) -> None:
        """Stop the thread (the pty stays open)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        """Stop, and close the pty if the server opened it."""
        self.stop()
        if self._own_pty:
            self.pty.close()

    def __enter__(self) -> PtyServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

"""Recorded serial bytes played back into pseudo-terminals, on the recording's own time scale.

:class:`PtyReplay` opens one pty per stream (``gps``, ``compass``, …) and, in :meth:`PtyReplay.run`, writes each
recorded chunk to the pty's master end at ``(t − t_first) / speed`` seconds after the run started, so any
reader that opens the slave path (``asvops devices monitor``, ``serial_for_url(path)``, the loop itself) sees
the bytes as the port delivered them, at the pace they came (``t_first`` is the earliest time of all streams,
so the streams keep their relative timing). Both ends are raw (no echo, no CR/LF translation): the bytes read
are exactly the bytes recorded.

Schedule. The due times are computed from the start of the run, never from the previous write (a deadline
schedule): sleeping late delays one write, it does not shift the rest. A chunk whose time is earlier than the
one before it in its stream is written right after it (the bytes of a stream keep their order). With
``speed=math.inf`` everything is due at once and written as fast as the readers take it.

When nobody listens. A pty holds about 20 kB in the master-to-slave direction, and a real serial line holds
nothing: bytes that are not read are gone. The replay never blocks on a pty (the master is non-blocking) and
keeps the line fresh:

- what a full pty does not take is kept back and retried every few milliseconds; bytes kept back for longer
  than ``max_delay_s`` after they were due are given up (dropped, never written), except at infinite speed,
  where nothing is ever late;
- a stream whose readers have not taken anything for ``max_delay_s`` while bytes wait in its pty (no reader, a
  stopped one) is judged unread: the waiting bytes and those kept back are discarded, so a reader that opens
  the port later starts with fresh data, not with a burst of old data;
- bytes a reader writes to the port (commands, configuration) are read from the master and thrown away, so a
  reader never blocks on writing either.

``dropped`` counts, per stream, every recorded byte that did not reach a reader (given up or discarded), so the
bytes delivered are ``sizes − dropped`` once :meth:`~PtyReplay.run` has finished. It finishes when every chunk is
written and every pty has been read empty (or judged unread): with no reader at all that is at most about
twice ``max_delay_s`` after the last chunk is due.

The clock and the sleep are injectable (``clock`` gives seconds, ``sleep(seconds)`` waits), so tests can drive
the schedule on a fake clock. Devices code: this module imports nothing of the runtime, CLI or recording.
"""

from __future__ import annotations

import errno
import fcntl
import logging
import math
import os
import re
import select
import struct
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Self

from asvops.errors import DeviceError, InputError

__all__ = ["PtyReplay"]

log = logging.getLogger(__name__)

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\Z")  # also a safe file name for the link
_SLICE_S = 0.05  # longest single wait: a set stop is noticed within this (real runs)
_RETRY_S = 0.005  # retry interval while bytes are kept back from a full pty
_PROGRESS_S = 0.1  # at most this often to on_progress
_READ_SIZE = 65536
_INQ = struct.Struct("i")


def _inq(fd: int) -> int:
    """Bytes waiting to be read on a tty (FIONREAD)."""
    return _INQ.unpack(fcntl.ioctl(fd, termios.FIONREAD, b"\0" * _INQ.size))[0]


def _nonblocking(fd: int) -> None:
    fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) | os.O_NONBLOCK)


class _Stream:
    """One pty and its counters."""

    def __init__(self, name: str, size: int) -> None:
        self.name = name
        self.size = size
        self.master = -1
        self.slave = -1  # kept open by us: the pty lives (and stays raw) while readers come and go
        self.path = ""
        self.link: Path | None = None
        self.backlog: deque[list] = deque()  # [due time, bytes not yet written]
        self.written = 0
        self.dropped = 0
        self.received = 0
        self.last_alive = 0.0
        self.prev_inq = 0

    def open(self) -> None:
        self.master, self.slave = os.openpty()
        for fd in (self.master, self.slave):
            tty.setraw(fd)
            _nonblocking(fd)  # our slave descriptor only: a reader's own open is unaffected
        self.path = os.ttyname(self.slave)
        self.poller = select.poll()
        self.poller.register(self.slave, select.POLLIN)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self.slave = -1


class PtyReplay:
    """Play ``streams`` ({name: [(t seconds, bytes), …]}) into one pty each (see the module docstring).

    ``speed`` scales time (2.0: twice as fast; ``math.inf``: no waiting). ``link_dir``: also make symlinks
    ``link_dir/<name>`` → the pty (an existing symlink there is replaced; anything else is an error), removed
    again by :meth:`close`. ``max_delay_s``: how long bytes may wait for a reader before they are dropped.
    ``clock``/``sleep``: time source and wait, for tests.

    Attributes (dicts by stream name): :attr:`paths` (what readers open), :attr:`links`, :attr:`sizes` (bytes
    per stream), :attr:`written` (bytes put into the pty), :attr:`dropped` (bytes that reached no reader),
    :attr:`received` (bytes readers wrote to the port, thrown away). A context manager: ``with PtyReplay(…)
    as r: r.run()`` closes the ptys at the end.
    """

    def __init__(self, streams: Mapping[str, Sequence[tuple[float, bytes]]], speed: float = 1.0,
                 link_dir: str | os.PathLike | None = None, *, max_delay_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] | None = None) -> None:
        try:
            speed = float(speed)
        except (TypeError, ValueError):
            raise InputError(f"speed: expected a positive number, got {speed!r}") from None
        if not speed > 0:  # also NaN
            raise InputError(f"speed: expected a positive number (or inf), got {speed!r}")
        try:
            max_delay_s = float(max_delay_s)
        except (TypeError, ValueError):
            raise InputError(f"max_delay_s: expected a positive number of seconds, got {max_delay_s!r}") from None
        if not 0 < max_delay_s < math.inf:
            raise InputError(f"max_delay_s: expected a positive number of seconds, got {max_delay_s!r}")
        if not isinstance(streams, Mapping):
            raise InputError(f"streams: expected a mapping of name to [(t, bytes), …], got {type(streams).__name__}")

        self._speed = speed
        self._max_delay = max_delay_s
        self._clock = clock
        self._sleep = sleep
        self._streams: dict[str, _Stream] = {}
        items: list[tuple[float, int, str, bytes]] = []  # (time, order, stream, bytes)
        for name, chunks in streams.items():
            if not isinstance(name, str) or not _NAME_RE.match(name):
                raise InputError(f"streams: a stream name must be letters, digits, '_', '-' or '.', starting with "
                                 f"a letter or digit (it names the link), got {name!r}")
            prev = -math.inf
            size = 0
            for i, chunk in enumerate(chunks):
                try:
                    t, data = chunk
                    t = float(t)
                    data = bytes(data)
                except (TypeError, ValueError):
                    raise InputError(f"streams[{name!r}][{i}]: expected (t seconds, bytes), got {chunk!r:.80}") \
                        from None
                if not math.isfinite(t):
                    raise InputError(f"streams[{name!r}][{i}]: time must be finite, got {t!r}")
                prev = max(prev, t)  # a stream's bytes keep their order even if its clock stepped back
                items.append((prev, len(items), name, data))
                size += len(data)
            self._streams[name] = _Stream(name, size)
        items.sort()
        self._schedule = [(t, name, data) for t, _, name, data in items]
        self._t_first = self._schedule[0][0] if self._schedule else 0.0
        self._duration = self._schedule[-1][0] - self._t_first if self._schedule else 0.0

        self._closed = False
        self._stop = threading.Event()  # set by close()
        self._idle = threading.Event()  # clear while run() is running
        self._idle.set()
        self._lock = threading.Lock()
        try:
            for s in self._streams.values():
                s.open()
            if link_dir is not None:
                self._make_links(Path(link_dir))
        except BaseException as exc:
            self.close()
            if isinstance(exc, OSError):
                raise DeviceError(f"cannot open a pty for the replay: {exc}") from None
            raise

    # -------------------------------------------------------------------------------------------- queries
    @property
    def paths(self) -> dict[str, str]:
        """{name: slave path}: the port a reader opens."""
        return {n: s.path for n, s in self._streams.items()}

    @property
    def links(self) -> dict[str, Path]:
        return {n: s.link for n, s in self._streams.items() if s.link is not None}

    @property
    def sizes(self) -> dict[str, int]:
        return {n: s.size for n, s in self._streams.items()}

    @property
    def written(self) -> dict[str, int]:
        return {n: s.written for n, s in self._streams.items()}

    @property
    def dropped(self) -> dict[str, int]:
        return {n: s.dropped for n, s in self._streams.items()}

    @property
    def received(self) -> dict[str, int]:
        return {n: s.received for n, s in self._streams.items()}

    @property
    def duration_s(self) -> float:
        """Recorded time from the first chunk to the last (s, before scaling by ``speed``)."""
        return self._duration

    # -------------------------------------------------------------------------------------------- links
    def _make_links(self, root: Path) -> None:
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DeviceError(f"{root}: cannot create the folder for the port links: {exc.strerror or exc}") \
                from None
        for s in self._streams.values():
            link = root / s.name
            if link.exists() and not link.is_symlink():
                raise DeviceError(f"{link}: exists and is not a symlink; remove it or choose another link folder")
            tmp = root / f".{s.name}.{os.getpid()}.{id(self):x}.tmp"
            try:
                if tmp.is_symlink():
                    tmp.unlink()
                os.symlink(s.path, tmp)
                os.replace(tmp, link)  # atomic: a stale link from an earlier replay is swapped, not removed first
            except OSError as exc:
                try:
                    tmp.unlink()
                except OSError:
                    pass
                raise DeviceError(f"{link}: cannot link it to {s.path}: {exc.strerror or exc}") from None
            s.link = link

    def _remove_links(self) -> None:
        for s in self._streams.values():
            if s.link is None:
                continue
            try:
                if os.readlink(s.link) == s.path:  # only our own link: another replay may have taken the name
                    os.unlink(s.link)
            except OSError:
                pass
            s.link = None

    # -------------------------------------------------------------------------------------------- the run
    def _due(self, start: float, t: float) -> float:
        return start if math.isinf(self._speed) else start + (t - self._t_first) / self._speed

    def _write(self, s: _Stream, now: float) -> None:
        """Write what the pty takes of ``s``'s backlog; give up bytes waiting longer than max_delay_s."""
        while s.backlog:
            due, data = s.backlog[0]
            if now - due > self._max_delay and not math.isinf(self._speed):  # too late to be worth sending
                s.dropped += len(data)
                s.backlog.popleft()
                continue
            try:
                n = os.write(s.master, data)
            except BlockingIOError:
                return
            except OSError as exc:
                raise DeviceError(f"replay {s.name} ({s.path}): writing to the pty failed: {exc}") from None
            s.written += n
            if n < len(data):
                s.backlog[0][1] = data[n:]
                return
            s.backlog.popleft()

    def _drain_master(self, s: _Stream) -> None:
        """Throw away what readers wrote to the port, so their writes never block."""
        for _ in range(64):
            try:
                data = os.read(s.master, _READ_SIZE)
            except BlockingIOError:
                return
            except OSError as exc:  # EIO: no slave open (cannot happen while we hold ours)
                if exc.errno != errno.EIO:
                    log.debug("replay %s: reading the master: %s", s.name, exc)
                return
            if not data:
                return
            s.received += len(data)

    @staticmethod
    def _queued(s: _Stream) -> int:
        """Bytes waiting for a reader in ``s``'s pty. The kernel hands written bytes on to the reader's queue a
        moment later (a work item); polling the tty first finishes that hand-over, so the count is exact."""
        try:
            s.poller.poll(0)
            return _inq(s.slave)
        except OSError:
            return 0

    def _discard(self, s: _Stream) -> None:
        """Nobody has read ``s`` for max_delay_s: throw away what waits in its pty, counting every byte."""
        discarded = 0
        while discarded < s.written:  # bounded: no more than was ever written can be waiting
            try:
                data = os.read(s.slave, _READ_SIZE)
            except OSError:  # BlockingIOError: empty now
                break
            if not data:
                break
            discarded += len(data)
        s.dropped += discarded
        if discarded:
            log.info("replay %s: nobody read it for %.2g s; %d bytes discarded", s.name, self._max_delay, discarded)

    def _wait(self, seconds: float, stop: threading.Event | None) -> None:
        if self._sleep is not None:
            self._sleep(seconds)
        elif stop is not None:
            stop.wait(seconds)
        else:
            self._stop.wait(seconds)

    def run(self, stop: threading.Event | None = None,
            on_progress: Callable[[float, float], None] | None = None) -> None:
        """Play every stream once (see the module docstring); returns when all is written and read (or
        dropped), or soon after ``stop`` is set or :meth:`close` is called from another thread.

        ``on_progress(position_s, duration_s)``: recorded seconds played so far and in all, at most ten times
        a second and once at the end."""
        with self._lock:
            if self._closed:
                raise DeviceError("replay: the ptys are closed")
            if not self._idle.is_set():
                raise DeviceError("replay: run() is already running")
            self._idle.clear()
        try:
            self._run(stop, on_progress)
        finally:
            self._idle.set()

    def _run(self, stop: threading.Event | None, on_progress: Callable[[float, float], None] | None) -> None:
        clock = self._clock
        schedule = self._schedule
        streams = list(self._streams.values())
        start = clock()
        for s in streams:
            s.last_alive = start
            s.prev_inq = 0
        k = 0
        position = 0.0
        last_report = -math.inf
        while not self._stop.is_set() and not (stop is not None and stop.is_set()):
            now = clock()
            while k < len(schedule):
                t, name, data = schedule[k]
                due = self._due(start, t)
                if due > now:
                    break
                s = self._streams[name]
                if data:
                    s.backlog.append([due, data])
                position = t - self._t_first
                k += 1
            waiting = False
            for s in streams:
                # readers are alive if the queue shrank since our last write (nothing else shrinks it)
                queued = self._queued(s)
                if queued == 0 or queued < s.prev_inq:
                    s.last_alive = now
                if s.backlog:
                    self._write(s, now)
                self._drain_master(s)
                queued = self._queued(s)
                if queued > 0 and now - s.last_alive > self._max_delay:
                    self._discard(s)
                    s.dropped += sum(len(d) for _, d in s.backlog)
                    s.backlog.clear()
                    s.last_alive = now
                    queued = self._queued(s)
                s.prev_inq = queued
                waiting = waiting or bool(s.backlog) or queued > 0
            if on_progress is not None and now - last_report >= _PROGRESS_S:
                on_progress(position, self._duration)
                last_report = now
            if k == len(schedule) and not waiting:
                break
            wait = _SLICE_S
            if k < len(schedule):
                wait = min(wait, self._due(start, schedule[k][0]) - now)
            if waiting:
                wait = min(wait, _RETRY_S)
            if wait > 0:
                self._wait(wait, stop)
        if on_progress is not None:
            on_progress(position, self._duration)

    # -------------------------------------------------------------------------------------------- closing
    def close(self) -> None:
        """Stop a running :meth:`run` (waiting up to 2 s for it), close every pty and remove the links. Readers
        see the port go away (a read error or end of file). Calling it again does nothing."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self._idle.wait(2.0)
        self._remove_links()
        for s in self._streams.values():
            s.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"PtyReplay({', '.join(f'{n}={s.path}' for n, s in self._streams.items())}, speed={self._speed:g})"

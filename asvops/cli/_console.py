"""The terminal: one stdout console, one stderr console, and the one way errors leave the program."""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
from collections.abc import Callable
from typing import NoReturn

from rich.console import Console
from rich.markup import escape

class StreamClosed(BrokenPipeError):
    """stdout or stderr was closed under us (``| head``, a dead SSH session)."""


class _Console(Console):
    def on_broken_pipe(self) -> None:
        # rich's own answer is to exit(1) from inside print, from whichever thread printed; the caller decides
        self.quiet = True
        raise StreamClosed(f"{'stderr' if self.stderr else 'stdout'} closed (broken pipe)")


out = _Console(highlight=False)
err = _Console(stderr=True, highlight=False)


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``code`` (2: the user's input is wrong)."""
    err.print(f"[bold red]error:[/] {escape(message)}", markup=True, soft_wrap=True)  # "[drag]" is text
    sys.exit(code)


def _jsonable(value: object) -> object:
    import numpy as np  # here: the console is imported by every command, numpy is not needed by all

    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def print_json(obj: object) -> None:
    """One JSON object on stdout, plain (no colour, no wrapping), so scripts can parse it."""
    write_line(sys.stdout, json.dumps(obj, default=_jsonable))


def write_line(stream, text: str) -> None:
    """``text`` and a newline on ``stream``, flushed; a closed pipe raises :class:`StreamClosed`."""
    try:
        stream.write(text + "\n")
        stream.flush()
    except BrokenPipeError:
        raise StreamClosed(f"{'stderr' if stream is sys.stderr else 'stdout'} closed (broken pipe)") from None


class Terminal:
    """Terminal output on its own thread, so that what shows a run can never hold the run up or stop it.

    ``submit(write)`` queues a write (a function that prints) and returns at once; a full queue (a pipe nobody
    reads, a slow SSH link) drops the write and counts it. The first write that fails (a closed pipe, a dead
    terminal, a closed stream), or :meth:`lose` (SIGHUP), switches output off for good and calls
    ``on_lost(why)`` once, from the thread that noticed.
    """

    def __init__(self, on_lost: Callable[[str], None] = lambda why: None, size: int = 64) -> None:
        self.on_lost = on_lost
        self.lost: str | None = None
        self.dropped = 0
        self._queue: queue.Queue = queue.Queue(maxsize=size)
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="terminal", daemon=True)
        self._thread.start()

    def submit(self, write: Callable[[], object]) -> None:
        if self.lost is not None:
            return
        try:
            self._queue.put_nowait(write)
        except queue.Full:
            self.dropped += 1

    def lose(self, why: str) -> None:
        with self._lock:
            if self.lost is not None:
                return
            self.lost = why
        self.on_lost(why)

    def flush(self, timeout: float = 2.0) -> None:
        """Wait (at most ``timeout`` s) until what was queued so far has been written."""
        done = threading.Event()
        self.submit(done.set)
        done.wait(timeout)

    def close(self, timeout: float = 2.0) -> None:
        """Finish the queued writes (waiting at most ``timeout`` s for a blocked stream), then stop."""
        try:
            self._queue.put(None, timeout=timeout)
        except queue.Full:
            return
        self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            write = self._queue.get()
            if write is None:
                return
            if self.lost is not None:
                continue
            try:
                write()
            except (OSError, ValueError) as exc:  # EPIPE, EIO, EBADF; ValueError: a closed file
                self.lose(str(exc) if isinstance(exc, StreamClosed) else
                          f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)


def silence_broken_streams() -> None:
    """After a stream has gone (a closed pipe, a hung-up terminal): point stdout and stderr at /dev/null where
    flushing them fails, so that leaving the program neither fails nor prints about it (the exit code stays
    the caller's)."""
    for stream in (sys.stdout, sys.stderr):
        if stream is None:
            continue
        try:
            stream.flush()
        except (OSError, ValueError):
            try:
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, stream.fileno())
                os.close(devnull)
            except (OSError, ValueError):
                pass

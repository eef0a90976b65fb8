"""The run recorder: one MCAP file per run, written by a thread behind a bounded queue.

:meth:`Recorder.write` never blocks and never raises for I/O: it hands ``(topic, log time, dict)`` to a
``queue.Queue`` with ``put_nowait``; :meth:`Recorder.write_later` hands over instead a function that builds a
cycle's messages from the loop's own (immutable) values, so that building them costs the loop nothing; when the queue is full the message is dropped and counted, and the count is
written as a warning on ``/events`` as soon as the writer catches up (and in the summary). The writer thread
serialises each dict (compact JSON, by orjson), registers the schema and channel of a topic on first use and
writes with the ``mcap`` library.

Times. ``log_time`` is when the run recorded the message, on the run's one clock; ``publish_time`` is when it
was measured, where that is earlier (a fix, a heading), else the log time. Each channel's ``sequence`` counts
its messages from 1. The writer puts messages in log-time order: it holds each one until a message
``reorder_window_s`` newer (in log time) has been handed over, or the file is closed, and writes the held ones
oldest first (ties in hand-over order); a flush writes what was handed over by the flush before it. Several threads hand messages over, each a little after the time it
stamps, so the order they arrive in is not quite the order of their times; a message more than the window
late is still written (at once) and counted as ``late`` in the summary, with the largest lateness.

Durability. The file is written in small chunks: every ``flush_interval_s`` the chunk in progress is closed,
handed to the OS and (``fsync=True``, the default) forced to the disk. A process killed with SIGKILL, or a
power cut, therefore loses about the last two flush intervals; :func:`asvops.recording.open_recording` salvages the
rest by reading the records one by one up to the damage. The header, the metadata record and the attachments
(profile and mission files) are written and flushed before the first message, so even a run that dies at once
leaves a recording that says what it was.

Failure. If writing fails (full disk, EIO, a yanked USB stick) the writer thread stops, ``failed`` becomes True
and ``error`` says what happened; ``write`` keeps returning at once (counting drops) and ``close`` does not raise.
The loop is expected to watch ``failed`` and stop the vessel.
"""

from __future__ import annotations

import errno
import heapq
import io
import json
import logging
import math
import os
import queue
import re
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import IO, Any

import numpy as np
import orjson
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from asvops import __version__
from asvops.errors import InputError, RecordingError
from asvops.recording import topics as T

log = logging.getLogger(__name__)

DEFAULT_QUEUE_SIZE = 20_000
"""About 20 s of a 50 Hz loop writing ~20 messages a cycle: room for a long disk stall, ~40 MB at worst."""
DEFAULT_CHUNK_SIZE = 512 * 1024
DEFAULT_REORDER_WINDOW_S = 0.25
"""Log time a message is held for older ones: a loop cycle's messages are stamped with its tick but handed over
after its step (≤ a few ms); a reader thread's bytes are stamped as they are read."""
_GATHER_S = 0.002
"""When the writer has caught up it sleeps this long before it waits for the next message, so that a few gather:
waking up for each one (a futex, then the interpreter lock taken back from the loop's threads) costs about as
much as writing it. Nothing waits for that: every message is held for the reorder window anyway, and a flush
or the close is at most this late."""
_STOP = object()
_BUILD = object()  # the topic of a write_later item: its message is the function that builds the messages
_SEPARATORS = (",", ":")
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def _default(obj: Any) -> Any:
    """JSON for numpy scalars and arrays (json already writes float64 exactly: it is a float)."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (tuple, set, frozenset)):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _sanitise(obj: Any) -> Any:
    """``obj`` with numpy turned into Python and every non-finite float replaced by None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _sanitise(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_sanitise(v) for v in obj]
    if isinstance(obj, (np.generic, np.ndarray)):
        return _sanitise(obj.tolist())
    return obj


def _encode_json(message: Any) -> tuple[bytes, bool]:
    """:func:`encode` by the standard library: the reference for what a message is written as."""
    try:
        return json.dumps(message, separators=_SEPARATORS, allow_nan=False, default=_default).encode(), False
    except ValueError:
        clean = _sanitise(message)
        return json.dumps(clean, separators=_SEPARATORS, allow_nan=False, default=_default).encode(), True


# orjson writes a message as json does (keys in order, each float as the shortest text that reads back to it,
# though not always in json's notation: 0.000064 for 6.4e-05; other characters as UTF-8 instead of \u escapes),
# 7-8x faster, except that it writes a non-finite float as null where json raises, and refuses what json writes
# otherwise: an integer past 64 bits, a key that is not a str, a lone surrogate, nesting past 255. Subclasses of
# str, int, dict and list (an OrderedDict's order is not its storage order) are passed to _default, which
# refuses them, and numpy goes through _default too: with OPT_SERIALIZE_NUMPY a float32 would be written as its
# shortest float32 text (0.1), where json writes the double it is (0.10000000149011612), and the builders make
# no numpy anyway. Left different: an Enum and a UUID, which json refuses, orjson writes (as its value, as text).
_ORJSON_OPTIONS = orjson.OPT_PASSTHROUGH_SUBCLASS | orjson.OPT_PASSTHROUGH_DATACLASS | orjson.OPT_PASSTHROUGH_DATETIME


def encode(message: Any) -> tuple[bytes, bool]:
    """Compact JSON bytes of ``message`` and whether non-finite floats had to be replaced by null.

    By orjson; by json (:func:`_encode_json`) where orjson refuses the message or may have hidden a NaN: the
    output holds ``null``, as a None or the word in a string would, which the builders do not write (none in
    90 000 messages of three missions), so ``replaced`` is json's answer and the bytes json's."""
    try:
        data = orjson.dumps(message, default=_default, option=_ORJSON_OPTIONS)
    except orjson.JSONEncodeError:
        return _encode_json(message)
    if b"null" in data:
        return _encode_json(message)
    return data, False


def _nanoseconds(value: Any) -> int | None:
    """``value`` as MCAP nanoseconds (an int in [0, 2**64)), or None."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        return None
    t = int(value)
    return t if 0 <= t < 2**64 else None


# ------------------------------------------------------------------------------------------------ file names

def _safe_name(text: str, limit: int = 64) -> str:
    s = re.sub(r"[^A-Za-z0-9_-]+", "_", str(text)).strip("_-")
    return s[:limit].rstrip("_-") or "run"


def run_file_name(start_utc: datetime, mission_name: str) -> str:
    """``YYYYmmdd-HHMMSS-<mission>.mcap`` from the run's start (a naive datetime is taken as UTC) and the mission
    name reduced to ``[A-Za-z0-9_-]`` (other runs of characters become ``_``)."""
    if start_utc.tzinfo is not None:
        start_utc = start_utc.astimezone(timezone.utc)
    return f"{start_utc:%Y%m%d-%H%M%S}-{_safe_name(mission_name)}.mcap"


def _nofollow_opener(path: str, flags: int) -> int:
    return os.open(path, flags | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0), 0o644)


def log_folder(log_dir: str | os.PathLike) -> Path:
    """``log_dir`` created if missing and resolved; RecordingError if it cannot be, or is not a folder."""
    try:
        root = Path(log_dir).expanduser()
        root.mkdir(parents=True, exist_ok=True)
        root = root.resolve(strict=True)
    except OSError as exc:
        raise RecordingError(f"log folder {log_dir}: cannot be created or opened: {exc}") from None
    if not root.is_dir():
        raise RecordingError(f"log folder {root}: exists but is not a folder")
    return root


def open_in_log_dir(log_dir: str | os.PathLike, name: str) -> IO[bytes]:
    """A new file ``name`` directly inside ``log_dir``, opened for binary writing (``.name`` is its path).

    ``log_dir`` is created if missing and may itself be a symlink (it is resolved first). ``name`` must be a file
    name, or an absolute path whose folder is ``log_dir``: no ``..``, no sub-folders, nothing outside. The file is
    created exclusively and without following a symlink, so an existing file (or a planted symlink) is never
    written through: a suffix ``-1``, ``-2``, … is added instead.
    """
    root = log_folder(log_dir)
    p = Path(name)
    if not name or ".." in p.parts or "\0" in name:
        raise RecordingError(f"recording name {name!r}: expected a plain file name inside {root}")
    if p.is_absolute():
        try:
            parent = p.parent.resolve(strict=True)
        except OSError:
            parent = None
        if parent != root:
            raise RecordingError(f"recording name {name!r}: outside the log folder {root}; expected a file "
                                 f"name inside it")
        p = Path(p.name)
    if len(p.parts) != 1 or p.name in ("", "."):
        raise RecordingError(f"recording name {name!r}: expected a plain file name inside {root}, "
                             f"not a sub-folder")
    stem, suffix = (p.stem, p.suffix) if p.suffix else (p.name, "")
    for i in range(1000):
        candidate = root / (p.name if i == 0 else f"{stem}-{i}{suffix}")
        try:
            return open(candidate, "xb", opener=_nofollow_opener)
        except FileExistsError:
            continue
        except OSError as exc:
            if exc.errno == errno.ELOOP:  # a symlink where the file should go (O_NOFOLLOW without O_EXCL)
                continue
            raise RecordingError(f"recording {candidate}: cannot be created: {exc}") from None
    raise RecordingError(f"recording {root / p.name}: it and 999 suffixed names already exist")


# ---------------------------------------------------------------------------------------------------- Recorder

class Recorder:
    """Records one run to an MCAP file (see the module docstring).

    ``path`` is a file to create (never an existing one) or an open binary stream (e.g. from
    :func:`open_in_log_dir`), which the recorder then owns and closes. ``metadata`` goes into the ``asvops``
    metadata record (all strings; ``asvops_version`` and ``start_time`` are filled in when missing);
    ``attachments`` are ``(name, bytes, media_type)`` stored verbatim. ``clock`` gives the log time (ns) of what
    the recorder writes itself (attachments, drop warnings, the summary); ``flush_interval_s`` bounds what a crash
    loses. ``compression`` is ``"zstd"``, ``"lz4"`` or ``"none"``; ``chunked=False`` writes every message as a
    top-level record instead of in chunks (bigger file, no index; same durability). ``tee(topic, log_time_ns,
    json_bytes)`` is called on the writer thread with each message written (the live view); if it raises, it is
    switched off with a warning on ``/events`` and the recording goes on.
    """

    def __init__(self, path: str | os.PathLike | IO[bytes], *, metadata: Mapping[str, str],
                 attachments: Iterable[tuple[str, bytes, str]] = (), queue_size: int = DEFAULT_QUEUE_SIZE,
                 flush_interval_s: float = 1.0, clock: Callable[[], int] = time.time_ns, fsync: bool = True,
                 compression: str = "zstd", chunked: bool = True, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 close_timeout_s: float = 30.0, reorder_window_s: float = DEFAULT_REORDER_WINDOW_S,
                 tee: Callable[[str, int, bytes], None] | None = None) -> None:
        if not (isinstance(flush_interval_s, (int, float)) and 0 < flush_interval_s < math.inf):
            raise InputError(f"flush_interval_s: expected a positive number of seconds, got {flush_interval_s!r}")
        if not (isinstance(reorder_window_s, (int, float)) and 0 <= reorder_window_s < math.inf):
            raise InputError(f"reorder_window_s: expected seconds >= 0, got {reorder_window_s!r}")
        if int(queue_size) < 1:
            raise InputError(f"queue_size: expected at least 1, got {queue_size!r}")
        if compression not in _COMPRESSION:
            raise InputError(f"compression: expected one of {', '.join(_COMPRESSION)}, got {compression!r}")
        meta = {str(k): v for k, v in metadata.items()}
        bad = {k: v for k, v in meta.items() if not isinstance(v, str)}
        if bad:
            raise InputError(f"metadata: values must be strings, got {bad!r}")
        atts = []
        for item in attachments:
            try:
                a_name, a_data, a_type = item
            except (TypeError, ValueError):
                raise InputError(f"attachments: expected (name, bytes, media_type), got {item!r}") from None
            atts.append((str(a_name), bytes(a_data), str(a_type)))

        self._clock = clock
        self._flush_interval = float(flush_interval_s)
        self._fsync = bool(fsync)
        self._close_timeout = float(close_timeout_s)
        self._queue: queue.Queue = queue.Queue(maxsize=int(queue_size))
        self._lock = threading.Lock()  # guards the drop counter (several threads write)
        self._dropped = 0
        self._dropped_reported = 0
        self._rejected = 0
        self._nonfinite = 0
        self._messages = 0
        self._bytes = 0
        self._size = 0
        self._topic_counts: dict[str, int] = {}
        self._window_ns = int(round(reorder_window_s * 1e9))
        self._held: list[tuple[int, int, int, int, bytes]] = []  # (log, hand-over no., channel, publish, data)
        self._handed = 0
        self._newest = -1  # newest log time handed over
        self._released = -1  # newest log time written
        self._late = 0
        self._flush_mark = -1
        self._tee = tee
        self._tee_failure: str | None = None
        self._max_late_ns = 0
        self._channels: dict[str, int] = {}
        self._topic_of: dict[int, str] = {}
        self._schemas: dict[str, int] = {}
        self._complained: set[str] = set()
        self._error: str | None = None
        self._closed = False
        self._summary: tuple[dict | None, int | None] = (None, None)
        self._t_start_ns = int(clock())

        if isinstance(path, (str, os.PathLike)):
            self.path: Path | None = Path(path)
            try:
                self._stream: IO[bytes] = open(self.path, "xb", opener=_nofollow_opener)
            except OSError as exc:
                raise RecordingError(f"recording {self.path}: cannot be created: {exc}") from None
        else:
            self._stream = path
            name = getattr(path, "name", None)
            self.path = Path(name) if isinstance(name, str) else None
        self._where = str(self.path) if self.path is not None else f"stream {type(path).__name__}"

        meta.setdefault("asvops_version", __version__)
        meta.setdefault("start_time", datetime.fromtimestamp(self._t_start_ns / 1e9, timezone.utc)
                        .isoformat(timespec="milliseconds").replace("+00:00", "Z"))
        self.metadata = meta
        try:
            self._mcap = Writer(self._stream, chunk_size=int(chunk_size), compression=_COMPRESSION[compression],
                                use_chunking=bool(chunked))
            self._mcap.start(profile="", library=f"asvops {__version__}; {LIBRARY_IDENTIFIER}")
            self._mcap.add_metadata(T.METADATA_NAME, meta)
            for a_name, a_data, a_type in atts:
                self._mcap.add_attachment(create_time=self._t_start_ns, log_time=self._t_start_ns, name=a_name,
                                          media_type=a_type, data=a_data)
            self._flush()
        except Exception as exc:
            self._close_stream()
            raise RecordingError(f"recording {self._where}: cannot be written: {exc}") from None

        self._thread = threading.Thread(target=self._run, name="asvops-recorder", daemon=True)
        self._thread.start()

    # -------------------------------------------------------------------------------------- caller's side
    def write(self, topic: str, log_time_ns: int, message: dict, publish_time_ns: int | None = None) -> bool:
        """Hand one message to the writer thread; never blocks. False if it was dropped (queue full, recorder
        failed or closed). ``publish_time_ns``: when it was measured, if earlier than its log time. The recorder
        owns ``message`` from now on: do not change it afterwards."""
        if self._error is None and not self._closed:
            try:
                self._queue.put_nowait((topic, log_time_ns, message, publish_time_ns))
                return True
            except queue.Full:
                pass
        with self._lock:
            self._dropped += 1
        return False

    def write_later(self, log_time_ns: int, build: Callable[[], Iterable[tuple[str, dict]]]) -> bool:
        """Hand over ``build``, called on the writer thread, whose ``(topic, message)`` pairs are all recorded at
        ``log_time_ns``; never blocks. ``build`` must only read values nobody changes any more (the step's frozen
        outputs). If it raises, its messages are lost, counted as rejected, with an error on ``/events``. False
        if it was dropped (queue full, recorder failed or closed): a dropped build counts as one message."""
        return self.write(_BUILD, log_time_ns, build)

    def event(self, level: int | str, text: str, log_time_ns: int | None = None, **kw: Any) -> bool:
        """Write a ``foxglove.Log`` on ``/events`` (``kw``: name, file, line)."""
        t = self._clock() if log_time_ns is None else log_time_ns
        return self.write(T.EVENTS, t, T.log_message(t, level, text, **kw))

    @property
    def failed(self) -> bool:
        """True once writing has failed; ``error`` says why."""
        return self._error is not None

    @property
    def error(self) -> str | None:
        return self._error

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def messages_written(self) -> int:
        """Messages serialised and handed to the MCAP writer."""
        return self._messages

    @property
    def bytes_written(self) -> int:
        """JSON payload bytes of those messages."""
        return self._bytes

    @property
    def dropped(self) -> int:
        """Messages lost because the queue was full, or after a failure or close."""
        return self._dropped

    @property
    def rejected(self) -> int:
        """Messages refused by the writer thread (unknown topic, bad log time, not serialisable)."""
        return self._rejected

    @property
    def queued(self) -> int:
        return self._queue.qsize()

    def size_bytes(self) -> int:
        """Size of the file as of the last flush."""
        return self._size

    def counters(self) -> dict:
        """The recorder's counters, as written into the summary."""
        return {"messages_written": self._messages, "dropped": self._dropped, "rejected": self._rejected,
                "nonfinite_replaced": self._nonfinite, "bytes_written": self._bytes,
                "late": self._late, "max_lateness_s": self._max_late_ns / 1e9,
                "topics": dict(self._topic_counts), "error": self._error}

    def close(self, summary: Mapping | None = None, *, log_time_ns: int | None = None) -> None:
        """Drain the queue, write the summary on ``/run/summary`` and finish the file (footer, summary section).
        ``summary`` is what the loop knows (see :func:`asvops.recording.topics.run_summary`); the recorder adds
        its counters, and a missing ``duration_s`` from its clock. Never raises; check ``failed`` afterwards.
        Calling it again does nothing."""
        if self._closed:
            return
        self._summary = (dict(summary) if summary is not None else None, log_time_ns)
        self._closed = True
        if self._thread.is_alive():
            try:
                self._queue.put(_STOP, timeout=self._close_timeout)
            except queue.Full:
                pass
            self._thread.join(self._close_timeout)
            if self._thread.is_alive():
                self._set_error(f"recording {self._where}: the recorder thread did not finish within "
                                f"{self._close_timeout:g} s (the disk is not answering?)")
                return
        else:
            self._close_stream()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc is not None:
            self.close(T.run_summary(None, f"{exc_type.__name__}: {exc}", None))
        else:
            self.close()

    # -------------------------------------------------------------------------------------- writer thread
    def _set_error(self, text: str) -> None:
        if self._error is None:
            self._error = text
            log.error("%s", text)

    def _complain(self, key: str, text: str) -> None:
        self._rejected += 1
        if key not in self._complained:
            self._complained.add(key)
            log.error("recording %s: %s", self._where, text)

    def _flush(self) -> None:
        self._mcap.flush()
        if self._fsync:
            try:
                fd = self._stream.fileno()
            except (AttributeError, io.UnsupportedOperation, ValueError):
                fd = None
            if fd is not None:
                os.fsync(fd)
        try:
            self._size = self._stream.tell()
        except (AttributeError, OSError, ValueError):
            pass

    def _channel(self, topic: str) -> int | None:
        cid = self._channels.get(topic)
        if cid is None:
            schema = T.schema_for_topic(topic)
            if schema is None:
                return None
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._schemas[schema] = self._mcap.register_schema(schema, T.SCHEMA_ENCODING,
                                                                         T.schema_bytes(schema))
            cid = self._channels[topic] = self._mcap.register_channel(topic, T.MESSAGE_ENCODING, sid)
            self._topic_of[cid] = topic
        return cid

    def _build(self, log_time: Any, build: Any) -> None:
        try:
            messages = list(build())
        except Exception as exc:  # the builder is the loop's code, not the disk: count it, say it once, go on
            self._rejected += 1
            if "build" not in self._complained:
                self._complained.add("build")
                text = f"a cycle's messages could not be built ({type(exc).__name__}: {exc}); they are missing"
                log.error("recording %s: %s", self._where, text)
                self._write_one(T.EVENTS, log_time, T.log_message(log_time, "error", text, name="asvops.recording"))
            return
        for topic, message in messages:
            self._write_one(topic, log_time, message)

    def _write_one(self, topic: Any, log_time: Any, message: Any, publish_time: Any = None) -> None:
        if topic is _BUILD:
            self._build(log_time, message)
            return
        cid = self._channel(topic) if isinstance(topic, str) else None
        if cid is None:
            self._complain(f"topic {topic!r}", f"unknown topic {topic!r}: messages on it are not recorded")
            return
        # every message passes here: plain int times in range, the loop's, are taken without a call
        t = log_time if type(log_time) is int and 0 <= log_time < 2**64 else _nanoseconds(log_time)
        if t is None:
            self._complain(f"time {topic}", f"{topic}: log time {log_time!r} is not nanoseconds >= 0 (rejected)")
            return
        if publish_time is None:
            pub = t
        elif type(publish_time) is int and 0 <= publish_time <= t:
            pub = publish_time
        else:
            pub = _nanoseconds(publish_time)
            if pub is None or pub > t:
                self._complain(f"publish {topic}", f"{topic}: publish time {publish_time!r} is not nanoseconds "
                               f"between 0 and the log time; the log time is used")
                pub = t
        try:
            data, replaced = encode(message)
        except (TypeError, ValueError, RecursionError) as exc:
            self._complain(f"json {topic}", f"{topic}: message cannot be written as JSON ({exc}); rejected")
            return
        if replaced:
            self._nonfinite += 1
            if f"nan {topic}" not in self._complained:
                self._complained.add(f"nan {topic}")
                log.warning("recording %s: %s: non-finite numbers written as null", self._where, topic)
        if t > self._newest:
            self._newest = t
        if t < self._released:  # later than the window: written now, out of order, and counted
            self._late += 1
            self._max_late_ns = max(self._max_late_ns, self._released - t)
            self._add(t, cid, pub, data)
        else:
            self._handed += 1
            heapq.heappush(self._held, (t, self._handed, cid, pub, data))
        upto = self._newest - self._window_ns
        if self._held and self._held[0][0] <= upto:  # most messages release none: no call then
            self._release(upto)

    def _release(self, upto: int) -> int:
        """Write the held messages logged at or before ``upto`` ns, oldest first; how many."""
        held = self._held
        n = 0
        while held and held[0][0] <= upto:
            t, _, cid, pub, data = heapq.heappop(held)
            self._released = t
            self._add(t, cid, pub, data)
            n += 1
        return n

    def _add(self, t: int, cid: int, pub: int, data: bytes) -> None:
        topic = self._topic_of[cid]
        n = self._topic_counts.get(topic, 0) + 1
        self._topic_counts[topic] = n
        self._mcap.add_message(channel_id=cid, log_time=t, data=data, publish_time=pub, sequence=n % 2**32)
        self._messages += 1
        self._bytes += len(data)
        if self._tee is not None:
            try:
                self._tee(topic, t, data)
            except Exception as exc:  # the live view only shows the run: it never stops the recording
                self._tee = None
                self._tee_failure = f"{type(exc).__name__}: {exc}"

    def _report_drops(self) -> None:
        with self._lock:
            total = self._dropped
        new = total - self._dropped_reported
        if new <= 0:
            return
        self._dropped_reported = total
        t = max(int(self._clock()), self._newest)
        self._write_one(T.EVENTS, t, T.log_message(
            t, "warning", f"recorder queue full: {new} messages dropped (total {total})", name="asvops.recording"))

    def _report_tee(self) -> None:
        text, self._tee_failure = f"the live view failed ({self._tee_failure}) and is switched off; the recording " \
                                  "goes on", None
        log.error("%s", text)
        t = max(int(self._clock()), self._newest)
        self._write_one(T.EVENTS, t, T.log_message(t, "warning", text, name="asvops.recording"))

    def _run(self) -> None:
        q = self._queue
        interval = self._flush_interval
        next_flush = time.monotonic() + interval
        dirty = False
        try:
            while True:
                wait = next_flush - time.monotonic()
                try:
                    item = q.get(timeout=wait) if wait > 0 else q.get_nowait()
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is not None:
                    self._write_one(*item)
                    dirty = True
                    if q.empty():
                        time.sleep(_GATHER_S)
                if self._dropped != self._dropped_reported:
                    self._report_drops()
                    dirty = True
                if self._tee_failure is not None:
                    self._report_tee()
                now = time.monotonic()
                if now >= next_flush:
                    # what was handed over by the last flush is written by this one, whatever comes after it
                    dirty = self._release(self._flush_mark) > 0 or dirty
                    self._flush_mark = self._newest
                    if dirty:
                        self._flush()
                        dirty = False
                    next_flush = now + interval
            while True:  # drain what was handed over before close()
                try:
                    item = q.get_nowait()
                except queue.Empty:
                    break
                if item is not _STOP:
                    self._write_one(*item)
            self._report_drops()
            self._release(2**64)
            if self._tee_failure is not None:
                self._report_tee()
                self._release(2**64)
            self._flush()  # so that the summary can say how big the file is
            self._write_summary()
            self._release(2**64)
            self._mcap.finish()
            self._flush()
        except Exception as exc:  # the disk, not the caller: record it and stop
            self._set_error(f"writing {self._where} failed: {exc}")
        finally:
            self._close_stream()

    def _write_summary(self) -> None:
        summary, t = self._summary
        msg = dict(summary) if summary is not None else T.run_summary(None, "closed without a summary", None)
        now = int(self._clock())
        if msg.get("duration_s") is None:
            msg["duration_s"] = max(0.0, (now - self._t_start_ns) / 1e9)
        if not msg.get("recording_bytes"):  # the caller cannot know it before the file is finished
            msg["recording_bytes"] = self._position()
        msg.setdefault("reason", "")
        msg.setdefault("counts", {})
        # an unknown exit code or no error is left out, as everywhere in the recording (its schemas have no null)
        msg["recorder"] = {k: v for k, v in self.counters().items() if v is not None}
        # the last message of the run: without a time of its own, after everything it sums up
        self._write_one(T.RUN_SUMMARY, max(now, self._newest) if t is None else t, msg)

    def _position(self) -> int:
        """Bytes in the file so far (at close: every message; the summary, index and footer follow)."""
        try:
            return int(self._stream.tell())
        except (AttributeError, OSError, ValueError):
            return self._size

    def _close_stream(self) -> None:
        try:
            self._stream.close()
        except Exception as exc:  # noqa: BLE001 - closing a broken stream must not raise
            log.debug("closing %s: %s", self._where, exc)

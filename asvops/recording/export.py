"""A recording's topics as flat columns: numpy arrays for plots and analysis, CSV files for spreadsheets.

Flattening rule (one topic at a time, over all of its messages, so every message gets the same columns):

- ``log_time_s`` comes first: the message's MCAP log time in seconds since the recording's first message
  (of any topic), so the columns of different topics share one time axis.
- A JSON object contributes one column per key, named ``parent.key`` (nested objects recurse:
  ``translation.x``); the keys are the union over the topic's messages in first-seen order, and a message
  without a key leaves that column empty (None / NaN).
- A list that has the same length L > 0 in every message of the topic (or is null in some) is expanded into
  ``name.0`` … ``name.<L-1>`` (``tau_net.0..2``, ``d_hat.0..9``, ``cov.0..35``), recursively, so a fixed-length
  list of objects or lists is flattened too. A list whose length varies between messages (``/loop/inputs``
  ``fixes``), an empty list or object, and a value that is an object in one message and a number in another are
  kept as one column of compact JSON text (``[{"t":17.38,"north":4.64,"east":0.93,"quality":2}]``), which a
  reader can ``json.loads``.
- Raw-byte topics (``asvops.RawBytes``) are flattened like any other: ``data_base64`` and the printable ``text``
  are string columns, so no byte is lost.
- A name that occurs twice (a key with a dot in it, or a key called ``log_time_s``) gets ``#2``, ``#3`` … added.

Column types in :func:`topic_arrays`: numbers → float64 with NaN for null/missing (int64 when every message has
an integer); booleans → bool (float 1/0/NaN if some are missing); the strings ``"NaN"``, ``"Infinity"``,
``"-Infinity"`` in an otherwise numeric column (how recordings before the portable schemas kept non-finite
floats of ``asvops.StepInputs``) → those floats;
everything else (text, JSON text, mixed kinds) → an object array of the values, None where missing.

CSV (:func:`export_csv`): one file per topic, header row = the column names, one row per message. The cells
are written from the decoded values, not from the arrays, so nothing is rounded: floats with ``repr`` (the
shortest text that reads back to the same double), integers as integers, booleans ``true``/``false``, a
missing value as an empty cell, text as is (quoted by the csv module where needed).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import re
import secrets
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from asvops.errors import InputError, RecordingError

__all__ = ["csv_file_names", "export_csv", "topic_arrays"]

TIME_COLUMN = "log_time_s"
_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}
_PROGRESS_EVERY = 256  # messages between progress calls (a progress bar needs no more)
_MAX_STEM = 100  # file names stay far below every file system's limit (255 bytes)


# ------------------------------------------------------------------------------------------------ flattening

def _join(prefix: str, key: str) -> str:
    return key if prefix == "" else f"{prefix}.{key}"


def _json_text(value: Any) -> Any:
    if isinstance(value, (dict, list)):
        return json.dumps(value, separators=(",", ":"), ensure_ascii=False)
    return value


def _split(name: str, values: list, out: list[tuple[str, list]]) -> None:
    """Append the leaf columns of ``values`` (one value per message, None where absent) to ``out``."""
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, dict) for v in present):
        keys: dict[str, None] = {}
        for v in present:
            keys.update(dict.fromkeys(v))
        if keys:
            for k in keys:
                _split(_join(name, str(k)), [None if v is None else v.get(k) for v in values], out)
            return
    elif present and all(isinstance(v, list) for v in present):
        lengths = {len(v) for v in present}
        if len(lengths) == 1:
            n = lengths.pop()
            if n > 0:
                for i in range(n):
                    _split(_join(name, str(i)), [None if v is None else v[i] for v in values], out)
                return
    out.append((name or "value", [_json_text(v) for v in values]))


def _flatten(topic: str, messages: list[dict]) -> list[tuple[str, list]]:
    """The leaf columns of a topic's messages, names made unique (see the module docstring)."""
    leaves: list[tuple[str, list]] = []
    if not messages:
        return leaves
    try:
        _split("", messages, leaves)
    except RecursionError:
        raise RecordingError(f"{topic}: messages nested too deeply to flatten into columns") from None
    used = {TIME_COLUMN}
    out = []
    for name, values in leaves:
        unique, k = name, 1
        while unique in used:
            k += 1
            unique = f"{name}#{k}"
        used.add(unique)
        out.append((unique, values))
    return out


def _read_topic(recording: Any, topic: str, progress: Callable[[], None] | None = None
                ) -> tuple[list[float], list[tuple[str, list]]]:
    t0 = recording.start_ns or 0
    times: list[float] = []
    messages: list = []
    for _, t_ns, msg in recording.messages([topic]):
        times.append((t_ns - t0) / 1e9)  # integer difference first: exact to the nanosecond, then one rounding
        messages.append(msg)
        if progress is not None:
            progress()
    return times, _flatten(topic, messages)


def _check_topics(recording: Any, topics: str | Iterable[str] | None) -> list[str]:
    available = recording.topics()
    if topics is None:
        return sorted(available)
    wanted = [topics] if isinstance(topics, str) else list(topics)
    missing = [t for t in wanted if t not in available]
    if missing:
        listed = ", ".join(sorted(available)) or "none"
        raise InputError(f"topic {missing[0]!r} is not in the recording {getattr(recording, 'path', '')} "
                         f"(its topics: {listed})")
    return list(dict.fromkeys(wanted))


# -------------------------------------------------------------------------------------------------- arrays

def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _column_array(values: list) -> np.ndarray:
    """One flat column as an array, typed as the module docstring says."""
    n = len(values)
    present = [v for v in values if v is not None]
    complete = len(present) == n
    if not present:
        return np.full(n, np.nan)
    if all(isinstance(v, bool) for v in present):
        if complete:
            return np.array(values, dtype=bool)
        return np.array([np.nan if v is None else float(v) for v in values])
    if all(_is_number(v) for v in present):
        if complete and all(isinstance(v, int) for v in present):
            try:
                return np.array(values, dtype=np.int64)
            except OverflowError:  # beyond int64: keep the exact integers
                pass
            arr = np.empty(n, dtype=object)
            arr[:] = values
            return arr
        return np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64)
    if (any(_is_number(v) for v in present)
            and all(_is_number(v) or (isinstance(v, str) and v in _NONFINITE) for v in present)):
        return np.array([np.nan if v is None else _NONFINITE[v] if isinstance(v, str) else float(v)
                         for v in values], dtype=np.float64)
    arr = np.empty(n, dtype=object)
    arr[:] = values
    return arr


def topic_arrays(recording: Any, topic: str) -> dict[str, np.ndarray]:
    """The messages of ``topic`` in ``recording`` (an :class:`~asvops.recording.reader.Recording`) as flat
    columns, one array per column, in log-time order: ``log_time_s`` first, then one column per leaf field,
    named and typed by the flattening rule of the module docstring (e.g. ``/control/tracking`` gives ``t``,
    ``error.north_m``…, ``force.surge_N``…, ``drag.X_u``…, ``e_p.0..2``, ``tau_net.0..2``, ``d_hat.0..9``,
    ``adapted``, ``hold``).

    A topic with no messages gives just an empty ``log_time_s``; a topic the recording does not have raises
    :class:`~asvops.errors.InputError` naming it and listing the recording's topics."""
    (topic,) = _check_topics(recording, [topic])
    times, columns = _read_topic(recording, topic)
    out = {TIME_COLUMN: np.array(times, dtype=np.float64)}
    for name, values in columns:
        out[name] = _column_array(values)
    return out


# ----------------------------------------------------------------------------------------------------- CSV

def _stem(topic: str) -> str:
    """A file-name stem from a topic: only letters, digits, '_' and '-'; never empty, never a path."""
    stem = re.sub(r"[^A-Za-z0-9_-]+", "_", topic).strip("_-")
    if len(stem) > _MAX_STEM:  # keep names distinct when cut: a digest of the whole topic
        digest = hashlib.sha1(topic.encode("utf-8", "surrogatepass")).hexdigest()[:10]
        stem = f"{stem[:_MAX_STEM - 11]}-{digest}"
    return stem or "topic"


def csv_file_names(topics: Iterable[str]) -> dict[str, str]:
    """{topic: CSV file name}: ``/control/tracking`` → ``control_tracking.csv``. Every character but ASCII
    letters, digits, ``_`` and ``-`` becomes ``_`` (runs collapsed, trimmed at both ends), so a name can never
    hold a path separator or be ``.``/``..``; topics that would share a name get ``-2``, ``-3`` … in the order
    given."""
    out: dict[str, str] = {}
    used: set[str] = set()
    for topic in dict.fromkeys(topics):
        stem = _stem(str(topic))
        name, k = f"{stem}.csv", 1
        while name.lower() in used:  # case-insensitive file systems too
            k += 1
            name = f"{stem}-{k}.csv"
        used.add(name.lower())
        out[topic] = name
    return out


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _write_csv(path: Path, header: list[str], columns: list[list]) -> None:
    """Write one CSV through a temporary file renamed over ``path``: a crash leaves no half file, and a
    symlink planted at ``path`` is replaced rather than followed."""
    tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
    # O_EXCL: never an existing file or symlink; mode 0666 so the umask decides, as for any new file
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o666)
    try:
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(header)
            w.writerows([_cell(v) for v in row] for row in zip(*columns))
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def export_csv(recording: Any, out_dir: str | os.PathLike, topics: str | Iterable[str] | None = None,
               on_progress: Callable[[int, int], None] | None = None) -> dict[str, Path]:
    """Write one CSV per topic of ``recording`` (all of them, or ``topics``) into ``out_dir`` (created if
    needed) and return {topic: path}. File names: :func:`csv_file_names`; columns: :func:`topic_arrays`'s,
    cells exact (see the module docstring). An existing file of the same name is replaced.

    ``on_progress(done_messages, total_messages)`` is called every few hundred messages and once at the end (with done == total).
    Topics are read one at a time, so memory holds one topic, not the recording. A topic the recording does not
    have is an InputError; a folder or file that cannot be written is a RecordingError naming it."""
    chosen = _check_topics(recording, topics)
    counts = recording.topics()
    total = sum(counts[t][1] for t in chosen)
    names = csv_file_names(chosen)
    root = Path(out_dir)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(f"{root}: cannot create the CSV folder: {exc.strerror or exc}") from None
    if not root.is_dir():
        raise RecordingError(f"{root}: is not a folder")

    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if on_progress is not None and done % _PROGRESS_EVERY == 0:
            on_progress(done, max(total, done))

    out: dict[str, Path] = {}
    for topic in chosen:
        times, columns = _read_topic(recording, topic, tick)
        path = root / names[topic]
        header = [TIME_COLUMN] + [name for name, _ in columns]
        try:
            _write_csv(path, header, [times] + [values for _, values in columns])
        except OSError as exc:
            raise RecordingError(f"{path}: cannot write the CSV of {topic}: {exc.strerror or exc}") from None
        out[topic] = path
    if on_progress is not None:  # undecodable messages were skipped, but they are done with too
        on_progress(max(total, done), max(total, done))
    return out

"""Reading asvops recordings, finished or not.

:func:`open_recording` reads the file once, record by record from the start, and keeps an index: where each
chunk (or run of top-level messages) lies, its time range and channels, the metadata, the attachments and the
run summary. It does not trust the MCAP summary section, so a finished file, a file whose writer was killed
(no footer) and a file cut short by a full disk are read the same way. Reading stops at the first record whose
framing is broken (cut short, impossible length) and skips, with a note, a well-framed record whose contents are
damaged (bad chunk CRC, undecodable fields); everything before is salvaged and ``truncated`` / ``salvage_note``
say how much. What cannot be read at all (missing file, empty file, not MCAP, not an asvops recording) raises a
:class:`RecordingError` naming the file and the problem; nothing else ever escapes.

:meth:`Recording.messages` then re-reads only the blocks it needs and yields ``(topic, log_time_ns, dict)`` in
log-time order (ties in file order), merging blocks whose time ranges overlap; a topic given a msgspec Struct type
is decoded straight into it (only the fields it names are kept, the rest of the JSON is skipped unbuilt: a reader
of a few fields of the loop's large messages goes three to five times faster).
"""

from __future__ import annotations

import heapq
import io
import json
import logging
import os
import stat
import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Header, Metadata, Schema

from asvops.errors import RecordingError
from asvops.recording import topics as T

try:  # both are dependencies of the mcap package
    import zstandard
except ImportError:  # pragma: no cover
    zstandard = None
try:
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover
    lz4_frame = None

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
_MAX_CHUNK_BYTES = 256 * 2**20  # an uncompressed chunk larger than this is taken for damage
# a recording this large (about 50 minutes of a 10 Hz run) is walked by the compiled kernels: they save about half
# a second an hour in each pass, and starting numba's JIT in a process that has not (a plain `replay log`) costs 0.3 s
COMPILED_FROM = 32 * 2**20
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_MESSAGE_IDS = struct.Struct("<H4xQ")  # channel id and log time of a message record
_RECORD_HEAD = struct.Struct("<BQ")
_SUMMARY_OPCODES = {Opcode.SCHEMA, Opcode.CHANNEL, Opcode.STATISTICS, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX,
                    Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET}
_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)
_BLOCK_MESSAGES = 4096  # top-level messages are indexed in runs of at most this many
_BLOCK_BYTES = 2**20


class _Damage(Exception):
    """Something in a record is not what it claims to be."""


class _StrictStream(ReadDataStream):
    """mcap's record parsers over a record body, but a short read is an error instead of silently short data."""

    def read(self, length: int) -> bytes:
        if length < 0:
            raise _Damage(f"negative length {length}")
        data = super().read(length)
        if len(data) != length:
            raise _Damage("field runs past the end of its record")
        return data


def _parse(cls: Any, body: bytes) -> Any:
    try:
        return cls.read(_StrictStream(io.BytesIO(body)))
    except (_Damage, EndOfFile, struct.error, UnicodeDecodeError) as exc:
        raise _Damage(f"{cls.__name__} record does not parse ({exc or type(exc).__name__})") from None


_raw_decode = json.JSONDecoder().raw_decode
_msgspec_decode = msgspec.json.Decoder().decode


def _loads(data: bytes) -> Any:
    """``json.loads`` of UTF-8 JSON, by msgspec (decoding is most of the cost of reading a recording, and msgspec
    decodes the loop's messages 5-8× faster than json; it keeps integers past 64 bits exact, as json does). json
    reads what msgspec refuses: NaN and Infinity tokens, and (for its error) what neither reads."""
    try:
        return _msgspec_decode(data)
    except (msgspec.DecodeError, RecursionError):
        pass
    text = data.decode("utf-8")
    try:
        obj, end = _raw_decode(text)
        if end == len(text):
            return obj
    except ValueError:
        pass
    return json.loads(text)  # leading/trailing whitespace, or the proper error


class _StructDecoder:
    """JSON bytes into a ``msgspec.Struct`` type; what msgspec does not read directly (NaN and Infinity tokens:
    json's) is read by :func:`_loads` and converted. ValueError if the JSON is not an object of the Struct."""

    def __init__(self, struct_type: type) -> None:
        self.type = struct_type
        self._decode = msgspec.json.Decoder(struct_type).decode

    def __call__(self, data: bytes) -> Any:
        try:
            return self._decode(data)
        except msgspec.ValidationError as exc:  # well-formed JSON, but not an object of this kind
            raise ValueError(f"valid JSON, but not a {self.type.__name__}: {exc}") from None
        except (msgspec.DecodeError, RecursionError):
            pass
        try:
            return msgspec.convert(_loads(data), self.type)
        except msgspec.ValidationError as exc:
            raise ValueError(f"valid JSON, but not a {self.type.__name__}: {exc}") from None


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"unknown (0x{opcode:02x})"


def _record_spans(buf: bytes, start: int = 0) -> Iterator[tuple[int, int, int]]:
    """``(offset, opcode, body length)`` of the records packed in ``buf`` (a body starts 9 bytes after its
    offset); _Damage if one runs past the end."""
    pos, n = start, len(buf)
    while pos < n:
        if n - pos < 9:
            raise _Damage(f"record header cut short at byte {pos}")
        opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
        if length > n - pos - 9:
            raise _Damage(f"{_opname(opcode)} record at byte {pos} runs past the end")
        yield pos, opcode, length
        pos += 9 + length


def _records(buf: bytes, start: int = 0) -> Iterator[tuple[int, int, bytes]]:
    """``(offset, opcode, body)`` of the records packed in ``buf``; _Damage if one runs past the end."""
    for pos, opcode, length in _record_spans(buf, start):
        yield pos, opcode, buf[pos + 9:pos + 9 + length]


def _message(body: bytes) -> tuple[int, int, bytes]:
    if len(body) < _MESSAGE_HEAD.size:
        raise _Damage(f"message record of {len(body)} bytes is too short")
    channel_id, _seq, log_time, _pub = _MESSAGE_HEAD.unpack_from(body)
    return channel_id, log_time, body[_MESSAGE_HEAD.size:]


_MESSAGE_OPCODE = int(Opcode.MESSAGE)
_UNDECODABLE = object()


def _wanted_messages(buf: bytes, wanted: set[int], lo: int, hi: int,
                     compiled: bool = False) -> list[tuple[int, int, bytes]]:
    """``(channel id, log time, data)`` of the messages in ``buf`` (records packed as :func:`_records` reads
    them) on the channels ``wanted``, logged in ``[lo, hi)``; the others are skipped by their header alone (a
    recording is mostly raw bytes that a reader of the loop's topics never needs). _Damage as _records.
    (:func:`_record_spans` written out in the loop: this runs once per record of every block read; ``compiled``:
    by the compiled walk, for a recording large enough to pay for starting numba's JIT, :data:`COMPILED_FROM`.)"""
    if compiled:
        return _wanted_messages_compiled(buf, wanted, lo, hi)
    out = []
    head, ids, size = _RECORD_HEAD.unpack_from, _MESSAGE_IDS.unpack_from, _MESSAGE_HEAD.size
    pos, n = 0, len(buf)
    while pos < n:
        if n - pos < 9:
            raise _Damage(f"record header cut short at byte {pos}")
        opcode, length = head(buf, pos)
        end = pos + 9 + length
        if end > n:
            raise _Damage(f"{_opname(opcode)} record at byte {pos} runs past the end")
        if opcode == _MESSAGE_OPCODE:
            if length < size:
                raise _Damage(f"message record of {length} bytes is too short")
            cid, t = ids(buf, pos + 9)
            if cid in wanted and lo <= t < hi:
                out.append((cid, t, buf[pos + 9 + size:end]))
        pos = end
    return out


def _wanted_messages_compiled(buf: bytes, wanted: set[int], lo: int, hi: int) -> list[tuple[int, int, bytes]]:
    """:func:`_wanted_messages` by the compiled walk (asvops.recording._walk)."""
    from asvops.recording import _walk

    key = frozenset(wanted)
    mask = _MASKS.get(key)
    if mask is None:
        mask = _MASKS[key] = _walk.wanted_mask(wanted)
        if len(_MASKS) > 8:
            del _MASKS[next(iter(_MASKS))]
    out, stop, pos = _walk.messages(buf, mask, lo, hi)
    if stop == _walk.CUT_SHORT:
        raise _Damage(f"record header cut short at byte {pos}")
    if stop == _walk.PAST_END:
        raise _Damage(f"{_opname(buf[pos])} record at byte {pos} runs past the end")
    if stop == _walk.TOO_SHORT:
        raise _Damage(f"message record of {_RECORD_HEAD.unpack_from(buf, pos)[1]} bytes is too short")
    return out


_MASKS: dict[frozenset, object] = {}  # the walk's channel masks of the latest few reads


def _chunk_data(body: bytes) -> tuple[Chunk, bytes]:
    """The chunk record and its decompressed, CRC-checked contents."""
    chunk = _parse(Chunk, body)
    size = chunk.uncompressed_size
    if size > _MAX_CHUNK_BYTES:
        raise _Damage(f"chunk claims {size} bytes uncompressed")
    try:
        if chunk.compression == "":
            data = chunk.data
        elif chunk.compression == "zstd" and zstandard is not None:
            fcs = zstandard.frame_content_size(chunk.data)
            if fcs >= 0 and fcs != size:
                raise _Damage(f"zstd frame holds {fcs} bytes, chunk claims {size}")
            data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=size)
        elif chunk.compression == "lz4" and lz4_frame is not None:
            data = lz4_frame.decompress(chunk.data)
        else:
            raise _Damage(f"unsupported chunk compression {chunk.compression!r}")
    except _Damage:
        raise
    except Exception as exc:  # zstd/lz4 errors have no common base
        raise _Damage(f"chunk does not decompress ({exc})") from None
    if len(data) != size:
        raise _Damage(f"chunk holds {len(data)} bytes, claims {size}")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Damage("chunk CRC mismatch")
    return chunk, data


def _chunk_records(body: bytes) -> list[tuple[int, Any]]:
    """The schema, channel and message records of a chunk: ``(opcode, parsed)``; messages as (cid, t, data)."""
    _, data = _chunk_data(body)
    out: list[tuple[int, Any]] = []
    for _, opcode, rec in _records(data):
        if opcode == Opcode.MESSAGE:
            out.append((opcode, _message(rec)))
        elif opcode == Opcode.SCHEMA:
            out.append((opcode, _parse(Schema, rec)))
        elif opcode == Opcode.CHANNEL:
            out.append((opcode, _parse(Channel, rec)))
    return out


def _define(table: dict, schemas: dict | None, record: Any) -> None:
    """Add a schema (``schemas`` None) or channel record to ``table``; a record may be repeated (chunks repeat
    them) but not redefined, and a channel's schema must exist."""
    kind = "schema" if schemas is None else "channel"
    if schemas is not None and record.schema_id != 0 and record.schema_id not in schemas:
        raise _Damage(f"channel {record.topic!r} refers to schema {record.schema_id}, which is not defined")
    old = table.get(record.id)
    if old is not None and old != record:
        raise _Damage(f"{kind} {record.id} is redefined")
    if schemas is None and record.id == 0:
        raise _Damage("schema id 0 is reserved")
    table[record.id] = record


@dataclass
class _Block:
    offset: int
    length: int
    chunk: bool
    t_min: int = 2**64
    t_max: int = -1
    count: int = 0
    channels: set[int] = field(default_factory=set)

    def add(self, channel_id: int, log_time: int) -> None:
        self.count += 1
        self.channels.add(channel_id)
        self.t_min = min(self.t_min, log_time)
        self.t_max = max(self.t_max, log_time)


def _iso(t_ns: int) -> str:
    try:
        return datetime.fromtimestamp(t_ns / 1e9, timezone.utc).isoformat(timespec="milliseconds")
    except (OverflowError, OSError, ValueError):
        return "?"


class Recording:
    """An asvops recording, read once by :func:`open_recording` (see the module docstring).

    Attributes: ``path``; ``metadata`` (the ``asvops`` metadata record, {} if absent) and ``metadata_records``
    (every record by name); ``attachments`` ({name: bytes}); ``header_library``; ``summary_message`` (the last
    ``/run/summary`` message, or None); ``message_count``, ``start_ns``/``end_ns`` (first and last log time, None
    without messages); ``complete`` (footer and closing magic found, nothing damaged); ``truncated`` (reading
    stopped before a proper end: killed writer, full disk, cut file); ``damaged`` (some records were skipped);
    ``problems`` (what was wrong, in file order); ``salvage_note`` (one line on how much was read).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.metadata: dict[str, str] = {}
        self.metadata_records: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.attachment_media_types: dict[str, str] = {}
        self.header_library: str | None = None
        self.summary_message: dict | None = None
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.complete = False
        self.truncated = True
        self.damaged = False
        self.problems: list[str] = []
        self.salvage_note = ""
        self.bytes_read = 0
        self.file_size = 0
        self._compiled = False  # the compiled walk (COMPILED_FROM)
        self.decode_errors = 0
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._counts: dict[int, int] = {}
        self._blocks: list[_Block] = []
        self._summary_raw: tuple[int, bytes] | None = None  # (log time, data) of the latest /run/summary

    # ------------------------------------------------------------------------------------------------ queries
    def topics(self) -> dict[str, tuple[str, int]]:
        """{topic: (schema name, message count)} of every channel found."""
        out: dict[str, tuple[str, int]] = {}
        for cid, ch in self._channels.items():
            schema = self._schemas.get(ch.schema_id)
            name = schema.name if schema is not None else ""
            count = out.get(ch.topic, (name, 0))[1] + self._counts.get(cid, 0)
            out[ch.topic] = (name, count)
        return out

    def messages(self, topics: str | Iterable[str] | None = None, *, start_ns: int | None = None,
                 end_ns: int | None = None, types: Mapping[str, type] | None = None) -> Iterator[tuple[str, int, Any]]:
        """``(topic, log_time_ns, message)`` in log-time order (ties in file order), optionally only ``topics``
        and log times in ``[start_ns, end_ns)``. A message is a dict, or on a topic that ``types`` maps to a
        ``msgspec.Struct`` type, an instance of it: the JSON object's keys that the Struct names (each as json
        reads it, a missing one the field's default), the others skipped. A message whose JSON does not decode
        (or, for a Struct, is not an object) is skipped (counted in ``decode_errors``, logged)."""
        if isinstance(topics, str):
            topics = [topics]
        names = None if topics is None else set(topics)
        wanted = {cid for cid, ch in self._channels.items() if names is None or ch.topic in names}
        lo = 0 if start_ns is None else int(start_ns)
        hi = 2**64 if end_ns is None else int(end_ns)
        blocks = [b for b in self._blocks if b.channels & wanted and b.t_max >= lo and b.t_min < hi]
        blocks.sort(key=lambda b: (b.t_min, b.offset))
        decoders = {cid: _StructDecoder(types[ch.topic]) for cid, ch in self._channels.items()
                    if cid in wanted and types and ch.topic in types}
        return self._merge(blocks, wanted, lo, hi, decoders)

    def _load(self, f: Any, block: _Block, wanted: set[int], lo: int, hi: int) -> list[tuple[int, int, bytes]]:
        f.seek(block.offset)
        buf = f.read(block.length)
        if len(buf) != block.length:
            raise _Damage("the file is shorter than when it was opened")
        return _wanted_messages(_chunk_data(buf[9:])[1] if block.chunk else buf, wanted, lo, hi, self._compiled)

    def _merge(self, blocks: list[_Block], wanted: set[int], lo: int, hi: int,
               decoders: dict[int, "_StructDecoder"]) -> Iterator[tuple[str, int, Any]]:
        if not blocks:
            return
        heap: list[tuple[int, int, int, int, bytes]] = []
        try:
            with open(self.path, "rb") as f:
                i = 0
                while i < len(blocks) or heap:
                    if not heap:
                        b = blocks[i]
                        i += 1
                        msgs = self._load(f, b, wanted, lo, hi)
                        times = [m[1] for m in msgs]
                        # a block in log-time order that ends before the next one begins needs no merging: the
                        # writer writes so, and the heap would cost more than the rest of the reading
                        if times == sorted(times) and (i == len(blocks) or not times or blocks[i].t_min > times[-1]
                                                       or (blocks[i].t_min == times[-1] and blocks[i].offset > b.offset)):
                            for cid, t, data in msgs:
                                msg = self._decoded(cid, data, decoders)
                                if msg is not _UNDECODABLE:
                                    yield self._channels[cid].topic, t, msg
                            continue
                        for k, (cid, t, data) in enumerate(msgs):
                            heapq.heappush(heap, (t, b.offset, k, cid, data))
                    while i < len(blocks) and (not heap or blocks[i].t_min <= heap[0][0]):
                        b = blocks[i]
                        for k, (cid, t, data) in enumerate(self._load(f, b, wanted, lo, hi)):
                            heapq.heappush(heap, (t, b.offset, k, cid, data))
                        i += 1
                    if not heap:
                        continue
                    t, _, _, cid, data = heapq.heappop(heap)
                    msg = self._decoded(cid, data, decoders)
                    if msg is not _UNDECODABLE:
                        yield self._channels[cid].topic, t, msg
        except (OSError, _Damage) as exc:
            raise RecordingError(f"{self.path}: changed or became unreadable while being read: {exc}") from None

    def _decoded(self, cid: int, data: bytes, decoders: dict[int, "_StructDecoder"]) -> Any:
        """The message's JSON (into its Struct, if ``decoders`` has one for the channel), or _UNDECODABLE
        (counted in ``decode_errors``, the first one logged)."""
        try:
            decoder = decoders.get(cid)
            return _loads(data) if decoder is None else decoder(data)
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            self.decode_errors += 1
            if self.decode_errors == 1:
                log.warning("%s: a message on %s does not decode (%s); skipped", self.path,
                            self._channels[cid].topic, exc)
            return _UNDECODABLE

    def __repr__(self) -> str:
        return f"Recording({str(self.path)!r}: {self.salvage_note})"

    # ------------------------------------------------------------------------------------------------ reading
    def _problem(self, text: str) -> None:
        self.damaged = True
        self.problems.append(text)

    def _add_channel(self, ch: Channel) -> None:
        _define(self._channels, self._schemas, ch)

    def _add_schema(self, sc: Schema) -> None:
        _define(self._schemas, None, sc)

    def _note_message(self, cid: int, t: int, data: bytes, block: _Block) -> None:
        block.add(cid, t)
        self._counts[cid] = self._counts.get(cid, 0) + 1
        self.message_count += 1
        self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
        self.end_ns = t if self.end_ns is None else max(self.end_ns, t)
        if self._channels[cid].topic == T.RUN_SUMMARY and (self._summary_raw is None or t >= self._summary_raw[0]):
            self._summary_raw = (t, data)

    def _chunk(self, pos: int, body: bytes) -> None:
        """Index one chunk: check all of it before keeping anything (the fast path of the first pass)."""
        if self._compiled:
            return self._chunk_compiled(pos, body)
        _, data = _chunk_data(body)
        schemas = dict(self._schemas)
        channels = dict(self._channels)
        summary_ids = {cid for cid, ch in channels.items() if ch.topic == T.RUN_SUMMARY}
        counts: dict[int, int] = {}
        t_min, t_max = 2**64, -1
        last_summary = self._summary_raw
        head, mhead, size = _RECORD_HEAD.unpack_from, _MESSAGE_IDS.unpack_from, _MESSAGE_HEAD.size
        message = _MESSAGE_OPCODE  # a plain int: comparing with the enum member costs 8× as much, per record
        at, n = 0, len(data)
        while at < n:
            if n - at < 9:
                raise _Damage(f"record header cut short at byte {at} of the chunk")
            opcode, length = head(data, at)
            start, at = at + 9, at + 9 + length
            if at > n:
                raise _Damage(f"{_opname(opcode)} record at byte {start - 9} of the chunk runs past its end")
            if opcode == message:
                if length < size:
                    raise _Damage(f"message record of {length} bytes is too short")
                cid, t = mhead(data, start)
                c = counts.get(cid)
                if c is None:
                    if cid not in channels:
                        raise _Damage(f"message on undefined channel {cid}")
                    c = 0
                counts[cid] = c + 1
                if t < t_min:
                    t_min = t
                if t > t_max:
                    t_max = t
                if cid in summary_ids and (last_summary is None or t >= last_summary[0]):
                    last_summary = (t, data[start + size:at])
            elif opcode == Opcode.SCHEMA:
                _define(schemas, None, _parse(Schema, data[start:at]))
            elif opcode == Opcode.CHANNEL:
                ch = _parse(Channel, data[start:at])
                _define(channels, schemas, ch)
                if ch.topic == T.RUN_SUMMARY:
                    summary_ids.add(ch.id)
        self._schemas, self._channels = schemas, channels
        self._summary_raw = last_summary
        if counts:
            total = sum(counts.values())
            self._blocks.append(_Block(pos, 9 + len(body), True, t_min, t_max, total, set(counts)))
            for cid, c in counts.items():
                self._counts[cid] = self._counts.get(cid, 0) + c
            self.message_count += total
            self.start_ns = t_min if self.start_ns is None else min(self.start_ns, t_min)
            self.end_ns = t_max if self.end_ns is None else max(self.end_ns, t_max)

    def _chunk_compiled(self, pos: int, body: bytes) -> None:
        """:meth:`_chunk` by the compiled walk (asvops.recording._walk): the first damage in the chunk's order is
        the one reported, as the walk record by record finds it."""
        from asvops.recording import _walk

        _, data = _chunk_data(body)
        (cids, times, starts, ends, recs), others, (stop, at, stop_rec) = _walk.records(data)
        first: tuple[int, str] | None = None  # (record number, what): the first damage
        if stop == _walk.CUT_SHORT:
            first = (stop_rec, f"record header cut short at byte {at} of the chunk")
        elif stop == _walk.PAST_END:
            first = (stop_rec, f"{_opname(data[at])} record at byte {at} of the chunk runs past its end")
        elif stop == _walk.TOO_SHORT:
            first = (stop_rec, f"message record of {_RECORD_HEAD.unpack_from(data, at)[1]} bytes is too short")
        schemas = dict(self._schemas)
        channels = dict(self._channels)
        defined_at: dict[int, int] = {}  # a channel first defined in this chunk → its record number
        for opcode, start, end, rec in others.tolist():
            try:
                if opcode == Opcode.SCHEMA:
                    _define(schemas, None, _parse(Schema, data[start:end]))
                elif opcode == Opcode.CHANNEL:
                    ch = _parse(Channel, data[start:end])
                    _define(channels, schemas, ch)
                    if ch.id not in self._channels:
                        defined_at.setdefault(ch.id, rec)
            except _Damage as exc:
                if first is None or rec < first[0]:
                    first = (rec, str(exc))
                break
        if len(cids):
            ids, at_first = np.unique(cids, return_index=True)
            for cid, i in zip(ids.tolist(), at_first.tolist()):
                rec = int(recs[i])
                if cid not in self._channels and not defined_at.get(cid, rec) < rec:
                    if first is None or rec < first[0]:
                        first = (rec, f"message on undefined channel {cid}")
        if first is not None:
            raise _Damage(first[1])
        self._schemas, self._channels = schemas, channels
        if not len(cids):
            return
        ids, counts = np.unique(cids, return_counts=True)
        t_min, t_max = int(times.min()), int(times.max())
        summary_ids = [cid for cid, ch in channels.items() if ch.topic == T.RUN_SUMMARY]
        on_summary = np.flatnonzero(np.isin(cids, summary_ids)) if summary_ids else ()
        if len(on_summary):  # the latest (the last of the latest, on a tie) replaces an earlier one
            ts = times[on_summary]
            latest = int(ts.max())
            j = int(on_summary[np.flatnonzero(ts == latest)[-1]])
            if self._summary_raw is None or latest >= self._summary_raw[0]:
                self._summary_raw = (latest, data[int(starts[j]):int(ends[j])])
        total = int(counts.sum())
        self._blocks.append(_Block(pos, 9 + len(body), True, t_min, t_max, total, set(ids.tolist())))
        for cid, c in zip(ids.tolist(), counts.tolist()):
            self._counts[cid] = self._counts.get(cid, 0) + c
        self.message_count += total
        self.start_ns = t_min if self.start_ns is None else min(self.start_ns, t_min)
        self.end_ns = t_max if self.end_ns is None else max(self.end_ns, t_max)

    def _scan(self, f: Any, size: int) -> str | None:
        """Read every record; return why reading stopped early, or None at a proper end."""
        pos = len(MAGIC)
        seen_header = seen_data_end = False
        block: _Block | None = None  # the run of top-level messages being indexed
        summary_start, summary_crc = 0, 0  # where the summary section begins, the CRC of what was read of it
        while True:
            head = f.read(9)
            if not head:
                return f"the file ends at byte {pos} without a footer (the recording was not finished)"
            if len(head) < 9:
                return f"the file ends inside a record header at byte {pos}"
            opcode, length = _RECORD_HEAD.unpack(head)
            name = _opname(opcode)
            if opcode == 0:
                return f"invalid record type 0 at byte {pos}"
            if length > size - pos - 9:
                return (f"the {name} record at byte {pos} is cut short ({length} bytes announced, "
                        f"{size - pos - 9} left)")
            if not seen_header and opcode != Opcode.HEADER:
                return f"expected the header record at byte {pos}, found a {name} record"
            body = f.read(length)
            if len(body) != length:
                return f"the {name} record at byte {pos} is cut short"
            end = pos + 9 + length
            if block is not None and (opcode != Opcode.MESSAGE or block.count >= _BLOCK_MESSAGES
                                      or end - block.offset > _BLOCK_BYTES):
                block = None
            try:
                if seen_data_end:
                    if opcode == Opcode.FOOTER:
                        self._check_footer(head, body, summary_start, summary_crc)
                        tail = f.read(len(MAGIC) + 1)
                        self.bytes_read = end
                        if tail == MAGIC:
                            self.bytes_read = size
                            return None
                        if tail[:len(MAGIC)] == MAGIC:
                            self.bytes_read = end + len(MAGIC)
                            return f"bytes follow the closing magic at byte {end + len(MAGIC)}"
                        return f"the closing magic after the footer at byte {end} is missing or damaged"
                    summary_crc = zlib.crc32(body, zlib.crc32(head, summary_crc))
                    if opcode not in _SUMMARY_OPCODES:
                        raise _Damage(f"a {name} record after the data end")
                elif opcode == Opcode.HEADER:
                    if seen_header:
                        raise _Damage("a second header record")
                    seen_header = True
                    self.header_library = _parse(Header, body).library
                elif opcode == Opcode.MESSAGE:
                    cid, t, data = _message(body)
                    if cid not in self._channels:
                        raise _Damage(f"message on undefined channel {cid}")
                    if block is None:
                        block = _Block(pos, 0, chunk=False)
                        self._blocks.append(block)
                    self._note_message(cid, t, data, block)
                    block.length = end - block.offset
                elif opcode == Opcode.CHUNK:
                    self._chunk(pos, body)
                elif opcode == Opcode.SCHEMA:
                    self._add_schema(_parse(Schema, body))
                elif opcode == Opcode.CHANNEL:
                    self._add_channel(_parse(Channel, body))
                elif opcode == Opcode.METADATA:
                    m = _parse(Metadata, body)
                    self.metadata_records[m.name] = m.metadata
                elif opcode == Opcode.ATTACHMENT:
                    if len(body) < 4:
                        raise _Damage("attachment record too short")
                    (crc,) = struct.unpack_from("<I", body, len(body) - 4)
                    if crc != 0 and zlib.crc32(body[:-4]) != crc:
                        raise _Damage("attachment CRC mismatch")
                    a = _parse(Attachment, body)
                    self.attachments[a.name] = a.data
                    self.attachment_media_types[a.name] = a.media_type
                elif opcode == Opcode.DATA_END:
                    seen_data_end = True
                    summary_start = end
                elif opcode == Opcode.FOOTER:
                    raise _Damage("a footer before the data end")
                elif opcode not in _KNOWN_OPCODES:
                    raise _Damage("unknown record type")
                # message indexes, chunk indexes and the like in the data section are not needed
            except _Damage as exc:
                block = None
                self._problem(f"{name} record at byte {pos} skipped: {exc}")
            except Exception as exc:  # noqa: BLE001 - a damaged file must never raise anything unexpected
                block = None
                self._problem(f"{name} record at byte {pos} skipped: {type(exc).__name__}: {exc}")
            pos = end
            self.bytes_read = pos

    def _check_footer(self, head: bytes, body: bytes, summary_start: int, crc: int) -> None:
        """The footer must point at the summary section actually found and carry its CRC; a damaged summary
        section loses no data, but indexed readers would trust it."""
        if len(body) < 20:
            raise _Damage("footer record too short")
        start, _, want = struct.unpack_from("<QQI", body)
        got = zlib.crc32(body[:16], zlib.crc32(head, crc))
        if start not in (0, summary_start) or (want != 0 and want != got):
            self._problem("the summary section (the file's index) is damaged; every record before it was read, "
                          "but tools that rely on the index may fail on this file")

    def _is_asvops(self) -> bool:
        if (self.header_library or "").startswith("asvops") or T.METADATA_NAME in self.metadata_records:
            return True
        return any(T.schema_for_topic(ch.topic) is not None for ch in self._channels.values())

    def _finish(self, stop: str | None) -> None:
        self.metadata = dict(self.metadata_records.get(T.METADATA_NAME, {}))
        if self._summary_raw is not None:
            try:
                msg = _loads(self._summary_raw[1])
                self.summary_message = msg if isinstance(msg, dict) else None
            except (ValueError, UnicodeDecodeError, RecursionError):
                self._problem("the run summary message is not valid JSON")
        self.truncated = stop is not None
        self.complete = not self.truncated and not self.damaged
        span = ""
        if self.start_ns is not None and self.end_ns is not None:
            span = (f", last log time {self.end_ns} ns ({_iso(self.end_ns)}), "
                    f"{(self.end_ns - self.start_ns) / 1e9:.3f} s after the first")
        read = f"{self.message_count} messages{span}"
        if self.complete:
            self.salvage_note = f"complete: {read}"
            return
        parts = []
        if stop is not None:
            parts.append(f"truncated: {stop}; salvaged {self.bytes_read} of {self.file_size} bytes")
        if self.problems:
            more = f" (and {len(self.problems) - 1} more)" if len(self.problems) > 1 else ""
            parts.append(f"damaged: {self.problems[0]}{more}")
        self.salvage_note = "; ".join(parts) + f"; read {read}"
        log.warning("%s: %s", self.path, self.salvage_note)




def open_recording(path: str | os.PathLike) -> Recording:
    """Read the recording at ``path`` (see the module docstring)."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise RecordingError(f"{p}: no such file") from None
    except OSError as exc:
        raise RecordingError(f"{p}: cannot be read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise RecordingError(f"{p}: is a folder, not a recording file")
    if not stat.S_ISREG(st.st_mode):
        raise RecordingError(f"{p}: is not a regular file (a pipe or a device?), not a recording")
    try:
        f = open(p, "rb")
    except OSError as exc:
        raise RecordingError(f"{p}: cannot be read: {exc.strerror or exc}") from None
    rec = Recording(p)
    try:
        with f:
            size = os.fstat(f.fileno()).st_size
            rec.file_size = size
            rec._compiled = size >= COMPILED_FROM
            if size == 0:
                raise RecordingError(f"{p}: is empty (0 bytes); the recorder wrote nothing")
            magic = f.read(len(MAGIC))
            if magic != MAGIC[:len(magic)]:
                raise RecordingError(f"{p}: is not an MCAP file (it starts with {magic[:8]!r}, "
                                     f"expected the MCAP magic {MAGIC!r})")
            if len(magic) < len(MAGIC):
                raise RecordingError(f"{p}: is cut short inside the MCAP magic ({size} bytes); nothing to read")
            stop = rec._scan(f, size)
    except RecordingError:
        raise
    except OSError as exc:
        raise RecordingError(f"{p}: cannot be read: {exc}") from None
    if not rec._is_asvops():
        if stop is not None or rec.problems:
            why = stop if stop is not None else rec.problems[0]
            raise RecordingError(f"{p}: an MCAP file damaged before any asvops data could be read ({why})")
        found = ", ".join(sorted({ch.topic for ch in rec._channels.values()})) or "none"
        raise RecordingError(f"{p}: an MCAP file but not an asvops recording (no asvops topics; topics: {found})")
    rec._finish(stop)
    return rec

"""The reader's two walks over a block of MCAP records, in Python and compiled (asvops.recording._walk, for
large recordings), against a plain walk written from the format, on random blocks whole and damaged: the
messages a reader wants, and the index of a chunk made at open."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from asvops.recording.reader import _Damage, _wanted_messages

MESSAGE = 0x05


def _pick(rng: np.random.Generator, values: list[int]) -> int:
    return values[int(rng.integers(0, len(values)))]  # Python ints: numpy would round 2**64 - 1 to a float


def _block(rng: np.random.Generator, count: int) -> bytes:
    """Random records: messages on channels 0…5 and 65535 (log times anywhere in u64, data 0…40 bytes), and
    other records (schemas, channels, unknown opcodes) with random bodies."""
    out = bytearray()
    for _ in range(count):
        if rng.random() < 0.7:
            cid = int(rng.choice([0, 1, 2, 3, 4, 5, 65535]))
            t = _pick(rng, [0, 1, 2**63, 2**64 - 1, int(rng.integers(0, 2**62))])
            data = rng.bytes(int(rng.integers(0, 41)))
            body = struct.pack("<HIQQ", cid, int(rng.integers(0, 2**32)), t, int(rng.integers(0, 2**63))) + data
            out += struct.pack("<BQ", MESSAGE, len(body)) + body
        else:
            body = rng.bytes(int(rng.integers(0, 60)))
            out += struct.pack("<BQ", int(rng.choice([0x03, 0x04, 0x06, 0x80, 0xFF])), len(body)) + body
    return bytes(out)


def _plain_walk(buf: bytes, wanted: set[int], lo: int, hi: int) -> list | str:
    """The messages wanted, or the damage text of the first record that is not whole."""
    out, pos = [], 0
    while pos < len(buf):
        if len(buf) - pos < 9:
            return f"record header cut short at byte {pos}"
        opcode, length = struct.unpack_from("<BQ", buf, pos)
        if pos + 9 + length > len(buf):
            return f"record at byte {pos} runs past the end"
        if opcode == MESSAGE:
            if length < 22:
                return f"message record of {length} bytes is too short"
            cid, _, t, _ = struct.unpack_from("<HIQQ", buf, pos + 9)
            if cid in wanted and lo <= t < hi:
                out.append((cid, t, buf[pos + 9 + 22:pos + 9 + length]))
        pos += 9 + length
    return out


def _walked(buf: bytes, wanted: set[int], lo: int, hi: int, compiled: bool = True) -> list | str:
    try:
        return _wanted_messages(buf, wanted, lo, hi, compiled)
    except _Damage as exc:
        text = str(exc)
        return text[text.index("record at byte"):] if "runs past the end" in text else text


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("seed", range(40))
def test_the_walk_finds_the_messages_a_plain_walk_finds(seed: int, compiled: bool) -> None:
    rng = np.random.default_rng(seed)
    buf = _block(rng, int(rng.integers(0, 300)))
    for _ in range(10):
        wanted = {int(c) for c in rng.choice([0, 1, 2, 3, 4, 5, 65535, 70000], size=int(rng.integers(0, 5)))}
        lo = _pick(rng, [0, 1, 2**62, 2**63])
        hi = _pick(rng, [lo, lo + 1, 2**63, 2**64 - 1, 2**64, 2**65])
        assert _walked(buf, wanted, lo, hi, compiled) == _plain_walk(buf, wanted, lo, hi)


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("seed", range(40))
def test_a_damaged_block_stops_the_walk_where_a_plain_walk_stops(seed: int, compiled: bool) -> None:
    rng = np.random.default_rng(1000 + seed)
    buf = bytearray(_block(rng, int(rng.integers(1, 200))))
    how = seed % 3
    if how == 0:  # cut anywhere
        buf = buf[:int(rng.integers(0, len(buf)))]
    elif how == 1:  # a length field that claims too much, or anything
        at = int(rng.integers(0, len(buf) - 8))
        buf[at:at + 8] = struct.pack("<Q", _pick(rng, [len(buf), 2**63, 2**64 - 1, int(rng.integers(0, 99))]))
    else:  # a message body shorter than its header
        short = struct.pack("<BQ", MESSAGE, int(rng.integers(0, 22))) + bytes(21)
        at = int(rng.integers(0, len(buf)))
        buf = buf[:at] + short + buf[at:]
    buf = bytes(buf)
    everything = {0, 1, 2, 3, 4, 5, 65535}
    assert _walked(buf, everything, 0, 2**64, compiled) == _plain_walk(buf, everything, 0, 2**64)


def test_the_walk_never_reads_past_a_block_that_ends_inside_a_header() -> None:
    record = struct.pack("<BQ", MESSAGE, 22) + struct.pack("<HIQQ", 1, 0, 5, 0)
    for cut in range(len(record)):
        assert _walked(record[:cut], {1}, 0, 10) == _plain_walk(record[:cut], {1}, 0, 10)
    assert _walked(record, {1}, 0, 10) == [(1, 5, b"")]


# ----------------------------------------------------------------------------------- indexing a chunk at open

def _mcap_record(rec) -> bytes:
    from mcap.data_stream import RecordBuilder

    builder = RecordBuilder()
    rec.write(builder)
    return builder.end()


def _random_chunk_records(rng: np.random.Generator, known: dict[int, str], clean: bool) -> list[tuple]:
    """Schemas, channels (some on /run/summary), messages (several at one time on /run/summary) and records of
    other kinds, in a random order, as specs. Unless ``clean``: also channels redefined or on a schema never
    defined, schema 0, and messages on channels not defined (yet)."""
    specs: list[tuple] = []
    defined = dict(known)
    for _ in range(int(rng.integers(1, 40))):
        u = rng.random()
        if u < 0.1 and not clean:
            specs.append(("schema", _pick(rng, [0, 1, 1, 2]), _pick(rng, [0, 1])))
        elif u < 0.25:
            cid = _pick(rng, [1, 2, 3, 4, 9])
            if clean and cid in defined:
                continue
            topic = _pick(rng, ["/run/summary", "/loop/inputs", "/raw/gps/rx", "/run/summary"])
            specs.append(("channel", cid, _pick(rng, [0, 1] if clean else [0, 0, 1, 2, 7]), topic))
            defined[cid] = topic
        elif u < 0.9:
            cid = _pick(rng, list(defined) if clean else [*known, 1, 2, 3, 4, 9, 5])
            specs.append(("message", cid, _pick(rng, [5, 5, 7, 2**63, 2**64 - 1, int(rng.integers(0, 10))]),
                          f'{{"n": {len(specs)}}}'.encode()))
        else:
            specs.append(("other", _pick(rng, [0x06, 0x0B, 0x80]), rng.bytes(int(rng.integers(0, 20)))))
    return specs


def _spec_bytes(spec: tuple) -> bytes:
    from mcap.records import Channel, Message, Schema

    kind = spec[0]
    if kind == "schema":
        return _mcap_record(Schema(id=spec[1], name=f"s{spec[2]}", encoding="jsonschema", data=b"{}"))
    if kind == "channel":
        return _mcap_record(Channel(id=spec[1], topic=spec[3], message_encoding="json", metadata={},
                                    schema_id=spec[2]))
    if kind == "message":
        return _mcap_record(Message(channel_id=spec[1], log_time=spec[2], data=spec[3], publish_time=spec[2],
                                    sequence=0))
    return struct.pack("<BQ", spec[1], len(spec[2])) + spec[2]


def _expected(chunks: list[list[tuple]], cut: int) -> tuple[dict, tuple | None, str | None]:
    """A plain, record-by-record index of the chunks (the last one cut by ``cut`` bytes): the message counts
    per channel, the latest /run/summary (time, data) and the first damage, of the chunks kept."""
    from asvops.recording.reader import _define

    schemas: dict = {}
    channels: dict = {}
    counts: dict[int, int] = {}
    summary = None
    damage = None
    for i, chunk in enumerate(chunks):
        s, c, n, latest = dict(schemas), dict(channels), dict(counts), summary
        data = b"".join(_spec_bytes(spec) for spec in chunk)
        end = len(data) - (cut if i == len(chunks) - 1 else 0)
        pos = 0
        try:
            for spec in chunk:
                size = len(_spec_bytes(spec))
                if pos >= end:  # cut where a record began: the chunk just holds fewer
                    break
                if pos + size > end:
                    raise _Damage("cut" if end - pos >= 9 else "header")
                if spec[0] == "schema":
                    _define(s, None, _mcap_parse(spec))
                elif spec[0] == "channel":
                    _define(c, s, _mcap_parse(spec))
                elif spec[0] == "message":
                    if spec[1] not in c:
                        raise _Damage(f"message on undefined channel {spec[1]}")
                    n[spec[1]] = n.get(spec[1], 0) + 1
                    if c[spec[1]].topic == "/run/summary" and (latest is None or spec[2] >= latest[0]):
                        latest = (spec[2], spec[3])
                pos += size
        except _Damage as exc:
            damage = str(exc)
            break
        schemas, channels, counts, summary = s, c, n, latest
    return _by_topic(channels, counts), summary, damage


def _mcap_parse(spec: tuple):
    from mcap.records import Channel, Schema

    if spec[0] == "schema":
        return Schema(id=spec[1], name=f"s{spec[2]}", encoding="jsonschema", data=b"{}")
    return Channel(id=spec[1], topic=spec[3], message_encoding="json", metadata={}, schema_id=spec[2])


def _by_topic(channels: dict, counts: dict[int, int]) -> dict[str, int]:
    out: dict[str, int] = {}
    for cid, n in counts.items():
        out[channels[cid].topic] = out.get(channels[cid].topic, 0) + n
    return out


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("seed", range(60))
def test_a_chunk_is_indexed_as_a_plain_walk_indexes_it(tmp_path, monkeypatch, seed: int, compiled: bool) -> None:
    from mcap.records import Chunk, DataEnd, Header

    from asvops.recording import reader
    from asvops.recording.reader import MAGIC, open_recording

    monkeypatch.setattr(reader, "COMPILED_FROM", 0 if compiled else 2**62)

    rng = np.random.default_rng(5000 + seed)
    first = [("schema", 1, 0), ("channel", 1, 1, "/loop/inputs"), ("channel", 2, 0, "/run/summary"),
             ("message", 2, 5, b'{"first": 1}'), ("message", 1, 4, b"{}")]
    clean = seed % 2 == 0
    chunks = [first, _random_chunk_records(rng, {1: "/loop/inputs", 2: "/run/summary"}, clean)]
    cut = 0 if clean else _pick(rng, [0, 0, 1, 5, 9, 12, 30])
    blob = bytearray(MAGIC + _mcap_record(Header(profile="", library="asvops test")))
    for i, chunk in enumerate(chunks):
        data = b"".join(_spec_bytes(spec) for spec in chunk)
        if i == len(chunks) - 1 and cut:
            data = data[:max(0, len(data) - cut)]
        blob += _mcap_record(Chunk(message_start_time=0, message_end_time=0, uncompressed_size=len(data),
                                   uncompressed_crc=0, compression="", data=data))
    blob += _mcap_record(DataEnd(data_section_crc=0))
    path = tmp_path / "r.mcap"
    path.write_bytes(bytes(blob))
    counts, summary, damage = _expected(chunks, cut)
    r = open_recording(path)
    assert r._compiled is compiled
    assert {topic: n for topic, (_, n) in r.topics().items() if n} == counts
    assert r._summary_raw == summary
    problems = [p for p in r.problems if "chunk record" in p]
    if damage is None:
        assert problems == []
    else:
        (problem,) = problems
        if damage == "cut":
            assert "runs past its end" in problem, problem
        elif damage == "header":
            assert "record header cut short" in problem, problem
        else:
            assert problem.endswith(damage), (problem, damage)

"""The reader: clear errors for what is not a recording, salvage of truncated and damaged files (fuzzed), and
log-time ordered, filtered iteration."""

import io
import json
import math
import os
import random
from typing import Any

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from asvops.errors import RecordingError
from asvops.recording import Recorder, open_recording
from asvops.recording import topics as T

T0 = 1_700_000_000_000_000_000
META = {"mission": "fuzz", "mode": "mock"}


class Memory(io.BytesIO):
    """A stream that keeps its bytes after close."""

    def close(self) -> None:
        self.kept = self.getvalue()
        super().close()


def record(messages, *, chunked=True, chunk_size=2048, compression="zstd", summary=True, **kw) -> bytes:
    stream = Memory()
    rec = Recorder(stream, metadata=META, attachments=[("profile.toml", b"[vessel]\n", "application/toml")],
                   fsync=False, chunked=chunked, chunk_size=chunk_size, compression=compression, **kw)
    for m in messages:
        assert rec.write(*m)
    rec.close(T.run_summary(1.0, "done", 0) if summary else None)
    assert not rec.failed
    return stream.kept


def cycle(n: int) -> list:
    out = []
    for i in range(n):
        t_ns = T0 + i * 20_000_000
        out.append((T.LOOP_TIMING, t_ns, T.loop_timing(i, i * 0.02, i * 0.02, 1e-3, 1e-5, False)))
        out.append((T.raw_topic("gps", "rx"), t_ns - 7_000_000, T.raw_bytes("gps", "rx", i * 0.02, b"$GP,%d\r\n" % i)))
        if i % 10 == 0:
            out.append((T.EVENTS, t_ns, T.log_message(t_ns, "info", f"tick {i}")))
    return out


@pytest.fixture(scope="module")
def small_files():
    """A small finished recording, chunked (zstd, tiny chunks), chunked uncompressed and unchunked."""
    msgs = cycle(120)
    return {"zstd": record(msgs), "none": record(msgs, compression="none"),
            "unchunked": record(msgs, chunked=False)}, msgs


def write(tmp_path, data: bytes, name="r.mcap"):
    p = tmp_path / name
    p.write_bytes(data)
    return p


# ----------------------------------------------------------------------------------------------------- errors

def test_clear_errors_for_what_is_not_a_recording(tmp_path):
    with pytest.raises(RecordingError, match="missing.mcap: no such file"):
        open_recording(tmp_path / "missing.mcap")
    with pytest.raises(RecordingError, match="is empty"):
        open_recording(write(tmp_path, b""))
    with pytest.raises(RecordingError, match="is a folder"):
        open_recording(tmp_path)
    with pytest.raises(RecordingError, match="not an MCAP file"):
        open_recording(write(tmp_path, b"GARBAGE!" * 100))
    with pytest.raises(RecordingError, match="not an MCAP file"):
        open_recording(write(tmp_path, b"x"))
    with pytest.raises(RecordingError, match="cut short inside the MCAP magic"):
        open_recording(write(tmp_path, b"\x89MCA"))


def test_a_pipe_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    with pytest.raises(RecordingError, match="not a regular file"):
        open_recording(fifo)


def test_a_foreign_mcap_is_refused(tmp_path):
    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="someone else")
    sid = w.register_schema("geometry_msgs/Twist", "jsonschema", b"{}")
    cid = w.register_channel("/cmd_vel", "json", sid)
    w.add_message(cid, 1, b"{}", 1)
    w.finish()
    with pytest.raises(RecordingError, match=r"not an asvops recording \(no asvops topics; topics: /cmd_vel\)"):
        open_recording(write(tmp_path, buf.getvalue()))


def test_an_asvops_file_cut_right_after_its_header_is_salvaged_empty(tmp_path, small_files):
    files, _ = small_files
    data = files["zstd"]
    header_end = 8 + 9 + int.from_bytes(data[9:17], "little")
    r = open_recording(write(tmp_path, data[:header_end]))
    assert r.truncated and r.message_count == 0 and list(r.messages()) == [] and r.metadata == {}
    assert "0 messages" in r.salvage_note


# --------------------------------------------------------------------------------------------- finished files

@pytest.mark.parametrize("kind", ["zstd", "none", "unchunked"])
def test_finished_files_read_completely_in_log_time_order(tmp_path, small_files, kind):
    files, msgs = small_files
    r = open_recording(write(tmp_path, files[kind]))
    assert r.complete and not r.truncated and not r.damaged and r.problems == []
    got = list(r.messages())
    assert len(got) == len(msgs) + 1 == r.message_count
    times = [t for _, t, _ in got]
    assert times == sorted(times)
    assert sorted(got[:-1], key=lambda m: (m[1], m[0])) == sorted(msgs, key=lambda m: (m[1], m[0]))
    assert r.attachments == {"profile.toml": b"[vessel]\n"} and r.metadata["mission"] == "fuzz"
    assert r.summary_message["reason"] == "done"
    assert r.topics() == {T.LOOP_TIMING: ("asvops.LoopTiming", 120), "/raw/gps/rx": ("asvops.RawBytes", 120),
                          T.EVENTS: ("foxglove.Log", 12), T.RUN_SUMMARY: ("asvops.Summary", 1)}
    assert r.start_ns == T0 - 7_000_000 and r.header_library.startswith("asvops")


def test_topic_and_time_filters(tmp_path, small_files):
    files, msgs = small_files
    r = open_recording(write(tmp_path, files["zstd"]))
    lo, hi = T0 + 20 * 20_000_000, T0 + 40 * 20_000_000
    got = list(r.messages([T.LOOP_TIMING, T.EVENTS], start_ns=lo, end_ns=hi))
    want = sorted([m for m in msgs if m[0] in (T.LOOP_TIMING, T.EVENTS) and lo <= m[1] < hi],
                  key=lambda m: m[1])
    assert [(a, b) for a, b, _ in got] == [(a, b) for a, b, _ in want]
    assert [m["tick"] for _, _, m in r.messages(T.LOOP_TIMING, end_ns=T0 + 1)] == [0]
    assert list(r.messages("/nothing")) == []


def test_ties_keep_file_order_and_out_of_order_writes_are_sorted(tmp_path):
    msgs = [(T.EVENTS, T0 + 10 - (i % 5), T.log_message(0, "info", str(i))) for i in range(200)]
    r = open_recording(write(tmp_path, record(msgs, chunk_size=256, summary=False)))
    got = [(t, int(m["message"])) for topic, t, m in r.messages(T.EVENTS)]
    assert got == sorted(((T0 + 10 - (i % 5), i) for i in range(200)))
    assert r.summary_message["reason"] == "closed without a summary"


@pytest.mark.parametrize("seed", range(6))
def test_in_order_chunks_and_overlapping_ones_read_in_log_time_order(tmp_path, seed):
    """Chunks in order are read straight through, overlapping ones merged: either way log-time order, ties in
    file order. Late messages (1-3 s back, past the recorder's reordering window) make chunks overlap."""
    rng = np.random.default_rng(seed)
    t, msgs = T0, []
    for i in range(400):
        t += int(rng.integers(0, 3)) * 10_000_000  # ties too
        late = rng.random() < 0.03
        msgs.append((T.EVENTS, t - (int(rng.integers(1, 4)) * 1_000_000_000 if late else 0),
                     T.log_message(0, "info", str(i))))
    r = open_recording(write(tmp_path, record(msgs, chunk_size=int(rng.integers(200, 3000)), summary=False)))
    got = [(t, int(m["message"])) for _, t, m in r.messages(T.EVENTS)]
    assert sorted(t for t, _ in got) == [t for t, _ in got] and len(got) == len(msgs)
    assert sorted(got) == sorted((m[1], i) for i, m in enumerate(msgs))
    spans = sorted((b.t_min, b.t_max) for b in r._blocks if b.chunk)
    overlapping = sum(a[1] >= b[0] for a, b in zip(spans, spans[1:]))
    assert 0 < overlapping < len(spans) - 1  # both ways of reading were taken


# ---------------------------------------------------------------------------------------------- truncation

@pytest.mark.parametrize("kind", ["zstd", "unchunked"])
def test_truncation_at_every_few_hundred_bytes(tmp_path, small_files, kind):
    files, msgs = small_files
    data = files[kind]
    full = open_recording(write(tmp_path, data, "full.mcap"))
    everything = list(full.messages())
    counts = []
    path = tmp_path / "cut.mcap"
    for cut in list(range(0, len(data), 233)) + [len(data) - 1]:
        path.write_bytes(data[:cut])
        try:
            r = open_recording(path)
        except RecordingError as exc:
            assert str(path) in str(exc)
            assert cut < 200, f"an asvops file cut at {cut} was refused: {exc}"
            counts.append(0)
            continue
        assert r.truncated and not r.complete
        got = list(r.messages())
        assert len(got) == r.message_count
        assert all(m in everything for m in got)
        counts.append(len(got))
        if cut > 400:
            assert r.metadata["mission"] == "fuzz" and r.attachments
    assert counts == sorted(counts), counts
    assert counts[-1] == len(msgs) + 1  # cut inside the closing magic: every message is still there
    assert counts[len(counts) // 2] > 0


# --------------------------------------------------------------------------------------------------- fuzzing

def _open_and_read(path):
    """Either a RecordingError or a recording whose messages iterate without any exception."""
    try:
        r = open_recording(path)
    except RecordingError as exc:
        assert str(path) in str(exc)
        return None
    got = list(r.messages())
    assert len(got) <= r.message_count
    assert isinstance(r.salvage_note, str) and r.salvage_note
    return r


fuzz = settings(max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
                deadline=None)


@fuzz
@given(data=st.data())
def test_random_truncation_points(tmp_path, small_files, data):
    files, _ = small_files
    blob = files[data.draw(st.sampled_from(sorted(files)))]
    cut = data.draw(st.integers(0, len(blob)))
    r = _open_and_read(write(tmp_path, blob[:cut], "t.mcap"))
    if cut > 300:
        assert r is not None


@fuzz
@given(data=st.data())
def test_random_byte_flips(tmp_path, small_files, data):
    files, _ = small_files
    blob = bytearray(files[data.draw(st.sampled_from(sorted(files)))])
    for _ in range(data.draw(st.integers(1, 8))):
        pos = data.draw(st.integers(8, len(blob) - 1))
        blob[pos] ^= data.draw(st.integers(1, 255))
    _open_and_read(write(tmp_path, bytes(blob), "f.mcap"))


@fuzz
@given(garbage=st.binary(min_size=0, max_size=3000))
def test_random_garbage_after_the_magic(tmp_path, garbage):
    _open_and_read(write(tmp_path, b"\x89MCAP0\r\n" + garbage, "g.mcap"))


@fuzz
@given(data=st.data())
def test_garbage_spliced_into_a_recording(tmp_path, small_files, data):
    files, _ = small_files
    blob = files[data.draw(st.sampled_from(sorted(files)))]
    pos = data.draw(st.integers(8, len(blob)))
    junk = data.draw(st.binary(min_size=1, max_size=64))
    keep_tail = data.draw(st.booleans())
    _open_and_read(write(tmp_path, blob[:pos] + junk + (blob[pos:] if keep_tail else b""), "s.mcap"))


def test_huge_lengths_in_a_damaged_file_do_not_allocate(tmp_path, small_files):
    files, _ = small_files
    blob = bytearray(files["zstd"])
    rng = random.Random(7)
    for _ in range(40):
        b = bytearray(blob)
        pos = rng.randrange(8, len(b) - 8)
        b[pos:pos + 8] = (2**63 + rng.randrange(2**40)).to_bytes(8, "little")
        _open_and_read(write(tmp_path, bytes(b), "h.mcap"))


def test_damaged_chunk_in_the_middle_is_skipped_and_the_rest_read(tmp_path, small_files):
    files, msgs = small_files
    blob = bytearray(files["none"])
    # flip a byte inside the JSON of a message in the middle: the chunk CRC catches it
    at = blob.find(b'"tick":60,')
    blob[at + 3] ^= 0x20
    r = open_recording(write(tmp_path, bytes(blob)))
    assert r.damaged and not r.complete and not r.truncated
    assert "CRC" in r.problems[0] and "damaged" in r.salvage_note
    ticks = [m["tick"] for _, _, m in r.messages(T.LOOP_TIMING)]
    assert 60 not in ticks and 0 in ticks and 119 in ticks
    assert r.summary_message is not None


def test_damaged_index_loses_no_data_but_is_reported(tmp_path, small_files):
    files, msgs = small_files
    blob = bytearray(files["zstd"])
    blob[-40] ^= 0xFF  # inside the summary section / footer
    r = open_recording(write(tmp_path, bytes(blob)))
    assert r.damaged and not r.truncated and "index" in r.problems[0]
    assert r.message_count == len(msgs) + 1 and len(list(r.messages())) == len(msgs) + 1


def test_unchunked_damage_inside_json_is_skipped_when_iterating(tmp_path, small_files, caplog):
    files, _ = small_files
    blob = bytearray(files["unchunked"])
    at = blob.find(b'"tick":60,')
    blob[at] = ord("{")  # no CRC protects a top-level message: the JSON no longer parses
    r = open_recording(write(tmp_path, bytes(blob)))
    ticks = [m["tick"] for _, _, m in r.messages(T.LOOP_TIMING)]
    assert 60 not in ticks and len(ticks) == 119 and r.decode_errors == 1
    assert "does not decode" in caplog.text


def test_messages_iterates_lazily_in_bounded_memory(tmp_path):
    msgs = [(T.LOOP_TIMING, T0 + i, T.loop_timing(i, 0, 0, 0, 0, False)) for i in range(3000)]
    r = open_recording(write(tmp_path, record(msgs, chunk_size=4096)))
    assert len(r._blocks) > 20
    it = r.messages()
    first = next(it)
    assert first[2]["tick"] == 0
    assert sum(1 for _ in it) == 3000  # the rest, plus the summary
    assert json.dumps(r.topics())


@pytest.mark.parametrize("data", [
    b'{"a":1.5,"b":[1,2,3],"c":"x"}', b'{"big":1180591620717411303424,"neg":-18446744073709551617}',
    b'{"n":NaN,"i":-Infinity}', b' {"a":1} ', b'{"u":"\\u00e9\\ud83d\\ude00"}', b'{"f":0.1234567890123456789012}',
    b'[18446744073709551615, 9223372036854775807, -9223372036854775808]', b'{"deep":' + b"[" * 50 + b"]" * 50 + b"}"])
def test_messages_decode_exactly_as_json_reads_them(data):
    """msgspec reads the messages (it is faster); wherever it would read differently, json does."""
    from asvops.recording.reader import _loads

    got, want = _loads(data), json.loads(data)
    assert json.dumps(got) == json.dumps(want) and type(got) is type(want)


@pytest.mark.parametrize("data", [b'{"a":', b'{"a":1}x', b"\xff\xfe", b'{"a":01}'])
def test_what_json_refuses_is_refused(data):
    from asvops.recording.reader import _loads

    with pytest.raises((ValueError, UnicodeDecodeError)):
        _loads(data)


# --------------------------------------------------------------------------------------------- typed messages

class _Pose(msgspec.Struct):
    p: Any = None
    t: Any = None


_JSON = st.recursive(st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=False)
                     | st.text(max_size=6), lambda kids: st.lists(kids, max_size=3)
                     | st.dictionaries(st.text(max_size=3), kids, max_size=3), max_leaves=12)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["p", "t", "q", "cov", ""]), _JSON, max_size=5))
def test_a_struct_gets_each_field_as_json_reads_it(message):
    """Into a Struct: each field it names as the dict json reads would hold (a missing one None), the other
    keys skipped; integers past 64 bits exact."""
    from asvops.recording.reader import _StructDecoder

    data = json.dumps(message).encode()
    got, want = _StructDecoder(_Pose)(data), json.loads(data)
    for name in ("p", "t"):
        assert json.dumps(getattr(got, name)) == json.dumps(want.get(name))


def test_a_struct_reads_what_only_json_reads_and_refuses_what_is_not_an_object():
    from asvops.recording.reader import _StructDecoder

    got = _StructDecoder(_Pose)(b'{"p":[NaN,1.0,-Infinity],"x":1}')  # msgspec refuses the tokens, json reads them
    assert np.isnan(got.p[0]) and got.p[1:] == [1.0, -math.inf] and got.t is None
    for data in (b"[1.0,2.0,3.0]", b"3", b'{"p":', b'{"p": 1}x'):
        with pytest.raises(ValueError):
            _StructDecoder(_Pose)(data)


def test_typed_topics_read_into_their_struct_and_a_message_that_is_not_one_is_skipped(tmp_path, caplog):
    msgs = [(T.STATE_ESTIMATE, T0 + i * 100_000_000, {"t": i / 10, "p": [1.0, 2.0, 3.0], "nu": [0.0, 0.0, 0.0]})
            for i in range(5)] + [(T.EVENTS, T0 + 1, T.log_message(T0 + 1, "info", "hello"))]
    blob = bytearray(record(msgs, chunked=False))
    at = blob.find(b'{"t":0.2,')  # the third estimate's JSON, whose length stays as it was
    end = blob.index(b"}", at) + 1
    blob[at:end] = b"[" + b" " * (end - at - 2) + b"]"  # still JSON, but an array, not an object
    r = open_recording(write(tmp_path, bytes(blob)))
    read = list(r.messages([T.STATE_ESTIMATE, T.EVENTS], types={T.STATE_ESTIMATE: _Pose}))
    poses = [(t, m) for topic, t, m in read if topic == T.STATE_ESTIMATE]
    assert [m.t for _, m in poses] == [0.0, 0.1, 0.3, 0.4] and all(m.p == [1.0, 2.0, 3.0] for _, m in poses)
    assert [m["message"] for topic, _, m in read if topic == T.EVENTS] == ["hello"]  # not typed: a dict
    assert r.decode_errors == 1 and "valid JSON, but not a _Pose" in caplog.text


def _everything_read(path, compiled: bool, monkeypatch) -> tuple:
    from asvops.recording import reader

    monkeypatch.setattr(reader, "COMPILED_FROM", 0 if compiled else 2**62)
    try:
        r = open_recording(path)
    except RecordingError as exc:
        return ("refused", str(exc))
    assert r._compiled is compiled
    return (r.problems, r.salvage_note, r.topics(), r.start_ns, r.end_ns, r.summary_message, list(r.messages()),
            r.decode_errors)


@fuzz
@given(data=st.data())
def test_the_compiled_walk_reads_a_damaged_file_as_the_python_walk_does(tmp_path, small_files, monkeypatch, data):
    files, _ = small_files
    blob = bytearray(files[data.draw(st.sampled_from(sorted(files)))])
    for _ in range(data.draw(st.integers(0, 6))):
        pos = data.draw(st.integers(8, len(blob) - 1))
        blob[pos] ^= data.draw(st.integers(1, 255))
    cut = data.draw(st.integers(len(blob) // 2, len(blob)))
    path = write(tmp_path, bytes(blob[:cut]), "c.mcap")
    assert _everything_read(path, True, monkeypatch) == _everything_read(path, False, monkeypatch)

"""The recorder's JSON: orjson's speed with json's meaning.

Whatever a message holds (NaN, ±inf, -0.0, subnormals, integers past 64 bits, numpy scalars and arrays of any
float width, tuples, text with the word null in it), ``encode`` writes what reads back (with json, and with the
recording reader) as exactly the values json.dumps writes for the message with numpy made Python and non-finite
floats made null, floats bit for bit and keys in order; ``replaced`` is True exactly when there was a non-finite
float; what json refuses is refused. The oracle here (``plain``, ``nonfinite``) is written apart from the
recorder's own code.
"""

import collections
import enum
import json
import math
import random
import struct
from decimal import Decimal

import numpy as np
import orjson
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from asvops.recording import Recorder, open_recording
from asvops.recording import topics as T
from asvops.recording.reader import _loads
from asvops.recording.writer import _encode_json, encode

T0 = 1_700_000_000_000_000_000
META = {"mission": "encode", "mode": "test"}
AWKWARD_FLOATS = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 1 / 3, 1e16,
                  1e22, 1e-7, 2.0**63, 2.0**64, 123456789012345680.0, math.nan, -math.nan, math.inf, -math.inf,
                  6.407201846414523e-05, -1.3242e-05, 1e-05, 0.0001]  # orjson writes those as 0.0000…
AWKWARD_INTS = [0, -1, 2**53 + 1, 2**63 - 1, 2**63, 2**64 - 1, 2**64, -2**63, -2**63 - 1, 10**19, 10**30, -10**30]
AWKWARD_TEXT = ["", "null", "NaN", "Infinity", "x null y", "ünïcødé", "\u2028\u2029", "\x00\x1f\x7f", '"\\/', "😀"]


def same(a, b) -> bool:
    """Equal, floats bit for bit, types kept (1 is not 1.0, True is not 1), dict keys in the same order."""
    if isinstance(a, float) or isinstance(b, float):
        return type(a) is type(b) and struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, dict):
        return isinstance(b, dict) and list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def plain(obj):
    """``obj`` as json writes it: numpy as the Python it stands for (a float32 is the double it is), tuples as
    lists, a non-finite float as None."""
    if isinstance(obj, (np.ndarray, np.generic)):
        return plain(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    return obj


def nonfinite(obj) -> bool:
    """Whether ``obj`` holds a non-finite float anywhere."""
    if isinstance(obj, (np.ndarray, np.generic)):
        return nonfinite(obj.tolist())
    if isinstance(obj, float):
        return not math.isfinite(obj)
    if isinstance(obj, dict):
        return any(nonfinite(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return any(nonfinite(v) for v in obj)
    return False


def reader_misreads(obj) -> bool:
    """Whether ``obj`` holds an integer the recording reader reads as a float: one below -2**63 with only 19
    digits (its check for integers past 64 bits looks for 20 digits in a row). json writes such integers the
    same way, so this is the reader's, not the encoder's (see test_the_reader_misreads_19_digit_negatives)."""
    if isinstance(obj, (np.ndarray, np.generic)):
        return reader_misreads(obj.tolist())
    if isinstance(obj, int) and not isinstance(obj, bool):
        return -10**19 < obj < -2**63
    if isinstance(obj, dict):
        return any(reader_misreads(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return any(reader_misreads(v) for v in obj)
    return False


def refuse_constants(token):
    raise ValueError(f"{token} is not JSON")


def check(message) -> tuple[bytes, bool]:
    data, replaced = encode(message)
    expected = plain(message)
    assert replaced is nonfinite(message), message
    back = json.loads(data, parse_constant=refuse_constants)  # strict JSON: no NaN/Infinity tokens
    assert same(back, expected), (message, data)
    assert same(back, json.loads(json.dumps(expected, allow_nan=False)))  # what json writes for it
    if not reader_misreads(message):
        assert same(_loads(data), expected), (message, data)  # the reader's fast path: long integers too
    return data, replaced


# ------------------------------------------------------------------------------------------------- hypothesis

floats = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True) | st.sampled_from(AWKWARD_FLOATS)
ints = st.integers() | st.sampled_from(AWKWARD_INTS)
text = st.text(max_size=12) | st.sampled_from(AWKWARD_TEXT)
numpy_scalars = (floats.map(np.float64) | st.floats(width=32).map(np.float32) | st.floats(width=16).map(np.float16)
                 | st.integers(-2**63, 2**63 - 1).map(np.int64) | st.integers(0, 2**64 - 1).map(np.uint64)
                 | st.integers(-128, 127).map(np.int8) | st.booleans().map(np.bool_))
numpy_arrays = (st.lists(floats, max_size=6).map(lambda v: np.array(v, dtype=np.float64))
                | st.lists(st.floats(width=32), max_size=6).map(lambda v: np.array(v, dtype=np.float32))
                | st.lists(floats, min_size=6, max_size=6).map(lambda v: np.array(v).reshape(2, 3))
                | st.lists(floats, min_size=6, max_size=6).map(lambda v: np.array(v).reshape(2, 3)[:, ::2])  # strided
                | st.lists(st.integers(0, 2**64 - 1), max_size=4).map(lambda v: np.array(v, dtype=np.uint64))
                | st.lists(st.booleans(), max_size=4).map(np.array)
                | floats.map(np.array))  # 0-d
leaves = st.none() | st.booleans() | ints | floats | text | numpy_scalars | numpy_arrays
values = st.recursive(leaves, lambda inner: st.lists(inner, max_size=4) | st.lists(inner, max_size=3).map(tuple)
                      | st.dictionaries(text, inner, max_size=4), max_leaves=25)
messages = st.dictionaries(text, values, max_size=6)


@settings(max_examples=500)
@given(message=messages)
def test_any_message_reads_back_as_json_writes_it(message):
    check(message)


@settings(max_examples=200)
@given(value=values)
def test_any_value_reads_back_as_json_writes_it(value):
    check(value)


# --------------------------------------------------------------------------------------------------- by hand

def random_value(rng: random.Random, depth: int = 0):
    r = rng.random()
    if depth < 4 and r < 0.3:
        n = rng.randrange(5)
        kind = rng.randrange(3)
        items = [random_value(rng, depth + 1) for _ in range(n)]
        if kind == 0:
            return {f"k{i}_{rng.choice(AWKWARD_TEXT)}": v for i, v in enumerate(items)}
        return items if kind == 1 else tuple(items)
    pick = rng.randrange(9)
    if pick == 0:
        return struct.unpack("<d", rng.randbytes(8))[0]  # any double, NaN payloads and subnormals included
    if pick == 1:
        return rng.choice(AWKWARD_FLOATS)
    if pick == 2:
        return rng.choice(AWKWARD_INTS) if rng.random() < 0.5 else rng.randrange(-10**6, 10**6)
    if pick == 3:
        return rng.choice(AWKWARD_TEXT)
    if pick == 4:
        return rng.choice([None, True, False])
    if pick == 5:
        return rng.choice([np.float64, np.float32, np.float16])(rng.choice(AWKWARD_FLOATS))
    if pick == 6:
        return rng.choice([np.int64(-2**63), np.uint64(2**64 - 1), np.int32(7), np.bool_(False)])
    if pick == 7:
        return np.array([rng.choice(AWKWARD_FLOATS) for _ in range(rng.randrange(1, 5))],
                        dtype=rng.choice([np.float64, np.float32]))
    return rng.uniform(-1e6, 1e6) * rng.choice([1.0, 1e-300, 1e294])


def random_messages(seed: int, n: int) -> list[dict]:
    rng = random.Random(seed)
    with np.errstate(over="ignore"):  # a float too big for float16 or float32 is its infinity: fine here
        return [{"i": i, **{f"f{j}": random_value(rng) for j in range(rng.randrange(1, 6))}} for i in range(n)]


def test_thousands_of_random_messages():
    msgs = random_messages(1, 3000)
    replaced = [check(m)[1] for m in msgs]
    assert 300 < sum(replaced) < 2700  # both kinds well represented


@pytest.mark.parametrize("message", [
    {"x": math.nan}, {"x": [1.0, -math.inf]}, {"x": (0.5, {"y": math.inf})}, {"x": np.float64("nan")},
    {"x": np.float32("inf")}, {"x": np.float16("-inf")}, {"x": np.array([[1.0, 2.0], [math.nan, 4.0]])},
    {"x": np.array([math.inf], dtype=np.float32)}, {"x": np.array(math.nan)},
])
def test_a_non_finite_float_anywhere_is_null_and_replaced(message):
    data, replaced = check(message)
    assert replaced and b"null" in data


@pytest.mark.parametrize("message", [
    {"x": None}, {"text": "null"}, {"null": 1}, {"x": [None, "nullable", 0.0]}, {"x": np.array([1.0, 2.0])},
    {"x": -0.0, "y": 5e-324}, {"big": 2**64 - 1, "small": -2**63, "huge": 10**40, "neg": -10**40},
])
def test_nothing_is_replaced_without_a_non_finite_float(message):
    assert check(message)[1] is False


def test_ordinary_messages_are_written_by_orjson():
    """What makes encode fast: a message without null is orjson's bytes (other characters as UTF-8)."""
    msg = T.log_message(T0, "info", "cycle 3 ünïcødé")
    assert encode(msg) == (orjson.dumps(msg), False)
    assert "ünïcødé".encode() in encode(msg)[0]
    msg = T.loop_timing(3, 1.5, 1.5001, 1.2e-3, 1e-4, False)
    assert encode(msg) == (orjson.dumps(msg), False)


class Level(enum.IntEnum):
    WARNING = 3


class Keyed(dict):
    pass


def _circular():
    x: list = []
    x.append(x)
    return x


def _deep(n: int):
    x: list = []
    for _ in range(n):
        x = [x]
    return x


def _reordered():
    d = collections.OrderedDict(a=1, b=2.5, c=[3])
    d.move_to_end("a")  # iteration order b, c, a; the dict's storage order is still a, b, c
    return d


@pytest.mark.parametrize("make", [
    lambda: {"x": object()}, lambda: {"x": b"bytes"}, lambda: {"x": Decimal("1.5")}, lambda: {"x": 1 + 2j},
    lambda: {"x": _circular()}, lambda: {"x": _deep(300)}, lambda: {"x": _deep(200)}, lambda: {1: "int key"},
    lambda: {2.5: "float key", None: 1, True: 2}, lambda: {(1, 2): "tuple key"}, lambda: {"x": "\ud800"},
    lambda: {"\udfff": 1}, lambda: _reordered(), lambda: {"x": Level.WARNING}, lambda: Keyed(b=1, a=2),
    lambda: {"x": {1.5, 2.5}}, lambda: {"x": frozenset([math.nan])}, lambda: {"x": np.array([1 + 2j])},
    lambda: {"x": np.array([2**70, 1], dtype=object)}, lambda: {"x": np.str_("numpy text")},
    lambda: {"x": [1, {"y": 2**100}], "z": math.nan},
])
def test_what_json_does_with_odd_objects_encode_does(make):
    """The standard library's encoder is the reference: refused alike, or the same values and ``replaced``."""
    try:
        ref = _encode_json(make())
    except (TypeError, ValueError, RecursionError) as exc:
        with pytest.raises(type(exc)):
            encode(make())
        return
    data, replaced = encode(make())
    assert replaced is ref[1]
    assert same(json.loads(data), json.loads(ref[0]))
    assert same(_loads(data), json.loads(ref[0]))


@pytest.mark.parametrize("x", [-2**63, -2**63 - 1, -(10**19 - 1), -10**19, 2**64 - 1, 2**64, -2**200])
def test_the_reader_reads_integers_around_64_bits_exactly(x):
    # -2**63 - 1 to -(10**19 - 1) have 19 digits, as fitting integers can, and orjson makes them floats
    data, _ = encode({"x": x, "y": [x, 0.5]})
    assert data == json.dumps({"x": x, "y": [x, 0.5]}, separators=(",", ":")).encode()  # json writes it the same
    got = _loads(data)
    assert type(got["x"]) is int and got == {"x": x, "y": [x, 0.5]}


# ---------------------------------------------------------------------------------------- through a recording

def test_random_messages_survive_a_recording(tmp_path):
    """Written by the recorder and read back by the reader: every value, in order, and the count of messages
    whose non-finite floats became null."""
    msgs = random_messages(2, 1500)
    path = tmp_path / "random.mcap"
    rec = Recorder(path, metadata=META, fsync=False, clock=lambda: T0, chunk_size=32 * 1024)
    for i, m in enumerate(msgs):
        assert rec.write(T.EVENTS, T0 + i * 1000, m)
    rec.close(log_time_ns=T0 + len(msgs) * 1000)
    assert not rec.failed and rec.rejected == 0
    got = [msg for topic, _, msg in open_recording(path).messages() if topic == T.EVENTS]
    assert len(got) == len(msgs)
    for sent, back in zip(msgs, got):
        if not reader_misreads(sent):
            assert same(back, plain(sent)), (sent, back)
    assert rec.counters()["nonfinite_replaced"] == sum(map(nonfinite, msgs)) > 0


def test_times_of_every_kind_are_taken_or_refused_as_before(tmp_path):
    """Plain ints take a short cut in the writer; numpy integers, bools and out-of-range times the long way."""
    path = tmp_path / "times.mcap"
    rec = Recorder(path, metadata=META, fsync=False, clock=lambda: T0)
    msg = T.loop_timing(0, 0.0, 0.0, 0.0, 0.0, False)
    assert rec.write(T.LOOP_TIMING, T0, msg)  # written
    assert rec.write(T.LOOP_TIMING, np.int64(T0 + 1), msg, np.uint64(T0 - 7))  # written, published earlier
    assert rec.write(T.LOOP_TIMING, True, msg)  # refused: not a time
    assert rec.write(T.LOOP_TIMING, 2**64, msg)  # refused: past MCAP's range
    assert rec.write(T.LOOP_TIMING, -1, msg)  # refused
    assert rec.write(T.LOOP_TIMING, T0 + 2, msg, T0 + 2)  # written, published at its log time
    assert rec.write(T.LOOP_TIMING, T0 + 3, msg, 0)  # written, published at 0
    assert rec.write(T.LOOP_TIMING, T0 + 4, msg, T0 + 5)  # written, a publish time after it: the log time
    assert rec.write(T.LOOP_TIMING, T0 + 5, msg, True)  # written, a bool publish time: the log time
    assert rec.write(T.LOOP_TIMING, T0 + 6, msg, -3)  # written, a negative publish time: the log time
    assert rec.write(T.LOOP_TIMING, 2**64 - 1, msg)  # written: the last nanosecond MCAP has
    rec.close(log_time_ns=2**64 - 1)
    assert rec.rejected == 6  # the three refused, and the three publish times replaced (each complained of)
    with open(path, "rb") as f:
        times = [(m.log_time, m.publish_time) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
                 if ch.topic == T.LOOP_TIMING]
    assert times == [(T0, T0), (T0 + 1, T0 - 7), (T0 + 2, T0 + 2), (T0 + 3, 0), (T0 + 4, T0 + 4),
                     (T0 + 5, T0 + 5), (T0 + 6, T0 + 6), (2**64 - 1, 2**64 - 1)]

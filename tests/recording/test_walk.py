"""The compiled walk over a block of MCAP records (asvops.recording._walk, through the reader's
_wanted_messages) against a plain walk written from the format, on random blocks whole and damaged."""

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


def _walked(buf: bytes, wanted: set[int], lo: int, hi: int) -> list | str:
    try:
        return _wanted_messages(buf, wanted, lo, hi)
    except _Damage as exc:
        text = str(exc)
        return text[text.index("record at byte"):] if "runs past the end" in text else text


@pytest.mark.parametrize("seed", range(40))
def test_the_walk_finds_the_messages_a_plain_walk_finds(seed: int) -> None:
    rng = np.random.default_rng(seed)
    buf = _block(rng, int(rng.integers(0, 300)))
    for _ in range(10):
        wanted = {int(c) for c in rng.choice([0, 1, 2, 3, 4, 5, 65535, 70000], size=int(rng.integers(0, 5)))}
        lo = _pick(rng, [0, 1, 2**62, 2**63])
        hi = _pick(rng, [lo, lo + 1, 2**63, 2**64 - 1, 2**64, 2**65])
        assert _walked(buf, wanted, lo, hi) == _plain_walk(buf, wanted, lo, hi)


@pytest.mark.parametrize("seed", range(40))
def test_a_damaged_block_stops_the_walk_where_a_plain_walk_stops(seed: int) -> None:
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
    assert _walked(buf, everything, 0, 2**64) == _plain_walk(buf, everything, 0, 2**64)


def test_the_walk_never_reads_past_a_block_that_ends_inside_a_header() -> None:
    record = struct.pack("<BQ", MESSAGE, 22) + struct.pack("<HIQQ", 1, 0, 5, 0)
    for cut in range(len(record)):
        assert _walked(record[:cut], {1}, 0, 10) == _plain_walk(record[:cut], {1}, 0, 10)
    assert _walked(record, {1}, 0, 10) == [(1, 5, b"")]

"""The compiled walk over a block of MCAP records that a reader of some channels needs (imported on the first
read, so that recording, and the commands that only record, never load numba).

A block (a chunk's contents, or the records between chunks) is a run of records, each an opcode (u8), a body
length (u64 little-endian) and the body; a message body starts with its channel id (u16), sequence (u32), log
time (u64) and publish time (u64), then its data. A recording is mostly raw serial bytes that a reader of the
loop's topics skips by their header alone, a million records an hour: walked in Python, that was a tenth of a
rerun.
"""

from __future__ import annotations

import numba
import numpy as np

MESSAGE = 0x05  # the message record's opcode (mcap.opcode.Opcode.MESSAGE)
MESSAGE_HEAD = 22  # channel id, sequence, log time, publish time
# what stopped the walk: nothing, a header cut short, a record past the end, a message body too short
OK, CUT_SHORT, PAST_END, TOO_SHORT = 0, 1, 2, 3


@numba.njit(cache=True, nogil=True)
def _u64(buf: np.ndarray, at: int) -> np.uint64:
    v = np.uint64(0)
    for i in range(7, -1, -1):
        v = (v << np.uint64(8)) | np.uint64(buf[at + i])
    return v


@numba.njit(cache=True, nogil=True)
def walk(buf: np.ndarray, wanted: np.ndarray, lo: np.uint64, hi: np.uint64, cids: np.ndarray, times: np.ndarray,
         starts: np.ndarray, ends: np.ndarray) -> tuple[int, int, int]:
    """The messages in ``buf`` (uint8) on a channel with ``wanted[id]`` true, logged in [lo, hi] (inclusive):
    their channel id, log time, and data's start and end in ``buf``, in the output arrays (each at least
    ``len(buf) // 31 + 1`` long, the most records a block can hold). Returns (count, stop, offset): ``stop`` is
    OK or why the walk stopped at the record at ``offset``; what it found before that is in the arrays.
    Every read is checked against the block's end first: the walk reads nothing outside ``buf``."""
    n = buf.shape[0]
    pos = 0
    k = 0
    while pos < n:
        if n - pos < 9:
            return k, CUT_SHORT, pos
        length = _u64(buf, pos + 1)
        if length > np.uint64(n - pos - 9):
            return k, PAST_END, pos
        end = pos + 9 + np.int64(length)
        if buf[pos] == MESSAGE:
            if length < np.uint64(MESSAGE_HEAD):
                return k, TOO_SHORT, pos
            cid = np.int64(buf[pos + 9]) | (np.int64(buf[pos + 10]) << 8)
            t = _u64(buf, pos + 15)
            if wanted[cid] and lo <= t <= hi:
                cids[k] = cid
                times[k] = t
                starts[k] = pos + 9 + MESSAGE_HEAD
                ends[k] = end
                k += 1
        pos = end
    return k, OK, 0


def wanted_mask(wanted: set[int]) -> np.ndarray:
    """``wanted`` channel ids as the walk's mask over every u16 id."""
    mask = np.zeros(1 << 16, dtype=np.bool_)
    mask[[c for c in wanted if 0 <= c < 1 << 16]] = True
    return mask


def messages(buf: bytes, mask: np.ndarray, lo: int, hi: int) -> tuple[list[tuple[int, int, bytes]], int, int]:
    """``(channel id, log time, data)`` of the messages in ``buf`` on the channels of ``mask``, logged in
    ``[lo, hi)``, and the walk's (stop, offset)."""
    if hi <= lo or not buf:
        return [], OK, 0
    size = len(buf) // 31 + 1
    cids, starts, ends = np.empty(size, np.int64), np.empty(size, np.int64), np.empty(size, np.int64)
    times = np.empty(size, np.uint64)
    k, stop, at = walk(np.frombuffer(buf, dtype=np.uint8), mask, np.uint64(max(lo, 0)),
                       np.uint64(min(hi - 1, 2**64 - 1)), cids, times, starts, ends)
    return ([(c, t, buf[s:e]) for c, t, s, e in zip(cids[:k].tolist(), times[:k].tolist(), starts[:k].tolist(),
                                                    ends[:k].tolist())], stop, at)


@numba.njit(cache=True, nogil=True)
def index(buf: np.ndarray, cids: np.ndarray, times: np.ndarray, starts: np.ndarray, ends: np.ndarray,
          recs: np.ndarray, others: np.ndarray) -> tuple[int, int, int, int, int]:
    """Every record of ``buf`` (uint8), for indexing a chunk: each message's channel id, log time, data's start
    and end, and record number in the first five arrays (each at least ``len(buf) // 31 + 1`` long); each
    other record's opcode, body start, body end and record number as a row of ``others`` (at least
    ``len(buf) // 9 + 1`` rows of 4). Returns (messages, others, stop, offset, record number) with ``stop`` as
    :func:`walk`'s, at the record ``offset`` (its number the last figure)."""
    n = buf.shape[0]
    pos = 0
    k = 0
    m = 0
    rec = 0
    while pos < n:
        if n - pos < 9:
            return k, m, CUT_SHORT, pos, rec
        length = _u64(buf, pos + 1)
        if length > np.uint64(n - pos - 9):
            return k, m, PAST_END, pos, rec
        end = pos + 9 + np.int64(length)
        if buf[pos] == MESSAGE:
            if length < np.uint64(MESSAGE_HEAD):
                return k, m, TOO_SHORT, pos, rec
            cids[k] = np.int64(buf[pos + 9]) | (np.int64(buf[pos + 10]) << 8)
            times[k] = _u64(buf, pos + 15)
            starts[k] = pos + 9 + MESSAGE_HEAD
            ends[k] = end
            recs[k] = rec
            k += 1
        else:
            others[m, 0] = buf[pos]
            others[m, 1] = pos + 9
            others[m, 2] = end
            others[m, 3] = rec
            m += 1
        rec += 1
        pos = end
    return k, m, OK, 0, rec


def records(buf: bytes):
    """:func:`index` of ``buf``: (cids, times, starts, ends, record numbers) of its messages, the rows of
    its other records, and (stop, offset, record number)."""
    size = len(buf) // 31 + 1
    cids, starts, ends, recs = (np.empty(size, np.int64) for _ in range(4))
    times = np.empty(size, np.uint64)
    others = np.empty((len(buf) // 9 + 1, 4), np.int64)
    k, m, stop, at, rec = index(np.frombuffer(buf, dtype=np.uint8), cids, times, starts, ends, recs, others)
    return (cids[:k], times[:k], starts[:k], ends[:k], recs[:k]), others[:m], (stop, at, rec)

"""Real receiver captures (gpsd's regression logs) replayed through a pty into the drivers, judged against
what gpsd made of them (the ``.chk`` files).

The oracle, per capture:

- Bytes: the ``.log`` minus its ``#`` comment lines (gpsd's replayer skips them), everything else byte for
  byte, written to the pty master in chunks of random sizes (a fixed seed per file).
- Acceptance: the ``.chk`` echoes exactly the sentences gpsd accepted and never one with a bad checksum. The
  sentences our reader accepts must be that list, in order, and must also be exactly the lines whose checksum
  this test computes as valid (an independent check of the oracle itself). Every other line must be rejected,
  for a bad checksum (firefly-II's 23 GGAs).
- Decoding: every accepted sentence of a decoded type (GGA, RMC, VTG, GST, ZDA, HDM, HDT, HDG) decodes
  cleanly (no ``malformed``); every other type (AIS, GSV, GLL, proprietary, ...) is counted as
  ``unknown_type`` and nothing else.
- Positions: gpsd's TPV accumulates over a cycle, so only the TPV that is the first report directly after a
  GGA or RMC is compared with our Fix for that sentence. Where it has lat/lon, ours must equal it to 1e-9°
  (gpsd prints 9 decimals), its time must equal ours where both know the date, its speed ours to 0.5 mm/s
  after an RMC (gpsd prints 3 decimals), its altMSL ours after a GGA.
- Where it has no lat/lon but our Fix claims one, that is the one known disagreement, allowed only for its
  reason: gpsd treats a GGA that reports no satellites in use (0, or the field empty) as no fix, whatever its
  quality field says. We report what the receiver sent (quality, and ``satellites`` 0 or None) and leave the
  judgement to the consumer; the count of such GGAs is asserted per file so a change is noticed.
- Headings: the ATT after an HDT/HDM carries ``heading``/``mheading``; ours must match to 1e-3°.
"""

from __future__ import annotations

import datetime as dt
import functools
import json
import os
import random
import re
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import pytest

from asvops.devices.compass import CompassDriver
from asvops.devices.gps import GpsDriver
from asvops.devices.nmea import Fix, Heading
from asvops.devices.port import Received

from _helpers import wait_until

DECODED = {"GGA", "RMC", "VTG", "GST", "ZDA", "HDM", "HDT", "HDG"}
POSITION = {"GGA", "RMC"}

# per capture: which driver reads it, how many lines gpsd and we accept / reject, how many position
# sentences have a TPV of their own to compare with, how many GGAs gpsd calls "no fix" for want of satellites
# while the receiver reports a fix quality (the disagreement above: hemi's 15 GGAs with quality 1 and 0
# satellites, saab-r4's quality-2 GGA with an empty satellite field), how many headings gpsd reported
EXPECTED = {
    "firefly-II.log": dict(driver=GpsDriver, accepted=46, rejected=23, positions_compared=1,
                           no_sats_disagreements=0, headings_compared=0),
    "hemi.log": dict(driver=GpsDriver, accepted=753, rejected=0, positions_compared=6,
                     no_sats_disagreements=15, headings_compared=4),
    "nmea-rtk.log": dict(driver=GpsDriver, accepted=244, rejected=0, positions_compared=123,
                         no_sats_disagreements=0, headings_compared=0),
    "polarx2.log": dict(driver=GpsDriver, accepted=75, rejected=0, positions_compared=2,
                        no_sats_disagreements=0, headings_compared=0),
    "pypilot.log": dict(driver=CompassDriver, accepted=29, rejected=0, positions_compared=0,
                        no_sats_disagreements=0, headings_compared=7),
    "saab-r4.log": dict(driver=GpsDriver, accepted=122, rejected=0, positions_compared=12,
                        no_sats_disagreements=1, headings_compared=12),
}

_SENTENCE = re.compile(rb"([$!])([^*]*)\*([0-9A-Fa-f]{2})\Z")


@dataclass
class Capture:
    name: str
    payload: bytes  # what is replayed
    lines: list[bytes]  # its non-empty lines, without line ends
    echoed: list[bytes]  # sentences gpsd accepted, in order
    reports: list[list[dict]]  # gpsd's JSON reports after each echoed sentence


def load(path: Path) -> Capture:
    raw_lines = path.read_bytes().splitlines(keepends=True)
    kept = [ln for ln in raw_lines if not ln.startswith(b"#")]
    lines = [ln.rstrip(b"\r\n") for ln in kept if ln.strip(b"\r\n")]
    echoed: list[bytes] = []
    reports: list[list[dict]] = []
    for ln in Path(str(path) + ".chk").read_bytes().splitlines():
        if ln.startswith(b"{"):
            if reports:
                reports[-1].append(json.loads(ln))
        elif ln:
            echoed.append(ln)
            reports.append([])
    return Capture(path.name, b"".join(kept), lines, echoed, reports)


def valid_checksum(line: bytes) -> bool:
    m = _SENTENCE.match(line)
    return bool(m) and functools.reduce(lambda a, b: a ^ b, m[2], 0) == int(m[3], 16)


def sentence_type(line: bytes) -> str | None:
    if not line.startswith(b"$") or line.startswith(b"$P"):
        return None
    address = line[1:].split(b",", 1)[0]
    return address[2:].decode() if len(address) == 5 else None


def replay(capture: Capture, driver_cls, pty, seed: int) -> tuple[list[Received], dict[str, int]]:
    got: list[Received] = []
    expected_lines = len(capture.lines)
    driver = driver_cls(pty.path, on_receive=got.append, queue_size=0)
    with driver:
        rng = random.Random(seed)
        data = capture.payload
        i = 0
        while i < len(data):
            n = rng.randint(1, 160)
            chunk = data[i : i + n]
            while chunk:
                chunk = chunk[os.write(pty.master, chunk) :]
            i += n
        wait_until(lambda: driver.counts["accepted"] + driver.counts["checksum"] >= expected_lines, timeout=30,
                   message=lambda: f"all {expected_lines} lines of {capture.name} to be read; counts {driver.counts}")
        time.sleep(0.05)  # nothing more should come: a later surplus shows in the counts checked by the caller
        counts = driver.counts
    return [r for r in got if isinstance(r, Received)], counts


def utc(text: str) -> dt.datetime:
    return dt.datetime.fromisoformat(text.replace("Z", "+00:00"))


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_capture(name, captures_dir, pty):
    path = captures_dir / name
    if not path.exists():
        pytest.skip(f"capture {name} not in {captures_dir}")
    exp = EXPECTED[name]
    cap = load(path)

    # the oracle itself: gpsd echoed exactly the lines with a valid checksum
    valid = [ln for ln in cap.lines if valid_checksum(ln)]
    assert valid == cap.echoed
    assert len(valid) == exp["accepted"] and len(cap.lines) - len(valid) == exp["rejected"]

    received, counts = replay(cap, exp["driver"], pty, seed=zlib.crc32(name.encode()))

    # acceptance
    assert [r.sentence.raw for r in received] == cap.echoed
    assert counts["accepted"] == exp["accepted"]
    assert counts["checksum"] == exp["rejected"]
    for reason in ("truncated", "too_long", "garbage", "partial", "malformed", "queue_dropped"):
        assert counts[reason] == 0, reason

    # decoding
    types = [sentence_type(r.sentence.raw) for r in received]
    n_decoded = sum(t in DECODED for t in types)
    assert counts["decoded"] == n_decoded
    assert counts["unknown_type"] == exp["accepted"] - n_decoded
    for r, t in zip(received, types):
        if t in POSITION:
            assert isinstance(r.message, Fix) and r.message.sentence == t
        elif t in ("HDM", "HDT", "HDG"):
            assert r.message is None or isinstance(r.message, Heading)
        elif t not in DECODED:
            assert r.message is None

    # positions, times, speeds, altitudes against gpsd
    compared = disagreements = 0
    for r, t, reports in zip(received, types, cap.reports):
        if t not in POSITION or not reports or reports[0]["class"] != "TPV":
            continue
        tpv, fix = reports[0], r.message
        if "lat" in tpv:
            assert fix.has_fix, (r.sentence.raw, tpv)
            assert abs(fix.lat - tpv["lat"]) <= 1e-9, (r.sentence.raw, fix.lat, tpv["lat"])
            assert abs(fix.lon - tpv["lon"]) <= 1e-9, (r.sentence.raw, fix.lon, tpv["lon"])
            if "time" in tpv and isinstance(fix.time, dt.datetime):
                assert abs((fix.time - utc(tpv["time"])).total_seconds()) < 1e-3
            if t == "RMC" and "speed" in tpv:
                assert abs(fix.speed - tpv["speed"]) <= 5e-4 + 1e-9
            if t == "GGA" and "altMSL" in tpv:
                assert abs(fix.altitude - tpv["altMSL"]) <= 1e-4
            compared += 1
        elif fix.has_fix:
            # the one documented disagreement: gpsd says no fix for want of satellites
            assert t == "GGA" and fix.satellites in (0, None), (r.sentence.raw, tpv)
            disagreements += 1
    assert (compared, disagreements) == (exp["positions_compared"], exp["no_sats_disagreements"])

    # headings against gpsd's ATT
    headings = 0
    for r, t, reports in zip(received, types, cap.reports):
        if t not in ("HDM", "HDT"):
            continue
        key = "mheading" if t == "HDM" else "heading"
        att = next((o for o in reports if o["class"] == "ATT"), None)
        if r.message is None:
            continue  # an empty heading field
        assert att is not None and abs(r.message.degrees - att[key]) <= 1e-3
        headings += 1
    assert headings == exp["headings_compared"]

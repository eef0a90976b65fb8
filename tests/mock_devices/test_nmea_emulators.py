"""GPS and KVH C100 emulators: real checksums, receiver field formats, values that read back (with our parser
and with pynmea2 directly), scheduling, the command set, and serving over a pty."""

from __future__ import annotations

import datetime as dt
import functools
import re

import pynmea2
import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from asvops.devices.nmea import KNOT, Fix, Heading, NmeaReader, parse_sentence
from mock_devices.nmea_emulators import (
    GpsEmulator,
    GpsFormat,
    GpsState,
    KvhC100Emulator,
    format_heading,
    gga,
    gps_epoch,
    gst,
    hdm,
    hdt,
    rmc,
    vtg,
)
from mock_devices.ptys import PtyServer

UTC = dt.timezone.utc
T0 = dt.datetime(2024, 6, 1, 12, 34, 56, 780000, tzinfo=UTC)
STATE = GpsState(lat=38.9784512, lon=-76.4812345, altitude=3.25, geoid_separation=-33.1, quality=2,
                 satellites=7, hdop=0.9, speed=1.25, course=271.5, std_lat=0.8, std_lon=0.6, std_alt=1.9)

GGA_RE = re.compile(
    rb"\$GPGGA,\d{6}\.\d{2},\d{4}\.\d{4},[NS],\d{5}\.\d{4},[EW],\d,\d{2},\d+\.\d,-?\d+\.\d,M,-?\d+\.\d,M,,"
    rb"\*[0-9A-F]{2}\r\n\Z"
)
RMC_RE = re.compile(
    rb"\$GPRMC,\d{6}\.\d{2},A,\d{4}\.\d{4},[NS],\d{5}\.\d{4},[EW],\d+\.\d{3},\d+\.\d{2},\d{6},,,[ADRFEN]"
    rb"\*[0-9A-F]{2}\r\n\Z"
)


def has_valid_checksum(line: bytes) -> bool:
    m = re.fullmatch(rb"\$([^*]*)\*([0-9A-F]{2})\r\n", line)
    return bool(m) and functools.reduce(lambda a, b: a ^ b, m[1], 0) == int(m[2], 16)


def lines(data: bytes) -> list[bytes]:
    return [ln + b"\n" for ln in data.split(b"\n") if ln]


# ----------------------------------------------------------------------------------------------------------
# GPS sentences


def test_gga_format_as_receivers_send_it():
    s = gga(T0, STATE)
    assert GGA_RE.match(s), s
    assert s.startswith(b"$GPGGA,123456.78,3858.7071,N,07628.8741,W,2,07,0.9,3.2,M,-33.1,M,,*")
    assert has_valid_checksum(s)


def test_rmc_vtg_gst_formats():
    r = rmc(T0, STATE)
    assert RMC_RE.match(r), r
    assert b",2.430,271.50,010624,,,D*" in r
    assert has_valid_checksum(r)
    v = vtg(T0, STATE)
    assert v.startswith(b"$GPVTG,271.50,T,,M,2.430,N,4.500,K,D*") and has_valid_checksum(v)
    g = gst(T0, STATE)
    assert g.startswith(b"$GPGST,123456.78,1.000,0.800,0.600,0.0,0.800,0.600,1.900*") and has_valid_checksum(g)


def test_no_fix_sends_empty_fields():
    s = GpsState(lat=0.0, lon=0.0, quality=0, satellites=0)
    assert gga(T0, s).startswith(b"$GPGGA,123456.78,,,,,0,00,,,M,,M,,*")
    assert rmc(T0, s).startswith(b"$GPRMC,123456.78,V,,,,,,,010624,,,N*")
    for line in (gga(T0, s), rmc(T0, s), vtg(T0, s)):
        assert has_valid_checksum(line)
    fix = parse_sentence(gga(T0, s))
    assert not fix.has_fix and fix.lat is None


def test_rounding_carries():
    s = GpsState(lat=-37.999999999, lon=179.9999999999, course=359.9999)
    t = dt.datetime(2024, 12, 31, 23, 59, 59, 996000, tzinfo=UTC)
    g, r = gga(t, s), rmc(t, s)
    assert g.startswith(b"$GPGGA,000000.00,3800.0000,S,18000.0000,E,")
    assert b",0.00,010125," in r  # course 0.00 not 360.00, and the date rolled over with the time
    assert gga(T0, GpsState(lat=-1e-9, lon=0.0)).startswith(b"$GPGGA,123456.78,0000.0000,N,00000.0000,E,")


def test_minute_decimals_and_talker_configurable():
    fmt = GpsFormat(talker="GN", minute_decimals=8, time_decimals=1)
    s = gga(T0, STATE, fmt)
    assert s.startswith(b"$GNGGA,123456.8,3858.70707200,N,07628.87407000,W,")
    assert abs(parse_sentence(s).lat - STATE.lat) < 1e-10


def test_parse_back_with_our_reader_and_pynmea2():
    fmt = GpsFormat(sentences=("GGA", "RMC", "VTG", "GST"))
    out = NmeaReader().feed(gps_epoch(T0, STATE, fmt))
    assert [d.sentence.type for d in out] == ["GGA", "RMC", "VTG", "GST"]
    fix = out[-1].message
    assert isinstance(fix, Fix) and fix.sources == ("GGA", "RMC", "VTG", "GST")
    assert fix.time == T0
    assert fix.lat == pytest.approx(STATE.lat, abs=0.5e-4 / 60) and fix.lon == pytest.approx(STATE.lon, abs=0.5e-4 / 60)
    assert (fix.quality, fix.satellites, fix.hdop, fix.altitude, fix.geoid_separation) == (2, 7, 0.9, 3.2, -33.1)
    assert fix.speed == pytest.approx(STATE.speed, abs=0.0005 * KNOT) and fix.course == 271.5
    assert (fix.std_lat, fix.std_lon, fix.std_alt) == (0.8, 0.6, 1.9)

    p = pynmea2.parse(gga(T0, STATE).decode().strip(), check=True)
    assert p.gps_qual == 2 and p.num_sats == "07" and p.altitude == 3.2
    assert p.latitude == pytest.approx(STATE.lat, abs=1e-6) and p.longitude == pytest.approx(STATE.lon, abs=1e-6)
    p = pynmea2.parse(rmc(T0, STATE).decode().strip(), check=True)
    assert p.datetime.replace(tzinfo=UTC) == T0 and p.status == "A" and p.mode_indicator == "D"
    assert p.spd_over_grnd == pytest.approx(STATE.speed / KNOT, abs=5e-4)
    p = pynmea2.parse(gst(T0, STATE).decode().strip(), check=True)
    assert (p.std_dev_latitude, p.std_dev_longitude, p.std_dev_altitude) == (0.8, 0.6, 1.9)


@settings(max_examples=200)
@given(
    lat=st.floats(-89.999, 89.999),
    lon=st.floats(-179.999, 179.999),
    seconds=st.floats(0, 86400 * 3, exclude_max=True),
    quality=st.sampled_from([1, 2, 4, 5]),
    sats=st.integers(0, 40),
    speed=st.floats(0, 30),
    course=st.floats(0, 360, exclude_max=True),
    decimals=st.integers(4, 8),
)
def test_any_state_reads_back(lat, lon, seconds, quality, sats, speed, course, decimals):
    t = dt.datetime(2024, 2, 28, tzinfo=UTC) + dt.timedelta(seconds=seconds)
    state = GpsState(lat=lat, lon=lon, quality=quality, satellites=sats, speed=speed, course=course)
    fmt = GpsFormat(minute_decimals=decimals, sentences=("GGA", "RMC", "VTG"))
    data = gps_epoch(t, state, fmt)
    assert all(has_valid_checksum(ln) for ln in lines(data))
    out = NmeaReader().feed(data)
    assert len(out) == 3
    fix = out[-1].message
    tol = 0.5 * 10**-decimals / 60 + 1e-12
    assert abs(fix.lat - lat) <= tol and abs(fix.lon - lon) <= tol
    assert (fix.quality, fix.satellites) == (quality, sats)
    assert abs((fix.time - t).total_seconds()) <= 0.005 + 1e-6
    assert abs(fix.speed - speed) <= 0.0005 * KNOT + 1e-9
    assert min(abs(fix.course - course), 360 - abs(fix.course - course)) <= 0.005 + 1e-9
    for ln in lines(data):
        pynmea2.parse(ln.decode().strip(), check=True)


def test_gps_emulator_schedule():
    em = GpsEmulator(STATE, rate_hz=10.0, utc0=T0)
    first = em.tick(0.0)
    assert len(lines(first)) == 2
    assert em.tick(0.05) == b""
    burst = em.tick(0.35)
    times = [parse_sentence(ln).time for ln in lines(burst) if ln.startswith(b"$GPGGA")]
    assert times == [(T0 + dt.timedelta(seconds=s)).timetz() for s in (0.1, 0.2, 0.3)]
    assert em.feed(b"anything\r\n") == b""
    moving = GpsEmulator(lambda t: GpsState(lat=10.0 + t * 1e-3, lon=20.0), rate_hz=1.0)
    fixes = [parse_sentence(ln) for ln in lines(moving.tick(2.0)) if b"GGA" in ln]
    assert [round(f.lat, 4) for f in fixes] == [10.0, 10.001, 10.002]


# ----------------------------------------------------------------------------------------------------------
# KVH C100


def test_heading_sentences_match_the_samples():
    assert hdm(93.8) == b"$HCHDM,093.8,M*2B\r\n"
    assert hdt(296.2) == b"$HCHDT,296.2,T*26\r\n"
    assert format_heading(359.96) == "000.0" and format_heading(-0.04) == "000.0" and format_heading(720.5) == "000.5"
    assert parse_sentence(hdm(93.8)) == Heading(93.8, "magnetic", "HDM", "HC")
    assert parse_sentence(hdt(296.2)) == Heading(296.2, "true", "HDT", "HC")
    assert float(pynmea2.parse(hdm(93.8).decode().strip(), check=True).heading) == 93.8


def test_output_rate_and_format():
    em = KvhC100Emulator(heading=lambda t: 10.0 * t, sentence="HDT")
    assert lines(em.tick(0.0)) == [hdt(0.0)]
    assert em.tick(0.5) == b""
    assert lines(em.tick(2.0)) == [hdt(10.0), hdt(20.0)]
    assert em.feed(b"=r,600\r", 2.0) == b">"
    assert len(lines(em.tick(3.0))) == 10
    assert em.feed(b"=t,2\r") == b">" and em.output_format == 2
    assert em.tick(4.0) == b""
    assert em.feed(b"=t,0\r", 4.0) == b">"
    assert lines(em.tick(4.0)) == [hdt(40.0)]


COMMAND_TABLE = [
    ("=t,0", True), ("=t,3", True), ("=t,4", False), ("=t", False),
    ("=r,600", True), ("=r,1", True), ("=r,0", False), ("=r,601", False), ("=r,x", False),
    ("=b,48", True), ("=b,96", True), ("=b,192", False),
    ("=i,d", True), ("=i,m", False),
    ("s", True), ("zap", True),
    ("=ce1", True), ("=ce4,90", True), ("=ce4,90.5", True), ("=ce4,400", False), ("=ce4,", False),
    ("=cez", True),
    ("=q", False), ("hello", False), ("=", False),
]


@pytest.mark.parametrize("command, ok", COMMAND_TABLE)
def test_commands_answered_with_prompt_or_nothing(command, ok):
    em = KvhC100Emulator()
    assert em.feed(command.encode() + b"\r") == (b">" if ok else b"")
    assert em.commands == [command]
    assert em.rejected == ([] if ok else [command])


def test_command_effects():
    em = KvhC100Emulator(output_on=False)
    assert em.tick(0.0) == b""
    em.feed(b"s\r")
    assert em.output_on and em.tick(1.0) == hdm(0.0)
    em.feed(b"=b,96\r")
    assert em.baudrate == 9600
    em.feed(b"=ce1\r")
    assert em.calibration.kind == "8-point" and em.calibration.points == []
    for i in range(7):
        em.feed(b"=ce1\r")
    assert len(em.calibration.points) == 7
    em.feed(b"=ce1\r")
    assert em.calibration is None and em.calibrations_done == 1
    em.feed(b"=ce4,0\r=ce4,120\r")
    assert em.calibration.kind == "3-point" and em.calibration.points == [0.0, 120.0]
    em.feed(b"=cez\r")
    assert em.calibration is None and em.calibrations_done == 1
    em.feed(b"=ce1\r=t,1\r")
    em.feed(b"zap\r")
    assert em.restarts == 1 and em.calibration is None and em.output_on
    assert em.output_format == 1 and em.baudrate == 9600  # settings survive a warm restart


def test_command_framing():
    em = KvhC100Emulator()
    replies = b"".join(em.feed(bytes([b])) for b in b"=R,600\r\n\r\n=i,d\n  s  \r")
    assert replies == b">>>"
    assert em.rate_per_minute == 600 and em.commands == ["=r,600", "=i,d", "s"]
    assert em.feed(b"x" * 500 + b"\r=cez\r") == b">"  # a runaway line is forgotten


def test_served_over_a_pty():
    em = KvhC100Emulator(heading=93.8, rate_per_minute=600)
    with PtyServer(em) as server:
        port = serial.serial_for_url(server.path, baudrate=4800, timeout=1.0)
        try:
            port.reset_input_buffer()
            port.write(b"=r,60\r")
            reply = port.read_until(b">")
            assert reply.endswith(b">")
            assert all(ln == hdm(93.8) for ln in lines(reply[:-1]) if ln.startswith(b"$"))
            assert em.rate_per_minute == 60
            assert bytes(server.rx) == b"=r,60\r"
        finally:
            port.close()

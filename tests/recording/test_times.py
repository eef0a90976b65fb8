"""Times that mean one thing (read with the ``mcap`` package, in file order, as a streaming reader sees them):
log times in order within the file, publish time = measurement time, a sequence per channel, the summary last
and stamped on the run's clock, and the receiver's whole epoch in ``/gps/fix_detail`` and ``/gps/fix``."""

from __future__ import annotations

import math
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from asvops.devices.nmea import Fix
from asvops.recording import open_recording
from asvops.recording import topics as T
from asvops.recording.writer import Recorder
from asvops.runtime import records
from asvops.runtime.intake import EpochCollector

META = {"mission": "times", "mode": "test"}
T0 = 1_800_000_000_000_000_000


def file_order(path: Path) -> list[tuple[str, object]]:
    """(topic, mcap Message) in the order the file holds them."""
    with open(path, "rb") as f:
        return [(ch.topic, m) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


@pytest.fixture(scope="module")
def stream(mock_run):
    return file_order(mock_run)


def test_log_times_are_in_order_in_the_file(stream):
    times = [m.log_time for _, m in stream]
    late = [(stream[i][0], (times[i - 1] - times[i]) / 1e9) for i in range(1, len(times)) if times[i] < times[i - 1]]
    assert not late, late[:5]


def test_every_channel_counts_its_messages(stream):
    seen: dict[str, list[int]] = {}
    for topic, m in stream:
        seen.setdefault(topic, []).append(m.sequence)
    for topic, seqs in seen.items():
        assert seqs == list(range(1, len(seqs) + 1)), topic


def test_measurements_are_published_when_measured(stream, mock_run):
    rec = open_recording(mock_run)
    earlier = {T.COMPASS_HEADING: 0, T.GPS_FIX: 0, T.GPS_FIX_DETAIL: 0}
    for topic, m in stream:
        assert m.publish_time <= m.log_time, topic
        if topic in earlier:
            earlier[topic] += m.publish_time < m.log_time
        else:  # nothing else is a measurement with a time of its own
            assert m.publish_time == m.log_time, topic
    assert all(n > 0 for n in earlier.values()), earlier
    # a heading is logged at the tick that used it and published when its sentence began: once the loop runs,
    # at most one tick and the sentence's own time on the line apart (those read during the pre-flight wait
    # for the first tick)
    period_ns = 1e9 / float(rec.metadata["rate_hz"])
    first_tick = next(t for _, t, _ in rec.messages([T.LOOP_INPUTS]))
    lags = [m.log_time - m.publish_time for topic, m in stream if topic == T.COMPASS_HEADING
            and m.publish_time > first_tick]
    assert len(lags) > 100 and max(lags) < period_ns + 0.2e9


def test_the_summary_is_last_on_the_runs_clock(stream, mock_run):
    topic, last = stream[-1]
    assert topic == T.RUN_SUMMARY
    assert last.log_time == max(m.log_time for _, m in stream)
    rec = open_recording(mock_run)
    summary = next(msg for _, _, msg in rec.messages([T.RUN_SUMMARY]))
    assert 0 < summary["recording_bytes"] <= mock_run.stat().st_size
    assert summary["recorder"]["late"] == 0
    meta = rec.metadata
    assert meta["clock"] == "lockstep" and meta["log_time"].startswith("virtual")
    # the virtual clock starts at the run's wall start: the first message is logged about then
    start = datetime.fromisoformat(meta["start_time"]).timestamp()
    assert abs(stream[0][1].log_time / 1e9 - start) < 60.0


def test_a_reference_is_stamped_with_its_tick(mock_run):
    rec = open_recording(mock_run)
    ticks = {t: msg["t"] for _, t, msg in rec.messages([T.LOOP_INPUTS])}
    refs = list(rec.messages([T.CONTROL_REFERENCE]))
    assert refs
    for _, t, msg in refs:
        assert msg["t"] == ticks[t]
        assert msg["t_plan"] <= msg["t"]  # the first tick may come just before the plan's start


def test_the_fix_detail_holds_the_whole_epoch(mock_run):
    """The mock receiver sends GGA, RMC, VTG and GST each epoch: speed, course and the receiver's accuracy
    are in every fix detail, and the Map's fix carries the GST ellipse as its covariance."""
    rec = open_recording(mock_run)
    details = [(t, m) for _, t, m in rec.messages([T.GPS_FIX_DETAIL])]
    fixes = [(t, m) for _, t, m in rec.messages([T.GPS_FIX])]
    assert len(details) > 100 and len(fixes) == len(details)  # one each per epoch, logged together
    for (t, d), (t_fix, fix) in list(zip(details, fixes))[:-1]:  # the last epoch: as far as it came
        assert t == t_fix
        assert d["sentences"] == ["GGA", "RMC", "VTG", "GST"]
        assert {"speed_mps", "course_deg", "std_lat_m", "std_lon_m", "ellipse"} <= set(d)
        assert fix["position_covariance_type"] == 3
        cov = np.array(fix["position_covariance"]).reshape(3, 3)
        # the mock's ellipse is north-aligned: the ENU covariance is diag(σ_lon², σ_lat², σ_alt²)
        assert cov == pytest.approx(np.diag([d["std_lon_m"] ** 2, d["std_lat_m"] ** 2, d["std_alt_m"] ** 2]))


# --------------------------------------------------------------------------------------------- the recorder

def test_the_writer_puts_messages_in_log_time_order(tmp_path):
    """Three producers' messages handed over up to 0.1 s out of order come out sorted; one 2 s late is written
    (nothing is lost) and counted."""
    rng = np.random.default_rng(7)
    times = T0 + np.arange(500) * 10_000_000
    handed = times + rng.integers(0, 100_000_000, times.size)  # when each is handed over
    order = np.argsort(handed, kind="stable")
    path = tmp_path / "order.mcap"
    rec = Recorder(path, metadata=META, fsync=False, reorder_window_s=0.25, clock=lambda: T0)
    for i in order:
        assert rec.write(T.LOOP_TIMING, int(times[i]), T.loop_timing(int(i), 0.0, 0.0, 0.0, 0.0, False))
    assert rec.write(T.EVENTS, int(times[100]), T.log_message(int(times[100]), "info", "late"))
    rec.close(log_time_ns=int(times[-1]) + 1)
    stream = file_order(path)
    ticks = [m.log_time for topic, m in stream if topic == T.LOOP_TIMING]
    assert ticks == sorted(times.tolist())
    assert [m.sequence for topic, m in stream if topic == T.LOOP_TIMING] == list(range(1, 501))
    summary = next(msg for _, _, msg in open_recording(path).messages([T.RUN_SUMMARY]))
    assert summary["recorder"]["late"] == 1
    assert summary["recorder"]["max_lateness_s"] == pytest.approx((times[-1] - times[100]) / 1e9, abs=0.3)
    assert summary["recorder"]["messages_written"] == 501  # before the summary itself


def test_a_publish_time_after_the_log_time_is_refused(tmp_path):
    path = tmp_path / "pub.mcap"
    rec = Recorder(path, metadata=META, fsync=False, clock=lambda: T0)
    rec.write(T.LOOP_TIMING, T0, T.loop_timing(0, 0.0, 0.0, 0.0, 0.0, False), T0 - 5)
    rec.write(T.LOOP_TIMING, T0 + 1, T.loop_timing(1, 0.0, 0.0, 0.0, 0.0, False), T0 + 9)
    rec.close()
    pubs = [m.publish_time for topic, m in file_order(path) if topic == T.LOOP_TIMING]
    assert pubs == [T0 - 5, T0 + 1]  # the bad one gets its log time (and a complaint in the log)


# ----------------------------------------------------------------------------------------------- the epochs

def _fix(sources: tuple[str, ...], repeat: bool, tod: float = 0.0, **kw) -> Fix:
    return Fix(time=None, lat=1.0 + tod, lon=2.0, altitude=None, geoid_separation=None, quality=1, satellites=8,
               hdop=1.0, sources=sources, repeat=repeat, **kw)


def test_an_epoch_is_recorded_once_when_complete():
    ep = EpochCollector()
    # the first epoch: only the next one says it is complete
    assert ep.offer(_fix(("GGA",), False), 1.0, 0.9) == []
    assert ep.offer(_fix(("GGA", "RMC"), True, speed=1.5), 1.05, 0.0) == []
    done = ep.offer(_fix(("GGA",), False, 1.0), 2.0, 1.9)
    assert [(f.sources, f.speed, a, m) for f, a, m in done] == [(("GGA", "RMC"), 1.5, 1.0, 0.9)]
    # from then on, as soon as it has what the last one had
    assert ep.offer(_fix(("GGA", "RMC"), True, 1.0, speed=2.0), 2.05, 0.0)[0][0].speed == 2.0
    # a sentence type that comes after the epoch was recorded is not a new epoch; the next ones wait for it
    assert ep.offer(_fix(("GGA", "RMC", "GST"), True, 1.0), 2.1, 0.0) == []
    assert ep.offer(_fix(("GGA",), False, 2.0), 3.0, 2.9) == []
    assert ep.offer(_fix(("GGA", "RMC"), True, 2.0), 3.05, 0.0) == []
    assert len(ep.offer(_fix(("GGA", "RMC", "GST"), True, 2.0), 3.1, 0.0)) == 1
    assert ep.flush() == []
    # a missing sentence: the epoch waits for the next one, or the end
    assert ep.offer(_fix(("GGA",), False, 3.0), 4.0, 3.9) == []
    assert [f.lat for f, _, _ in ep.flush()] == [4.0]


@pytest.mark.parametrize("seed", range(20))
def test_the_gst_ellipse_becomes_the_covariance(seed):
    """Against the ellipse itself: the ENU covariance's eigenvalues are the axes squared and its major
    eigenvector points along the orientation (clockwise from north)."""
    rng = np.random.default_rng(seed)
    b = float(rng.uniform(0.01, 2.0))
    a = b * float(rng.uniform(1.0, 5.0))
    theta = float(rng.uniform(0.0, 180.0))
    fix = _fix(("GGA", "GST"), True, std_lat=0.5, std_lon=0.5, std_alt=1.5, ellipse=(a, b, theta))
    msg = records.location_fix(T0, fix, 9.0)
    assert msg["position_covariance_type"] == 3
    cov = np.array(msg["position_covariance"]).reshape(3, 3)
    assert cov[2, 2] == pytest.approx(1.5**2) and cov[0, 2] == cov[1, 2] == 0.0
    w, v = np.linalg.eigh(cov[:2, :2])
    assert w == pytest.approx([b * b, a * a], rel=1e-9)
    if a > b * 1.001:
        east, north = v[:, 1]
        assert math.degrees(math.atan2(east, north)) % 180.0 == pytest.approx(theta % 180.0, abs=1e-6)


def test_without_an_ellipse_the_stds_or_hdop():
    diag = records.location_fix(T0, _fix(("GGA", "GST"), True, std_lat=0.3, std_lon=0.4), 9.0)
    assert diag["position_covariance_type"] == 2
    assert diag["position_covariance"][0] == pytest.approx(0.16) and diag["position_covariance"][4] == pytest.approx(0.09)
    approx = records.location_fix(T0, _fix(("GGA",), False), 2.0)
    assert approx["position_covariance_type"] == 1 and approx["position_covariance"][0] == pytest.approx(4.0)

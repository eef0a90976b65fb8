"""The field figures of a recording: a PNG for a real mock run, for recordings missing topics or holding only
nulls, and the heading unwrapping behind the heading panel checked against the continuous truth."""

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from asvops.plots import _headings_deg, field_figures
from asvops.recording import Recorder, open_recording
from asvops.recording import topics as T

T0 = 1_800_000_000_000_000_000
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from the IHDR chunk, after checking the signature."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, data[:8]
    assert data[12:16] == b"IHDR" and data[-8:-4] == b"IEND"
    return struct.unpack(">II", data[16:24])


def write(path: Path, messages) -> Path:
    rec = Recorder(path, metadata={"mission": "plot-test", "mode": "test"}, fsync=False, clock=lambda: T0)
    for m in messages:
        assert rec.write(*m)
    rec.close(T.run_summary(1.0, "done", 0))
    assert not rec.failed
    return path


def test_real_run_gives_a_png(mock_run, tmp_path):
    rec = open_recording(mock_run)
    out = field_figures(rec, tmp_path / "field.png")
    assert out == tmp_path / "field.png"
    w, h = png_size(out)
    assert w > 1000 and h > 1000 and out.stat().st_size > 50_000


def test_missing_topics_leave_panels_empty_not_failing(tmp_path):
    """Only tracking messages: no estimate, reference, commands or plan."""
    msgs = [(T.CONTROL_TRACKING, T0 + i * 10**8, T.tracking(i * 0.1, [0.1, 0.0, 0.01], [0] * 3, [0] * 3, [1, 2, 3],
                                                            np.linspace(0, 1, 10) * i, True, None))
            for i in range(50)]
    rec = open_recording(write(tmp_path / "partial.mcap", msgs))
    assert T.STATE_ESTIMATE not in rec.topics()
    w, h = png_size(field_figures(rec, tmp_path / "partial.png", title="partial"))
    assert w > 500 and h > 500


def test_no_plottable_topic_at_all(tmp_path):
    rec = open_recording(write(tmp_path / "bare.mcap", [(T.EVENTS, T0, T.log_message(T0, "info", "hello"))]))
    png_size(field_figures(rec, tmp_path / "bare.png"))


def test_nulls_and_nan_everywhere(tmp_path):
    """A reference that is all null, an estimate with gaps, commands for a different number of thrusters."""
    nan = math.nan
    msgs = []
    for i in range(40):
        t = T0 + i * 10**8
        msgs.append((T.CONTROL_REFERENCE, t, T.reference(i, [nan] * 3, [nan] * 3, [nan] * 3, "hold", 0)))
        p = [nan] * 3 if i % 4 == 0 else [i * 0.1, -i * 0.05, 3.0 + i * 0.1]
        msgs.append((T.STATE_ESTIMATE, t, T.state_estimate(i, p, [0, 0, 0], None, 0.1, 0.1)))
        msgs.append((T.MOTORS_COMMAND, t, T.motor_command(i, [1.0, nan, 2.0, 0.5], [1, 0, 2, 1], "rabbit", i)))
    rec = open_recording(write(tmp_path / "nulls.mcap", msgs))
    png_size(field_figures(rec, tmp_path / "nulls.png"))


def test_unwritable_path_is_an_asvops_error(tmp_path):
    from asvops.errors import AsvopsError

    rec = open_recording(write(tmp_path / "bare.mcap", [(T.EVENTS, T0, T.log_message(T0, "info", "x"))]))
    with pytest.raises(AsvopsError, match="cannot write"):
        field_figures(rec, tmp_path / "no" / "such" / "folder" / "f.png")


def wrap(x):
    return (x + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize("seed", range(40))
def test_heading_unwrapping_recovers_the_continuous_heading(seed):
    """Continuous headings turning through several full turns, wrapped to (-π, π], with gaps: the actual heading
    comes back as the truth plus one whole number of turns, starting as a compass heading in [0, 360); the
    desired heading lands on the same branch (within half a turn of the actual one)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 400))
    t = np.sort(rng.uniform(0, 100, n))
    truth = rng.uniform(-20, 20) + np.cumsum(rng.normal(0, 0.3, n))  # steps well under π
    desired_truth = truth + rng.normal(0, 0.3, n)
    td = t + rng.uniform(-0.01, 0.01, n)
    actual, desired = wrap(truth), wrap(desired_truth) + 2 * np.pi * rng.integers(-3, 4)
    gaps = rng.random(n) < 0.1
    gaps[0] = False
    actual[gaps] = np.nan
    a, d = _headings_deg(t, actual, td, desired)
    ok = ~gaps
    turns = (a[ok] - np.degrees(truth[ok])) / 360
    assert np.allclose(turns, np.round(turns[0]), atol=1e-9)
    assert 0 <= a[0] < 360
    assert np.isnan(a[gaps]).all()
    assert np.median(np.abs(d - np.interp(td, t[ok], a[ok]))) < 180
    d_turns = (d - np.degrees(desired_truth)) / 360
    assert np.allclose(d_turns, np.round(d_turns[0]), atol=1e-9)


def test_heading_unwrapping_with_one_side_missing():
    psi = wrap(np.linspace(-4, 4, 50))
    a, d = _headings_deg(np.arange(50.0), psi, None, None)
    assert d is None and 0 <= a[0] < 360 and np.allclose(np.diff(a), np.degrees(8 / 49))
    a, d = _headings_deg(None, None, np.arange(50.0), psi)
    assert a is None and 0 <= d[0] < 360
    a, d = _headings_deg(np.arange(3.0), np.full(3, np.nan), np.arange(3.0), np.full(3, np.nan))
    assert np.isnan(a).all() and np.isnan(d).all()

"""Flat columns and CSV files from recordings: known messages in, exactly those values back out of the CSV (read
with the csv module) and out of the arrays; the flattening rules on awkward shapes; file names that cannot
escape the output folder; and every topic of a real mock run exported."""

import base64
import csv
import json
import math
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from asvops.core.model import DRAG_NAMES
from asvops.errors import InputError
from asvops.recording import Recorder, open_recording
from asvops.recording import topics as T
from asvops.recording.export import csv_file_names, export_csv, topic_arrays

T0 = 1_800_000_000_123_456_789
RNG_SEED = 20261215


@pytest.fixture(scope="module")
def real_recording(mock_run):
    return open_recording(mock_run)


def nasty_float(rng) -> float:
    """Floats whose shortest repr is long or unusual: tiny, huge, negative zero, many digits."""
    kind = rng.integers(5)
    if kind == 0:
        return float(rng.standard_normal() * 10.0 ** rng.integers(-300, 300))
    if kind == 1:
        return -0.0
    if kind == 2:
        return float(rng.random())  # 17 significant digits
    if kind == 3:
        return float(np.nextafter(1.0, 2.0) * rng.integers(1, 10))
    return float(rng.integers(-10**6, 10**6)) / 3.0


def write_recording(path: Path, messages, **kw) -> None:
    rec = Recorder(path, metadata={"mission": "export-test", "mode": "test"}, fsync=False, chunk_size=4096,
                   clock=lambda: T0 - 1, **kw)
    for m in messages:
        assert rec.write(*m)
    rec.close(T.run_summary(1.0, "done", 0), log_time_ns=T0 - 1)
    assert not rec.failed


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    """A recording of known tracking, command, raw-byte, event and estimate messages."""
    rng = np.random.default_rng(RNG_SEED)
    msgs = []
    for i in range(300):
        t_ns = T0 + i * 100_000_000 + int(rng.integers(0, 1000))
        d_hat = [nasty_float(rng) for _ in range(10)]
        if i % 7 == 3:
            d_hat[int(rng.integers(10))] = math.nan  # the builder leaves d_hat and that drag coefficient out
        msgs.append((T.CONTROL_TRACKING, t_ns, T.tracking(
            nasty_float(rng), [nasty_float(rng) for _ in range(3)], [nasty_float(rng) for _ in range(3)],
            [nasty_float(rng) for _ in range(3)], [nasty_float(rng) for _ in range(3)], d_hat,
            bool(rng.integers(2)), None if i % 5 else f"hold, {i} \"quoted\"")))
        msgs.append((T.MOTORS_COMMAND, t_ns + 1, T.motor_command(
            nasty_float(rng), [nasty_float(rng) for _ in range(6)], rng.integers(-1000, 1000, 6), "roboteq", i)))
        data = rng.integers(0, 256, int(rng.integers(0, 40))).astype(np.uint8).tobytes() + b",\r\n\"'"
        msgs.append((T.raw_topic("gps", "rx"), t_ns + 2, T.raw_bytes("gps", "rx", nasty_float(rng), data)))
        msgs.append((T.STATE_ESTIMATE, t_ns + 3, T.state_estimate(
            nasty_float(rng), [nasty_float(rng) for _ in range(3)], [nasty_float(rng) for _ in range(3)],
            None if i % 3 == 0 else rng.standard_normal((6, 6)), nasty_float(rng), nasty_float(rng))))
        if i % 50 == 0:
            msgs.append((T.EVENTS, t_ns + 4, T.log_message(t_ns, "warning", f"line one, ü\nline \"two\" {i}")))
    path = tmp_path_factory.mktemp("known") / "known.mcap"
    write_recording(path, msgs)
    return open_recording(path), msgs


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def expected_tracking_row(m: dict) -> dict:
    """The flat columns of an asvops.Tracking message that it fills, written out by hand from its schema (a
    field the message leaves out leaves its columns empty)."""
    row = {"t": m["t"], "adapted": m["adapted"]}
    if "hold" in m:
        row["hold"] = m["hold"]
    for name in ("error", "force", "drag"):
        for key, value in m.get(name, {}).items():
            row[f"{name}.{key}"] = value
    for name, n in (("e_p", 3), ("e_nu", 3), ("e", 3), ("tau_net", 3), ("d_hat", 10)):
        if name in m:
            for i in range(n):
                row[f"{name}.{i}"] = m[name][i]
    return row


def assert_row(cells: dict, m: dict) -> None:
    """A CSV row of /control/tracking holds exactly the message's values, and nothing where it has none."""
    exp = expected_tracking_row(m)
    assert set(exp) <= set(cells)
    for key, text in cells.items():
        if key == "log_time_s":
            continue
        if key in exp:
            assert same(cell_value(text, exp[key]), exp[key]), (key, text, exp[key])
        else:
            assert text == "", (key, text)


def cell_value(text: str, like):
    """Read one CSV cell back as the kind of value ``like`` is."""
    if like is None:
        return None if text == "" else ("not empty", text)
    if isinstance(like, bool):
        return {"true": True, "false": False}[text]
    if isinstance(like, int):
        return int(text)
    if isinstance(like, float):
        return float(text)
    return text


def same(a, b) -> bool:
    """Equal, and for floats bit for bit (so -0.0 is not 0.0)."""
    if isinstance(a, float) and isinstance(b, float):
        return a.hex() == b.hex()
    return type(a) is type(b) and a == b


def messages_of(msgs, topic):
    return [(t, m) for top, t, m in sorted(msgs, key=lambda x: x[1]) if top == topic]


def test_csv_gives_back_exactly_the_values_written(known, tmp_path):
    rec, msgs = known
    paths = export_csv(rec, tmp_path / "out")
    start = min(t for _, t, _ in msgs + [(None, T0 - 1, None)])
    assert rec.start_ns == start
    header, rows = read_csv(paths[T.CONTROL_TRACKING])
    written = messages_of(msgs, T.CONTROL_TRACKING)
    assert len(rows) == len(written)
    for row, (t_ns, m) in zip(rows, written):
        cells = dict(zip(header, row, strict=True))
        assert float(cells["log_time_s"]) == (t_ns - start) / 1e9
        assert_row(cells, m)
    assert {"drag.X_u", "force.surge_N", "d_hat.9", "hold"} <= set(header)


def test_csv_commands_raw_bytes_and_events(known, tmp_path):
    rec, msgs = known
    paths = export_csv(rec, tmp_path, topics=[T.MOTORS_COMMAND, "/raw/gps/rx", T.EVENTS])
    assert set(paths) == {T.MOTORS_COMMAND, "/raw/gps/rx", T.EVENTS}
    header, rows = read_csv(paths[T.MOTORS_COMMAND])
    per = [f"thrusters.{i}.{k}" for i in range(6) for k in ("thrust_N", "command")]
    assert header == ["log_time_s", "t"] + per + [f"tau_N.{i}" for i in range(6)] \
        + [f"commands.{i}" for i in range(6)] + ["wiring", "sequence"]
    for row, (_, m) in zip(rows, messages_of(msgs, T.MOTORS_COMMAND), strict=True):
        assert [float(x).hex() for x in row[2:14:2]] == [x.hex() for x in m["tau_N"]]
        assert [int(x) for x in row[3:14:2]] == m["commands"]
        assert [float(x).hex() for x in row[14:20]] == [x.hex() for x in m["tau_N"]]
        assert [int(x) for x in row[20:26]] == m["commands"]
        assert row[26] == "roboteq" and int(row[27]) == m["sequence"]
    header, rows = read_csv(paths["/raw/gps/rx"])
    for row, (_, m) in zip(rows, messages_of(msgs, "/raw/gps/rx"), strict=True):
        cells = dict(zip(header, row))
        assert base64.b64decode(cells["data_base64"]) == T.raw_data(m)  # no byte lost
        assert cells["text"] == m["text"] and int(cells["length"]) == len(T.raw_data(m))
    header, rows = read_csv(paths[T.EVENTS])
    texts = [dict(zip(header, r))["message"] for r in rows]
    assert texts == [m["message"] for _, m in messages_of(msgs, T.EVENTS)]  # commas, quotes, newlines, ü


def test_arrays_match_the_messages(known):
    rec, msgs = known
    a = topic_arrays(rec, T.CONTROL_TRACKING)
    written = [m for _, m in messages_of(msgs, T.CONTROL_TRACKING)]
    # a d_hat with a NaN in it is left out whole (its ten columns NaN there); drag keeps the finite nine
    d_hat = np.array([m["d_hat"] if "d_hat" in m else [np.nan] * 10 for m in written])
    got = np.column_stack([a[f"d_hat.{j}"] for j in range(10)])
    assert got.dtype == np.float64 and np.isnan(got).sum() == np.isnan(d_hat).sum() > 0
    np.testing.assert_array_equal(got, d_hat)
    drag = np.column_stack([a[f"drag.{name}"] for name in DRAG_NAMES])
    assert drag.dtype == np.float64 and np.isnan(drag).sum() == sum("d_hat" not in m for m in written) > 0
    np.testing.assert_array_equal(drag[~np.isnan(d_hat)], d_hat[~np.isnan(d_hat)])
    assert a["adapted"].dtype == bool and a["adapted"].tolist() == [m["adapted"] for m in written]
    assert a["hold"].dtype == object and a["hold"].tolist() == [m.get("hold") for m in written]
    times = [t for t, _ in messages_of(msgs, T.CONTROL_TRACKING)]
    np.testing.assert_array_equal(a["log_time_s"], (np.array(times) - rec.start_ns) / 1e9)
    assert next(iter(a)) == "log_time_s"
    # cov is null in every third message: its 36 columns are NaN there, numbers elsewhere
    est = topic_arrays(rec, T.STATE_ESTIMATE)
    cov = np.column_stack([est[f"cov.{i}"] for i in range(36)])
    none = np.array(["cov" not in m for _, m in messages_of(msgs, T.STATE_ESTIMATE)])
    assert np.isnan(cov[none]).all() and np.isfinite(cov[~none]).all() and none.any()
    cmd = topic_arrays(rec, T.MOTORS_COMMAND)
    assert cmd["commands.3"].dtype == np.int64 and cmd["wiring"].dtype == object


def test_flattening_rules_on_awkward_messages(tmp_path):
    """Lists whose length varies become JSON text, null lists leave their columns empty, keys are the union,
    clashing names get #2, "NaN"-style strings in a numeric column are floats, huge integers stay exact."""
    rows = [
        {"v": [1, 2], "fixed": [{"a": 1}, {"a": 2.5}], "maybe": None, "sub": {"x": 1}, "s.x": "dot",
         "big": 2**70, "num": 1.5, "flag": True, "log_time_s": 7, "empty": [], "kind": 1},
        {"v": [1, 2, 3], "fixed": [{"a": 3}, {"b": "z"}], "maybe": [0.5, 0.25], "sub": {"y": 2}, "s.x": "dot2",
         "big": 3, "num": "Infinity", "flag": None, "extra": "only here", "empty": [], "kind": {"k": 1}},
        {"v": None, "fixed": None, "maybe": [1.0, None], "sub": None, "s.x": None, "big": -(2**70), "num": "NaN",
         "empty": [], "kind": "text"},
    ]
    path = tmp_path / "awkward.mcap"
    write_recording(path, [(T.RUN_PLAN, T0 + i, r) for i, r in enumerate(rows)])
    rec = open_recording(path)
    a = topic_arrays(rec, T.RUN_PLAN)
    assert a["v"].tolist() == ["[1,2]", "[1,2,3]", None]  # varying length: JSON text
    assert [json.loads(x) for x in a["v"][:2]] == [[1, 2], [1, 2, 3]]
    np.testing.assert_array_equal(a["fixed.0.a"], [1.0, 3.0, np.nan])
    np.testing.assert_array_equal(a["fixed.1.a"], [2.5, np.nan, np.nan])
    assert a["fixed.1.b"].tolist() == [None, "z", None]
    np.testing.assert_array_equal(a["maybe.0"], [np.nan, 0.5, 1.0])
    np.testing.assert_array_equal(a["maybe.1"], [np.nan, 0.25, np.nan])
    np.testing.assert_array_equal(a["sub.x"], [1.0, np.nan, np.nan])
    assert a["s.x"].tolist() == ["dot", "dot2", None]
    assert a["big"].dtype == object and a["big"].tolist() == [2**70, 3, -(2**70)]
    np.testing.assert_array_equal(a["num"], [1.5, np.inf, np.nan])
    np.testing.assert_array_equal(a["flag"], [1.0, np.nan, np.nan])
    np.testing.assert_array_equal(a["log_time_s#2"], [7.0, np.nan, np.nan])
    assert a["extra"].tolist() == [None, "only here", None]
    assert a["empty"].tolist() == ["[]", "[]", "[]"]
    assert a["kind"].tolist() == [1, '{"k":1}', "text"]
    assert rec.start_ns == T0 - 1  # the summary, written at T0 - 1, is the first message
    np.testing.assert_array_equal(a["log_time_s"], np.array([1, 2, 3]) / 1e9)
    # the CSV has the same columns in the same order, and the huge integers exactly
    out = export_csv(rec, tmp_path / "csv", topics=T.RUN_PLAN)[T.RUN_PLAN]
    header, body = read_csv(out)
    assert header == list(a)
    big = header.index("big")
    assert [int(r[big]) for r in body] == [2**70, 3, -(2**70)]


def test_progress_reaches_the_total(known, tmp_path):
    rec, _ = known
    calls = []
    export_csv(rec, tmp_path, on_progress=lambda done, total: calls.append((done, total)))
    total = sum(n for _, n in rec.topics().values())
    assert calls[-1] == (total, total)
    assert len(calls) > 3 and all(a[0] <= b[0] for a, b in pairwise(calls))


def test_unknown_topic_is_named(known, tmp_path):
    rec, _ = known
    with pytest.raises(InputError, match="/no/such"):
        topic_arrays(rec, "/no/such")
    with pytest.raises(InputError, match="/no/such"):
        export_csv(rec, tmp_path, topics=["/no/such"])
    assert not any(tmp_path.iterdir())


HOSTILE = ["../../etc/passwd", "/a/b", "/a_b", "/A/B", "..", ".", "", "/", "a\x00b", "C:\\windows\\x", "ü/ñ",
           "x" * 600, "-rf", "/raw/gps/rx", "//..//..//", ".hidden", "a b\nc", "/control/tracking"]


def test_csv_file_names_are_safe_and_distinct(tmp_path):
    names = csv_file_names(HOSTILE)
    assert list(names) == list(dict.fromkeys(HOSTILE))
    assert len({n.lower() for n in names.values()}) == len(names)
    for name in names.values():
        assert name.endswith(".csv") and len(name.encode()) <= 120
        assert all(c.isascii() and (c.isalnum() or c in "_-.") for c in name), name
        assert not name.startswith((".", "-")) and name.count(".") == 1
        assert (tmp_path / name).resolve().parent == tmp_path.resolve()
    assert names["/control/tracking"] == "control_tracking.csv"
    assert names["/raw/gps/rx"] == "raw_gps_rx.csv"


def test_hostile_topics_are_written_inside_the_folder(tmp_path):
    """A recording (written with the plain MCAP writer) whose topics try to escape; and a symlink planted where
    a CSV goes is replaced, not followed."""
    path = tmp_path / "hostile.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        for i, topic in enumerate(HOSTILE + [T.EVENTS]):
            cid = w.register_channel(topic, "json", sid)
            w.add_message(cid, log_time=T0 + i, data=json.dumps({"i": i}).encode(), publish_time=T0 + i)
        w.register_channel("/silent", "json", sid)  # a channel without messages
        w.finish()
    rec = open_recording(path)
    out = tmp_path / "out"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    (out / "control_tracking.csv").symlink_to(victim)
    paths = export_csv(rec, out)
    assert set(paths) == set(rec.topics())
    assert victim.read_text() == "keep me" and not (out / "control_tracking.csv").is_symlink()
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in paths.values())
    assert read_csv(paths.pop("/silent")) == (["log_time_s"], [])
    silent = topic_arrays(rec, "/silent")
    assert list(silent) == ["log_time_s"] and silent["log_time_s"].shape == (0,)
    for topic, p in paths.items():
        assert p.parent == out
        header, rows = read_csv(p)
        assert header == ["log_time_s", "i"] and len(rows) == 1
        assert int(rows[0][1]) == (HOSTILE + [T.EVENTS]).index(topic)


def test_every_topic_of_a_real_run_exports(real_recording, tmp_path):
    rec = real_recording
    counts = rec.topics()
    paths = export_csv(rec, tmp_path)
    assert set(paths) == set(counts) and {T.CONTROL_TRACKING, "/raw/gps/rx", T.LOOP_INPUTS} <= set(paths)
    for topic, p in paths.items():
        header, rows = read_csv(p)
        assert len(rows) == counts[topic][1], topic
        assert header == list(topic_arrays(rec, topic)), topic
        assert all(len(r) == len(header) for r in rows), topic
    # the tracking CSV against the messages themselves
    header, rows = read_csv(paths[T.CONTROL_TRACKING])
    for row, (_, _, m) in zip(rows, rec.messages(T.CONTROL_TRACKING), strict=True):
        assert_row(dict(zip(header, row)), m)
    # the step inputs' lists of fixes: one JSON column when their length varies, else one column per field
    header, rows = read_csv(paths[T.LOOP_INPUTS])
    recorded = [m["fixes"] for _, _, m in rec.messages(T.LOOP_INPUTS)]
    if len({len(f) for f in recorded}) > 1:
        fixes = header.index("fixes")
        assert [json.loads(r[fixes]) for r in rows] == recorded
    else:  # a lockstep run: one 10 Hz fix at every 10 Hz tick
        for r, fs in zip(rows, recorded, strict=True):
            cells = dict(zip(header, r))
            assert all(same(cell_value(cells[f"fixes.{i}.{k}"], v), v)
                       for i, f in enumerate(fs) for k, v in f.items())

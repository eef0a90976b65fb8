"""``asvops.replay``: reading a recording's ticks, its summary, and reruns through the step function.

One fresh mock run (``asvops run mission tank-setpoint --mock``) is recorded for these tests and for
tests/cli/test_replay_cli.py (whichever runs first makes it, in pytest's session folder).
"""

import dataclasses
import itertools
import math
import tomllib
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from asvops import replay as R
from asvops.benchmarks.replay import benchmark_rerun
from asvops.errors import AsvopsError, ConfigError, RecordingError
from asvops.profiles import MISSIONS_DIR, PROFILES_DIR, parse_profile
from asvops.recording import topics as T
from asvops.recording.reader import open_recording
from asvops.runtime.step import Inputs


@pytest.fixture(scope="module")
def log_path(mock_run) -> Path:
    return mock_run


@pytest.fixture(scope="module")
def recording(log_path):
    return open_recording(log_path)


@pytest.fixture(scope="module")
def setup(recording):
    return R.load_setup(recording)


def recorded(recording, topic: str) -> dict:
    """{tick time t: message} of one topic, read straight from the file (not through read_ticks)."""
    return {m["t"]: m for _, _, m in recording.messages([topic])}


# ------------------------------------------------------------------------------------------ exact reproduction

def test_a_rerun_reproduces_every_command_tau_and_tau_net_exactly(recording, setup):
    commands, tracking = recorded(recording, T.MOTORS_COMMAND), recorded(recording, T.CONTROL_TRACKING)
    inputs = recorded(recording, T.LOOP_INPUTS)
    plans = [m for _, _, m in recording.messages([T.RUN_PLAN])]
    assert [p["disabled_thrusters"] for p in plans] == [[], [2, 3]]  # the run lost P3, P4 and re-planned
    n = replanned = 0
    for rt in R.rerun(setup, R.read_ticks(recording)):
        n += 1
        if rt.params is not setup.params:
            replanned += 1
            assert rt.params.t_start == plans[1]["t_start"] and rt.recorded.t >= plans[1]["t_start"]
            assert rt.tau[2] == rt.tau[3] == 0
        cmd = commands[rt.recorded.t]
        assert np.array_equal(rt.tau, np.array(cmd["tau_N"])), rt.recorded.t
        assert rt.commands.tolist() == cmd["commands"], rt.recorded.t
        if rt.out.control is not None:
            assert np.array_equal(rt.out.control.tau_net, np.array(tracking[rt.recorded.t]["tau_net"]))
        else:
            assert rt.recorded.t not in tracking
    assert n == len(inputs) > 100 and 0 < replanned < n
    # the run thrusted: identical all-zero commands would prove nothing
    assert max(max(c["commands"]) for c in commands.values()) > 5

    report = R.rerun_recording(recording, setup)
    assert report.exact and report.max_command_deviation == 0 and report.max_tau_net_deviation == 0.0
    assert report.ticks == report.recorded_ticks == n and report.commands_compared == n
    assert "unchanged" in report.commands_changed_text


def test_a_rerun_tunes_the_collector_only_while_it_runs(recording, setup):
    # frozen during the pass (the collector then scans only the pass's own objects), as found afterwards; a
    # caller that froze its own heap keeps it frozen
    import gc

    seen = []
    original = R.writer.RerunComparison.add

    def add(self, rt):
        # the freeze count walks the frozen heap (milliseconds in a full suite's process): at the first tick only
        seen.append((gc.get_freeze_count() if not seen else seen[0][0], gc.get_threshold()[0]))
        original(self, rt)

    R.writer.RerunComparison.add = add
    threshold = gc.get_threshold()
    try:
        assert gc.get_freeze_count() == 0
        assert R.rerun_recording(recording, setup).exact
        assert gc.get_freeze_count() == 0 and min(f for f, _ in seen) > 0
        # young collections less often during the pass only
        assert gc.get_threshold() == threshold and min(y for _, y in seen) > threshold[0]
        gc.freeze()
        seen.clear()
        try:
            R.rerun_recording(recording, setup)
            assert gc.get_freeze_count() > 0  # not unfrozen under the caller (some frozen objects died meanwhile)
            assert {y for _, y in seen} == {threshold[0]}  # nor its collector retuned
        finally:
            gc.unfreeze()
    finally:
        R.writer.RerunComparison.add = original
        gc.set_threshold(*threshold)


def test_commands_are_the_thrust_maps_integers_tick_by_tick(recording, setup):
    # the rerun computes commands in batches; one scalar call per thruster per tick (as Motors does) must agree,
    # for the AX3500s' counts and for the hub's per-mille
    hub = dataclasses.replace(setup, wiring="rabbit")
    for rt in itertools.islice(R.rerun(setup, R.read_ticks(recording), batch=7), 300):
        one_by_one = [m.counts_for(float(x)) for m, x in zip(setup.maps, rt.tau)]
        assert rt.commands.tolist() == one_by_one
        assert hub.commands(rt.tau).tolist() == [m.permille_for(float(x)) for m, x in zip(setup.maps, rt.tau)]
    taus = np.random.default_rng(1).uniform(-1, 1.2 * setup.profile.tau_max.max(), (500, len(setup.maps)))
    batch = setup.commands(taus)
    for row, tau in zip(batch, taus):
        assert row.tolist() == [m.counts_for(float(x)) for m, x in zip(setup.maps, tau)]


def test_read_ticks_joins_each_cycles_messages(recording):
    ticks = list(R.read_ticks(recording))
    commands = recorded(recording, T.MOTORS_COMMAND)
    assert len(ticks) == recording.topics()[T.LOOP_INPUTS][1]
    for a, b in zip(ticks, ticks[1:]):
        assert b.t > a.t and b.log_ns > a.log_ns
    for tk in ticks:
        assert tk.commands == commands[tk.t]["commands"] and tk.sequence == commands[tk.t]["sequence"]
        assert (tk.estimate is None) == (not tk.tracked)


def test_the_summary_agrees_with_the_loops_own(recording):
    s = R.summarise(recording)
    loop = recording.summary_message
    assert s.ticks == loop["cycles"]
    for key in ("max_abs_error", "rms_error", "final_abs_error"):
        for axis in ("north", "east", "heading"):
            assert s.tracking[key][axis] == pytest.approx(loop[key][axis], rel=1e-12, abs=1e-15), (key, axis)
    assert s.tracking["saturated_fraction"] == pytest.approx(loop["saturated_fraction"])
    assert s.tracking["hold_fraction"] == pytest.approx(loop["hold_fraction"])
    written = dict(loop["recorder"]["topics"], **{T.RUN_SUMMARY: 1})
    assert s.topics == written
    assert len(s.events) == s.topics[T.EVENTS]
    assert s.end == {"reason": loop["reason"], "exit_code": loop["exit_code"], "outcome": loop["outcome"]}
    assert len(s.replans) == 1 and s.replans[0]["disabled_thrusters"] == [2, 3]
    assert "P3, P4" in s.replans[0]["reason"] and s.faults == tuple(loop["faults"])
    # GPS distributions, recomputed here from the messages
    fixes = [m for _, _, m in recording.messages([T.GPS_FIX_DETAIL])]
    assert s.gps["fixes"] == len(fixes) == sum(s.gps["quality"].values())
    assert s.gps["hdop"]["median"] == pytest.approx(float(np.median([f["hdop"] for f in fixes])))
    assert s.gps["satellites"]["max"] == max(f["satellites"] for f in fixes)
    # the loop runs at the profile's 10 Hz: every tick topic's own rate says so
    for topic in (T.LOOP_INPUTS, T.CONTROL_TRACKING, T.GPS_FIX_DETAIL):
        assert s.rates_hz[topic] == pytest.approx(10.0, rel=0.05)
    d = s.to_dict()
    assert {"duration_s", "topics", "events", "max_abs_error", "gps"} <= set(d)


# ------------------------------------------------------------------------------------------------ what if

def test_other_gains_change_the_commands_but_not_the_recorded_motion(recording, setup):
    other = R.load_setup(recording, settings=["control.kp=[0.4,0.4,4]"])
    assert other.profile.gains.kp.tolist() == [0.4, 0.4, 4.0]
    report = R.rerun_recording(recording, other)
    assert not report.exact and report.overrides == ("set control.kp=[0.4,0.4,4]",)
    assert report.commands_changed > 0 and report.max_command_deviation > 0
    assert report.max_tau_net_deviation > 0 and report.first_change_t_s is not None
    assert "CHANGED" in report.commands_changed_text
    assert f"largest change {report.max_command_deviation}" in report.commands_changed_text
    # the estimate is fed by the recorded measurements and the reference is the same plan: no simulation
    assert report.rerun["max_abs_error"] == report.recorded["max_abs_error"]
    assert "NOT simulated" in report.to_dict()["note"]


def test_the_rerun_stops_where_the_loop_stopped(recording, setup):
    ticks = list(R.read_ticks(recording))
    # more ticks after the recorded end (empty inputs, later times): the mission is done, so is the rerun
    last = ticks[-1]
    extra = [msgspec.structs.replace(last, t=last.t + 0.1 * (i + 1), log_ns=last.log_ns + (i + 1) * 10**8,
                                 inputs=Inputs(), plans=()) for i in range(20)]
    out = list(R.rerun(setup, ticks + extra, batch=16))
    assert len(out) == len(ticks) and out[-1].out.phase.kind == "done"
    assert all(o.out.phase.kind != "done" for o in out[:-1])


def _spans_by_lp(B: np.ndarray) -> bool:
    """Positive span of R³ by the columns of B, independently: rank 3 and some combination with every
    coefficient >= 1 sums to zero (then every direction is a non-negative combination)."""
    if B.shape[1] == 0 or np.linalg.matrix_rank(B) < 3:
        return False
    res = linprog(np.zeros(B.shape[1]), A_eq=B, b_eq=np.zeros(3), bounds=[(1, None)] * B.shape[1],
                  method="highs")
    return res.status == 0


def test_disabled_thrusters_get_no_thrust_and_a_non_spanning_rest_is_refused(recording, setup):
    B = setup.profile.B
    names = [t.name for t in setup.profile.thrusters]
    dead_sets = [(i,) for i in range(len(names))] + [(0, 3), (1, 2), (0, 1, 2), (1, 4), (2, 5, 0)]
    spanning = []
    for dead in dead_sets:
        keep = [i for i in range(len(names)) if i not in dead]
        refs = [str(dead[0] + 1)] + [names[i] for i in dead[1:]]  # numbers from 1 and names both work
        if _spans_by_lp(B[:, keep]):
            spanning.append(dead)
            assert R.load_setup(recording, disable=refs).disabled == tuple(sorted(dead))
        else:
            with pytest.raises(AsvopsError, match="positively span"):
                R.load_setup(recording, disable=refs)
    assert spanning and len(spanning) < len(dead_sets)  # both outcomes were exercised

    dead = spanning[0]
    other = R.load_setup(recording, disable=[names[i] for i in dead])
    # less thrust is never faster (up to the planner's search tolerance)
    assert other.params.reference.duration >= setup.params.reference.duration * (1 - 1e-6)
    ticks = list(R.rerun(other, R.read_ticks(recording)))
    tau = np.array([rt.tau for rt in ticks])
    cmds = np.array([rt.commands for rt in ticks])
    assert np.all(tau[:, list(dead)] == 0) and np.all(cmds[:, list(dead)] == 0)
    assert tau.max() > 0


def test_bad_overrides_are_clear_errors(recording):
    with pytest.raises(ConfigError, match="kpp"):
        R.load_setup(recording, settings=["control.kpp=1"])
    with pytest.raises(ConfigError, match=r"control\.kp"):
        R.load_setup(recording, settings=["control.kp=-1"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        R.load_setup(recording, settings=["control.kp"])
    with pytest.raises(AsvopsError, match="no such thruster"):
        R.load_setup(recording, disable=["7"])
    with pytest.raises(AsvopsError, match="allocator"):
        R.load_setup(recording, allocator="simplex")


def test_a_rerun_recording_reruns_exactly_itself(recording, setup, tmp_path):
    B = setup.profile.B
    dead = next(i for i in range(B.shape[1]) if _spans_by_lp(np.delete(B, i, axis=1)))
    setup = R.load_setup(recording, settings=["control.k=[0.5,0.5,0.4]"], disable=[str(dead + 1)])
    out = tmp_path / "what-if.mcap"
    report = R.rerun_recording(recording, setup, out=out)
    assert report.out == str(out) and report.commands_changed > 0
    again = open_recording(out)
    assert again.complete and again.metadata["mode"] == "rerun"
    assert again.metadata["disabled_thrusters"] == str(dead + 1)
    counts = {t: c for t, (_, c) in again.topics().items()}
    assert counts[T.LOOP_INPUTS] == counts[T.MOTORS_COMMAND] == report.ticks
    assert counts[T.GPS_FIX_DETAIL] == recording.topics()[T.GPS_FIX_DETAIL][1]
    assert again.summary_message["comparison"]["commands_changed"] == report.commands_changed
    # the attached profile is the changed one, and the file reruns to itself bit for bit
    attached = parse_profile(tomllib.loads(again.attachments["usna-tank.toml"].decode()), "attached")
    assert attached.gains.k.tolist() == [0.5, 0.5, 0.4]
    self_setup = R.load_setup(again)
    assert self_setup.overrides == () and self_setup.disabled == (dead,)
    self_report = R.rerun_recording(again, self_setup)
    assert self_report.exact and self_report.ticks == report.ticks


def test_truncated_recordings_rerun_exactly_as_far_as_they_go(log_path, tmp_path):
    data = log_path.read_bytes()
    full = open_recording(log_path).topics()[T.LOOP_INPUTS][1]
    seen = []
    for frac in (0.35, 0.6, 0.85, 0.999):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[:int(len(data) * frac)])
        rec = open_recording(cut)
        assert rec.truncated and "truncated" in rec.salvage_note
        report = R.rerun_recording(rec, R.load_setup(rec))
        assert report.exact and report.max_command_deviation == 0
        seen.append(report.ticks)
    assert 0 < seen[0] < seen[1] < seen[2] <= seen[3] <= full


def test_a_recording_that_never_reached_the_loop_cannot_be_rerun(log_path, tmp_path):
    data = log_path.read_bytes()
    cut = tmp_path / "early.mcap"
    cut.write_bytes(data[:6000])  # header, metadata and attachments only
    rec = open_recording(cut)
    assert R.summarise(rec).ticks == 0
    with pytest.raises(RecordingError, match="/run/plan"):
        R.load_setup(rec)


# ------------------------------------------------------------------------------------------- TOML and settings

def test_apply_settings_walks_tables_arrays_and_creates_what_is_missing():
    data = {"control": {"kp": [0.5, 0.5, 0.5]}, "thrusters": [{"name": "A"}, {"name": "B"}]}
    out = R.apply_settings(data, ["control.kp=[0.4, 0.4, 4]", "control.kp[2]=3", "thrusters[1].tau_max_N=2.5",
                                  "estimation.method=lowpass", 'devices.gps.url="/dev/x"', "control.k=0.3"], "p.toml")
    assert out == {"control": {"kp": [0.4, 0.4, 3], "k": 0.3},
                   "thrusters": [{"name": "A"}, {"name": "B", "tau_max_N": 2.5}],
                   "estimation": {"method": "lowpass"}, "devices": {"gps": {"url": "/dev/x"}}}
    assert data["control"]["kp"] == [0.5, 0.5, 0.5]  # the input is not changed
    for bad, where in (("control", "KEY=VALUE"), ("thrusters[5].x=1", "does not exist"),
                       ("control.kp.x=1", "not a table"), ("control.kp=[1,", "not a TOML value"),
                       ("a b=1", "not a key")):
        with pytest.raises(ConfigError, match=where):
            R.apply_settings(data, [bad], "p.toml")


@pytest.mark.parametrize("path", sorted(PROFILES_DIR.glob("*.toml")) + sorted(MISSIONS_DIR.glob("*.toml")),
                         ids=lambda p: p.name)
def test_toml_text_reads_back_every_shipped_file(path):
    data = tomllib.loads(path.read_text())
    assert tomllib.loads(R.toml_text(data, "a comment\non two lines")) == data


_keys = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), min_size=1, max_size=8)
_scalars = (st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats(allow_nan=False)
            | st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=12))
_values = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=4)
                       | st.dictionaries(_keys, inner, max_size=3), max_leaves=10)
_tables = st.recursive(st.dictionaries(_keys, _values, max_size=4),
                       lambda inner: st.dictionaries(_keys, inner | st.lists(inner, min_size=1, max_size=2),
                                                     max_size=3), max_leaves=6)


@settings(max_examples=150)
@given(_tables)
def test_toml_text_reads_back_random_documents(doc):
    assert tomllib.loads(R.toml_text(doc)) == doc


# ------------------------------------------------------------------------------------------------- benchmark

def test_benchmark_rerun_reports_speed_and_reproduces_its_own_recording():
    result = benchmark_rerun(20.0)
    assert result["ticks"] == 200 and result["duration_s"] == pytest.approx(20.0)
    assert result["exact"] and result["max_command_deviation"] == 0 and result["max_tau_net_deviation"] == 0.0
    assert result["x_real_time"] == pytest.approx(result["duration_s"] / result["wall_s"])
    assert result["ticks_per_s"] == pytest.approx(result["ticks"] / result["wall_s"])
    assert math.isfinite(result["x_real_time_cpu"]) and result["file_bytes"] > 0


def test_a_reading_error_comes_after_every_tick_read_before_it(recording, setup):
    """The rerun reads ahead, but a tick that does not read stops it only after the ticks before it are rerun."""
    ticks = list(R.read_ticks(recording))
    assert len(ticks) > 300

    def damaged_at(k):
        yield from ticks[:k]
        raise RecordingError("a /loop/inputs message does not decode")

    for k in (0, 1, 255, 256, 257, 300):
        rerun = []
        with pytest.raises(RecordingError, match="does not decode"):
            for rt in R.rerun(setup, damaged_at(k)):
                rerun.append(rt.recorded)
        assert rerun == ticks[:k]  # the same objects, in order

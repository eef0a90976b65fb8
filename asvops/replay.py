"""Re-running recorded inputs through the step function, and summarising a recording (``asvops replay log``).

Everything here is pure over a :class:`~asvops.recording.reader.Recording` (opened with
:func:`~asvops.recording.reader.open_recording`, which salvages truncated files): nothing prints, nothing waits
on a clock; progress goes to an optional callback.

Reading. :func:`read_ticks` walks the recording once, in log-time order, and groups each control cycle's
messages into a :class:`RecordedTick`: the cycle's exact step inputs (``/loop/inputs``, decoded bit for bit by
:func:`~asvops.recording.topics.decode_step_inputs`) and what the loop recorded of its outputs (estimate,
reference, τ_net, allocation, thruster command). Every message it reads is also handed to an optional observer;
:class:`LogStats` is the one that builds the summary of a run (:class:`LogSummary`).

Rerunning. :func:`load_setup` rebuilds what the loop ran with, the way ``MissionRun._loop`` builds it: the profile
and mission from the recording's attachments, the frame, start pose, planner and ``t_start`` from ``/run/plan``,
then ``plan_mission`` → ``step_params`` → ``replace(t_start=…)`` → ``initial_step_state(params,
min(drag, d̄))``. It also applies what-if overrides: another profile, ``--set`` keys in the profile's TOML
(re-validated by the normal profile loader), disabled thrusters (τ_max = 0 in the allocator and in the re-plan)
and another allocation method. :func:`rerun` is then a plain iterator, in the manner of a python-can log
replay without its clock: it feeds every recorded tick's inputs through :func:`asvops.runtime.step.step` at the
recorded tick time and yields the new outputs and thruster commands (rebuilt with the profile's thrust maps, as
``Motors.command`` does). :class:`RerunComparison` compares them with what was recorded. With the recorded code
and profile the rerun reproduces every τ_net, every τ and every command integer exactly (DESIGN "One control
cycle"): the step reads no clock, port or global, and every float it consumed was recorded with ``repr``.

The numbers compared, per tick: the demand τ_net of the adaptive control law (20) (with the drag estimate d̂ of
(19)), the allocation τ of (24)-(25), and the integers the thrust maps make of τ. Disabling thruster i sets its
τ_max,i = 0: the allocator holds it at zero, and the reference is re-planned (§6, (26)-(33)) for the smaller
attainable set, which must still satisfy Assumption 4 (positive span). The tracking error reported is the NED
estimate minus the reference, p̂ − p_d with the heading wrapped to (−π, π], as the loop's run summary has it
(e_p of (10)-(11) is Rᵀ(ψ) times it).

What a rerun is not: a simulation. The estimate is fed by the *recorded* measurements, so the vessel's response
to different commands is not simulated. With overrides, what changes is what the controller would have asked for
(τ_net, τ, the commands, saturation, allocation time, holds) along the motion that actually happened; tracking
errors of a rerun are the recorded motion against the (possibly re-planned) reference.

:func:`benchmark_rerun` times ``replay log --rerun`` on a synthetic one-hour 10 Hz recording.
"""

from __future__ import annotations

import copy
import json
import math
import re
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO

import numpy as np

from asvops import __version__
from asvops.core.model import wrap_angle
from asvops.core.thrusters import positively_spans
from asvops.devices.motors import thrust_maps
from asvops.devices.thrust_map import ThrustMap
from asvops.errors import AsvopsError, ConfigError, InputError, RecordingError
from asvops.geo import LocalFrame
from asvops.profiles import Mission, Profile, load_profile, parse_mission, parse_profile
from asvops.recording import topics as T
from asvops.recording.reader import Recording
from asvops.runtime import records
from asvops.runtime.config import make_allocator, plan_mission, reduced_tau_max, step_params
from asvops.runtime.step import Fix, HeadingFix, Inputs, StepOutput, StepParams, StepState, initial_step_state, step

__all__ = ["RecordedTick", "read_ticks", "LogStats", "LogSummary", "Side", "summarise", "Setup", "load_setup",
           "apply_settings", "RerunTick", "rerun", "RerunComparison", "RerunReport", "RerunWriter",
           "rerun_recording", "benchmark_rerun", "NOT_SIMULATED", "ALLOCATOR_METHODS"]

NOT_SIMULATED = ("The rerun feeds the recorded measurements to the estimator, so the vessel's response to the "
                 "new commands is NOT simulated: it compares commands, τ_net, saturation, allocation time and "
                 "holds along the motion that was recorded.")
ALLOCATOR_METHODS = ("active_set", "clarabel", "bvls")

TICK_TOPICS = (T.LOOP_INPUTS, T.STATE_ESTIMATE, T.CONTROL_REFERENCE, T.CONTROL_TRACKING, T.ALLOCATION,
               T.MOTORS_COMMAND)
CONTEXT_TOPICS = (T.RUN_PLAN, T.EVENTS, T.GPS_FIX_DETAIL)
PASSTHROUGH_TOPICS = (T.GPS_FIX, T.GPS_FIX_DETAIL, T.COMPASS_HEADING)  # copied as they are into a rerun file
_LEVELS = {v: k for k, v in T.LOG_LEVELS.items()}
_PROGRESS_EVERY = 2048  # messages between progress callbacks


# ------------------------------------------------------------------------------------------------------ reading

@dataclass(frozen=True, slots=True, eq=False)
class RecordedTick:
    """One control cycle as recorded. Lists are as the JSON had them (None for a non-finite number); any
    output may be None when the loop did not record it (no estimate yet, or the file ends inside the tick).

    ``t`` is the tick time (loop seconds), ``log_ns`` the messages' MCAP log time, ``inputs`` the step's exact
    inputs (None when not decoded), ``held`` whether thrust was held (no estimate, or a hold reason).
    """

    log_ns: int
    t: float
    inputs: Inputs | None
    estimate: list | None  # p
    reference: list | None  # p_d
    tau_net: list | None
    hold: str | None
    tracked: bool  # a /control/tracking message was recorded
    saturated: bool | None  # any thruster at its bound
    solve_time_s: float | None
    tau_n: list | None
    commands: list | None
    sequence: int | None
    wiring: str | None
    plans: tuple[dict, ...] = ()  # /run/plan messages since the previous tick: the loop re-planned before this one

    @property
    def held(self) -> bool:
        return not self.tracked or self.hold is not None


class _Building:
    """The tick being assembled (mutable, private); frozen into a :class:`RecordedTick` when complete."""

    __slots__ = ("log_ns", "t", "inputs", "estimate", "reference", "tau_net", "hold", "tracked", "saturated",
                 "solve_time_s", "tau_n", "commands", "sequence", "wiring", "plans")

    def __init__(self, log_ns: int, t: float, inputs: Inputs | None, plans: tuple[dict, ...]) -> None:
        self.log_ns, self.t, self.inputs, self.plans = log_ns, t, inputs, plans
        self.estimate = self.reference = self.tau_net = self.hold = None
        self.tracked = False
        self.saturated = self.solve_time_s = self.tau_n = self.commands = self.sequence = self.wiring = None

    def freeze(self) -> RecordedTick:
        return RecordedTick(self.log_ns, self.t, self.inputs, self.estimate, self.reference, self.tau_net,
                            self.hold, self.tracked, self.saturated, self.solve_time_s, self.tau_n, self.commands,
                            self.sequence, self.wiring, self.plans)


def _decode_inputs(msg: Mapping, where: str) -> tuple[float, Inputs]:
    try:
        t, fixes, headings = T.decode_step_inputs(msg)
    except InputError as exc:
        raise RecordingError(f"{where}: {exc}") from None
    hold = msg.get("hold")
    return t, Inputs(tuple([Fix(*f) for f in fixes]), tuple([HeadingFix(*h) for h in headings]),
                     hold if isinstance(hold, str) else None)


def _number_or_none(x: object) -> bool:
    return x is None or (isinstance(x, (int, float)) and not isinstance(x, bool))


def _three(v: object) -> list | None:
    """``v`` if it is a list of three entries, else None (what the entries are is checked where they are used:
    a per-number check here would cost more than the rest of the reading)."""
    return v if type(v) is list and len(v) == 3 else None


def _tick_time(msg: Mapping) -> float | None:
    t = msg.get("t")
    if isinstance(t, str):  # StepInputs writes non-finite floats as strings
        try:
            return float(t.replace("Infinity", "inf"))
        except ValueError:
            return None
    return float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) else None


def read_ticks(recording: Recording, *, decode_inputs: bool = True,
               observe: Callable[[str, int, dict], None] | None = None,
               extra_topics: Iterable[str] = (),
               on_progress: Callable[[int, int], None] | None = None) -> Iterator[RecordedTick]:
    """The recording's control cycles in order, one :class:`RecordedTick` each.

    A cycle starts at its ``/loop/inputs`` message; the loop writes the cycle's other messages right after it
    with the same log time, so they are joined by log time (and their tick time ``t`` must match). Messages of
    a tick topic outside any cycle (the zero command written when the loop stops) belong to no tick. The
    ``/run/plan`` messages since the previous tick go with the tick (``plans``): the loop writes the first plan
    before its first tick, and a re-plan (a thruster lost) just before the tick that first uses it.
    ``observe(topic, log_ns, message)`` sees every other message read: ``/run/plan``, ``/events``,
    ``/gps/fix_detail`` and ``extra_topics``. ``on_progress(done, total)`` counts messages.

    Raises:
        RecordingError: a ``/loop/inputs`` message that does not decode.
    """
    wanted = list(dict.fromkeys([*TICK_TOPICS, *CONTEXT_TOPICS, *extra_topics]))
    counts = recording.topics()
    total = sum(counts[t][1] for t in wanted if t in counts)
    cur: _Building | None = None
    done = 0
    INPUTS, EST, REF, TRK, ALLOC, CMD = TICK_TOPICS
    in_ticks = frozenset(TICK_TOPICS)
    plans: list[dict] = []
    for topic, log_ns, msg in recording.messages(wanted):
        done += 1
        if on_progress is not None and done % _PROGRESS_EVERY == 0:
            on_progress(done, total)
        if topic not in in_ticks:
            if topic == T.RUN_PLAN and isinstance(msg, dict):
                plans.append(msg)
            if observe is not None:
                observe(topic, log_ns, msg)
            continue
        if topic == INPUTS:
            if cur is not None:
                yield cur.freeze()
            if decode_inputs:
                t, inputs = _decode_inputs(msg, f"{recording.path}: /loop/inputs at log time {log_ns} ns")
            else:
                t, inputs = _tick_time(msg), None
            cur = _Building(log_ns, t, inputs, tuple(plans)) if t is not None else None
            plans = []
            continue
        if cur is None or log_ns != cur.log_ns:
            continue
        # the shapes are checked (cheaply): a salvaged file is read as it is, and must not break the arithmetic
        if topic == EST:
            cur.estimate = _three(msg.get("p"))
        elif topic == REF:
            cur.reference = _three(msg.get("p_d"))
        elif msg.get("t") != cur.t:  # the tracking, allocation and command of this tick carry its time
            continue
        elif topic == TRK:
            cur.tracked = True
            cur.tau_net = _three(msg.get("tau_net"))
            hold = msg.get("hold")
            cur.hold = hold if hold is None or isinstance(hold, str) else str(hold)
        elif topic == ALLOC:
            sat = msg.get("saturated")
            cur.saturated = (True in sat) if isinstance(sat, list) else None
            st = msg.get("solve_time_s")
            cur.solve_time_s = st if isinstance(st, (int, float)) and not isinstance(st, bool) else None
        else:  # CMD
            tau = msg.get("tau_N")
            cmd = msg.get("commands")
            if type(tau) is list and type(cmd) is list and len(tau) == len(cmd):
                cur.tau_n, cur.commands = tau, cmd
            seq = msg.get("sequence")
            cur.sequence = seq if type(seq) is int else None
            cur.wiring = msg.get("wiring") if isinstance(msg.get("wiring"), str) else None
    if cur is not None:
        yield cur.freeze()
    if on_progress is not None:
        on_progress(done, total)


# ---------------------------------------------------------------------------------------------------- statistics

def _pct(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def _rows(rows: list) -> np.ndarray:
    """(n, 3) float64 of rows of three entries: numbers as they are, None and anything else NaN."""
    try:
        return np.array(rows, dtype=np.float64)
    except (TypeError, ValueError):
        return np.array([[float(x) if _number_or_none(x) and x is not None else math.nan for x in r] for r in rows])


class Side:
    """Accumulates one side of a run (recorded, or rerun): tracking error estimate − reference (north m, east m,
    heading wrapped to (−π, π], reported in degrees), saturated and held ticks, allocation solve times. The
    final error is the mean over the last ``final_ticks`` ticks with an estimate (the loop's summary uses its
    last FINAL_WINDOW_S seconds, so that one noisy fix does not decide it).

    :meth:`add` only keeps what it is given (a long run's per-tick cost must stay small); :meth:`result` does
    the arithmetic."""

    def __init__(self, final_ticks: int = 1) -> None:
        self.final_ticks = max(1, int(final_ticks))
        self.estimates: list = []
        self.references: list = []
        self.ticks = self.saturated = self.held = 0
        self.solve_times: list[float] = []

    def add(self, estimate: Sequence | None, reference: Sequence | None, held: bool, saturated: bool | None,
            solve_time_s: float | None) -> None:
        self.ticks += 1
        if held:
            self.held += 1
        if saturated:
            self.saturated += 1
        if solve_time_s is not None:
            self.solve_times.append(solve_time_s)
        if estimate is not None and reference is not None:
            self.estimates.append(estimate)
            self.references.append(reference)

    def result(self) -> dict:
        """``max_abs_error``/``rms_error``/``final_abs_error`` ({north, east, heading}: m, m, degrees; None
        without an estimate), ``saturated_fraction``, ``hold_fraction``, ``held_ticks``, ``ticks`` and
        ``allocation_time_us`` ({median, p99, max})."""
        axes = ("north", "east", "heading")
        scale = (1.0, 1.0, 180.0 / math.pi)
        if self.estimates:
            # None (a non-finite number in the JSON) becomes NaN, and so does anything that is not a number
            e = _rows(self.estimates) - _rows(self.references)
            e[:, 2] = [wrap_angle(x) if math.isfinite(x) else x for x in e[:, 2].tolist()]
            max_err = {a: float(np.max(np.abs(e[:, i]))) * scale[i] for i, a in enumerate(axes)}
            rms = {a: float(np.sqrt(np.mean(e[:, i] ** 2))) * scale[i] for i, a in enumerate(axes)}
            last = e[-self.final_ticks:].mean(axis=0)  # as the loop's summary: the mean over its last seconds
            final = {a: float(abs(last[i])) * scale[i] for i, a in enumerate(axes)}
        else:
            max_err = {a: None for a in axes}
            rms = dict(max_err)
            final = dict(max_err)
        st = np.array(self.solve_times, dtype=np.float64) * 1e6
        n = self.ticks
        return {"ticks": n, "max_abs_error": max_err, "rms_error": rms, "final_abs_error": final,
                "saturated_fraction": self.saturated / n if n else 0.0,
                "hold_fraction": self.held / n if n else 0.0, "held_ticks": self.held,
                "allocation_time_us": {"median": _pct(st, 50), "p99": _pct(st, 99),
                                       "max": float(st.max()) if st.size else None}}


@dataclass(frozen=True)
class LogSummary:
    """What ``replay log`` says about a recording (see :meth:`to_dict` for the JSON form).

    ``duration_s``: first to last message; ``run_s``: first tick to last tick plus one period. ``plan``: the
    first plan; ``replans``: the loop's re-plans after losing thrusters. ``topics``: every
    topic's message count; ``rates_hz``: messages per second over the topic's own span where it was read,
    otherwise over the recording. ``events``: (seconds after the first message, level, text). ``tracking``: the
    recorded side (:meth:`Side.result`). ``gps``: the fix quality, satellite and HDOP distributions.
    """

    path: str
    file_bytes: int
    complete: bool
    truncated: bool
    salvage_note: str
    problems: tuple[str, ...]
    metadata: dict
    mission: str | None
    profile: str | None
    origin: str | None
    duration_s: float
    ticks: int
    run_s: float | None
    topics: dict
    rates_hz: dict
    rates_spanned: frozenset  # topics whose rate is over their own span (the others: over the recording)
    events: tuple[tuple[float, str, str], ...]
    faults: tuple[str, ...]
    end: dict | None  # reason, exit_code from /run/summary (None: no summary, e.g. a truncated file)
    plan: dict | None
    replans: tuple[dict, ...]  # t_s (after the first message), reason, disabled_thrusters (from 0), duration_s
    tracking: dict
    gps: dict

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("path", "file_bytes", "complete", "truncated", "salvage_note",
                                             "mission", "profile", "origin", "duration_s", "ticks", "run_s",
                                             "topics", "rates_hz", "end", "plan", "gps", "metadata")}
        d["replans"] = [dict(r) for r in self.replans]
        d["problems"] = list(self.problems)
        d["events"] = [{"t_s": t, "level": lv, "message": m} for t, lv, m in self.events]
        d["faults"] = list(self.faults)
        d.update(self.tracking)
        return d


def _final_ticks(rate_hz: float) -> int:
    """How many ticks the loop's summary averages for the final error (asvops.runtime.loop.FINAL_WINDOW_S)."""
    from asvops.runtime.loop import FINAL_WINDOW_S

    return max(1, int(round(FINAL_WINDOW_S * rate_hz))) if rate_hz > 0 and math.isfinite(rate_hz) else 1


def _recorded_rate(recording: Recording) -> float:
    return _float_or_nan(str(recording.metadata.get("rate_hz", "nan")))


class LogStats:
    """Builds a :class:`LogSummary`: pass :meth:`observe` as :func:`read_ticks`' observer and every tick to
    :meth:`add_tick` (both are cheap: a long file's summary costs little more than reading it)."""

    def __init__(self, recording: Recording) -> None:
        self.recording = recording
        self.side = Side(_final_ticks(_recorded_rate(recording)))
        self.spans: dict[str, list] = {}
        self.events: list[tuple[int, int, str]] = []
        self.plan: dict | None = None
        self.quality: dict[int, int] = {}
        self.satellites: list[int] = []
        self.hdop: list[float] = []
        self.fixes = 0
        self.first_tick: float | None = None
        self.last_tick: float | None = None
        self.tick_ns: list[int] = []  # first and last tick's log time
        self.replans: list[dict] = []

    def observe(self, topic: str, log_ns: int, msg: dict) -> None:
        span = self.spans.get(topic)
        if span is None:
            self.spans[topic] = [log_ns, log_ns, 1]
        else:
            span[1] = log_ns
            span[2] += 1
        if topic == T.EVENTS:
            level = msg.get("level")
            self.events.append((log_ns, level if isinstance(level, int) else 0, str(msg.get("message", ""))))
        elif topic == T.GPS_FIX_DETAIL:
            self.fixes += 1
            q = msg.get("quality")
            q = q if isinstance(q, int) else -1
            self.quality[q] = self.quality.get(q, 0) + 1
            s = msg.get("satellites")
            if isinstance(s, int):
                self.satellites.append(s)
            h = msg.get("hdop")
            if isinstance(h, (int, float)):
                self.hdop.append(float(h))
        elif topic == T.RUN_PLAN and isinstance(msg, dict):
            if self.plan is None:
                self.plan = msg
            else:  # a re-plan: a thruster was lost
                lost = msg.get("disabled_thrusters")
                self.replans.append({"log_ns": log_ns, "reason": str(msg.get("reason", "")),
                                     "disabled_thrusters": [i for i in lost if type(i) is int]
                                     if isinstance(lost, list) else [],
                                     "duration_s": msg.get("duration_s") if _number_or_none(msg.get("duration_s"))
                                     else None})

    def add_tick(self, tick: RecordedTick) -> None:
        if not self.tick_ns:
            self.tick_ns = [tick.log_ns, tick.log_ns]
        else:
            self.tick_ns[1] = tick.log_ns
        if tick.t is not None and math.isfinite(tick.t):
            if self.first_tick is None:
                self.first_tick = tick.t
            self.last_tick = tick.t
        self.side.add(tick.estimate, tick.reference, tick.held, tick.saturated, tick.solve_time_s)

    def result(self) -> LogSummary:
        rec = self.recording
        meta = dict(rec.metadata)
        start, end = rec.start_ns, rec.end_ns
        duration = (end - start) / 1e9 if start is not None and end is not None else 0.0
        topics = {name: count for name, (_, count) in sorted(rec.topics().items())}
        rates = {}
        spanned = set()
        for name, count in topics.items():
            span = self.spans.get(name)
            if span is None and name in TICK_TOPICS and self.tick_ns:
                span = [self.tick_ns[0], self.tick_ns[1], min(count, self.side.ticks)]  # one per tick
            if span is not None and span[2] > 1 and span[1] > span[0]:
                rates[name] = (span[2] - 1) / ((span[1] - span[0]) / 1e9)
                spanned.add(name)
            else:
                rates[name] = count / duration if duration > 0 else None
        rate_hz = _recorded_rate(rec)
        run_s = None
        if self.first_tick is not None:  # the last tick lasts one period too
            run_s = self.last_tick - self.first_tick + (1.0 / rate_hz if rate_hz > 0 else 0.0)
        t0 = start or 0
        events = tuple(((ns - t0) / 1e9, _LEVELS.get(lv, str(lv)), text) for ns, lv, text in self.events)
        summary = rec.summary_message or None
        if summary is not None and isinstance(summary.get("faults"), list):
            faults = tuple(str(f) for f in summary["faults"])
        else:
            faults = tuple(dict.fromkeys(text for _, lv, text in events if lv in ("warning", "error", "fatal")))
        end_info = None
        if summary is not None:
            end_info = {"reason": summary.get("reason"), "exit_code": summary.get("exit_code")}
        plan = None
        if isinstance(self.plan, dict):  # the fields people see, each a number (or text) or None
            p = self.plan
            plan = {k: p.get(k) if _number_or_none(p.get(k)) else None
                    for k in ("t_start", "origin_lat", "origin_lon", "declination_deg", "duration_s")}
            plan.update({k: p.get(k) if isinstance(p.get(k), str) else None for k in ("method", "north")})
            plan["start_pose"] = _three(p.get("start_pose"))
        origin = meta.get("origin")
        if plan is not None and plan.get("origin_lat") is not None:
            origin = f"{plan['origin_lat']!r},{plan['origin_lon']!r}" + (" (first fix)" if origin == "first_fix"
                                                                           else "")
        sats, hdop = np.array(self.satellites), np.array(self.hdop)
        gps = {"fixes": self.fixes,
               "quality": {str(q): c for q, c in sorted(self.quality.items())},
               "satellites": {"min": int(sats.min()), "median": float(np.median(sats)), "max": int(sats.max())}
               if sats.size else None,
               "hdop": {"min": float(hdop.min()), "median": float(np.median(hdop)),
                        "p95": float(np.percentile(hdop, 95)), "max": float(hdop.max())} if hdop.size else None}
        return LogSummary(path=str(rec.path), file_bytes=rec.file_size, complete=rec.complete,
                          truncated=rec.truncated, salvage_note=rec.salvage_note, problems=tuple(rec.problems),
                          metadata=meta, mission=meta.get("mission"), profile=meta.get("profile"), origin=origin,
                          duration_s=duration, ticks=self.side.ticks, run_s=run_s, topics=topics, rates_hz=rates,
                          rates_spanned=frozenset(spanned),
                          events=events, faults=faults, end=end_info, plan=plan,
                          replans=tuple({"t_s": (r["log_ns"] - t0) / 1e9, **{k: v for k, v in r.items()
                                                                             if k != "log_ns"}}
                                        for r in self.replans), tracking=self.side.result(),
                          gps=gps)


def _float_or_nan(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def summarise(recording: Recording, *, on_progress: Callable[[int, int], None] | None = None) -> LogSummary:
    """The :class:`LogSummary` of ``recording`` (one pass, inputs not decoded)."""
    stats = LogStats(recording)
    for tick in read_ticks(recording, decode_inputs=False, observe=stats.observe, on_progress=on_progress):
        stats.add_tick(tick)
    return stats.result()


# ---------------------------------------------------------------------------------------------------- the set-up

@dataclass(frozen=True, eq=False)
class Setup:
    """What the loop ran with (or the what-if variant of it), rebuilt from a recording by :func:`load_setup`.

    ``params`` are the step parameters with the recorded ``t_start``; :meth:`initial_state` the state before the
    first tick. ``maps`` turn newtons into the command integers of ``wiring`` ("roboteq": AX3500 counts 0..127,
    "rabbit": hub per-mille). ``overrides`` says, for people, what differs from the recording (empty: nothing).
    """

    profile: Profile
    mission: Mission
    params: StepParams
    d_hat0: np.ndarray
    maps: tuple[ThrustMap, ...]
    wiring: str
    plan: dict
    start_pose: np.ndarray
    frame: LocalFrame
    allocator_method: str
    disabled: tuple[int, ...]
    overrides: tuple[str, ...]
    profile_file: tuple[str, bytes]
    mission_file: tuple[str, bytes]
    recorded_thrusters: int | None = None  # how many thrusters the recorded commands have
    recorded_rate_hz: float = math.nan  # the recorded loop's rate (the ticks are the recorded ones)
    waypoints_ned: np.ndarray | None = None  # the mission's waypoints in the recorded frame, for re-plans
    method: str = "feasible"  # the planner

    def initial_state(self) -> StepState:
        return initial_step_state(self.params, self.d_hat0)

    def replanned(self, params: StepParams, state: StepState, plan: Mapping) -> tuple[StepParams, StepState]:
        """The step's parameters and state from a recorded re-plan on, as ``MissionRun._replan`` makes them: the
        thrusters the plan leaves out (and this set-up's disabled ones) get τ_max = 0 in a new allocator, the
        rest of the mission (waypoints from ``first_waypoint``, the remaining ``holds_s``) is planned (§6,
        (26)-(33)) from the plan's start pose with that capability, ``t_start`` and the time left are the
        plan's, and the warm start τ is clipped to the new bounds.

        Raises:
            RecordingError: a plan message without what a re-plan needs.
            AsvopsError: the thrusters left do not positively span R³ (Assumption 4).
        """
        try:
            lost = {int(i) for i in plan.get("disabled_thrusters") or ()} | set(self.disabled)
            first = int(plan.get("first_waypoint") or 0)
            holds = [float(h) for h in plan["holds_s"]]
            start = np.array([float(x) for x in plan["start_pose"]], dtype=np.float64)
            t_start = float(plan["t_start"])
            limit = plan.get("time_limit_s")
            time_limit = math.inf if limit is None else float(limit)
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordingError(f"a re-plan in the recording lacks what the rerun needs ({exc!r}): {plan}") from None
        if start.shape != (3,) or not 0 <= first < len(self.waypoints_ned) or any(i >= self.params.allocator.n
                                                                                 for i in lost):
            raise RecordingError(f"a re-plan in the recording does not fit the mission and profile: {plan}")
        tau_max = reduced_tau_max(self.profile, sorted(lost)) if lost else None
        if tau_max is not None and not positively_spans(self.profile.B, tau_max):
            names = ", ".join(self.profile.thrusters[i].name for i in sorted(lost))
            raise AsvopsError(f"the recording re-plans at t = {t_start:.1f} s ({plan.get('reason')}); without "
                              f"{names} the thrusters do not positively span R³ (Assumption 4)")
        reference = plan_mission(self.profile, self.waypoints_ned[first:], holds, start, self.method,
                                 tau_max=tau_max)
        params = replace(params, reference=reference, t_start=t_start, time_limit_s=time_limit,
                         allocator=make_allocator(self.profile, self.allocator_method, tau_max=tau_max))
        if tau_max is not None:
            state = replace(state, tau=np.minimum(state.tau, tau_max))
        return params, state

    def commands(self, tau: np.ndarray) -> np.ndarray:
        """Command integers for thrusts ``tau`` of shape (N,) or (k, N), as ``Motors.command`` makes them.

        Vectorised over ticks: the thrust map's arithmetic is elementwise IEEE, so a batch gives exactly the
        integers one call per tick gives."""
        tau = np.asarray(tau, dtype=np.float64)
        one = tau.ndim == 1
        tau2 = tau[None, :] if one else tau
        name = "permille_for" if self.wiring == "rabbit" else "counts_for"
        cols = [np.asarray(getattr(m, name)(tau2[:, i]), dtype=np.int64) for i, m in enumerate(self.maps)]
        out = np.column_stack(cols) if cols else np.zeros((tau2.shape[0], 0), dtype=np.int64)
        return out[0] if one else out


def _attachments(recording: Recording) -> tuple[tuple[str, bytes, dict] | None, tuple[str, bytes, dict] | None]:
    """The recording's (profile, mission) TOML attachments: (file name, bytes, parsed TOML), or None each."""
    profiles, missions = [], []
    for name, data in recording.attachments.items():
        try:
            doc = tomllib.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError):
            continue
        if "waypoints" in doc:
            missions.append((name, data, doc))
        elif "thrusters" in doc:
            profiles.append((name, data, doc))
    wanted = recording.metadata.get("profile")
    profiles.sort(key=lambda p: p[2].get("name", Path(p[0]).stem) != wanted)  # the recorded profile first
    return (profiles[0] if profiles else None), (missions[0] if missions else None)


_KEY_PART = re.compile(r"([A-Za-z0-9_-]+)(?:\[(\d+)\])?\Z")
_BARE_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]*\Z")


def _parse_value(text: str, source: str, key: str) -> object:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError as exc:
        if _BARE_WORD.match(text) and text not in ("true", "false", "inf", "nan"):
            return text  # a bare word is a string: --set estimation.method=lowpass
        raise ConfigError(source, key, f"got {text!r}, which is not a TOML value ({exc}); expected e.g. 0.5, "
                          "[0.4, 0.4, 4], true or \"lowpass\"") from None


def apply_settings(data: dict, settings: Sequence[str], source: str) -> dict:
    """A copy of a parsed profile TOML ``data`` with each ``KEY=VALUE`` of ``settings`` applied.

    KEY is dotted into the tables (``control.kp``); ``name[i]`` picks element i (0-based, as the profile's
    error messages count) of an array or array of tables (``thrusters[2].tau_max_N``, ``control.kp[2]``).
    VALUE is read as a TOML value (a bare word as a string). Missing tables are created, so an unknown key
    reaches the profile loader, which rejects it with its usual message.

    Raises:
        ConfigError: a setting without ``=``, a malformed key, a path through something that is not a table,
            or a value that is not TOML (naming ``source`` and the key).
    """
    out = copy.deepcopy(data)
    for item in settings:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key:
            raise ConfigError(source, None, f"--set {item!r}: expected KEY=VALUE, e.g. control.kp=[0.4,0.4,4]")
        value = _parse_value(text, source, key)
        parts = key.split(".")
        node: object = out
        walked = []
        for depth, part in enumerate(parts):
            m = _KEY_PART.match(part)
            if m is None:
                raise ConfigError(source, key, f"{part!r} is not a key; expected names like control.kp or "
                                  "thrusters[2].tau_max_N")
            name, index = m.group(1), m.group(2)
            last = depth == len(parts) - 1
            if not isinstance(node, dict):
                raise ConfigError(source, key, f"{'.'.join(walked)} is not a table")
            walked.append(part)
            if index is None:
                if last:
                    node[name] = value
                else:
                    node = node.setdefault(name, {})
                continue
            seq = node.get(name)
            i = int(index)
            if not isinstance(seq, list) or not 0 <= i < len(seq):
                size = len(seq) if isinstance(seq, list) else 0
                raise ConfigError(source, key, f"{name}[{i}] does not exist ({name} has {size} entries)")
            if last:
                seq[i] = value
            else:
                node = seq[i]
    return out


def _is_table_array(v: object) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _toml_string(text: str) -> str:
    # JSON's escapes are all TOML basic-string escapes; TOML also forbids a raw DEL, which JSON leaves alone
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_string(k)


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if v != v:
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # the shortest text that reads back to the same double
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise InputError(f"cannot write {type(v).__name__} {v!r} as TOML")


def toml_text(data: Mapping, comment: str = "") -> str:
    """``data`` (parsed TOML: tables, arrays of tables, strings, numbers, booleans, arrays) as TOML text that
    reads back to the same values; ``comment`` lines go on top."""
    lines = [f"# {line}" for line in comment.splitlines()]

    def table(path: list[str], d: Mapping) -> None:
        for k, v in d.items():
            if not isinstance(v, dict) and not _is_table_array(v):
                lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in d.items():
            name = ".".join(_toml_key(p) for p in [*path, k])
            if isinstance(v, dict):
                lines.extend(["", f"[{name}]"])
                table([*path, k], v)
            elif _is_table_array(v):
                for item in v:
                    lines.extend(["", f"[[{name}]]"])
                    table([*path, k], item)

    table([], data)
    return "\n".join(lines) + "\n"


def _thruster_index(profile: Profile, ref: str) -> int:
    names = [t.name for t in profile.thrusters]
    ref = ref.strip()
    if ref in names:
        return names.index(ref)
    lower = [n.lower() for n in names]
    if ref.lower() in lower:
        return lower.index(ref.lower())
    if ref.isdigit() and 1 <= int(ref) <= len(names):
        return int(ref) - 1
    listing = ", ".join(f"{i + 1} ({n})" for i, n in enumerate(names))
    raise AsvopsError(f"--disable thruster {ref}: {profile.name} has no such thruster; expected a number 1-"
                      f"{len(names)} or a name: {listing}")


def _read_plan(recording: Recording) -> dict:
    for _, _, msg in recording.messages([T.RUN_PLAN]):
        return msg
    why = " (the file is truncated)" if recording.truncated else ""
    raise RecordingError(f"{recording.path}: no /run/plan message{why}: the run never reached its control loop, so "
                         "there is nothing to rerun")


def load_setup(recording: Recording, *, profile: str | Path | None = None, settings: Sequence[str] = (),
               disable: Sequence[str] = (), allocator: str | None = None, method: str | None = None) -> Setup:
    """Rebuild the loop's set-up from ``recording`` (see the module docstring), with optional overrides.

    Args:
        profile: another profile (a shipped name or a path) instead of the attached one.
        settings: ``KEY=VALUE`` changes to the profile's TOML (:func:`apply_settings`), re-validated.
        disable: thrusters (1-based numbers or names) to treat as dead: τ_max = 0 in the allocator and in the
            plan of the reference (and in every re-plan the recording holds). It replaces the set the
            recording started with (none, for a loop's recording; a rerun recording's own).
        allocator: ``active_set`` (the loop's), ``clarabel`` or ``bvls``.
        method: planner; default the recorded one.

    Raises:
        RecordingError: no ``/run/plan``, or no mission/profile attachment.
        ConfigError: a bad ``--set`` or a profile that no longer validates.
        AsvopsError: unknown thruster or allocator, or the remaining thrusters do not positively span R³.
    """
    plan = _read_plan(recording)
    prof_att, mission_att = _attachments(recording)
    if mission_att is None:
        raise RecordingError(f"{recording.path}: the mission file is not attached (no TOML attachment with "
                             "[[waypoints]]); cannot rerun")
    overrides: list[str] = []
    if profile is not None:
        prof = load_profile(profile)
        source = prof.source
        try:
            raw = Path(source).read_bytes()
        except OSError as exc:
            raise ConfigError(source, None, f"cannot read: {exc.strerror or exc}") from None
        prof_name, prof_data = Path(source).name, tomllib.loads(raw.decode("utf-8"))
        overrides.append(f"profile {prof.name} ({source})")
    else:
        if prof_att is None:
            raise RecordingError(f"{recording.path}: the vessel profile is not attached (no TOML attachment with "
                                 "[[thrusters]]); give one with --profile")
        prof_name, raw, prof_data = prof_att
        # errors name the attachment and the recording; the name a profile without one gets is still its stem
        prof_data = dict(prof_data)
        prof_data.setdefault("name", Path(prof_name).stem)
        source = f"{prof_name} (attached to {recording.path})"
        prof = parse_profile(prof_data, source)
    if settings:
        prof_data = apply_settings(prof_data, settings, source)
        prof = parse_profile(prof_data, source)
        overrides.extend(f"set {s.strip()}" for s in settings)
        # the profile as rerun, so that a rerun recording carries what produced it
        text = toml_text(prof_data, f"{prof_name} with " + ", ".join(s.strip() for s in settings)
                         + " (written by asvops replay)")
        if tomllib.loads(text) != prof_data:  # pragma: no cover - the writer covers every TOML value kind
            raise AsvopsError(f"{source}: the changed profile does not survive writing it as TOML")
        raw = text.encode()

    # the mission, its profile reference pointed at the profile in use (the mission's own reference may be a
    # path relative to where it lived when the run started)
    m_name, m_raw, m_data = mission_att
    with tempfile.TemporaryDirectory(prefix="asvops-replay-") as tmp:
        p_path = Path(tmp) / Path(prof_name).name
        p_path.write_bytes(raw)
        m_data = dict(m_data, profile=str(p_path))
        try:
            mission = parse_mission(m_data, m_name)
        except ConfigError as exc:
            raise ConfigError(f"{m_name} (attached to {recording.path})", exc.key, exc.problem) from None
    mission = replace(mission, profile_path=Path(prof.source))

    method_used = method or str(plan.get("method") or "feasible")
    if method is not None and method != plan.get("method"):
        overrides.append(f"planner {method}")
    meta = recording.metadata
    recorded_alloc = "active_set"
    # thrusters left out from the start (numbered from 1, as people and --disable number them)
    first_dead = plan.get("disabled_thrusters")
    recorded_dead = tuple(str(i + 1) for i in first_dead if type(i) is int) if isinstance(first_dead, list) else ()
    if meta.get("mode") == "rerun":
        # a rerun recording says which allocator and dead thrusters produced it: rerunning it reruns that
        recorded_alloc = meta.get("allocator") or recorded_alloc
        recorded_dead += tuple(x for x in meta.get("disabled_thrusters", "").split(",") if x)
    alloc = allocator or recorded_alloc
    if alloc not in ALLOCATOR_METHODS:
        raise AsvopsError(f"--allocator {alloc}: expected one of {', '.join(ALLOCATOR_METHODS)}")
    if alloc != recorded_alloc:
        overrides.append(f"allocator {alloc}")

    disabled = tuple(sorted({_thruster_index(prof, d) for d in (disable or recorded_dead)}))
    recorded_disabled = tuple(sorted({_thruster_index(prof, d) for d in recorded_dead}))
    tau_max = None
    if disabled:
        names = ", ".join(prof.thrusters[i].name for i in disabled)
        tau_max = reduced_tau_max(prof, disabled)
        if not positively_spans(prof.B, tau_max):
            left = ", ".join(t.name for i, t in enumerate(prof.thrusters) if i not in disabled) or "none"
            raise AsvopsError(f"with thruster(s) {names} disabled the rest ({left}) do not positively span R³ "
                              "(Assumption 4): some net force or moment could not be produced, so the mission "
                              "cannot be re-planned or allocated")
    if disabled != recorded_disabled:
        names = ", ".join(prof.thrusters[i].name for i in disabled) or "none"
        overrides.append(f"disabled thruster(s) {names}")

    lat, lon = plan.get("origin_lat"), plan.get("origin_lon")
    if lat is None or lon is None:
        frame = mission.frame()
    else:
        frame = LocalFrame(lat, lon, mission.north, mission.declination_deg)
    start = plan.get("start_pose")
    t_start = plan.get("t_start")
    if not (isinstance(start, list) and len(start) == 3 and all(isinstance(x, (int, float)) for x in start)
            and isinstance(t_start, (int, float))):
        raise RecordingError(f"{recording.path}: the /run/plan message lacks t_start or a start_pose of three numbers")
    start_pose = np.array(start, dtype=np.float64)
    # as MissionRun._loop: plan from the measured pose, build the step parameters, then set t_start
    waypoints = mission.waypoints_ned(frame)
    holds = plan.get("holds_s")
    if not (isinstance(holds, list) and len(holds) == len(mission.waypoints)
            and all(isinstance(h, (int, float)) for h in holds)):
        holds = [w.hold_s for w in mission.waypoints]
    reference = plan_mission(prof, waypoints, [float(h) for h in holds], start_pose, method_used, tau_max=tau_max)
    params = step_params(prof, mission, reference, 0.0, allocator=make_allocator(prof, alloc, tau_max=tau_max))
    params = replace(params, t_start=float(t_start))
    wiring = recording.metadata.get("wiring") or prof.devices.motors
    recorded_rate = _recorded_rate(recording)
    if not recorded_rate > 0:
        recorded_rate = prof.rate_hz
    recorded_n = None
    for _, _, msg in recording.messages([T.MOTORS_COMMAND]):
        if isinstance(msg.get("commands"), list):
            recorded_n = len(msg["commands"])
            wiring = msg.get("wiring") or wiring
        break
    return Setup(profile=prof, mission=mission, params=params, d_hat0=np.minimum(prof.drag, prof.drag_bound),
                 maps=thrust_maps(prof.thrusters), wiring=str(wiring), plan=dict(plan), start_pose=start_pose,
                 frame=frame, allocator_method=alloc, disabled=disabled, overrides=tuple(overrides),
                 profile_file=(Path(prof_name).name, bytes(raw)), mission_file=(m_name, bytes(m_raw)),
                 recorded_thrusters=recorded_n, recorded_rate_hz=recorded_rate, waypoints_ned=waypoints,
                 method=method_used)


# ------------------------------------------------------------------------------------------------------- rerun

@dataclass(frozen=True, slots=True, eq=False)
class RerunTick:
    """One tick of a rerun: what was recorded, the step's new output, the thrust sent (zeros on abort) and the
    command integers, and how long the step took (s)."""

    recorded: RecordedTick
    out: StepOutput
    tau: np.ndarray
    commands: np.ndarray
    step_s: float
    params: StepParams  # what the step ran with (a re-plan changes them)


def rerun(setup: Setup, ticks: Iterable[RecordedTick], *, batch: int = 256) -> Iterator[RerunTick]:
    """Feed each recorded tick's inputs through the step at its recorded tick time, in order, from the state
    before the first tick; yield a :class:`RerunTick` per tick. A re-plan recorded before a tick is made again
    before it (:meth:`Setup.replanned`). Like the loop, it stops after a tick that aborts or that finds the
    mission done. Ticks are stepped ``batch`` at a time (their commands are then
    computed together), but each is yielded in order with nothing skipped.

    Raises:
        InputError: a tick without decoded inputs.
    """
    params = setup.params
    state = setup.initial_state()
    zero = np.zeros(params.allocator.n)
    pending: list[tuple[RecordedTick, StepOutput, np.ndarray, float]] = []
    perf = time.perf_counter
    for rt in ticks:
        if rt.inputs is None:
            raise InputError("rerun: a tick without decoded inputs (read it with read_ticks(decode_inputs=True))")
        for plan in rt.plans:
            if plan.get("reason", "start") != "start":  # the first plan is the set-up's own
                params, state = setup.replanned(params, state, plan)
        t0 = perf()
        state, out = step(params, state, rt.inputs, rt.t)
        dt = perf() - t0
        pending.append((rt, out, out.tau if out.abort is None else zero, dt, params))
        stop = out.abort is not None or out.phase.kind == "done"
        if stop or len(pending) >= batch:
            yield from _with_commands(setup, pending)
            pending = []
        if stop:
            return
    yield from _with_commands(setup, pending)


def _with_commands(setup: Setup, pending: list) -> Iterator[RerunTick]:
    if not pending:
        return
    cmds = setup.commands(np.array([p[2] for p in pending]))
    for (rt, out, tau, dt, params), c in zip(pending, cmds):
        yield RerunTick(rt, out, tau, c, dt, params)


def _max_abs_diff(a: Sequence, b: Sequence) -> float:
    """max |a_i − b_i| over paired entries; a None (non-finite in the JSON) against a number, or anything that
    is not a number, counts as inf."""
    worst = 0.0
    for x, y in zip(a, b):
        if x is None or y is None:
            if x is None and y is None:
                continue
            return math.inf
        try:
            d = abs(x - y)
        except TypeError:
            return math.inf
        if d > worst or d != d:
            worst = d if d == d else math.inf
    return worst


@dataclass(frozen=True)
class RerunReport:
    """The comparison of a rerun with its recording (see :meth:`RerunComparison.result`)."""

    ticks: int  # ticks rerun
    recorded_ticks: int  # ticks in the recording (the rerun stops early when it aborts or finishes)
    overrides: tuple[str, ...]
    exact: bool
    max_command_deviation: int | None
    max_tau_deviation: float | None  # N
    max_tau_net_deviation: float | None  # N, N·m
    commands_compared: int
    commands_changed: int  # ticks where some command integer differs
    first_change_t_s: float | None  # mission time of the first differing command
    largest_change: dict | None  # t_s, thruster, recorded, rerun
    tau_net_presence_mismatch: int  # ticks where only one side had a control output
    ended: str
    recorded: dict
    rerun: dict
    out: str | None = None

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["overrides"] = list(self.overrides)
        for k in ("max_tau_deviation", "max_tau_net_deviation"):
            if d[k] is not None and not math.isfinite(d[k]):
                d[k] = None  # JSON has no infinity; tau_net_presence_mismatch / exact tell the story
        d["note"] = NOT_SIMULATED
        return d

    @property
    def commands_changed_text(self) -> str:
        """One line for people on whether and how much the thruster commands changed."""
        if self.max_command_deviation is None:
            return "commands not compared (the thruster count differs from the recording's)"
        if self.commands_changed == 0:
            return f"commands unchanged: all {self.commands_compared} ticks identical"
        lc = self.largest_change or {}
        return (f"commands CHANGED on {self.commands_changed} of {self.commands_compared} ticks "
                f"(first at t = {self.first_change_t_s:.1f} s); largest change {self.max_command_deviation} "
                f"(thruster {lc.get('thruster')} at t = {lc.get('t_s', math.nan):.1f} s: {lc.get('recorded')} → "
                f"{lc.get('rerun')}); τ by up to {self.max_tau_deviation:.3g} N")


class RerunComparison:
    """Compares each :class:`RerunTick` with its recording: thruster commands (integers), τ (N), τ_net; and
    accumulates both sides' tracking, saturation, allocation-time and hold statistics."""

    def __init__(self, setup: Setup) -> None:
        self.setup = setup
        self.t_start = float(setup.params.t_start)
        rate = setup.recorded_rate_hz
        self.rec = Side(_final_ticks(rate))
        self.new = Side(_final_ticks(rate))
        self.n = setup.params.allocator.n
        self.comparable = setup.recorded_thrusters in (None, self.n)
        self.max_cmd = 0
        self.max_tau = 0.0
        self.max_net = 0.0
        self.compared = self.changed = self.net_mismatch = 0
        self.first_change: float | None = None
        self.largest: dict | None = None
        self.ticks = 0
        self.last_t_s = 0.0
        self.ended = "all recorded ticks rerun"

    def add(self, rt: RerunTick) -> None:
        r = rt.recorded
        out = rt.out
        self.ticks += 1
        self.rec.add(r.estimate, r.reference, r.held, r.saturated, r.solve_time_s)
        a = out.allocation
        self.new.add(None if out.estimate is None else out.estimate.p, out.reference.p_d, out.hold is not None,
                     None if a is None else a.saturated.any(), None if a is None else a.solve_time_s)
        if r.tau_n is not None and len(r.tau_n) == self.n:
            d = _max_abs_diff(r.tau_n, rt.tau.tolist())
            if d > self.max_tau:
                self.max_tau = d
        if r.commands is not None and self.comparable and len(r.commands) == self.n:
            self.compared += 1
            new = rt.commands.tolist()
            worst, at = 0, -1
            for i, (x, y) in enumerate(zip(r.commands, new)):
                d = abs(x - y) if type(x) is int else 1 << 30  # not an integer: as different as can be
                if d > worst:
                    worst, at = d, i
            if worst:
                self.changed += 1
                t_s = r.t - self.t_start
                if self.first_change is None:
                    self.first_change = t_s
                if worst > self.max_cmd:
                    self.max_cmd = worst
                    self.largest = {"t_s": t_s, "thruster": self.setup.profile.thrusters[at].name,
                                    "recorded": r.commands[at], "rerun": new[at]}
        control = out.control
        if (r.tau_net is None) != (control is None):
            # the command is the tick's last message but one: without it the file ended inside the tick, and a
            # missing /control/tracking says nothing
            if r.tau_n is not None:
                self.net_mismatch += 1
        elif control is not None:
            d = _max_abs_diff(r.tau_net, control.tau_net.tolist())
            if d > self.max_net:
                self.max_net = d
        self.last_t_s = r.t - self.t_start
        if out.abort is not None:
            self.ended = f"the rerun aborts at t = {r.t - self.t_start:.1f} s: {out.abort}"
        elif out.phase.kind == "done":
            self.ended = f"the rerun's mission is done at t = {r.t - self.t_start:.1f} s"

    def result(self, recorded_ticks: int | None = None, out: str | None = None) -> RerunReport:
        recorded_ticks = self.ticks if recorded_ticks is None else recorded_ticks
        ended = self.ended
        if self.ticks < recorded_ticks and "aborts" not in ended and "done" not in ended:
            ended = f"stopped after {self.ticks} of {recorded_ticks} ticks"
        elif self.ticks == recorded_ticks and "done" in ended:
            ended = "all recorded ticks rerun (the mission ends on the last)"
        elif self.ticks and "aborts" not in ended:
            planned = self.setup.params.reference.duration
            if planned > self.last_t_s:
                ended = (f"all recorded ticks rerun; the recording ends at t = {self.last_t_s:.1f} s, before the "
                         f"rerun's plan ({planned:.1f} s) is done")
        cmd = self.max_cmd if self.comparable and self.compared else (0 if self.comparable else None)
        exact = (self.comparable and self.max_cmd == 0 and self.max_tau == 0.0 and self.max_net == 0.0
                 and self.net_mismatch == 0 and self.ticks == recorded_ticks)
        return RerunReport(ticks=self.ticks, recorded_ticks=recorded_ticks, overrides=self.setup.overrides,
                           exact=exact, max_command_deviation=cmd,
                           max_tau_deviation=self.max_tau if self.comparable else None,
                           max_tau_net_deviation=self.max_net, commands_compared=self.compared,
                           commands_changed=self.changed, first_change_t_s=self.first_change,
                           largest_change=self.largest, tau_net_presence_mismatch=self.net_mismatch, ended=ended,
                           recorded=self.rec.result(), rerun=self.new.result(), out=out)


# ------------------------------------------------------------------------------------------- the rerun recording

class RerunWriter:
    """Writes a rerun as a recording of its own (the loop's topics and builders, asvops.runtime.records), so
    the counterfactual opens in any MCAP tool next to the original. The measurements are copied as recorded
    (:meth:`copy`); each tick's messages come from the rerun's step output (:meth:`tick`).

    The recorder never blocks and drops what its queue cannot hold, so :meth:`tick` waits while the queue is
    more than half full: a rerun produces messages far faster than a loop does.
    """

    def __init__(self, path: str | Path | IO[bytes], setup: Setup, recording: Recording, *,
                 queue_size: int = 20_000) -> None:
        from asvops.recording.writer import Recorder

        meta = {k: v for k, v in recording.metadata.items() if isinstance(v, str)}
        meta["recorded_with"] = meta.get("asvops_version", "?")
        meta.update({"asvops_version": __version__, "mode": "rerun", "rerun_of": str(recording.path),
                     "overrides": "; ".join(setup.overrides), "profile": setup.profile.name,
                     "allocator": setup.allocator_method, "wiring": setup.wiring,
                     "disabled_thrusters": ",".join(str(i + 1) for i in setup.disabled)})
        atts = [(setup.profile_file[0], setup.profile_file[1], "application/toml"),
                (setup.mission_file[0], setup.mission_file[1], "application/toml")]
        self.setup = setup
        self.source = str(recording.path)
        self._limit = queue_size // 2
        # a path is created (never overwritten); a stream (e.g. from open_in_log_dir) is owned from now on
        self._rec = Recorder(path, metadata=meta, attachments=atts, queue_size=queue_size, fsync=False,
                             flush_interval_s=5.0)
        self.path = self._rec.path
        self._count = 0
        self._wrote_plan = False
        self._last_ns = 0

    def _put(self, topic: str, log_ns: int, msg: dict) -> None:
        rec = self._rec
        while rec.queued > self._limit and not rec.failed:
            time.sleep(0.001)
        rec.write(topic, log_ns, msg)

    def copy(self, topic: str, log_ns: int, msg: dict) -> None:
        """A recorded message, unchanged (measurements: the rerun saw the same)."""
        if topic in PASSTHROUGH_TOPICS:
            self._put(topic, log_ns, msg)

    def tick(self, rt: RerunTick) -> None:
        r = rt.recorded
        s = self.setup
        f = s.frame
        if not self._wrote_plan:
            self._wrote_plan = True
            self._put(T.RUN_PLAN, r.log_ns, records.plan(
                s.params.t_start, s.start_pose.tolist(), s.method, f.lat0, f.lon0, f.north, f.declination_deg,
                s.params.reference.duration, holds_s=s.plan.get("holds_s") or [w.hold_s for w in s.mission.waypoints],
                disabled_thrusters=s.disabled, time_limit_s=s.params.time_limit_s))
            how = "; ".join(s.overrides) if s.overrides else "the recorded set-up"
            text = f"rerun of {self.source} with {how} (measurements as recorded: the vessel is not simulated)"
            self._put(T.EVENTS, r.log_ns, records.event(r.log_ns, "info", text))
        for plan in r.plans:  # a re-plan, as the rerun made it
            if plan.get("reason", "start") != "start":
                p = rt.params
                lost = sorted({int(i) for i in plan.get("disabled_thrusters") or ()} | set(s.disabled))
                self._put(T.RUN_PLAN, r.log_ns, records.plan(
                    p.t_start, plan["start_pose"], s.method, f.lat0, f.lon0, f.north, f.declination_deg,
                    p.reference.duration, first_waypoint=int(plan.get("first_waypoint") or 0),
                    holds_s=plan["holds_s"], disabled_thrusters=lost, time_limit_s=p.time_limit_s,
                    reason=str(plan.get("reason"))))
        self._last_ns = r.log_ns
        seq = r.sequence if r.sequence is not None else self._count
        for topic, msg in records.tick_messages(seq, r.t, r.log_ns, r.t, r.inputs, rt.out, rt.tau, rt.commands,
                                                s.wiring, rt.step_s, math.nan, False):
            self._put(topic, r.log_ns, msg)
        for level, text in rt.out.events:
            self._put(T.EVENTS, r.log_ns, records.event(r.log_ns, level, text))
        self._count += 1

    def close(self, report: RerunReport) -> None:
        """Finish the file with a run summary holding the comparison."""
        summary = T.run_summary(None, report.ended, None, {"cycles": report.ticks,
                                                           "commands_changed": report.commands_changed})
        summary["comparison"] = report.to_dict()
        self._rec.close(summary, log_time_ns=self._last_ns or None)  # on the recording's time line
        if self._rec.failed:
            raise RecordingError(f"writing the rerun to {self.path} failed: {self._rec.error}")


def rerun_recording(recording: Recording, setup: Setup, *, stats: LogStats | None = None,
                    out: str | Path | IO[bytes] | None = None,
                    on_progress: Callable[[int, int], None] | None = None) -> RerunReport:
    """Read, rerun and compare a whole recording in one pass (the ``replay log --rerun`` command).

    ``stats`` (optional) is fed on the way (its observer and every recorded tick, including those after the
    rerun stopped), so the log summary costs no second pass; ``out`` (a new file's path, or an open binary
    stream) writes the rerun as a recording of its own (:class:`RerunWriter`)."""
    writer = RerunWriter(out, setup, recording) if out is not None else None
    counted = [0]

    def observe(topic: str, log_ns: int, msg: dict) -> None:
        if stats is not None:
            stats.observe(topic, log_ns, msg)
        if writer is not None:
            writer.copy(topic, log_ns, msg)

    def counting(ticks: Iterable[RecordedTick]) -> Iterator[RecordedTick]:
        for tk in ticks:
            counted[0] += 1
            if stats is not None:
                stats.add_tick(tk)
            yield tk

    extra = PASSTHROUGH_TOPICS if writer is not None else ()
    ticks = counting(read_ticks(recording, observe=observe, extra_topics=extra, on_progress=on_progress))
    cmp = RerunComparison(setup)
    try:
        for rt in rerun(setup, ticks):
            cmp.add(rt)
            if writer is not None:
                writer.tick(rt)
        # the rerun stops where the loop would have; the rest of the file is still read for the summary
        for _ in ticks:
            pass
    except BaseException:
        if writer is not None:  # keep what was rerun; the original error is the one to report
            try:
                writer.close(cmp.result(counted[0]))
            except RecordingError:
                pass
        raise
    report = cmp.result(counted[0], str(writer.path) if writer is not None else None)
    if writer is not None:
        writer.close(report)
    return report


# --------------------------------------------------------------------------------------------------- benchmark

def _benchmark_mission(duration_s: float) -> str:
    """A tank mission (usna-tank) that lasts at least ``duration_s``: the corners of a 3 m square, each held
    90 s (station keeping, as a survey would), over and over."""
    corners = [(2.0, 1.0, 0.0), (5.0, 1.0, 90.0), (5.0, 4.0, 180.0), (2.0, 4.0, 270.0)]
    count = max(4, int(math.ceil(duration_s / 100.0)) + 2)  # a leg plus its hold takes more than 100 s
    lines = ['name = "bench-square"', 'description = "replay benchmark: a square, over and over"',
             'profile = "usna-tank"', "", "[frame]", 'north = "true"', "origin = { lat = 38.9834, lon = -76.4842 }",
             "", "[limits]", f"time_limit_s = {duration_s + 3600.0!r}", "geofence_radius_m = 20.0", "",
             "[start]", "north_m = 2.0", "east_m = 1.0", "heading_deg = 0.0"]
    for k in range(count):
        n, e, h = corners[(k + 1) % 4]
        lines += ["", "[[waypoints]]", f"north_m = {n!r}", f"east_m = {e!r}", f"heading_deg = {h!r}",
                  "hold_s = 90.0"]
    return "\n".join(lines) + "\n"


def _nmea_angle(deg: float, width: int) -> str:
    """Degrees as NMEA (d)ddmm.mmmmm."""
    a = abs(deg)
    d = int(a)
    return f"{d:0{width}d}{(a - d) * 60.0:08.5f}"


def write_synthetic_recording(path: str | Path, duration_s: float = 3600.0, *, seed: int = 0) -> int:
    """Write a synthetic run of ``duration_s`` at the tank profile's 10 Hz to the new file ``path``, recorded as
    the loop records one, and return its number of ticks.

    The tank vessel (asvops.core.plant, thruster lag 0.1 s) runs a square mission (:func:`_benchmark_mission`)
    under the loop's own step; every tick a GPS fix (2 cm noise) and a heading (0.5°) arrive. In the file: the
    raw bytes of the GPS, compass and three AX3500 ports, the decoded fixes and headings, every tick's messages
    (asvops.runtime.records.tick_messages), the plan, the profile and mission attached, the metadata and a
    summary: about 17 messages a tick (a mock run records about 24, mostly more raw-byte chunks).
    """
    from mcap.writer import CompressionType, Writer

    from asvops.profiles import PROFILES_DIR

    text = _benchmark_mission(duration_s)
    prof_path = PROFILES_DIR / "usna-tank.toml"
    prof = load_profile(prof_path)
    with tempfile.TemporaryDirectory(prefix="asvops-bench-") as tmp:
        mpath = Path(tmp) / "bench-square.toml"
        mpath.write_text(text)
        mission = parse_mission(tomllib.loads(text), str(mpath))
    frame = mission.frame()
    meta = {"mission": mission.name, "profile": prof.name, "origin": f"{frame.lat0!r},{frame.lon0!r}",
            "mode": "synthetic", "speed": "1.0", "wiring": "roboteq", "rate_hz": repr(prof.rate_hz)}
    atts = [(prof_path.name, prof_path.read_bytes(), "application/toml"),
            ("bench-square.toml", text.encode(), "application/toml")]
    # written in this thread with the mcap writer (the recorder's schemas, channels and compact JSON): the
    # recorder's own thread would only add queue contention to a file made for timing something else
    try:
        f = open(path, "xb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot be created: {exc.strerror or exc}") from None
    with f:
        writer = Writer(f, chunk_size=512 * 1024, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"asvops {__version__} (synthetic recording)")
        writer.add_metadata(T.METADATA_NAME, meta)
        for name, data, media in atts:
            writer.add_attachment(create_time=_EPOCH_NS, log_time=_EPOCH_NS, name=name, media_type=media, data=data)
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}

        def put(topic: str, t: float, msg: dict) -> None:
            cid = channels.get(topic)
            if cid is None:
                name = T.schema_for_topic(topic)
                if name not in schemas:
                    schemas[name] = writer.register_schema(name, T.SCHEMA_ENCODING, T.schema_bytes(name))
                cid = channels[topic] = writer.register_channel(topic, T.MESSAGE_ENCODING, schemas[name])
            ns = _EPOCH_NS + int(round(t * 1e9))
            writer.add_message(cid, log_time=ns, data=json.dumps(msg, separators=(",", ":")).encode(),
                               publish_time=ns)

        n = _synthetic_ticks(put, duration_s, prof, mission, frame, seed)
        writer.finish()
    return n


_EPOCH_NS = 1_800_000_000_000_000_000  # the synthetic recording's log times: 2027-01-15


def _synthetic_ticks(put: Callable[[str, float, dict], None], duration_s: float, prof: Profile, mission: Mission,
                     frame: LocalFrame, seed: int) -> int:
    """The closed loop of :func:`write_synthetic_recording`, handing every message to ``put(topic, t, msg)``."""
    from asvops.core.plant import PlantParams
    from asvops.core.plant import initial_state as plant_state
    from asvops.core.plant import step as plant_step
    from asvops.devices.nmea import frame as nmea_frame

    start = np.array([mission.start[0], mission.start[1], math.radians(mission.start[2])])
    reference = plan_mission(prof, mission.waypoints_ned(frame), [w.hold_s for w in mission.waypoints], start)
    period = 1.0 / prof.rate_hz
    t_start = 5.0
    params = replace(step_params(prof, mission, reference, 0.0), t_start=t_start)
    state = initial_step_state(params, np.minimum(prof.drag, prof.drag_bound))
    plant = PlantParams(prof.body, prof.drag, prof.B, prof.tau_max, lag_s=0.1)
    truth = plant_state(plant, tuple(start))
    maps = thrust_maps(prof.thrusters)
    wiring = [(t.controller, t.channel) for t in prof.thrusters]
    rng = np.random.default_rng(seed)
    epoch = _EPOCH_NS
    put(T.RUN_PLAN, t_start, records.plan(t_start, start.tolist(), "feasible", frame.lat0, frame.lon0, frame.north,
                                          frame.declination_deg, reference.duration))
    n = int(round(duration_s * prof.rate_hz))
    sigma = math.radians(0.5)
    batch: list = []
    for k in range(n):
        tick = t_start + k * period
        t_fix, t_hdg = tick - 0.01, tick - 0.005
        north = float(truth.p[0] + rng.normal(0, 0.02))
        east = float(truth.p[1] + rng.normal(0, 0.02))
        lat, lon = (float(x) for x in frame.to_latlon(north, east))
        psi = wrap_angle(float(truth.p[2] + rng.normal(0, sigma)))
        deg = math.degrees(psi) % 360.0
        secs = 3600.0 + tick
        gga = nmea_frame(f"GPGGA,{int(secs // 3600):02d}{int(secs % 3600 // 60):02d}{secs % 60:05.2f},"
                         f"{_nmea_angle(lat, 2)},{'N' if lat >= 0 else 'S'},{_nmea_angle(lon, 3)},"
                         f"{'E' if lon >= 0 else 'W'},4,12,0.8,0.5,M,-33.0,M,,")
        hdt = nmea_frame(f"HCHDT,{deg:.1f},T")
        sensors = [(T.raw_topic("gps", "rx"), t_fix, T.raw_bytes("gps", "rx", t_fix, gga)),
                   (T.GPS_FIX_DETAIL, t_fix, T.gps_fix(t_fix, lat, lon, 0.5, quality=4, satellites=12, hdop=0.8)),
                   (T.GPS_FIX, t_fix, T.location_fix(epoch + int(round(t_fix * 1e9)), lat, lon, 0.5, 0.024, 0.024,
                                                     0.048, covariance_type=1)),
                   (T.raw_topic("compass", "rx"), t_hdg, T.raw_bytes("compass", "rx", t_hdg, hdt)),
                   (T.COMPASS_HEADING, t_hdg, T.heading(t_hdg, deg, "true", psi))]
        inputs = Inputs((Fix(t_fix, north, east, 4, 12, 0.8),), (HeadingFix(t_hdg, psi),))
        state, out = step(params, state, inputs, tick)
        batch.append((k, tick, inputs, out, sensors))
        truth = plant_step(plant, truth, out.tau, period)
        last = out.abort is not None or out.phase.kind == "done" or k == n - 1
        if len(batch) == 256 or last:  # the commands of 256 ticks at once; the file stays in time order
            taus = np.array([b[3].tau for b in batch])
            cmds = np.column_stack([m.counts_for(taus[:, i]) for i, m in enumerate(maps)])
            for (kk, tk, inp, o, sens), c in zip(batch, cmds):
                for topic, t, msg in sens:
                    put(topic, t, msg)
                for topic, msg in records.tick_messages(kk, tk, epoch + int(round(tk * 1e9)), tk, inp, o, o.tau, c,
                                                        "roboteq", 0.0, 0.0, False):
                    put(topic, tk, msg)
                for ctl in range(3):  # what the AX3500 writers send
                    data = b"".join(f"!{ch}{int(v):02X}\r".encode() for (cc, ch), v in zip(wiring, c) if cc == ctl)
                    put(T.raw_topic(f"roboteq{ctl}", "tx"), tk, T.raw_bytes(f"roboteq{ctl}", "tx", tk, data))
            batch = []
        if out.abort is not None or out.phase.kind == "done":
            n = k + 1
            break
    put(T.RUN_SUMMARY, t_start + n * period, T.run_summary(n * period, "synthetic run complete", 0, {"cycles": n}))
    return n


def benchmark_rerun(duration_s: float = 3600.0, *, seed: int = 0, workdir: str | Path | None = None) -> dict:
    """Time ``replay log --rerun`` (open, read, rerun, compare, summarise; no output file) on a synthetic
    recording of ``duration_s`` at 10 Hz (36,000 ticks for an hour; see :func:`write_synthetic_recording`).

    Returns ``ticks``, ``duration_s`` (recorded time), ``wall_s`` and ``cpu_s`` (the rerun; CPU time is what a
    busy machine does not inflate), ``ticks_per_s``, ``x_real_time`` (recorded time / wall time) and
    ``x_real_time_cpu``, ``target_x_real_time`` (300) and ``meets_target`` (on wall time),
    ``prepare_s`` (writing the recording, not timed), ``file_bytes``, and the check that the rerun reproduced
    the recording: ``max_command_deviation``, ``max_tau_net_deviation``, ``exact``.
    """
    from asvops.recording.reader import open_recording

    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise InputError(f"duration_s: expected a positive number of seconds, got {duration_s!r}")
    with tempfile.TemporaryDirectory(prefix="asvops-bench-", dir=workdir) as tmp:
        path = Path(tmp) / "bench.mcap"
        t0 = time.perf_counter()
        n = write_synthetic_recording(path, duration_s, seed=seed)
        prepare = time.perf_counter() - t0
        size = path.stat().st_size
        t0, c0 = time.perf_counter(), time.process_time()
        recording = open_recording(path)
        setup = load_setup(recording)
        stats = LogStats(recording)
        report = rerun_recording(recording, setup, stats=stats)
        stats.result()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    recorded_s = n / setup.profile.rate_hz
    return {"ticks": n, "duration_s": recorded_s, "wall_s": wall, "cpu_s": cpu, "ticks_per_s": n / wall,
            "x_real_time": recorded_s / wall, "x_real_time_cpu": recorded_s / cpu if cpu > 0 else math.inf,
            "target_x_real_time": 300.0, "meets_target": recorded_s / wall >= 300.0, "prepare_s": prepare,
            "file_bytes": size, "max_command_deviation": report.max_command_deviation,
            "max_tau_net_deviation": report.max_tau_net_deviation, "exact": report.exact}

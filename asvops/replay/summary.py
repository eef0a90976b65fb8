"""The summary of a recorded run (``replay log`` without ``--rerun``): :class:`Side` accumulates one side's
tracking error, saturation, holds and allocation times, :class:`LogStats` builds a :class:`LogSummary` while
:func:`~asvops.replay.ticks.read_ticks` reads, and :func:`summarise` does both in one pass."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from asvops.recording import topics as T
from asvops.recording.reader import Recording
from asvops.runtime.summary import tracking_errors
from asvops.replay.ticks import TICK_TOPICS, RecordedTick, _number_or_none, _three, read_ticks

_LEVELS = {v: k for k, v in T.LOG_LEVELS.items()}


# ---------------------------------------------------------------------------------------------------- statistics

def _pct(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def _rows(flat: list) -> np.ndarray:
    """(n, 3) float64 of rows of three entries laid end to end: numbers as they are, None and anything else
    NaN."""
    try:
        a = np.array(flat, dtype=np.float64)
    except (TypeError, ValueError):
        a = np.array([float(x) if _number_or_none(x) and x is not None else math.nan for x in flat])
    return a.reshape(-1, 3)


class Side:
    """Accumulates one side of a run (recorded, or rerun): tracking error estimate − reference (north m, east m,
    heading wrapped to (−π, π], reported in degrees), saturated and held ticks, allocation solve times. The
    errors are summarised as the loop's own summary does (:func:`asvops.runtime.summary.tracking_errors`).

    :meth:`add` only keeps what it is given (a long run's per-tick cost must stay small); :meth:`result` does
    the arithmetic."""

    def __init__(self, rate_hz: float = math.inf) -> None:
        self.rate_hz = rate_hz  # the ticks' rate, for the final error's window (inf: the last tick alone)
        # three entries a tick, end to end: numbers, which the collector need not follow, not a list each tick
        self.estimates: list = []
        self.references: list = []
        self.ticks = self.saturated = self.held = 0
        self.solve_times: list[float] = []

    def add(self, estimate: Sequence | None, reference: Sequence | None, held: bool, saturated: bool | None,
            solve_time_s: float | None) -> None:
        """One tick: ``estimate`` and ``reference`` (p and p_d) three entries each, or None."""
        self.ticks += 1
        if held:
            self.held += 1
        if saturated:
            self.saturated += 1
        if solve_time_s is not None:
            self.solve_times.append(solve_time_s)
        if estimate is not None and reference is not None:
            self.estimates.extend(estimate)
            self.references.extend(reference)

    def result(self) -> dict:
        """``max_abs_error``/``rms_error``/``final_abs_error`` ({north, east, heading}: m, m, degrees; None
        without an estimate), ``saturated_fraction``, ``hold_fraction``, ``held_ticks``, ``ticks`` and
        ``allocation_time_us`` ({median, p99, max})."""
        axes = ("north", "east", "heading")
        if self.estimates:
            # None (a non-finite number in the JSON) becomes NaN, and so does anything that is not a number
            tracked = tracking_errors(_rows(self.estimates) - _rows(self.references), self.rate_hz)
            max_err, rms, final = tracked.max_abs_error, tracked.rms_error, tracked.final_abs_error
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


def _recorded_rate(recording: Recording) -> float:
    return _float_or_nan(str(recording.metadata.get("rate_hz", "nan")))


class LogStats:
    """Builds a :class:`LogSummary`: pass :meth:`observe` as :func:`read_ticks`' observer and every tick to
    :meth:`add_tick` (both are cheap: a long file's summary costs little more than reading it)."""

    def __init__(self, recording: Recording) -> None:
        self.recording = recording
        self.side = Side(_recorded_rate(recording))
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
            code = summary.get("exit_code")
            outcome = summary.get("outcome") or {0: "completed", 1: "aborted", 3: "preflight_failed",
                                                  4: "out_of_tolerance"}.get(code, "stopped")  # older recordings
            end_info = {"reason": summary.get("reason"), "exit_code": code, "outcome": outcome}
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

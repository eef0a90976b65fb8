"""Rerunning recorded ticks through the step function (:func:`rerun`, one :class:`RerunTick` each) and
comparing them with the recording (:class:`RerunComparison`, which gives a :class:`RerunReport`)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from itertools import islice

import msgspec
import numpy as np

from asvops.errors import InputError
from asvops.replay.setup import Setup
from asvops.replay.summary import Side
from asvops.replay.ticks import RecordedTick
from asvops.runtime.step import StepOutput, StepParams, step

NOT_SIMULATED = ("The rerun feeds the recorded measurements to the estimator, so the vessel's response to the "
                 "new commands is NOT simulated: it compares commands, τ_net, saturation, allocation time and "
                 "holds along the motion that was recorded.")


# ------------------------------------------------------------------------------------------------------- rerun

class RerunTick(msgspec.Struct, frozen=True, eq=False, gc=False):  # one per tick: quick to build (asvops.runtime.step)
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
    mission done. Ticks are read and stepped ``batch`` at a time (their commands are then computed together),
    but each is yielded in order with nothing skipped: an error (a tick that does not read or step) comes after
    every tick before it.

    Raises:
        InputError: a tick without decoded inputs.
    """
    params = setup.params
    state = setup.initial_state()
    zero = np.zeros(params.allocator.n)
    pending: list[tuple[RecordedTick, StepOutput, np.ndarray, float]] = []
    perf = time.perf_counter
    try:
        for rt in _read_ahead(ticks, batch):
            if rt.inputs is None:
                raise InputError("rerun: a tick without decoded inputs (read it with read_ticks(decode_inputs=True))")
            for plan in rt.plans:
                if plan.get("reason", "start") != "start":  # the first plan is the set-up's own
                    params, state = setup.replanned(params, state, plan)
            t0 = perf()
            state, out = step(params, state, rt.inputs, rt.t)
            dt = perf() - t0
            pending.append((rt, out, out.tau if out.abort is None else zero, dt, params))
            # a --hold-at-end run went on keeping station after its mission was done (its plan is in the recording)
            stop = out.abort is not None or (out.phase.kind == "done" and not setup.hold_at_end)
            if stop or len(pending) >= batch:
                done, pending = pending, []
                yield from _with_commands(setup, done)
            if stop:
                return
    except Exception:
        yield from _with_commands(setup, pending)  # the ticks stepped before the error
        raise
    yield from _with_commands(setup, pending)


def _read_ahead(ticks: Iterable[RecordedTick], batch: int) -> Iterator[RecordedTick]:
    """``ticks``, read ``batch`` at a time: reading and stepping one after the other, not tick by tick, keeps
    each in the processor's caches. A reading error comes after the ticks read before it, as it would
    without the read-ahead (a rerun that meets a damaged tick keeps every tick before it)."""
    it = iter(ticks)
    while True:
        chunk: list[RecordedTick] = []
        try:
            chunk.extend(islice(it, batch))
        except Exception:
            yield from chunk
            raise
        if not chunk:
            return
        yield from chunk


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
        self.rec = Side(rate)
        self.new = Side(rate)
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
        self.new.add(None if out.estimate is None else out.estimate.p.tolist(), out.reference.p_d.tolist(),
                     out.hold is not None, None if a is None else a.saturated.any(),
                     None if a is None else a.solve_time_s)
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

"""Reading a recording's control cycles: :class:`RecordedTick` and :func:`read_ticks` (the reading of
:mod:`asvops.replay`), with the cheap shape checks the summary shares."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

import msgspec

from asvops.errors import InputError, RecordingError
from asvops.recording import topics as T
from asvops.recording.reader import Recording
from asvops.runtime.step import Fix, HeadingFix, Inputs

TICK_TOPICS = (T.LOOP_INPUTS, T.STATE_ESTIMATE, T.CONTROL_REFERENCE, T.CONTROL_TRACKING, T.ALLOCATION,
               T.MOTORS_COMMAND)
CONTEXT_TOPICS = (T.RUN_PLAN, T.EVENTS, T.GPS_FIX_DETAIL)
_PROGRESS_EVERY = 2048  # messages between progress callbacks


# What read_ticks reads of each tick topic but /loop/inputs: the fields it uses, each as the JSON has it (None
# when missing); the rest of these large messages (covariances, per-thruster objects) is skipped unbuilt.
class _Estimate(msgspec.Struct, gc=False):
    p: Any = None


class _Reference(msgspec.Struct, gc=False):
    p_d: Any = None


class _Tracking(msgspec.Struct, gc=False):
    t: Any = None
    tau_net: Any = None
    hold: Any = None


class _Allocation(msgspec.Struct, gc=False):
    t: Any = None
    saturated: Any = None
    solve_time_s: Any = None


class _Command(msgspec.Struct, gc=False):
    t: Any = None
    tau_N: Any = None
    commands: Any = None
    sequence: Any = None
    wiring: Any = None


_TICK_TYPES = {T.STATE_ESTIMATE: _Estimate, T.CONTROL_REFERENCE: _Reference, T.CONTROL_TRACKING: _Tracking,
               T.ALLOCATION: _Allocation, T.MOTORS_COMMAND: _Command}


# ------------------------------------------------------------------------------------------------------ reading

class RecordedTick(msgspec.Struct, frozen=True, eq=False, gc=False):  # one per tick: quick to build (asvops.runtime.step)
    """One control cycle as recorded. Lists are as the JSON had them (a list with a non-finite number is not
    recorded; older recordings hold None for it); any output may be None when the loop did not record it (no
    estimate yet, or the file ends inside the tick).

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
    manual = msg.get("manual")  # joystick: the operator's demand
    if manual is not None:
        if not (isinstance(manual, list) and len(manual) == 3
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in manual)):
            raise RecordingError(f"{where}: 'manual' is not three numbers: {manual!r}")
        manual = (float(manual[0]), float(manual[1]), float(manual[2]))
    return t, Inputs(tuple([Fix(*f) for f in fixes]), tuple([HeadingFix(*h) for h in headings]),
                     hold if isinstance(hold, str) else None, manual)


def _number_or_none(x: object) -> bool:
    return x is None or (isinstance(x, (int, float)) and not isinstance(x, bool))


def _three(v: object) -> list | None:
    """``v`` if it is a list of three entries, else None (what the entries are is checked where they are used:
    a per-number check here would cost more than the rest of the reading)."""
    return v if type(v) is list and len(v) == 3 else None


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
    for topic, log_ns, msg in recording.messages(wanted, types=_TICK_TYPES):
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
                t, inputs = T.step_inputs_time(msg), None
            cur = _Building(log_ns, t, inputs, tuple(plans)) if t is not None else None
            plans = []
            continue
        if cur is None or log_ns != cur.log_ns:
            continue
        # the shapes are checked (cheaply): a salvaged file is read as it is, and must not break the arithmetic
        if topic == EST:
            cur.estimate = _three(msg.p)
        elif topic == REF:
            cur.reference = _three(msg.p_d)
        elif msg.t != cur.t:  # the tracking, allocation and command of this tick carry its time
            continue
        elif topic == TRK:
            cur.tracked = True
            cur.tau_net = _three(msg.tau_net)
            hold = msg.hold
            cur.hold = hold if hold is None or isinstance(hold, str) else str(hold)
        elif topic == ALLOC:
            sat = msg.saturated
            cur.saturated = (True in sat) if isinstance(sat, list) else None
            st = msg.solve_time_s
            cur.solve_time_s = st if isinstance(st, (int, float)) and not isinstance(st, bool) else None
        else:  # CMD
            tau, cmd = msg.tau_N, msg.commands
            if type(tau) is list and type(cmd) is list and len(tau) == len(cmd):
                cur.tau_n, cur.commands = tau, cmd
            seq = msg.sequence
            cur.sequence = seq if type(seq) is int else None
            cur.wiring = msg.wiring if isinstance(msg.wiring, str) else None
    if cur is not None:
        yield cur.freeze()
    if on_progress is not None:
        on_progress(done, total)

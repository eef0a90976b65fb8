"""A rerun written as a recording of its own (:class:`RerunWriter`), and :func:`rerun_recording`, which reads,
reruns and compares a whole recording in one pass (``replay log --rerun``), writing the rerun if asked."""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO

from asvops import __version__
from asvops.errors import RecordingError
from asvops.recording import topics as T
from asvops.recording.reader import Recording
from asvops.replay.rerunning import RerunComparison, RerunReport, RerunTick, rerun
from asvops.replay.setup import Setup
from asvops.replay.summary import LogStats
from asvops.replay.ticks import RecordedTick, read_ticks
from asvops.runtime import records

PASSTHROUGH_TOPICS = (T.GPS_FIX, T.GPS_FIX_DETAIL, T.COMPASS_HEADING)  # copied as they are into a rerun file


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
        summary["comparison"] = T.without_nulls(report.to_dict())  # what is not known is left out
        self._rec.close(summary, log_time_ns=self._last_ns or None)  # on the recording's time line
        if self._rec.failed:
            raise RecordingError(f"writing the rerun to {self.path} failed: {self._rec.error}")


_YOUNG_THRESHOLD = 14_000  # new objects less freed ones between young collections during a rerun (default 700)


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
    # what is alive already (modules, compiled kernels, the set-up, the file's index, a caller's heap) outlives
    # the pass: out of the collector's sight, as in the loop, its full collections scan only the pass's objects.
    # And the young generation is collected at 14,000 objects more than at the last collection, not 700: the
    # rerun holds a batch of ticks alive (rerun's batch), and every young collection scanned it again (650
    # collections, 0.2 s of an hour at 10 Hz; now one or two)
    freeze = gc.isenabled() and gc.get_freeze_count() == 0
    threshold = gc.get_threshold()
    if freeze:
        gc.freeze()
        gc.set_threshold(max(threshold[0], _YOUNG_THRESHOLD), *threshold[1:])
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
    finally:
        if freeze:
            gc.unfreeze()
            gc.set_threshold(*threshold)
    report = cmp.result(counted[0], str(writer.path) if writer is not None else None)
    if writer is not None:
        writer.close(report)
    return report

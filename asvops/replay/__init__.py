"""Re-running recorded inputs through the step function, and summarising a recording (``asvops replay log``).

Everything here is pure over a :class:`~asvops.recording.reader.Recording` (opened with
:func:`~asvops.recording.reader.open_recording`, which salvages truncated files): nothing prints, nothing waits
on a clock; progress goes to an optional callback.

Reading. :func:`read_ticks` walks the recording once, in log-time order, and groups each control cycle's
messages into a :class:`RecordedTick`: the cycle's exact step inputs (``/loop/inputs``, decoded bit for bit by
:func:`~asvops.recording.topics.decode_step_inputs`) and what the loop recorded of its outputs (estimate,
reference, τ_net, allocation, thruster command). Every message it reads is also handed to an optional observer;
:class:`LogStats` is the one that builds the summary of a run (:class:`LogSummary`).

Rerunning. :func:`load_setup` rebuilds what the loop ran with, by the loop's own
:func:`~asvops.runtime.config.build_run`: the profile and mission from the recording's attachments, the frame,
start pose, planner and ``t_start`` from ``/run/plan``; a recorded re-plan goes through the loop's
:func:`~asvops.runtime.config.replan`. It also applies what-if overrides: another profile, ``--set`` keys in the profile's TOML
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

The package, one module per part: :mod:`~asvops.replay.ticks` (reading), :mod:`~asvops.replay.summary`
(statistics), :mod:`~asvops.replay.setup` (the set-up and its overrides), :mod:`~asvops.replay.rerunning` (the
rerun and its comparison) and :mod:`~asvops.replay.writer` (the rerun recording); their public names are
re-exported here. :func:`asvops.benchmarks.replay.benchmark_rerun` times ``replay log --rerun`` on a synthetic
one-hour 10 Hz recording.
"""

from __future__ import annotations

from asvops.replay.rerunning import NOT_SIMULATED, RerunComparison, RerunReport, RerunTick, rerun
from asvops.replay.setup import ALLOCATOR_METHODS, Setup, apply_settings, load_setup, toml_text
from asvops.replay.summary import LogStats, LogSummary, Side, summarise
from asvops.replay.ticks import RecordedTick, read_ticks
from asvops.replay.writer import RerunWriter, rerun_recording

__all__ = ["RecordedTick", "read_ticks", "LogStats", "LogSummary", "Side", "summarise", "Setup", "load_setup",
           "apply_settings", "toml_text", "RerunTick", "rerun", "RerunComparison", "RerunReport", "RerunWriter",
           "rerun_recording", "NOT_SIMULATED", "ALLOCATOR_METHODS"]

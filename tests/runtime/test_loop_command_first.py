"""The loop's path from a fix to the thrusters: a tick hands its command to the motor drivers before it builds the
records that only the recording needs (the receiver's epoch, the compass heading), and those records are all
there, at the tick that used them."""

from __future__ import annotations

import math
from pathlib import Path

from asvops.cli.run import MockProcess, MockVessel
from asvops.devices.roboteq import MotorBank
from asvops.profiles import load_mission
from asvops.runtime import records
from asvops.recording.writer import Recorder
from asvops.runtime.loop import MissionRun, Ports, RunConfig

TICKS = 40  # 4 s of mission at 10 Hz: GPS at 10 Hz, the compass at its own rate


def test_a_tick_commands_the_thrusters_before_it_records_its_inputs(tmp_path: Path, monkeypatch) -> None:
    # ("command", the loop's clock at the call) or (topic, log time), in the order they happened, both in ns
    order: list[tuple[str, int]] = []
    box: list[MissionRun] = []

    class SpyRecorder(Recorder):
        def write(self, topic, log_time_ns, message, publish_time_ns=None):
            order.append((topic, log_time_ns))
            return super().write(topic, log_time_ns, message, publish_time_ns)

    command = MotorBank.command

    def spy_command(self, thrust_n):
        run = box[0]
        order.append(("command", run._ns(run.clock.now())))
        if sum(1 for what, _ in order if what == "command") == TICKS:
            run.request_stop("test over", 0)
        return command(self, thrust_n)

    monkeypatch.setattr(MotorBank, "command", spy_command)
    mission = load_mission("tank-setpoint")
    profile = mission.profile()
    vessel = MockVessel(MockProcess(str(profile.source), str(mission.source), math.inf, "roboteq", []))
    try:
        paths = vessel.ports()
        run = MissionRun(RunConfig(mission=mission, profile=profile, ports=Ports.from_mock(vessel.stable(paths)),
                                   log_path=tmp_path / "run.mcap", mock=True, speed=math.inf,
                                   lockstep=vessel.clock(paths), recorder_factory=SpyRecorder))
        box.append(run)
        summary = run.execute()
    finally:
        vessel.close()
    assert summary.cycles >= TICKS - 1, summary
    inputs_recorded = {records.GPS_DETAIL, records.LOCATION_FIX, records.HEADING}
    seen, last_command_ns = set(), None
    for what, ns in order:
        if what == "command":
            last_command_ns = ns
        elif what in inputs_recorded and last_command_ns is not None:  # (the pre-flight's come before any)
            seen.add(what)
            # a tick starts at or after its tick time: a command from before it is the previous tick's
            assert last_command_ns >= ns, f"{what} at {ns} ns was recorded before its tick's command"
    assert seen == inputs_recorded, f"never recorded during the run: {inputs_recorded - seen}"

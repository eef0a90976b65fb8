"""``asvops run mission``: the main job. Pre-flight, the loop, a live dashboard, a summary, an MCAP recording."""

from __future__ import annotations

import json
import math
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from asvops.catalog import complete_mission, complete_profile
from asvops.cli import skip_teardown
from asvops.cli._console import Terminal, err, out, print_json, silence_broken_streams
from asvops.errors import AsvopsError

if TYPE_CHECKING:
    from rich.table import Table

    from asvops.runtime.loop import EXIT_SIGINT, EXIT_SIGTERM, MissionRun, Ports, RunConfig, RunSummary, Status

# The run loop (numba, scipy, mcap) is imported when a mission runs, not with this module, so that ``run --help``
# and completing a mission name start at once. Its names still become globals of this module (tests replace
# MissionRun here): _import_runtime() on first use, or as attributes from outside (PEP 562).
_RUNTIME = ("EXIT_SIGINT", "EXIT_SIGTERM", "MissionRun", "Ports", "RunConfig", "RunSummary", "Status")


def _import_runtime() -> None:
    from asvops.runtime import loop

    for name in _RUNTIME:
        globals().setdefault(name, getattr(loop, name))


def __getattr__(name: str):
    if name in _RUNTIME:
        _import_runtime()
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

app = typer.Typer(help="Run a mission on the vessel (or on the built-in mock vessel).", no_args_is_help=True)

DEFAULT_LOG_DIR = Path("logs")
MAX_PACE = math.inf  # --speed max (the very object: a typed "inf" is refused)


def _pace(text: str | float) -> float:
    if isinstance(text, (int, float)):  # the default
        return float(text)
    if text.strip().lower() == "max":
        return MAX_PACE
    try:
        return float(text)
    except ValueError:
        raise typer.BadParameter(f"expected a number or max, got {text!r}") from None


class MockProcess:
    """``python -m mock_devices`` in a child process, started before anything else of the run: its interpreter,
    imports and vessel (a second or so) then come up on the other core while this process loads the mission and
    the loop. It says when it serves over a pipe of its own (``--ready-fd``): one JSON line of its ports, or end of
    file if it exits first, so the wait for it wakes at once either way.

    ``lockstep``: the vessel keeps the virtual time of the run and the loop follows it over two more pipes
    (:mod:`asvops.runtime.lockstep`); it ends by itself when the loop closes them."""

    def __init__(self, profile: str | None, mission: str, speed: float, wiring: str | None, extra: list[str],
                 lockstep: bool = True) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="asvops-mock-"))
        self.lockstep = lockstep
        self.served = False  # its ports have been read
        self.failure: str | None = None
        cmd = [sys.executable, "-m", "mock_devices", "--mission", mission,
               "--speed", "max" if math.isinf(speed) else repr(speed), "--exit-with-parent", *extra]
        if profile is not None:  # else the mission's, which the vessel finds exactly as load_mission does here
            cmd += ["--profile", profile]
        if wiring:
            cmd += ["--wiring", wiring]
        # on the wall clock a port that closes comes back on a new pty, which the kernel may number anew: the loop
        # opens the vessel's stable links, which follow it (in lockstep the vessel says the new path itself)
        self.links = None if lockstep else self.dir / "dev"
        if self.links is not None:
            cmd += ["--link-dir", str(self.links)]
        ready_r, ready_w = os.pipe()
        cmd += ["--ready-fd", str(ready_w)]
        child = [ready_w]
        self._ready: int | None = ready_r
        self.fds: tuple[int, int] | None = None  # the loop's ends of the lockstep pipes, until clock() takes them
        if lockstep:
            to_vessel_r, to_vessel_w = os.pipe()
            to_loop_r, to_loop_w = os.pipe()
            cmd += ["--lockstep-fds", f"{to_vessel_r},{to_loop_w}"]
            child += [to_vessel_r, to_loop_w]
            self.fds = (to_loop_r, to_vessel_w)
        self.log = open(self.dir / "mock.log", "wb")
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self.log, stderr=subprocess.STDOUT,
                                         start_new_session=True, pass_fds=child)
        finally:
            for fd in child:  # the child's copies only: its end of file is then the vessel's own
                os.close(fd)

    def ready(self, timeout: float = 30.0) -> dict:
        """The ports the vessel serves (the ports file's JSON), as soon as it says so."""
        deadline = time.monotonic() + timeout
        line = bytearray()
        try:
            while not line.endswith(b"\n"):
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([self._ready], [], [], left)[0]:
                    raise AsvopsError(f"the mock vessel did not publish its ports within {timeout:g} s: "
                                      f"{self.tail()}")
                chunk = os.read(self._ready, 65536)
                if not chunk:  # it exited before it served: its log says why
                    try:
                        code = self.proc.wait(5)
                    except subprocess.TimeoutExpired:
                        code = None
                    raise AsvopsError(f"the mock vessel exited with code {code} before it served its ports: "
                                      f"{self.tail()}")
                line += chunk
        finally:
            os.close(self._ready)
            self._ready = None
        self.served = True
        return json.loads(line)

    def tail(self) -> str:
        try:
            return (self.dir / "mock.log").read_text(errors="replace")[-800:]
        except OSError:
            return ""

    def close(self) -> None:
        """End the vessel and remove its folder; :attr:`failure` then says why, if it ended on its own with an
        error. Safe to call twice."""
        for fd in (self._ready, *(self.fds or ())):
            if fd is not None:
                os.close(fd)
        self._ready = self.fds = None
        if self.log.closed:
            return
        told = False
        if self.proc.poll() is None:
            # in lockstep a vessel that serves has seen its channel close (here, or the clock's) and leaves by itself
            # within milliseconds; on the wall clock, or one still starting, only a signal ends it
            if not (self.lockstep and self.served):
                self.proc.terminate()
                told = True
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                told = True
                self.proc.wait()
        if self.proc.returncode != 0 and not told:
            self.failure = f"the mock vessel exited with code {self.proc.returncode}: {self.tail()}"
        self.log.close()
        shutil.rmtree(self.dir, ignore_errors=True)


class MockVessel:
    """The mock vessel a run drives: a started :class:`MockProcess`, taken on once the run's input is checked.
    Its ports, the stable links that follow them (wall clock), the lockstep clock over its pipes."""

    def __init__(self, process: MockProcess) -> None:
        self.process = process

    def ports(self, timeout: float = 30.0) -> dict:
        return self.process.ready(timeout)

    def clock(self, paths: dict):
        """The lockstep clock over this vessel's pipes, its ports bound to ``paths`` (the ports file)."""
        from asvops.runtime.lockstep import LockstepClock, MockLink

        devices = list(paths.get("devices") or [])
        index = {}
        for i, name in enumerate(devices):
            if name.startswith("roboteq"):
                index[paths["roboteq"][int(name[7:])]] = i
            else:
                index[paths[name]] = i
        clock = LockstepClock(MockLink(*self.process.fds, devices, pid=self.process.proc.pid))
        self.process.fds = None
        clock.bind_paths(index)
        return clock

    def stable(self, paths: dict) -> dict:
        """The ports file's ``paths`` with each device's stable link in place of its pty (wall clock only)."""
        links = self.process.links
        if links is None:
            return paths
        out = dict(paths)
        for name in ("gps", "compass", "rabbit"):
            if name in paths:
                out[name] = str(links / name)
        if "roboteq" in paths:
            out["roboteq"] = [str(links / f"roboteq{i}") for i in range(len(paths["roboteq"]))]
        return out

    def tail(self) -> str:
        return self.process.tail()

    def close(self) -> None:
        self.process.close()


def _mission_time(s: Status) -> str:
    return "pre-flight" if s.mission_t is None else f"t = {s.mission_t:7.1f} s"


def _signed(x: float | None, fmt: str) -> str:
    """A number, or a dash until there is one: a dashboard never shows NaN."""
    return "—" if x is None or not math.isfinite(x) else format(x, fmt)


def _dashboard(s: Status) -> Table:
    from rich.table import Table

    from asvops.core.model import DRAG_NAMES

    t = Table(title=f"asvops run: {s.phase}   {_mission_time(s)}", show_header=False, expand=False)
    t.add_column("", style="bold")
    t.add_column("")
    if s.operator:
        from asvops.runtime.operator import HELP

        t.add_row("[bold cyan]JOYSTICK[/]", f"{s.operator}\n[dim]{HELP}[/]")
    if s.hold:
        t.add_row("[red]THRUST ZERO[/]", f"[red]{s.hold}[/]")
    if s.pose:
        t.add_row("position", f"N {s.pose[0]:8.2f} m   E {s.pose[1]:8.2f} m   ψ {math.degrees(s.pose[2]) % 360:6.1f}°")
    if s.error:
        t.add_row("error", f"N {_signed(s.error[0], '+7.2f')} m   E {_signed(s.error[1], '+7.2f')} m   "
                  f"ψ {_signed(math.degrees(s.error[2]), '+6.1f')}°")
    if s.degraded:
        t.add_row("[yellow]DEGRADED[/]", f"[yellow]{s.degraded}[/]")
    if s.tau_net:
        mag = math.sqrt(sum(x * x for x in s.tau_net))
        t.add_row("τ_net", f"({s.tau_net[0]:+.1f} N, {s.tau_net[1]:+.1f} N, {s.tau_net[2]:+.1f} N·m)  "
                  f"|τ_net| {mag:.1f} of τ̄_net {s.tau_bar_net:.1f}")
    for i, (tau, tmax) in enumerate(zip(s.tau, s.tau_max)):
        width = 30
        n = int(round(width * min(1.0, tau / tmax))) if tmax > 0 else 0
        t.add_row(f"thruster {i + 1}", f"[green]{'█' * n}[/]{'·' * (width - n)} {tau:6.1f} N")
    if s.d_hat:  # the ten coefficients by name: the five linear ones, then the five quadratic
        pairs = [f"{name} {value:.2f}" for name, value in zip(DRAG_NAMES, s.d_hat)]
        t.add_row("d̂ (drag)", "  ".join(pairs[:5]) + "\n" + "  ".join(pairs[5:]))
    age = "—" if s.gps_age is None else f"{s.gps_age:.1f} s"
    cage = "—" if s.compass_age is None else f"{s.compass_age:.2f} s"
    t.add_row("GPS", f"{s.gps or '—'}  age {age}")
    t.add_row("compass", f"age {cage}")
    t.add_row("loop", _timing(s))
    t.add_row("faults", "; ".join(s.faults) if s.faults else "none")
    t.add_row("recording", f"{s.recording} ({s.recording_bytes / 1e6:.2f} MB)")
    return t


def _timing(s: Status) -> str:
    """The step's CPU time, and its wall time when other threads made it longer; lateness is never negative (a
    tick started early by a fix is on time)."""
    alloc = "—" if s.alloc_us is None else f"{s.alloc_us:.0f} µs"
    step = f"step {s.step_cpu_us:.0f} µs CPU"
    if s.step_us > 1.5 * s.step_cpu_us:
        step += f" ({s.step_us:.0f} µs wall, sharing the interpreter)"
    return f"{step}, allocation {alloc} wall, late {max(0.0, s.jitter_ms):.2f} ms, missed {s.missed}"


def _plain(s: Status) -> str:
    e = s.error or (None, None, None)
    hold = f" HOLD: {s.hold}" if s.hold else ""
    hold += f" DEGRADED: {s.degraded}" if s.degraded else ""
    hold += f" JOYSTICK: {s.operator}" if s.operator else ""
    psi = None if e[2] is None else math.degrees(e[2])
    t = "pre-flight" if s.mission_t is None else f"t={s.mission_t:7.1f}s"
    return (f"{t} {s.phase:<28} err N {_signed(e[0], '+.2f')} E {_signed(e[1], '+.2f')} m "
            f"ψ {_signed(psi, '+.1f')}° max τ {max(s.tau, default=0.0):.1f} N{hold}")


@app.command("mission")
def mission(
    mission_name: str = typer.Argument(..., metavar="MISSION", autocompletion=complete_mission, help="A mission file, or a shipped mission (mill-creek, paper-sim-move, tank-setpoint)."),
    profile: str | None = typer.Option(None, "--profile", autocompletion=complete_profile, help="Use this vessel profile instead of the mission's."),
    mock: bool = typer.Option(False, "--mock", help="Run on the built-in mock vessel behind virtual serial ports."),
    speed: float = typer.Option(1.0, "--speed", metavar="K|max", parser=_pace, help="Mock only: the pace, K times real time, or max: as fast as the CPU allows (lockstep)."),
    clock: str = typer.Option("lockstep", "--clock", metavar="lockstep|wall", autocompletion=lambda: ["lockstep", "wall"], help="Mock only: lockstep (the vessel's virtual clock: deterministic at any pace and load) or wall (real threads and deadlines, K times faster)."),
    log_dir: Path = typer.Option(DEFAULT_LOG_DIR, "--log-dir", help="Folder for the MCAP recording."),
    no_dashboard: bool = typer.Option(False, "--no-dashboard", help="Plain periodic lines instead of the live dashboard."),
    yes: bool = typer.Option(False, "--yes", help="Do not ask for confirmation before starting on real hardware."),
    wiring: str | None = typer.Option(None, "--wiring", metavar="roboteq|rabbit", autocompletion=lambda: ["roboteq", "rabbit"], help="Motor wiring: roboteq or rabbit (default: the profile's)."),
    method: str = typer.Option("feasible", "--method", metavar="feasible|paper", autocompletion=lambda: ["feasible", "paper"], help="Trajectory planner: feasible or paper."),
    mock_arg: list[str] = typer.Option([], "--mock-arg", help="Extra argument for the mock vessel (repeatable), e.g. --mock-arg=--fault=30:gps_dropout:5."),
    as_json: bool = typer.Option(False, "--json", help="Print the final summary as one JSON object."),
    require_redundancy: bool = typer.Option(False, "--require-redundancy", help="Refuse to start a plan that could not be finished after the loss of any one motor controller."),
    hold_at_end: bool = typer.Option(False, "--hold-at-end", help="Keep station at the last waypoint until Ctrl-C instead of ending the run."),
    live: str | None = typer.Option(None, "--live", metavar="[HOST:]PORT", help="Stream the run, as it is recorded, to a Foxglove WebSocket server on PORT (127.0.0.1 unless HOST is given; read-only: a viewer can send nothing to the vessel)."),
    live_public: bool = typer.Option(False, "--live-public", help="Allow --live on an address other than loopback (anyone who can reach it can watch)."),
) -> None:
    """Run MISSION: pre-flight checks, then the control loop until the mission ends or it is stopped."""
    lockstep = _check_options(mock=mock, speed=speed, clock=clock, wiring=wiring, method=method)
    process = _start_mock(profile, mission_name, speed, wiring, mock_arg, lockstep) if mock else None
    try:
        from asvops.profiles import load_mission, load_profile

        m = load_mission(mission_name)
        prof = load_profile(profile) if profile else m.profile()
    except BaseException:
        if process is not None:
            process.close()
        raise
    _execute(m, prof, process=process, speed=speed, lockstep=lockstep, wiring=wiring, log_dir=log_dir,
             no_dashboard=no_dashboard, yes=yes, method=method, as_json=as_json, require_redundancy=require_redundancy,
             hold_at_end=hold_at_end, live=live, live_public=live_public)


@app.command("joystick")
def joystick(
    profile: str | None = typer.Option(None, "--profile", autocompletion=complete_profile, help="The vessel profile (default: the mission's)."),
    mission_name: str = typer.Option("mill-creek", "--mission", metavar="MISSION", autocompletion=complete_mission, help="Where: the mission whose frame, geofence and alarm limits apply (its waypoints are not used)."),
    mock: bool = typer.Option(False, "--mock", help="Drive the built-in mock vessel behind virtual serial ports."),
    speed: float = typer.Option(1.0, "--speed", metavar="K", parser=_pace, help="Mock only: the pace, K times real time."),
    log_dir: Path = typer.Option(DEFAULT_LOG_DIR, "--log-dir", help="Folder for the MCAP recording."),
    yes: bool = typer.Option(False, "--yes", help="Do not ask for confirmation before starting on real hardware."),
    wiring: str | None = typer.Option(None, "--wiring", help="Motor wiring: roboteq or rabbit (default: the profile's)."),
    mock_arg: list[str] = typer.Option([], "--mock-arg", help="Extra argument for the mock vessel (repeatable)."),
    live: str | None = typer.Option(None, "--live", metavar="[HOST:]PORT", help="Stream the run, as it is recorded, to a Foxglove WebSocket server on PORT (127.0.0.1 unless HOST is given; read-only: a viewer can send nothing to the vessel)."),
    live_public: bool = typer.Option(False, "--live-public", help="Allow --live on an address other than loopback (anyone who can reach it can watch)."),
) -> None:
    """Drive the vessel by hand through the thrust allocation: w/s surge, a/d sway, q/e yaw, space zero,
    h hold here (station keeping), x stop."""
    if not sys.stdin.isatty():
        raise AsvopsError("joystick mode reads its keys from a terminal, and stdin is not one")
    if speed is MAX_PACE:
        raise typer.BadParameter("a person drives in joystick mode: the pace must be a number", param_hint="--speed")
    lockstep = _check_options(mock=mock, speed=speed, clock="lockstep", wiring=wiring, method="feasible")
    process = _start_mock(profile, mission_name, speed, wiring, mock_arg, lockstep) if mock else None
    try:
        import numpy as np

        from asvops.core.thrusters import reach
        from asvops.profiles import load_mission, load_profile

        _import_runtime()
        from asvops.runtime.operator import Operator

        m = load_mission(mission_name)
        prof = load_profile(profile) if profile else m.profile()
        limits = [[reach(prof.B, prof.tau_max, -e), reach(prof.B, prof.tau_max, e)] for e in np.eye(3)]
        operator = Operator(step=prof.tau_bar_net / 10.0, limits=np.array(limits))
    except BaseException:
        if process is not None:
            process.close()
        raise
    _execute(m, prof, process=process, speed=speed, lockstep=lockstep, wiring=wiring, log_dir=log_dir,
             no_dashboard=False, yes=yes, method="feasible", as_json=False, operator=operator, live=live,
             live_public=live_public)


def _check_options(*, mock: bool, speed: float, clock: str, wiring: str | None, method: str) -> bool:
    """The options that need nothing loaded, refused before anything starts; whether the run is in lockstep."""
    if clock not in ("lockstep", "wall"):
        raise typer.BadParameter(f"expected lockstep or wall, got {clock!r}", param_hint="--clock")
    lockstep = mock and clock == "lockstep"
    top = 1000.0 if lockstep else 100.0  # lockstep: any pace is the same run; past 1000, say max
    if not (0 < speed <= top or (speed is MAX_PACE and lockstep)):
        raise typer.BadParameter(f"expected a speed in (0, {top:g}]" + (" or max" if lockstep else
                                 " (max needs the lockstep clock)") + f", got {'max' if speed is MAX_PACE else speed}",
                                 param_hint="--speed")
    if speed != 1.0 and not mock:
        raise typer.BadParameter("--speed only applies to the mock vessel (--mock)", param_hint="--speed")
    if clock != "lockstep" and not mock:
        raise typer.BadParameter("--clock only applies to the mock vessel (--mock): on hardware the clock is the "
                                 "wall", param_hint="--clock")
    if wiring not in (None, "roboteq", "rabbit"):
        raise typer.BadParameter(f"expected roboteq or rabbit, got {wiring!r}", param_hint="--wiring")
    if method not in ("feasible", "paper"):
        raise typer.BadParameter(f"expected feasible or paper, got {method!r}", param_hint="--method")
    return lockstep


def _start_mock(profile: str | None, mission: str, speed: float, wiring: str | None, extra: list[str],
                lockstep: bool) -> MockProcess:
    """The mock vessel's process, started now, before the mission and the loop are loaded here (a second of imports
    on each side, side by side on two cores). The run takes it on once its input is checked; the caller closes it
    if that fails. A mission or profile name that resolves to nothing is refused here, as the loader would."""
    from asvops.catalog import resolve

    mission_path = resolve("mission", mission)
    profile_path = None if profile is None else resolve("profile", profile)
    return MockProcess(None if profile_path is None else str(profile_path), str(mission_path), speed, wiring,
                       list(extra), lockstep=lockstep)


def _execute(m, prof, *, process: MockProcess | None, speed: float, lockstep: bool, wiring: str | None,
             log_dir: Path, no_dashboard: bool, yes: bool, method: str, as_json: bool, require_redundancy: bool = False,
             hold_at_end: bool = False, operator=None, live: str | None = None, live_public: bool = False) -> None:
    """What ``run mission`` and ``run joystick`` share: the mock vessel (``process``, already started; None on
    hardware), the terminal, the signals, the run. Options are checked (:func:`_check_options`)."""
    from rich.live import Live

    mock = process is not None
    vessel = virtual = viewer = None
    try:
        from asvops.recording.writer import log_folder, open_in_log_dir, run_file_name

        log_folder(log_dir)  # a log folder that cannot be is refused before the run starts
        address = _live_address(live, live_public)
        if address is not None:
            from asvops.recording.live import LiveView

            viewer = LiveView(address)
            err.print(f"live view: {viewer.url} (read-only; in Foxglove or Lichtblick: Open connection → Foxglove "
                      "WebSocket)", soft_wrap=True)
        if mock:
            vessel = MockVessel(process)
            _import_runtime()  # the loop's modules load while the vessel starts (a second each, side by side)
            from asvops.runtime.config import make_allocator_aside

            allocator = make_allocator_aside(prof)  # and the allocator's kernels, while it finishes starting
            paths = vessel.ports()
            ports = Ports.from_mock(vessel.stable(paths))
            virtual = vessel.clock(paths) if lockstep else None
        else:
            _import_runtime()
            ports = Ports.from_profile(prof, wiring)
            virtual = allocator = None
        # the recording is opened once the ports are known: a run refused before that leaves no file behind
        log_file = open_in_log_dir(log_dir, run_file_name(datetime.now(timezone.utc),
                                                          "joystick" if operator is not None else m.name))
        log_path = Path(log_file.name)
        tty = sys.stdout.isatty() and not no_dashboard and not as_json
        run_box: list[MissionRun] = []

        def lost(why: str) -> None:  # the terminal thread, or the SIGHUP handler
            if run_box:
                run_box[0].note("warning", f"dashboard switched off: {why}; the mission goes on")

        terminal = Terminal(on_lost=lost)
        live = Live(_dashboard(Status()), console=out, auto_refresh=False, transient=False) if tty else None
        last_plain = [-math.inf]

        def progress(stage: str, detail: str, ok: bool) -> None:
            console = out if not as_json else err
            line = f"[{'green' if ok else 'red'}]{'✓' if ok else '✗'}[/] {stage:<10} {detail}"
            terminal.submit(lambda: console.print(line))

        def status(s: Status) -> None:  # the loop's thread: hand over, never wait
            if live is not None:
                table = _dashboard(s)
                terminal.submit(lambda: live.update(table, refresh=True))
            elif not as_json and time.monotonic() - last_plain[0] >= 2.0:
                last_plain[0] = time.monotonic()
                line = _plain(s)
                terminal.submit(lambda: out.print(line, soft_wrap=True))

        def confirm(question: str) -> bool:
            if yes:
                return True
            if not sys.stdin.isatty():
                raise AsvopsError("refusing to start real hardware without a terminal to confirm on; pass --yes")
            terminal.flush()  # what is queued is on the screen before the question
            return typer.confirm(question)

        run = MissionRun(RunConfig(mission=m, profile=prof, ports=ports, log_path=log_path, log_file=log_file,
                                   mock=mock, speed=speed, lockstep=virtual, method=method,
                                   require_redundancy=require_redundancy, operator=operator,
                                   hold_at_end=hold_at_end, live=viewer, allocator=allocator), on_progress=progress,
                         on_status=status, confirm=confirm)
        run_box.append(run)
        previous = {}
        for sig, code, name in ((signal.SIGINT, EXIT_SIGINT, "SIGINT"), (signal.SIGTERM, EXIT_SIGTERM, "SIGTERM")):
            previous[sig] = signal.signal(sig, lambda *_a, c=code, n=name: run.request_stop(f"stopped by {n}", c))
        # a terminal that hangs up (an SSH session that dies) ends the display, not the mission
        previous[signal.SIGHUP] = signal.signal(signal.SIGHUP, lambda *_a: terminal.lose("the terminal hung up (SIGHUP)"))
        keys = _KeyReader(operator) if operator is not None else None
        try:
            if live is not None:
                terminal.submit(live.start)
            if keys is not None:
                keys.start()
            summary = run.execute()
        finally:
            if keys is not None:
                keys.stop()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            if live is not None:
                terminal.submit(live.stop)
            terminal.close()
    finally:
        if virtual is not None:
            virtual.link.close()  # the vessel sees the channel close and stops
        if vessel is not None:
            vessel.close()
        if process is not None:  # one the run never took on (refused before, or a test's stand-in vessel)
            process.close()
        if viewer is not None:
            viewer.close()
    if process is not None and process.failure is not None:  # the run's own errors say only that a port went
        from rich.markup import escape

        err.print(f"[yellow]warning:[/] {escape(process.failure)}", soft_wrap=True)
    try:  # also after the display went off: the stream lost may not be this one (--json after a closed stderr)
        _print_summary(m.name, summary, as_json)
    except (OSError, ValueError):
        pass  # that stream is gone too: the recording has the summary
    silence_broken_streams()
    skip_teardown()  # all is written: the process may end without the interpreter's teardown
    raise typer.Exit(summary.exit_code)


def _live_address(live: str | None, public: bool):
    """``--live`` as an address, refused on a non-loopback host without ``--live-public`` (which warns)."""
    if live is None:
        if public:
            raise typer.BadParameter("--live-public only applies with --live HOST:PORT", param_hint="--live-public")
        return None
    from asvops.errors import InputError
    from asvops.recording.live import parse_address

    try:
        address = parse_address(live)
    except InputError as exc:
        raise typer.BadParameter(str(exc).removeprefix(f"--live {live!r}: "), param_hint="--live") from None
    if not address.loopback:
        if not public:
            raise typer.BadParameter(f"{address.host} is not a loopback address: anyone who can reach it could watch "
                                     "the run; add --live-public to allow that (or view from shore through an SSH "
                                     "tunnel, see the README)", param_hint="--live")
        err.print(f"[yellow]warning:[/] the live view listens on {address}: anyone who can reach this machine there "
                  "can watch the run (read-only)", soft_wrap=True)
    return address


class _KeyReader:
    """The joystick's keys: the terminal in cbreak mode (keys arrive one by one, unechoed; Ctrl-C still
    interrupts), read on a thread that hands each to the operator. The terminal is restored on stop."""

    def __init__(self, operator) -> None:
        import termios
        import threading

        self.operator = operator
        self.fd = sys.stdin.fileno()
        self._saved = termios.tcgetattr(self.fd)
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="joystick keys", daemon=True)

    def start(self) -> None:
        import tty

        tty.setcbreak(self.fd)
        self._thread.start()

    def _run(self) -> None:
        import select

        while not self._done.is_set():
            try:
                ready, _, _ = select.select([self.fd], [], [], 0.1)
                key = os.read(self.fd, 1).decode("ascii", "replace") if ready else ""
            except OSError:  # the terminal went away: stop the vessel, as x would
                self.operator.stop()
                return
            if key:
                self.operator.press(key)
            elif ready:  # end of input
                self.operator.stop()
                return

    def stop(self) -> None:
        import termios

        self._done.set()
        self._thread.join(1.0)
        try:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
        except termios.error:
            pass


def _print_summary(name: str, summary: RunSummary, as_json: bool) -> None:
    from rich.table import Table

    report = summary.__dict__
    if as_json:
        print_json(report)
    elif summary.cycles == 0:  # stopped before the loop ran: only the reason matters
        (out if summary.exit_code == 0 else err).print(f"{name}: {summary.reason}", soft_wrap=True)
        out.print(f"recording: {summary.recording}")
    else:
        table = Table(title=f"{name}: {summary.reason}",
                      caption="error: estimate − reference; final: the mean over the last 5 s")
        table.add_column("")
        for axis in ("north (m)", "east (m)", "heading (°)"):
            table.add_column(axis, justify="right")
        for label, row in (("max |error|", summary.max_abs_error), ("RMS error", summary.rms_error),
                           ("final |error|", summary.final_abs_error or {})):
            table.add_row(label, *(("—" if row.get(a) is None else f"{row[a]:.3f}") for a in ("north", "east", "heading")))
        out.print(table)
        out.print(f"duration {summary.duration_s:.1f} s, {summary.cycles} cycles, {summary.missed_cycles} missed, "
                  f"saturated {100 * summary.saturated_fraction:.1f} %, thrust held {100 * summary.hold_fraction:.1f} %")
        out.print(f"faults: {'; '.join(summary.faults) if summary.faults else 'none'}")
        out.print(f"recording: {summary.recording} ({summary.recording_bytes / 1e6:.2f} MB)")

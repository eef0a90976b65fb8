"""``python -m mock_devices``: serve a simulated vessel on ptys until SIGINT/SIGTERM (or ``--duration``).

    python -m mock_devices --mission paper-sim-move --speed 5 --ports-file /tmp/ports.json --link-dir /tmp/dev

prints one line per device (``gps /dev/pts/5``), or with ``--json`` one JSON object (the ports-file form), then
serves. Fault starts and ends go to stderr (and with ``--log FILE`` to FILE as JSON lines). On SIGINT or
SIGTERM, at the end of ``--duration`` simulated seconds, or when its parent dies (``--exit-with-parent``) it
closes the ptys, removes the symlinks and the ports file and exits 0. Bad arguments, profiles or fault files:
one ``error:`` line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import logging
import math
import os
import signal
import sys
import threading

from asvops.errors import AsvopsError
from mock_devices.faults import FAULT_KINDS, load_fault_file, parse_fault_spec


def _floats(count: int, what: str):
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(x) for x in text.split(","))
        except ValueError:
            values = ()
        if len(values) != count or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"expected {what} ({count} comma-separated numbers), got {text!r}")
        return values
    return parse


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def _non_negative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v >= 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def _utc(text: str) -> _dt.datetime:
    try:
        t = _dt.datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an ISO time like 2026-06-01T12:00:00Z, got {text!r}") from None
    return t.replace(tzinfo=_dt.timezone.utc) if t.tzinfo is None else t.astimezone(_dt.timezone.utc)


def _speed(text: str) -> float:
    return math.inf if text.strip().lower() == "max" else _positive(text)


def _fd(text: str) -> int:
    try:
        fd = int(text)
        os.fstat(fd)
    except (ValueError, OSError):
        raise argparse.ArgumentTypeError(f"expected an open file descriptor, got {text!r}") from None
    return fd


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m mock_devices",
        description="A simulated vessel behind ptys: GPS, compass, and AX3500s or a Rabbit hub.",
    )
    g = p.add_argument_group("vessel")
    g.add_argument("--profile", help="vessel profile (name or file); default: the mission's")
    g.add_argument("--mission", help="mission (name or file): origin, frame, start pose")
    g.add_argument("--wiring", choices=("roboteq", "rabbit"), help="motor wiring (default: the profile's)")
    g.add_argument("--origin", type=_floats(2, "LAT,LON"), metavar="LAT,LON",
                   help="frame origin; required without a mission or when its origin is the first fix")
    g.add_argument("--declination", type=float, default=0.0, metavar="DEG",
                   help="magnetic declination (east +) when there is no mission")
    g.add_argument("--start", type=_floats(3, "NORTH,EAST,HEADING"), metavar="N,E,HDG",
                   help="start pose override: metres north, metres east, heading degrees")
    t = p.add_argument_group("truth")
    t.add_argument("--truth-drag-scale", type=_positive, default=1.0, help="truth drag × the profile's")
    t.add_argument("--truth-drag", type=_floats(10, "ten drag coefficients"), metavar="X_u,…,N_vr")
    t.add_argument("--truth-mass-scale", type=_positive, default=1.0, help="truth mass and inertia × the profile's")
    t.add_argument("--lag", type=_non_negative, default=0.2, metavar="S", help="thruster time constant (s)")
    t.add_argument("--current", type=_floats(2, "NORTH,EAST m/s"), default=(0.0, 0.0), metavar="N,E")
    t.add_argument("--wind", type=_floats(3, "NORTH N,EAST N,MOMENT N·m"), default=(0.0, 0.0, 0.0),
                   metavar="N,E,M")
    s = p.add_argument_group("sensors")
    s.add_argument("--gps-noise", type=_non_negative, metavar="M",
                   help="GPS noise, m RMS per axis (default: 1.0 for usna-openwater, else 0)")
    s.add_argument("--gps-noise-tau", type=_non_negative, default=0.0, metavar="S",
                   help="correlation time of the GPS error in s (Gauss-Markov; 0: white noise) [0]")
    s.add_argument("--compass-noise", type=_non_negative, default=0.1, metavar="DEG",
                   help="RMS heading noise (default 0.1: a live C100's last-digit jitter)")
    s.add_argument("--gps-rate", type=_positive, metavar="HZ", help="default: the profile's devices.gps.rate_hz")
    s.add_argument("--compass-rate", type=_positive, metavar="HZ",
                   help="default: the profile's devices.compass.rate_hz")
    s.add_argument("--gps-sentences", default="GGA,RMC,VTG,GST",
                   help="comma-separated, of GGA, RMC, GLL, GNS, VTG, GST (in the order sent)")
    s.add_argument("--compass-sentence", choices=("HDM", "HDT", "THS"),
                   help="default: HDM for a magnetic compass_reference, else HDT (THS: true, as a gyro sends)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--utc0", type=_utc, metavar="ISO", help="the GPS's UTC time at t = 0, e.g. 2026-06-01T12:00:00Z "
                   "(default: now); with the same seed and options a lockstep run is then byte for byte the same")
    r = p.add_argument_group("serving")
    r.add_argument("--speed", type=_speed, default=1.0, metavar="K",
                   help="run K× faster than real time (plant, sensor rates and watchdogs alike); with "
                        "--lockstep-fds, 'max' runs as fast as the loop allows")
    r.add_argument("--lockstep-fds", type=_floats(2, "READ_FD,WRITE_FD"), metavar="R,W",
                   help="serve in lockstep with a loop over these two inherited pipe fds (asvops run mission "
                        "--mock does this): the vessel's virtual time moves only when the loop waits")
    r.add_argument("--ports-file", metavar="FILE", help="write the device paths here as JSON (atomically)")
    r.add_argument("--ready-fd", type=_fd, metavar="FD",
                   help="once serving, write the device paths (the ports file's JSON) as one line to this inherited "
                        "fd and close it; a vessel that cannot start exits without writing it (asvops run mission "
                        "--mock waits on it)")
    r.add_argument("--link-dir", metavar="DIR", help="a stable symlink per device: DIR/gps, DIR/compass, …")
    r.add_argument("--json", action="store_true", help="print the device paths as one JSON object")
    r.add_argument("--fault", action="append", default=[], metavar="AT:KIND[:DURATION][:ARG]",
                   help=f"schedule a fault (repeatable); kinds: {', '.join(FAULT_KINDS)}")
    r.add_argument("--faults", metavar="FILE", help="a TOML file of [[fault]] tables")
    r.add_argument("--log", metavar="FILE", help="write events (fault starts and ends…) here as JSON lines")
    r.add_argument("--io-log", metavar="FILE",
                   help="write every byte in and out here with monotonic-clock times (for latency benchmarks)")
    r.add_argument("--duration", type=_positive, metavar="S", help="stop after S simulated seconds")
    r.add_argument("--exit-with-parent", action="store_true", help="stop when the parent process dies")
    r.add_argument("--quiet", action="store_true", help="no event lines on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    parent = os.getppid()  # before the imports below: a parent that dies during them is still noticed
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, stream=sys.stderr,
                        format="mock: %(message)s")
    logging.getLogger("asvops").setLevel(logging.WARNING)
    if not args.profile and not args.mission:
        print("error: give --profile, --mission or both", file=sys.stderr)
        return 2
    stop = threading.Event()
    try:
        faults = [parse_fault_spec(f) for f in args.fault]
        from mock_devices.vessel import MockVessel, VesselOptions  # the heavy imports, after the arguments
        if args.faults:
            faults.extend(load_fault_file(args.faults))
        sentences = tuple(x.strip().upper() for x in args.gps_sentences.split(",") if x.strip())
        options = VesselOptions(
            wiring=args.wiring, speed=args.speed if math.isfinite(args.speed) else 1.0, truth_drag=args.truth_drag,
            truth_drag_scale=args.truth_drag_scale, truth_mass_scale=args.truth_mass_scale, lag_s=args.lag,
            current_ned=args.current, wind_ned=args.wind, gps_noise_m=args.gps_noise, gps_noise_tau_s=args.gps_noise_tau,
            compass_noise_deg=args.compass_noise, gps_rate_hz=args.gps_rate, compass_rate_hz=args.compass_rate,
            gps_sentences=sentences, compass_sentence=args.compass_sentence, seed=args.seed, origin=args.origin,
            declination_deg=args.declination, start=args.start, faults=tuple(faults), utc0=args.utc0,
            ports_file=args.ports_file, link_dir=args.link_dir, log_path=args.log, io_log_path=args.io_log)
        vessel = MockVessel(args.profile, args.mission, options)
    except (AsvopsError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    def on_signal(signum, frame) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    server = None
    if args.lockstep_fds is not None:
        from mock_devices.lockstep import LockstepServer
        server = LockstepServer(vessel, int(args.lockstep_fds[0]), int(args.lockstep_fds[1]),
                                pace=None if math.isinf(args.speed) else args.speed)
    elif math.isinf(args.speed):
        print("error: --speed max needs --lockstep-fds (on the wall clock a speed is a number)", file=sys.stderr)
        return 2
    # a device answers within a character time or two; with CPython's default 5 ms hand-over of the interpreter
    # lock, every emulated controller would answer late whenever the physics or another device's thread ran
    sys.setswitchinterval(2e-4)
    try:
        paths = vessel.start(serve=server is None)
    except OSError as e:
        print(f"error: cannot start the mock vessel: {e}", file=sys.stderr)
        return 2
    try:
        if args.ready_fd is not None and not _ready(args.ready_fd, {**paths, "devices": list(vessel.devices)}):
            print("mock: the parent stopped listening before the vessel was ready", file=sys.stderr)
            return 0
        if args.json:
            print(json.dumps(paths), flush=True)
        else:
            for name, dev in vessel.devices.items():
                link = vessel.link(name)
                print(f"{name:9s} {dev.path}" + (f"  ({link})" if link else ""))
            sys.stdout.flush()
        if server is not None:
            server.serve(stop)
            return 0
        while not stop.wait(0.05):
            if args.exit_with_parent and os.getppid() != parent:
                break
            if args.duration is not None and vessel.sim_time() >= args.duration:
                break
            if not vessel.running:
                print(f"error: the mock vessel stopped: {vessel.error!r}", file=sys.stderr)
                return 1
    finally:
        vessel.stop()
    return 0


def _ready(fd: int, paths: dict) -> bool:
    """Say the vessel serves: its paths as one line on ``fd``, which is then closed. False: nobody reads it."""
    try:
        with os.fdopen(fd, "wb") as pipe:
            pipe.write(json.dumps(paths).encode() + b"\n")
    except BrokenPipeError:
        return False
    return True


def _exit(code: int) -> None:
    """End the process now, the streams flushed: the vessel has closed its ptys, links and files, and what the
    interpreter's own teardown would add (numba's and LLVM's, a quarter of a second) is only freeing memory,
    which the run waits for."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


if __name__ == "__main__":
    _exit(main())

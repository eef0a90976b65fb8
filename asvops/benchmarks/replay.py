"""Timing ``replay log --rerun``: :func:`write_synthetic_recording` makes a synthetic run of the tank vessel,
recorded as the loop records one, and :func:`benchmark_rerun` times :func:`asvops.replay.rerun_recording` on it.
Nothing here prints: ``asvops bench`` (its ``replay`` section) reports the numbers."""

from __future__ import annotations

import json
import math
import tempfile
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from asvops import __version__
from asvops.core.model import wrap_angle
from asvops.devices.motors import thrust_maps
from asvops.errors import InputError, RecordingError
from asvops.geo import LocalFrame
from asvops.profiles import Mission, Profile, load_profile, parse_mission
from asvops.recording import topics as T
from asvops.replay import LogStats, load_setup, rerun_recording
from asvops.runtime import records
from asvops.runtime.config import build_run
from asvops.runtime.step import Fix, HeadingFix, Inputs, step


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
    period = 1.0 / prof.rate_hz
    t_start = 5.0
    params, state = build_run(prof, mission, start, waypoints_ned=mission.waypoints_ned(frame), t_start=t_start)
    reference = params.reference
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


TARGET_X_REAL_TIME = 1000.0


def benchmark_rerun(duration_s: float = 3600.0, *, seed: int = 0, workdir: str | Path | None = None) -> dict:
    """Time ``replay log --rerun`` (open, read, rerun, compare, summarise; no output file) on a synthetic
    recording of ``duration_s`` at 10 Hz (36,000 ticks for an hour; see :func:`write_synthetic_recording`).

    Returns ``ticks``, ``duration_s`` (recorded time), ``wall_s`` and ``cpu_s`` (the rerun; CPU time is what a
    busy machine does not inflate), ``ticks_per_s``, ``x_real_time`` (recorded time / wall time) and
    ``x_real_time_cpu``, ``target_x_real_time`` (issue 15: 1000) and ``meets_target`` (on wall time),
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
            "target_x_real_time": TARGET_X_REAL_TIME, "meets_target": recorded_s / wall >= TARGET_X_REAL_TIME, "prepare_s": prepare,
            "file_bytes": size, "max_command_deviation": report.max_command_deviation,
            "max_tau_net_deviation": report.max_tau_net_deviation, "exact": report.exact}

"""Topic names, their JSON schemas, and builders that turn plain Python values into messages.

Every message in an asvops recording is a JSON object (MCAP ``message_encoding="json"``) described by a JSON
schema (``schema encoding="jsonschema"``), so any MCAP tool and Foxglove can open a run. Where Foxglove has a
well-known schema the recording uses it under its exact name and field names (``foxglove.LocationFix``,
``foxglove.Log``, ``foxglove.FrameTransform``); the rest are ``asvops.*`` schemas defined here.

Times. The MCAP log time of every message is an integer in nanoseconds, on whatever epoch the loop chose for
its recorder clock (wall-clock UTC, so Foxglove shows real dates). Foxglove ``timestamp`` fields carry the same
time as ``{sec, nsec}``. Fields named ``t``/``t_tick``/``t_arrival`` are the loop's monotonic seconds (the time
base of the step function), recorded exactly as the step saw them.

Frames. The pose is published in the mission's North-East-Down frame (``ned``), as the rest of asvops uses it:
translation (north, east, 0) and a rotation of ψ about the down axis, q = (0, 0, sin ψ/2, cos ψ/2), for the
body frame ``base_link`` (forward, starboard, down). NED is right-handed, so Foxglove's 3D panel draws it
correctly (looking from below, since +z points down; pick a follow frame or flip the view). No ENU conversion
happens anywhere, which keeps the numbers in the file identical to the loop's. ``foxglove.LocationFix`` is the
exception required by its definition: its covariance is East-North-Up.

Numbers. JSON has no NaN or infinity. The builders reject non-finite values where a Foxglove schema needs a
number; asvops schemas accept ``null`` for a number that was not finite (the recorder's last-resort
replacement). ``asvops.StepInputs`` is stricter because ``replay --rerun`` must feed back exactly what the step
saw: a non-finite float there is written as the string ``"NaN"``, ``"Infinity"`` or ``"-Infinity"`` and
:func:`decode_step_inputs` turns it back into the float; finite floats are written with ``repr`` and read back
bit for bit.
"""

from __future__ import annotations

import base64
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from asvops.errors import InputError, ShapeError

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
METADATA_NAME = "asvops"  # the name of the run's metadata record
# keys of the metadata record (all values are strings)
METADATA_KEYS = ("asvops_version", "origin", "start_time", "mode", "mission", "profile")

# ----------------------------------------------------------------------------------------------------- topics

RAW_DIRECTIONS = ("rx", "tx")
GPS_FIX = "/gps/fix"
GPS_FIX_DETAIL = "/gps/fix_detail"
COMPASS_HEADING = "/compass/heading"
STATE_ESTIMATE = "/state/estimate"
STATE_POSE = "/state/pose"
CONTROL_REFERENCE = "/control/reference"
CONTROL_TRACKING = "/control/tracking"
ALLOCATION = "/allocation"
MOTORS_COMMAND = "/motors/command"
MOTORS_ACK = "/motors/ack"
LOOP_TIMING = "/loop/timing"
LOOP_INPUTS = "/loop/inputs"
EVENTS = "/events"
RUN_SUMMARY = "/run/summary"
RUN_PLAN = "/run/plan"
MOCK_TRUTH = "/mock/truth"

LOCATION_FIX = "foxglove.LocationFix"
LOG = "foxglove.Log"
FRAME_TRANSFORM = "foxglove.FrameTransform"
RAW_BYTES = "asvops.RawBytes"
GPS_FIX_SCHEMA = "asvops.GpsFix"
HEADING = "asvops.Heading"
STATE_ESTIMATE_SCHEMA = "asvops.StateEstimate"
REFERENCE = "asvops.Reference"
TRACKING = "asvops.Tracking"
ALLOCATION_SCHEMA = "asvops.Allocation"
MOTOR_COMMAND = "asvops.MotorCommand"
MOTOR_ACK = "asvops.MotorAck"
LOOP_TIMING_SCHEMA = "asvops.LoopTiming"
STEP_INPUTS = "asvops.StepInputs"
SUMMARY = "asvops.Summary"
PLAN = "asvops.Plan"
TRUTH = "asvops.MockTruth"

TOPIC_SCHEMAS: dict[str, str] = {
    GPS_FIX: LOCATION_FIX,
    GPS_FIX_DETAIL: GPS_FIX_SCHEMA,
    COMPASS_HEADING: HEADING,
    STATE_ESTIMATE: STATE_ESTIMATE_SCHEMA,
    STATE_POSE: FRAME_TRANSFORM,
    CONTROL_REFERENCE: REFERENCE,
    CONTROL_TRACKING: TRACKING,
    ALLOCATION: ALLOCATION_SCHEMA,
    MOTORS_COMMAND: MOTOR_COMMAND,
    MOTORS_ACK: MOTOR_ACK,
    LOOP_TIMING: LOOP_TIMING_SCHEMA,
    LOOP_INPUTS: STEP_INPUTS,
    EVENTS: LOG,
    RUN_SUMMARY: SUMMARY,
    RUN_PLAN: PLAN,
    MOCK_TRUTH: TRUTH,
}
"""Every fixed topic and its schema name; raw-byte topics come from :func:`raw_topic`."""

_DEVICE_RE = re.compile(r"[a-z][a-z0-9_]*\Z")
_RAW_RE = re.compile(r"/raw/([a-z][a-z0-9_]*)/(rx|tx)\Z")


def raw_topic(device: str, direction: str) -> str:
    """``/raw/<device>/<direction>``: the bytes of one port (``gps``, ``compass``, ``roboteq0``, ``rabbit``…)."""
    if not isinstance(device, str) or not _DEVICE_RE.match(device):
        raise InputError(f"device: expected a lower-case name like 'gps' or 'roboteq0', got {device!r}")
    if direction not in RAW_DIRECTIONS:
        raise InputError(f"direction: expected 'rx' or 'tx', got {direction!r}")
    return f"/raw/{device}/{direction}"


def schema_for_topic(topic: str) -> str | None:
    """The schema name of an asvops topic, or None if ``topic`` is not one."""
    name = TOPIC_SCHEMAS.get(topic)
    if name is None and isinstance(topic, str) and _RAW_RE.match(topic):
        return RAW_BYTES
    return name


# ---------------------------------------------------------------------------------------------------- schemas
# Small builders for schema fragments; the Foxglove ones follow the published definitions field by field.

def _number(description: str, *, nullable: bool = True) -> dict:
    return {"type": ["number", "null"] if nullable else "number", "description": description}


def _integer(description: str, *, minimum: int | None = None, nullable: bool = False) -> dict:
    out: dict[str, Any] = {"type": ["integer", "null"] if nullable else "integer", "description": description}
    if minimum is not None:
        out["minimum"] = minimum
    return out


def _string(description: str, *, nullable: bool = False) -> dict:
    return {"type": ["string", "null"] if nullable else "string", "description": description}


def _boolean(description: str) -> dict:
    return {"type": "boolean", "description": description}


def _numbers(description: str, n: int | None = None, *, nullable: bool = False) -> dict:
    out: dict[str, Any] = {"type": ["array", "null"] if nullable else "array",
                           "items": {"type": ["number", "null"]}, "description": description}
    if n is not None:
        out["minItems"] = out["maxItems"] = n
    return out


def _time(description: str) -> dict:
    return {"type": "object", "title": "time", "description": description,
            "properties": {"sec": {"type": "integer", "minimum": 0},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}


def _enum(title: str, description: str, values: Sequence[tuple[str, int, str]]) -> dict:
    return {"title": title, "description": description,
            "oneOf": [{"title": name, "const": value, "description": text} for name, value, text in values]}


def _xyz(title: str, description: str, keys: str) -> dict:
    return {"title": title, "description": description, "type": "object",
            "properties": {k: {"type": "number", "description": f"{k} component"} for k in keys},
            "required": list(keys)}


def _object(name: str, description: str, properties: dict, required: Iterable[str] | None = None) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": name,
            "description": description, "type": "object", "properties": properties,
            "required": list(properties if required is None else required)}


_NONFINITE = ("NaN", "Infinity", "-Infinity")
_EXACT = {"anyOf": [{"type": "number"}, {"enum": list(_NONFINITE)}]}  # StepInputs: exact, incl. non-finite
_EXACT_OR_NULL = {"anyOf": [{"type": "number"}, {"enum": list(_NONFINITE)}, {"type": "null"}]}

SCHEMAS: dict[str, dict] = {
    LOCATION_FIX: _object(LOCATION_FIX, "A navigation satellite fix for any Global Navigation Satellite System", {
        "timestamp": _time("Timestamp of the message"),
        "frame_id": {"type": "string", "description": "Frame for the sensor. Latitude and longitude readings "
                                                      "are at the origin of the frame."},
        "latitude": {"type": "number", "description": "Latitude in degrees"},
        "longitude": {"type": "number", "description": "Longitude in degrees"},
        "altitude": {"type": "number", "description": "Altitude in meters"},
        "position_covariance": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9,
                                "description": "Position covariance (m^2) defined relative to a tangential "
                                               "plane through the reported position. The components are East, "
                                               "North, and Up (ENU), in row-major order."},
        "position_covariance_type": _enum(
            "foxglove.PositionCovarianceType",
            "If `position_covariance` is available, `position_covariance_type` must be set to indicate the type "
            "of covariance.",
            [("UNKNOWN", 0, "Unknown position covariance type"),
             ("APPROXIMATED", 1, "Position covariance is approximated"),
             ("DIAGONAL_KNOWN", 2, "Position covariance is per-axis, so put it along the diagonal"),
             ("KNOWN", 3, "Position covariance of the fix is known")]),
        "color": {"title": "foxglove.Color", "description": "Color used to visualize the location",
                  "type": "object",
                  "properties": {c: {"type": "number", "description": f"{n} value between 0 and 1"}
                                 for c, n in (("r", "Red"), ("g", "Green"), ("b", "Blue"), ("a", "Alpha"))},
                  "required": ["r", "g", "b", "a"]},
    }, required=["timestamp", "frame_id", "latitude", "longitude", "altitude", "position_covariance",
                 "position_covariance_type"]),
    LOG: _object(LOG, "A log message", {
        "timestamp": _time("Timestamp of log message"),
        "level": _enum("foxglove.LogLevel", "Log level",
                       [("UNKNOWN", 0, "Unknown log level"), ("DEBUG", 1, "Debug log level"),
                        ("INFO", 2, "Info log level"), ("WARNING", 3, "Warning log level"),
                        ("ERROR", 4, "Error log level"), ("FATAL", 5, "Fatal log level")]),
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    }),
    FRAME_TRANSFORM: _object(FRAME_TRANSFORM, "A transform between two reference frames in 3D space", {
        "timestamp": _time("Timestamp of transform"),
        "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
        "child_frame_id": {"type": "string", "description": "Name of the child frame"},
        "translation": _xyz("foxglove.Vector3", "Translation component of the transform", "xyz"),
        "rotation": _xyz("foxglove.Quaternion", "Rotation component of the transform", "xyzw"),
    }),
    RAW_BYTES: _object(RAW_BYTES, "Bytes read from (rx) or written to (tx) one serial port, as they came", {
        "device": _string("Port name: gps, compass, roboteq0, roboteq1, …, rabbit"),
        "direction": {"enum": list(RAW_DIRECTIONS), "description": "rx: read from the port; tx: written to it"},
        "t_arrival": _number("Loop monotonic time (s) when the bytes were read or written", nullable=False),
        "data_base64": _string("The bytes, base64 (RFC 4648, with padding)"),
        "text": _string("The bytes for people: printable ASCII as is, \\r \\n \\t \\\\ escaped, others as \\xNN"),
        "length": _integer("Number of bytes", minimum=0),
    }),
    GPS_FIX_SCHEMA: _object(GPS_FIX_SCHEMA, "A decoded GPS fix with the receiver's quality figures", {
        "t_arrival": _number("Loop monotonic time (s) when the fix's last sentence arrived", nullable=False),
        "fix_time": _string("UTC time of the fix as the receiver reported it (ISO 8601 when the date is known)",
                            nullable=True),
        "latitude": _number("Latitude, degrees north"),
        "longitude": _number("Longitude, degrees east"),
        "altitude": _number("Altitude above mean sea level, m"),
        "quality": _integer("GGA fix quality: 0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float, …", minimum=0),
        "satellites": _integer("Satellites used", minimum=0, nullable=True),
        "hdop": _number("Horizontal dilution of precision"),
        "speed_mps": _number("Speed over ground, m/s"),
        "course_deg": _number("Course over ground, degrees clockwise from true north"),
    }, required=["t_arrival", "fix_time", "latitude", "longitude", "altitude", "quality", "satellites", "hdop",
                 "speed_mps", "course_deg"]),
    TRUTH: _object(TRUTH, "Where the mock vessel really is at a tick (lockstep runs on the mock only)", {
        "t": _number("Tick time, loop clock s", nullable=False),
        "p": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
              "description": "Pose [north m, east m, psi rad] of the centre of mass in the mission frame"},
        "nu": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
               "description": "Body velocity over ground [u m/s, v m/s, r rad/s]"},
    }),
    HEADING: _object(HEADING, "A compass heading as read", {
        "t_arrival": _number("Loop monotonic time (s) when the sentence arrived", nullable=False),
        "heading_deg": _number("Heading, degrees clockwise from north (as the compass sent it)"),
        "reference": {"enum": ["magnetic", "true"], "description": "North the heading is measured from"},
        "psi": _number("The same heading in the mission frame, radians (null if not converted)"),
    }),
    STATE_ESTIMATE_SCHEMA: _object(STATE_ESTIMATE_SCHEMA, "The estimator's state at a tick", {
        "t": _number("Tick time, loop monotonic s", nullable=False),
        "p": _numbers("Pose [north m, east m, psi rad] in the mission NED frame", 3),
        "nu": _numbers("Body velocity [u m/s, v m/s, r rad/s]", 3),
        "cov": _numbers("Covariance of (x, y, x_dot, y_dot, psi, r), 6x6 row-major, or null", 36, nullable=True),
        "position_age": _number("Seconds since the last accepted fix"),
        "heading_age": _number("Seconds since the last heading"),
    }),
    REFERENCE: _object(REFERENCE, "The desired trajectory sampled at a tick", {
        "t": _number("Tick time, loop monotonic s", nullable=False),
        "p_d": _numbers("Desired pose [north, east, psi]", 3),
        "p_d_dot": _numbers("Its first derivative", 3),
        "p_d_ddot": _numbers("Its second derivative", 3),
        "phase": _string("Phase of the plan (e.g. accelerate, coast, brake, hold)"),
        "leg": _integer("Index of the mission leg", minimum=0),
    }),
    TRACKING: _object(TRACKING, "Tracking errors, the control law's demand and the drag estimate", {
        "t": _number("Tick time, loop monotonic s", nullable=False),
        "e_p": _numbers("Pose error R^T(psi)(p - p_d)", 3),
        "e_nu": _numbers("Velocity error", 3),
        "e": _numbers("Combined error e_nu + K_p e_p", 3),
        "tau_net": _numbers("Net force and moment demanded [X N, Y N, N N m]", 3),
        "d_hat": _numbers("Drag estimate d_hat", 10),
        "adapted": _boolean("Whether d_hat was updated on this tick"),
        "hold": _string("Why thrust is held at zero, or null", nullable=True),
    }),
    ALLOCATION_SCHEMA: _object(ALLOCATION_SCHEMA, "The bounded thrust allocation of a tick", {
        "t": _number("Tick time, loop monotonic s", nullable=False),
        "tau": _numbers("Thrust per thruster, N"),
        "achieved": _numbers("Net force and moment the thrusts achieve", 3),
        "residual": _number("Norm of the unmet demand"),
        "saturated": {"type": "array", "items": {"type": "boolean"}, "description": "Thruster at a bound"},
        "iterations": _integer("Solver iterations", minimum=0),
        "status": _string("Solver status"),
        "solve_time_s": _number("Wall time of the solve, s"),
    }),
    MOTOR_COMMAND: _object(MOTOR_COMMAND, "Commands sent to the motor controllers", {
        "t": _number("Tick time, loop monotonic s", nullable=False),
        "tau_N": _numbers("Thrust asked of each thruster, N"),
        "commands": {"type": "array", "items": {"type": "integer"},
                     "description": "The integer command per thruster as sent (counts or permille)"},
        "wiring": _string("roboteq or rabbit"),
        "outputs": {"type": "array", "items": {"type": "string"},
                    "description": "Where each command went, e.g. roboteq0:A or rabbit:3"},
        "sequence": _integer("Command counter", minimum=0),
    }, required=["t", "tau_N", "commands", "wiring", "sequence"]),
    MOTOR_ACK: _object(MOTOR_ACK, "A motor controller's answer to a command", {
        "t_arrival": _number("Loop monotonic time (s) of the answer", nullable=False),
        "device": _string("Port name"),
        "ok": _boolean("Whether the controller accepted the command"),
        "detail": _string("What it answered, or what went wrong"),
    }),
    LOOP_TIMING_SCHEMA: _object(LOOP_TIMING_SCHEMA, "Timing of one control cycle", {
        "tick": _integer("Tick counter", minimum=0),
        "t_tick": _number("Scheduled tick time, loop monotonic s", nullable=False),
        "t_wall_start": _number("Monotonic time the cycle actually started, s"),
        "step_s": _number("Duration of the step computation, s"),
        "jitter_s": _number("Start minus scheduled time, s"),
        "overrun": _boolean("Whether the cycle missed its deadline"),
    }),
    STEP_INPUTS: _object(STEP_INPUTS, "What the step function received on one tick; replay --rerun feeds it back. "
                                      "Non-finite floats are the strings NaN, Infinity, -Infinity.", {
        "t": {**_EXACT, "description": "Tick time, loop monotonic s"},
        "fixes": {"type": "array", "description": "[t, north, east, quality, satellites|null, hdop|null]",
                  "items": {"type": "array", "minItems": 6, "maxItems": 6,
                            "prefixItems": [_EXACT, _EXACT, _EXACT, {"type": "integer"},
                                            {"type": ["integer", "null"]}, _EXACT_OR_NULL]}},
        "headings": {"type": "array", "description": "[t, psi]",
                     "items": {"type": "array", "minItems": 2, "maxItems": 2, "prefixItems": [_EXACT, _EXACT]}},
        "hold": _string("A reason from outside the step to zero thrust (overruns, a motor fault), or null",
                        nullable=True),
        "manual": _numbers("Joystick: the operator's demanded net force, body frame: surge N, sway N, yaw N·m "
                           "(absent when the tracking controller decides)", 3),
    }, required=["t", "fixes", "headings"]),
    PLAN: _object(PLAN, "The trajectory as planned at the start: what replay needs to rebuild the reference", {
        "t_start": _number("Loop time at which the reference starts, s", nullable=False),
        "start_pose": _numbers("Measured pose the plan starts from: north m, east m, heading rad", 3),
        "method": _string("Planner: feasible or paper"),
        "origin_lat": _number("Frame origin latitude, degrees"),
        "origin_lon": _number("Frame origin longitude, degrees"),
        "north": _string("The frame's x axis: true or magnetic north"),
        "declination_deg": _number("Magnetic declination, east positive, degrees"),
        "duration_s": _number("Planned mission time including holds, s"),
        "first_waypoint": _integer("Index of the mission waypoint the plan goes to first (a re-plan: > 0 "
                                   "when waypoints are behind)", minimum=0),
        "holds_s": _numbers("Hold time of each planned waypoint, s"),
        "disabled_thrusters": {"type": "array", "items": {"type": "integer", "minimum": 0},
                               "description": "Thrusters left out of the allocation (lost), 0-based"},
        "time_limit_s": _number("Mission time left at t_start, s (null: none)"),
        "reason": _string("Why this plan was made: the start, or a thruster loss"),
        "station_keeping": _boolean("The reference holds start_pose until the run is stopped (joystick h, "
                                    "--hold-at-end); absent otherwise"),
    }, required=("t_start", "start_pose", "method", "origin_lat", "origin_lon", "north", "declination_deg",
                 "duration_s")),
    SUMMARY: _object(SUMMARY, "Written once, when the run ends", {
        "duration_s": _number("Length of the run, s"),
        "reason": _string("Why the run ended"),
        "exit_code": _integer("The command's exit code", nullable=True),
        "counts": {"type": "object", "additionalProperties": {"type": "integer"},
                   "description": "Counters of the run (ticks, overruns, fixes rejected, …)"},
        "recorder": {"type": "object", "description": "The recorder's own counters",
                     "properties": {"messages_written": {"type": "integer"}, "dropped": {"type": "integer"},
                                    "rejected": {"type": "integer"}, "nonfinite_replaced": {"type": "integer"},
                                    "bytes_written": {"type": "integer"},
                                    "topics": {"type": "object", "additionalProperties": {"type": "integer"}},
                                    "error": {"type": ["string", "null"]}}},
        "clock": {"type": "string", "description": "The clock the run ran on: lockstep (a mock vessel's virtual "
                  "time) or wall"},
        "command_latency_s": {"type": "object", "description": "GPS epoch to the last command it changed reaching "
                              "its controller, by the line speeds (absent: no fix changed a command)",
                              "properties": {"median": {"type": "number"}, "max": {"type": "number"},
                                             "count": {"type": "integer"}}},
    }, required=["duration_s", "reason", "exit_code", "counts"]),
}
"""Schema name → JSON schema (draft 2020-12)."""


@lru_cache(maxsize=None)
def schema_bytes(name: str) -> bytes:
    """The JSON schema ``name`` as the bytes stored in the MCAP schema record."""
    return json.dumps(SCHEMAS[name], separators=(",", ":"), sort_keys=True).encode()


# --------------------------------------------------------------------------------------------------- builders

LOG_LEVELS = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
FRAME_NED = "ned"
FRAME_BODY = "base_link"
FRAME_GPS = "gps"


def stamp(t_ns: int) -> dict:
    """Foxglove ``time`` from integer nanoseconds."""
    t_ns = int(t_ns)
    if t_ns < 0:
        raise InputError(f"t_ns: expected nanoseconds >= 0, got {t_ns}")
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _finite(value: Any, name: str) -> float:
    x = float(value)
    if not math.isfinite(x):
        raise InputError(f"{name}: expected a finite number, got {x!r}")
    return x


def _opt(value: Any) -> float | None:
    """A float, or None for None and non-finite values (JSON has no NaN)."""
    if value is None:
        return None
    x = float(value)
    return x if math.isfinite(x) else None


def _floats(value: Any, name: str, n: int | None = None) -> list:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        raise ShapeError(f"{name}: expected shape ({'n' if n is None else n},), got {arr.shape}")
    return [x if math.isfinite(x) else None for x in arr.tolist()]


def location_fix(t_ns: int, lat: float, lon: float, alt: float | None = None, sigma_e: float | None = None,
                 sigma_n: float | None = None, sigma_u: float | None = None, *,
                 covariance_type: int | None = None, frame_id: str = FRAME_GPS) -> dict:
    """A ``foxglove.LocationFix``. With the three standard deviations (m) the covariance is their squares on the
    ENU diagonal, typed DIAGONAL_KNOWN (2) unless ``covariance_type`` says otherwise (e.g. 1 for a figure
    derived from HDOP); without them it is all zero and UNKNOWN (0). An unknown altitude is written as 0."""
    sig = (sigma_e, sigma_n, sigma_u)
    if any(s is None for s in sig):
        cov = [0.0] * 9
        kind = 0 if covariance_type is None else int(covariance_type)
    else:
        e, n, u = (_finite(s, name) for s, name in zip(sig, ("sigma_e", "sigma_n", "sigma_u")))
        cov = [e * e, 0.0, 0.0, 0.0, n * n, 0.0, 0.0, 0.0, u * u]
        kind = 2 if covariance_type is None else int(covariance_type)
    if kind not in (0, 1, 2, 3):
        raise InputError(f"covariance_type: expected 0, 1, 2 or 3, got {kind}")
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "latitude": _finite(lat, "lat"),
            "longitude": _finite(lon, "lon"), "altitude": 0.0 if alt is None else _finite(alt, "alt"),
            "position_covariance": cov, "position_covariance_type": kind}


def log_message(t_ns: int, level: int | str, text: str, *, name: str = "asvops", file: str = "",
                line: int = 0) -> dict:
    """A ``foxglove.Log``; ``level`` is 0-5 or a name (debug, info, warning, error, fatal)."""
    if isinstance(level, str):
        lv = LOG_LEVELS.get(level.lower())
        if lv is None:
            raise InputError(f"level: expected one of {', '.join(LOG_LEVELS)}, got {level!r}")
    else:
        lv = int(level)
        if not 0 <= lv <= 5:
            raise InputError(f"level: expected 0..5, got {level!r}")
    return {"timestamp": stamp(t_ns), "level": lv, "message": str(text), "name": name, "file": file,
            "line": int(line)}


def frame_transform(t_ns: int, north: float, east: float, psi: float, *, parent_frame_id: str = FRAME_NED,
                    child_frame_id: str = FRAME_BODY) -> dict:
    """A ``foxglove.FrameTransform`` of the vessel in the NED mission frame: a rotation by ψ (rad, clockwise
    from north seen from above) about the down axis."""
    half = 0.5 * _finite(psi, "psi")
    return {"timestamp": stamp(t_ns), "parent_frame_id": parent_frame_id, "child_frame_id": child_frame_id,
            "translation": {"x": _finite(north, "north"), "y": _finite(east, "east"), "z": 0.0},
            "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)}}


_PRINTABLE = [chr(b) if 0x20 <= b < 0x7F else f"\\x{b:02x}" for b in range(256)]
_PRINTABLE[ord("\\")] = "\\\\"
_PRINTABLE[ord("\r")] = "\\r"
_PRINTABLE[ord("\n")] = "\\n"
_PRINTABLE[ord("\t")] = "\\t"


def printable(data: bytes) -> str:
    """``data`` for people: printable ASCII as is, ``\\r \\n \\t \\\\`` escaped, other bytes as ``\\xNN``."""
    return "".join([_PRINTABLE[b] for b in data])


def raw_bytes(device: str, direction: str, t_arrival: float, data: bytes) -> dict:
    """An ``asvops.RawBytes`` (publish it on ``raw_topic(device, direction)``)."""
    data = bytes(data)
    return {"device": device, "direction": direction, "t_arrival": float(t_arrival),
            "data_base64": base64.b64encode(data).decode("ascii"), "text": printable(data), "length": len(data)}


def raw_data(message: Mapping) -> bytes:
    """The bytes of an ``asvops.RawBytes`` message."""
    return base64.b64decode(message["data_base64"], validate=True)


def gps_fix(t_arrival: float, latitude: float | None, longitude: float | None, altitude: float | None = None, *,
            quality: int = 1, satellites: int | None = None, hdop: float | None = None,
            speed_mps: float | None = None, course_deg: float | None = None, fix_time: str | None = None) -> dict:
    """An ``asvops.GpsFix``: everything the receiver said about one fix."""
    return {"t_arrival": float(t_arrival), "fix_time": fix_time, "latitude": _opt(latitude),
            "longitude": _opt(longitude), "altitude": _opt(altitude), "quality": int(quality),
            "satellites": None if satellites is None else int(satellites), "hdop": _opt(hdop),
            "speed_mps": _opt(speed_mps), "course_deg": _opt(course_deg)}


def mock_truth(t: float, pose: Sequence[float], nu: Sequence[float]) -> dict:
    """An ``asvops.MockTruth``."""
    return {"t": float(t), "p": [float(x) for x in pose], "nu": [float(x) for x in nu]}


def heading(t_arrival: float, heading_deg: float, reference: str = "magnetic", psi: float | None = None) -> dict:
    """An ``asvops.Heading``."""
    if reference not in ("magnetic", "true"):
        raise InputError(f"reference: expected 'magnetic' or 'true', got {reference!r}")
    return {"t_arrival": float(t_arrival), "heading_deg": _opt(heading_deg), "reference": reference,
            "psi": _opt(psi)}


def state_estimate(t: float, p: Any, nu: Any, cov: Any, position_age: float, heading_age: float) -> dict:
    """An ``asvops.StateEstimate``; ``cov`` is a 6×6 array (or 36 numbers) or None."""
    c = None
    if cov is not None:
        arr = np.asarray(cov, dtype=np.float64)
        if arr.size != 36 or arr.shape not in ((6, 6), (36,)):
            raise ShapeError(f"cov: expected shape (6, 6), got {arr.shape}")
        c = _floats(arr.ravel(), "cov", 36)
    return {"t": float(t), "p": _floats(p, "p", 3), "nu": _floats(nu, "nu", 3), "cov": c,
            "position_age": _opt(position_age), "heading_age": _opt(heading_age)}


def reference(t: float, p_d: Any, p_d_dot: Any, p_d_ddot: Any, phase: str, leg: int) -> dict:
    """An ``asvops.Reference``; ``phase`` may be an enum (its ``value`` or name is written)."""
    ph = getattr(phase, "value", phase)
    return {"t": float(t), "p_d": _floats(p_d, "p_d", 3), "p_d_dot": _floats(p_d_dot, "p_d_dot", 3),
            "p_d_ddot": _floats(p_d_ddot, "p_d_ddot", 3), "phase": str(ph), "leg": int(leg)}


def tracking(t: float, e_p: Any, e_nu: Any, e: Any, tau_net: Any, d_hat: Any, adapted: bool,
             hold: str | None) -> dict:
    """An ``asvops.Tracking``."""
    return {"t": float(t), "e_p": _floats(e_p, "e_p", 3), "e_nu": _floats(e_nu, "e_nu", 3),
            "e": _floats(e, "e", 3), "tau_net": _floats(tau_net, "tau_net", 3),
            "d_hat": _floats(d_hat, "d_hat", 10), "adapted": bool(adapted),
            "hold": None if hold is None else str(hold)}


def allocation(t: float, tau: Any, achieved: Any, residual: float, saturated: Any, iterations: int, status: Any,
               solve_time_s: float) -> dict:
    """An ``asvops.Allocation``."""
    tau_l = _floats(tau, "tau")
    sat = [bool(s) for s in np.asarray(saturated).ravel().tolist()]
    if len(sat) != len(tau_l):
        raise ShapeError(f"saturated: expected shape ({len(tau_l)},) like tau, got ({len(sat)},)")
    return {"t": float(t), "tau": tau_l, "achieved": _floats(achieved, "achieved", 3), "residual": _opt(residual),
            "saturated": sat, "iterations": int(iterations), "status": str(getattr(status, "value", status)),
            "solve_time_s": _opt(solve_time_s)}


def motor_command(t: float, tau_n: Any, commands: Any, wiring: str, sequence: int,
                  outputs: Sequence[str] | None = None) -> dict:
    """An ``asvops.MotorCommand``: per thruster the thrust asked for and the integer sent."""
    tau_l = _floats(tau_n, "tau_n")
    cmd = [int(c) for c in np.asarray(commands).ravel().tolist()]
    if len(cmd) != len(tau_l):
        raise ShapeError(f"commands: expected shape ({len(tau_l)},) like tau_n, got ({len(cmd)},)")
    out = {"t": float(t), "tau_N": tau_l, "commands": cmd, "wiring": str(wiring), "sequence": int(sequence)}
    if outputs is not None:
        out["outputs"] = [str(o) for o in outputs]
    return out


def motor_ack(t_arrival: float, device: str, ok: bool, detail: str = "") -> dict:
    """An ``asvops.MotorAck``."""
    return {"t_arrival": float(t_arrival), "device": str(device), "ok": bool(ok), "detail": str(detail)}


def loop_timing(tick: int, t_tick: float, t_wall_start: float, step_s: float, jitter_s: float,
                overrun: bool) -> dict:
    """An ``asvops.LoopTiming``."""
    return {"tick": int(tick), "t_tick": float(t_tick), "t_wall_start": _opt(t_wall_start), "step_s": _opt(step_s),
            "jitter_s": _opt(jitter_s), "overrun": bool(overrun)}


def _exact(x: Any) -> float | str:
    x = float(x)
    if math.isfinite(x):
        return x
    return "NaN" if x != x else ("Infinity" if x > 0 else "-Infinity")


def _unexact(x: Any) -> float:
    if isinstance(x, str):
        if x not in _NONFINITE:
            raise InputError(f"expected a number or one of {_NONFINITE}, got {x!r}")
        return float(x.replace("Infinity", "inf"))
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise InputError(f"expected a number, got {x!r}")
    return float(x)


def _field(item: Any, name: str, index: int) -> Any:
    return getattr(item, name) if hasattr(item, name) else item[index]


def step_inputs(t: float, fixes: Iterable[Any] = (), headings: Iterable[Any] = (), hold: str | None = None,
                manual: Sequence[float] | None = None) -> dict:
    """An ``asvops.StepInputs``. ``fixes`` are objects with ``t, north, east, quality, satellites, hdop`` (the
    runtime's ``Fix``) or sequences in that order; ``headings`` have ``t, psi``. Floats are kept exactly
    (non-finite ones as strings, see the module docstring)."""
    fx = []
    for f in fixes:
        sats = _field(f, "satellites", 4)
        hdop = _field(f, "hdop", 5)
        fx.append([_exact(_field(f, "t", 0)), _exact(_field(f, "north", 1)), _exact(_field(f, "east", 2)),
                   int(_field(f, "quality", 3)), None if sats is None else int(sats),
                   None if hdop is None else _exact(hdop)])
    hd = [[_exact(_field(h, "t", 0)), _exact(_field(h, "psi", 1))] for h in headings]
    out = {"t": _exact(t), "fixes": fx, "headings": hd, "hold": hold}
    if manual is not None:
        out["manual"] = [float(x) for x in manual]
    return out


def decode_step_inputs(message: Mapping) -> tuple[float, list[tuple], list[tuple]]:
    """Undo :func:`step_inputs`: ``(t, [(t, north, east, quality, satellites, hdop)…], [(t, psi)…])`` with every
    float as the step saw it."""
    try:
        fixes = [(_unexact(f[0]), _unexact(f[1]), _unexact(f[2]), int(f[3]), None if f[4] is None else int(f[4]),
                  None if f[5] is None else _unexact(f[5])) for f in message["fixes"]]
        headings = [(_unexact(h[0]), _unexact(h[1])) for h in message["headings"]]
        return _unexact(message["t"]), fixes, headings
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise InputError(f"not an {STEP_INPUTS} message: {exc}") from None


def run_summary(duration_s: float | None, reason: str, exit_code: int | None,
                counts: Mapping[str, int] | None = None) -> dict:
    """An ``asvops.Summary`` as the loop knows it; the recorder adds its own counters when it writes it."""
    return {"duration_s": _opt(duration_s), "reason": str(reason),
            "exit_code": None if exit_code is None else int(exit_code),
            "counts": {str(k): int(v) for k, v in (counts or {}).items()}}


def plan(t_start: float, start_pose: Any, method: str, origin_lat: float, origin_lon: float, north: str,
         declination_deg: float, duration_s: float, *, first_waypoint: int = 0,
         holds_s: Iterable[float] | None = None, disabled_thrusters: Iterable[int] = (),
         time_limit_s: float | None = None, reason: str = "start", station_keeping: bool = False) -> dict:
    """An ``asvops.Plan``: the measured start pose and frame the run's reference was planned from; a re-plan
    (a thruster lost) adds which waypoints and holds remain, the thrusters left out and the time left."""
    out = {"t_start": float(t_start), "start_pose": _floats(start_pose, "start_pose", 3), "method": str(method),
           "origin_lat": _opt(origin_lat), "origin_lon": _opt(origin_lon), "north": str(north),
           "declination_deg": _opt(declination_deg), "duration_s": _opt(duration_s),
           "first_waypoint": int(first_waypoint), "disabled_thrusters": sorted(int(i) for i in disabled_thrusters),
           "time_limit_s": None if time_limit_s is None or not math.isfinite(time_limit_s) else float(time_limit_s),
           "reason": str(reason)}
    if holds_s is not None:
        out["holds_s"] = _floats(list(holds_s), "holds_s")
    if station_keeping:
        out["station_keeping"] = True
    return out

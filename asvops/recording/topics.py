"""Topic names, their JSON schemas, and builders that turn plain Python values into messages.

Every message in an asvops recording is a JSON object (MCAP ``message_encoding="json"``) described by a JSON
schema (``schema encoding="jsonschema"``), so any MCAP tool and Foxglove can open a run. Where Foxglove has a
well-known schema the recording uses it under its exact name and field names (``foxglove.LocationFix``,
``foxglove.Log``, ``foxglove.FrameTransform``, and for the Map and the 3D panel ``foxglove.GeoJSON``,
``foxglove.FrameTransforms``, ``foxglove.SceneUpdate``); the rest are ``asvops.*`` schemas defined here.

Portable schemas. Foxglove Studio and Lichtblick (the fork of its open-source version) turn a JSON schema into
message definitions with a small parser that refuses a whole channel over one field it does not read. Every schema
here therefore keeps to the subset that parser reads: each property has exactly one ``type`` of ``boolean``,
``string`` (plain, or ``contentEncoding: "base64"`` for raw bytes, shown as bytes), ``number``, ``integer``,
``object`` (with ``properties``) or ``array`` whose ``items`` have one such type other than ``array`` (so a
list of tuples is a list of objects with named fields); enumerations are ``oneOf`` of numeric ``const``
with a ``title``. No ``null`` type, no type lists, no ``enum``/``anyOf``/``prefixItems`` (a string with a
fixed set of values says so in its ``pattern``). tests/recording/test_portable.py checks these rules on the
schemas of a real recording.

Times. The MCAP log time of every message is an integer in nanoseconds, on whatever epoch the loop chose for
its recorder clock (wall-clock UTC, so Foxglove shows real dates). Foxglove ``timestamp`` fields carry the same
time as ``{sec, nsec}``. Fields named ``t``/``t_tick``/``t_arrival`` are the loop's monotonic seconds (the time
base of the step function), recorded exactly as the step saw them.

Frames. The pose is published in the mission's North-East-Down frame (``ned``), as the rest of asvops uses it:
translation (north, east, 0) and a rotation of ψ about the down axis, q = (0, 0, sin ψ/2, cos ψ/2), for the
body frame ``base_link`` (forward, starboard, down), on ``/state/pose`` every tick. The transform tree is

    enu ─► ned ─► base_link ─► gps, thruster/<name> (one per thruster)

``enu`` (x east, y north, z up) is its root only so that Foxglove's 3D panel, whose camera takes +z as up,
shows the vessel from above with north up (NED is right-handed too, but drawn as the root it is seen from
below). ``/tf_static`` holds the fixed transforms: enu → ned, the half turn about (1, 1, 0)/√2,
q = (√½, √½, 0, 0), which maps north to y, east to x and down to −z; base_link → gps at the profile's lever
arm; base_link → each thruster at (r cos θ, r sin θ, 0), turned by α about the down axis so that its x axis
is the thrust direction. No number the loop computes is converted to ENU: everything is in ``ned`` and the
body frame, which keeps the file's numbers identical to the loop's. ``foxglove.LocationFix`` is the exception
required by its definition: its covariance is East-North-Up.

The Map and the 3D panel. ``/map/estimate`` and ``/map/reference`` (``foxglove.LocationFix``) are the estimate
and the reference converted back to latitude/longitude with the run's frame, ``/map/plan``
(``foxglove.GeoJSON``) the plan (legs, waypoints, tolerance circles, the geofence) as written with each plan,
``/scene/vessel`` (``foxglove.SceneUpdate``) the vessel for the 3D panel; :mod:`asvops.runtime.views` makes
them, :mod:`asvops.recording.visuals` has their schemas (Foxglove's own) and builders.

Plotting. The quantities people plot are also written as objects with named numeric fields, units in the
name and the schema's description, so Foxglove's Plot panel addresses them by name:
``/control/tracking.error.north_m``, ``.force.surge_N``, ``.drag.X_u``; ``/allocation.thrusters[2].thrust_N``,
``.saturated_count``; ``/motors/command.thrusters[0].command``; ``/loop/timing.step_s``. The arrays the
replay and analysis code reads (``e_p``, ``tau_net``, ``d_hat``, ``tau_N``, …) are kept alongside.

Numbers. Every message is strict JSON (RFC 8259): JSON has no NaN or infinity, Python's ``json`` would
write the non-JSON tokens ``NaN``/``Infinity`` and JavaScript's ``JSON.parse`` (Foxglove's reader) refuses
them. So a number that is missing or not finite is left out (its key is absent, and never ``required``); a
numeric array with a non-finite entry is left out as a whole (its named-field twin, where there is one,
keeps the finite entries); numeric arrays never hold ``null``. Where a Foxglove schema needs the number the
builders refuse a non-finite value. ``asvops.StepInputs`` must give back exactly what the step saw (``replay
--rerun``): its finite floats are JSON numbers, which ``json`` writes with ``repr`` (the shortest text that
reads back to the same double, ``-0.0`` included) and reads back bit for bit; a non-finite float is left out
of its number field and written instead in the object's ``nonfinite`` sub-object as the string ``"NaN"``,
``"Infinity"`` or ``"-Infinity"`` under the same name (``{"north": ..., "nonfinite": {"east": "NaN"}}``).
:func:`decode_step_inputs` reverses it (and still reads the older list-of-lists form).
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

from asvops.core.model import DRAG_NAMES, wrap_angle
from asvops.errors import InputError, ShapeError
from asvops.recording import visuals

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
MAP_ESTIMATE = "/map/estimate"
MAP_REFERENCE = "/map/reference"
MAP_PLAN = "/map/plan"
TF_STATIC = "/tf_static"
SCENE_VESSEL = "/scene/vessel"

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
GEOJSON = visuals.GEOJSON
FRAME_TRANSFORMS = visuals.FRAME_TRANSFORMS
SCENE_UPDATE = visuals.SCENE_UPDATE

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
    MAP_ESTIMATE: LOCATION_FIX,
    MAP_REFERENCE: LOCATION_FIX,
    MAP_PLAN: GEOJSON,
    TF_STATIC: FRAME_TRANSFORMS,
    SCENE_VESSEL: SCENE_UPDATE,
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
# Small builders for schema fragments, all in the portable subset (module docstring); the Foxglove ones follow
# the published definitions field by field.

def _number(description: str) -> dict:
    return {"type": "number", "description": description}


def _integer(description: str, *, minimum: int | None = None) -> dict:
    out: dict[str, Any] = {"type": "integer", "description": description}
    if minimum is not None:
        out["minimum"] = minimum
    return out


def _string(description: str, *, pattern: str | None = None) -> dict:
    out: dict[str, Any] = {"type": "string", "description": description}
    if pattern is not None:
        out["pattern"] = pattern
    return out


def _choice(description: str, values: Sequence[str]) -> dict:
    """A string from a fixed set: a plain string whose ``pattern`` admits exactly ``values`` (words, no
    regex metacharacters, so the pattern means the same in every regex dialect)."""
    assert all(re.fullmatch(r"[A-Za-z_-]+", v) for v in values), values
    return _string(f"{description} ({' or '.join(values)})", pattern="^(" + "|".join(values) + ")$")


def _boolean(description: str) -> dict:
    return {"type": "boolean", "description": description}


def _numbers(description: str, n: int | None = None) -> dict:
    out: dict[str, Any] = {"type": "array", "items": {"type": "number"}, "description": description}
    if n is not None:
        out["minItems"] = out["maxItems"] = n
    return out


def _named(title: str, description: str, fields: Sequence[tuple[str, str]]) -> dict:
    """An object of named numbers (for plots); a component that is not finite is left out, so none is required."""
    return {"title": title, "description": description, "type": "object",
            "properties": {k: _number(d) for k, d in fields}}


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


def _nonfinite(title: str, fields: Sequence[str]) -> dict:
    """The ``nonfinite`` sub-object of ``asvops.StepInputs``: the float fields that were not finite."""
    return {"title": title, "type": "object",
            "description": "The float fields of this object that were not finite, as text; such a field is left "
                           "out of the object itself (JSON has no NaN or infinity)",
            "properties": {f: _choice(f"{f}, not finite", _NONFINITE) for f in fields}}


_FORCE = (("surge_N", "X: surge force, N (body frame, forward positive)"),
          ("sway_N", "Y: sway force, N (body frame, starboard positive)"),
          ("yaw_Nm", "N: yaw moment, N·m (clockwise seen from above positive)"))
_DRAG_UNITS = {"X_u": "N·s/m", "Y_v": "N·s/m", "Y_r": "N·s", "N_v": "N·s", "N_r": "N·m·s", "X_uu": "N·s²/m²",
               "Y_vv": "N·s²/m²", "Y_vr": "N·s²/m", "N_vv": "N·s²/m", "N_vr": "N·s²"}
_DRAG = tuple((name, f"{name}, {_DRAG_UNITS[name]}") for name in DRAG_NAMES)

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
        "direction": _choice("rx: read from the port; tx: written to it", RAW_DIRECTIONS),
        "t_arrival": _number("Loop monotonic time when the bytes were read or written, s"),
        "data_base64": {"type": "string", "contentEncoding": "base64",
                        "description": "The bytes, base64 (RFC 4648, with padding)"},
        "text": _string("The bytes for people: printable ASCII as is, \\r \\n \\t \\\\ escaped, others as \\xNN"),
        "length": _integer("Number of bytes", minimum=0),
    }),
    GPS_FIX_SCHEMA: _object(GPS_FIX_SCHEMA, "A decoded GPS fix with the receiver's quality figures; a figure the "
                                            "receiver did not give is left out", {
        "t_arrival": _number("Loop monotonic time when the fix's last sentence arrived, s"),
        "fix_time": _string("UTC time of the fix as the receiver reported it (ISO 8601 when the date is known)"),
        "latitude": _number("Latitude, degrees north"),
        "longitude": _number("Longitude, degrees east"),
        "altitude": _number("Altitude above mean sea level, m"),
        "quality": _integer("GGA fix quality: 0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float, …", minimum=0),
        "satellites": _integer("Satellites used", minimum=0),
        "hdop": _number("Horizontal dilution of precision"),
        "speed_mps": _number("Speed over ground, m/s"),
        "course_deg": _number("Course over ground, degrees clockwise from true north"),
        "std_lat_m": _number("The receiver's 1-sigma latitude error (GST), m"),
        "std_lon_m": _number("The receiver's 1-sigma longitude error (GST), m"),
        "std_alt_m": _number("The receiver's 1-sigma altitude error (GST), m"),
        "ellipse": _named("asvops.ErrorEllipse", "The receiver's 1-sigma horizontal error ellipse (GST)", (
            ("major_m", "Semi-major axis, m"), ("minor_m", "Semi-minor axis, m"),
            ("orientation_deg", "Orientation of the semi-major axis, degrees clockwise from true north"))),
        "sentences": {"type": "array", "items": {"type": "string"},
                      "description": "The sentence types the epoch was merged from, in arrival order"},
    }, required=["t_arrival", "quality"]),
    TRUTH: _object(TRUTH, "Where the mock vessel really is at a tick (lockstep runs on the mock only)", {
        "t": _number("Tick time, loop clock s"),
        "p": _numbers("Pose [north m, east m, psi rad] of the centre of mass in the mission frame", 3),
        "nu": _numbers("Body velocity over ground [u m/s, v m/s, r rad/s]", 3),
    }, required=["t"]),
    HEADING: _object(HEADING, "A compass heading as read", {
        "t_arrival": _number("Loop monotonic time when the sentence arrived, s"),
        "heading_deg": _number("Heading, degrees clockwise from north (as the compass sent it)"),
        "reference": _choice("North the heading is measured from", ("magnetic", "true")),
        "psi": _number("The same heading in the mission frame, rad (absent if not converted)"),
        "mode": _choice("The THS sentence's mode: A autonomous, E estimated (dead reckoning); absent for "
                        "sentences without one", ("A", "E")),
    }, required=["t_arrival", "reference"]),
    STATE_ESTIMATE_SCHEMA: _object(STATE_ESTIMATE_SCHEMA, "The estimator's state at a tick", {
        "t": _number("Tick time, loop monotonic s"),
        "p": _numbers("Pose [north m, east m, psi rad] in the mission NED frame", 3),
        "nu": _numbers("Body velocity [u m/s, v m/s, r rad/s]", 3),
        "cov": _numbers("Covariance of (x, y, x_dot, y_dot, psi, r), 6x6 row-major (absent: the estimator "
                        "has none)", 36),
        "position_age": _number("Time since the last accepted fix, s (absent before the first)"),
        "heading_age": _number("Time since the last heading, s (absent before the first)"),
    }, required=["t"]),
    REFERENCE: _object(REFERENCE, "The desired trajectory sampled at a tick", {
        "t": _number("Tick time, loop monotonic s"),
        "t_plan": _number("Time on the plan: s since the plan in force began (a re-plan starts again at 0)"),
        "p_d": _numbers("Desired pose [north m, east m, psi rad]", 3),
        "p_d_dot": _numbers("Its first derivative [m/s, m/s, rad/s]", 3),
        "p_d_ddot": _numbers("Its second derivative [m/s², m/s², rad/s²]", 3),
        "phase": _string("Phase of the plan (e.g. accelerate, coast, brake, hold)"),
        "leg": _integer("Index of the mission leg", minimum=0),
    }, required=["t", "phase", "leg"]),
    TRACKING: _object(TRACKING, "Tracking errors, the control law's demand and the drag estimate", {
        "t": _number("Tick time, loop monotonic s"),
        "error": _named("asvops.PoseError", "Tracking error p - p_d: estimate minus reference in the mission "
                        "NED frame (what the run summary's errors are made of)", (
                            ("north_m", "North error, m"), ("east_m", "East error, m"),
                            ("heading_deg", "Heading error wrapped to (-180, 180], degrees"))),
        "force": _named("asvops.Wrench", "tau_net: the net force and moment the control law demands, body frame",
                        _FORCE),
        "drag": _named("asvops.Drag", "d_hat: the adaptive drag estimate after this tick's update, the ten "
                       "coefficients of D(nu) nu = V(nu) d", _DRAG),
        "e_p": _numbers("Pose error R^T(psi)(p - p_d), body frame [m, m, rad]", 3),
        "e_nu": _numbers("Velocity error nu - R^T(psi) p_d_dot [m/s, m/s, rad/s]", 3),
        "e": _numbers("Combined error e_nu + K_p e_p", 3),
        "tau_net": _numbers("Net force and moment demanded [X N, Y N, N N·m] (also in force)", 3),
        "d_hat": _numbers("Drag estimate d_hat in the order " + ", ".join(DRAG_NAMES) + " (also in drag)", 10),
        "adapted": _boolean("Whether d_hat was updated on this tick"),
        "hold": _string("Why thrust is held at zero (absent: it is not)"),
    }, required=["t", "adapted"]),
    ALLOCATION_SCHEMA: _object(ALLOCATION_SCHEMA, "The bounded thrust allocation of a tick", {
        "t": _number("Tick time, loop monotonic s"),
        "thrusters": {"type": "array", "description": "Per thruster, in the profile's order (thrusters[0] is the "
                      "profile's first)",
                      "items": {"title": "asvops.AllocatedThrust", "type": "object", "properties": {
                          "thrust_N": _number("Thrust the allocation gives it, N"),
                          "saturated": _boolean("Whether it is at a bound")}}},
        "saturated_count": _integer("Number of thrusters at a bound", minimum=0),
        "achieved_force": _named("asvops.Wrench", "The net force and moment the thrusts achieve, body frame",
                                 _FORCE),
        "tau": _numbers("Thrust per thruster, N"),
        "achieved": _numbers("Net force and moment the thrusts achieve [X N, Y N, N N·m]", 3),
        "residual": _number("Norm of the unmet demand |tau_net - B tau| (N and N·m mixed)"),
        "saturated": {"type": "array", "items": {"type": "boolean"}, "description": "Thruster at a bound"},
        "iterations": _integer("Solver iterations", minimum=0),
        "status": _string("Solver status"),
        "solve_time_s": _number("Wall time of the solve, s"),
    }, required=["t", "saturated", "saturated_count", "iterations", "status"]),
    MOTOR_COMMAND: _object(MOTOR_COMMAND, "Commands sent to the motor controllers", {
        "t": _number("Tick time, loop monotonic s"),
        "thrusters": {"type": "array", "description": "Per thruster, in the profile's order",
                      "items": {"title": "asvops.ThrusterCommand", "type": "object", "properties": {
                          "thrust_N": _number("Thrust asked of it, N"),
                          "command": _integer("The integer sent (counts or permille)"),
                          "output": _string("Where it went, e.g. roboteq0:A or rabbit:3")},
                                "required": ["command"]}},
        "tau_N": _numbers("Thrust asked of each thruster, N"),
        "commands": {"type": "array", "items": {"type": "integer"},
                     "description": "The integer command per thruster as sent (counts or permille)"},
        "wiring": _string("roboteq or rabbit"),
        "outputs": {"type": "array", "items": {"type": "string"},
                    "description": "Where each command went, e.g. roboteq0:A or rabbit:3"},
        "sequence": _integer("Command counter", minimum=0),
    }, required=["t", "thrusters", "commands", "wiring", "sequence"]),
    MOTOR_ACK: _object(MOTOR_ACK, "A motor controller's answer to a command", {
        "t_arrival": _number("Loop monotonic time of the answer, s"),
        "device": _string("Port name"),
        "ok": _boolean("Whether the controller accepted the command"),
        "detail": _string("What it answered, or what went wrong"),
    }),
    LOOP_TIMING_SCHEMA: _object(LOOP_TIMING_SCHEMA, "Timing of one control cycle", {
        "tick": _integer("Tick counter", minimum=0),
        "t_tick": _number("Scheduled tick time, loop monotonic s"),
        "t_wall_start": _number("Time the cycle actually started, loop monotonic s"),
        "step_s": _number("Duration of the step computation, wall time, s"),
        "step_cpu_s": _number("CPU time of the loop's thread in the step, s: the wall time less what other threads "
                              "and processes ran meanwhile"),
        "jitter_s": _number("Start minus scheduled time, s"),
        "overrun": _boolean("Whether the cycle missed its deadline"),
    }, required=["tick", "t_tick", "overrun"]),
    STEP_INPUTS: _object(STEP_INPUTS, "What the step function received on one tick; replay --rerun feeds it back "
                                      "bit for bit. A float that is not finite is left out of its field and "
                                      "given as text in the object's nonfinite sub-object.", {
        "t": _number("Tick time, loop monotonic s"),
        "nonfinite": _nonfinite("asvops.StepInputs.nonfinite", ("t",)),
        "fixes": {"type": "array", "description": "The position fixes that arrived since the last tick",
                  "items": {"title": "asvops.StepFix", "type": "object", "properties": {
                      "t": _number("Arrival time, loop monotonic s"),
                      "north": _number("North in the mission frame, m"),
                      "east": _number("East in the mission frame, m"),
                      "quality": _integer("GGA fix quality"),
                      "satellites": _integer("Satellites used (absent: not reported)"),
                      "hdop": _number("Horizontal dilution of precision (absent: not reported)"),
                      "sigma_north": _number("The receiver's own standard deviation north, m, from GST (absent: "
                                             "not reported)"),
                      "sigma_east": _number("The receiver's own standard deviation east, m, from GST (absent: "
                                            "not reported)"),
                      "nonfinite": _nonfinite("asvops.StepFix.nonfinite",
                                              ("t", "north", "east", "hdop", "sigma_north", "sigma_east")),
                  }, "required": ["quality"]}},
        "headings": {"type": "array", "description": "The headings that arrived since the last tick",
                     "items": {"title": "asvops.StepHeading", "type": "object", "properties": {
                         "t": _number("Arrival time, loop monotonic s"),
                         "psi": _number("Heading in the mission frame, rad"),
                         "nonfinite": _nonfinite("asvops.StepHeading.nonfinite", ("t", "psi")),
                     }}},
        "hold": _string("A reason from outside the step to zero thrust (overruns, a motor fault); absent: none"),
        "manual": _numbers("Joystick: the operator's demanded net force, body frame: surge N, sway N, yaw N·m "
                           "(absent when the tracking controller decides)", 3),
    }, required=["fixes", "headings"]),
    PLAN: _object(PLAN, "The trajectory as planned at the start: what replay needs to rebuild the reference", {
        "t_start": _number("Loop time at which the reference starts, s"),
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
        "time_limit_s": _number("Mission time left at t_start, s (absent: none)"),
        "reason": _string("Why this plan was made: the start, or a thruster loss"),
        "station_keeping": _boolean("The reference holds start_pose until the run is stopped (joystick h, "
                                    "--hold-at-end); absent otherwise"),
    }, required=("t_start", "start_pose", "method", "north", "first_waypoint", "disabled_thrusters", "reason")),
    SUMMARY: _object(SUMMARY, "Written once, when the run ends; what is not known is left out", {
        "duration_s": _number("Length of the run, s"),
        "reason": _string("Why the run ended"),
        "exit_code": _integer("The command's exit code"),
        "outcome": _string("The exit code in one word: completed, aborted, preflight_failed, out_of_tolerance, "
                           "stopped"),
        "counts": {"type": "object", "additionalProperties": {"type": "integer"},
                   "description": "Counters of the run (cycles, missed cycles, …)",
                   "properties": {"cycles": _integer("Control cycles run", minimum=0),
                                  "missed_cycles": _integer("Cycles that missed their deadline", minimum=0)}},
        "cycles": _integer("Control cycles run", minimum=0),
        "missed_cycles": _integer("Cycles that missed their deadline", minimum=0),
        **{key: _named("asvops.AxisErrors", f"{what} of the tracking error (estimate minus reference) per axis",
                       (("north", "North, m"), ("east", "East, m"), ("heading", "Heading, degrees")))
           for key, what in (("max_abs_error", "Largest absolute value"), ("rms_error", "Root mean square"),
                             ("final_abs_error", "Absolute mean over the last seconds"))},
        "within_tolerance": _boolean("Whether the final error is within the mission's tolerance"),
        "saturated_fraction": _number("Fraction of cycles with a thruster at a bound"),
        "hold_fraction": _number("Fraction of cycles with thrust held at zero"),
        "faults": {"type": "array", "items": {"type": "string"}, "description": "What went wrong, once each"},
        "recording": _string("The recording's path"),
        "recording_bytes": _integer("Its size just before this summary, with every message (the summary, index and "
                                    "footer follow)", minimum=0),
        "clock": _string("The clock the run ran on: lockstep (a mock vessel's virtual time) or wall"),
        "command_latency_s": {"type": "object", "description": "GPS epoch to the last command it changed reaching "
                              "its controller, by the line speeds (absent: no fix changed a command)",
                              "properties": {"median": _number("Median, s"), "max": _number("Largest, s"),
                                             "count": _integer("Fixes counted", minimum=0)}},
        "recorder": {"type": "object", "description": "The recorder's own counters",
                     "properties": {"messages_written": _integer("Messages written", minimum=0),
                                    "dropped": _integer("Messages lost to a full queue", minimum=0),
                                    "rejected": _integer("Messages refused (unknown topic, bad time, not JSON)",
                                                         minimum=0),
                                    "nonfinite_replaced": _integer("Messages whose non-finite numbers the recorder "
                                                                   "had to write as null", minimum=0),
                                    "bytes_written": _integer("Message bytes written", minimum=0),
                                    "late": _integer("Messages handed over later than the reorder window, "
                                                     "written out of log-time order", minimum=0),
                                    "max_lateness_s": _number("How far the latest of them was out of order, s "
                                                              "of log time"),
                                    "topics": {"type": "object", "additionalProperties": {"type": "integer"},
                                               "description": "Messages written per topic"},
                                    "error": _string("Why writing failed (absent: it did not)")}},
        "comparison": {"type": "object", "description": "A rerun's recording (replay log --rerun --out): how the "
                                                        "rerun compares with the recording it reran"},
    }, required=["duration_s", "reason", "counts"]),
    **visuals.SCHEMAS,  # the Map's plan, the transform tree, the 3D scene: Foxglove's own definitions
}
"""Schema name → JSON schema (draft 2020-12)."""


@lru_cache(maxsize=None)
def schema_bytes(name: str) -> bytes:
    """The JSON schema ``name`` as the bytes stored in the MCAP schema record."""
    return json.dumps(SCHEMAS[name], separators=(",", ":"), sort_keys=True).encode()


# --------------------------------------------------------------------------------------------------- builders

LOG_LEVELS = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
FRAME_ENU = "enu"
FRAME_NED = "ned"
FRAME_BODY = "base_link"
FRAME_GPS = "gps"


stamp = visuals.stamp  # Foxglove ``time`` from integer nanoseconds: one definition, with the scene's


def _finite(value: Any, name: str) -> float:
    x = float(value)
    if not math.isfinite(x):
        raise InputError(f"{name}: expected a finite number, got {x!r}")
    return x


def _opt(value: Any) -> float | None:
    """A float, or None for None and non-finite values (JSON has no NaN: the caller leaves the key out)."""
    if value is None:
        return None
    x = float(value)
    return x if math.isfinite(x) else None


def _floats(value: Any, name: str, n: int | None = None) -> list[float]:
    """``value`` as a list of floats, its shape checked (non-finite entries kept: see :func:`_put_vector`)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        raise ShapeError(f"{name}: expected shape ({'n' if n is None else n},), got {arr.shape}")
    return arr.tolist()


def _put(out: dict, key: str, value: Any) -> None:
    """``out[key] = float(value)`` when it is a finite number; otherwise the key is left out."""
    x = _opt(value)
    if x is not None:
        out[key] = x


def _put_vector(out: dict, key: str, values: list[float]) -> None:
    """``out[key] = values`` when every entry is finite; otherwise the whole array is left out (no nulls in
    numeric arrays)."""
    if all(math.isfinite(x) for x in values):
        out[key] = values


def _named_values(names: Iterable[str], values: Iterable[float]) -> dict:
    """{name: value} for the finite values (the object form plots address by name)."""
    return {k: x for k, x in zip(names, values) if math.isfinite(x)}


_FORCE_NAMES = tuple(k for k, _ in _FORCE)


def without_nulls(value: Any) -> Any:
    """``value`` with every object entry that is None or a non-finite float left out, recursively (lists keep
    their length: a None or non-finite entry there is for the caller to avoid)."""
    if isinstance(value, Mapping):
        return {str(k): without_nulls(v) for k, v in value.items()
                if v is not None and not (isinstance(v, float) and not math.isfinite(v))}
    if isinstance(value, (list, tuple)):
        return [without_nulls(v) for v in value]
    return value


def location_fix(t_ns: int, lat: float, lon: float, alt: float | None = None, sigma_e: float | None = None,
                 sigma_n: float | None = None, sigma_u: float | None = None, *,
                 covariance_type: int | None = None, frame_id: str = FRAME_GPS,
                 covariance: Sequence[float] | None = None, color: Mapping[str, float] | None = None) -> dict:
    """A ``foxglove.LocationFix``. With the three standard deviations (m) the covariance is their squares on the
    ENU diagonal, typed DIAGONAL_KNOWN (2) unless ``covariance_type`` says otherwise (e.g. 1 for a figure
    derived from HDOP); without them it is all zero and UNKNOWN (0). A full ENU ``covariance`` (9 numbers,
    row-major, m²) is typed KNOWN (3). ``color`` ({r, g, b, a}, 0..1) is how a map may draw it. An unknown
    altitude is written as 0."""
    sig = (sigma_e, sigma_n, sigma_u)
    if covariance is not None:
        cov = [_finite(x, "covariance") for x in _floats(covariance, "covariance", 9)]
        kind = 3 if covariance_type is None else int(covariance_type)
    elif any(s is None for s in sig):
        cov = [0.0] * 9
        kind = 0 if covariance_type is None else int(covariance_type)
    else:
        e, n, u = (_finite(s, name) for s, name in zip(sig, ("sigma_e", "sigma_n", "sigma_u")))
        cov = [e * e, 0.0, 0.0, 0.0, n * n, 0.0, 0.0, 0.0, u * u]
        kind = 2 if covariance_type is None else int(covariance_type)
    if kind not in (0, 1, 2, 3):
        raise InputError(f"covariance_type: expected 0, 1, 2 or 3, got {kind}")
    out = {"timestamp": stamp(t_ns), "frame_id": frame_id, "latitude": _finite(lat, "lat"),
           "longitude": _finite(lon, "lon"), "altitude": 0.0 if alt is None else _finite(alt, "alt"),
           "position_covariance": cov, "position_covariance_type": kind}
    if color is not None:
        out["color"] = {k: _finite(color[k], f"color.{k}") for k in "rgba"}
    return out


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
            speed_mps: float | None = None, course_deg: float | None = None, fix_time: str | None = None,
            std_lat_m: float | None = None, std_lon_m: float | None = None, std_alt_m: float | None = None,
            ellipse: Sequence[float] | None = None, sentences: Sequence[str] = ()) -> dict:
    """An ``asvops.GpsFix``: everything the receiver said about one fix (what it did not say is left out).
    ``ellipse`` is the GST error ellipse (semi-major m, semi-minor m, orientation degrees from true north)."""
    out: dict[str, Any] = {"t_arrival": float(t_arrival)}
    if fix_time is not None:
        out["fix_time"] = str(fix_time)
    for key, value in (("latitude", latitude), ("longitude", longitude), ("altitude", altitude)):
        _put(out, key, value)
    out["quality"] = int(quality)
    if satellites is not None:
        out["satellites"] = int(satellites)
    for key, value in (("hdop", hdop), ("speed_mps", speed_mps), ("course_deg", course_deg),
                       ("std_lat_m", std_lat_m), ("std_lon_m", std_lon_m), ("std_alt_m", std_alt_m)):
        _put(out, key, value)
    if ellipse is not None:
        out["ellipse"] = _named_values(("major_m", "minor_m", "orientation_deg"), _floats(ellipse, "ellipse", 3))
    if sentences:
        out["sentences"] = [str(x) for x in sentences]
    return out


def mock_truth(t: float, pose: Sequence[float], nu: Sequence[float]) -> dict:
    """An ``asvops.MockTruth``."""
    out: dict[str, Any] = {"t": float(t)}
    _put_vector(out, "p", _floats(pose, "pose", 3))
    _put_vector(out, "nu", _floats(nu, "nu", 3))
    return out


def heading(t_arrival: float, heading_deg: float, reference: str = "magnetic", psi: float | None = None,
            mode: str | None = None) -> dict:
    """An ``asvops.Heading``; ``mode`` is a THS heading's mode (``"A"`` or ``"E"``, the only ones used), left
    out when None."""
    if reference not in ("magnetic", "true"):
        raise InputError(f"reference: expected 'magnetic' or 'true', got {reference!r}")
    if mode not in (None, "A", "E"):
        raise InputError(f"mode: expected 'A', 'E' or None, got {mode!r}")
    out: dict[str, Any] = {"t_arrival": float(t_arrival)}
    _put(out, "heading_deg", heading_deg)
    out["reference"] = reference
    _put(out, "psi", psi)
    if mode is not None:
        out["mode"] = mode
    return out


def state_estimate(t: float, p: Any, nu: Any, cov: Any, position_age: float, heading_age: float) -> dict:
    """An ``asvops.StateEstimate``; ``cov`` is a 6×6 array (or 36 numbers) or None."""
    out: dict[str, Any] = {"t": float(t)}
    _put_vector(out, "p", _floats(p, "p", 3))
    _put_vector(out, "nu", _floats(nu, "nu", 3))
    if cov is not None:
        arr = np.asarray(cov, dtype=np.float64)
        if arr.size != 36 or arr.shape not in ((6, 6), (36,)):
            raise ShapeError(f"cov: expected shape (6, 6), got {arr.shape}")
        _put_vector(out, "cov", arr.ravel().tolist())
    _put(out, "position_age", position_age)
    _put(out, "heading_age", heading_age)
    return out


def reference(t: float, p_d: Any, p_d_dot: Any, p_d_ddot: Any, phase: str, leg: int,
              t_plan: float | None = None) -> dict:
    """An ``asvops.Reference`` at tick time ``t`` (``t_plan``: the same instant on the plan's own time);
    ``phase`` may be an enum (its ``value`` or name is written)."""
    ph = getattr(phase, "value", phase)
    out: dict[str, Any] = {"t": float(t)}
    if t_plan is not None:
        out["t_plan"] = float(t_plan)
    _put_vector(out, "p_d", _floats(p_d, "p_d", 3))
    _put_vector(out, "p_d_dot", _floats(p_d_dot, "p_d_dot", 3))
    _put_vector(out, "p_d_ddot", _floats(p_d_ddot, "p_d_ddot", 3))
    out["phase"] = str(ph)
    out["leg"] = int(leg)
    return out


def tracking(t: float, e_p: Any, e_nu: Any, e: Any, tau_net: Any, d_hat: Any, adapted: bool,
             hold: str | None, *, p: Any = None, p_d: Any = None) -> dict:
    """An ``asvops.Tracking``. With the estimate's pose ``p`` and the reference's ``p_d`` it also holds the
    tracking error p − p_d in the NED frame (``error``: north m, east m, heading degrees, wrapped)."""
    out: dict[str, Any] = {"t": float(t)}
    if p is not None and p_d is not None:
        dp = [a - b for a, b in zip(_floats(p, "p", 3), _floats(p_d, "p_d", 3))]
        if math.isfinite(dp[2]):
            dp[2] = math.degrees(wrap_angle(dp[2]))
        out["error"] = _named_values(("north_m", "east_m", "heading_deg"), dp)
    tau_l, d_l = _floats(tau_net, "tau_net", 3), _floats(d_hat, "d_hat", 10)
    out["force"] = _named_values(_FORCE_NAMES, tau_l)
    out["drag"] = _named_values(DRAG_NAMES, d_l)
    _put_vector(out, "e_p", _floats(e_p, "e_p", 3))
    _put_vector(out, "e_nu", _floats(e_nu, "e_nu", 3))
    _put_vector(out, "e", _floats(e, "e", 3))
    _put_vector(out, "tau_net", tau_l)
    _put_vector(out, "d_hat", d_l)
    out["adapted"] = bool(adapted)
    if hold is not None:
        out["hold"] = str(hold)
    return out


def allocation(t: float, tau: Any, achieved: Any, residual: float, saturated: Any, iterations: int, status: Any,
               solve_time_s: float) -> dict:
    """An ``asvops.Allocation``."""
    tau_l = _floats(tau, "tau")
    sat = [bool(s) for s in np.asarray(saturated).ravel().tolist()]
    if len(sat) != len(tau_l):
        raise ShapeError(f"saturated: expected shape ({len(tau_l)},) like tau, got ({len(sat)},)")
    ach = _floats(achieved, "achieved", 3)
    out: dict[str, Any] = {"t": float(t),
                           "thrusters": [{**_named_values(("thrust_N",), (x,)), "saturated": s}
                                         for x, s in zip(tau_l, sat)],
                           "saturated_count": sum(sat), "achieved_force": _named_values(_FORCE_NAMES, ach)}
    _put_vector(out, "tau", tau_l)
    _put_vector(out, "achieved", ach)
    _put(out, "residual", residual)
    out.update({"saturated": sat, "iterations": int(iterations), "status": str(getattr(status, "value", status))})
    _put(out, "solve_time_s", solve_time_s)
    return out


def motor_command(t: float, tau_n: Any, commands: Any, wiring: str, sequence: int,
                  outputs: Sequence[str] | None = None) -> dict:
    """An ``asvops.MotorCommand``: per thruster the thrust asked for and the integer sent."""
    tau_l = _floats(tau_n, "tau_n")
    cmd = [int(c) for c in np.asarray(commands).ravel().tolist()]
    if len(cmd) != len(tau_l):
        raise ShapeError(f"commands: expected shape ({len(tau_l)},) like tau_n, got ({len(cmd)},)")
    outs = None if outputs is None else [str(o) for o in outputs]
    if outs is not None and len(outs) != len(cmd):
        raise ShapeError(f"outputs: expected shape ({len(cmd)},) like commands, got ({len(outs)},)")
    per = [{**_named_values(("thrust_N",), (x,)), "command": c} for x, c in zip(tau_l, cmd)]
    if outs is not None:
        for item, o in zip(per, outs):
            item["output"] = o
    out: dict[str, Any] = {"t": float(t), "thrusters": per}
    _put_vector(out, "tau_N", tau_l)
    out.update({"commands": cmd, "wiring": str(wiring), "sequence": int(sequence)})
    if outs is not None:
        out["outputs"] = outs
    return out


def motor_ack(t_arrival: float, device: str, ok: bool, detail: str = "") -> dict:
    """An ``asvops.MotorAck``."""
    return {"t_arrival": float(t_arrival), "device": str(device), "ok": bool(ok), "detail": str(detail)}


def loop_timing(tick: int, t_tick: float, t_wall_start: float, step_s: float, jitter_s: float,
                overrun: bool, step_cpu_s: float | None = None) -> dict:
    """An ``asvops.LoopTiming`` (a time that is not known, e.g. a rerun's jitter, is left out)."""
    out: dict[str, Any] = {"tick": int(tick), "t_tick": float(t_tick)}
    _put(out, "t_wall_start", t_wall_start)
    _put(out, "step_s", step_s)
    _put(out, "step_cpu_s", step_cpu_s)
    _put(out, "jitter_s", jitter_s)
    out["overrun"] = bool(overrun)
    return out


# ------------------------------------------------------------------------- step inputs, exact to the last bit

def _nonfinite_text(x: float) -> str:
    return "NaN" if x != x else ("Infinity" if x > 0 else "-Infinity")


def _put_exact(out: dict, key: str, value: Any) -> None:
    """``out[key]`` = the float ``value`` if finite (JSON writes it with ``repr``: exact), else its text under
    ``out["nonfinite"][key]``."""
    x = float(value)
    if math.isfinite(x):
        out[key] = x
    else:
        out.setdefault("nonfinite", {})[key] = _nonfinite_text(x)


def _get_exact(obj: Mapping, key: str, *, optional: bool = False) -> float | None:
    """Undo :func:`_put_exact`; a field in neither place is None if ``optional``, else an error."""
    nonfinite = obj.get("nonfinite")
    if nonfinite is not None and not isinstance(nonfinite, Mapping):
        raise InputError(f"nonfinite: expected an object, got {nonfinite!r}")
    text = None if nonfinite is None else nonfinite.get(key)
    if key in obj:
        x = obj[key]
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise InputError(f"{key}: expected a number, got {x!r}")
        if text is not None:
            raise InputError(f"{key}: both a number ({x!r}) and nonfinite.{key} ({text!r})")
        return float(x)
    if text is None:
        if optional:
            return None
        raise InputError(f"{key}: missing (neither a number nor nonfinite.{key})")
    if text not in _NONFINITE:
        raise InputError(f"nonfinite.{key}: expected one of {', '.join(_NONFINITE)}, got {text!r}")
    return float(text.replace("Infinity", "inf"))


def _unexact(x: Any) -> float:
    """A float of the older encoding (before the portable schemas): a number, or "NaN"/"Infinity"/"-Infinity"."""
    if isinstance(x, str):
        if x not in _NONFINITE:
            raise InputError(f"expected a number or one of {_NONFINITE}, got {x!r}")
        return float(x.replace("Infinity", "inf"))
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise InputError(f"expected a number, got {x!r}")
    return float(x)


def _field(item: Any, name: str, index: int) -> Any:
    return getattr(item, name) if hasattr(item, name) else item[index]


def _integer_or_none(x: Any, name: str) -> int | None:
    if x is None:
        return None
    if isinstance(x, bool) or not isinstance(x, int):
        raise InputError(f"{name}: expected an integer, got {x!r}")
    return x


def step_inputs(t: float, fixes: Iterable[Any] = (), headings: Iterable[Any] = (), hold: str | None = None,
                manual: Sequence[float] | None = None) -> dict:
    """An ``asvops.StepInputs``. ``fixes`` are objects with ``t, north, east, quality, satellites, hdop,
    sigma_north, sigma_east`` (the runtime's ``Fix``) or sequences in that order (the last two may be missing);
    ``headings`` have ``t, psi``. Floats are kept exactly (non-finite ones as text in ``nonfinite``, see the
    module docstring); a satellite count, HDOP or σ that is None is left out."""
    out: dict[str, Any] = {}
    _put_exact(out, "t", t)
    fx = []
    for f in fixes:
        item: dict[str, Any] = {}
        for key, index in (("t", 0), ("north", 1), ("east", 2)):
            _put_exact(item, key, _field(f, key, index))
        item["quality"] = int(_field(f, "quality", 3))
        sats = _field(f, "satellites", 4)
        if sats is not None:
            item["satellites"] = int(sats)
        for key, index in (("hdop", 5), ("sigma_north", 6), ("sigma_east", 7)):
            value = (getattr(f, key, None) if hasattr(f, "north") else  # an object, or a sequence
                     (f[index] if len(f) > index else None))
            if value is not None:
                _put_exact(item, key, value)
        fx.append(item)
    hd = []
    for h in headings:
        item = {}
        _put_exact(item, "t", _field(h, "t", 0))
        _put_exact(item, "psi", _field(h, "psi", 1))
        hd.append(item)
    out["fixes"] = fx
    out["headings"] = hd
    if hold is not None:
        out["hold"] = str(hold)
    if manual is not None:
        out["manual"] = [float(x) for x in manual]
    return out


def _decode_fix(f: Any) -> tuple:
    if type(f) is dict and "nonfinite" not in f:  # the usual fix, every field a number of its kind: as below
        t, north, east, quality = f.get("t"), f.get("north"), f.get("east"), f.get("quality")
        sats, hdop, sn, se = f.get("satellites"), f.get("hdop"), f.get("sigma_north"), f.get("sigma_east")
        if (type(t) is float and type(north) is float and type(east) is float and type(quality) is int
                and (sats is None or type(sats) is int) and (hdop is None or type(hdop) is float)
                and (sn is None or type(sn) is float) and (se is None or type(se) is float)):
            return t, north, east, quality, sats, hdop, sn, se
    if isinstance(f, list):  # the older form: [t, north, east, quality, satellites|null, hdop|null]
        return (_unexact(f[0]), _unexact(f[1]), _unexact(f[2]), int(f[3]), None if f[4] is None else int(f[4]),
                None if f[5] is None else _unexact(f[5]), None, None)
    quality = _integer_or_none(f.get("quality"), "quality")
    if quality is None:
        raise InputError("quality: missing")
    return (_get_exact(f, "t"), _get_exact(f, "north"), _get_exact(f, "east"), quality,
            _integer_or_none(f.get("satellites"), "satellites"), _get_exact(f, "hdop", optional=True),
            _get_exact(f, "sigma_north", optional=True), _get_exact(f, "sigma_east", optional=True))


def _decode_heading(h: Any) -> tuple:
    if type(h) is dict and "nonfinite" not in h:
        t, psi = h.get("t"), h.get("psi")
        if type(t) is float and type(psi) is float:
            return t, psi
    if isinstance(h, list):  # the older form: [t, psi]
        return _unexact(h[0]), _unexact(h[1])
    return _get_exact(h, "t"), _get_exact(h, "psi")


def decode_step_inputs(message: Mapping) -> tuple[float, list[tuple], list[tuple]]:
    """Undo :func:`step_inputs`: ``(t, [(t, north, east, quality, satellites, hdop, σ_north, σ_east)…],
    [(t, psi)…])`` with every
    float as the step saw it. Recordings made before the portable schemas (lists, non-finite floats as
    strings in place) are read too."""
    try:
        t = _unexact(message["t"]) if "t" in message and isinstance(message["t"], str) else _get_exact(message, "t")
        fixes = [_decode_fix(f) for f in message["fixes"]]
        headings = [_decode_heading(h) for h in message["headings"]]
        return t, fixes, headings
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, InputError) as exc:
        raise InputError(f"not an {STEP_INPUTS} message: {exc}") from None


def step_inputs_time(message: Mapping) -> float | None:
    """The tick time of an ``asvops.StepInputs`` message (either encoding), or None if it has none."""
    try:
        t = message.get("t")
        if isinstance(t, str):
            return _unexact(t)
        return _get_exact(message, "t")
    except (InputError, AttributeError, TypeError):
        return None


def run_summary(duration_s: float | None, reason: str, exit_code: int | None,
                counts: Mapping[str, int] | None = None) -> dict:
    """An ``asvops.Summary`` as the loop knows it; the recorder adds its own counters when it writes it (and
    the duration if it is None here)."""
    out: dict[str, Any] = {}
    _put(out, "duration_s", duration_s)
    out["reason"] = str(reason)
    if exit_code is not None:
        out["exit_code"] = int(exit_code)
    out["counts"] = {str(k): int(v) for k, v in (counts or {}).items()}
    return out


def plan(t_start: float, start_pose: Any, method: str, origin_lat: float, origin_lon: float, north: str,
         declination_deg: float, duration_s: float, *, first_waypoint: int = 0,
         holds_s: Iterable[float] | None = None, disabled_thrusters: Iterable[int] = (),
         time_limit_s: float | None = None, reason: str = "start", station_keeping: bool = False) -> dict:
    """An ``asvops.Plan``: the measured start pose and frame the run's reference was planned from; a re-plan
    (a thruster lost) adds which waypoints and holds remain, the thrusters left out and the time left."""
    out: dict[str, Any] = {"t_start": float(t_start)}
    _put_vector(out, "start_pose", _floats(start_pose, "start_pose", 3))
    out["method"] = str(method)
    _put(out, "origin_lat", origin_lat)
    _put(out, "origin_lon", origin_lon)
    out["north"] = str(north)
    _put(out, "declination_deg", declination_deg)
    _put(out, "duration_s", duration_s)
    out["first_waypoint"] = int(first_waypoint)
    out["disabled_thrusters"] = sorted(int(i) for i in disabled_thrusters)
    _put(out, "time_limit_s", time_limit_s)
    out["reason"] = str(reason)
    if holds_s is not None:
        _put_vector(out, "holds_s", _floats(list(holds_s), "holds_s"))
    if station_keeping:
        out["station_keeping"] = True
    return out

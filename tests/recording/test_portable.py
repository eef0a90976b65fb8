"""Recordings that readers asvops did not write can open: every schema stays in the JSON-schema subset that the
channel parser of Foxglove Studio and Lichtblick reads (it refuses a whole channel over one field outside it,
and then none of that channel's messages shows), and a fresh mock recording and its rerun, read with the
``mcap`` package, hold strict JSON valid against their own schemas and, for ``foxglove.*``, against the official
definitions (tests/data/foxglove-schemas, MIT)."""

import base64
import json
import math
from pathlib import Path

import numpy as np
import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader

from asvops import replay as R
from asvops.core.model import DRAG_NAMES
from asvops.recording import open_recording
from asvops.recording import topics as T

OFFICIAL = Path(__file__).resolve().parents[1] / "data" / "foxglove-schemas"

# ------------------------------------------------------------------------------------ the portable subset

PORTABLE_TYPES = ("boolean", "string", "number", "integer", "object", "array")
# keywords the parser does not read and that cannot change what it reads: annotations and value checks
ANNOTATIONS = {"$schema", "$comment", "title", "description", "minimum", "maximum", "exclusiveMinimum",
               "exclusiveMaximum", "minItems", "maxItems", "minLength", "maxLength", "pattern"}
STRUCTURE = {"type", "properties", "required", "items", "contentEncoding", "additionalProperties"}


def portable_problems(schema: object) -> list[str]:
    """Why the root schema ``schema`` is outside the portable subset (an empty list: it is inside). The rules:

    - the root is an object schema; an object's ``properties`` are checked one by one, its ``required`` names
      only its properties, and ``additionalProperties`` (ignored by the parser) is itself one portable type;
    - a property has exactly one ``type``, a string from :data:`PORTABLE_TYPES` (no type lists, no ``null``),
      or is an enumeration: ``oneOf`` of ``{const: number, title: string}`` and nothing else;
    - ``contentEncoding`` only on a string property, and only ``base64`` (raw bytes, shown as bytes);
    - an array's ``items`` has one type other than ``array`` (no arrays of arrays), is not an enumeration, and
      a string item has no ``contentEncoding``; object items are checked like objects;
    - no other structural keyword (``enum``, ``const``, ``anyOf``, ``allOf``, ``not``, ``prefixItems``,
      ``$ref``, ``if`` …): only the annotations and value checks of :data:`ANNOTATIONS`.
    """
    problems: list[str] = []
    if not isinstance(schema, dict) or schema.get("type") != "object":
        return ["root: expected an object schema"]
    _check_object(schema, "root", problems)
    return problems


def _check_object(schema: dict, where: str, problems: list[str]) -> None:
    props = schema.get("properties", {})
    if not isinstance(props, dict):
        problems.append(f"{where}: properties is not an object")
        return
    for name, sub in props.items():
        _check_property(sub, f"{where}.{name}", problems)
    required = schema.get("required", [])
    if not (isinstance(required, list) and all(isinstance(r, str) and r in props for r in required)):
        problems.append(f"{where}: required {required!r} names something that is not a property")
    extra = schema.get("additionalProperties")
    if isinstance(extra, dict):
        _check_property(extra, f"{where}.<additionalProperties>", problems)
    elif extra is not None and not isinstance(extra, bool):
        problems.append(f"{where}: additionalProperties {extra!r}")


def _check_enum(schema: dict, where: str, problems: list[str]) -> None:
    alts = schema["oneOf"]
    if set(schema) - {"oneOf", "title", "description", "$comment"}:
        problems.append(f"{where}: an enumeration has only oneOf (and a title/description), got {sorted(schema)}")
    if not (isinstance(alts, list) and alts):
        problems.append(f"{where}: oneOf is not a non-empty list")
        return
    for alt in alts:
        ok = (isinstance(alt, dict) and set(alt) <= {"const", "title", "description"}
              and isinstance(alt.get("const"), (int, float)) and not isinstance(alt.get("const"), bool)
              and isinstance(alt.get("title"), str))
        if not ok:
            problems.append(f"{where}: oneOf alternatives must be {{const: number, title: string}}, got {alt!r}")


def _check_property(schema: object, where: str, problems: list[str]) -> None:
    if not isinstance(schema, dict):
        problems.append(f"{where}: not a schema: {schema!r}")
        return
    if "oneOf" in schema:
        _check_enum(schema, where, problems)
        return
    unknown = set(schema) - ANNOTATIONS - STRUCTURE
    if unknown:
        problems.append(f"{where}: keywords outside the subset: {sorted(unknown)}")
    kind = schema.get("type")
    if not isinstance(kind, str) or kind not in PORTABLE_TYPES:
        problems.append(f"{where}: type must be one of {', '.join(PORTABLE_TYPES)}, got {kind!r}")
        return
    encoding = schema.get("contentEncoding")
    if encoding is not None and (kind != "string" or encoding != "base64"):
        problems.append(f"{where}: contentEncoding {encoding!r} on a {kind} (only base64, on a string)")
    for key, owner in (("properties", "object"), ("required", "object"), ("additionalProperties", "object"),
                       ("items", "array")):
        if key in schema and kind != owner:
            problems.append(f"{where}: {key} on a {kind}")
    if kind == "object":
        _check_object(schema, where, problems)
    elif kind == "array":
        items = schema.get("items")
        if not isinstance(items, dict):
            problems.append(f"{where}: an array needs items with one type, got {items!r}")
        elif "oneOf" in items:
            problems.append(f"{where}[]: array items cannot be an enumeration")
        elif items.get("type") == "array":
            problems.append(f"{where}[]: arrays of arrays are not read (use objects with named fields)")
        elif items.get("type") == "string" and "contentEncoding" in items:
            problems.append(f"{where}[]: array items cannot have a contentEncoding")
        else:
            _check_property(items, f"{where}[]", problems)


BAD = {
    "nullable number": {"type": ["number", "null"]},
    "null": {"type": "null"},
    "no type": {"description": "x"},
    "enum without type": {"enum": ["rx", "tx"]},
    "string enum": {"type": "string", "enum": ["rx", "tx"]},
    "anyOf": {"anyOf": [{"type": "number"}, {"type": "string"}]},
    "array of arrays": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
    "nullable items": {"type": "array", "items": {"type": ["number", "null"]}},
    "items without type": {"type": "array", "items": {"anyOf": [{"type": "number"}, {"enum": ["NaN"]}]}},
    "prefixItems": {"type": "array", "items": {"type": "number"}, "prefixItems": [{"type": "number"}]},
    "hex bytes": {"type": "string", "contentEncoding": "base16"},
    "bytes in an array": {"type": "array", "items": {"type": "string", "contentEncoding": "base64"}},
    "encoded number": {"type": "number", "contentEncoding": "base64"},
    "string consts": {"oneOf": [{"const": "a", "title": "A"}]},
    "untitled const": {"oneOf": [{"const": 1}]},
    "enum with a type": {"type": "integer", "oneOf": [{"const": 1, "title": "ONE"}]},
    "enum items": {"type": "array", "items": {"oneOf": [{"const": 1, "title": "ONE"}]}},
    "deep": {"type": "object", "properties": {"a": {"type": "array", "items": {
        "type": "object", "properties": {"b": {"type": ["integer", "null"]}}}}}},
    "required stranger": {"type": "object", "properties": {"a": {"type": "number"}}, "required": ["b"]},
    "map of anything": {"type": "object", "additionalProperties": {"type": ["integer", "string"]}},
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_the_checker_refuses_what_the_parser_refuses(case):
    schema = {"type": "object", "properties": {"field": BAD[case]}}
    problems = portable_problems(schema)
    assert problems and all(p.startswith("root.field") for p in problems), problems
    assert portable_problems({"type": ["object", "null"], "properties": {}}) == ["root: expected an object schema"]


def test_the_checker_accepts_the_official_foxglove_schemas():
    files = sorted(OFFICIAL.glob("*.json"))
    assert {f.stem for f in files} == {"LocationFix", "Log", "FrameTransform", "FrameTransforms", "GeoJSON",
                                       "SceneUpdate"}
    for f in files:
        schema = json.loads(f.read_text())
        Draft202012Validator.check_schema(schema)
        assert portable_problems(schema) == [], f.name
    assert "MIT License" in (OFFICIAL / "LICENSE").read_text()


@pytest.mark.parametrize("name", sorted(T.SCHEMAS))
def test_every_schema_is_portable(name):
    assert portable_problems(T.SCHEMAS[name]) == []


def _properties(schema: dict, where: str):
    """(path, property schema) of every property, recursively (array items included)."""
    for key, sub in schema.get("properties", {}).items():
        yield f"{where}.{key}", sub
        if sub.get("type") == "object":
            yield from _properties(sub, f"{where}.{key}")
        elif sub.get("type") == "array" and sub["items"].get("type") == "object":
            yield from _properties(sub["items"], f"{where}.{key}[]")


@pytest.mark.parametrize("name", sorted(n for n in T.SCHEMAS if n.startswith("asvops.")))
def test_every_asvops_field_says_what_it_is(name):
    for where, sub in _properties(T.SCHEMAS[name], name):
        assert isinstance(sub.get("description"), str) and sub["description"].strip(), where


# ------------------------------------------------------------------------------------- real recordings

def _strict(token: str):
    raise ValueError(f"{token} is not JSON")


def strict_json(data: bytes) -> object:
    """``data`` as RFC 8259 JSON, as JavaScript's JSON.parse reads it: UTF-8, no NaN/Infinity tokens."""
    return json.loads(data.decode("utf-8"), parse_constant=_strict)


def read_channels(path: Path) -> dict:
    """{topic: {schema name, schema encoding, schema, message encoding, [messages]}} read with the mcap package
    (not asvops's reader), every message parsed as strict JSON."""
    out: dict[str, dict] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            ch = out.get(channel.topic)
            if ch is None:
                ch = out[channel.topic] = {"name": schema.name, "encoding": schema.encoding,
                                           "schema": strict_json(schema.data), "schema_data": schema.data,
                                           "message_encoding": channel.message_encoding, "messages": [],
                                           "log_times": []}
            ch["messages"].append(strict_json(message.data))
            ch["log_times"].append(message.log_time)
    return out


@pytest.fixture(scope="module")
def mock_channels(mock_run):
    return read_channels(mock_run)


@pytest.fixture(scope="module")
def rerun_channels(mock_run, tmp_path_factory):
    """The session's mock run rerun through the step function and written as a recording of its own (the
    replay writer builds its messages with the loop's builders, from the rerun's outputs)."""
    recording = open_recording(mock_run)
    out = tmp_path_factory.mktemp("rerun") / "rerun.mcap"
    report = R.rerun_recording(recording, R.load_setup(recording), out=out)
    assert report.exact
    return read_channels(out)


def check_recording(channels: dict) -> None:
    official = {f"foxglove.{f.stem}": Draft202012Validator(json.loads(f.read_text()))
                for f in OFFICIAL.glob("*.json")}
    for topic, ch in channels.items():
        name, schema = ch["name"], ch["schema"]
        assert ch["encoding"] == T.SCHEMA_ENCODING and ch["message_encoding"] == T.MESSAGE_ENCODING, topic
        assert T.schema_for_topic(topic) == name and ch["schema_data"] == T.schema_bytes(name), topic
        assert portable_problems(schema) == [], (topic, portable_problems(schema))
        Draft202012Validator.check_schema(schema)
        own = Draft202012Validator(schema)
        fox = official.get(name)
        assert fox is not None or not name.startswith("foxglove."), f"{topic}: no official copy of {name}"
        for msg in ch["messages"]:
            errors = list(own.iter_errors(msg))
            assert not errors, (topic, msg, [e.message for e in errors[:3]])
            if fox is not None:
                errors = list(fox.iter_errors(msg))
                assert not errors, (topic, "official", msg, [e.message for e in errors[:3]])
            if name == T.RAW_BYTES:  # contentEncoding: base64 is what the bytes are
                assert len(base64.b64decode(msg["data_base64"], validate=True)) == msg["length"]


def test_a_fresh_mock_recording_is_portable_and_valid(mock_channels):
    assert {ch["name"] for ch in mock_channels.values()} == set(T.SCHEMAS)  # every schema, on a real run
    # the Map's and the 3D panel's channels are among them, so they are checked against the official schemas
    assert {T.MAP_ESTIMATE, T.MAP_REFERENCE, T.MAP_PLAN, T.TF_STATIC, T.SCENE_VESSEL} <= set(mock_channels)
    check_recording(mock_channels)


def test_its_rerun_recording_is_portable_and_valid(rerun_channels):
    assert {T.LOOP_INPUTS, T.CONTROL_TRACKING, T.ALLOCATION, T.MOTORS_COMMAND, T.LOOP_TIMING,
            T.RUN_SUMMARY} <= set(rerun_channels)
    check_recording(rerun_channels)


def _by_log_time(channels: dict, topic: str) -> dict:
    """{log time: message}: a tick's messages share their log time."""
    ch = channels[topic]
    return dict(zip(ch["log_times"], ch["messages"], strict=True))


def test_plot_ready_fields_are_the_arrays_by_name(mock_channels):
    """The named fields plots address are the same numbers as the arrays analysis reads, tick by tick."""
    est, ref = _by_log_time(mock_channels, T.STATE_ESTIMATE), _by_log_time(mock_channels, T.CONTROL_REFERENCE)
    tracking = _by_log_time(mock_channels, T.CONTROL_TRACKING)
    assert len(tracking) > 100
    for log_time, m in tracking.items():
        assert [m["force"][k] for k in ("surge_N", "sway_N", "yaw_Nm")] == m["tau_net"]
        assert [m["drag"][k] for k in DRAG_NAMES] == m["d_hat"]
        p, p_d = est[log_time]["p"], ref[log_time]["p_d"]
        assert m["error"]["north_m"] == p[0] - p_d[0] and m["error"]["east_m"] == p[1] - p_d[1]
        dpsi = math.degrees(math.remainder(p[2] - p_d[2], 2 * math.pi))
        assert m["error"]["heading_deg"] == pytest.approx(dpsi, abs=1e-9) and abs(dpsi) <= 180
    for m in mock_channels[T.ALLOCATION]["messages"]:
        assert [x["thrust_N"] for x in m["thrusters"]] == m["tau"]
        assert [x["saturated"] for x in m["thrusters"]] == m["saturated"]
        assert m["saturated_count"] == sum(m["saturated"])
        assert [m["achieved_force"][k] for k in ("surge_N", "sway_N", "yaw_Nm")] == m["achieved"]
    commands = mock_channels[T.MOTORS_COMMAND]["messages"]
    for m in commands:
        assert [x["thrust_N"] for x in m["thrusters"]] == m["tau_N"]
        assert [x["command"] for x in m["thrusters"]] == m["commands"]
    assert np.abs([m["commands"] for m in commands]).max() > 0
    for m in mock_channels[T.LOOP_TIMING]["messages"]:
        assert all(isinstance(m[k], float) for k in ("t_tick", "t_wall_start", "step_s", "jitter_s"))

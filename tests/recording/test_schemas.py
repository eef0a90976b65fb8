"""Topic names, JSON schemas and message builders: Foxglove schemas match Foxglove's definitions field for field,
every schema is a valid JSON schema, and every builder's output validates against its schema."""

import json
import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from asvops.errors import InputError, ShapeError
from asvops.recording import topics as T
from asvops.recording.writer import encode

# Foxglove's definitions (foxglove/schemas, jsonschema flavour): field → JSON type, for the fields every version
# has; later versions add only optional fields.
TIME = {"sec": "integer", "nsec": "integer"}
FOXGLOVE = {
    "foxglove.LocationFix": {
        "required": {"timestamp": ("object", TIME), "frame_id": "string", "latitude": "number",
                     "longitude": "number", "altitude": "number", "position_covariance": ("array", "number", 9),
                     "position_covariance_type": ("enum", [0, 1, 2, 3])},
        "optional": {"color", "heading", "velocity", "metadata"},
    },
    "foxglove.Log": {
        "required": {"timestamp": ("object", TIME), "level": ("enum", [0, 1, 2, 3, 4, 5]), "message": "string",
                     "name": "string", "file": "string", "line": "integer"},
        "optional": {"message_id", "lineage"},
    },
    "foxglove.FrameTransform": {
        "required": {"timestamp": ("object", TIME), "parent_frame_id": "string", "child_frame_id": "string",
                     "translation": ("object", {"x": "number", "y": "number", "z": "number"}),
                     "rotation": ("object", {"x": "number", "y": "number", "z": "number", "w": "number"})},
        "optional": set(),
    },
}


def _check_field(schema: dict, spec: object, where: str) -> None:
    if isinstance(spec, str):
        assert schema.get("type") == spec, where
    elif spec[0] == "object":
        assert schema["type"] == "object", where
        assert set(schema["properties"]) == set(spec[1]), where
        for k, v in spec[1].items():
            _check_field(schema["properties"][k], v, f"{where}.{k}")
    elif spec[0] == "array":
        assert schema["type"] == "array" and schema["items"]["type"] == spec[1], where
        assert schema["minItems"] == schema["maxItems"] == spec[2], where
    elif spec[0] == "enum":
        assert [o["const"] for o in schema["oneOf"]] == spec[1], where


@pytest.mark.parametrize("name", sorted(FOXGLOVE))
def test_foxglove_schemas_have_foxgloves_fields_and_types(name):
    schema = T.SCHEMAS[name]
    want = FOXGLOVE[name]
    assert schema["title"] == name and schema["type"] == "object"
    props = schema["properties"]
    assert set(want["required"]) <= set(props)
    assert set(props) - set(want["required"]) <= want["optional"]
    assert set(schema["required"]) == set(want["required"])
    for field, spec in want["required"].items():
        _check_field(props[field], spec, f"{name}.{field}")


def test_location_fix_optional_color_is_foxgloves():
    color = T.SCHEMAS["foxglove.LocationFix"]["properties"]["color"]
    assert color["type"] == "object" and set(color["properties"]) == {"r", "g", "b", "a"}
    assert all(p["type"] == "number" for p in color["properties"].values())


@pytest.mark.parametrize("name", sorted(T.SCHEMAS))
def test_every_schema_is_a_valid_object_schema(name):
    schema = T.SCHEMAS[name]
    Draft202012Validator.check_schema(schema)
    assert schema["type"] == "object" and schema["properties"] and schema["title"] == name
    assert json.loads(T.schema_bytes(name)) == schema


def test_topics_map_to_known_schemas():
    assert set(T.TOPIC_SCHEMAS.values()) | {T.RAW_BYTES} == set(T.SCHEMAS)
    assert T.TOPIC_SCHEMAS[T.GPS_FIX] == "foxglove.LocationFix"
    assert T.TOPIC_SCHEMAS[T.EVENTS] == "foxglove.Log"
    assert T.TOPIC_SCHEMAS[T.STATE_POSE] == "foxglove.FrameTransform"
    for device in ("gps", "compass", "roboteq0", "roboteq2", "rabbit"):
        for direction in ("rx", "tx"):
            topic = T.raw_topic(device, direction)
            assert topic == f"/raw/{device}/{direction}" and T.schema_for_topic(topic) == T.RAW_BYTES
    assert T.schema_for_topic("/raw/gps/sideways") is None
    assert T.schema_for_topic("/nope") is None
    with pytest.raises(InputError):
        T.raw_topic("GPS 1", "rx")
    with pytest.raises(InputError):
        T.raw_topic("gps", "up")


def validate(name: str, message: dict) -> None:
    Draft202012Validator(T.SCHEMAS[name]).validate(json.loads(encode(message)[0]))


def examples(t_ns: int = 1_700_000_000_123_456_789, t: float = 12.5) -> dict[str, dict]:
    """One message of every schema, built the way the loop builds them."""
    return {
        "foxglove.LocationFix": T.location_fix(t_ns, 38.98, -76.48, 3.2, 0.8, 1.1, 2.0),
        "foxglove.Log": T.log_message(t_ns, "warning", "thrust zeroed: heading is 1.2 s old"),
        "foxglove.FrameTransform": T.frame_transform(t_ns, 10.0, -4.0, 0.3),
        "asvops.RawBytes": T.raw_bytes("gps", "rx", t, b"$GPGGA,1*00\r\n\xff"),
        "asvops.GpsFix": T.gps_fix(t, 38.98, -76.48, 3.2, quality=1, satellites=9, hdop=0.9, speed_mps=0.4,
                                   course_deg=271.0, fix_time="2024-05-01T12:00:00.200Z"),
        "asvops.Heading": T.heading(t, 271.5, "magnetic", psi=-1.5),
        "asvops.StateEstimate": T.state_estimate(t, [1.0, 2.0, 0.1], np.array([0.5, 0.0, 0.01]), np.eye(6),
                                                 0.2, 0.05),
        "asvops.Reference": T.reference(t, [1, 2, 0], [0.1, 0, 0], [0, 0, 0], "coast", 2),
        "asvops.Tracking": T.tracking(t, [0.1, 0.2, 0.01], [0, 0, 0], [0.1, 0.2, 0.01], [10, 0, 1],
                                      np.linspace(0, 1, 10), True, None),
        "asvops.Allocation": T.allocation(t, np.arange(6.0), [10, 0, 1], 0.0, [False] * 5 + [True], 4, "optimal",
                                          3.1e-6),
        "asvops.MotorCommand": T.motor_command(t, np.arange(6.0), [0, 10, 20, 30, 40, 127], "roboteq", 17,
                                               ["roboteq0:A", "roboteq0:B", "roboteq1:A", "roboteq1:B",
                                                "roboteq2:A", "roboteq2:B"]),
        "asvops.MotorAck": T.motor_ack(t, "roboteq0", True, "+"),
        "asvops.LoopTiming": T.loop_timing(625, t, t + 0.0003, 0.0012, 0.0003, False),
        "asvops.StepInputs": T.step_inputs(t, [(t - 0.1, 1.5, -2.5, 1, 8, 0.9), (t - 0.05, 1.6, -2.4, 1, None, None)],
                                           [(t - 0.01, 0.25)]),
        "asvops.Summary": T.run_summary(61.5, "mission complete", 0, {"ticks": 3075, "overruns": 0}),
        "asvops.Plan": T.plan(12.5, [1.0, -2.0, 0.5], "feasible", 38.99, -76.45, "magnetic", -11.0, 215.1),
        "asvops.MockTruth": T.mock_truth(t, [1.0, -2.0, 0.5], [0.3, 0.0, -0.01]),
    }


def test_every_builder_validates_against_its_schema():
    ex = examples()
    assert set(ex) == set(T.SCHEMAS)
    for name, msg in ex.items():
        validate(name, msg)


def test_location_fix_covariance_is_enu_diagonal():
    fix = T.location_fix(5, 1.0, 2.0, None, 3.0, 4.0, 5.0)
    assert fix["position_covariance"] == [9.0, 0, 0, 0, 16.0, 0, 0, 0, 25.0]
    assert fix["position_covariance_type"] == 2 and fix["altitude"] == 0.0
    unknown = T.location_fix(5, 1.0, 2.0, 1.0)
    assert unknown["position_covariance"] == [0.0] * 9 and unknown["position_covariance_type"] == 0
    assert T.location_fix(5, 1, 2, 0, 1, 1, 1, covariance_type=1)["position_covariance_type"] == 1
    assert T.location_fix(3_000_000_007, 1, 2)["timestamp"] == {"sec": 3, "nsec": 7}
    with pytest.raises(InputError):
        T.location_fix(5, math.nan, 2.0)


def _rotate(q: dict, v: tuple) -> np.ndarray:
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return r @ np.asarray(v, float)


@given(st.floats(-10.0, 10.0))
def test_frame_transform_heading_turns_bow_clockwise_from_north(psi):
    tf = T.frame_transform(0, 3.0, 4.0, psi)
    assert tf["parent_frame_id"] == "ned" and tf["translation"] == {"x": 3.0, "y": 4.0, "z": 0.0}
    bow = _rotate(tf["rotation"], (1, 0, 0))  # body forward axis in NED
    assert np.allclose(bow, [math.cos(psi), math.sin(psi), 0.0], atol=1e-12)
    down = _rotate(tf["rotation"], (0, 0, 1))
    assert np.allclose(down, [0, 0, 1], atol=1e-12)


def test_log_levels_by_name_and_number():
    assert [T.log_message(0, n, "x")["level"] for n in ("debug", "info", "warning", "error", "fatal")] == [1, 2, 3,
                                                                                                         4, 5]
    assert T.log_message(0, 0, "x")["level"] == 0
    with pytest.raises(InputError):
        T.log_message(0, "loud", "x")
    with pytest.raises(InputError):
        T.log_message(0, 9, "x")


def test_raw_bytes_round_trip_and_printable_text():
    data = bytes(range(256))
    msg = T.raw_bytes("roboteq1", "tx", 1.0, data)
    assert T.raw_data(msg) == data and msg["length"] == 256
    assert T.raw_bytes("gps", "rx", 0, b"$A,1*2F\r\n\\")["text"] == "$A,1*2F\\r\\n\\\\"
    assert T.printable(b"\x00\x7f") == "\\x00\\x7f"


def test_shapes_are_checked():
    with pytest.raises(ShapeError, match="p: expected shape \\(3,\\), got \\(2,\\)"):
        T.state_estimate(0, [1, 2], [0, 0, 0], None, 0, 0)
    with pytest.raises(ShapeError, match="cov"):
        T.state_estimate(0, [1, 2, 3], [0, 0, 0], np.eye(5), 0, 0)
    with pytest.raises(ShapeError, match="d_hat"):
        T.tracking(0, [0] * 3, [0] * 3, [0] * 3, [0] * 3, [0] * 9, False, None)
    with pytest.raises(ShapeError, match="saturated"):
        T.allocation(0, [1, 2], [0, 0, 0], 0, [True], 1, "ok", 0)


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


any_float = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True)


@given(t=any_float, fixes=st.lists(st.tuples(any_float, any_float, any_float, st.integers(0, 9),
                                             st.none() | st.integers(0, 40), st.none() | any_float), max_size=4),
       headings=st.lists(st.tuples(any_float, any_float), max_size=4))
def test_step_inputs_round_trip_bit_for_bit(t, fixes, headings):
    msg = T.step_inputs(t, fixes, headings)
    wire = encode(msg)
    assert wire[1] is False  # nothing was replaced by null
    assert b"NaN," not in wire[0].replace(b'"NaN"', b"")
    back = json.loads(wire[0])
    Draft202012Validator(T.SCHEMAS[T.STEP_INPUTS]).validate(back)
    t2, fixes2, headings2 = T.decode_step_inputs(back)

    def same(a, b):
        if isinstance(a, float) and math.isnan(a):
            return isinstance(b, float) and math.isnan(b)
        if isinstance(a, float):
            return isinstance(b, float) and _bits(a) == _bits(b)
        return a == b and type(a) is type(b)

    assert same(t, t2)
    assert len(fixes2) == len(fixes) and len(headings2) == len(headings)
    for a, b in zip(fixes, fixes2):
        assert all(same(float(x) if i in (0, 1, 2) else x, y) for i, (x, y) in enumerate(zip(a, b)))
    for a, b in zip(headings, headings2):
        assert same(a[0], b[0]) and same(a[1], b[1])


def test_step_inputs_from_objects_with_attributes():
    class Fix:
        t, north, east, quality, satellites, hdop = 1.0, 2.0, 3.0, 4, None, 0.5

    class Hdg:
        t, psi = 1.5, -0.25

    msg = T.step_inputs(2.0, [Fix()], [Hdg()])
    assert T.decode_step_inputs(msg) == (2.0, [(1.0, 2.0, 3.0, 4, None, 0.5)], [(1.5, -0.25)])
    with pytest.raises(InputError):
        T.decode_step_inputs({"t": "soon", "fixes": [], "headings": []})


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True))
def test_builders_never_produce_json_that_foxglove_cannot_parse(a, b):
    msg = T.state_estimate(1.0, [a, b, 0.0], [0.0, a, b], None, a, b)
    data, _ = encode(msg)
    assert b"NaN" not in data and b"Infinity" not in data
    Draft202012Validator(T.SCHEMAS[T.STATE_ESTIMATE_SCHEMA]).validate(json.loads(data))

"""The fault schedule: command-line specs, TOML fault files and their errors, active windows and transitions."""

import math

import pytest

from asvops.errors import ConfigError
from mock_devices.faults import FAULT_KINDS, Fault, FaultSchedule, load_fault_file, make_fault, parse_fault_spec


@pytest.mark.parametrize("spec, expected", [
    ("12:gps_dropout:5", Fault(12.0, "gps_dropout", 5.0)),
    ("0.5:gps_no_fix", Fault(0.5, "gps_no_fix", math.inf)),
    ("3:port_close:2:gps", Fault(3.0, "port_close", 2.0, device="gps")),
    ("3:port_close:2:roboteq", Fault(3.0, "port_close", 2.0, device="roboteq0")),
    ("4:gps_bad_checksum::0.3", Fault(4.0, "gps_bad_checksum", math.inf, rate=0.3)),
    ("4:gps_glued:1", Fault(4.0, "gps_glued", 1.0, rate=1.0)),
    ("1:motor_reject:2:1", Fault(1.0, "motor_reject", 2.0, controller=1)),
    ("1:motor_silent:inf", Fault(1.0, "motor_silent", math.inf, controller=0)),
    ("1:hub_motor_fault:1:0b101", Fault(1.0, "hub_motor_fault", 1.0, bits=5)),
    ("5:gps_jump::25", Fault(5.0, "gps_jump", 0.0, metres=25.0, bearing_deg=0.0)),
    ("2:gps_low_quality:1:4", Fault(2.0, "gps_low_quality", 1.0, satellites=4, hdop=9.9, quality=1)),
])
def test_command_line_specs(spec, expected):
    assert parse_fault_spec(spec) == expected


@pytest.mark.parametrize("spec, words", [
    ("x:gps_dropout", ["at_s", "'x'"]),
    ("1:gps_dropot", ["kind", "did you mean 'gps_dropout'"]),
    ("1:gps_bad_checksum:1:2", ["rate", "0..1"]),
    ("1:port_close:1", ["device", "missing"]),
    ("1:port_close:1:gpz", ["device", "'gpz'"]),
    ("1:gps_dropout:1:3", ["takes no argument"]),
    ("1:gps_dropout:-1", ["duration_s"]),
    ("1", ["AT:KIND"]),
    ("1:motor_reject:1:x", ["controller", "integer"]),
])
def test_bad_command_line_specs_name_the_option_and_the_problem(spec, words):
    with pytest.raises(ConfigError) as info:
        parse_fault_spec(spec)
    text = str(info.value)
    assert f"--fault {spec!r}" in text
    for w in words:
        assert w in text


def test_every_kind_has_a_valid_default():
    for kind in FAULT_KINDS:
        args = {"device": "gps"} if kind == "port_close" else {}
        f = make_fault(kind, 1.0, 2.0, **args)
        assert f.kind == kind and f.active(1.0) and f.active(2.99) and not f.active(3.0) and not f.active(0.99)


def test_fault_file(tmp_path):
    path = tmp_path / "faults.toml"
    path.write_text("""
[[fault]]
at_s = 5
kind = "gps_dropout"
duration_s = 3.0

[[fault]]
at_s = 10.5
kind = "gps_bad_checksum"
duration_s = 5
rate = 0.25

[[fault]]
at_s = 12
kind = "port_close"
duration_s = 2
device = "compass"

[[fault]]
at_s = 13
kind = "gps_jump"
metres = 30
bearing_deg = 90

[[fault]]
at_s = 14
kind = "hub_silent"
duration_s = "inf"
""")
    assert load_fault_file(path) == (
        Fault(5.0, "gps_dropout", 3.0),
        Fault(10.5, "gps_bad_checksum", 5.0, rate=0.25),
        Fault(12.0, "port_close", 2.0, device="compass"),
        Fault(13.0, "gps_jump", 0.0, metres=30.0, bearing_deg=90.0),
        Fault(14.0, "hub_silent", math.inf),
    )


@pytest.mark.parametrize("body, key, words", [
    ('[[fault]]\nat_s = 1\nkind = "gps_dropout"\nduraton_s = 2\n', "fault[0].duraton_s", ["unknown key", "duration_s"]),
    ('[[fault]]\nat_s = 1\nkind = "gps_dropout"\n[[fault]]\nat_s = "soon"\nkind = "gps_no_fix"\n', "fault[1].at_s",
     ["'soon'"]),
    ('[[fault]]\nat_s = 1\n', "fault[0].kind", ["missing"]),
    ('[[fault]]\nat_s = 1\nkind = "gps_explodes"\n', "fault[0].kind", ["'gps_explodes'"]),
    ('[[fault]]\nat_s = 1\nkind = "gps_garbage"\nrate = 1.5\n', "fault[0].rate", ["0..1"]),
    ('[[fault]]\nat_s = 1\nkind = "gps_dropout"\nrate = 0.5\n', "fault[0].rate", ["unknown key", "gps_dropout"]),
    ('[[fault]]\nat_s = 1\nkind = "motor_reject"\ncontroller = 1.5\n', "fault[0].controller", ["integer"]),
    ('[[fault]]\nat_s = 1\nkind = "port_close"\n', "fault[0].device", ["missing"]),
    ('[[fault]]\nat_s = -1\nkind = "gps_dropout"\n', "fault[0].at_s", [">= 0"]),
    ('[[faults]]\nat_s = 1\nkind = "gps_dropout"\n', "fault", ["missing"]),
])
def test_fault_file_errors_name_the_file_and_key(tmp_path, body, key, words):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(ConfigError) as info:
        load_fault_file(path)
    assert info.value.file == str(path)
    assert info.value.key == key
    for w in words:
        assert w in str(info.value)


def test_unreadable_fault_files(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_fault_file(tmp_path / "none.toml")
    bad = tmp_path / "broken.toml"
    bad.write_text("[[fault]\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_fault_file(bad)


def test_schedule_windows_and_transitions():
    a = Fault(1.0, "gps_dropout", 2.0)
    b = Fault(2.0, "gps_no_fix", 0.5)
    c = Fault(4.0, "compass_silent")
    s = FaultSchedule([c, a, b])
    assert s.active("gps_dropout", 0.999) == [] and s.active("gps_dropout", 1.0) == [a]
    assert s.active("gps_dropout", 3.0) == [] and s.active("compass_silent", 1e9) == [c]
    assert s.next_time() == 1.0
    assert s.transitions(0.5) == []
    assert s.transitions(2.2) == [("start", a), ("start", b)]
    assert s.transitions(2.2) == []  # each reported once
    assert s.transitions(10.0) == [("end", b), ("end", a), ("start", c)]
    assert s.next_time() == math.inf  # c never ends
    d = Fault(11.0, "gps_dropout", 1.0)
    s.add(d)  # added while running
    assert s.transitions(20.0) == [("start", d), ("end", d)]


def test_describe_is_json_able():
    assert Fault(1.0, "port_close", math.inf, device="gps").describe() == {
        "at_s": 1.0, "kind": "port_close", "duration_s": None, "device": "gps"}

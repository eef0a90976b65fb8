"""Bad command lines, for every command: unknown options, wrong types, missing arguments, out-of-range values.

Each is exit code 2 with a message naming the option (a usage error from typer, or ``error: …``), never a
traceback. The commands are found by walking the Typer app, so a command added later is covered by the generic
cases (unknown option, missing required argument) without touching this file. Calls go in-process through
``asvops.cli.main``, the console entry point; one case runs as a real subprocess.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import typer.main

from asvops.cli import app

from _helpers import run_cli


def commands(group=None, path=()):
    """(path, click command) for every leaf command of the app."""
    group = group or typer.main.get_command(app)
    for name, sub in sorted(group.commands.items()):
        if hasattr(sub, "commands"):
            yield from commands(sub, (*path, name))
        else:
            yield (*path, name), sub


LEAVES = dict(commands())
GROUPS = sorted({path[:-1] for path in LEAVES if len(path) > 1})


def cli(*args: str) -> tuple[int, str]:
    """(exit code, stdout + stderr flattened)."""
    result = run_cli(*args)
    # typer draws usage errors in a box: join the box's lines so a message split by the border reads whole
    text = result.output
    flat = re.sub(r"\s*[│╭╮╰╯─]+\s*", " ", text)
    return result.exit_code, re.sub(r"\s+", " ", flat)


@pytest.fixture(autouse=True)
def no_mock_vessel(monkeypatch):
    """A bad argument that slipped through would start the mock vessel: fail at once instead."""
    import asvops.cli.run as run_cli_module

    class Refused:
        def __init__(self, *a, **k):
            raise AssertionError("a bad argument was accepted: the mock vessel was about to start")

    monkeypatch.setattr(run_cli_module, "MockVessel", Refused)


def usage_error(code: int, text: str, *names: str) -> None:
    assert code == 2, text
    assert "Traceback" not in text, text
    for name in names:
        assert name in text, (name, text)


def test_every_command_group_is_walked():
    # the walk must see the commands the README documents, or the generic cases below cover nothing
    assert {("sim",), ("plan",), ("bench",), ("profile", "check"), ("devices", "monitor"), ("devices", "check"),
            ("run", "mission")} <= set(LEAVES), sorted(LEAVES)


@pytest.mark.parametrize("path", sorted(LEAVES), ids=" ".join)
def test_an_unknown_option_is_a_usage_error(path):
    usage_error(*cli(*path, "--no-such-option"), "No such option", "--no-such-option")


@pytest.mark.parametrize("path", sorted(p for p, c in LEAVES.items() if any(q.required for q in c.params)),
                         ids=" ".join)
def test_a_missing_required_argument_is_a_usage_error(path):
    code, text = cli(*path)
    usage_error(code, text)
    assert "Missing" in text or "Invalid value" in text, text


@pytest.mark.parametrize("group", GROUPS, ids=" ".join)
def test_an_unknown_subcommand_is_a_usage_error(group):
    usage_error(*cli(*group, "frobnicate"), "No such command")


def test_an_unknown_command_and_root_option():
    usage_error(*cli("frobnicate"), "No such command")
    usage_error(*cli("--no-such-root-option"), "No such option")  # (--version is one now)


def tow_csv(tmp_path: Path) -> str:
    path = tmp_path / "tow.csv"
    path.write_text("speed,force\n0.2,1.0\n0.4,3.5\n0.6,7.4\n0.8,12.9\n")
    return str(path)


# (arguments, what the message must name); "{tmp}" is the test's folder, "{csv}" a valid tow-tank CSV
CASES = {
    # run mission
    "run: speed 0": (["run", "mission", "tank-setpoint", "--mock", "--speed", "0"], ["--speed"]),
    "run: speed -1": (["run", "mission", "tank-setpoint", "--mock", "--speed", "-1"], ["--speed"]),
    "run: speed nan": (["run", "mission", "tank-setpoint", "--mock", "--speed", "nan"], ["--speed"]),
    "run: speed inf": (["run", "mission", "tank-setpoint", "--mock", "--speed", "inf"], ["--speed"]),
    "run: speed 1e6": (["run", "mission", "tank-setpoint", "--mock", "--speed", "1e6"], ["--speed"]),
    "run: speed text": (["run", "mission", "tank-setpoint", "--mock", "--speed", "fast"], ["--speed"]),
    "run: speed without mock": (["run", "mission", "tank-setpoint", "--speed", "5"], ["--speed", "--mock"]),
    "run: wiring": (["run", "mission", "tank-setpoint", "--mock", "--wiring", "can-bus"], ["--wiring"]),
    "run: method": (["run", "mission", "tank-setpoint", "--mock", "--method", "magic"], ["--method"]),
    "run: option without value": (["run", "mission", "tank-setpoint", "--mock", "--speed"], ["--speed"]),
    "run: two missions": (["run", "mission", "tank-setpoint", "mill-creek", "--mock"], ["mill-creek"]),
    "run: log dir is a file": (["run", "mission", "tank-setpoint", "--mock", "--log-dir", "{tmp}/afile"],
                               ["log folder", "afile"]),
    "run: no such mission": (["run", "mission", "no-such-mission", "--mock"], ["no-such-mission", "no such file"]),
    # sim
    "sim: rate 0": (["sim", "paper-sim-move", "--rate", "0"], ["--rate"]),
    "sim: rate nan": (["sim", "paper-sim-move", "--rate", "nan"], ["--rate"]),
    "sim: rate -1": (["sim", "paper-sim-move", "--rate", "-1"], ["--rate"]),
    "sim: rate 1e9": (["sim", "paper-sim-move", "--rate", "1e9"], ["--rate"]),
    "sim: gps rate inf": (["sim", "paper-sim-move", "--gps-rate", "inf"], ["--gps-rate"]),
    "sim: compass rate 0": (["sim", "paper-sim-move", "--compass-rate", "0"], ["--compass-rate"]),
    "sim: gps noise -1": (["sim", "paper-sim-move", "--gps-noise", "-1"], ["--gps-noise"]),
    "sim: compass noise nan": (["sim", "paper-sim-move", "--compass-noise", "nan"], ["--compass-noise"]),
    "sim: lag -0.1": (["sim", "paper-sim-move", "--lag", "-0.1"], ["--lag"]),
    "sim: extra time inf": (["sim", "paper-sim-move", "--extra-time", "inf"], ["--extra-time"]),
    "sim: method": (["sim", "paper-sim-move", "--method", "magic"], ["--method"]),
    "sim: current one number": (["sim", "paper-sim-move", "--current", "0.3"], ["--current"]),
    "sim: current words": (["sim", "paper-sim-move", "--current", "north,east"], ["--current"]),
    "sim: current nan": (["sim", "paper-sim-move", "--current", "nan,0"], ["--current"]),
    "sim: wind two numbers": (["sim", "paper-sim-move", "--wind", "1,2"], ["--wind"]),
    "sim: truth drag too short": (["sim", "paper-sim-move", "--truth-drag", "1,2,3"], ["--truth-drag"]),
    "sim: truth drag negative": (["sim", "paper-sim-move", "--truth-drag", "-1,0,0,0,0,0,0,0,0,0"], ["--truth-drag"]),
    "sim: truth drag scale 0": (["sim", "paper-sim-move", "--truth-drag-scale", "0"], ["--truth-drag-scale"]),
    "sim: truth mass scale 1e3": (["sim", "paper-sim-move", "--truth-mass-scale", "1e3"], ["truth scales"]),
    "sim: d_hat0 word": (["sim", "paper-sim-move", "--d-hat0", "guess"], ["--d-hat0"]),
    "sim: d_hat0 above the bound": (["sim", "paper-sim-move", "--d-hat0", "1e6,0,0,0,0,0,0,0,0,0"], ["--d-hat0"]),
    "sim: seed text": (["sim", "paper-sim-move", "--seed", "lucky"], ["--seed"]),
    "sim: seed float": (["sim", "paper-sim-move", "--seed", "1.5"], ["--seed"]),
    "sim: csv into a missing folder": (["sim", "paper-sim-move", "--csv", "{tmp}/no/such/dir/out.csv"],
                                       ["cannot write the CSV"]),
    # plan
    "plan: no such profile": (["plan", "paper-sim-move", "--profile", "no-such-vessel"], ["no-such-vessel",
                                                                                         "no such file"]),
    "plan: plot into a missing folder": (["plan", "paper-sim-move", "--plot", "{tmp}/no/such/dir/p.png"],
                                         ["cannot write the plot"]),
    "plan: json with a value": (["plan", "paper-sim-move", "--json=yes"], ["--json"]),
    # bench
    "bench: samples 0": (["bench", "--samples", "0"], ["--samples"]),
    "bench: samples -5": (["bench", "--samples", "-5"], ["--samples"]),
    "bench: samples text": (["bench", "--samples", "many"], ["--samples"]),
    "bench: repeats 0": (["bench", "--repeats", "0"], ["--repeats"]),
    "bench: unknown section": (["bench", "--samples", "1", "--repeats", "1", "--section", "warp"], ["--section",
                                                                                                   "warp"]),
    # profile check
    "profile check: no such profile": (["profile", "check", "no-such-vessel"], ["no-such-vessel", "no such file"]),
    "profile check: plot into a missing folder": (["profile", "check", "usna-sim", "--plot", "{tmp}/no/dir/p.png"],
                                                  ["cannot write the plot"]),
    "profile check: two profiles": (["profile", "check", "usna-sim", "usna-tank"], ["usna-tank"]),
    # devices
    "devices monitor: kind": (["devices", "monitor", "{tmp}/no-port", "--kind", "radar"], ["--kind", "radar"]),
    "devices monitor: count 0": (["devices", "monitor", "{tmp}/no-port", "--kind", "gps", "--count", "0"],
                                 ["--count"]),
    "devices monitor: count text": (["devices", "monitor", "{tmp}/no-port", "--kind", "gps", "--count", "x"],
                                    ["--count"]),
    "devices monitor: duration 0": (["devices", "monitor", "{tmp}/no-port", "--kind", "gps", "--duration", "0"],
                                    ["--duration"]),
    "devices monitor: duration nan": (["devices", "monitor", "{tmp}/no-port", "--kind", "gps", "--duration", "nan"],
                                      ["--duration"]),
    "devices monitor: duration inf": (["devices", "monitor", "{tmp}/no-port", "--kind", "gps", "--duration", "inf"],
                                      ["--duration"]),
    "devices monitor: interval 0": (["devices", "monitor", "{tmp}/no-port", "--kind", "roboteq", "--interval", "0"],
                                    ["--interval"]),
    "devices monitor: interval nan": (["devices", "monitor", "{tmp}/no-port", "--kind", "roboteq", "--interval",
                                       "nan"], ["--interval"]),
    "devices monitor: baud text": (["devices", "monitor", "{tmp}/no-port", "--kind", "gps", "--baud", "fast"],
                                   ["--baud"]),
    "devices monitor: no such port": (["devices", "monitor", "{tmp}/no-port", "--kind", "gps", "--duration", "1"],
                                      ["no-port", "not found"]),
    "devices check: window 0": (["devices", "check", "--profile", "usna-sim", "--window", "0"], ["--window"]),
    "devices check: window nan": (["devices", "check", "--profile", "usna-sim", "--window", "nan"], ["--window"]),
    "devices check: window 1e4": (["devices", "check", "--profile", "usna-sim", "--window", "1e4"], ["--window"]),
    "devices check: wiring": (["devices", "check", "--profile", "usna-sim", "--wiring", "can-bus"], ["--wiring"]),
    "devices check: no ports file": (["devices", "check", "--profile", "usna-sim", "--ports-file", "{tmp}/p.json"],
                                     ["p.json", "no such file"]),
    "devices check: ports file not JSON": (["devices", "check", "--profile", "usna-sim", "--ports-file", "{tmp}/afile"],
                                           ["afile", "not valid JSON"]),
    "devices check: no such profile": (["devices", "check", "--profile", "no-such-vessel"], ["no-such-vessel"]),
}

# replay and calibrate were written alongside this file; their cases are checked when the commands exist
LATER = {
    "replay: no such recording": (["replay", "log", "{tmp}/none.mcap"], ["none.mcap", "no such file"]),
    "replay: a profile is no recording": (["replay", "log", "{tmp}/afile"], ["afile", "not an MCAP file"]),
    "replay: speed 0": (["replay", "log", "{tmp}/none.mcap", "--to-pty", "--speed", "0"], ["--speed"]),
    "replay: speed nan": (["replay", "log", "{tmp}/none.mcap", "--to-pty", "--speed", "nan"], ["--speed"]),
    "replay: speed without to-pty": (["replay", "log", "{tmp}/none.mcap", "--speed", "2"], ["--speed"]),
    "replay: allocator": (["replay", "log", "{tmp}/none.mcap", "--allocator", "guess"], ["--allocator"]),
    "replay: disable needs two": (["replay", "log", "{tmp}/none.mcap", "--disable", "3"], ["--disable"]),
    "calibrate: neither data nor log": (["calibrate", "drag"], ["--from-log"]),
    "calibrate: axis": (["calibrate", "drag", "{csv}", "--axis", "heave"], ["--axis", "heave"]),
    "calibrate: margin -1": (["calibrate", "drag", "{csv}", "--margin", "-1"], ["--margin"]),
    "calibrate: margin nan": (["calibrate", "drag", "{csv}", "--margin", "nan"], ["--margin"]),
    "calibrate: no such column": (["calibrate", "drag", "{csv}", "--speed-col", "knots"], ["knots"]),
    "calibrate: no such data": (["calibrate", "drag", "{tmp}/none.csv"], ["none.csv", "no such file"]),
}


def fill(args: list[str], tmp_path: Path) -> list[str]:
    (tmp_path / "afile").write_text("# not a folder, not JSON, not MCAP\n")
    csv = tow_csv(tmp_path)
    return [a.replace("{tmp}", str(tmp_path)).replace("{csv}", csv) for a in args]


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_arguments(tmp_path, name):
    args, names = CASES[name]
    args = fill(args, tmp_path)
    if args[0] == "run" and "--log-dir" not in args:
        args += ["--log-dir", str(tmp_path / "logs")]  # never the working folder's logs/
    usage_error(*cli(*args), *names)
    assert not list(tmp_path.rglob("*.mcap"))


@pytest.mark.parametrize("name", sorted(LATER))
def test_bad_arguments_of_replay_and_calibrate(tmp_path, name):
    args, names = LATER[name]
    if tuple(args[:2]) not in LEAVES:
        pytest.skip(f"asvops {' '.join(args[:2])} does not exist yet")
    usage_error(*cli(*fill(args, tmp_path)), *names)


def test_a_bad_run_writes_no_recording(tmp_path):
    # the value checks come before the log folder is touched
    logs = tmp_path / "logs"
    for speed in ("0", "-1", "nan"):
        usage_error(*cli("run", "mission", "tank-setpoint", "--mock", "--speed", speed, "--log-dir",
                             str(logs)), "--speed")
    assert not logs.exists()


def test_a_wiring_the_profile_cannot_give_leaves_no_recording(tmp_path):
    logs = tmp_path / "logs"
    usage_error(*cli("run", "mission", "tank-setpoint", "--wiring", "rabbit", "--log-dir", str(logs)),
                "hub wiring")
    assert not list(logs.glob("*.mcap"))


@pytest.mark.parametrize("args", [["sim", "paper-sim-move", "--seed", "-1"],
                                  ["bench", "--samples", "1", "--repeats", "1", "--section", "allocation", "--seed",
                                   "-1"]], ids=["sim", "bench"])
def test_a_negative_seed_is_a_usage_error(args):
    usage_error(*cli(*args), "--seed")


def test_the_console_script_reports_a_nan_rate_without_a_traceback():
    proc = subprocess.run([sys.executable, "-m", "asvops", "sim", "paper-sim-move", "--rate", "nan"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--rate" in proc.stderr and "Traceback" not in proc.stdout + proc.stderr, \
        proc.stderr

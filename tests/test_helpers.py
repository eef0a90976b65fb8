"""The suite's own helpers (tests/_helpers.py): a wait that fails saying what did not happen, and the
in-process CLI runner keeping exit code, stdout and stderr apart."""

import json
import time

import pytest

from _helpers import run_cli, wait_until


def test_wait_until_returns_the_first_truthy_value():
    calls = []

    def third_time():
        calls.append(1)
        return len(calls) >= 3 and "ready"

    assert wait_until(third_time, interval=0.001) == "ready" and len(calls) == 3


def test_wait_until_fails_naming_what_did_not_happen():
    box = {"n": 0}
    t = time.monotonic()
    expected = r"timed out after 0\.\d s waiting for box\['n'\] == 1 \(last value: False\)"
    with pytest.raises(AssertionError, match=expected):
        wait_until(lambda: box["n"] == 1, timeout=0.2)
    assert 0.2 <= time.monotonic() - t < 5.0
    with pytest.raises(AssertionError, match="waiting for the counter to reach 1, at 0"):
        wait_until(lambda: box["n"] == 1, timeout=0.05, message=lambda: f"the counter to reach 1, at {box['n']}")
    with pytest.raises(ZeroDivisionError):  # a broken predicate is not a timeout
        wait_until(lambda: 1 / 0)


def test_run_cli_keeps_the_streams_apart_and_the_exit_code(tmp_path):
    ok = run_cli("profile", "check", "usna-sim")
    assert ok.exit_code == 0 and ok.stdout and not ok.stderr, ok
    usage = run_cli("profile", "check", "--no-such-option")
    assert usage.exit_code == 2 and "No such option" in usage.stderr and not usage.stdout, usage
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [")
    error = run_cli("profile", "check", bad)  # an AsvopsError: the one "error:" line, through asvops.cli.main
    assert error.exit_code == 2 and error.stderr.count("error:") == 1 and str(bad) in error.stderr, error
    assert error.output == error.stdout + error.stderr
    plan = run_cli("plan", "paper-sim-move", "--json")
    if plan.exit_code == 0:  # a command that prints JSON on stdout: nothing else mixed into it
        json.loads(plan.stdout)

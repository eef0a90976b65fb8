"""What many test files need, written once: waiting for a condition, and running the CLI in-process.

Import them (``from _helpers import wait_until, run_cli``: tests/conftest.py keeps this folder on ``sys.path``)
or ask for the fixtures of the same names that tests/conftest.py provides.
"""

from __future__ import annotations

import ast
import inspect
import sys
import time
from dataclasses import dataclass
from typing import Callable, TypeVar

from typer.testing import CliRunner

T = TypeVar("T")

#: The session's shared mock mission (tests/conftest.py ``mock_run``): tank-setpoint in lockstep at full speed, the
#: second AX3500 silent from 40 s on, the GPS's UTC clock fixed so that the same run is byte for byte the same.
MOCK_RUN_ARGS = ("run", "mission", "tank-setpoint", "--mock", "--speed", "max", "--no-dashboard",
                 "--mock-arg=--fault=40:motor_silent::1", "--mock-arg=--utc0=2026-06-01T12:00:00Z")

#: A wait that runs out is a bug, not a slow machine: the default is far beyond what a busy two-core box needs.
WAIT_TIMEOUT_S = 10.0


def _describe(predicate: Callable[[], object]) -> str:
    """The predicate as the test wrote it (a lambda's body, from its source), for the failure message."""
    name = getattr(predicate, "__name__", "")
    if hasattr(predicate, "__self__") and name:  # a bound method: path.exists, event.is_set
        return f"{predicate.__self__!r}.{name}()"
    if name != "<lambda>":
        return name or repr(predicate)
    try:
        source = inspect.getsource(predicate)
    except (OSError, TypeError):
        return repr(predicate)
    start = source.find("lambda")
    text = source[start:] if start >= 0 else ""
    for end in range(len(text), 0, -1):  # the longest text from "lambda" on that is one lambda expression
        try:
            node = ast.parse(f"({text[:end]})", mode="eval").body
        except SyntaxError:
            continue
        if isinstance(node, ast.Lambda):
            return ast.unparse(node.body)[:200]
    return " ".join(source.split())[:200]


def wait_until(predicate: Callable[[], T], timeout: float = WAIT_TIMEOUT_S, interval: float = 0.01,
               message: str | Callable[[], str] | None = None) -> T:
    """Call ``predicate()`` every ``interval`` s until it returns something truthy, and return that.

    After ``timeout`` wall seconds (checking once more at the end, so a test descheduled past its deadline still
    sees the last state) raise ``AssertionError: timed out after T s waiting for MESSAGE (last value: …)``.
    ``message`` says what should have happened (a callable is called at the failure, to show the state then);
    without it the message is the predicate's source. An exception in the predicate is not swallowed.
    """
    if not (timeout > 0 and interval > 0):
        raise ValueError(f"timeout and interval must be positive, got {timeout!r} and {interval!r}")
    start = time.monotonic()
    deadline = start + timeout
    while True:
        value = predicate()
        if value:
            return value
        now = time.monotonic()
        if now >= deadline:
            break
        time.sleep(min(interval, deadline - now))
    what = message() if callable(message) else message or _describe(predicate)
    raise AssertionError(f"timed out after {time.monotonic() - start:.1f} s waiting for {what} "
                         f"(last value: {value!r})")


@dataclass(frozen=True)
class CliResult:
    """What ``asvops ARGS`` did: its exit code and what it printed on each stream."""

    exit_code: int
    stdout: str
    stderr: str

    @property
    def output(self) -> str:
        """stdout then stderr."""
        return self.stdout + self.stderr


def run_cli(*args: object, input: str | None = None, env: dict[str, str] | None = None) -> CliResult:
    """``asvops ARGS`` in-process, through the console entry point :func:`asvops.cli.main` (so an AsvopsError
    becomes the one ``error:`` line and exit code 2 exactly as for a user), with stdin, stdout and stderr
    swapped for buffers by typer's :class:`~typer.testing.CliRunner`. Arguments are turned into strings.
    An exception that escapes ``main`` (a traceback a user would see) is not caught: the test errors with it."""
    from asvops.cli import main

    runner = CliRunner()
    with runner.isolation(input=input, env=env) as streams:
        try:
            main([str(a) for a in args])
            code = 0
        except SystemExit as exc:
            if exc.code is None or isinstance(exc.code, int):
                code = exc.code or 0
            else:  # sys.exit("text"): Python prints the text on stderr and exits 1
                print(exc.code, file=sys.stderr)
                code = 1
        sys.stdout.flush()
        sys.stderr.flush()
        out, err = (s.getvalue().decode(runner.charset, "replace") for s in streams[:2])
    return CliResult(code, out, err)

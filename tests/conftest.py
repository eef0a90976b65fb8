"""Suite-wide settings and fixtures.

- hypothesis runs without per-example deadlines (a busy CI machine is not a bug);
- ``wait_until`` and ``run_cli`` (from tests/_helpers.py, also importable as ``from _helpers import …``);
- ``mock_run``: one real mock mission for the whole session. When it cannot be made, one test says why
  (tests/test_mock_run.py) and every test that needs it is skipped with the reason, instead of each one
  erroring with the same traceback.
"""

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# tests/ on sys.path whatever pytest's import mode, so `from _helpers import ...` works in every test file
_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)

from _helpers import MOCK_RUN_ARGS  # noqa: E402
from _helpers import run_cli as _run_cli  # noqa: E402
from _helpers import wait_until as _wait_until  # noqa: E402

settings.register_profile("default", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("ci", deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")


@pytest.fixture
def wait_until():
    """``wait_until(predicate, timeout=10.0, interval=0.01, message=None)``: poll until the predicate holds and
    return its value, or fail naming what did not happen (see tests/_helpers.py)."""
    return _wait_until


@pytest.fixture
def run_cli():
    """``run_cli(*args) -> CliResult(exit_code, stdout, stderr)``: ``asvops ARGS`` in-process through
    ``asvops.cli.main`` (see tests/_helpers.py)."""
    return _run_cli


# ------------------------------------------------------------------------------------------------ the mock run

MOCK_RUN_TEST = "test_mock_run_recording_is_made"  # in tests/test_mock_run.py: the one test that reports it


@dataclass
class MockRunAttempt:
    """What came of the session's mock run: the recording, or why there is none (with the run's output)."""

    recording: Path | None
    failure: str | None  # one line: why there is no recording
    output: str          # the end of what the run printed


def _tail(text, n: int = 3000) -> str:
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return (text or "")[-n:]


def _why(proc: subprocess.CompletedProcess) -> str:
    lines = [ln.strip() for ln in (proc.stderr or proc.stdout or "").splitlines() if ln.strip()]
    return f"exit code {proc.returncode}" + (f": {lines[-1][:300]}" if lines else "")


@pytest.fixture(scope="session")
def mock_run_attempt(tmp_path_factory) -> MockRunAttempt:
    """The recording of one real ``asvops run mission tank-setpoint --mock``, made once for the whole session
    (it takes seconds): the second AX3500 (P3, P4) goes silent 40 s in, so the loop re-plans without them
    half-way, and reruns, exports, plots and identification all see a run with a thruster loss in it.
    A failure is kept, not raised: tests use ``mock_run``, which skips with it."""
    folder = tmp_path_factory.mktemp("mock-run")
    try:
        # lockstep at full speed: the same run whatever else the machine is doing
        proc = subprocess.run([sys.executable, "-m", "asvops", *MOCK_RUN_ARGS, "--log-dir", str(folder)],
                              capture_output=True, text=True, timeout=300)
    except subprocess.TimeoutExpired as exc:
        return MockRunAttempt(None, f"no end after {exc.timeout} s", _tail(exc.stdout) + _tail(exc.stderr))
    except OSError as exc:
        return MockRunAttempt(None, f"could not start: {exc}", "")
    output = f"--- stdout\n{_tail(proc.stdout)}\n--- stderr\n{_tail(proc.stderr)}"
    if proc.returncode != 0:
        return MockRunAttempt(None, _why(proc), output)
    files = sorted(folder.glob("*.mcap"))
    if len(files) != 1:
        return MockRunAttempt(None, f"expected one recording in {folder}, found {[f.name for f in files]}", output)
    return MockRunAttempt(files[0], None, output)


@pytest.fixture(scope="session")
def mock_run(mock_run_attempt) -> Path:
    """The session's mock recording (see ``mock_run_attempt``). If there is none, the test is skipped with the
    reason, and test_mock_run_recording_is_made (always run before the first test that needs the recording,
    see below) fails with the run's output."""
    if mock_run_attempt.failure is not None:
        pytest.skip(f"mock run failed: {mock_run_attempt.failure} (its output: see {MOCK_RUN_TEST})")
    return mock_run_attempt.recording


@pytest.hookimpl(trylast=True)  # after -k/-m deselection: a test that needs the mock run brings its reporter
def pytest_collection_modifyitems(session, config, items):
    """Put test_mock_run_recording_is_made right before the first test that uses ``mock_run``, collecting it
    when it was not selected (one file or one test picked), so a broken mock run is one failure, never only
    skips."""
    first = next((k for k, item in enumerate(items) if "mock_run" in getattr(item, "fixturenames", ())), None)
    if first is None:
        return
    reporters = [item for item in items if item.name == MOCK_RUN_TEST]
    if reporters:
        items.remove(reporters[0])
        first = next(k for k, item in enumerate(items) if "mock_run" in getattr(item, "fixturenames", ()))
    else:  # collected under the tests/ folder's node, so that this conftest's fixtures are seen
        here = Path(__file__).parent
        folder = next((node for node in items[first].listchain() if getattr(node, "path", None) == here), None)
        if folder is None:
            return
        module = pytest.Module.from_parent(folder, path=here / "test_mock_run.py")
        reporters = [item for item in module.collect() if item.name == MOCK_RUN_TEST]
    items.insert(first, reporters[0])

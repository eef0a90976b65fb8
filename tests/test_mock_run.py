"""The session's mock run (the ``mock_run`` fixture of tests/conftest.py) is made: this is the one test that
fails, with the run's output, when it is not; every test that uses the recording is skipped then. It runs
before the first of them, and is added to the session whenever one of them is selected (tests/conftest.py)."""

import pytest


def test_mock_run_recording_is_made(mock_run_attempt):
    attempt = mock_run_attempt
    if attempt.failure is not None:
        pytest.fail(f"mock run failed: {attempt.failure}\n{attempt.output}", pytrace=False)
    assert attempt.recording.is_file() and attempt.recording.stat().st_size > 0, attempt.recording

"""Suite-wide settings: hypothesis runs without per-example deadlines (a busy CI machine is not a bug)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile("default", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("ci", deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")


@pytest.fixture(scope="session")
def mock_run(tmp_path_factory) -> Path:
    """The recording of one real ``asvops run mission tank-setpoint --mock``, made once for the whole session
    (it takes seconds): the second AX3500 (P3, P4) goes silent 40 s in, so the loop re-plans without them
    half-way, and reruns, exports, plots and identification all see a run with a thruster loss in it."""
    folder = tmp_path_factory.mktemp("mock-run")
    proc = subprocess.run([sys.executable, "-m", "asvops", "run", "mission", "tank-setpoint", "--mock", "--speed",
                           "10", "--no-dashboard", "--log-dir", str(folder), "--mock-arg=--fault=40:motor_silent::1"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    files = list(folder.glob("*.mcap"))
    assert len(files) == 1, files
    return files[0]

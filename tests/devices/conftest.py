"""Fixtures shared by the device tests: the real NMEA captures, ptys, a settable clock (``wait_until`` is the
suite's, in tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mock_devices.ptys import Pty, open_pty

REPO_ROOT = Path(__file__).resolve().parents[2]
CAPTURES = REPO_ROOT / "tests" / "data" / "nmea-captures"  # gpsd's regression captures (BSD-2, COPYING.gpsd)


@pytest.fixture(scope="session")
def captures_dir() -> Path:
    """The gpsd regression captures (``X.log`` + ``X.log.chk``) kept in tests/data."""
    if not CAPTURES.is_dir() or not any(CAPTURES.glob("*.log")):
        raise FileNotFoundError(f"NMEA captures missing from the repository: {CAPTURES}")
    return CAPTURES


@pytest.fixture
def pty():
    p = open_pty()
    yield p
    p.close()


@pytest.fixture
def make_pty():
    """A factory of ptys, all closed at the end of the test."""
    made: list[Pty] = []

    def make() -> Pty:
        p = open_pty()
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()


class FakeClock:
    """A clock the test sets by hand (``clock.now = 12.0``); callable like ``time.monotonic``."""

    def __init__(self, now: float = 1000.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def fake_clock() -> FakeClock:
    return FakeClock()

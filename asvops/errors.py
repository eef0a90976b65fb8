"""One exception tree for asvops.

This module imports nothing, so every room (``core`` included) may raise from it. The CLI turns any
:class:`AsvopsError` into one message and exit code 2.
"""

from __future__ import annotations


class AsvopsError(Exception):
    """Base of every error asvops raises on purpose."""


class InputError(AsvopsError, ValueError):
    """A bad argument to a library function: wrong shape, non-finite value, inconsistent bounds."""


class ShapeError(InputError):
    """An array argument has the wrong shape; the message names the argument and both shapes."""


class SpanError(InputError):
    """Thrusters whose forces do not positively span R³ (Assumption 4): some net force is unreachable."""


class ConfigError(AsvopsError):
    """A profile or mission file is wrong. The message names the file, the key path, the value and what was
    expected."""

    def __init__(self, file: str | None, key: str | None, problem: str) -> None:
        self.file = file
        self.key = key
        self.problem = problem
        where = ": ".join(part for part in (file, key) if part)
        super().__init__(f"{where}: {problem}" if where else problem)


class DeviceError(AsvopsError):
    """A serial device could not be opened, does not answer, or answers wrongly."""


class RecordingError(AsvopsError):
    """A recording could not be written, or a file is not a readable asvops recording."""

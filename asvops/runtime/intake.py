"""From decoded sensor messages to the step's measurements: lat/lon → NED, magnetic → frame heading, lever arm.

Pure conversions; the loop calls them on what the readers queued since the last tick.
"""

from __future__ import annotations

import math

from asvops.devices.nmea import Fix as NmeaFix
from asvops.devices.nmea import Heading as NmeaHeading
from asvops.geo import LocalFrame
from asvops.runtime.step import Fix, HeadingFix


def position_fix(frame: LocalFrame, fix: NmeaFix, t: float, psi: float | None,
                 lever_arm_m: tuple[float, float] = (0.0, 0.0)) -> Fix:
    """A GPS fix as the step's :class:`Fix`, at arrival time ``t``.

    The antenna sits at ``lever_arm_m`` (forward, starboard) in the body frame, so the vessel's reference point
    is the antenna position minus R(ψ)·arm (ψ: the latest heading in the frame; without one, no correction).
    A fix with no position (quality 0, empty fields) becomes quality 0 at NaN, which the step rejects by name.
    """
    quality = 0 if fix.quality is None else int(fix.quality)
    if fix.lat is None or fix.lon is None or quality == 0:
        return Fix(t, math.nan, math.nan, 0, fix.satellites, fix.hdop)
    north, east = frame.to_ned(fix.lat, fix.lon)
    north, east = float(north), float(east)
    fwd, stbd = lever_arm_m
    if psi is not None and (fwd or stbd):
        c, s = math.cos(psi), math.sin(psi)
        north -= c * fwd - s * stbd
        east -= s * fwd + c * stbd
    return Fix(t, north, east, quality, fix.satellites, fix.hdop)


def heading_fix(frame: LocalFrame, heading: NmeaHeading, t: float) -> HeadingFix:
    """A compass heading as the step's :class:`HeadingFix` in the mission frame (declination applied)."""
    return HeadingFix(t, frame.heading(float(heading.degrees), heading.reference))


REJECT_KEYS = ("checksum", "truncated", "too_long", "garbage", "malformed")


class LineWatch:
    """Says when a serial line starts and stops delivering damage (the reader's reject counts rising).

    ``update(t, counts)`` with the reader's cumulative counts returns an event (level, text) when the line turns
    bad (any reject since the last call) or clean again (no reject for ``quiet_s``), else None. The loop keeps
    running either way: rejected sentences never reach the step, the ages of what does decide the safety.
    """

    def __init__(self, device: str, quiet_s: float = 2.0) -> None:
        self.device = device
        self.quiet_s = float(quiet_s)
        self._last: dict[str, int] | None = None
        self._bad_since: float | None = None
        self._last_bad = 0.0
        self._during: dict[str, int] = {}

    def update(self, t: float, counts: dict) -> tuple[str, str] | None:
        now = {k: int(counts.get(k, 0)) for k in REJECT_KEYS}
        last, self._last = self._last, now
        if last is None:
            return None
        new = {k: now[k] - last[k] for k in REJECT_KEYS if now[k] > last[k]}
        if new:
            self._last_bad = t
            for k, n in new.items():
                self._during[k] = self._during.get(k, 0) + n
            if self._bad_since is None:
                self._bad_since = t
                return "warning", f"{self.device} input damaged: sentences rejected ({_counts(new)})"
            return None
        if self._bad_since is not None and t - self._last_bad >= self.quiet_s:
            text = (f"{self.device} input clean again after {t - self._bad_since:.1f} s "
                    f"({_counts(self._during)} rejected)")
            self._bad_since, self._during = None, {}
            return "info", text
        return None


def _counts(c: dict[str, int]) -> str:
    return ", ".join(f"{k} {n}" for k, n in sorted(c.items()))


class EpochCollector:
    """One record per receiver epoch, with everything the epoch's sentences carried.

    A receiver sends its epoch as several sentences (GGA, then RMC, VTG, GST…); the decoder hands out a
    :class:`~asvops.devices.nmea.Fix` for the first one with a position and again, merged, for each later one
    (``repeat``). The loop uses the first at once; the recording wants the merged whole (speed and course come
    with RMC/VTG, the receiver's accuracy with GST). ``offer`` returns the epochs complete now, as
    ``(fix, t_arrival, t_measured)`` of their first position sentence with the epoch's last merge: an epoch is
    complete when the next one begins, or when it has all the sentence types the previous epoch had (so, after
    the first epoch, it is recorded as soon as its last sentence is in). ``flush`` returns the one still open.
    """

    def __init__(self) -> None:
        self._open: list | None = None  # [latest merged fix, t_arrival, t_measured]
        self._expected: frozenset[str] | None = None

    def offer(self, fix: NmeaFix, t_arrival: float, t_measured: float) -> list[tuple[NmeaFix, float, float]]:
        done = []
        if not fix.repeat:
            done = self.flush()
            self._open = [fix, t_arrival, t_measured]
        elif self._open is None:  # a sentence of an epoch already recorded: the next epochs will wait for it too
            if self._expected is not None:
                self._expected |= set(fix.sources)
            return []
        else:
            self._open[0] = fix
        if self._expected is not None and self._expected <= set(fix.sources):
            done += self.flush()
        return done

    def flush(self) -> list[tuple[NmeaFix, float, float]]:
        if self._open is None:
            return []
        fix, t_arrival, t_measured = self._open
        self._open = None
        self._expected = frozenset(fix.sources)
        return [(fix, t_arrival, t_measured)]

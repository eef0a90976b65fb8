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

"""Latitude/longitude ↔ the mission's local North-East-Down frame, with pyproj.

The frame is the tangent plane at the mission origin on the WGS84 ellipsoid (geodetic → ECEF → topocentric,
exact, no small-angle approximation), with its x axis along true north or, as in the paper's field trials,
along magnetic north (rotated by the local declination).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pyproj import Geod, Transformer

from asvops.errors import InputError


_WGS84 = Geod(ellps="WGS84")


def geodesic_distance_m(lat0: float, lon0: float, lat: float, lon: float) -> float:
    """The geodesic distance in metres between two points on the WGS84 ellipsoid. (The tangent plane's
    horizontal distance collapses for points far round the globe: use this to judge "far".)"""
    return float(_WGS84.inv(lon0, lat0, lon, lat)[2])


def _wrap_deg(angle: float) -> float:
    return (angle + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class LocalFrame:
    """The mission frame at ``origin`` (degrees), x along ``north`` ("true" or "magnetic").

    ``declination_deg`` is the magnetic declination at the origin, east positive: magnetic north lies
    ``declination_deg`` clockwise of true north.
    """

    lat0: float
    lon0: float
    north: str = "true"
    declination_deg: float = 0.0
    _forward: Transformer = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (-90.0 <= self.lat0 <= 90.0) or not (-180.0 <= self.lon0 <= 180.0):
            raise InputError(f"origin: latitude {self.lat0} / longitude {self.lon0} out of range")
        if self.north not in ("true", "magnetic"):
            raise InputError(f"north: expected 'true' or 'magnetic', got {self.north!r}")
        if not math.isfinite(self.declination_deg) or abs(self.declination_deg) > 90.0:
            raise InputError(f"declination_deg: expected a finite angle within ±90°, got {self.declination_deg}")
        pipeline = (
            "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
            "+step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lon_0={self.lon0!r} +lat_0={self.lat0!r} +h_0=0"
        )
        object.__setattr__(self, "_forward", Transformer.from_pipeline(pipeline))

    @property
    def rotation_deg(self) -> float:
        """How far the frame's x axis lies clockwise of true north."""
        return self.declination_deg if self.north == "magnetic" else 0.0

    def to_ned(self, lat: float | np.ndarray, lon: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(north, east) in metres in this frame, for latitudes and longitudes in degrees (ellipsoid height 0)."""
        if isinstance(lat, (float, int)) and isinstance(lon, (float, int)):
            # one fix, as the loop converts every cycle: pyproj's scalar path, a tenth of the array one's cost
            east_s, north_s, _ = self._forward.transform(float(lon), float(lat), 0.0)
            if not (math.isfinite(east_s) and math.isfinite(north_s)):
                raise InputError(f"cannot convert lat {lat} / lon {lon} to the local frame")
            a = math.radians(self.rotation_deg)
            c, s = math.cos(a), math.sin(a)
            return np.float64(c * north_s + s * east_s), np.float64(-s * north_s + c * east_s)
        east_t, north_t, _ = self._forward.transform(np.asarray(lon, float), np.asarray(lat, float),
                                                     np.zeros(np.shape(lat)))
        east_t, north_t = np.asarray(east_t), np.asarray(north_t)
        if np.any(~np.isfinite(east_t)) or np.any(~np.isfinite(north_t)):
            raise InputError(f"cannot convert lat {lat} / lon {lon} to the local frame")
        a = math.radians(self.rotation_deg)
        c, s = math.cos(a), math.sin(a)
        return c * north_t + s * east_t, -s * north_t + c * east_t

    def to_latlon(self, north: float | np.ndarray, east: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Latitude and longitude in degrees of points (north, east) metres in this frame, on the tangent plane."""
        a = math.radians(self.rotation_deg)
        c, s = math.cos(a), math.sin(a)
        if isinstance(north, (float, int)) and isinstance(east, (float, int)):  # one point: pyproj's scalar path
            lon_s, lat_s, _ = self._forward.transform(s * north + c * east, c * north - s * east, 0.0,
                                                      direction="INVERSE")
            return np.float64(lat_s), np.float64(lon_s)
        north, east = np.asarray(north, float), np.asarray(east, float)
        north_t, east_t = c * north - s * east, s * north + c * east
        lon, lat, _ = self._forward.transform(east_t, north_t, np.zeros(np.shape(north_t)),
                                              direction="INVERSE")
        return np.asarray(lat), np.asarray(lon)

    def heading(self, degrees: float, reference: str) -> float:
        """A measured heading (degrees; ``reference`` "magnetic" or "true") as radians in this frame, wrapped."""
        if reference == "magnetic":
            true_deg = degrees + self.declination_deg
        elif reference == "true":
            true_deg = degrees
        else:
            raise InputError(f"reference: expected 'magnetic' or 'true', got {reference!r}")
        return math.radians(_wrap_deg(true_deg - self.rotation_deg))

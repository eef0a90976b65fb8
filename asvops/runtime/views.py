"""What Foxglove's (or Lichtblick's) Map and 3D panel show of a run: :class:`RunView` turns the loop's plan and
tick results into the messages of the view channels. Nothing here feeds back into the loop, and a rerun does
not need these channels (``replay log --rerun`` reads none of them).

- ``/map/estimate`` (``foxglove.LocationFix``): the estimate's position as latitude/longitude (the frame's
  inverse), with its covariance in ENU, at :data:`VIEW_RATE_HZ`;
- ``/map/reference`` (``foxglove.LocationFix``): the reference p_d(t) likewise;
- ``/map/plan`` (``foxglove.GeoJSON``): the plan, with every plan: its legs (lines), the mission's waypoints
  (points), their tolerance circles and the geofence (polygons);
- ``/tf_static`` (``foxglove.FrameTransforms``): enu → ned, base_link → gps and base_link → each thruster, with
  every plan (``/state/pose`` moves base_link in ned every tick);
- ``/scene/vessel`` (``foxglove.SceneUpdate``): the hull, the thrusters with an arrow per thruster as long as its
  commanded thrust (red when the allocation has it at a bound), the reference pose as a translucent ghost, the
  planned path and the tolerance discs, at :data:`VIEW_RATE_HZ`.

Frames: see :mod:`asvops.recording.topics` (``enu`` is the root so that the 3D panel looks from above, north
up; every number stays in ``ned`` and the body frame). Every scene message holds the whole scene, so a seek
in the player shows it complete.

The hull: the profile gives the thruster geometry and no hull dimensions, so the hull drawn is the box round
the thruster positions (with a margin and a pointed bow, so the heading shows).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from asvops.recording import topics as T
from asvops.recording import visuals as V

VIEW_RATE_HZ = 5.0  # the view channels' rate: enough to watch, little in the recording
CIRCLE_POINTS = 48  # vertices of a circle on the map
FRAME_THRUSTER = "thruster/{}"
_ENU_TO_NED = {"x": math.sqrt(0.5), "y": math.sqrt(0.5), "z": 0.0, "w": 0.0}  # half turn about (1, 1, 0)/√2

ESTIMATE_COLOR = "#1f77b4"
REFERENCE_COLOR = "#2ca02c"
PLAN_COLOR = "#17becf"
GEOFENCE_COLOR = "#d62728"
THRUST_COLOR = "#ff7f0e"
SATURATED_COLOR = "#d62728"


def _finite(*values: float) -> bool:
    return all(math.isfinite(float(v)) for v in values)


def hull_outline(positions: np.ndarray) -> tuple[list[tuple[float, float]], tuple[float, float, float, float]]:
    """The hull drawn for thrusters at ``positions`` ((n, 2) body forward, starboard m): its outline (stern
    corners, shoulders, bow point) and its box (centre forward, length, beam, height)."""
    xs, ys = positions[:, 0], positions[:, 1]
    x_aft, x_fwd, half = float(xs.min()), float(xs.max()), float(np.abs(ys).max())
    pad = 0.08 * max(x_fwd - x_aft, 2.0 * half, 0.1)
    stern, bow = x_aft - pad, x_fwd + pad
    length = bow - stern
    hb = max(half + pad, 0.15 * length)
    shoulder = bow - min(hb, 0.3 * length)
    outline = [(stern, -hb), (shoulder, -hb), (bow, 0.0), (shoulder, hb), (stern, hb)]
    return outline, (0.5 * (stern + bow), length, 2.0 * hb, 0.12 * length)


class RunView:
    """The view channels of one run of ``profile`` on ``mission`` in ``frame`` (a LocalFrame): :meth:`plan`
    with every plan, :meth:`tick` every control cycle (it keeps :data:`VIEW_RATE_HZ` itself)."""

    def __init__(self, profile, mission, frame, rate_hz: float = VIEW_RATE_HZ) -> None:
        self.frame = frame
        self.mission = mission
        th = profile.thrusters
        self.names = [t.name for t in th]
        r, theta = np.array([t.r_m for t in th]), np.radians([t.theta_deg for t in th])
        self.positions = np.column_stack((r * np.cos(theta), r * np.sin(theta)))
        self.alpha = np.radians([t.alpha_deg for t in th])
        self.lever_arm = tuple(float(x) for x in profile.devices.lever_arm_m)
        self.outline, (self._x0, self.length, self.beam, self.height) = hull_outline(self.positions)
        tau_max = max(float(t.tau_max_n) for t in th)
        self._m_per_newton = 0.35 * self.length / tau_max if tau_max > 0 else 0.0
        self.waypoints = np.asarray(mission.waypoints_ned(frame), dtype=float).reshape(-1, 3)
        # magnetic frames: the frame's x axis lies this far clockwise of true north (for the ENU covariance)
        self._rotation = math.radians(frame.declination_deg if frame.north == "magnetic" else 0.0)
        self._interval = 1.0 / rate_hz
        self._slack = 0.5 / profile.rate_hz  # a tick may start up to a quarter period early (a fix arrived)
        self._last: float | None = None
        self._path: list[tuple[float, float]] = []  # the current plan: its start, then its waypoints (ned)
        self._goals: list[tuple[float, float]] = []  # where the current plan holds station (tolerance discs)
        # what does not change from tick to tick, built once (a message shares it; nothing mutates it)
        length, beam, height = self.length, self.beam, self.height
        self._box_size = V.vector(length, beam, height)
        dot = V.vector(*(0.05 * length,) * 3)
        self._hull = {
            "cubes": [V.cube(V.pose(self._x0, 0.0, -0.5 * height), self._box_size, V.color(0.55, 0.6, 0.65, 0.6))],
            "lines": [V.line(self.outline, V.color(0.15, 0.2, 0.25), 2.0, kind=V.LINE_LOOP, scale_invariant=True)],
            "spheres": [V.sphere(V.pose(x, y), dot, V.color(0.2, 0.2, 0.2)) for x, y in self.positions]}
        self._thrust_color, self._saturated_color = V.hex_color(THRUST_COLOR), V.hex_color(SATURATED_COLOR)
        self._ghost_colors = (V.hex_color(REFERENCE_COLOR, 0.8), V.hex_color(REFERENCE_COLOR, 0.2))
        self._plan_shapes: dict = {}

    # -- plans -------------------------------------------------------------------------------------------------
    def plan(self, t_ns: int, start_pose: Sequence[float], first_waypoint: int = 0,
             station_keeping: bool = False) -> list[tuple[str, dict]]:
        """A plan from ``start_pose`` (north, east, ψ) to the mission's waypoints from ``first_waypoint`` on (or,
        ``station_keeping``, holding ``start_pose``): ``/tf_static`` and ``/map/plan``."""
        start = (float(start_pose[0]), float(start_pose[1]))
        if station_keeping:
            self._path, self._goals = [start], [start]
        else:
            rest = [(float(n), float(e)) for n, e, _ in self.waypoints[first_waypoint:]]
            self._path, self._goals = [start, *rest], rest
        tol = float(self.mission.tolerance_m)
        self._plan_shapes = {
            "lines": [V.line(self._path, V.hex_color(PLAN_COLOR), 2.0, scale_invariant=True)] if len(self._path) > 1
            else [],
            "cylinders": [V.cylinder(V.pose(n, e), V.vector(2 * tol, 2 * tol, 0.01), V.hex_color(REFERENCE_COLOR, 0.3))
                          for n, e in self._goals]}
        return [(T.TF_STATIC, self.static_transforms(t_ns)),
                (T.MAP_PLAN, V.geojson(self.plan_geojson(start, first_waypoint, station_keeping)))]

    def static_transforms(self, t_ns: int) -> dict:
        tfs = [V.transform(t_ns, T.FRAME_ENU, T.FRAME_NED, (0.0, 0.0, 0.0), _ENU_TO_NED),
               V.transform(t_ns, T.FRAME_BODY, T.FRAME_GPS, (*self.lever_arm, 0.0))]
        for name, (x, y), a in zip(self.names, self.positions, self.alpha):
            tfs.append(V.transform(t_ns, T.FRAME_BODY, FRAME_THRUSTER.format(name), (x, y, 0.0), V.yaw(a)))
        return V.frame_transforms(tfs)

    def _lonlat(self, north, east) -> list:
        """[[lon, lat], …] (GeoJSON's order) of points in the mission frame."""
        lat, lon = self.frame.to_latlon(np.atleast_1d(north), np.atleast_1d(east))
        return [[round(float(b), 9), round(float(a), 9)] for a, b in zip(np.atleast_1d(lat), np.atleast_1d(lon))]

    def _circle(self, north: float, east: float, radius: float) -> list:
        """A closed ring, anticlockwise seen from above (RFC 7946's exterior rings)."""
        phi = np.linspace(0.0, 2.0 * math.pi, CIRCLE_POINTS + 1)
        ring = self._lonlat(north + radius * np.cos(phi), east - radius * np.sin(phi))
        ring[-1] = ring[0]
        return ring

    def plan_geojson(self, start: tuple[float, float], first_waypoint: int, station_keeping: bool) -> dict:
        m = self.mission
        tol = float(m.tolerance_m)
        features = [_feature("Polygon", [self._circle(0.0, 0.0, float(m.geofence_radius_m))],
                             f"geofence: {m.geofence_radius_m:g} m round the origin", kind="geofence",
                             style={"color": GEOFENCE_COLOR, "weight": 2, "fill": False, "dashArray": "6 4"})]
        for i, (n, e, psi) in enumerate(self.waypoints):
            ahead = i >= first_waypoint and not station_keeping  # a waypoint of the current plan (grey: not)
            hold = float(m.waypoints[i].hold_s) if i < len(m.waypoints) else 0.0
            style = {"color": REFERENCE_COLOR if ahead else "#7f7f7f", "weight": 1, "fillOpacity": 0.2}
            features.append(_feature("Polygon", [self._circle(n, e, tol)], f"waypoint {i + 1}: tolerance "
                                     f"{tol:g} m", kind="tolerance", waypoint=i + 1, style=style))
            features.append(_feature("Point", self._lonlat(n, e)[0], f"waypoint {i + 1} (heading "
                                     f"{math.degrees(psi) % 360:.0f}°, hold {hold:g} s)", kind="waypoint",
                                     waypoint=i + 1, heading_deg=round(math.degrees(psi) % 360, 3), hold_s=hold,
                                     in_plan=ahead))
        if station_keeping:
            features.append(_feature("Polygon", [self._circle(*start, tol)], f"station keeping: tolerance {tol:g} m",
                                     kind="tolerance", style={"color": REFERENCE_COLOR, "weight": 1,
                                                              "fillOpacity": 0.2}))
            features.append(_feature("Point", self._lonlat(*start)[0], "station keeping", kind="station"))
        else:
            for k, ((n0, e0), (n1, e1)) in enumerate(zip(self._path, self._path[1:])):
                features.append(_feature("LineString", self._lonlat([n0, n1], [e0, e1]),
                                         f"leg {first_waypoint + k + 1}: to waypoint {first_waypoint + k + 1}",
                                         kind="leg", leg=first_waypoint + k + 1,
                                         style={"color": PLAN_COLOR, "weight": 3}))
        return {"type": "FeatureCollection", "features": features}

    # -- ticks -------------------------------------------------------------------------------------------------
    def tick(self, t: float, t_ns: int, out, tau: Sequence[float]) -> list[tuple[str, dict]]:
        """A control cycle's view messages (none when the last ones are more recent than the view rate)."""
        if self._last is not None and t - self._last < self._interval - self._slack:
            return []
        self._last = t
        msgs: list[tuple[str, dict]] = []
        est = out.estimate
        if est is not None and _finite(est.p[0], est.p[1]):
            msgs.append((T.MAP_ESTIMATE, self._fix(t_ns, est.p, est.cov, T.FRAME_BODY, ESTIMATE_COLOR)))
        p_d = np.asarray(out.reference.p_d, dtype=float)
        if _finite(p_d[0], p_d[1]):
            msgs.append((T.MAP_REFERENCE, self._fix(t_ns, p_d, None, "reference", REFERENCE_COLOR)))
        saturated = None if out.allocation is None else out.allocation.saturated
        msgs.append((T.SCENE_VESSEL, self.scene(t_ns, tau, saturated, p_d)))
        return msgs

    def _fix(self, t_ns: int, p, cov, frame_id: str, rgb: str) -> dict:
        lat, lon = self.frame.to_latlon(float(p[0]), float(p[1]))
        enu = None
        if cov is not None:
            c = np.asarray(cov, dtype=float)
            if c.shape == (6, 6) and np.all(np.isfinite(c[:2, :2])):
                ca, sa = math.cos(self._rotation), math.sin(self._rotation)
                j = np.array([[ca, -sa], [sa, ca]])  # frame (north, east) → true (north, east), as to_latlon
                ne = j @ c[:2, :2] @ j.T
                enu = [ne[1, 1], ne[1, 0], 0.0, ne[0, 1], ne[0, 0], 0.0, 0.0, 0.0, 0.0]
        return T.location_fix(t_ns, float(lat), float(lon), None, frame_id=frame_id, covariance=enu,
                              color=V.hex_color(rgb))

    def scene(self, t_ns: int, tau: Sequence[float], saturated=None, p_d=None) -> dict:
        """The whole 3D scene: the vessel (body frame), its reference ghost and the plan (ned)."""
        length = self.length
        arrows = []
        tau = np.asarray(tau, dtype=float).ravel()
        sat = [False] * len(tau) if saturated is None else [bool(s) for s in np.asarray(saturated).ravel()]
        for i, ((x, y), a) in enumerate(zip(self.positions, self.alpha)):
            f = float(tau[i]) if i < len(tau) else 0.0
            total = self._m_per_newton * f if math.isfinite(f) else 0.0  # the whole arrow ∝ thrust
            if total < 0.005 * length:  # nothing to see (and no head without a shaft)
                continue
            head = min(0.06 * length, 0.4 * total)
            arrows.append(V.arrow(V.pose(x, y, 0.0, V.yaw(a)), total - head, 0.02 * length, head, 0.05 * length,
                                  self._saturated_color if i < len(sat) and sat[i] else self._thrust_color))
        entities = [V.entity(t_ns, T.FRAME_BODY, "vessel", arrows=arrows, **self._hull)]
        if p_d is not None and _finite(*p_d):
            n, e, psi = (float(x) for x in p_d[:3])
            q = V.yaw(psi)
            outline, fill = self._ghost_colors
            entities.append(V.entity(
                t_ns, T.FRAME_NED, "reference",
                lines=[V.line(self.outline, outline, 2.0, kind=V.LINE_LOOP, at=V.pose(n, e, 0.0, q),
                              scale_invariant=True)],
                cubes=[V.cube(V.pose(n + self._x0 * math.cos(psi), e + self._x0 * math.sin(psi), -0.5 * self.height,
                                     q), self._box_size, fill)]))
        entities.append(V.entity(t_ns, T.FRAME_NED, "plan", **self._plan_shapes))
        return V.scene_update(entities)


def _feature(geometry: str, coordinates, name: str, *, style: dict | None = None, **properties) -> dict:
    """A GeoJSON Feature; ``name`` is the Map's tooltip, ``style`` Leaflet's path options (how the Map draws it)."""
    props = {"name": name, **properties}
    if style is not None:
        props["style"] = style
    return {"type": "Feature", "geometry": {"type": geometry, "coordinates": coordinates}, "properties": props}

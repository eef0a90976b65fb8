"""The Map's and the 3D panel's channels of a fresh mock recording (read with the ``mcap`` package), and the
Foxglove layout shipped with asvops: the plan on the map where the waypoints are, the estimate and the reference
where the loop had them, a transform tree that chains to one root and puts the thrusters where the profile has
them, a scene whose arrows are the commanded thrusts, and a layout naming what a recording holds."""

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from asvops.geo import LocalFrame, geodesic_distance_m
from asvops.profiles import load_mission
from asvops.recording import topics as T
from asvops.recording import visuals as V
from asvops.runtime.views import RunView

from test_portable import read_channels

LAYOUT = Path(__file__).resolve().parents[2] / "asvops" / "data" / "foxglove-layout.json"


@pytest.fixture(scope="module")
def channels(mock_run):
    return read_channels(mock_run)


@pytest.fixture(scope="module")
def mission():
    return load_mission("tank-setpoint")


@pytest.fixture(scope="module")
def frame(channels):
    """The run's frame, from what the recording says of it (its first plan)."""
    p = channels[T.RUN_PLAN]["messages"][0]
    return LocalFrame(p["origin_lat"], p["origin_lon"], p["north"], p["declination_deg"])


def _at(channels, topic):
    """{log time: message} of a topic (a tick's messages share their log time)."""
    ch = channels[topic]
    return dict(zip(ch["log_times"], ch["messages"]))


def _features(message, kind=None):
    doc = json.loads(message["geojson"])
    assert doc["type"] == "FeatureCollection"
    return [f for f in doc["features"] if kind is None or f["properties"].get("kind") == kind]


def _lonlat(frame, north, east):
    lat, lon = frame.to_latlon(north, east)
    return [float(lon), float(lat)]


# ---------------------------------------------------------------------------------------------------- the map

def test_the_plan_on_the_map_has_the_waypoints_as_lon_lat_points(channels, mission, frame):
    plans = channels[T.MAP_PLAN]["messages"]
    assert len(plans) == len(channels[T.RUN_PLAN]["messages"]) == 2  # the start, and the re-plan at the loss
    wps = mission.waypoints_ned(frame)
    for message in plans:
        points = _features(message, "waypoint")
        assert len(points) == len(wps) >= 1
        for (n, e, _), point in zip(wps, points):
            assert point["geometry"]["type"] == "Point"
            lon, lat = point["geometry"]["coordinates"]  # GeoJSON: [longitude, latitude]
            assert [lon, lat] == pytest.approx(_lonlat(frame, n, e), abs=1e-9)
            assert geodesic_distance_m(frame.lat0, frame.lon0, lat, lon) == pytest.approx(math.hypot(n, e), abs=1e-3)


def test_the_plan_has_legs_from_the_planned_start_tolerance_circles_and_the_geofence(channels, mission, frame):
    for plan, message in zip(channels[T.RUN_PLAN]["messages"], channels[T.MAP_PLAN]["messages"]):
        legs = _features(message, "leg")
        assert legs and all(f["geometry"]["type"] == "LineString" for f in legs)
        start = legs[0]["geometry"]["coordinates"][0]
        assert start == pytest.approx(_lonlat(frame, *plan["start_pose"][:2]), abs=1e-9)
        n, e, _ = mission.waypoints_ned(frame)[-1]
        assert legs[-1]["geometry"]["coordinates"][-1] == pytest.approx(_lonlat(frame, n, e), abs=1e-9)
        for kind, centre, radius in (("geofence", (0.0, 0.0), mission.geofence_radius_m),
                                     ("tolerance", (n, e), mission.tolerance_m)):
            (circle,) = _features(message, kind)
            assert circle["geometry"]["type"] == "Polygon"
            ring = circle["geometry"]["coordinates"][0]
            assert ring[0] == ring[-1] and len(ring) > 16
            clat, clon = frame.to_latlon(*centre)
            for lon, lat in ring:
                assert geodesic_distance_m(float(clat), float(clon), lat, lon) == pytest.approx(radius, rel=1e-3)


def test_the_estimate_and_the_reference_on_the_map_are_the_loops(channels, frame):
    est, ref = _at(channels, T.STATE_ESTIMATE), _at(channels, T.CONTROL_REFERENCE)
    for topic, source, key in ((T.MAP_ESTIMATE, est, "p"), (T.MAP_REFERENCE, ref, "p_d")):
        fixes = _at(channels, topic)
        assert len(fixes) >= 0.4 * len(source)  # 5 Hz of a 10 Hz loop
        for log_time, fix in fixes.items():
            p = source[log_time][key]
            assert [fix["longitude"], fix["latitude"]] == pytest.approx(_lonlat(frame, p[0], p[1]), abs=1e-10)
            assert fix["timestamp"] == V.stamp(log_time)
    cov = [f["position_covariance"] for f in channels[T.MAP_ESTIMATE]["messages"]]
    assert all(c[0] > 0 and c[4] > 0 and c[8] == 0 for c in cov)  # the Kalman filter's, east-north-up


def test_the_view_rate_is_modest(channels):
    ticks = channels[T.LOOP_TIMING]["log_times"]
    loop_s = (ticks[-1] - ticks[0]) / 1e9
    for topic in (T.MAP_ESTIMATE, T.SCENE_VESSEL):
        times = np.array(channels[topic]["log_times"]) / 1e9
        assert len(times) / loop_s == pytest.approx(5.0, rel=0.1)
        assert np.diff(times).min() >= 0.15


# ------------------------------------------------------------------------------------------ the transform tree

def _transforms(channels):
    tfs = [tf for m in channels[T.TF_STATIC]["messages"] for tf in m["transforms"]]
    return tfs + channels[T.STATE_POSE]["messages"]


def _matrix(tf):
    q, t = tf["rotation"], tf["translation"]
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = [t["x"], t["y"], t["z"]]
    return m


def test_the_transform_tree_chains_every_frame_to_one_root(channels, mission):
    parent: dict[str, str] = {}
    for tf in _transforms(channels):
        child = tf["child_frame_id"]
        assert parent.setdefault(child, tf["parent_frame_id"]) == tf["parent_frame_id"], child  # one parent
    names = [t.name for t in mission.profile().thrusters]
    assert set(parent) == {"ned", "base_link", "gps", *(f"thruster/{n}" for n in names)}
    roots = set()
    for frame in parent:
        seen = [frame]
        while seen[-1] in parent:
            seen.append(parent[seen[-1]])
            assert len(seen) <= len(parent) + 1, f"a cycle: {seen}"
        roots.add(seen[-1])
    assert roots == {"enu"}
    assert parent["ned"] == "enu" and parent["base_link"] == "ned"


def test_the_tree_puts_the_thrusters_where_the_profile_has_them_seen_from_above(channels, mission):
    """Through enu → ned → base_link → thruster: a thruster's position and thrust direction in ENU (x east,
    y north, z up), computed here from the pose and the polar geometry, and ned's axes as ENU sees them."""
    statics = {tf["child_frame_id"]: _matrix(tf)
               for m in channels[T.TF_STATIC]["messages"] for tf in m["transforms"]}
    enu_ned = statics["ned"]
    assert np.allclose(enu_ned[:3, :3] @ [1, 0, 0], [0, 1, 0])  # north is y
    assert np.allclose(enu_ned[:3, :3] @ [0, 1, 0], [1, 0, 0])  # east is x
    assert np.allclose(enu_ned[:3, :3] @ [0, 0, 1], [0, 0, -1])  # down is -z
    pose = channels[T.STATE_POSE]["messages"][len(channels[T.STATE_POSE]["messages"]) // 2]
    n, e = pose["translation"]["x"], pose["translation"]["y"]
    psi = 2 * math.atan2(pose["rotation"]["z"], pose["rotation"]["w"])
    for t in mission.profile().thrusters:
        m = enu_ned @ _matrix(pose) @ statics[f"thruster/{t.name}"]
        th, a = math.radians(t.theta_deg), math.radians(t.alpha_deg)
        x, y = t.r_m * math.cos(th), t.r_m * math.sin(th)  # body: forward, starboard
        north, east = n + x * math.cos(psi) - y * math.sin(psi), e + x * math.sin(psi) + y * math.cos(psi)
        assert m[:3, 3] == pytest.approx([east, north, 0.0], abs=1e-6)
        push = m[:3, :3] @ [1, 0, 0]  # the thruster frame's x axis: its thrust, clockwise from north by ψ + α
        assert push == pytest.approx([math.sin(psi + a), math.cos(psi + a), 0.0], abs=1e-6)
    arm = mission.profile().devices.lever_arm_m
    assert statics["gps"][:3, 3] == pytest.approx([arm[0], arm[1], 0.0])


# ------------------------------------------------------------------------------------------------ the 3D scene

def test_the_scene_has_the_vessel_its_thrust_arrows_the_ghost_and_the_plan(channels, mission):
    profile = mission.profile()
    commands, refs = _at(channels, T.MOTORS_COMMAND), _at(channels, T.CONTROL_REFERENCE)
    scenes = _at(channels, T.SCENE_VESSEL)
    places = [(t.r_m * math.cos(math.radians(t.theta_deg)), t.r_m * math.sin(math.radians(t.theta_deg)))
              for t in profile.thrusters]
    per_newton = []
    for log_time, scene in scenes.items():
        entities = {e["id"]: e for e in scene["entities"]}
        assert set(entities) == {"vessel", "reference", "plan"}
        vessel = entities["vessel"]
        assert vessel["frame_id"] == "base_link" and entities["reference"]["frame_id"] == "ned"
        assert len(vessel["spheres"]) == len(profile.thrusters) and vessel["cubes"] and vessel["lines"]
        tau = commands[log_time]["tau_N"]
        drawn = {}
        for arrow in vessel["arrows"]:  # which thruster: by where its tail is
            i = next(i for i, (x, y) in enumerate(places)
                     if math.hypot(arrow["pose"]["position"]["x"] - x, arrow["pose"]["position"]["y"] - y) < 1e-3)
            assert i not in drawn
            drawn[i] = arrow
        for i, (t, f) in enumerate(zip(profile.thrusters, tau)):
            if f == 0.0:
                assert i not in drawn
            elif f >= 0.05 * t.tau_max_n:
                assert i in drawn, (log_time, t.name, f)
            if i in drawn:
                arrow = drawn[i]
                push = _matrix({"rotation": arrow["pose"]["orientation"], "translation": {"x": 0, "y": 0, "z": 0}})
                a = math.radians(t.alpha_deg)
                assert push[:3, :3] @ [1, 0, 0] == pytest.approx([math.cos(a), math.sin(a), 0.0], abs=1e-6)
                per_newton.append((arrow["shaft_length"] + arrow["head_length"]) / f)
        ghost = entities["reference"]["lines"][0]["pose"]
        p_d = refs[log_time]["p_d"]
        assert [ghost["position"]["x"], ghost["position"]["y"]] == pytest.approx(p_d[:2], abs=1e-3)
        assert entities["plan"]["lines"][0]["type"] == V.LINE_STRIP
    assert len(per_newton) > 100  # every arrow as long as its thrust, on one scale (to the rounding)
    assert max(per_newton) == pytest.approx(min(per_newton), rel=0.02)


def test_the_ghost_and_the_arrows_turn_like_the_vessel():
    """Orientations: yaw ψ about the down axis (clockwise from above) turns +x to (cos ψ, sin ψ) in NED."""
    for psi in (-3.0, -0.5, 0.0, 1.0, 2.5):
        m = _matrix({"rotation": V.yaw(psi), "translation": {"x": 0, "y": 0, "z": 0}})
        assert m[:3, :3] @ [1, 0, 0] == pytest.approx([math.cos(psi), math.sin(psi), 0.0], abs=1e-9)


# ------------------------------------------------------------------------------------------ other missions

def test_geographic_waypoints_in_a_magnetic_frame_land_where_the_mission_puts_them():
    m = load_mission("mill-creek")  # magnetic north, declination −11°, waypoints in lat/lon
    frame = m.frame()
    view = RunView(m.profile(), m, frame)
    (_, tf), (_, plan) = view.plan(1_700_000_000_000_000_000, [0.0, 0.0, 0.0])
    points = _features(plan, "waypoint")
    for w, point in zip(m.waypoints, points):
        assert point["geometry"]["coordinates"] == pytest.approx([w.lon, w.lat], abs=1e-8)
    assert len(tf["transforms"]) == 2 + len(m.profile().thrusters)
    # the covariance turns with the frame: σ² along the frame's north is σ² along 11° west of true north
    fix = view._fix(0, [0.0, 0.0, 0.0], np.diag([4.0, 1.0, 0, 0, 0, 0]), "base_link", "#000000")
    c = np.array(fix["position_covariance"]).reshape(3, 3)
    d = math.radians(-11.0)
    north = np.array([math.sin(d), math.cos(d)])  # the frame's north in (east, north)
    assert north @ c[:2, :2] @ north == pytest.approx(4.0) and np.trace(c) == pytest.approx(5.0)
    assert fix["position_covariance_type"] == 3


def test_station_keeping_plans_a_point_and_no_legs():
    m = load_mission("tank-setpoint")
    view = RunView(m.profile(), m, m.frame())
    (_, _), (_, plan) = view.plan(0, [1.0, 2.0, 0.5], station_keeping=True)
    assert not _features(plan, "leg") and len(_features(plan, "station")) == 1
    scene = view.scene(0, [0.0] * 6)
    plan_entity = next(e for e in scene["entities"] if e["id"] == "plan")
    assert plan_entity["lines"] == [] and len(plan_entity["cylinders"]) == 1


# ---------------------------------------------------------------------------------------------------- layout

def _resolve(message, path: str) -> list:
    """The values at a message path like ``error.north_m`` or ``thrusters[2].thrust_N`` (Foxglove's syntax)."""
    value = message
    for name, index in re.findall(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?", path):
        if not isinstance(value, dict) or name not in value:
            return []
        value = value[name]
        if index:
            if not isinstance(value, list) or int(index) >= len(value):
                return []
            value = value[int(index)]
    return [value]


def test_the_layout_is_json_naming_what_a_recording_holds(channels):
    text = V.foxglove_layout()
    assert text == LAYOUT.read_bytes()
    layout = json.loads(text)
    assert set(layout) >= {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    configs = layout["configById"]

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    assert sorted(leaves(layout["layout"])) == sorted(configs)  # every panel placed, once
    kinds = {key.split("!")[0] for key in configs}
    assert kinds == {"map", "3D", "Plot", "RosOut"}

    topics = set(channels)
    the_map = next(c for k, c in configs.items() if k.startswith("map!"))
    assert {T.GPS_FIX, T.MAP_ESTIMATE, T.MAP_REFERENCE, T.MAP_PLAN} <= set(the_map["topicColors"]) <= topics
    assert the_map["followTopic"] in topics and not set(the_map["disabledTopics"]) & set(the_map["topicColors"])
    three_d = next(c for k, c in configs.items() if k.startswith("3D!"))
    assert set(three_d["topics"]) == {T.SCENE_VESSEL}
    frames = {tf[k] for tf in _transforms(channels) for k in ("parent_frame_id", "child_frame_id")}
    assert three_d["followTf"] in frames and {layer["frameId"] for layer in three_d["layers"].values()} <= frames
    log = next(c for k, c in configs.items() if k.startswith("RosOut!"))
    assert log["topicToRender"] == T.EVENTS
    plotted = [p["value"] for k, c in configs.items() if k.startswith("Plot!") for p in c["paths"]]
    assert {"/control/tracking.error.north_m", "/control/tracking.error.east_m", "/control/tracking.error.heading_deg",
            "/allocation.thrusters[0].thrust_N"} <= set(plotted)
    for value in plotted:
        topic, _, path = value.partition(".")
        assert topic in topics, value
        found = [v for m in channels[topic]["messages"] for v in _resolve(m, path)]
        assert found and all(isinstance(v, (int, float)) for v in found), value

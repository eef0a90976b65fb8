"""What the loop ran with, rebuilt from a recording: :class:`Setup` and :func:`load_setup`, with the what-if
overrides (another profile, ``--set`` through :func:`apply_settings`, disabled thrusters, another allocator or
planner) and :func:`toml_text`, which writes a changed profile back as TOML."""

from __future__ import annotations

import copy
import json
import math
import re
import tempfile
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from asvops.devices.motors import thrust_maps
from asvops.devices.thrust_map import ThrustMap
from asvops.errors import AsvopsError, ConfigError, InputError, RecordingError
from asvops.geo import LocalFrame
from asvops.profiles import Mission, Profile, load_profile, parse_mission, parse_profile
from asvops.recording import topics as T
from asvops.recording.reader import Recording
from asvops.replay.summary import _recorded_rate
from asvops.runtime.config import build_run, replan, station_keeping
from asvops.runtime.step import StepParams, StepState

ALLOCATOR_METHODS = ("active_set", "clarabel", "bvls")


# ---------------------------------------------------------------------------------------------------- the set-up

@dataclass(frozen=True, eq=False)
class Setup:
    """What the loop ran with (or the what-if variant of it), rebuilt from a recording by :func:`load_setup`.

    ``params`` are the step parameters with the recorded ``t_start``; :meth:`initial_state` the state before the
    first tick. ``maps`` turn newtons into the command integers of ``wiring`` ("roboteq": AX3500 counts 0..127,
    "rabbit": hub per-mille). ``overrides`` says, for people, what differs from the recording (empty: nothing).
    """

    profile: Profile
    mission: Mission
    params: StepParams
    state0: StepState  # before the first tick
    maps: tuple[ThrustMap, ...]
    wiring: str
    plan: dict
    start_pose: np.ndarray
    frame: LocalFrame
    allocator_method: str
    disabled: tuple[int, ...]
    overrides: tuple[str, ...]
    profile_file: tuple[str, bytes]
    mission_file: tuple[str, bytes]
    recorded_thrusters: int | None = None  # how many thrusters the recorded commands have
    recorded_rate_hz: float = math.nan  # the recorded loop's rate (the ticks are the recorded ones)
    waypoints_ned: np.ndarray | None = None  # the mission's waypoints in the recorded frame, for re-plans
    method: str = "feasible"  # the planner
    hold_at_end: bool = False  # the run kept station at the last waypoint after the mission (--hold-at-end)

    def initial_state(self) -> StepState:
        return self.state0

    def replanned(self, params: StepParams, state: StepState, plan: Mapping) -> tuple[StepParams, StepState]:
        """The step's parameters and state from a recorded re-plan on, by the loop's own :func:`replan`: the
        thrusters the plan leaves out (and this set-up's disabled ones) are lost, the rest of the mission
        (waypoints from ``first_waypoint``, the remaining ``holds_s``) is planned from the plan's start pose,
        and ``t_start`` and the time left are the plan's.

        Raises:
            RecordingError: a plan message without what a re-plan needs.
            AsvopsError: the thrusters left do not positively span R³ (Assumption 4).
        """
        try:
            lost = {int(i) for i in plan.get("disabled_thrusters") or ()} | set(self.disabled)
            first = int(plan.get("first_waypoint") or 0)
            holds = [float(h) for h in plan["holds_s"]]
            start = np.array([float(x) for x in plan["start_pose"]], dtype=np.float64)
            t_start = float(plan["t_start"])
            limit = plan.get("time_limit_s")
            time_limit = math.inf if limit is None else float(limit)
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordingError(f"a re-plan in the recording lacks what the rerun needs ({exc!r}): {plan}") from None
        if start.shape != (3,) or not 0 <= first < len(self.waypoints_ned) or any(i >= self.params.allocator.n
                                                                                 for i in lost):
            raise RecordingError(f"a re-plan in the recording does not fit the mission and profile: {plan}")
        if plan.get("station_keeping") is True:  # joystick h, --hold-at-end: hold the plan's pose
            return station_keeping(self.profile, params, start, t_start, method=self.method), state
        try:
            return replan(self.profile, params, state, waypoints_ned=self.waypoints_ned[first:], holds=holds,
                          start_pose=start, t_start=t_start, time_limit_s=time_limit, lost=lost,
                          method=self.method, allocator_method=self.allocator_method)
        except AsvopsError as exc:
            raise AsvopsError(f"the recording re-plans at t = {t_start:.1f} s ({plan.get('reason')}); {exc}") from None

    def commands(self, tau: np.ndarray) -> np.ndarray:
        """Command integers for thrusts ``tau`` of shape (N,) or (k, N), as ``Motors.command`` makes them.

        Vectorised over ticks: the thrust map's arithmetic is elementwise IEEE, so a batch gives exactly the
        integers one call per tick gives."""
        tau = np.asarray(tau, dtype=np.float64)
        one = tau.ndim == 1
        tau2 = tau[None, :] if one else tau
        name = "permille_for" if self.wiring == "rabbit" else "counts_for"
        cols = [np.asarray(getattr(m, name)(tau2[:, i]), dtype=np.int64) for i, m in enumerate(self.maps)]
        out = np.column_stack(cols) if cols else np.zeros((tau2.shape[0], 0), dtype=np.int64)
        return out[0] if one else out


def _attachments(recording: Recording) -> tuple[tuple[str, bytes, dict] | None, tuple[str, bytes, dict] | None]:
    """The recording's (profile, mission) TOML attachments: (file name, bytes, parsed TOML), or None each."""
    profiles, missions = [], []
    for name, data in recording.attachments.items():
        try:
            doc = tomllib.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError):
            continue
        if "waypoints" in doc:
            missions.append((name, data, doc))
        elif "thrusters" in doc:
            profiles.append((name, data, doc))
    wanted = recording.metadata.get("profile")
    profiles.sort(key=lambda p: p[2].get("name", Path(p[0]).stem) != wanted)  # the recorded profile first
    return (profiles[0] if profiles else None), (missions[0] if missions else None)


_KEY_PART = re.compile(r"([A-Za-z0-9_-]+)(?:\[(\d+)\])?\Z")
_BARE_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]*\Z")


def _parse_value(text: str, source: str, key: str) -> object:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError as exc:
        if _BARE_WORD.match(text) and text not in ("true", "false", "inf", "nan"):
            return text  # a bare word is a string: --set estimation.method=lowpass
        raise ConfigError(source, key, f"got {text!r}, which is not a TOML value ({exc}); expected e.g. 0.5, "
                          "[0.4, 0.4, 4], true or \"lowpass\"") from None


def apply_settings(data: dict, settings: Sequence[str], source: str) -> dict:
    """A copy of a parsed profile TOML ``data`` with each ``KEY=VALUE`` of ``settings`` applied.

    KEY is dotted into the tables (``control.kp``); ``name[i]`` picks element i (0-based, as the profile's
    error messages count) of an array or array of tables (``thrusters[2].tau_max_N``, ``control.kp[2]``).
    VALUE is read as a TOML value (a bare word as a string). Missing tables are created, so an unknown key
    reaches the profile loader, which rejects it with its usual message.

    Raises:
        ConfigError: a setting without ``=``, a malformed key, a path through something that is not a table,
            or a value that is not TOML (naming ``source`` and the key).
    """
    out = copy.deepcopy(data)
    for item in settings:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key:
            raise ConfigError(source, None, f"--set {item!r}: expected KEY=VALUE, e.g. control.kp=[0.4,0.4,4]")
        value = _parse_value(text, source, key)
        parts = key.split(".")
        node: object = out
        walked = []
        for depth, part in enumerate(parts):
            m = _KEY_PART.match(part)
            if m is None:
                raise ConfigError(source, key, f"{part!r} is not a key; expected names like control.kp or "
                                  "thrusters[2].tau_max_N")
            name, index = m.group(1), m.group(2)
            last = depth == len(parts) - 1
            if not isinstance(node, dict):
                raise ConfigError(source, key, f"{'.'.join(walked)} is not a table")
            walked.append(part)
            if index is None:
                if last:
                    node[name] = value
                else:
                    node = node.setdefault(name, {})
                continue
            seq = node.get(name)
            i = int(index)
            if not isinstance(seq, list) or not 0 <= i < len(seq):
                size = len(seq) if isinstance(seq, list) else 0
                raise ConfigError(source, key, f"{name}[{i}] does not exist ({name} has {size} entries)")
            if last:
                seq[i] = value
            else:
                node = seq[i]
    return out


def _is_table_array(v: object) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _toml_string(text: str) -> str:
    # JSON's escapes are all TOML basic-string escapes; TOML also forbids a raw DEL, which JSON leaves alone
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_string(k)


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if v != v:
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # the shortest text that reads back to the same double
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise InputError(f"cannot write {type(v).__name__} {v!r} as TOML")


def toml_text(data: Mapping, comment: str = "") -> str:
    """``data`` (parsed TOML: tables, arrays of tables, strings, numbers, booleans, arrays) as TOML text that
    reads back to the same values; ``comment`` lines go on top."""
    lines = [f"# {line}" for line in comment.splitlines()]

    def table(path: list[str], d: Mapping) -> None:
        for k, v in d.items():
            if not isinstance(v, dict) and not _is_table_array(v):
                lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in d.items():
            name = ".".join(_toml_key(p) for p in [*path, k])
            if isinstance(v, dict):
                lines.extend(["", f"[{name}]"])
                table([*path, k], v)
            elif _is_table_array(v):
                for item in v:
                    lines.extend(["", f"[[{name}]]"])
                    table([*path, k], item)

    table([], data)
    return "\n".join(lines) + "\n"


def _thruster_index(profile: Profile, ref: str) -> int:
    names = [t.name for t in profile.thrusters]
    ref = ref.strip()
    if ref in names:
        return names.index(ref)
    lower = [n.lower() for n in names]
    if ref.lower() in lower:
        return lower.index(ref.lower())
    if ref.isdigit() and 1 <= int(ref) <= len(names):
        return int(ref) - 1
    listing = ", ".join(f"{i + 1} ({n})" for i, n in enumerate(names))
    raise AsvopsError(f"--disable thruster {ref}: {profile.name} has no such thruster; expected a number 1-"
                      f"{len(names)} or a name: {listing}")


def _read_plan(recording: Recording) -> dict:
    for _, _, msg in recording.messages([T.RUN_PLAN]):
        return msg
    why = " (the file is truncated)" if recording.truncated else ""
    raise RecordingError(f"{recording.path}: no /run/plan message{why}: the run never reached its control loop, so "
                         "there is nothing to rerun")


def load_setup(recording: Recording, *, profile: str | Path | None = None, settings: Sequence[str] = (),
               disable: Sequence[str] = (), allocator: str | None = None, method: str | None = None) -> Setup:
    """Rebuild the loop's set-up from ``recording`` (see the :mod:`asvops.replay` docstring), with
    optional overrides.

    Args:
        profile: another profile (a shipped name or a path) instead of the attached one.
        settings: ``KEY=VALUE`` changes to the profile's TOML (:func:`apply_settings`), re-validated.
        disable: thrusters (1-based numbers or names) to treat as dead: τ_max = 0 in the allocator and in the
            plan of the reference (and in every re-plan the recording holds). It replaces the set the
            recording started with (none, for a loop's recording; a rerun recording's own).
        allocator: ``active_set`` (the loop's), ``clarabel`` or ``bvls``.
        method: planner; default the recorded one.

    Raises:
        RecordingError: no ``/run/plan``, or no mission/profile attachment.
        ConfigError: a bad ``--set`` or a profile that no longer validates.
        AsvopsError: unknown thruster or allocator, or the remaining thrusters do not positively span R³.
    """
    plan = _read_plan(recording)
    prof_att, mission_att = _attachments(recording)
    if mission_att is None:
        raise RecordingError(f"{recording.path}: the mission file is not attached (no TOML attachment with "
                             "[[waypoints]]); cannot rerun")
    overrides: list[str] = []
    if profile is not None:
        prof = load_profile(profile)
        source = prof.source
        try:
            raw = Path(source).read_bytes()
        except OSError as exc:
            raise ConfigError(source, None, f"cannot read: {exc.strerror or exc}") from None
        prof_name, prof_data = Path(source).name, tomllib.loads(raw.decode("utf-8"))
        overrides.append(f"profile {prof.name} ({source})")
    else:
        if prof_att is None:
            raise RecordingError(f"{recording.path}: the vessel profile is not attached (no TOML attachment with "
                                 "[[thrusters]]); give one with --profile")
        prof_name, raw, prof_data = prof_att
        # errors name the attachment and the recording; the name a profile without one gets is still its stem
        prof_data = dict(prof_data)
        prof_data.setdefault("name", Path(prof_name).stem)
        source = f"{prof_name} (attached to {recording.path})"
        prof = parse_profile(prof_data, source)
    if settings:
        prof_data = apply_settings(prof_data, settings, source)
        prof = parse_profile(prof_data, source)
        overrides.extend(f"set {s.strip()}" for s in settings)
        # the profile as rerun, so that a rerun recording carries what produced it
        text = toml_text(prof_data, f"{prof_name} with " + ", ".join(s.strip() for s in settings)
                         + " (written by asvops replay)")
        if tomllib.loads(text) != prof_data:  # pragma: no cover - the writer covers every TOML value kind
            raise AsvopsError(f"{source}: the changed profile does not survive writing it as TOML")
        raw = text.encode()

    # the mission, its profile reference pointed at the profile in use (the mission's own reference may be a
    # path relative to where it lived when the run started)
    m_name, m_raw, m_data = mission_att
    with tempfile.TemporaryDirectory(prefix="asvops-replay-") as tmp:
        p_path = Path(tmp) / Path(prof_name).name
        p_path.write_bytes(raw)
        m_data = dict(m_data, profile=str(p_path))
        try:
            mission = parse_mission(m_data, m_name)
        except ConfigError as exc:
            raise ConfigError(f"{m_name} (attached to {recording.path})", exc.key, exc.problem) from None
    mission = replace(mission, profile_path=Path(prof.source))

    method_used = method or str(plan.get("method") or "feasible")
    if method is not None and method != plan.get("method"):
        overrides.append(f"planner {method}")
    meta = recording.metadata
    recorded_alloc = "active_set"
    # thrusters left out from the start (numbered from 1, as people and --disable number them)
    first_dead = plan.get("disabled_thrusters")
    recorded_dead = tuple(str(i + 1) for i in first_dead if type(i) is int) if isinstance(first_dead, list) else ()
    if meta.get("mode") == "rerun":
        # a rerun recording says which allocator and dead thrusters produced it: rerunning it reruns that
        recorded_alloc = meta.get("allocator") or recorded_alloc
        recorded_dead += tuple(x for x in meta.get("disabled_thrusters", "").split(",") if x)
    alloc = allocator or recorded_alloc
    if alloc not in ALLOCATOR_METHODS:
        raise AsvopsError(f"--allocator {alloc}: expected one of {', '.join(ALLOCATOR_METHODS)}")
    if alloc != recorded_alloc:
        overrides.append(f"allocator {alloc}")

    disabled = tuple(sorted({_thruster_index(prof, d) for d in (disable or recorded_dead)}))
    recorded_disabled = tuple(sorted({_thruster_index(prof, d) for d in recorded_dead}))
    if disabled != recorded_disabled:
        names = ", ".join(prof.thrusters[i].name for i in disabled) or "none"
        overrides.append(f"disabled thruster(s) {names}")

    lat, lon = plan.get("origin_lat"), plan.get("origin_lon")
    if lat is None or lon is None:
        frame = mission.frame()
    else:
        frame = LocalFrame(lat, lon, mission.north, mission.declination_deg)
    start = plan.get("start_pose")
    t_start = plan.get("t_start")
    if not (isinstance(start, list) and len(start) == 3 and all(isinstance(x, (int, float)) for x in start)
            and isinstance(t_start, (int, float))):
        raise RecordingError(f"{recording.path}: the /run/plan message lacks t_start or a start_pose of three numbers")
    start_pose = np.array(start, dtype=np.float64)
    # as the loop builds its run: plan from the recorded measured pose, with the recorded t_start
    waypoints = mission.waypoints_ned(frame)
    holds = plan.get("holds_s")
    if not (isinstance(holds, list) and len(holds) == len(mission.waypoints)
            and all(isinstance(h, (int, float)) for h in holds)):
        holds = [w.hold_s for w in mission.waypoints]
    params, state0 = build_run(prof, mission, start_pose, waypoints_ned=waypoints, holds=holds,
                               t_start=float(t_start), method=method_used, allocator_method=alloc, disabled=disabled)
    wiring = recording.metadata.get("wiring") or prof.devices.motors
    recorded_rate = _recorded_rate(recording)
    if not recorded_rate > 0:
        recorded_rate = prof.rate_hz
    recorded_n = None
    for _, _, msg in recording.messages([T.MOTORS_COMMAND]):
        if isinstance(msg.get("commands"), list):
            recorded_n = len(msg["commands"])
            wiring = msg.get("wiring") or wiring
        break
    return Setup(profile=prof, mission=mission, params=params, state0=state0,
                 maps=thrust_maps(prof.thrusters), wiring=str(wiring), plan=dict(plan), start_pose=start_pose,
                 frame=frame, allocator_method=alloc, disabled=disabled, overrides=tuple(overrides),
                 profile_file=(Path(prof_name).name, bytes(raw)), mission_file=(m_name, bytes(m_raw)),
                 hold_at_end=recording.metadata.get("hold_at_end") == "true",
                 recorded_thrusters=recorded_n, recorded_rate_hz=recorded_rate, waypoints_ned=waypoints,
                 method=method_used)

"""``asvops bench``: how fast the in-loop numerics are on this machine, measured side by side.

The command is a list of benchmark sections (:data:`SECTIONS`); each section measures and returns plain rows and
its target checks, the command prints them as one table per section, or everything as one JSON object with
``--json``, and a line on stderr as each section starts and ends (:func:`run_sections` reports it). A new
benchmark is one more :class:`Section`.

Timings are wall-clock (``time.perf_counter_ns`` around each call), interleaved between the methods demand by
demand so that a busy machine slows every method alike. They are noisy on a shared machine: compare the
ratios, and rerun with more ``--samples`` before believing a p99.
"""

from __future__ import annotations

import bisect
import math
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
import typer
from rich import box
from rich.table import Table

from asvops.cli._console import out, print_json, write_line
from asvops.core.allocation import Allocator
from asvops.core.thrusters import positively_spans, tau_bar_net, thrust_matrix
from asvops.profiles import load_profile

if TYPE_CHECKING:
    from asvops.benchmarks.qp_peers import QPPeer


@dataclass(frozen=True)
class BenchOptions:
    """What every section gets: demands per sequence, passes over each sequence, the random seed, and the results
    of the sections that ran before it in the same run, by name (a target relative to another section's figure
    is checked against that figure, measured under the same load)."""

    samples: int
    repeats: int
    seed: int
    earlier: Mapping[str, SectionResult] = field(default_factory=dict)


@dataclass
class SectionResult:
    """A section's output: rows (flat dicts, one per measured line) and target checks."""

    columns: list[tuple[str, str]]  # (key, heading) in display order
    rows: list[dict] = field(default_factory=list)
    checks: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Section:
    name: str
    title: str
    run: Callable[[BenchOptions], SectionResult]
    default: bool = True  # run without --section (False: minutes long, only when named)


# --------------------------------------------------------------------------------------------------------
# allocation

_ALLOC_METHODS = (("asvops", "active_set"), ("clarabel", "clarabel"), ("bvls", "bvls"))
_EXACT_RESIDUAL = 1e-9  # asvops meets a demand when ‖Bτ − τ_net‖ ≤ this × max(1, ‖τ_net‖): rounding, no more


def random_spanning_B(rng: np.random.Generator, n: int, tau_max: float = 25.0) -> np.ndarray:
    """A random layout of n thrusters whose forces positively span R³ (non-spanning draws are redrawn)."""
    while True:
        B = thrust_matrix(rng.uniform(0, 2 * math.pi, n), rng.uniform(0.2, 3.0, n), rng.uniform(0, 2 * math.pi, n))
        if positively_spans(B, np.full(n, tau_max)):
            return B


def smooth_demands(radius: float, m: int) -> np.ndarray:
    """A slowly varying τ_net as a 10 Hz loop would ask for it; it leaves the τ̄_net ball now and then."""
    s = np.arange(m) * 0.1
    return 1.3 * radius * np.column_stack((np.sin(s / 7.0), np.cos(s / 11.0), np.sin(s / 5.0 + 1.0)))


def random_demands(rng: np.random.Generator, radius: float, m: int) -> np.ndarray:
    """Independent τ_net uniform in the cube ±1.5 τ̄_net: no warm start helps."""
    return rng.uniform(-1.5 * radius, 1.5 * radius, (m, 3))


def _percentiles(ns: list[int]) -> tuple[float, float]:
    us = np.asarray(ns, dtype=np.float64) * 1e-3
    return float(np.median(us)), float(np.percentile(us, 99))


def _usna_sim_case() -> tuple[str, np.ndarray, np.ndarray]:
    sim = load_profile("usna-sim")
    return "usna-sim 6", np.array(sim.B), np.array(sim.tau_max)


def _compare_allocations(case: str, B: np.ndarray, tau_max: np.ndarray, seq_name: str, demands: np.ndarray,
                         repeats: int, peers: Sequence[QPPeer]) -> list[dict]:
    """One sequence of demands through asvops, the reference methods and the QP ``peers`` (built for this B),
    interleaved demand by demand so that a busy machine slows them alike: one row per method, asvops's first."""
    allocators = [Allocator(B, 0.0, tau_max, method=method) for _, method in _ALLOC_METHODS]
    labels = [label for label, _ in _ALLOC_METHODS] + [p.name for p in peers]
    terms = [p.linear_terms(demands) for p in peers]  # f (or a) of every demand, before any timing
    times: list[list[int]] = [[] for _ in labels]
    gap = [0.0 for _ in labels]
    extra: list[list[float]] = [[] for _ in labels]  # Σ|τ| − asvops's, on the demands asvops meets
    failed = [0 for _ in labels]
    for _ in range(repeats):
        for a in allocators:
            a.reset()
        for i, t in enumerate(demands):
            scale = max(1.0, float(t @ t))
            f0 = thrust0 = 0.0
            exact = False
            for k, a in enumerate(allocators):
                t0 = time.perf_counter_ns()
                res = a.solve(t)
                times[k].append(time.perf_counter_ns() - t0)
                f = res.residual**2
                thrust = float(np.abs(res.tau).sum())
                if k == 0:
                    f0, thrust0 = f, thrust
                    exact = res.residual <= _EXACT_RESIDUAL * math.sqrt(scale)
                else:
                    gap[k] = max(gap[k], (f - f0) / scale)
                if res.status != "optimal":
                    failed[k] += 1
                if exact:
                    extra[k].append(thrust - thrust0)
            for k, (peer, q) in enumerate(zip(peers, terms), start=len(allocators)):
                qi = q[i]
                t0 = time.perf_counter_ns()
                raw = peer.solve(qi)
                times[k].append(time.perf_counter_ns() - t0)
                tau = peer.solution(raw)
                if tau is None:
                    failed[k] += 1
                    continue
                r = B @ tau - t
                gap[k] = max(gap[k], (float(r @ r) - f0) / scale)
                if exact:
                    extra[k].append(float(np.abs(tau).sum()) - thrust0)
    base_med, base_p99 = _percentiles(times[0])
    rows = []
    for k, label in enumerate(labels):
        med, p99 = _percentiles(times[k])
        rows.append({"case": case, "n": int(B.shape[1]), "sequence": seq_name, "method": label,
                     "median_us": med, "p99_us": p99, "ratio_median": med / base_med,
                     "ratio_p99": p99 / base_p99, "max_objective_gap": gap[k],
                     "extra_thrust_max_N": max(extra[k], default=math.nan),
                     "extra_thrust_mean_N": float(np.mean(extra[k])) if extra[k] else math.nan,
                     "exact_demands": len(extra[k]), "failed": failed[k]})
    return rows


def allocation_section(opts: BenchOptions) -> SectionResult:
    """Solve time of the allocator against Clarabel and scipy BVLS (the same problem, the same tie-break) and
    against DAQP and quadprog (the usual regularised QP), same demands, interleaved in the same run."""
    from asvops.benchmarks.qp_peers import REGULARISATION, available_peers

    rng = np.random.default_rng(opts.seed)
    cases = [_usna_sim_case()]
    for n in (24, 100):
        cases.append((f"random {n}", random_spanning_B(rng, n), np.full(n, 25.0)))
    peer_types, missing = available_peers()
    result = SectionResult(columns=[("case", "case"), ("sequence", "demands"), ("method", "method"),
                                    ("median_us", "med µs"), ("p99_us", "p99 µs"),
                                    ("ratio_median", "×median"), ("ratio_p99", "×p99"),
                                    ("max_objective_gap", "Δ‖r‖²"), ("extra_thrust_max_N", "+N max"),
                                    ("extra_thrust_mean_N", "+N mean")])
    for case, B, tau_max in cases:
        radius = tau_bar_net(B, tau_max)
        peers = [p(B, np.zeros_like(tau_max), tau_max) for p in peer_types]  # H and the bounds: once per B
        sequences = (("smooth", smooth_demands(radius, opts.samples)),
                     ("random", random_demands(rng, radius, opts.samples)))
        for seq_name, demands in sequences:
            result.rows += _compare_allocations(case, B, tau_max, seq_name, demands, opts.repeats, peers)

    def row(case: str, seq: str, method: str) -> dict:
        return next(r for r in result.rows if r["case"] == case and r["sequence"] == seq and r["method"] == method)

    def check(name: str, value: float, limit: float, at_most: bool = True) -> dict:
        return {"name": name, "value": value, "limit": limit, "ok": value <= limit if at_most else value >= limit}

    sim6 = row("usna-sim 6", "smooth", "asvops")
    result.checks = [
        check("N=6 smooth median µs", sim6["median_us"], 20.0),
        check("N=6 smooth p99 µs", sim6["p99_us"], 100.0),
        check("N=6 smooth ×faster than clarabel", row("usna-sim 6", "smooth", "clarabel")["ratio_median"], 5.0,
              at_most=False),
    ]
    for seq in ("smooth", "random"):
        result.checks.append(check(f"N=100 {seq} median µs", row("random 100", seq, "asvops")["median_us"], 500.0))
    result.notes.append("asvops: the numba active set + simplex; clarabel, bvls (scipy lsq_linear): stage 1 by the "
                        "reference solver, then the same compiled tie-break. ×median, ×p99: time over asvops's. "
                        "Δ‖r‖²: the largest (‖Bτ−τ_net‖² − asvops's)/max(1, ‖τ_net‖²) in the run, > 0 when the "
                        "reference is worse.")
    result.notes.append(f"daqp, quadprog: the usual single QP min ‖Bτ−τ_net‖² + {REGULARISATION:g}‖τ‖² within the "
                        "bounds, cold-started, H and the bounds built once per configuration and the linear term of "
                        "every demand before timing, so only the solver's call is timed (quadprog factorises H in "
                        "it, as its default call does). +N max, +N mean: a method's total thrust Σ|τ| (Σ τ, the "
                        "thrusters here being unidirectional) over asvops's least-thrust optimum, on the demands "
                        "asvops meets exactly (nan: none in the sequence); below 0 where the ε‖τ‖² term leaves a "
                        "demand a little short and saves thrust on it.")
    for r in result.rows:
        if r["failed"]:
            result.notes.append(f"{r['method']} on {r['case']} {r['sequence']}: {r['failed']} calls without an "
                                "optimum (a status other than optimal, or no solution).")
    for name in missing:
        result.notes.append(f"{name} is not installed (pip install {name}, or asvops[bench]): its rows are left out.")
    return result


def _check(name: str, value: float, limit: float, at_most: bool = True) -> dict:
    return {"name": name, "value": value, "limit": limit, "ok": value <= limit if at_most else value >= limit}


def _allocation_reference(opts: BenchOptions) -> tuple[float, str]:
    """asvops's N=6 smooth median in µs, the allocation figure other sections' targets are relative to, and where
    it comes from: the allocation section of this run, or (that section not run) measured here as that section
    measures it, interleaved with the same methods (they slow asvops's calls down by what they leave in the
    caches, so measuring asvops alone would give another figure)."""
    earlier = opts.earlier.get("allocation")
    if earlier is not None:
        row = next(r for r in earlier.rows
                   if r["case"] == "usna-sim 6" and r["sequence"] == "smooth" and r["method"] == "asvops")
        return row["median_us"], "the allocation section's usna-sim 6 smooth median"
    from asvops.benchmarks.qp_peers import available_peers

    case, B, tau_max = _usna_sim_case()
    peers = [p(B, np.zeros_like(tau_max), tau_max) for p in available_peers()[0]]
    rows = _compare_allocations(case, B, tau_max, "smooth", smooth_demands(tau_bar_net(B, tau_max), opts.samples),
                                opts.repeats, peers)
    return rows[0]["median_us"], ("the usna-sim 6 smooth allocation median, measured in this section as the "
                                  "allocation section measures it")


def _either_way(value: float, reference: float) -> float:
    """How many times apart two positive figures are, whichever is larger (1: equal)."""
    return max(value / reference, reference / value)


def control_section(opts: BenchOptions) -> SectionResult:
    """One full control step (estimator + reference + controller + allocator) on the paper's simulation move,
    fed the measurements of a simulated run; the same step with Clarabel as the allocator is the baseline."""
    from asvops.benchmarks.qp_peers import available_peers
    from asvops.core.allocation import Allocator as _Allocator
    from asvops.profiles import load_mission
    from asvops.runtime.config import build_run
    from asvops.runtime.step import Fix, HeadingFix, Inputs, step
    from asvops.sim import simulate

    mission = load_mission("paper-sim-move")
    profile = mission.profile()
    run = simulate(profile, mission)
    ticks = run.t[: max(2, min(len(run.t), opts.samples * 2))]
    inputs = [Inputs((Fix(float(t), float(p[0]), float(p[1])),), (HeadingFix(float(t), float(p[2])),))
              for t, p in zip(ticks, run.pose)]
    result = SectionResult(columns=[("case", "case"), ("allocator", "allocator"), ("median_us", "med µs"),
                                    ("p99_us", "p99 µs"), ("ratio_median", "×median")])
    # the allocation the step is held against, measured as the allocation section measures it (among its
    # reference methods), pass by pass between the steps' passes: this host's speed moves by half within a
    # minute, and a step timed in one minute against an allocation timed in another moved the ratio 2.3 to 4.7
    case, B, tau_max = _usna_sim_case()
    peers = [p(B, np.zeros_like(tau_max), tau_max) for p in available_peers()[0]]
    reference_demands = smooth_demands(tau_bar_net(B, tau_max), opts.samples)
    runs = []
    for label, method in (("asvops", "active_set"), ("clarabel", "clarabel")):
        params, state0 = build_run(profile, mission, run.pose[0],
                                   allocator=_Allocator(profile.B, 0.0, profile.tau_max, method=method))
        runs.append((label, params, state0, []))
    reference_us: list[float] = []
    for _ in range(opts.repeats):
        for label, params, state0, times in runs:
            state = state0
            for t, inp in zip(ticks, inputs):
                t0 = time.perf_counter_ns()
                state, _ = step(params, state, inp, float(t))
                times.append(time.perf_counter_ns() - t0)
        rows = _compare_allocations(case, B, tau_max, "smooth", reference_demands, 1, peers)
        reference_us.append(rows[0]["median_us"])
    base = None
    for label, _, _, times in runs:
        med, p99 = _percentiles(times)
        base = base or med
        result.rows.append({"case": "usna-sim 6, paper move", "allocator": label, "median_us": med, "p99_us": p99,
                            "ratio_median": med / base})
    alloc_us = float(np.median(reference_us))
    result.rows.append({"case": "usna-sim 6, smooth demands", "allocator": "asvops: the allocation alone",
                        "median_us": alloc_us, "p99_us": math.nan, "ratio_median": alloc_us / base})
    step_us = result.rows[0]["median_us"]
    result.checks = [_check("control step N=6 median µs", step_us, 50.0),
                     _check("control step N=6 median ÷ allocation N=6 median", step_us / alloc_us, 2.5)]
    result.notes.append("×median: time over the asvops step's; the baseline swaps only the allocator.")
    section = ""
    if opts.earlier.get("allocation") is not None:
        section = f"; the allocation section's, earlier in the run: {_allocation_reference(opts)[0]:.1f} µs"
    result.notes.append(f"the allocation median the step is held against: usna-sim 6 smooth, {alloc_us:.1f} µs, "
                        "measured as the allocation section measures it, one pass after each pass of the steps "
                        f"(the median of {len(reference_us)}){section}.")
    return result


def sim_section(opts: BenchOptions) -> SectionResult:
    """``asvops sim`` of the paper's simulation move: simulated seconds per wall second, at 10 and 100 Hz."""
    from asvops.profiles import load_mission
    from asvops.sim import SimOptions, simulate

    mission = load_mission("paper-sim-move")
    profile = mission.profile()
    simulate(profile, mission)  # compile and warm caches outside the measurement
    result = SectionResult(columns=[("case", "case"), ("rate_hz", "loop Hz"), ("duration_s", "simulated s"),
                                    ("wall_s", "wall s"), ("speedup", "× real time")])
    for rate in (10.0, 100.0):
        best = None
        for _ in range(opts.repeats):
            r = simulate(profile, mission, SimOptions(rate_hz=rate)).summary()
            best = r if best is None or r["wall_s"] < best["wall_s"] else best
        result.rows.append({"case": "paper-sim-move", "rate_hz": rate, "duration_s": best["duration_s"],
                            "wall_s": best["wall_s"], "speedup": best["speedup"]})
    result.checks = [_check("sim at 10 Hz, × real time", result.rows[0]["speedup"], 1000.0, at_most=False),
                     _check("sim at 100 Hz, × real time", result.rows[1]["speedup"], 200.0, at_most=False)]
    result.notes.append("best of --repeats runs; the plant is RK4 with 50 ms substeps.")
    return result


CYCLE_GAP_S = 1e-3


def recorder_section(opts: BenchOptions) -> SectionResult:
    """The loop's cycle (step + the messages it records) with the MCAP recorder running, against the same cycle
    with no recording, side by side on the same inputs. The recorder's writer thread competes for the
    interpreter, so its cost shows up here, not only in the writes."""
    import tempfile
    from pathlib import Path

    from asvops.recording.writer import Recorder
    from asvops.runtime import records
    from asvops.profiles import load_mission
    from asvops.runtime.config import build_run
    from asvops.runtime.step import Fix, HeadingFix, Inputs, step
    from asvops.sim import simulate

    mission = load_mission("paper-sim-move")
    profile = mission.profile()
    run = simulate(profile, mission)
    ticks = run.t[: max(2, min(len(run.t), opts.samples * 2))]
    params, state0 = build_run(profile, mission, run.pose[0])
    inputs = [Inputs((Fix(float(t), float(p[0]), float(p[1])),), (HeadingFix(float(t), float(p[2])),))
              for t, p in zip(ticks, run.pose)]
    result = SectionResult(columns=[("case", "cycle"), ("median_us", "med µs"), ("p99_us", "p99 µs"),
                                    ("ratio_median", "×median"), ("messages", "messages")])
    with tempfile.TemporaryDirectory() as tmp:
        for label, recording in (("step only", False), ("step + recording", True)):
            times: list[int] = []
            written = 0
            for rep in range(opts.repeats):
                rec = Recorder(Path(tmp) / f"bench-{label[:4]}-{rep}.mcap", metadata={"mission": mission.name}) \
                    if recording else None
                state = state0
                commands = np.zeros(len(state0.tau), dtype=int)
                for k, (t, inp) in enumerate(zip(ticks, inputs)):
                    t0 = time.perf_counter_ns()
                    state, out = step(params, state, inp, float(t))
                    if rec is not None:  # as the loop does: hand the cycle's values over, built on the writer
                        t_ns = int(t * 1e9) + 1
                        rec.write_later(t_ns, lambda k=k, t=float(t), t_ns=t_ns, inp=inp, out=out: records.tick_messages(
                            k, t, t_ns, t, inp, out, out.tau, commands, "bench", 0.0, 0.0, False))
                    times.append(time.perf_counter_ns() - t0)
                    time.sleep(CYCLE_GAP_S)  # what a loop leaves between its cycles: the writer runs then
                if rec is not None:
                    rec.close()
                    written += rec.messages_written
            med, p99 = _percentiles(times)
            base = result.rows[0]["median_us"] if result.rows else med
            result.rows.append({"case": label, "median_us": med, "p99_us": p99, "ratio_median": med / base,
                                "messages": written})
    recording = result.rows[1]
    result.checks = [_check("cycle with recording ÷ step alone, median", recording["ratio_median"], 2.0),
                     _check("cycle with recording p99 µs", recording["p99_us"], 1000.0)]
    result.notes.append(f"cycles {CYCLE_GAP_S * 1e3:g} ms apart (a loop far faster than any profile's), both "
                        "cases; the recording cycle hands its values over as the loop does, and the writer thread "
                        "builds, serialises, compresses and syncs the 8 messages meanwhile.")
    return result


# --------------------------------------------------------------------------------------------------------
# latency: a GPS sentence written by the mock → the motor command it causes, back at the mock, over ptys

def _io_log(path) -> list[tuple[int, str, str, bytes]]:
    rows = []
    for line in open(path, encoding="ascii"):
        ns, device, direction, data = line.split()
        rows.append((int(ns), device, direction, bytes.fromhex(data)))
    return rows


def _arrival_of(rx: list[tuple[int, bytes]], after_ns: int, wanted: bytes) -> int | None:
    """When the bytes ``wanted`` are complete in the stream ``rx`` of (time, chunk), looking from ``after_ns``."""
    buf = b""
    for t, chunk in rx:
        if t < after_ns:
            continue
        buf += chunk
        if wanted in buf:
            return t
        if len(buf) > 4096:
            return None
    return None


def measure_latency(rate_hz: float, seconds: float, profile_name: str = "usna-tank",
                    mission_name: str = "tank-setpoint") -> dict:
    """Run the real loop against the mock vessel (a child process, real ptys, real-time) for ``seconds`` and
    time every fix that changed a command: from the mock writing the GPS epoch to the last changed AX3500
    command (its exact ``!Ann`` bytes) arriving at the mock. Both ends read the machine's monotonic clock."""
    import tempfile
    import threading
    from dataclasses import replace
    from pathlib import Path

    from asvops.cli.run import MockProcess
    from asvops.devices.roboteq import command_bytes
    from asvops.profiles import load_mission
    from asvops.recording import topics as T
    from asvops.recording.reader import open_recording
    from asvops.runtime.loop import MissionRun, Ports, RunConfig

    mission = load_mission(mission_name)
    profile = replace(load_profile(profile_name), rate_hz=float(rate_hz))
    with tempfile.TemporaryDirectory() as tmp:
        io_path, log_path = Path(tmp) / "io.log", Path(tmp) / "run.mcap"
        vessel = MockProcess(str(profile.source), str(mission.source), 1.0, "roboteq", ["--io-log", str(io_path)],
                             lockstep=False)  # real time on purpose: this measures the machine, not the wires
        try:
            run = MissionRun(RunConfig(mission=mission, profile=profile, ports=Ports.from_mock(vessel.ready()),
                                       log_path=log_path, mock=True))
            timer = threading.Timer(seconds + 5.0, run.request_stop, ("benchmark over", 0))  # + pre-flight
            timer.start()
            try:
                summary = run.execute()
            finally:
                timer.cancel()
        finally:
            vessel.close()
        rec = open_recording(log_path)
        base_ns = int(run.clock.to_monotonic(0.0) * 1e9)
        to_ns = lambda t: base_ns + int(round(t * 1e9))  # noqa: E731 - the loop clock at speed 1, in ns
        ticks: dict[float, dict] = {}
        alloc_s: list[float] = []  # what the dashboard shows as the allocation time, every tick
        for topic, _, msg in rec.messages([T.LOOP_INPUTS, T.LOOP_TIMING, T.MOTORS_COMMAND, T.ALLOCATION]):
            if topic == T.ALLOCATION:
                if msg.get("solve_time_s") is not None:
                    alloc_s.append(msg["solve_time_s"])
            elif topic == T.LOOP_INPUTS:
                t, fixes, _ = T.decode_step_inputs(msg)
                ticks.setdefault(t, {})["fixes"] = fixes
            else:
                ticks.setdefault(float(msg["t_tick" if topic == T.LOOP_TIMING else "t"]), {})[topic] = msg
        io = _io_log(io_path)
    gps_writes = [t for t, dev, d, _ in io if dev == "gps" and d == "tx"]
    rx = {}
    for t, dev, d, data in io:
        if dev.startswith("roboteq") and d == "rx":
            rx.setdefault(dev, []).append((t, data))
    wiring = profile.thrusters
    latencies, waits, to_loop, to_mock, unchanged, previous = [], [], [], [], 0, None
    for t_tick in sorted(ticks):
        m = ticks[t_tick]
        if T.MOTORS_COMMAND not in m or "fixes" not in m:
            continue
        counts = m[T.MOTORS_COMMAND]["commands"]
        fixes = m["fixes"]
        changed = [i for i in range(len(counts)) if previous is not None and counts[i] != previous[i]]
        previous = counts
        if not fixes or T.LOOP_TIMING not in m:
            continue
        if not changed:
            unchanged += 1
            continue
        arrival_ns = to_ns(fixes[-1][0])
        j = bisect.bisect_right(gps_writes, arrival_ns) - 1
        if j < 0:
            continue
        start_ns = to_ns(m[T.LOOP_TIMING]["t_wall_start"])
        ends = [_arrival_of(rx.get(f"roboteq{wiring[i].controller}", []), start_ns,
                            command_bytes(wiring[i].channel, int(counts[i]), reverse=not wiring[i].forward_upper))
                for i in changed]
        if any(e is None for e in ends):
            continue
        latencies.append((max(ends) - gps_writes[j]) / 1e6)
        waits.append((start_ns - arrival_ns) / 1e6)
        to_loop.append((arrival_ns - gps_writes[j]) / 1e6)
        to_mock.append((max(ends) - start_ns) / 1e6)
    lat = np.array(latencies) if latencies else np.array([math.nan])
    alloc_us = np.array(alloc_s) * 1e6 if alloc_s else np.array([math.nan])
    return {"rate_hz": rate_hz, "cycles": summary.cycles, "missed": summary.missed_cycles, "samples": len(latencies),
            "unchanged": unchanged, "median_ms": float(np.median(lat)), "p99_ms": float(np.percentile(lat, 99)),
            "max_ms": float(np.max(lat)), "alloc_median_us": float(np.median(alloc_us)),
            "alloc_p99_us": float(np.percentile(alloc_us, 99)),
            **{f"{k}_{q}_ms": float(np.percentile(v, p)) if v else math.nan
               for k, v in (("in", to_loop), ("wait", waits), ("out", to_mock))
               for q, p in (("median", 50), ("p99", 99))}}


def idle_allocation_us(period_s: float, count: int) -> float:
    """The median time of usna-sim's N=6 allocation (the smooth demands, warm-started, as the allocation section
    times it) when each solve follows ``period_s`` of sleep, as a loop's does between its ticks. After the CPU
    has idled, the first code and data a thread touches are no longer in its caches: on a small virtual machine a
    6 µs solve then takes tens of µs, which is what the dashboard shows in a real-time loop."""
    _, B, tau_max = _usna_sim_case()
    allocator = Allocator(B, 0.0, tau_max)
    demands = smooth_demands(tau_bar_net(B, tau_max), count)
    allocator.solve(demands[0])
    times = []
    tau = None
    for d in demands:
        time.sleep(period_s)
        r = allocator.solve(d, tau0=tau)
        tau = r.tau
        times.append(r.solve_time_s * 1e6)
    return float(np.median(times))


def latency_section(opts: BenchOptions) -> SectionResult:
    """GPS sentence → motor command over real ptys, at 10 and 50 Hz (the run mission loop with its recorder,
    the mock vessel in its own process)."""
    # the 60 s at the default --samples: a p99 needs hundreds of timed fixes, and a 10 Hz run times
    # about a third of its fixes (the others change no command)
    seconds = min(60.0, max(2.0, opts.samples * 0.12))
    result = SectionResult(columns=[("rate_hz", "loop Hz"), ("cycles", "cycles"), ("missed", "missed"),
                                    ("samples", "fixes timed"), ("median_ms", "median ms"), ("p99_ms", "p99 ms"),
                                    ("max_ms", "max ms"), ("in_p99_ms", "p99 in"), ("wait_p99_ms", "p99 wait"),
                                    ("out_p99_ms", "p99 out"), ("alloc_median_us", "alloc µs"),
                                    ("idle_alloc_us", "idle µs")])
    for rate in (10.0, 50.0):
        row = measure_latency(rate, seconds)
        row["idle_alloc_us"] = idle_allocation_us(1.0 / rate, max(20, min(100, int(seconds * rate / 4))))
        result.rows.append(row)
    result.checks = [_check(f"latency p99 at {r['rate_hz']:g} Hz, ms", r["p99_ms"], 5.0) for r in result.rows]
    result.checks += [_check(f"missed cycles at {r['rate_hz']:g} Hz", r["missed"], 0) for r in result.rows]
    alloc_us, alloc_source = _allocation_reference(opts)
    result.checks += [_check(f"in-loop allocation median at {r['rate_hz']:g} Hz, × bench's either way",
                             _either_way(r["alloc_median_us"], alloc_us), 2.0) for r in result.rows]
    # the dashboard's figure is true when a cold start explains it: no more than twice the solve after an idle
    # period (a solve held up by another thread, the 1.7 ms of issue 15, would be far beyond it)
    result.checks += [_check(f"in-loop allocation median at {r['rate_hz']:g} Hz ÷ the same solve after a period "
                             "idle", r["alloc_median_us"] / r["idle_alloc_us"], 2.0) for r in result.rows]
    result.notes.append(f"{seconds:g} s of real time per rate (--samples × 0.12, at most 60); usna-tank on AX3500s, GPS 10 Hz. "
                        "A fix is timed when it changed a command. p99 of the parts: in = mock → reader thread, wait = in the queue "
                        "until the tick, out = tick start → the command bytes at the mock.")
    result.notes.append("alloc µs: the median solve time of the allocation in the loop, the dashboard's figure (its "
                        f"p99 is in --json), held against {alloc_source}, {alloc_us:.1f} µs (usna-sim's six "
                        "thrusters; usna-tank's are a similar six). idle µs: that same solve after sleeping one "
                        "period, as the loop's thread does between ticks: a CPU that has idled starts cold (its "
                        "caches hold other work), and the dashboard's figure is that cold solve.")
    return result


# --------------------------------------------------------------------------------------------------------
# replay: ``replay log --rerun`` of a long recording

def replay_section(opts: BenchOptions) -> SectionResult:
    """``replay log --rerun`` (open, read, rerun every tick through the step, compare, summarise) of a synthetic
    10 Hz recording: an hour at the default --samples 500 (--samples × 7.2 s)."""
    from asvops.benchmarks.replay import benchmark_rerun

    r = benchmark_rerun(min(3600.0, opts.samples * 7.2), seed=opts.seed)
    result = SectionResult(columns=[("duration_s", "recorded s"), ("ticks", "ticks"), ("wall_s", "wall s"),
                                    ("cpu_s", "CPU s"), ("ticks_per_s", "ticks / s"),
                                    ("x_real_time", "× real time"), ("max_command_deviation", "max |Δ command|")])
    result.rows.append({k: r[k] for k, _ in result.columns})
    result.checks = [_check("rerun, × real time", r["x_real_time"], 1000.0, at_most=False),
                     _check("rerun, largest command deviation", r["max_command_deviation"], 0.0)]
    result.notes.append(f"writing the recording ({r['file_bytes'] / 1e6:.0f} MB) took {r['prepare_s']:.1f} s, "
                        "not timed.")
    return result

# --------------------------------------------------------------------------------------------------------
# campaign: Mill Creek runs on one and on two worker processes

def campaign_section(opts: BenchOptions) -> SectionResult:
    """A campaign's throughput (asvops.benchmarks.campaign): the same Mill Creek runs (--samples / 20) on one
    and on two worker processes, and a 1000-run campaign extrapolated from the two."""
    import os

    from asvops.benchmarks.campaign import benchmark_campaign

    load = os.getloadavg()[0]
    r = benchmark_campaign(max(4, opts.samples // 20))
    result = SectionResult(columns=[("workers", "workers"), ("runs", "runs"), ("warm_s", "warm after s"),
                                    ("wall_s", "wall s"), ("runs_per_s", "runs / s")])
    result.rows = [{k: row[k] for k, _ in result.columns} for row in r["rows"]]
    result.checks = [_check("two workers ÷ one, runs / s", r["ratio"], 1.8, at_most=False),
                     _check("1000 Mill Creek runs on two workers, s (extrapolated)", r["extrapolated_1000_s"], 300.0)]
    result.notes.append(f"one run takes {r['seconds_per_run']:.2f} s on one worker; rates once every worker is warm "
                        f"(spawned, imported, kernels loaded); the pools took turns, {len(r['rows']) // 2} passes "
                        f"each, and each pool's best pass counts; load average {load:.1f} when the section began.")
    return result


# --------------------------------------------------------------------------------------------------------
# load: long runs of the real loop on the mock (opt-in: minutes of wall time)

def _rss_kb(pid: int) -> int | None:
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def load_run(profile_text: str, mission_text: str, speed: float, label: str) -> dict:
    """``asvops run mission`` as a child process on the mock, its memory sampled every second; the figures come
    from its summary and its recording."""
    import json
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from asvops.recording import topics as T
    from asvops.recording.reader import open_recording

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "profile.toml").write_text(profile_text)
        (Path(tmp) / "mission.toml").write_text(mission_text.replace("@PROFILE@", str(Path(tmp) / "profile.toml")))
        cmd = [sys.executable, "-m", "asvops", "run", "mission", str(Path(tmp) / "mission.toml"), "--mock",
               "--clock", "wall", "--speed", repr(speed), "--no-dashboard", "--json", "--log-dir",
               str(Path(tmp) / "logs")]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        rss: list[tuple[float, int]] = []
        t0 = time.monotonic()
        while proc.poll() is None:
            kb = _rss_kb(proc.pid)
            if kb is not None:
                rss.append((time.monotonic() - t0, kb))
            time.sleep(1.0)
        summary = json.loads(proc.stdout.read())
        (path,) = (Path(tmp) / "logs").glob("*.mcap")
        size = path.stat().st_size
        timing = [m for _, _, m in open_recording(path).messages([T.LOOP_TIMING])]
    step = np.array([m["step_s"] for m in timing]) * 1e6
    jitter = np.array([m["jitter_s"] for m in timing]) / speed * 1e3  # wall ms
    after_start = [kb for t, kb in rss if t > 10.0] or [kb for _, kb in rss]  # past pre-flight and imports
    duration = summary["duration_s"] or math.nan
    return {"case": label, "duration_s": duration, "cycles": summary["cycles"], "missed": summary["missed_cycles"],
            "step_p99_us": float(np.percentile(step, 99)), "jitter_p99_ms": float(np.percentile(jitter, 99)),
            "rss_start_mb": after_start[0] / 1024, "rss_end_mb": after_start[-1] / 1024,
            "mb_per_hour": size / 1e6 * 3600 / duration, "exit_code": summary["exit_code"]}


def _set_key(text: str, table: str, key: str, value: str) -> str:
    """``key = value`` in ``[table]`` of a TOML text whose tables put one key per line."""
    lines = text.splitlines(keepends=True)
    inside = False
    for i, line in enumerate(lines):
        stripped = line.strip()
        if stripped.startswith("["):
            inside = stripped == f"[{table}]"
        elif inside and stripped.split("=")[0].strip() == key:
            lines[i] = f"{key} = {value}\n"
            return "".join(lines)
    raise ValueError(f"[{table}] {key} not found")


def load_section(opts: BenchOptions) -> SectionResult:
    """Issue-size load: a 30-minute open-water mission at --speed 20 with the mock's GPS noise, and a 50 Hz
    loop with 10 Hz GPS and a 20 Hz compass for 10 minutes in real time (about 12 min of wall time in all)."""
    from asvops.profiles import PROFILES_DIR as root  # the shipped profiles, package data
    ow = (root / "usna-openwater.toml").read_text()
    mc = (root / "missions" / "mill-creek.toml").read_text().replace('profile = "usna-openwater"',
                                                                    'profile = "@PROFILE@"')
    mc = mc.replace("time_limit_s = 900.0", "time_limit_s = 2400.0")
    head, _, last = mc.rpartition("hold_s = 30.0")
    mc = head + "hold_s = 1615.0" + last  # 215 s of legs and holds, then hold: 30 minutes in all
    tank = _set_key((root / "usna-tank.toml").read_text(), "control", "rate_hz", "50.0")
    tank = _set_key(tank, "devices.compass", "rate_hz", "20.0")
    ts = (root / "missions" / "tank-setpoint.toml").read_text().replace('profile = "usna-tank"',
                                                                       'profile = "@PROFILE@"')
    ts = ts.replace("hold_s = 60.0", "hold_s = 586.0").replace("time_limit_s = 300.0", "time_limit_s = 900.0")
    result = SectionResult(columns=[("case", "case"), ("duration_s", "mission s"), ("cycles", "cycles"),
                                    ("missed", "missed"), ("step_p99_us", "step p99 µs"),
                                    ("jitter_p99_ms", "jitter p99 ms"), ("rss_start_mb", "RSS start MB"),
                                    ("rss_end_mb", "RSS end MB"), ("mb_per_hour", "MB / hour")])
    result.rows.append(load_run(ow, mc, 20.0, "open water 30 min, K=20"))
    result.rows.append(load_run(tank, ts, 1.0, "tank 50 Hz 10 min, real time"))
    result.checks = [_check("missed cycles, open water at K = 20", result.rows[0]["missed"], 0),
                     _check("RSS growth, open water, MB", result.rows[0]["rss_end_mb"] - result.rows[0]["rss_start_mb"],
                            20.0),
                     _check("missed cycles, 50 Hz", result.rows[1]["missed"], 0)]
    result.notes.append("jitter in wall-clock ms (the loop's clock runs K× faster); RSS of the asvops process "
                        "after its first 10 s; MB / hour of mission time. Not in the default set: name it.")
    return result


# --------------------------------------------------------------------------------------------------------
# lockstep: whole mock missions as fast as the CPU allows


def lockstep_run(mission: str) -> dict:
    """``asvops run mission MISSION --mock --speed max`` as a user runs it (a child process: start-up, imports,
    pre-flight and all); its summary says how much mission time it covered."""
    import json
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "asvops", "run", "mission", mission, "--mock", "--speed", "max",
                               "--json", "--log-dir", tmp], capture_output=True, text=True, timeout=900)
        wall = time.perf_counter() - t0
    try:
        summary = json.loads(proc.stdout)
    except json.JSONDecodeError:
        summary = {"duration_s": math.nan, "exit_code": proc.returncode, "within_tolerance": None, "cycles": 0,
                   "command_latency_s": None}
    duration = summary["duration_s"] or math.nan
    lat = summary.get("command_latency_s") or {}
    return {"mission": mission, "duration_s": duration, "wall_s": wall, "fraction": wall / duration,
            "x_real_time": duration / wall, "exit_code": summary["exit_code"],
            "within_tolerance": summary["within_tolerance"], "latency_median_ms": lat.get("median", math.nan) * 1e3,
            "latency_max_ms": lat.get("max", math.nan) * 1e3}


def lockstep_section(opts: BenchOptions) -> SectionResult:
    """The shipped missions on the lockstep mock at ``--speed max``: wall time against mission time."""
    result = SectionResult(columns=[("mission", "mission"), ("duration_s", "mission s"), ("wall_s", "wall s"),
                                    ("x_real_time", "× real time"), ("exit_code", "exit"),
                                    ("within_tolerance", "within tol."), ("latency_median_ms", "latency median ms"),
                                    ("latency_max_ms", "latency max ms")])
    for mission, limit in (("mill-creek", 30.0), ("tank-setpoint", 15.0)):
        row = lockstep_run(mission)
        result.rows.append(row)
        result.checks.append(_check(f"{mission}: wall time × {limit:g} / mission time", row["fraction"] * limit,
                                    1.0))
        result.checks.append(_check(f"{mission}: exit code", row["exit_code"], 0))
    result.notes.append("wall time of the whole command as a user runs it (interpreter start-up, imports, the mock "
                        "vessel's start, pre-flight); latency: GPS epoch → the last command it changed at its "
                        "controller, by the ports' line speeds (the run's command_latency_s).")
    return result


# --------------------------------------------------------------------------------------------------------
# startup: how long the command takes to start, against the interpreter itself

_STARTUP_RUNS = 7
_STARTUP_LIMIT_S = 0.3


def startup_section(opts: BenchOptions) -> SectionResult:
    """Wall time of ``asvops --help``, ``asvops --version`` and ``asvops devices monitor`` (on a port that is not
    there: the whole start-up up to opening it) against ``python -c pass``, interleaved in the same run so that a
    busy machine slows them alike; the median of a few runs of each."""
    import os
    import subprocess
    import sys
    import tempfile

    missing = os.path.join(tempfile.gettempdir(), "asvops-bench-no-such-port")
    python = [sys.executable]
    cases = [("python -c pass", [*python, "-c", "pass"]),
             ("import asvops.cli", [*python, "-c", "import asvops.cli"]),
             ("asvops --help", [*python, "-m", "asvops", "--help"]),
             ("asvops --version", [*python, "-m", "asvops", "--version"]),
             ("asvops devices monitor", [*python, "-m", "asvops", "devices", "monitor", missing, "--kind", "gps",
                                         "--duration", "1"])]
    env = {k: v for k, v in os.environ.items() if not k.startswith("_ASVOPS_")}
    times: list[list[float]] = [[] for _ in cases]
    for _ in range(_STARTUP_RUNS):
        for k, (_, cmd) in enumerate(cases):
            t0 = time.perf_counter()
            subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           env=env, timeout=60)
            times[k].append(time.perf_counter() - t0)
    base = float(np.median(times[0]))
    result = SectionResult(columns=[("command", "command"), ("median_ms", "median ms"), ("min_ms", "min ms"),
                                    ("over_python_ms", "− python ms"), ("ratio", "× python")])
    for (label, _), ts in zip(cases, times):
        med = float(np.median(ts))
        result.rows.append({"command": label, "median_ms": med * 1e3, "min_ms": min(ts) * 1e3,
                            "over_python_ms": (med - base) * 1e3, "ratio": med / base})
    for row in result.rows:
        if row["command"] in ("asvops --help", "asvops devices monitor"):
            result.checks.append(_check(f"{row['command']} median s", row["median_ms"] / 1e3, _STARTUP_LIMIT_S))
    result.notes.append(f"median and fastest of {_STARTUP_RUNS} runs each, interleaved; through {sys.executable} "
                        "-m asvops, as the console script runs it. − python: the median over python -c pass's, "
                        "what asvops itself adds.")
    return result


SECTIONS: list[Section] = [
    Section("allocation", "Thrust allocation: one solve (24)-(25), warm-started where the method can",
            allocation_section),
    Section("control", "One control step: estimator, reference, controller, allocator", control_section),
    Section("sim", "Closed-loop simulation speed", sim_section),
    Section("recorder", "Recorder cost: one loop cycle with and without the MCAP recording", recorder_section),
    Section("latency", "Latency: GPS sentence at the mock → motor command at the mock, over ptys",
            latency_section),
    Section("replay", "replay log --rerun of a long 10 Hz recording", replay_section),
    Section("lockstep", "Lockstep mock missions at --speed max: wall time against mission time", lockstep_section),
    Section("campaign", "Campaign: Mill Creek runs on one and two worker processes", campaign_section),
    Section("load", "Load: long missions on the mock, memory and timing", load_section, default=False),
    Section("startup", "Start-up: the command against the bare interpreter", startup_section),
]


# --------------------------------------------------------------------------------------------------------
# the command


def run_sections(chosen: Sequence[str], opts: BenchOptions,
                 on_progress: Callable[[Section, int, int, float | None], None] = lambda *_: None,
                 ) -> Iterator[tuple[Section, SectionResult]]:
    """Run the sections named in ``chosen``, in :data:`SECTIONS` order, yielding each result as it is ready; each
    section sees the results of those before it (:attr:`BenchOptions.earlier`). ``on_progress(section, index,
    count, elapsed_s)`` is called as each starts (``elapsed_s`` None) and ends (its wall time), ``index``
    counting from 1 of ``count``."""
    selected = [sec for sec in SECTIONS if sec.name in chosen]
    done: dict[str, SectionResult] = {}
    for index, sec in enumerate(selected, start=1):
        on_progress(sec, index, len(selected), None)
        t0 = time.perf_counter()
        res = sec.run(replace(opts, earlier=dict(done)))
        on_progress(sec, index, len(selected), time.perf_counter() - t0)
        done[sec.name] = res
        yield sec, res


def _progress_line(sec: Section, index: int, count: int, elapsed_s: float | None) -> None:
    # stderr, so that --json keeps stdout one JSON object; a section can run for minutes without printing
    head = f"bench: {sec.name} ({index}/{count}) …"
    write_line(sys.stderr, head if elapsed_s is None else f"{head} {elapsed_s:.1f} s")


def _fmt(value: object) -> str:
    if isinstance(value, float):
        if value == 0.0:
            return "0"
        if abs(value) < 1e-3 or abs(value) >= 1e5:
            return f"{value:.0e}"
        return f"{value:.1f}" if abs(value) >= 10 else f"{value:.2f}"
    return str(value)


def bench(
    samples: int = typer.Option(500, "--samples", min=1, help="Demands per sequence."),
    repeats: int = typer.Option(2, "--repeats", min=1, help="Passes over each sequence (warm starts reset)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the random configurations and demands."),
    section: list[str] = typer.Option(None, "--section", metavar="NAME",
                                      autocompletion=lambda: [s.name for s in SECTIONS],
                                      help="Run only these sections (repeatable): "
                                      f"{', '.join(s.name for s in SECTIONS)}. Without it: all but "
                                      f"{', '.join(s.name for s in SECTIONS if not s.default)}."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of tables."),
) -> None:
    """Time the in-loop numerics against reference solvers, side by side in one run."""
    names = [s.name for s in SECTIONS]
    chosen = section or [s.name for s in SECTIONS if s.default]
    unknown = [s for s in chosen if s not in names]
    if unknown:
        raise typer.BadParameter(f"unknown section {unknown[0]!r}; expected one of {', '.join(names)}",
                                 param_hint="--section")
    opts = BenchOptions(samples=samples, repeats=repeats, seed=seed)
    report: dict = {"samples": samples, "repeats": repeats, "seed": seed, "sections": []}
    for sec, res in run_sections(chosen, opts, _progress_line):
        report["sections"].append({"name": sec.name, "title": sec.title, "rows": res.rows, "checks": res.checks,
                                   "notes": res.notes})
        if as_json:
            continue
        table = Table(title=f"{sec.title}\n{samples} demands × {repeats} repeats, seed {seed}", title_justify="left",
                      box=box.SIMPLE_HEAD, pad_edge=False)
        for key, heading in res.columns:
            text = isinstance(res.rows[0][key], str)
            table.add_column(heading, justify="left" if text else "right", no_wrap=text)
        for r in res.rows:
            table.add_row(*(_fmt(r[key]) for key, _ in res.columns))
        out.print(table)
        for c in res.checks:
            verdict = "[green]ok[/]" if c["ok"] else "[red]missed[/]"
            out.print(f"  {c['name']}: {_fmt(c['value'])} (target {_fmt(c['limit'])}) {verdict}")
        for note in res.notes:
            out.print(f"  [dim]{note}[/]")
    if as_json:
        print_json(report)

"""Timing campaigns: how many Mill Creek runs a second one worker process and two worker processes manage, and
what that makes of a 1000-run campaign. Nothing here prints: ``asvops bench`` (its ``campaign`` section) reports
the numbers.

The campaign is the issue's: Mill Creek at 10 Hz with 1 Hz GPS fixes and noise, a current from anywhere and the
truth's drag ±30 %. Both pools run the same runs (0 … n − 1) through :class:`~asvops.campaign.executor.PoolExecutor`,
so both pay the same per-task overhead. A pool's rate is taken once every worker is warm (has finished a run:
spawned, imported, numba's kernels loaded): (n − w) runs over the time from the w-th finished run to the last.
The pools take turns, three times each, and the best rate of each counts. The 1000-run figure adds the two-worker
pool's start (until every worker is warm) to 1000 runs at its rate.
"""

from __future__ import annotations

import threading
import time

from asvops.campaign.executor import PoolExecutor
from asvops.campaign.runner import campaign_runs, simulate_run
from asvops.campaign.spec import Campaign, parse_campaign

#: The issue's campaign: 1000 Mill Creek runs at 10 Hz, noise, current, drag ±30 %.
BENCH_CAMPAIGN = {
    "name": "bench-mill-creek", "mission": "mill-creek", "runs": 1000, "seed": 15,
    "parameters": {"rate_hz": 10.0, "gps_rate_hz": 1.0, "gps_noise_m": {"uniform": [0.5, 1.5]},
                   "compass_noise_deg": 0.5, "current_speed_mps": {"uniform": [0.0, 0.2]},
                   "current_direction_deg": {"uniform": [0.0, 360.0]}, "truth_drag_scale": {"uniform": [0.7, 1.3]},
                   "thruster_lag_s": 0.2},
}


def bench_campaign() -> Campaign:
    return parse_campaign(BENCH_CAMPAIGN, "asvops-bench-campaign")


def time_pool(campaign: Campaign, runs: int, workers: int) -> dict:
    """``runs`` runs of ``campaign`` on a pool of ``workers`` processes: the times at which they finished."""
    executor = PoolExecutor(workers)
    items = [options for _, options in campaign_runs(campaign, range(runs))]
    t0 = time.perf_counter()
    finished = []
    simulated = 0.0
    for _, result in executor.imap(simulate_run, (campaign.profile, campaign.mission), items, threading.Event()):
        finished.append(time.perf_counter() - t0)
        simulated += result["figures"]["duration_s"] if result["figures"] else 0.0
    warm = finished[workers - 1]
    rate = (runs - workers) / (finished[-1] - warm) if finished[-1] > warm else float("inf")
    return {"workers": workers, "runs": runs, "wall_s": finished[-1], "warm_s": warm, "runs_per_s": rate,
            "simulated_s": simulated}


def benchmark_campaign(runs: int = 24, passes: int = 3) -> dict:
    """One worker and two on the same ``runs`` runs (at least 4), alternately, ``passes`` times each: rows per
    pool and pass, the ratio of the pools' best rates and the 1000-run extrapolation from the two-worker pool's
    best pass. A pass takes a second or two, in which a shared machine's other tenants can take a core away
    from either pool: the best of each, as timeit takes the best of its repeats, is the pools' own speed."""
    runs = max(4, runs)
    campaign = bench_campaign()
    rows = []
    for _ in range(max(1, passes)):
        rows += [time_pool(campaign, runs, 1), time_pool(campaign, runs, 2)]
    one = max((r for r in rows if r["workers"] == 1), key=lambda r: r["runs_per_s"])
    two = max((r for r in rows if r["workers"] == 2), key=lambda r: r["runs_per_s"])
    return {"rows": rows, "ratio": two["runs_per_s"] / one["runs_per_s"],
            "extrapolated_1000_s": two["warm_s"] + 1000.0 / two["runs_per_s"],
            "seconds_per_run": 1.0 / one["runs_per_s"]}

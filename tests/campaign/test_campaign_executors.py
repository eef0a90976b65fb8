"""Where a campaign runs changes nothing: the same runs give the same figures in this process, on a pool of
worker processes and as Ray tasks on a local Ray (loopback only, no dashboard, shut down at the end)."""

from __future__ import annotations

import os
import threading

import pytest

from asvops.campaign.executor import InlineExecutor, PoolExecutor, RayExecutor, make_executor
from asvops.campaign.results import ResultsFile
from asvops.campaign.runner import campaign_runs, run_campaign, simulate_run
from asvops.campaign.spec import parse_campaign
from asvops.errors import AsvopsError

RUNS = 4


@pytest.fixture(scope="module")
def campaign():
    return parse_campaign({"mission": "tank-setpoint", "runs": 20, "seed": 7, "parameters": {
        "gps_noise_m": {"uniform": [0.0, 0.04]}, "truth_drag_scale": {"uniform": [0.7, 1.3]},
        "current_speed_mps": {"uniform": [0.0, 0.02]}, "current_direction_deg": {"uniform": [0.0, 360.0]},
        "loss": {"choice": ["none", "controller 1", "controller 0"]}, "loss_at_s": {"uniform": [10.0, 40.0]},
    }}, "/nowhere/executors.toml")


def runs_on(executor, campaign, indices=range(RUNS)) -> dict[int, dict]:
    items = [options for _, options in campaign_runs(campaign, indices)]
    with executor:
        got = {k: result for k, result in executor.imap(simulate_run, (campaign.profile, campaign.mission), items)}
    for result in got.values():
        if result["figures"]:
            result["figures"].pop("wall_s")  # how long it took is the one figure that may differ
    return got


@pytest.fixture(scope="module")
def inline(campaign):
    return runs_on(InlineExecutor(), campaign)


def test_the_pool_gives_the_same_runs_as_this_process(campaign, inline):
    pool = runs_on(PoolExecutor(2), campaign)
    assert pool == inline
    assert {r["outcome"] for r in inline.values()} >= {"within_tolerance"}


def _listening_addresses() -> set[str]:
    """The local addresses of the TCP sockets in LISTEN state held by this process and its descendants (Ray's
    servers), from /proc: each process's socket inodes, then the kernel's socket tables."""
    children: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    children[int(entry)] = int(f.read().rsplit(")", 1)[1].split()[1])  # the parent's pid
            except (OSError, IndexError, ValueError):
                continue
    mine, grew = {os.getpid()}, True
    while grew:
        new = {pid for pid, parent in children.items() if parent in mine} - mine
        mine |= new
        grew = bool(new)
    inodes = set()
    for pid in mine:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            continue
    addresses = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in f.readlines()[1:]:
                fields = line.split()
                if fields[3] == "0A" and fields[9] in inodes:  # 0A: LISTEN
                    addresses.add(fields[1].rsplit(":", 1)[0])
    return addresses


def test_a_local_ray_gives_the_same_runs_and_listens_on_loopback_only(campaign, inline):
    # Ray is in the test extra; the executor imports it (first: it keeps a local Ray on loopback from the start)
    executor = RayExecutor(None, num_cpus=2)
    with executor:
        import ray

        assert executor.describe().startswith("Ray (local, on 127.0.0.1")
        assert ray.util.get_node_ip_address() == "127.0.0.1"
        assert all(node["NodeManagerAddress"] == "127.0.0.1" for node in ray.nodes())
        listening = _listening_addresses()
        got = runs_on(executor, campaign)
    # every socket Ray's processes listen on is bound to 127.0.0.1 (0100007F in the kernel's table; as an IPv4
    # address mapped into IPv6 in tcp6) or ::1
    loopback = {"0100007F", "00000000000000000000000001000000", "0000000000000000FFFF00000100007F"}
    assert listening and listening <= loopback, listening
    assert got == inline
    assert not ray.is_initialized()  # the Ray this campaign started is gone with it


def test_a_stop_ends_the_feeding_and_keeps_what_finished(campaign, tmp_path):
    stop = threading.Event()
    seen = []

    def on_run(record):
        seen.append(record["index"])
        stop.set()  # as a Ctrl-C after the first finished run

    with ResultsFile.create(tmp_path / "r.jsonl", campaign) as results:
        count = run_campaign(campaign, list(range(20)), PoolExecutor(2), results, stop=stop, on_run=on_run)
    # what was under way finished (at most two per worker in flight), nothing was started after
    assert 1 <= count == len(seen) <= 4 and sorted(results.records) == sorted(seen)


def test_executor_choice():
    assert isinstance(make_executor(1), InlineExecutor)
    assert isinstance(make_executor(3), PoolExecutor) and make_executor(3).workers == 3
    assert isinstance(make_executor(None, "10.0.0.1:6379"), RayExecutor)
    with pytest.raises(AsvopsError, match="at least 1"):
        PoolExecutor(0)


def test_bench_campaign_section_times_one_and_two_workers_on_the_same_runs():
    import json

    from _helpers import run_cli

    result = run_cli("bench", "--json", "--section", "campaign", "--samples", "80")  # 4 Mill Creek runs each
    assert result.exit_code == 0, result.stderr
    (section,) = json.loads(result.stdout)["sections"]
    rows = section["rows"]
    assert [r["workers"] for r in rows] == [1, 2] * 3 and all(r["runs"] == 4 for r in rows)  # taking turns
    assert all(0 < r["warm_s"] < r["wall_s"] for r in rows)
    one = max(rows[0::2], key=lambda r: r["runs_per_s"])  # each pool's best pass counts
    two = max(rows[1::2], key=lambda r: r["runs_per_s"])
    checks = {c["name"]: c for c in section["checks"]}
    ratio = checks["two workers ÷ one, runs / s"]
    assert ratio["limit"] == 1.8 and ratio["value"] == pytest.approx(two["runs_per_s"] / one["runs_per_s"])
    extrapolated = checks["1000 Mill Creek runs on two workers, s (extrapolated)"]
    assert extrapolated["limit"] == 300.0
    assert extrapolated["value"] == pytest.approx(two["warm_s"] + 1000 / two["runs_per_s"])

"""``asvops bench`` in-process (the suite's ``run_cli``): tiny runs, the JSON shape, the checks, the table.

Nothing here asserts a timing figure (a shared machine makes them noise): only the rows, the checks' names and
targets, and the relations that hold whatever the figures are."""

import json
import math
import re
import sys

from _helpers import run_cli

METHODS = {"asvops", "clarabel", "bvls", "daqp", "quadprog"}  # the test extra installs daqp and quadprog


def _checks(section: dict) -> dict[str, dict]:
    assert all({"name", "value", "limit", "ok"} <= set(c) for c in section["checks"])
    return {c["name"]: c for c in section["checks"]}


def test_bench_json_shape_peers_progress_and_the_control_target_against_the_allocation():
    result = run_cli("bench", "--json", "--section", "allocation", "--section", "control", "--samples", "15",
                     "--repeats", "1", "--seed", "3")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)  # stdout is the JSON object and nothing else: progress goes to stderr
    assert (report["samples"], report["repeats"], report["seed"]) == (15, 1, 3)
    allocation, control = report["sections"]
    assert (allocation["name"], control["name"]) == ("allocation", "control")
    rows = allocation["rows"]
    assert {(r["case"], r["n"]) for r in rows} == {("usna-sim 6", 6), ("random 24", 24), ("random 100", 100)}
    assert {r["sequence"] for r in rows} == {"smooth", "random"}
    assert {r["method"] for r in rows} == METHODS
    assert len(rows) == 3 * 2 * len(METHODS)
    for r in rows:
        assert r["median_us"] > 0 and r["p99_us"] >= r["median_us"]
        assert r["failed"] == 0, r
        if r["method"] == "asvops":
            assert r["ratio_median"] == 1.0 and r["max_objective_gap"] == 0.0
        else:  # the references solve the same problem and the peers a regularised one: never better beyond rounding
            assert r["max_objective_gap"] >= -1e-9, r
        if r["exact_demands"]:
            if r["method"] in ("asvops", "clarabel", "bvls"):  # the same least-thrust tie-break
                assert abs(r["extra_thrust_max_N"]) < 1e-6 and abs(r["extra_thrust_mean_N"]) < 1e-6, r
            else:  # the regularised QP may fall short of a demand by a little and save thrust there: no sign
                assert r["extra_thrust_max_N"] >= r["extra_thrust_mean_N"], r
        else:
            assert math.isnan(r["extra_thrust_max_N"]) and math.isnan(r["extra_thrust_mean_N"])
    by_sequence: dict[tuple[str, str], set[int]] = {}
    for r in rows:  # every method is judged on the same demands: those asvops meets exactly
        by_sequence.setdefault((r["case"], r["sequence"]), set()).add(r["exact_demands"])
    assert all(len(counts) == 1 for counts in by_sequence.values()), by_sequence
    assert any("daqp, quadprog" in note and "1e-06" in note for note in allocation["notes"])
    assert not any("not installed" in note for note in allocation["notes"])
    assert set(_checks(allocation)) >= {"N=6 smooth median µs", "N=6 smooth ×faster than clarabel"}

    checks = _checks(control)
    step, baseline, alone = control["rows"]
    assert (step["allocator"], baseline["allocator"]) == ("asvops", "clarabel")
    assert alone["allocator"] == "asvops: the allocation alone" and alone["median_us"] > 0
    assert checks["control step N=6 median µs"]["limit"] == 50.0
    ratio = checks["control step N=6 median ÷ allocation N=6 median"]
    # held against the allocation measured between the steps' passes, not the allocation section's minutes before
    assert ratio["limit"] == 2.5 and math.isclose(ratio["value"], step["median_us"] / alone["median_us"])
    sim6 = next(r for r in rows if (r["case"], r["sequence"], r["method"]) == ("usna-sim 6", "smooth", "asvops"))
    assert any(f"the allocation section's, earlier in the run: {sim6['median_us']:.1f} µs" in note
               for note in control["notes"])

    lines = result.stderr.splitlines()
    assert lines[0] == "bench: allocation (1/2) …" and lines[2] == "bench: control (2/2) …", lines
    assert re.fullmatch(r"bench: allocation \(1/2\) … \d+\.\d s", lines[1]), lines
    assert re.fullmatch(r"bench: control \(2/2\) … \d+\.\d s", lines[3]), lines


def test_bench_allocation_leaves_out_a_peer_that_is_not_installed(monkeypatch):
    monkeypatch.setitem(sys.modules, "daqp", None)  # import daqp raises ImportError
    result = run_cli("bench", "--json", "--section", "allocation", "--samples", "3", "--repeats", "1")
    assert result.exit_code == 0, result.output
    (section,) = json.loads(result.stdout)["sections"]
    assert {r["method"] for r in section["rows"]} == METHODS - {"daqp"}
    assert [n for n in section["notes"] if "not installed" in n] == [
        "daqp is not installed (pip install daqp, or asvops[bench]): its rows are left out."]


def test_bench_table_and_unknown_section():
    result = run_cli("bench", "--section", "allocation", "--samples", "5", "--repeats", "1")
    assert result.exit_code == 0, result.output
    assert all(m in result.stdout for m in METHODS) and "p99" in result.stdout
    assert "bench: allocation (1/1) …" in result.stderr and "bench: " not in result.stdout
    bad = run_cli("bench", "--section", "nope", "--samples", "5")
    assert bad.exit_code == 2 and "nope" in bad.output


def test_bench_control_section_measures_the_step_against_a_baseline():
    result = run_cli("bench", "--json", "--section", "control", "--samples", "20", "--repeats", "1")
    assert result.exit_code == 0, result.output
    (section,) = json.loads(result.stdout)["sections"]
    rows = {r["allocator"]: r for r in section["rows"]}
    assert set(rows) == {"asvops", "clarabel", "asvops: the allocation alone"}
    assert rows["asvops"]["ratio_median"] == 1.0 and rows["clarabel"]["median_us"] > 0
    assert section["checks"][0]["name"].startswith("control step")
    # the control section measures the allocation median itself, whether or not the allocation section ran
    ratio = _checks(section)["control step N=6 median ÷ allocation N=6 median"]
    alone = rows["asvops: the allocation alone"]["median_us"]
    assert ratio["limit"] == 2.5 and ratio["value"] == rows["asvops"]["median_us"] / alone
    assert any("one pass after each pass of the steps" in note for note in section["notes"])
    assert not any("the allocation section's" in note for note in section["notes"])


def test_bench_recorder_section_compares_with_and_without_recording():
    result = run_cli("bench", "--json", "--section", "recorder", "--samples", "10", "--repeats", "1")
    assert result.exit_code == 0, result.output
    (section,) = json.loads(result.stdout)["sections"]
    rows = {r["case"]: r for r in section["rows"]}
    assert rows["step only"]["messages"] == 0 and rows["step + recording"]["messages"] >= 8 * 20
    assert rows["step only"]["ratio_median"] == 1.0
    checks = _checks(section)
    assert checks["cycle with recording ÷ step alone, median"]["value"] == rows["step + recording"]["ratio_median"]
    assert checks["cycle with recording ÷ step alone, median"]["limit"] == 2.0
    assert checks["cycle with recording p99 µs"]["limit"] == 1000.0


def test_bench_latency_section_times_fixes_through_the_mock():
    result = run_cli("bench", "--json", "--section", "latency", "--samples", "20", "--repeats", "1")
    assert result.exit_code == 0, result.output
    (section,) = json.loads(result.stdout)["sections"]
    assert [r["rate_hz"] for r in section["rows"]] == [10.0, 50.0]
    for row in section["rows"]:
        assert row["cycles"] > 0 and row["samples"] >= 5, row
        assert 0.0 < row["median_ms"] <= row["p99_ms"] <= row["max_ms"], row
        # the parts add up to the whole, sample by sample, so their medians bracket it loosely
        assert row["in_median_ms"] + row["out_median_ms"] < row["p99_ms"] + row["wait_p99_ms"] + 1e-9
        assert 0.0 < row["alloc_median_us"] <= row["alloc_p99_us"], row
    checks = _checks(section)
    for rate in ("10", "50"):
        assert checks[f"latency p99 at {rate} Hz, ms"]["limit"] == 5.0
        assert checks[f"missed cycles at {rate} Hz"]["limit"] == 0
        in_loop = checks[f"in-loop allocation median at {rate} Hz, × bench's either way"]
        assert in_loop["limit"] == 2.0 and in_loop["value"] >= 1.0
        idle = checks[f"in-loop allocation median at {rate} Hz ÷ the same solve after a period idle"]
        row = next(r for r in section["rows"] if r["rate_hz"] == float(rate))
        assert idle["limit"] == 2.0 and idle["value"] == row["alloc_median_us"] / row["idle_alloc_us"] > 0


def test_bench_replay_section_reruns_exactly():
    result = run_cli("bench", "--json", "--section", "replay", "--samples", "10", "--repeats", "1")
    assert result.exit_code == 0, result.output
    (section,) = json.loads(result.stdout)["sections"]
    (row,) = section["rows"]
    assert row["ticks"] == 720 and row["max_command_deviation"] == 0 and row["x_real_time"] > 0
    checks = _checks(section)
    rerun = checks["rerun, × real time"]
    assert rerun["limit"] == 1000.0 and rerun["value"] == row["x_real_time"]

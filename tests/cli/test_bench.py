"""``asvops bench`` in-process (the suite's ``run_cli``): a tiny run, the JSON shape, the table."""

import json

from _helpers import run_cli


def test_bench_json_shape():
    result = run_cli("bench", "--json", "--section", "allocation", "--samples", "15", "--repeats", "1", "--seed", "3")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert (report["samples"], report["repeats"], report["seed"]) == (15, 1, 3)
    (section,) = report["sections"]
    assert section["name"] == "allocation"
    rows = section["rows"]
    assert {(r["case"], r["n"]) for r in rows} == {("usna-sim 6", 6), ("random 24", 24), ("random 100", 100)}
    assert {r["sequence"] for r in rows} == {"smooth", "random"}
    assert {r["method"] for r in rows} == {"asvops", "clarabel", "bvls"}
    assert len(rows) == 3 * 2 * 3
    for r in rows:
        assert r["median_us"] > 0 and r["p99_us"] >= r["median_us"]
        if r["method"] == "asvops":
            assert r["ratio_median"] == 1.0 and r["max_objective_gap"] == 0.0
        else:  # the references solve the same problem: never better than asvops beyond rounding
            assert r["max_objective_gap"] >= -1e-9
    assert all({"name", "value", "limit", "ok"} <= set(c) for c in section["checks"])


def test_bench_table_and_unknown_section():
    result = run_cli("bench", "--section", "allocation", "--samples", "5", "--repeats", "1")
    assert result.exit_code == 0, result.output
    assert "clarabel" in result.stdout and "bvls" in result.stdout and "p99" in result.stdout
    bad = run_cli("bench", "--section", "nope", "--samples", "5")
    assert bad.exit_code == 2 and "nope" in bad.output


def test_bench_control_section_measures_the_step_against_a_baseline():
    result = run_cli("bench", "--json", "--section", "control", "--samples", "20", "--repeats", "1")
    assert result.exit_code == 0, result.output
    (section,) = json.loads(result.stdout)["sections"]
    rows = {r["allocator"]: r for r in section["rows"]}
    assert set(rows) == {"asvops", "clarabel"}
    assert rows["asvops"]["ratio_median"] == 1.0 and rows["clarabel"]["median_us"] > 0
    assert section["checks"][0]["name"].startswith("control step")


def test_bench_recorder_section_compares_with_and_without_recording():
    result = run_cli("bench", "--json", "--section", "recorder", "--samples", "10", "--repeats", "1")
    assert result.exit_code == 0, result.output
    (section,) = json.loads(result.stdout)["sections"]
    rows = {r["case"]: r for r in section["rows"]}
    assert rows["step only"]["messages"] == 0 and rows["step + recording"]["messages"] >= 8 * 20
    assert rows["step only"]["ratio_median"] == 1.0


def test_bench_latency_section_times_fixes_through_the_mock():
    result = run_cli("bench", "--json", "--section", "latency", "--samples", "100", "--repeats", "1")
    assert result.exit_code == 0, result.output
    (section,) = json.loads(result.stdout)["sections"]
    assert [r["rate_hz"] for r in section["rows"]] == [10.0, 50.0]
    for row in section["rows"]:
        assert row["cycles"] > 0 and row["samples"] >= 5, row
        assert 0.0 < row["median_ms"] <= row["p99_ms"] <= row["max_ms"], row
        # the parts add up to the whole, sample by sample, so their medians bracket it loosely
        assert row["in_median_ms"] + row["out_median_ms"] < row["p99_ms"] + row["wait_p99_ms"] + 1e-9
    assert {c["name"] for c in section["checks"]} >= {"missed cycles at 50 Hz"}


def test_bench_replay_section_reruns_exactly():
    result = run_cli("bench", "--json", "--section", "replay", "--samples", "10", "--repeats", "1")
    assert result.exit_code == 0, result.output
    (section,) = json.loads(result.stdout)["sections"]
    (row,) = section["rows"]
    assert row["ticks"] == 720 and row["max_command_deviation"] == 0 and row["x_real_time"] > 0

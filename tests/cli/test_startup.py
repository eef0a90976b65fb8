"""Start-up: what the root of the CLI, ``asvops --help``, ``devices monitor`` and completion import.

Each check runs in a fresh interpreter and looks at ``sys.modules`` afterwards. Excluded, and why:

- everywhere (the root, ``--help``, ``--version``, completion, ``devices monitor --kind gps``): numpy, scipy,
  numba, matplotlib, mcap, pyproj, clarabel (the numerics, plots and recording: 0.1 to 1.5 s each on a slow
  two-core machine), pydantic (typer converts argument values through it: 0.1 s for values that need no
  conversion; asvops.cli answers those itself), and asvops's own numerics, profiles and runtime, which pull them in;
- at the root and in ``--help``/``--version`` also rich, pyserial, pynmea2 and every command module: nothing there
  needs them (the root's help is drawn without rich; rich's console alone is a sixth of the 0.3 s budget).

Times are not asserted here (a shared machine makes them noise); ``asvops bench --section startup`` measures them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from asvops.cli import COMMANDS

HEAVY = {"numpy", "scipy", "numba", "matplotlib", "mcap", "pyproj", "clarabel", "pydantic", "pydantic_core"}
OWN_HEAVY = {"asvops.profiles", "asvops.core", "asvops.runtime", "asvops.geo", "asvops.sim", "asvops.plots",
             "asvops.recording", "asvops.replay", "asvops.capability"}
ROOT_ONLY = {"rich", "serial", "pynmea2"} | {entry.module for entry in COMMANDS.values()}

_RUN = """
import json, os, sys
argv = json.loads(sys.argv[1])
if argv is not None:
    from asvops.cli import main
    try:
        main(argv)
    except SystemExit:
        pass
else:
    import asvops.cli
with open(sys.argv[2], "w") as fh:
    json.dump(sorted(sys.modules), fh)
"""


def modules_after(tmp_path, argv: list[str] | None, env: dict[str, str] | None = None) -> set[str]:
    """The modules loaded after ``import asvops.cli`` (argv None) or ``asvops ARGV``, in a fresh interpreter."""
    out = tmp_path / "modules.json"
    proc = subprocess.run([sys.executable, "-c", _RUN, json.dumps(argv), str(out)], capture_output=True, text=True,
                          timeout=120, env={**os.environ, **(env or {})}, cwd=tmp_path)
    assert out.exists(), proc.stderr
    return set(json.loads(out.read_text()))


def loaded(modules: set[str], names: set[str]) -> list[str]:
    """Which of ``names`` (packages and modules: a package counts with everything under it) are in ``modules``."""
    return sorted(m for m in modules if m in names or any(m.startswith(n + ".") for n in names))


def test_importing_the_cli_imports_nothing_heavy(tmp_path):
    modules = modules_after(tmp_path, None)
    assert "asvops.cli" in modules
    assert loaded(modules, HEAVY | OWN_HEAVY | ROOT_ONLY) == []


@pytest.mark.parametrize("argv", [["--help"], [], ["--version"]], ids=["--help", "no arguments", "--version"])
def test_root_help_and_version_import_nothing_heavy(tmp_path, argv):
    modules = modules_after(tmp_path, argv)
    assert loaded(modules, HEAVY | OWN_HEAVY | ROOT_ONLY) == []


def test_devices_monitor_starts_without_the_numerics(tmp_path):
    # the whole start-up up to opening the port (which is not there: exit 2 at once)
    modules = modules_after(tmp_path, ["devices", "monitor", str(tmp_path / "no-port"), "--kind", "gps",
                                       "--duration", "1", "--count", "3"])
    assert "asvops.cli.devices" in modules and "asvops.devices.nmea" in modules
    assert loaded(modules, HEAVY | OWN_HEAVY) == []


@pytest.mark.parametrize("words,cword", [("asvops run mission mi", 3), ("asvops sim tank-setpoint --profile us", 4),
                                         ("asvops profile check u", 3), ("asvops ", 1)])
def test_completion_starts_without_the_numerics(tmp_path, words, cword):
    modules = modules_after(tmp_path, [], env={"_ASVOPS_COMPLETE": "complete_bash", "COMP_WORDS": words,
                                              "COMP_CWORD": str(cword)})
    excluded = HEAVY | OWN_HEAVY
    if words.startswith("asvops run mission"):
        # completing parses the other parameters too, and typer converts run mission's --speed (a parser) and
        # --log-dir (a path) through pydantic: 0.1 s more, but none of the numerics
        excluded -= {"pydantic", "pydantic_core"}
    assert loaded(modules, excluded) == []


def test_bench_startup_section_measures_the_command_against_the_interpreter():
    from _helpers import run_cli

    result = run_cli("bench", "--json", "--section", "startup")
    assert result.exit_code == 0, result.output
    (section,) = json.loads(result.stdout)["sections"]
    rows = {r["command"]: r for r in section["rows"]}
    assert {"python -c pass", "asvops --help", "asvops devices monitor"} <= set(rows)
    assert rows["python -c pass"]["ratio"] == 1.0
    assert all(r["median_ms"] > 0 and r["min_ms"] <= r["median_ms"] for r in rows.values())
    assert {c["name"] for c in section["checks"]} == {"asvops --help median s", "asvops devices monitor median s"}

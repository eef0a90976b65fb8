"""Security: asvops listens on no network port, treats profiles and missions as data, and writes only inside the
log folder whatever a mission calls itself.

Where a profile or mission value becomes a path or an address (found by reading the package):

- ``mission.name`` → the recording's file name (``recording.writer.run_file_name`` + ``open_in_log_dir``);
- ``mission.profile`` → a profile file to read, resolved against the mission file's folder;
- ``devices.*.url`` in a profile → a serial port opened by ``serial.serial_for_url``, whose URL scheme picks a
  pyserial handler module and whose ``spy://…?file=`` option would make pyserial overwrite a file.

Each is tested below with hostile values. The mock run (one subprocess, module scope) is watched from outside
through /proc for listening TCP and bound UDP sockets in its whole process tree.
"""

from __future__ import annotations

import ast
import os
import re
import socket
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import pytest

from asvops.errors import ConfigError, RecordingError
from asvops.profiles import MISSIONS_DIR, PROFILES_DIR, load_mission, load_profile
from asvops.recording.writer import open_in_log_dir, run_file_name

ROOT = Path(__file__).resolve().parents[1]
SIM = (PROFILES_DIR / "usna-sim.toml").read_text()
TANK_MISSION = (MISSIONS_DIR / "tank-setpoint.toml").read_text()

# ------------------------------------------------------------------------------------------------ sockets via /proc

TCP_LISTEN = "0A"


def _children(pid: int) -> set[int]:
    """Every descendant of ``pid`` (by the parent pid in /proc/*/stat)."""
    parents: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        # the command name is in parentheses and may hold spaces: the fields after the last ")" are fixed
        fields = stat[stat.rindex(")") + 2:].split()
        parents[int(entry)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def _socket_inodes(pid: int) -> set[int]:
    inodes = set()
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return inodes
    for fd in fds:
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        match = re.fullmatch(r"socket:\[(\d+)\]", target)
        if match:
            inodes.add(int(match.group(1)))
    return inodes


def _open_fds(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return 0


def network_listeners(pids: set[int]) -> list[str]:
    """Listening TCP and bound UDP sockets (IPv4 and IPv6) held by any of ``pids``, one line each:
    ``"<table> port <n> pid <pid>"``. The socket tables are the network namespace's (every pid of one process
    tree shares it); a socket is the tree's when its inode is one of the tree's open file descriptors."""
    owner: dict[int, int] = {}
    for pid in pids:
        for inode in _socket_inodes(pid):
            owner[inode] = pid
    found = set()
    for table in ("tcp", "tcp6", "udp", "udp6"):
        lines = None
        for pid in pids:
            try:
                lines = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
                break
            except OSError:
                continue
        for line in lines or ():
            fields = line.split()
            local, state, inode = fields[1], fields[3], int(fields[9])
            port = int(local.rsplit(":", 1)[1], 16)
            listening = state == TCP_LISTEN if table.startswith("tcp") else port != 0
            if inode in owner and listening:
                found.add(f"{table} port {port} pid {owner[inode]}")
    return sorted(found)


def test_the_listener_check_sees_listeners():
    # the detector must find what it is looking for, or its silence on the mock run means nothing
    me = {os.getpid()}
    assert network_listeners(me) == []
    made = []
    try:
        for family, kind, host, table, listen in ((socket.AF_INET, socket.SOCK_STREAM, "127.0.0.1", "tcp", True),
                                                  (socket.AF_INET6, socket.SOCK_STREAM, "::1", "tcp6", True),
                                                  (socket.AF_INET, socket.SOCK_DGRAM, "127.0.0.1", "udp", None),
                                                  (socket.AF_INET6, socket.SOCK_DGRAM, "::1", "udp6", None),
                                                  (socket.AF_INET, socket.SOCK_STREAM, "127.0.0.1", "tcp", False)):
            try:
                sock = socket.socket(family, kind)
                sock.bind((host, 0))
            except OSError:  # no IPv6 here
                continue
            if listen:
                sock.listen()
            made.append((sock, table, listen))
        found = network_listeners(me)
        for sock, table, listen in made:
            line = f"{table} port {sock.getsockname()[1]} pid {os.getpid()}"
            # a bound TCP socket that does not listen is no listener; bound UDP is
            assert (line in found) == (listen is not False), (line, found)
    finally:
        for sock, _, _ in made:
            sock.close()
    assert network_listeners(me) == []


def test_the_listener_check_sees_a_grandchild_listening():
    # the mock vessel is a child (in its own session): sockets of descendants must count as the tree's
    code = ("import socket, subprocess, sys; s = socket.socket(); s.bind(('127.0.0.1', 0)); s.listen(); "
            "print(s.getsockname()[1], flush=True); sys.stdin.read()")
    middle = f"import subprocess, sys; subprocess.run([sys.executable, '-c', {code!r}], start_new_session=True)"
    child = subprocess.Popen([sys.executable, "-c", middle], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        port = int(child.stdout.readline())
        found = network_listeners({child.pid} | _children(child.pid))
        assert any(line.startswith(f"tcp port {port} ") for line in found), found
        assert network_listeners({child.pid}) == []  # the child itself holds none: the grandchild does
    finally:
        child.stdin.close()
        child.wait(30)


@pytest.fixture(scope="module")
def watched_mock_run(tmp_path_factory):
    """``asvops run mission tank-setpoint --mock`` as a subprocess, its process tree sampled through /proc."""
    logs = tmp_path_factory.mktemp("security-logs")
    out = logs.parent / "security-run.out"
    with open(out, "w") as sink:
        proc = subprocess.Popen([sys.executable, "-m", "asvops", "run", "mission", "tank-setpoint", "--mock", "--speed",
                                 "10", "--no-dashboard", "--log-dir", str(logs)], stdout=sink, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        samples, listeners, saw_mock, most_fds = 0, set(), False, 0
        deadline = time.monotonic() + 240
        while proc.poll() is None and time.monotonic() < deadline:
            tree = {proc.pid} | _children(proc.pid)
            for pid in tree:
                try:
                    cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
                except OSError:
                    continue
                saw_mock = saw_mock or b"mock_devices" in cmdline
            most_fds = max(most_fds, _open_fds(proc.pid))
            listeners.update(network_listeners(tree))
            samples += 1
            time.sleep(0.25)
        if proc.poll() is None:
            proc.kill()
        proc.wait(30)
    return {"code": proc.returncode, "output": out.read_text(), "samples": samples, "listeners": sorted(listeners),
            "saw_mock": saw_mock, "most_fds": most_fds, "logs": logs}


def test_a_mock_run_opens_no_network_listener(watched_mock_run):
    run = watched_mock_run
    assert run["code"] == 0, run["output"][-2000:]
    # the watch really watched: several samples, the mock vessel child among them, the loop's ports open
    assert run["samples"] >= 5 and run["saw_mock"], run
    assert run["most_fds"] >= 5, run
    assert run["listeners"] == [], run["listeners"]


def test_the_mock_run_wrote_one_recording_inside_the_log_folder(watched_mock_run):
    logs = watched_mock_run["logs"]
    files = sorted(p.name for p in logs.iterdir())
    assert len(files) == 1 and re.fullmatch(r"\d{8}-\d{6}-tank-setpoint\.mcap", files[0]), files


# ------------------------------------------------------------------------------------------------ data is not code

FORBIDDEN_CALLS = {"eval", "exec", "compile", "__import__"}
FORBIDDEN_MODULES = {"pickle", "_pickle", "cPickle", "marshal", "shelve", "yaml", "ruamel", "dill", "cloudpickle",
                     "jsonpickle", "joblib"}
FORBIDDEN_ATTRIBUTES = {("importlib", "import_module"), ("os", "system"), ("os", "popen"), ("builtins", "eval"),
                        ("builtins", "exec"), ("builtins", "__import__")}
FORBIDDEN_TRUE_KEYWORDS = {"allow_pickle", "shell"}


def forbidden(source: str, filename: str = "<source>") -> list[str]:
    """Where ``source`` can run data as code or unpickle it: a syntax-tree scan, so comments and strings that
    merely mention eval( do not count."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        where = f"{filename}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Import):
            found += [f"{where}: import {a.name}" for a in node.names if a.name.split(".")[0] in FORBIDDEN_MODULES]
        elif isinstance(node, ast.ImportFrom):
            module = (node.module or "").split(".")[0]
            if module in FORBIDDEN_MODULES:
                found.append(f"{where}: from {node.module} import …")
            if module in ("importlib", "builtins"):
                found += [f"{where}: from {node.module} import {a.name}" for a in node.names
                          if (module, a.name) in FORBIDDEN_ATTRIBUTES]
        elif isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in FORBIDDEN_CALLS:
                found.append(f"{where}: {f.id}(…)")
            if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and (f.value.id, f.attr) in \
                    FORBIDDEN_ATTRIBUTES:
                found.append(f"{where}: {f.value.id}.{f.attr}(…)")
            for kw in node.keywords:
                if kw.arg in FORBIDDEN_TRUE_KEYWORDS and not (isinstance(kw.value, ast.Constant) and
                                                               kw.value.value in (False, None)):
                    found.append(f"{where}: {kw.arg}={ast.unparse(kw.value)}")
    return found


def test_the_scan_finds_what_it_looks_for_and_not_comments():
    bad = """
import pickle
import yaml.loader
from marshal import loads
from importlib import import_module
import importlib, subprocess, numpy as np, os
eval(text)
exec(code, {})
compile(src, "f", "exec")
__import__(name)
importlib.import_module(name)
os.system(cmd)
np.load(path, allow_pickle=True)
subprocess.run(cmd, shell=flag)
"""
    found = forbidden(bad)
    assert len(found) == 12, found
    harmless = '''
# eval(x) and pickle.loads(y) in a comment; import yaml
"""exec(code) in a docstring"""
import re, json, tomllib
pattern = re.compile("a+")   # re.compile is not the builtin compile
value = json.loads("{}")
subprocess.run(["ls"], shell=False)
np.load(path, allow_pickle=False)
literal = "eval('1')"
'''
    assert forbidden(harmless) == []


def package_sources() -> list[Path]:
    files = sorted((ROOT / "asvops").rglob("*.py")) + sorted((ROOT / "mock_devices").rglob("*.py"))
    assert len(files) > 20 and any(f.name == "profiles.py" for f in files)
    return files


def test_the_package_never_runs_or_unpickles_data():
    found = []
    for path in package_sources():
        found += forbidden(path.read_text(encoding="utf-8"), str(path.relative_to(ROOT)))
    assert found == [], "\n".join(found)


# ------------------------------------------------------------------------------------------------ recording names

START = datetime(2024, 5, 6, 7, 8, 9, tzinfo=UTC)
HOSTILE_NAMES = ["../../etc/x", "/etc/passwd", "a\x00b", "x" * 10_000, "..", ".", "", "/", "C:\\Windows\\evil",
                 "~/.ssh/authorized_keys", "\u202eevil.exe", "name\nwith\nlines", "-rf --no-preserve-root",
                 "$(touch pwned)", "ＮＡＭＥ", "con", "a/../../../b", "..\\..\\x", "\x1b[2J"]


def tree(folder: Path) -> dict[str, bytes | str]:
    """Every path under ``folder`` with its bytes (or its link target): a snapshot to compare."""
    snap: dict[str, bytes | str] = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        snap[rel] = f"-> {os.readlink(p)}" if p.is_symlink() else (p.read_bytes() if p.is_file() else "dir")
    return snap


@pytest.fixture
def outside(tmp_path):
    """A folder next to the log folder with a file a hostile name might aim at."""
    d = tmp_path / "outside"
    d.mkdir()
    (d / "victim").write_bytes(b"precious")
    return d


@pytest.mark.parametrize("hostile", HOSTILE_NAMES, ids=lambda n: repr(n[:24]))
def test_a_hostile_mission_name_records_inside_the_log_folder(tmp_path, outside, hostile):
    logs = tmp_path / "logs"
    before = tree(outside)
    name = run_file_name(START, hostile)
    assert re.fullmatch(r"20240506-070809-[A-Za-z0-9_-]{1,64}\.mcap", name), name
    with open_in_log_dir(logs, name) as fh:
        fh.write(b"x")
        path = Path(fh.name)
    assert path.parent == logs.resolve() and path.read_bytes() == b"x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs", "outside"]
    assert tree(outside) == before


@pytest.mark.parametrize("name", ["../x.mcap", "../../outside/victim", "/etc/x.mcap", "sub/x.mcap", "", ".", "..",
                                  "x" * 300 + ".mcap"])
def test_open_in_log_dir_refuses_what_is_not_a_plain_name(tmp_path, outside, name):
    logs = tmp_path / "logs"
    before = tree(outside)
    with pytest.raises(RecordingError, match="recording"):
        open_in_log_dir(logs, name)
    assert tree(outside) == before and list(logs.iterdir()) == []


def test_an_absolute_name_outside_the_log_folder_is_refused(tmp_path, outside):
    with pytest.raises(RecordingError, match="outside the log folder"):
        open_in_log_dir(tmp_path / "logs", str(outside / "victim"))
    assert (outside / "victim").read_bytes() == b"precious"


def test_a_nul_in_a_raw_recording_name_is_refused_clearly(tmp_path):
    with pytest.raises(RecordingError):
        open_in_log_dir(tmp_path / "logs", "a\x00b.mcap")


@pytest.mark.parametrize("dangling", [False, True])
def test_a_symlink_planted_in_the_log_folder_is_never_written_through(tmp_path, outside, dangling):
    logs = tmp_path / "logs"
    logs.mkdir()
    name = run_file_name(START, "tank-setpoint")
    target = outside / ("not-yet" if dangling else "victim")
    (logs / name).symlink_to(target)
    before = tree(outside)
    with open_in_log_dir(logs, name) as fh:
        fh.write(b"recording")
        path = Path(fh.name)
    assert path.parent == logs.resolve() and not path.is_symlink() and path.name != name
    assert path.read_bytes() == b"recording"
    assert tree(outside) == before and not (outside / "not-yet").exists()


def test_a_log_folder_that_is_a_symlink_is_followed_once(tmp_path):
    # the folder itself may be a link (documented: a USB stick mounted elsewhere); the file lands in its target
    real = tmp_path / "real-logs"
    real.mkdir()
    (tmp_path / "logs").symlink_to(real)
    with open_in_log_dir(tmp_path / "logs", run_file_name(START, "../x")) as fh:
        path = Path(fh.name)
    assert path.parent == real.resolve()


def test_run_mission_puts_a_hostile_named_recording_inside_the_log_folder(tmp_path, outside, capsys, monkeypatch):
    # the CLI path end to end, in-process: mission name → run_file_name → open_in_log_dir; the mock vessel and
    # the run are stubbed, so the command stops right after the recording is opened
    import asvops.cli.run as run_cli
    from asvops.cli import main
    from asvops.errors import AsvopsError

    class NoVessel:
        def __init__(self, *a, **k):
            pass

        def ports(self):
            return {"gps": "/dev/null", "compass": "/dev/null", "roboteq": ["/dev/null"]}

        def clock(self, paths):
            return None

        def stable(self, paths):
            return paths

        def close(self):
            pass

    class Stop:
        def __init__(self, *a, **k):
            raise AsvopsError("stopped here by the test")

    monkeypatch.setattr(run_cli, "MockVessel", NoVessel)
    monkeypatch.setattr(run_cli, "MissionRun", Stop)
    mission = tmp_path / "evil.toml"
    text = TANK_MISSION.replace('name = "tank-setpoint"', 'name = "../../outside/victim"')
    mission.write_text(text.replace('profile = "usna-tank"', f'profile = "{PROFILES_DIR / "usna-tank.toml"}"'))
    before = tree(outside)
    logs = tmp_path / "logs"
    with pytest.raises(SystemExit) as info:
        main(["run", "mission", str(mission), "--mock", "--speed", "10", "--no-dashboard", "--log-dir", str(logs)])
    assert info.value.code == 2 and "stopped here by the test" in capsys.readouterr().err
    assert tree(outside) == before
    made = [p for p in tmp_path.rglob("*.mcap")]
    assert made and all(p.parent == logs for p in made), made
    assert all(re.fullmatch(r"\d{8}-\d{6}-outside_victim\.mcap", p.name) for p in made), made


# ------------------------------------------------------------------------------------------------ profile references

MOVE = (MISSIONS_DIR / "paper-sim-move.toml").read_text()


def test_a_profile_path_resolves_against_the_mission_file_not_the_working_folder(tmp_path, monkeypatch):
    here, elsewhere = tmp_path / "missions", tmp_path / "cwd"
    here.mkdir()
    elsewhere.mkdir()
    (here / "vessel.toml").write_text(SIM)
    (elsewhere / "vessel.toml").write_text((PROFILES_DIR / "usna-tank.toml").read_text())  # a decoy
    (here / "m.toml").write_text(MOVE.replace('profile = "usna-sim"', 'profile = "vessel.toml"'))
    monkeypatch.chdir(elsewhere)
    mission = load_mission(here / "m.toml")
    assert mission.profile_path == (here / "vessel.toml").resolve()
    assert mission.profile().name == "usna-sim"


def test_a_profile_path_aimed_at_another_file_only_reads_it_and_leaks_nothing(tmp_path, outside):
    secret = outside / "secret.toml"
    secret.write_text('token = "s3cr3t-value-123"\n')
    d = tmp_path / "missions"
    d.mkdir()
    (d / "m.toml").write_text(MOVE.replace('profile = "usna-sim"', 'profile = "../outside/secret.toml"'))
    before = tree(outside)
    with pytest.raises(ConfigError) as info:
        load_mission(d / "m.toml")
    assert str(secret) in str(info.value) and "s3cr3t-value-123" not in str(info.value)
    assert tree(outside) == before


# ------------------------------------------------------------------------------------------------ serial URLs

@pytest.mark.parametrize("url, says", [
    ("spy:///dev/ttyUSB0?file={target}", "'file' option"),
    ("spy:///dev/ttyUSB0?color&file={target}", "'file' option"),
    ("spy:///dev/ttyUSB0?fil%65={target}", "'file' option"),  # percent-encoded, as pyserial decodes it
    ("SPY:///dev/ttyUSB0?FILE={target}", "'file' option"),
    ("os.path://{target}", "unknown URL scheme"),  # the scheme names a module pyserial would import
    ("protocol_spy://x", "unknown URL scheme"),
    ("file://{target}", "unknown URL scheme"),
])
def test_a_profile_url_cannot_write_a_file_or_pick_a_module(tmp_path, url, says):
    target = tmp_path / "written-by-pyserial"
    path = tmp_path / "p.toml"
    path.write_text(SIM.replace('url = "/dev/ttyUSB0"', f'url = "{url.format(target=target)}"'))
    with pytest.raises(ConfigError, match=re.escape(says)) as info:
        load_profile(path)
    assert "devices.gps.url" in str(info.value)
    assert not target.exists()


def test_plain_serial_urls_still_load(tmp_path):
    for url in ("/dev/ttyUSB0", "loop://", "socket://192.168.1.20:4001", "rfc2217://host:2217?logging=debug",
                "spy:///dev/ttyUSB0?color&raw", "hwgrep://0403:6001"):
        path = tmp_path / "p.toml"
        path.write_text(SIM.replace('url = "/dev/ttyUSB0"', f'url = "{url}"'))
        assert load_profile(path).devices.gps.url == url

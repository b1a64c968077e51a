"""No command deletes or overwrites a file it did not create; OS errors and signals are one line.

A tree of user files (a home directory, a working directory inside it, a scenario
directory, a data directory, a plain file) is snapshotted -- every path, its bytes and
its modification time -- and every command that writes is pointed at every target it
must refuse, with and without ``--overwrite``: the tree must come out identical, and
each refusal is exit status 2 with one line naming ``--out``.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scenarios import cli
from scenarios.config.schema import bundled_scenario_path
from scenarios.outputs.files import MARKER, STAGING_MARKER, clean_leftovers

REPO = Path(__file__).resolve().parents[2]
SHORT_RUN = ("--duration", "3", "--no-progress", "--no-recording")


def snapshot(root: Path) -> dict[str, tuple[str, int]]:
    """Every path under ``root``: (content hash or "dir", mtime in ns)."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        st = p.lstat()
        digest = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
        out[rel] = (digest, st.st_mtime_ns)
    return out


def call(*argv: str) -> tuple[int, str, str]:
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = cli.main(list(argv))
    return code, so.getvalue(), se.getvalue()


@pytest.fixture()
def user_tree(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    home = tmp_path / "home"
    cwd = home / "work"
    (cwd / "data").mkdir(parents=True)
    (cwd / "scen").mkdir()
    (home / "notes.txt").write_text("my notes\n")
    (cwd / "notes.txt").write_text("more notes\n")
    (cwd / "data" / "a.csv").write_text("1,2\n")
    (cwd / "file.txt").write_text("a file\n")
    text = bundled_scenario_path("highway").read_text()
    (cwd / "scen" / "my.toml").write_text(text)
    (cwd / "scen" / "my_sweep.toml").write_text(
        'base = "my.toml"\n[grid]\n"ego.time_gap_s" = [1.0, 1.5]\n')
    shutil.copy(REPO / "sumo_nets" / "data" / "nowra_batemans_bay_10km.csv",
                cwd / "scen" / "road.csv")
    # Caches stay where they are (outside the user's tree): the network cache of this
    # machine, and matplotlib's (which would otherwise be created under the new HOME).
    from sumo_nets.netbuild import cache_root

    monkeypatch.setenv("HEV_ACC_CACHE", str(cache_root().parent))
    monkeypatch.setenv("MPLCONFIGDIR", str(tmp_path / "mpl"))
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(cwd)
    return home


COMMANDS = {
    "run": ["run", "scen/my.toml", *SHORT_RUN],
    "paper": ["paper", "--quick"],
    "tune": ["tune", "--particles", "2", "--iterations", "1"],
    "string-stability": ["string-stability", "scen/my.toml", "--no-sumo"],
    "sweep": ["sweep", "scen/my_sweep.toml", "--workers", "1", "--no-progress"],
    "net": ["net", "scen/road.csv"],
    "replay": ["replay", str(Path(__file__).resolve().parents[2] / "scenarios" / "data" / "openacc"
                             / "ASta_040719_platoon8_excerpt.csv"), "--duration", "5",
               "--no-recording", "--no-progress"],
}
#: Targets every command must refuse; None: the home directory (known only at run time).
REFUSED = [".", "..", None, "/", "scen", "data", "file.txt", "file.txt/below"]


@pytest.mark.parametrize("overwrite", [False, True], ids=["plain", "overwrite"])
@pytest.mark.parametrize("command", list(COMMANDS))
def test_user_files_survive_every_command_and_target(
    user_tree: Path, command: str, overwrite: bool
) -> None:
    if command == "sweep" and overwrite:
        pytest.skip("a sweep has no --overwrite: a previous sweep is resumed, never replaced")
    before = snapshot(user_tree)
    for target in REFUSED:
        out = os.environ["HOME"] if target is None else target
        argv = [*COMMANDS[command], "--out", out] + (["--overwrite"] if overwrite else [])
        code, stdout, stderr = call(*argv)
        lines = stderr.strip().splitlines()
        assert code == 2, (argv, stderr)
        assert len(lines) == 1 and lines[0].startswith("hev-acc: error: --out: "), lines
        assert stdout == ""
    assert snapshot(user_tree) == before


def test_run_replaces_only_its_own_previous_output(user_tree: Path) -> None:
    code, _, err = call("run", *SHORT_RUN, "--out", "runs/a")
    assert code == 0, err
    out = Path("runs/a")
    marker = json.loads((out / MARKER).read_text())
    assert marker["kind"] == "run" and marker["tool"] == "hev-acc"
    assert set(marker["files"]) == {p.name for p in out.iterdir()} - {MARKER}
    first = snapshot(out)

    code, _, err = call("run", *SHORT_RUN, "--out", "runs/a")  # no --overwrite
    assert code == 2 and "pass --overwrite" in err
    assert snapshot(out) == first

    code, _, err = call("run", *SHORT_RUN, "--out", "runs/a", "--overwrite")
    assert code == 0, err
    assert snapshot(out).keys() == first.keys()
    assert snapshot(out) != first  # really rewritten (new mtimes)

    (out / "my_plot.png").write_bytes(b"mine")  # the user adds a file to the run
    again = snapshot(out)
    code, _, err = call("run", *SHORT_RUN, "--out", "runs/a", "--overwrite")
    assert code == 2 and "my_plot.png" in err and "did not write" in err
    assert snapshot(out) == again

    code, _, err = call("tune", "--particles", "2", "--iterations", "1", "--out", "runs/a",
                        "--overwrite")  # another command's output is never replaced
    assert code == 2 and "run output, not a tune output" in err
    assert snapshot(out) == again
    assert not [p for p in Path("runs").iterdir() if p.name.startswith(".")]


def test_protected_targets_are_refused_even_when_they_are_previous_outputs(
    user_tree: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    code, _, err = call("run", *SHORT_RUN, "--out", "runs/a")
    assert code == 0, err
    before = snapshot(user_tree)
    # its own scenario.toml as the input: the directory holding it is never replaced
    code, _, err = call("run", "runs/a/scenario.toml", *SHORT_RUN, "--out", "runs/a",
                        "--overwrite")
    assert code == 2 and "scenario.toml, an input of this command" in err, err
    monkeypatch.chdir("runs/a")  # the working directory is never replaced
    code, _, err = call("run", *SHORT_RUN, "--out", ".", "--overwrite")
    assert code == 2 and "the working directory" in err, err
    code, _, err = call("run", *SHORT_RUN, "--out", "..", "--overwrite")
    assert code == 2 and "it holds the working directory" in err, err
    assert snapshot(user_tree) == before


def test_an_empty_directory_is_used(user_tree: Path) -> None:
    Path("empty").mkdir()
    code, _, err = call("tune", "--particles", "2", "--iterations", "1", "--out", "empty")
    assert code == 0, err
    assert (Path("empty") / "gains.json").is_file() and (Path("empty") / MARKER).is_file()


def test_net_file_rules(user_tree: Path) -> None:
    code, _, err = call("net", "scen/road.csv", "--out", "road.net.xml")
    assert code == 0, err
    text = Path("road.net.xml").read_text()
    assert text.splitlines()[1] == "<!-- written by hev-acc net -->"
    code, _, err = call("net", "scen/road.csv", "--out", "road.net.xml")
    assert code == 2 and "--overwrite" in err
    code, _, err = call("net", "scen/road.csv", "--out", "road.net.xml", "--overwrite")
    assert code == 0, err
    assert not [p for p in Path().iterdir() if p.name.startswith(".")]


def test_sweep_resumes_its_own_directory_and_refuses_a_run(user_tree: Path) -> None:
    from scenarios.outputs.files import prepare_sweep_dir

    first = prepare_sweep_dir(Path("sw"))
    assert json.loads((first / MARKER).read_text())["kind"] == "sweep"
    (first / "runs").mkdir()
    assert prepare_sweep_dir(Path("sw")) == first  # a previous sweep: resumed
    code, _, err = call("run", *SHORT_RUN, "--out", "r")
    assert code == 0, err
    with pytest.raises(Exception, match="run output, not a sweep"):
        prepare_sweep_dir(Path("r"))


# ----------------------------------------------------------------------------- OS errors
def test_disk_full_during_the_run_is_one_line_exit_1(
    user_tree: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pyarrow.parquet as pq

    def full(table, where, *a, **kw):  # what a full disk does to the Parquet writer
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(where))

    monkeypatch.setattr(pq, "write_table", full)
    # in this process (the output workers' case: test_output_worker.py)
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "0")
    code, _, err = call("run", *SHORT_RUN, "--out", "runs/full")
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1, err
    assert lines[0].startswith("hev-acc: failed: ") and "no space left on device" in lines[0]
    assert not Path("runs/full").exists()
    assert not Path("runs").exists()  # the parent it created is gone too


@pytest.mark.parametrize("code_", [errno.EACCES, errno.EROFS], ids=["denied", "read-only"])
def test_unwritable_target_is_one_line_exit_2(
    user_tree: Path, monkeypatch: pytest.MonkeyPatch, code_: int
) -> None:
    real_mkdir = Path.mkdir

    def refuse(self: Path, *a, **kw):
        if ".tmp-" in self.name:  # the staging directory next to --out
            raise OSError(code_, os.strerror(code_), str(self))
        return real_mkdir(self, *a, **kw)

    monkeypatch.setattr(Path, "mkdir", refuse)
    before = snapshot(user_tree)
    code, _, err = call("run", *SHORT_RUN, "--out", "data2")
    assert code == 2, err
    assert err.strip() == (f"hev-acc: error: --out: 'data2': {os.strerror(code_).lower()}")
    assert snapshot(user_tree) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores permission bits")
def test_real_read_only_directory(user_tree: Path) -> None:  # pragma: no cover - CI is root
    Path("ro").mkdir()
    os.chmod("ro", 0o555)
    code, _, err = call("run", *SHORT_RUN, "--out", "ro/out")
    assert code == 2 and "permission denied" in err


def test_unreadable_scenario_is_one_line(user_tree: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = Path.read_text

    def denied(self: Path, *a, **kw):
        if self.name == "my.toml":
            raise PermissionError(errno.EACCES, "Permission denied", str(self))
        return real(self, *a, **kw)

    monkeypatch.setattr(Path, "read_text", denied)
    code, _, err = call("run", "scen/my.toml", *SHORT_RUN, "--out", "x")
    assert code == 2 and err.strip().endswith("cannot read: permission denied"), err


# ----------------------------------------------------------------------------- signals
def _spawn_run(cwd: Path, *extra: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-m", "scenarios.cli", "run", "--out", "runs/sig", "--duration", "400",
         "--no-progress", *extra],
        cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_staging(cwd: Path, proc: subprocess.Popen[str]) -> Path:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        found = [p for p in (cwd / "runs").glob(".sig.tmp-*")] if (cwd / "runs").is_dir() else []
        if found and (found[0] / "routes.rou.xml").is_file():
            time.sleep(0.5)  # SUMO is stepping now
            return found[0]
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("the run never started")


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        kids += [int(k) for k in text]
    return kids


def _sumo_children(proc: subprocess.Popen[str], timeout_s: float = 30.0) -> list[int]:
    """The run's sumo child processes, once there is one (on a loaded machine SUMO may
    start well after the route file is written)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = []
        for pid in _children(proc.pid):
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0]
            except OSError:
                continue
            if Path(cmd.decode(errors="replace")).name.startswith("sumo"):
                found.append(pid)
        if found:
            time.sleep(0.5)  # SUMO is stepping now
            return found
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    return []


@pytest.mark.sumo
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT],
                         ids=["SIGTERM", "SIGHUP", "SIGINT"])
def test_signal_ends_the_run_cleanly(tmp_path: Path, sig: signal.Signals) -> None:
    proc = _spawn_run(tmp_path, "--traci")  # over traci: SUMO is a child process to close
    _wait_for_staging(tmp_path, proc)
    sumo = _sumo_children(proc)
    assert sumo, "traci starts sumo as a child"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hev-acc: "), err
    assert signal.Signals(sig).name in lines[0]
    assert not (tmp_path / "runs").exists()  # nothing half-written, not even the parent
    for pid in sumo:  # the SUMO connection was closed: sumo is gone
        deadline = time.monotonic() + 10
        while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
            status = Path(f"/proc/{pid}/status").read_text() if Path(f"/proc/{pid}").exists() \
                else ""
            if "zombie" in status:
                break
            time.sleep(0.05)
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(
            f"/proc/{pid}/status").read_text()


@pytest.mark.sumo
def test_sigkill_leftovers_are_never_a_run_and_are_cleaned(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    proc = _spawn_run(tmp_path)
    staging = _wait_for_staging(tmp_path, proc)
    proc.kill()
    proc.communicate(timeout=30)
    assert staging.is_dir()  # SIGKILL cannot clean up ...
    assert (staging / STAGING_MARKER).is_file() and not (staging / MARKER).exists()
    assert not (tmp_path / "runs" / "sig").exists()  # ... but nothing looks like a run
    # A user's directory that happens to match the pattern is never touched.
    decoy = tmp_path / "runs" / ".sig.tmp-1-2"
    decoy.mkdir()
    (decoy / "mine.txt").write_text("mine")
    assert clean_leftovers(tmp_path / "runs" / "other") == []  # only NAME's own siblings
    monkeypatch.chdir(tmp_path)
    code, _, err = call("run", *SHORT_RUN, "--out", "runs/sig")  # the next run, same place
    assert code == 0, err
    assert not staging.exists() and decoy.is_dir()
    assert (tmp_path / "runs" / "sig" / MARKER).is_file()

"""The output workers: a run's figures, recording and table written by child processes.

Unit tests of `scenarios.outputs.worker` (no SUMO) and, with SUMO, the guarantees of a
run that uses them: the same files as in the process, errors reported in one line with
exit 1, nothing half-written, no worker left behind after SIGTERM, Ctrl-C or a SIGKILL
of the run, and none started by a run without ``out``.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from scenarios import cli
from scenarios.outputs import writer
from scenarios.outputs.worker import OutputWorker, OutputWorkerError, enabled

SHORT = ["run", "highway", "--vehicles", "3", "--duration", "5", "--no-progress"]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with contextlib.suppress(OSError):  # a zombie is gone for our purposes
        if Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "Z":
            return False
    return True


def _gone_within(pid: int, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return not _alive(pid)


# ----------------------------------------------------------------------------- unit
def test_job_round_trip_keeps_arrays_exactly() -> None:
    a = np.random.default_rng(1).normal(size=(500, 7))
    a[3, 2] = np.nan
    with OutputWorker() as w:
        w.submit("echo", values=a, name="x")
        back = w.result()
    np.testing.assert_array_equal(back["values"], a)  # NaN where NaN, every bit else
    assert back["name"] == "x"


def test_job_errors_are_raised_in_the_parent() -> None:
    with OutputWorker() as w:
        w.submit("echo", fail="broken figure")
        with pytest.raises(OutputWorkerError, match="ValueError: broken figure") as info:
            w.result()
        assert "Traceback" in info.value.details
        w.submit("echo", write="/nonexistent-dir/x.txt")  # an OSError stays an OSError
        with pytest.raises(OSError) as err:
            w.result()
        assert err.value.errno == errno.ENOENT


def test_a_dead_worker_is_an_error_not_a_hang() -> None:
    with OutputWorker() as w:
        w.submit("echo", sleep_s=30.0)
        assert w.pid is not None
        os.kill(w.pid, signal.SIGKILL)
        with pytest.raises(OutputWorkerError, match="ended without an answer"):
            w.result()


def test_close_kills_a_running_job_and_reaps_it() -> None:
    w = OutputWorker()
    w.submit("echo", sleep_s=30.0)
    pid = w.pid
    assert pid is not None
    t0 = time.monotonic()
    w.close()
    assert time.monotonic() - t0 < 5.0
    assert not _alive(pid)


def test_end_input_lets_the_child_answer_then_end_by_itself() -> None:
    # end_input only closes the child's stdin: the job under way is answered, then the
    # child ends of itself (exit 0, not killed), so several can end at once
    w = OutputWorker()
    w.submit("echo", sleep_s=0.3, x=1)
    proc = w._proc
    assert proc is not None
    w.end_input()
    assert w.result() == {"sleep_s": 0.3, "x": 1}
    assert proc.wait(timeout=5.0) == 0
    w.close()  # reaps only
    assert proc.returncode == 0


def test_worker_ignores_sigint_and_dies_with_its_parent(tmp_path: Path) -> None:
    # A parent that starts a worker: SIGINT to the worker changes nothing (its job
    # answers; the parent decides what a Ctrl-C does), SIGKILL of the parent takes the
    # worker along.
    script = textwrap.dedent("""
        import sys, time
        from scenarios.outputs.worker import OutputWorker
        w = OutputWorker()
        w.submit("echo")
        w.result()  # the worker serves: its start-up is over
        w.submit("echo", sleep_s=1.0)
        print(w.pid, flush=True)
        print(w.result()["sleep_s"], flush=True)
        w.submit("echo", sleep_s=60.0)
        print("busy", flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                              cwd=Path(writer.__file__).resolve().parents[2])
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        os.kill(child, signal.SIGINT)
        assert parent.stdout.readline().strip() == b"1.0"  # the job went on
        assert parent.stdout.readline().strip() == b"busy"
        assert _alive(child)
        parent.kill()
        parent.wait()
        assert _gone_within(child, 3.0)
    finally:
        parent.kill()
        parent.wait()


def _module(tmp_path: Path, name: str, body: str) -> Path:
    d = tmp_path / "mods"
    d.mkdir(exist_ok=True)
    (d / f"{name}.py").write_text(textwrap.dedent(body))
    return d


def test_a_job_is_read_while_the_imports_run(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    # A job far larger than the pipe's buffer is taken off the pipe while a slow
    # preload (1.5 s) goes on: the parent's send does not wait for the imports, and the
    # job then runs (unpickled after them) with every value intact.
    d = _module(tmp_path, "hev_acc_slow_import", "import time\ntime.sleep(1.5)\n")
    monkeypatch.setenv("PYTHONPATH", str(d))
    a = np.random.default_rng(2).normal(size=(200_000, 4))  # 6.4 MB
    with OutputWorker(("hev_acc_slow_import",)) as w:
        t0 = time.monotonic()
        w.submit("echo", values=a)
        sent_s = time.monotonic() - t0
        back = w.result()
        answered_s = time.monotonic() - t0
    np.testing.assert_array_equal(back["values"], a)
    assert answered_s > 1.0  # the job waited for the imports ...
    assert sent_s < 0.5 * answered_s  # ... its send did not


def test_large_arrays_go_through_a_shared_file_left_nowhere(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from scenarios.outputs import worker

    shm = tmp_path / "shm"
    shm.mkdir()
    monkeypatch.setattr(worker, "_shared_dir", lambda: str(shm))
    rng = np.random.default_rng(3)
    signals = {"a": rng.normal(size=(4001, 101)), "b": rng.normal(size=(300, 7))}
    signals["a"][5, 6] = np.nan
    strided = signals["a"][:, 1:]  # not contiguous: pickled inline beside the others
    with OutputWorker() as w:
        w.submit("echo", signals=signals, strided=strided, name="x")
        assert len(list(shm.iterdir())) <= 1  # one file for the job's arrays
        back = w.result()
        assert list(shm.iterdir()) == []  # the child unlinked it once mapped
        for k, v in signals.items():
            np.testing.assert_array_equal(back["signals"][k], v)
        np.testing.assert_array_equal(back["strided"], strided)
        assert back["name"] == "x"
        w.submit("echo", small=np.arange(10))  # small arrays: inline, no file
        assert list(shm.iterdir()) == []
        assert list(w.result()["small"]) == list(range(10))
    # no room for the file (here: no directory): the job goes inline
    monkeypatch.setattr(worker, "_shared_dir", lambda: str(tmp_path / "missing"))
    with OutputWorker() as w:
        w.submit("echo", signals=signals)
        np.testing.assert_array_equal(w.result()["signals"]["a"], signals["a"])
    monkeypatch.setattr(worker, "_shared_dir", lambda: str(shm))
    # a child that dies before it maps the file: the parent removes it on close
    d = _module(tmp_path, "hev_acc_slow_import", "import time\ntime.sleep(30)\n")
    monkeypatch.setenv("PYTHONPATH", str(d))
    w = OutputWorker(("hev_acc_slow_import",))
    w.submit("echo", signals=signals)
    assert len(list(shm.iterdir())) == 1
    w.close()
    assert list(shm.iterdir()) == []


def test_preloaded_says_when_the_imports_are_done(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    d = _module(tmp_path, "hev_acc_slow_import", "import time\ntime.sleep(1.0)\n")
    monkeypatch.setenv("PYTHONPATH", str(d))
    with OutputWorker(("hev_acc_slow_import",)) as w:
        assert not w.preloaded()  # still importing
        assert w.preloaded(timeout_s=30.0)
        assert w.preloaded()
        w.submit("echo", name="after")  # the answers follow the marker
        assert w.result()["name"] == "after"
    with OutputWorker() as w:  # nothing to import; result() reads the marker itself
        w.submit("echo", name="x")
        assert w.result()["name"] == "x" and w.preloaded()


@pytest.mark.parametrize("niceness", [None, 0])
def test_the_preload_runs_at_the_niceness_asked_for(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, niceness: int | None) -> None:
    # By default the imports run niced (a run's loop goes on meanwhile); with 0 they
    # run at the process's own priority.
    mark = tmp_path / "nice.txt"
    d = _module(tmp_path, "hev_acc_nice_probe", f"""
        import os, threading
        with open({str(mark)!r} + ".tmp", "w") as fh:
            fh.write(str(os.getpriority(os.PRIO_PROCESS, threading.get_native_id())))
        os.replace({str(mark)!r} + ".tmp", {str(mark)!r})
    """)
    monkeypatch.setenv("PYTHONPATH", str(d))
    base = os.getpriority(os.PRIO_PROCESS, 0)
    with OutputWorker(("hev_acc_nice_probe",), niceness=niceness) as w:
        end = time.monotonic() + 30.0
        while not mark.exists():  # no job before the probe ran (a job lifts the niceness)
            assert time.monotonic() < end
            time.sleep(0.02)
        w.submit("echo")
        w.result()
    assert int(mark.read_text()) == (max(10, base) if niceness is None else base)


def test_the_worker_is_this_checkouts_whatever_the_directory(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Started from a directory that holds another `scenarios` package (another
    # checkout of hev-acc), the child still runs this package's worker.
    fake = tmp_path / "scenarios" / "outputs"
    fake.mkdir(parents=True)
    for init in (tmp_path / "scenarios", fake):
        (init / "__init__.py").write_text("")
    (fake / "worker.py").write_text("raise SystemExit('the wrong worker')\n")
    monkeypatch.chdir(tmp_path)
    with OutputWorker() as w:
        w.submit("echo", name="ours")
        assert w.result()["name"] == "ours"


def test_the_tune_figure_job_does_not_import_the_tune_command() -> None:
    # The worker draws Fig. 6 from analysis.convergence_plot: neither scenarios.
    # experiments.tune nor the worker imports the other (no cycle).
    code = textwrap.dedent("""
        import sys, tempfile, pathlib
        import scenarios.outputs.worker as w
        out = pathlib.Path(tempfile.mkdtemp()) / "c.png"
        w.JOBS["tune_figure"](path=str(out), history=[3.0, 2.0, 1.5], paper_gains_cost=7.0,
                              n_particles=30, kp=4.7, ki=0.09, kd=5.2, cost=1.5)
        print(out.read_bytes()[:4] == b"\\x89PNG",
              "scenarios.experiments.tune" in sys.modules,
              "scenarios.experiments" in sys.modules)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(writer.__file__).resolve().parents[2])
    assert out.stdout.split() == ["True", "False", "False"], out.stderr


def test_tune_uses_a_worker_only_where_a_cpu_is_idle(monkeypatch: pytest.MonkeyPatch) -> None:
    from scenarios.outputs.worker import idle_cpu

    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    monkeypatch.delenv("HEV_ACC_OUTPUT_WORKER", raising=False)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.3, 0.3, 0.3))
    assert idle_cpu()
    monkeypatch.setattr(os, "getloadavg", lambda: (1.6, 0.3, 0.3))  # the 2nd CPU is busy
    assert not idle_cpu()
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "1")  # asked for: a worker anyway
    assert idle_cpu()
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "0")
    monkeypatch.setattr(os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    assert not idle_cpu()
    monkeypatch.delenv("HEV_ACC_OUTPUT_WORKER")
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0})
    assert not idle_cpu()  # one CPU


def test_enabled_follows_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "0")
    assert not enabled()
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "1")
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0})
    assert not enabled()  # one CPU: the outputs are written in the process
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    assert enabled()


def test_recorded_columns_are_the_recordings() -> None:
    from analysis.recording import RECORDED_COLUMNS
    from scenarios.outputs.array_outputs import RECORDED_COLUMNS as ours

    assert ours == RECORDED_COLUMNS


# ----------------------------------------------------------------------------- runs
def _call(*argv: str) -> tuple[int, str]:
    se = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(se):
        code = cli.main(list(argv))
    return code, se.getvalue()


def _count_workers(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The pids of the output workers started from now on (in this process)."""
    started: list[int] = []
    real_init = OutputWorker.__init__

    def counting(self: OutputWorker, *a: object, **kw: object) -> None:
        real_init(self, *a, **kw)  # type: ignore[arg-type]
        started.append(self.pid or 0)

    monkeypatch.setattr(OutputWorker, "__init__", counting)
    return started


@pytest.mark.sumo
def test_workers_write_the_same_files_as_the_process(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    started = _count_workers(monkeypatch)
    # the table with the figures, as for a large string (the default split: the other
    # tests of a run with workers)
    monkeypatch.setattr(writer, "PARQUET_WITH_FIGURES_VALUES", 0)
    code, err = _call(*SHORT, "--out", str(tmp_path / "w"))
    assert code == 0 and err == "", err
    assert len(started) == 3  # the figures', the files' and the verdict's workers
    assert all(_gone_within(pid, 3.0) for pid in started)
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "0")
    code, err = _call(*SHORT, "--out", str(tmp_path / "p"))
    assert code == 0 and err == "", err
    assert len(started) == 3  # none this time
    a, b = tmp_path / "w", tmp_path / "p"
    for png in ("speed_gap.png", "time_space.png", "string_amplification.png"):
        assert (a / png).read_bytes() == (b / png).read_bytes(), png
    pd.testing.assert_frame_equal(pd.read_parquet(a / "timeseries.parquet"),
                                  pd.read_parquet(b / "timeseries.parquet"))
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    for k in ("timings_s", "wall_time_s", "sumo_time_s", "loop_time_s", "recording_time_s",
              "provenance"):
        ma.pop(k), mb.pop(k)
    assert ma == mb
    t = json.loads((a / "metrics.json").read_text())["timings_s"]
    parts = ("worker_send_s", "metrics_s", "worker_wait_s")  # the run's own, in turn
    assert {*parts, "string_stability_s", "parquet_s", "recording_s", "figures_s",
            "outputs_s"} <= set(t)
    assert sum(t[k] for k in parts) <= t["outputs_s"] <= t["run_s"]
    marker = json.loads((a / ".hev-acc-output.json").read_text())
    assert {"recording.rrd", "timeseries.parquet", "speed_gap.png"} <= set(marker["files"])


@pytest.mark.sumo
@pytest.mark.parametrize("table_with_figures", [False, True])
def test_the_figures_start_before_the_run_finishes(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch,
                                                   table_with_figures: bool) -> None:
    # The figures read only what the loop recorded: their job goes to the figures'
    # worker before the run's finish (the powertrain, the 3-D positions) and the table,
    # where the figures' worker writes it, goes there after it in a job of its own.
    from scenarios.cosim.recorder import Recorder

    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "1")
    if table_with_figures:
        monkeypatch.setattr(writer, "PARQUET_WITH_FIGURES_VALUES", 0)
    log: list[tuple[str, ...]] = []
    real_submit, real_finish = OutputWorker.submit, Recorder.finish

    def submit(self: OutputWorker, job: str, **kw: object) -> None:
        log.append((job, *(k for k in ("plots", "parquet", "recording") if kw.get(k))))
        real_submit(self, job, **kw)

    def finish(self: Recorder, *a: object, **kw: object) -> object:
        log.append(("finish",))
        return real_finish(self, *a, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(OutputWorker, "submit", submit)
    monkeypatch.setattr(Recorder, "finish", finish)
    out = tmp_path / "r"
    code, err = _call(*SHORT, "--out", str(out))
    assert code == 0 and err == "", err
    assert log[0] == ("run_outputs", "plots")  # the figures alone, first
    assert log[1] == ("finish",)
    assert [e for e in log if "plots" in e] == [log[0]]  # drawn once
    tables = [e for e in log if "parquet" in e]
    want = [("run_outputs", "parquet")] if table_with_figures \
        else [("run_outputs", "parquet", "recording")]
    assert tables == want
    for name in ("speed_gap.png", "time_space.png", "string_amplification.png",
                 "timeseries.parquet", "recording.rrd"):
        assert (out / name).stat().st_size > 0, name
    t = json.loads((out / "metrics.json").read_text())["timings_s"]
    assert 0.0 < t["figures_send_s"] < t["run_s"]


@pytest.mark.sumo
def test_a_run_with_workers_imports_no_heavy_library(tmp_path: Path) -> None:
    # The output workers import the study (python-control, scipy), matplotlib,
    # rerun-sdk and pyarrow; the run's own process computes the metrics only, and its
    # metrics.json has the verdict the files' worker computed.
    out = tmp_path / "r"
    code = textwrap.dedent(f"""
        import os, sys
        os.sched_getaffinity = lambda _pid: {{0, 1}}
        from scenarios.cli import main
        rc = main({[*SHORT, "--out", str(out), "-q"]!r})
        print(rc, sorted(m for m in ("scenarios.experiments.string_model", "control",
                                     "scipy", "matplotlib", "rerun", "pyarrow", "pandas")
                         if m in sys.modules))
    """)
    env = {**os.environ, "HEV_ACC_OUTPUT_WORKER": "1"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, cwd=Path(writer.__file__).resolve().parents[2])
    assert res.stdout.split() == ["0", "[]"], res.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["string_stability"]["verdict"] and "pairs" in m["string_stability"]
    assert m["timings_s"]["string_stability_s"] > 0.0
    assert (out / "string_amplification.png").stat().st_size > 0


@pytest.mark.sumo
def test_the_verdict_is_the_runs_own_while_the_files_worker_imports(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The verdict's worker still importing when the loop ends (a busy machine): the
    # run closes it and computes the verdict itself, the same as the worker would.
    d = _fault_module(tmp_path, "hev_acc_slow_files", "time.sleep(30)")
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    monkeypatch.setenv("PYTHONPATH", str(d))
    monkeypatch.delenv("HEV_ACC_OUTPUT_WORKER", raising=False)
    monkeypatch.setattr(writer, "STUDY_PRELOAD", (*writer.STUDY_PRELOAD, "hev_acc_slow_files"))
    t0 = time.monotonic()
    code, err = _call(*SHORT, "--no-recording", "--out", str(tmp_path / "slow"))
    assert code == 0 and err == "", err
    assert time.monotonic() - t0 < 25.0  # the slow worker was not waited for
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "1")  # the worker's verdict: the same
    monkeypatch.setattr(writer, "STUDY_PRELOAD", writer.STUDY_PRELOAD[:-1])
    code, err = _call(*SHORT, "--no-recording", "--out", str(tmp_path / "fast"))
    assert code == 0 and err == "", err
    slow, fast = (json.loads((tmp_path / n / "metrics.json").read_text())
                  for n in ("slow", "fast"))
    assert "string_stability_wait_s" not in slow["timings_s"]
    assert "string_stability_wait_s" in fast["timings_s"]
    assert slow["string_stability"] == fast["string_stability"]
    assert slow["string_stability"]["verdict"]


@pytest.mark.sumo
def test_run_without_out_starts_no_worker(monkeypatch: pytest.MonkeyPatch) -> None:
    from scenarios import run

    def refuse(self: OutputWorker, *a: object, **kw: object) -> None:
        raise AssertionError("a run without out started an output worker")

    monkeypatch.setattr(OutputWorker, "__init__", refuse)
    res = run("highway", overrides={"ego.count": 2, "simulation.duration_s": 10.0})
    assert res.saved_to is None and len(res.timeseries) > 0


_FAULT = '''
import os, pathlib, time
import pyarrow.parquet as pq
{body}
'''


def _fault_module(tmp_path: Path, name: str, body: str) -> Path:
    d = tmp_path / "faults"
    d.mkdir(exist_ok=True)
    (d / f"{name}.py").write_text(_FAULT.format(body=textwrap.dedent(body)))
    return d


@pytest.mark.sumo
def test_disk_full_in_a_worker_is_one_line_exit_1(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    d = _fault_module(tmp_path, "hev_acc_fault_full", """
        def full(table, where, *a, **kw):
            raise OSError(28, os.strerror(28), str(where))
        pq.write_table = full
    """)
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    monkeypatch.setenv("PYTHONPATH", str(d))
    monkeypatch.setattr(writer, "FILES_PRELOAD", (*writer.FILES_PRELOAD, "hev_acc_fault_full"))
    out = tmp_path / "runs" / "full"
    code, err = _call(*SHORT, "--out", str(out))
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1, err
    assert lines[0].startswith("hev-acc: failed: ") and "no space left on device" in lines[0]
    assert not out.exists()
    assert not (tmp_path / "runs").exists()  # the parent it created is gone too


@pytest.mark.sumo
def test_a_failing_figure_in_a_worker_is_one_line_exit_1(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    d = _fault_module(tmp_path, "hev_acc_fault_figure", """
        import analysis.plots as plots
        def broken(*a, **kw):
            raise ValueError("no figure today")
        plots.write_run_figures = broken
    """)
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    monkeypatch.setenv("PYTHONPATH", str(d))
    monkeypatch.setattr(writer, "FIGURES_PRELOAD",
                        (*writer.FIGURES_PRELOAD, "hev_acc_fault_figure"))
    out = tmp_path / "fig"
    code, err = _call(*SHORT, "--out", str(out))
    assert code == 1 and err.strip().splitlines() == [
        "hev-acc: failed: output worker: ValueError: no figure today"], err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


_SLOW_FIGURES = """
    import analysis.plots as plots
    def slow(*a, **kw):
        mark = pathlib.Path(os.environ["HEV_ACC_TEST_MARK"])
        mark.write_text(str(os.getpid()))
        time.sleep(60)
    plots.write_run_figures = slow
"""


def _slow_run(tmp_path: Path) -> tuple[subprocess.Popen[bytes], int, Path]:
    """A CLI run whose figures' worker hangs; returns the run, the worker's pid, out."""
    d = _fault_module(tmp_path, "hev_acc_fault_slow", _SLOW_FIGURES)
    mark = tmp_path / "worker.pid"
    out = tmp_path / "slow"
    script = textwrap.dedent(f"""
        import sys
        from scenarios.outputs import writer
        from scenarios import cli
        writer.FIGURES_PRELOAD = (*writer.FIGURES_PRELOAD, "hev_acc_fault_slow")
        sys.exit(cli.main({[*SHORT, "--out", str(out)]!r}))
    """)
    env = {**os.environ, "PYTHONPATH": str(d), "HEV_ACC_TEST_MARK": str(mark),
           "HEV_ACC_OUTPUT_WORKER": "1"}
    proc = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, env=env,
                            start_new_session=True)
    end = time.monotonic() + 60.0
    while not mark.exists() or not mark.read_text():
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert time.monotonic() < end, "the figures' worker never started its job"
        time.sleep(0.05)
    return proc, int(mark.read_text()), out


@pytest.mark.sumo
@pytest.mark.parametrize("how", ["SIGTERM", "Ctrl-C"])
def test_a_signal_while_the_workers_write_leaves_nothing(tmp_path: Path, how: str) -> None:
    if not enabled():
        pytest.skip("one CPU: runs write their outputs in the process")
    proc, worker_pid, out = _slow_run(tmp_path)
    try:
        if how == "SIGTERM":
            proc.send_signal(signal.SIGTERM)
        else:  # a terminal's Ctrl-C: SIGINT to the whole process group
            os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(timeout=20.0)
        err = proc.stderr.read().decode() if proc.stderr else ""
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert code == (143 if how == "SIGTERM" else 130), err
    assert err.strip().splitlines() == [
        "hev-acc: terminated (SIGTERM)" if how == "SIGTERM" else "hev-acc: interrupted (SIGINT)"]
    assert _gone_within(worker_pid, 3.0)
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".slow")]  # no staging


@pytest.mark.sumo
def test_sigkill_of_the_run_takes_its_workers_along(tmp_path: Path) -> None:
    if not enabled():
        pytest.skip("one CPU: runs write their outputs in the process")
    proc, worker_pid, out = _slow_run(tmp_path)
    proc.kill()
    proc.wait()
    assert _gone_within(worker_pid, 3.0)
    assert not out.exists()  # the staging sibling never looks like a run


def test_tune_draws_the_same_figure_in_a_worker(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    from scenarios.experiments.tune import run_tune

    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "1")  # a worker whatever the load
    started = _count_workers(monkeypatch)
    a = run_tune(tmp_path / "w", seed=3, particles=6, iterations=8)
    assert len(started) == 1
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "0")
    b = run_tune(tmp_path / "p", seed=3, particles=6, iterations=8)
    assert (a["kp"], a["ki"], a["kd"], a["cost"]) == (b["kp"], b["ki"], b["kd"], b["cost"])
    png = [(d / "convergence.png").read_bytes() for d in (tmp_path / "w", tmp_path / "p")]
    assert png[0] == png[1] and png[0][:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.sumo
def test_arrow_table_and_array_metrics_equal_the_tidy_frames(tmp_path: Path) -> None:
    # The run writes its table and metrics from the arrays; the pandas tidy table and
    # the table's metrics are the independent construction they must equal.
    from scenarios.config import catalog
    from scenarios.cosim.loop import run_cosim
    from scenarios.outputs.array_outputs import timeseries_table

    sc = catalog.load(catalog.scenario_path("cut_in"),
                      {"ego.count": 3, "simulation.duration_s": 12.0})
    run = run_cosim(sc, tmp_path, progress=False)
    assert len(run.background["time_s"]) > 0  # background rows are part of the check
    assert np.isinf(run.signals["gap_m"]).any()  # and gaps without a leader in range
    table = timeseries_table(run)
    from_arrays = writer.run_metrics_of(run, None, string_stability=None)
    tidy = writer.tidy_frame(run)
    pd.testing.assert_frame_equal(table.to_pandas(), tidy)
    from_table = writer.run_metrics_of(run, tidy, string_stability=None)
    assert from_arrays.pop("provenance") == from_table.pop("provenance")
    assert from_arrays == from_table


def _children() -> set[int]:
    me = os.getpid()
    kids = set()
    for task in Path(f"/proc/{me}/task").iterdir():
        text = (task / "children").read_text().split()
        kids.update(int(k) for k in text)
    return kids


@pytest.mark.parametrize("argv", [["tune", "--bogus"], ["tune", "--help"], ["tune"]])
def test_tune_figure_worker_started_before_the_flags_is_closed_on_exit(
        argv: list[str], monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    # `hev-acc tune` starts its figure's worker before it parses the flags: a bad flag,
    # --help or a missing --out must not leave it behind.
    from scenarios import cli

    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "1")
    started = _count_workers(monkeypatch)
    before = _children()
    assert cli.main(argv) in (0, 2)
    capsys.readouterr()
    assert len(started) == 1
    assert _gone_within(started[0], 3.0)
    assert _children() <= before


def test_tune_command_draws_its_figure_in_the_early_worker(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from scenarios import cli

    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "1")
    started = _count_workers(monkeypatch)
    args = ["--seed", "3", "--particles", "6", "--iterations", "8", "-q"]
    assert cli.main(["tune", "--out", str(tmp_path / "w"), *args]) == 0
    assert len(started) == 1  # the early one, not a second
    monkeypatch.setenv("HEV_ACC_OUTPUT_WORKER", "0")
    assert cli.main(["tune", "--out", str(tmp_path / "p"), *args]) == 0
    assert len(started) == 1
    png = [(d / "convergence.png").read_bytes() for d in (tmp_path / "w", tmp_path / "p")]
    assert png[0] == png[1]
    assert json.loads((tmp_path / "w" / "gains.json").read_text())["kp"] == json.loads(
        (tmp_path / "p" / "gains.json").read_text())["kp"]


def test_a_job_larger_than_a_default_pipe_does_not_wait_for_a_busy_worker() -> None:
    from scenarios.outputs import worker

    payload = [f"vehicle_{i}" for i in range(30_000)]  # ~0.4 MB of pickle, no array
    assert len(__import__("pickle").dumps(payload)) > 4 * 65536
    with OutputWorker() as w:
        w.submit("echo", sleep_s=1.5)
        time.sleep(0.2)  # the child is in its job: it reads no input until it ends
        t0 = time.monotonic()
        w.submit("echo", names=payload)
        sent_s = time.monotonic() - t0
        assert w.result() == {"sleep_s": 1.5}
        assert w.result()["names"] == payload
    assert len(payload) * 10 < worker.PIPE_BYTES
    assert sent_s < 0.5  # not the ~1.3 s the busy child had left


@pytest.mark.sumo
def test_a_run_hands_its_buffers_over_without_copying_them(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from scenarios.cosim import shared_buffers
    from scenarios.outputs import worker

    if not shared_buffers.available():
        pytest.skip("no shared memory here")
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    sent: list[tuple[str, int, int]] = []  # job, its signals, those sent as region views
    share = worker._share

    def counting(obj: Any, shared: list[str]) -> tuple[bytes, bytes]:
        signals = obj[1].get("signals") or {}
        sent.append((obj[0], len(signals),
                     sum(shared_buffers.locate(memoryview(a).cast("B")) is not None
                         for a in signals.values())))
        return share(obj, shared)

    writeable: list[bool] = []
    metrics = writer._metrics

    def metrics_seeing(run: Any, *args: Any) -> Any:
        writeable.append(run.signals["speed_mps"].flags.writeable)
        return metrics(run, *args)

    monkeypatch.setattr(worker, "_share", counting)
    monkeypatch.setattr(writer, "_metrics", metrics_seeing)
    code, err = _call(*SHORT, "--out", str(tmp_path / "w"))
    assert code == 0 and err == "", err
    outputs = [s for s in sent if s[0] == "run_outputs"]
    assert len(outputs) == 2  # the figures' job at the loop's end, the files' job
    for _, n_signals, in_region in outputs:
        assert n_signals >= 4 and in_region == n_signals  # every one a view of the region
    assert writeable == [False]  # while the workers read them, the run does not write


@pytest.mark.sumo
def test_results_kept_in_a_list_hold_no_shared_memory(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    from scenarios import api
    from scenarios.cosim import shared_buffers

    if not shared_buffers.available():
        pytest.skip("no shared memory here")
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    started = _count_workers(monkeypatch)
    overrides = {"ego.count": 3, "simulation.duration_s": 5.0}
    kept = []
    fds = []
    for i in range(3):
        kept.append(api.run("highway", overrides=overrides, out=tmp_path / f"r{i}",
                            progress=False))
        fds.append(len(os.listdir("/proc/self/fd")))
    assert len(started) == 9  # the runs had their workers (and shared buffers)
    assert fds[2] == fds[0]  # no descriptor per result kept
    assert not shared_buffers._LIVE
    table = kept[0].timeseries  # the data is the result's own
    pd.testing.assert_frame_equal(table, pd.read_parquet(tmp_path / "r0" / "timeseries.parquet"))

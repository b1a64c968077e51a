"""Sweeps: the sweep file, run keys, crash isolation, and real sweeps on a Dask cluster.

The ``sumo`` tests start a real `distributed.LocalCluster` with two worker processes
and run short SUMO scenarios (15-30 s simulated, three egos, no background traffic).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from acc_ctrl.errors import ConfigError
from scenarios.cli import main as cli_main
from scenarios.experiments import sweep as sw

SHORT = """\
base = "highway"

[overrides]
"simulation.duration_s" = {duration}
"ego.count" = 3
"background.count" = 0
"background.vehicles_per_hour" = 0.0
"lead.profile.kind" = "brake"
"lead.profile.speed_mps" = 25.0
"lead.profile.start_s" = 3.0
"lead.profile.decel_mps2" = 2.0
"lead.profile.low_speed_mps" = 21.0
"lead.profile.hold_s" = 2.0
"output.plots" = false

[grid]
{grid}
"""


def write_sweep(tmp_path: Path, grid: str, duration: float = 15.0, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(SHORT.format(duration=duration, grid=grid))
    return p


def result_stamps(out: Path) -> dict[str, int]:
    return {p.parent.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*/result.json")}


# --------------------------------------------------------------------------- sweep file
@pytest.mark.parametrize(
    ("text", "field"),
    [
        ('base = "highway"\nrepeats = 3\n', "repeats"),
        ('base = "highway"\n[grid]\n"ego.time_gap_s" = []\n', "grid.ego.time_gap_s"),
        ('base = "highway"\n[grid]\n"ego.count" = 5\n', "grid.ego.count"),
        ('base = "highway"\n[grid.ego]\ntime_gap_s = [1.0]\n', "grid.ego"),
        ('[grid]\n"ego.count" = [1]\n', "base"),
        ('base = "no_such_scenario"\n', "base"),
        ('base = "highway"\nisolation = "thread"\n', "isolation"),
        ('base = "highway"\n[overrides]\n"ego.count" = 2\n[grid]\n"ego.count" = [1]\n',
         "grid.ego.count"),
    ],
)
def test_bad_sweep_file_names_the_key(tmp_path: Path, text: str, field: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        sw.load_sweep(p)
    assert e.value.field == field
    with pytest.raises(ConfigError):  # before any cluster is started
        sw.run_sweep(p, tmp_path / "out")
    assert cli_main(["sweep", str(p), "--out", str(tmp_path / "out")]) == 2


def test_bad_override_fails_the_sweep(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text('base = "highway"\n[overrides]\n"ego.no_such_field" = 1\n')
    with pytest.raises(ConfigError) as e:
        sw.expand_runs(sw.load_sweep(p))
    assert e.value.field == "overrides.ego.no_such_field"


def test_grid_product_keys_and_bad_combinations(tmp_path: Path) -> None:
    p = write_sweep(
        tmp_path,
        '"ego.controller" = ["pid", "smc"]\n"ego.time_gap_s" = [1.0, -1.0, 1]',
    )
    runs = sw.expand_runs(sw.load_sweep(p))
    # 1 and 1.0 resolve to the same scenario: run once
    assert len(runs) == 4
    assert [r.params["ego.controller"] for r in runs] == ["pid", "pid", "smc", "smc"]
    bad = [r for r in runs if r.error]
    assert len(bad) == 2 and all("ego.time_gap_s: -1.0" in r.error for r in bad)
    assert len({r.key for r in runs}) == 4
    # the key does not depend on where the scenario file lies, only on what it says
    good = runs[0]
    assert good.scenario is not None
    moved = {**good.scenario, "base_dir": "/somewhere/else"}
    assert sw.run_key(moved) == good.key
    changed = {**good.scenario, "simulation": {**good.scenario["simulation"], "seed": 7}}
    assert sw.run_key(changed) != good.key


def test_bundled_time_gap_sweep_is_small_and_valid() -> None:
    path = Path(sw.__file__).resolve().parents[1] / "sweeps" / "time_gap.toml"
    runs = sw.expand_runs(sw.load_sweep(path))
    assert 2 <= len(runs) <= 8
    assert all(r.error is None and r.scenario is not None for r in runs)
    assert {r.params["ego.controller"] for r in runs} == {"pid", "smc"}
    for r in runs:
        assert r.scenario is not None
        assert r.scenario["simulation"]["duration_s"] <= 120.0
        assert r.scenario["ego"]["count"] >= 4
        assert r.scenario["output"]["recording"] is False


# --------------------------------------------------------------------------- isolation
def _job(tmp_path: Path) -> dict[str, object]:
    return {"key": "k", "params": {"ego.time_gap_s": 1.0}, "scenario": {},
            "run_dir": str(tmp_path / "runs" / "k")}


def test_crashing_run_is_retried_once_then_failed(tmp_path: Path) -> None:
    suicide = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGKILL)"]
    rec = sw.execute_run(_job(tmp_path), command=suicide)
    assert rec["status"] == "failed" and rec["failure"] == "crash"
    assert rec["attempts"] == sw.MAX_ATTEMPTS == 2
    assert "SIGKILL" in rec["error"]
    assert sw.read_result(tmp_path / "runs" / "k") == rec
    assert not sw.is_finished(rec)  # a rerun of the sweep tries it again


def test_hanging_run_times_out(tmp_path: Path) -> None:
    sleeper = [sys.executable, "-c", "import time; time.sleep(30)"]
    t0 = time.perf_counter()
    rec = sw.execute_run(_job(tmp_path), timeout_s=0.5, command=sleeper)
    assert time.perf_counter() - t0 < 10.0
    assert rec["failure"] == "timeout" and rec["attempts"] == 2


# --------------------------------------------------------------------------- real sweeps
@pytest.mark.sumo
def test_sweep_runs_reruns_nothing_and_resumes(tmp_path: Path) -> None:
    p = write_sweep(tmp_path, '"ego.controller" = ["pid", "smc"]\n"ego.time_gap_s" = [1.2, 1.8]')
    out = tmp_path / "out"
    df = sw.run_sweep(p, out, workers=2, progress=False)
    assert len(df) == 4
    assert (df["status"] == "complete").all(), df[["status", "error"]]
    assert df["key"].is_unique
    assert set(zip(df["ego.controller"], df["ego.time_gap_s"], strict=True)) == {
        ("pid", 1.2), ("pid", 1.8), ("smc", 1.2), ("smc", 1.8)}
    for col in ("overall.min_gap_m", "overall.collisions", "string_stability.l2_gain_max",
                "string_stability.linf_gain_max", "string_stability.string_stable",
                "wall_time_s", "error"):
        assert col in df.columns
    assert (df["overall.collisions"] == 0).all()
    # ISO 15622 compliance of the worst ego, a column per value and per clause
    for col in (*(f"iso15622.{k}" for k in sw.ISO15622_COLUMNS),
                *(f"iso15622.pass.{c}" for c in ("accel", "decel", "jerk", "time_gap"))):
        assert col in df.columns, col
    assert df["iso15622.max_accel_mps2"].between(0.0, 2.0).all()
    assert df["iso15622.pass.time_gap"].all()  # 1.2 and 1.8 s >= 0.8 s
    # a 3-second braking pulse at the head: every string responds, with a finite gain
    assert df["string_stability.l2_gain_max"].between(0.2, 5.0).all()
    assert (df["simulated_s"] > 14.0).all()
    # each run's process reports its peak memory (a SUMO run: well above Python's own)
    assert df["peak_rss_mib"].between(100.0, 4096.0).all(), df["peak_rss_mib"]
    for key in df["key"]:
        assert (out / "runs" / key / "metrics.json").is_file()
        assert (out / "runs" / key / "timeseries.parquet").is_file()
    on_disk = pd.read_parquet(out / "summary.parquet")
    assert list(on_disk["key"]) == list(df["key"])
    assert (out / "gain_vs_time_gap.png").is_file()
    stamps = result_stamps(out)
    assert len(stamps) == 4

    # the same sweep again: every run is skipped, the summary is the same
    df2 = sw.run_sweep(p, out, workers=2, progress=False)
    assert result_stamps(out) == stamps
    assert len(df2) == 4 and df2["key"].is_unique
    pd.testing.assert_frame_equal(df2, df)

    # an interrupted sweep (one run never recorded): only that run is redone
    lost = df["key"].iloc[2]
    (out / "runs" / lost / "result.json").unlink()
    df3 = sw.run_sweep(p, out, workers=2, progress=False)
    after = result_stamps(out)
    assert {k for k in after if after[k] != stamps.get(k)} == {lost}
    assert len(df3) == 4 and (df3["status"] == "complete").all()
    assert list(df3["key"]) == list(df["key"])


@pytest.mark.sumo
def test_bad_combination_is_a_failed_row(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    p = write_sweep(tmp_path, '"ego.controller" = ["pid"]\n"ego.time_gap_s" = [1.0, -1.0]')
    out = tmp_path / "out"
    status = cli_main(["sweep", str(p), "--out", str(out), "--workers", "2", "--no-progress"])
    assert status == 1  # not every run is complete; the sweep itself ran to the end
    assert "1 complete, 0 incomplete, 1 failed" in capsys.readouterr().out
    df = pd.read_parquet(out / "summary.parquet")
    assert len(df) == 2
    ok = df[df["ego.time_gap_s"] == 1.0].iloc[0]
    bad = df[df["ego.time_gap_s"] == -1.0].iloc[0]
    assert ok["status"] == "complete" and pd.isna(ok["error"])
    assert bad["status"] == "failed" and bad["failure"] == "config"
    assert "ego.time_gap_s: -1.0" in bad["error"]
    # a bad combination is a finished result: the rerun does not try it again
    stamps = result_stamps(out)
    assert cli_main(["sweep", str(p), "--out", str(out), "--no-progress"]) == 1
    assert result_stamps(out) == stamps


def _parent_pid(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("PPid:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


@pytest.mark.sumo
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc")
def test_killed_worker_costs_only_its_run(tmp_path: Path) -> None:
    """SIGKILL a worker mid-run on an external scheduler: the sweep still completes."""
    from distributed import Client, LocalCluster

    p = write_sweep(tmp_path, '"ego.time_gap_s" = [1.2, 1.4, 1.6, 1.8]', duration=30.0)
    out = tmp_path / "out"
    killed: dict[str, int] = {}

    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                     dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        worker_pids = set(client.run(os.getpid).values())

        def kill_a_busy_worker() -> None:
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and not killed:
                for d in (out / "runs").glob(".*.tmp-*"):  # a run in progress
                    child = int(d.name.split(".tmp-")[1].split("-")[0])
                    worker = _parent_pid(child)
                    if worker in worker_pids:
                        os.kill(worker, signal.SIGKILL)
                        killed.update(worker=worker, child=child)
                        return
                time.sleep(0.02)

        killer = threading.Thread(target=kill_a_busy_worker, daemon=True)
        killer.start()
        df = sw.run_sweep(p, out, scheduler=cluster.scheduler_address, progress=False)
        killer.join()
        assert killed, "no run was seen in progress"
        assert killed["worker"] not in set(client.run(os.getpid).values())

    assert len(df) == 4 and df["key"].is_unique
    assert (df["status"] == "complete").all(), df[["status", "error"]]
    # the killed run's SUMO process died with its worker (no orphan writing outputs)
    assert _parent_pid(killed["child"]) is None
    assert not [q for q in (out / "runs").iterdir() if q.name.startswith(".")]
    stamps = result_stamps(out)
    df2 = sw.run_sweep(p, out, workers=2, progress=False)
    assert result_stamps(out) == stamps
    pd.testing.assert_frame_equal(df2, df)


@pytest.mark.sumo
def test_two_runs_in_a_row_in_one_worker_process(tmp_path: Path) -> None:
    """libsumo state is clean between consecutive runs in one process ("worker")."""
    p = write_sweep(tmp_path, '"ego.time_gap_s" = [1.2, 1.8]')
    out = tmp_path / "out"
    df = sw.run_sweep(p, out, workers=1, progress=False, isolation="worker")
    assert (df["status"] == "complete").all(), df[["status", "error"]]
    recs = [sw.read_result(out / "runs" / k) for k in df["key"]]
    assert len({r["pid"] for r in recs if r}) == 1  # the same worker process ran both
    # the second run is not a copy of the first: the larger gap is kept
    gaps = df.set_index("ego.time_gap_s")["overall.min_gap_m"]
    assert gaps[1.8] > gaps[1.2] + 5.0


# --------------------------------------------------------------------- mixed traffic
def test_bundled_penetration_sweep_spans_0_to_100_percent() -> None:
    path = Path(sw.__file__).resolve().parents[1] / "sweeps" / "penetration.toml"
    runs = sw.expand_runs(sw.load_sweep(path))
    assert all(r.error is None and r.scenario is not None for r in runs)
    rates = sorted({r.params["traffic.penetration"] for r in runs})
    assert rates[0] == 0.0 and rates[-1] == 1.0 and len(rates) >= 5
    for r in runs:
        assert r.scenario is not None
        sc = r.scenario
        assert sc["traffic"]["enabled"] is True and sc["output"]["recording"] is False
        assert "count" not in sc["ego"]  # the penetration sets it
    assert len({r.key for r in runs}) == len(runs)


SHORT_PENETRATION = """\
base = "mixed_traffic"

[overrides]
"traffic.vehicles" = 40
"lead.start_pos_m" = 8700.0
"traffic.detector_offset_m" = 200.0
"simulation.duration_s" = 40.0
"simulation.warmup_s" = 10.0
"output.plots" = false

[grid]
"traffic.penetration" = [0.0, 0.5]
"""


@pytest.mark.sumo
@pytest.mark.slow
def test_short_penetration_sweep_writes_its_table_and_figure(tmp_path: Path) -> None:
    p = tmp_path / "pen.toml"
    p.write_text(SHORT_PENETRATION)
    out = tmp_path / "out"
    df = sw.run_sweep(p, out, workers=2, progress=False)
    assert (df["status"] == "complete").all(), df[["status", "error"]]
    df = df.sort_values("traffic.penetration")
    assert df["traffic.egos"].tolist() == [0, 20]
    assert (df["traffic.collisions"] == 0).all()
    assert (df["traffic.throughput_veh_per_h"] > 0).all()
    assert df["traffic.mean_speed_mps"].between(5.0, 35.0).all()
    assert (df["traffic.speed_var_m2ps2"] >= 0).all()
    assert df["traffic.hev_fuel_l_per_vehicle_km"].isna().tolist() == [True, False]
    assert df["traffic.iso15622_compliant"].tolist()[1] is True
    assert (out / "throughput_vs_penetration.png").stat().st_size > 10_000
    table = pd.read_csv(out / "penetration.csv")
    assert table["penetration_pct"].tolist() == [0.0, 50.0]
    np.testing.assert_allclose(table["throughput_veh_per_h_median"],
                               df["traffic.throughput_veh_per_h"].to_numpy())
    assert table["collisions_total"].tolist() == [0, 0]

"""Determinism: the same scenario and seed give identical time series, in one process
and across sweeps on one or two Dask workers."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from scenarios.experiments import sweep as sw

pytestmark = pytest.mark.sumo

SWEEP = """\
base = "highway"

[overrides]
"simulation.duration_s" = 20.0
"ego.count" = 3
"background.count" = 6
"background.vehicles_per_hour" = 300.0
"output.plots" = false

[grid]
"ego.controller" = ["pid", "smc"]
"simulation.seed" = [0, 7]
"""


def test_one_and_two_workers_give_identical_timeseries(tmp_path: Path) -> None:
    path = tmp_path / "det.toml"
    path.write_text(SWEEP)
    one = sw.run_sweep(path, tmp_path / "w1", workers=1, progress=False)
    two = sw.run_sweep(path, tmp_path / "w2", workers=2, progress=False)
    assert set(one["status"]) == {"complete"} and set(two["status"]) == {"complete"}
    assert sorted(one["key"]) == sorted(two["key"])  # same resolved configs, same keys
    frames = {}
    for key in one["key"]:
        a = pd.read_parquet(tmp_path / "w1" / "runs" / key / "timeseries.parquet")
        b = pd.read_parquet(tmp_path / "w2" / "runs" / key / "timeseries.parquet")
        pd.testing.assert_frame_equal(a, b)  # bit-identical, background traffic included
        frames[key] = a
    # ... and the seed matters: background traffic differs between seeds.
    by = one.set_index("key")
    pid0 = by[(by["ego.controller"] == "pid") & (by["simulation.seed"] == 0)].index[0]
    pid7 = by[(by["ego.controller"] == "pid") & (by["simulation.seed"] == 7)].index[0]
    bg0 = frames[pid0][frames[pid0]["role"] == "background"]
    bg7 = frames[pid7][frames[pid7]["role"] == "background"]
    assert not bg0[["x_m", "speed_mps"]].reset_index(drop=True).equals(
        bg7[["x_m", "speed_mps"]].reset_index(drop=True)
    )

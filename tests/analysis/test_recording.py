"""Write a Rerun recording from a synthetic run and read it back with Rerun's reader."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from acc_ctrl.errors import ConfigError
from analysis.recording import (
    read_recording_summary,
    read_scalar_series,
    rerun_cli,
    verify_recording,
    write_recording,
)

N_STEPS = 500
DT_S = 0.1


def _tidy() -> pd.DataFrame:
    t = np.arange(N_STEPS) * DT_S
    frames = []
    cars = [("lead", "lead"), ("ego_1", "ego"), ("ego_2", "ego"), ("bg_0", "background")]
    for k, (vid, role) in enumerate(cars):
        x = 200.0 - 30.0 * k + 20.0 * t
        leader = k > 0
        frames.append(pd.DataFrame({
            "time_s": t, "vehicle": vid, "role": role,
            "x_m": x, "y_m": 0.0, "z_m": 0.01 * x,
            "speed_mps": 20.0 + k + np.sin(t),
            "desired_speed_mps": 22.0,
            "gap_m": 25.0 + np.cos(t) if leader else np.nan,
            "desired_gap_m": 30.0 if leader else np.nan,
            "accel_mps2": np.cos(t),
            "control_u": 0.1 * t if role == "ego" else np.nan,
            "s1_mps": np.sin(t) if role == "ego" else np.nan,
            "s2_n": np.nan,
            "grade_pct": 1.0,
            "soc": 0.6,
        }))
    return pd.concat(frames, ignore_index=True)


@pytest.fixture(scope="module")
def rrd(tmp_path_factory) -> tuple[Path, pd.DataFrame]:
    tidy = _tidy()
    road = np.column_stack([np.linspace(0, 2000, 101), np.zeros(101), np.linspace(0, 20, 101)])
    path = tmp_path_factory.mktemp("rec") / "recording.rrd"
    out = write_recording(path, tidy, road, recording_name="synthetic")
    return out, tidy


def test_file_complete_and_no_temp_left(rrd) -> None:
    path, _ = rrd
    assert path.is_file() and path.stat().st_size > 0
    assert [p.name for p in path.parent.iterdir()] == ["recording.rrd"]
    verify_recording(path)  # rerun rrd verify exits 0
    proc = subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True)
    assert proc.returncode == 0


def test_entity_paths_and_rows(rrd) -> None:
    path, _ = rrd
    s = read_recording_summary(path)
    ents = s["entities"]
    assert s["application_id"] == "hev-acc"
    ego = "vehicles/ego/"  # one entity per signal, one instance per ego
    for sig in ("speed", "desired_speed", "gap", "desired_gap", "accel", "control", "smc/s1",
                "grade", "soc"):
        assert ents[ego + sig]["rows"] == N_STEPS, sig
        assert ents[ego + sig]["timelines"] == ["sim_time"]
        assert "SeriesLines:names" in ents[ego + sig]["components"]
    assert ego + "smc/s2" not in ents  # all NaN: not written
    lead = "vehicles/lead/"
    assert lead + "speed" in ents and lead + "gap" not in ents and lead + "control" not in ents
    # background: positions only (speeds stay in the tidy table)
    assert not [e for e in ents if e.startswith("vehicles/background")]
    for role in ("lead", "ego", "background"):
        assert ents[f"world/vehicles/{role}"]["rows"] == N_STEPS
        assert "Points3D:positions" in ents[f"world/vehicles/{role}"]["components"]
    road = ents["world/road"]
    assert road["static"] and road["rows"] == 0 and road["static_rows"] == 1
    assert "LineStrips3D:strips" in road["components"]
    assert s["time_range_s"] == pytest.approx((0.0, (N_STEPS - 1) * DT_S))
    assert s["has_blueprint"] and s["blueprint_entities"] > 3


def test_series_values_round_trip(rrd) -> None:
    path, tidy = rrd
    t, v = read_scalar_series(path, "vehicles/ego/speed")
    assert t.size == N_STEPS and v.shape == (N_STEPS, 2)
    assert t[[0, -1]] == pytest.approx([0.0, (N_STEPS - 1) * DT_S], abs=1e-9)
    for col, vid in enumerate(("ego_1", "ego_2")):  # instances in string order
        ref = tidy[tidy["vehicle"] == vid]
        np.testing.assert_allclose(v[:, col], ref["speed_mps"].to_numpy(), rtol=1e-12)
    _, gap = read_scalar_series(path, "/vehicles/ego/gap")
    ref = tidy[tidy["vehicle"] == "ego_1"]
    assert gap[:, 0] == pytest.approx(ref["gap_m"].to_numpy())
    _, lead = read_scalar_series(path, "vehicles/lead/speed")
    assert lead.shape == (N_STEPS,)


def test_vehicles_entering_and_leaving(tmp_path) -> None:
    tidy = _tidy()
    # background car present for the first 100 steps only, no road
    tidy = tidy[~((tidy["vehicle"] == "bg_0") & (tidy["time_s"] >= 100 * DT_S - 1e-9))]
    out = write_recording(tmp_path / "r.rrd", tidy, None)
    ents = read_recording_summary(out)["entities"]
    assert ents["world/vehicles/background"]["rows"] == 100
    assert "world/road" not in ents


def test_rejects_bad_tidy(tmp_path) -> None:
    tidy = _tidy()
    with pytest.raises(ConfigError, match="role"):
        write_recording(tmp_path / "x.rrd", tidy.assign(role="car"), None)
    with pytest.raises(ConfigError, match="road_xyz"):
        write_recording(tmp_path / "x.rrd", tidy, np.zeros((4, 2)))
    assert not list(tmp_path.iterdir())  # no partial or temp file left behind

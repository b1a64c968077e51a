"""ISO 15622 envelope in SUMO: a lead that steps 15 -> 30 -> 20 m/s as hard as SUMO lets
it (2.6 m/s^2 up, 4.5 m/s^2 down) on the hilly road; one SMC ego behind it complies by
default, realised motion and all; the same run without the envelope, or at a 0.5 s time
gap, runs to the end and is reported non-compliant (not refused).  60 s simulated,
no background: about a second of wall time a run.  (The bundled scenarios' compliance
is measured in the README.)"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.iso15622 import jerk_1s_mps3
from scenarios import cli, run

pytestmark = pytest.mark.sumo


STEPS = {
    "lead.profile.kind": "steps", "lead.profile.speed_mps": 15.0,
    "lead.profile.times_s": [10.0, 35.0], "lead.profile.speeds_mps": [30.0, 20.0],
    "lead.profile.filter_time_s": 0.5, "simulation.duration_s": 60.0,
    "background.count": 0, "background.vehicles_per_hour": 0.0, "output.plots": False,
}


def _run(**extra: object):  # noqa: ANN202 - a Result
    return run("highway", overrides={**STEPS, **extra}, recording=False)


@pytest.fixture(scope="module")
def default_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("iso") / "steps"
    res = run("highway", overrides=STEPS, out=out, recording=False)
    return out, res.metrics


def test_default_highway_complies_in_its_realised_motion(default_run: tuple[Path, dict]) -> None:
    out, metrics = default_run
    iso = metrics["per_ego"]["ego0"]["iso15622"]
    assert iso["compliant"] and all(iso["pass"].values())
    assert metrics["overall"]["iso15622"]["compliant"]
    # the block is what the realised acceleration in the table says
    df = pd.read_parquet(out / "timeseries.parquet").query("vehicle == 'ego0'")
    a = df["accel_mps2"].to_numpy()
    assert iso["max_accel_mps2"] == pytest.approx(np.nanmax(a)) and np.nanmax(a) < 2.0
    j1 = jerk_1s_mps3(df["time_s"].to_numpy(), a[:, None])[:, 0]
    assert iso["max_jerk_1s_mps3"] == pytest.approx(np.nanmax(np.abs(j1)))
    assert iso["min_steady_time_gap_s"] > 1.5  # h = 1.5 s plus the standstill gap over v
    # the summary table says so
    assert "ISO 15622: compliant" in cli.summary_table(json.loads(
        (out / "metrics.json").read_text()))


def test_without_the_envelope_the_run_is_reported_not_compliant() -> None:
    res = _run(**{"ego.iso15622.enabled": False})
    iso = res.metrics["per_ego"]["ego0"]["iso15622"]
    assert res.complete and not iso["compliant"]
    assert not iso["pass"]["accel"] and not iso["pass"]["jerk"] and not iso["pass"]["decel"]
    assert iso["max_accel_mps2"] > 2.2
    assert "NOT compliant (accel, decel, jerk)" in cli.summary_table(res.metrics)


def test_a_short_time_gap_is_run_and_reported_not_compliant() -> None:
    res = _run(**{"ego.time_gap_s": 0.5})
    iso = res.metrics["per_ego"]["ego0"]["iso15622"]
    assert res.complete
    assert iso["pass"] == {"accel": True, "decel": True, "jerk": True, "time_gap": False}
    assert iso["min_steady_time_gap_s"] < 0.8 and iso["time_gap_setting_s"] == 0.5


def test_platoon_brake_behind_the_radar_complies_because_the_demand_waits(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The bundled ``platoon_brake`` (8 SMC egos, the default radar) complies, and the
    shaper's tube is what keeps it inside: after the brake the cars lag their demand
    (the actuator's lag and delay), and without the tube the SMC's ``k1 s1`` catch-up
    on that speed error carried the recovery to 2.40 m/s^2 and the braking to 1.04 of
    its limit.  The braking keeps its smallest gap.  First 60 s (the brake at 20 s and
    the recovery), no background: a few seconds of wall time a run."""
    from scenarios.cosim import control

    short = {"simulation.duration_s": 60.0, "background.count": 0,
             "background.vehicles_per_hour": 0.0, "output.plots": False}
    res = run("platoon_brake", overrides=short, recording=False)
    assert res.scenario.ego.sensor.kind == "radar"
    monkeypatch.setattr(control, "catch_up_gain_per_s", lambda sc: None)
    old = run("platoon_brake", overrides=short, recording=False)
    iso, iso_old = res.metrics["overall"]["iso15622"], old.metrics["overall"]["iso15622"]
    assert iso["compliant"] and all(iso["pass"].values()) and iso["max_accel_mps2"] < 1.9
    assert not iso_old["pass"]["accel"] and iso_old["max_accel_mps2"] > 2.2
    assert iso["max_decel_ratio"] < 0.95 < iso_old["max_decel_ratio"]
    assert res.metrics["overall"]["collisions"] == 0
    assert res.metrics["overall"]["min_gap_m"] >= old.metrics["overall"]["min_gap_m"] - 0.1


def test_a_long_string_behind_the_radar_keeps_its_gaps_with_the_envelope() -> None:
    """50 PID egos at h = 2.0 s (string stable behind the radar: 1.67 s) on the
    bundled ``highway`` with the envelope on, 300 s: no collision, and the smallest gap
    stays near the desired one.  A shaper that binds on the radar's noise lags every
    ego's demand and a string amplifies the lag: the previous shaper had 5 collision
    steps here (smallest gap -32.5 m; 137 with 100 egos over 400 s)."""
    res = run("highway", overrides={
        "ego.controller": "pid", "ego.count": 50, "ego.time_gap_s": 2.0,
        "simulation.duration_s": 300.0, "output.plots": False}, recording=False)
    m = res.metrics
    assert m["complete"], m["error"]
    assert m["overall"]["collisions"] == 0 and not m["collision_events"]
    assert m["overall"]["min_gap_m"] > 35.0
    assert m["overall"]["iso15622"]["compliant"] is True

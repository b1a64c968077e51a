"""Real SUMO co-simulation runs, short: physics and safety outcomes, not smoke."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from acc_ctrl.params import PAPER_VEHICLE
from acc_ctrl.plant import resistive_force_n
from scenarios.config.schema import apply_overrides, bundled_scenario_path, load_scenario
from scenarios.cosim.loop import run_cosim
from scenarios.outputs.writer import run_to_dir, tidy_frame
from sumo_nets.road import RoadProfile, write_road_csv

pytestmark = pytest.mark.sumo


def scenario(name: str, **overrides: object):
    return apply_overrides(load_scenario(bundled_scenario_path(name)), dict(overrides))


def test_realised_speed_equals_plant_speed_every_step(tmp_path: Path) -> None:
    # Check SUMO's speed against the plant's at every step (not only once a second).
    sc = scenario(
        "highway", **{"simulation.duration_s": 40.0, "ego.count": 3, "ego.controller": "pid",
                      "output.background_every_s": 0.1}
    )
    run = run_cosim(sc, tmp_path, progress=False)
    assert run.complete, run.error
    assert run.speed_mismatch_mps < 1e-9
    speeds = run.signals["speed_mps"][:, 1:]
    assert np.ptp(speeds) > 0.5  # the egos really changed speed under the plant


def test_constant_grade_is_what_the_plant_sees(tmp_path: Path) -> None:
    road = RoadProfile.constant_grade(3000.0, 5.0, step_m=50.0, name="ramp5")
    csv = write_road_csv(road, tmp_path / "ramp5.csv")
    sc = scenario(
        "highway",
        **{"road.csv": str(csv), "simulation.duration_s": 30.0, "background.count": 0,
           "background.vehicles_per_hour": 0.0, "lead.profile.kind": "constant",
           "lead.profile.speed_mps": 20.0, "lead.start_pos_m": 200.0,
           # the ideal sensor: a steady force balance, without the radar's noise
           "ego.sensor.kind": "ideal"},
    )
    run = run_cosim(sc, tmp_path, progress=False)
    assert run.complete, run.error
    grade = run.signals["grade_pct"][:, 1]
    np.testing.assert_allclose(grade, 5.0, atol=1e-6)
    # In steady state the traction force balances drag + rolling + grade at 5 %.
    force = run.signals["traction_force_n"][-20:-1, 1]
    v = run.signals["speed_mps"][-20:-1, 1]
    expected = resistive_force_n(v, np.arctan(0.05), PAPER_VEHICLE)
    np.testing.assert_allclose(force, expected, rtol=2e-3)


@pytest.fixture(scope="module")
def set_speed_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    out = {}
    for ctrl in ("smc", "pid"):
        d = tmp_path_factory.mktemp(f"setspeed_{ctrl}")
        sc = scenario("set_speed_paper", **{"ego.controller": ctrl, "simulation.duration_s": 260.0})
        out[ctrl] = run_to_dir(sc, d / "run", progress=False, recording=False)
    return out


def test_smc_overshoots_under_one_percent_in_sumo(set_speed_runs: dict[str, dict]) -> None:
    m = set_speed_runs["smc"]
    assert m["complete"]
    ego = m["per_ego"]["ego0"]
    assert ego["time_in_gap_mode_frac"] == 0.0  # really no leader in radar range
    assert ego["overshoot_pct"] < 1.0


def test_pid_overshoots_more_than_smc(set_speed_runs: dict[str, dict]) -> None:
    smc = set_speed_runs["smc"]["per_ego"]["ego0"]["overshoot_pct"]
    pid = set_speed_runs["pid"]["per_ego"]["ego0"]["overshoot_pct"]
    assert pid > smc + 1.0


@pytest.mark.parametrize("controller", ["pid", "smc"])
def test_string_behind_sumo_lead_never_collides(tmp_path: Path, controller: str) -> None:
    sc = scenario(
        "highway", **{"simulation.duration_s": 150.0, "ego.count": 5, "ego.controller": controller}
    )
    m = run_to_dir(sc, tmp_path / "run", progress=False, recording=False)
    assert m["complete"], m["error"]
    assert m["overall"]["collisions"] == 0
    assert m["overall"]["min_gap_m"] > 10.0
    df = pd.read_parquet(tmp_path / "run" / "timeseries.parquet")
    assert set(df["role"].unique()) == {"lead", "ego", "background"}


def test_cut_in_is_survived_and_gap_restored(tmp_path: Path) -> None:
    sc = scenario("cut_in", **{"simulation.duration_s": 110.0})
    m = run_to_dir(sc, tmp_path / "run", progress=False, recording=False)
    assert m["complete"], m["error"]
    assert [e["event"] for e in m["events"]][:2] == ["cut_in_added", "cut_in_lane_change"]
    assert m["overall"]["collisions"] == 0
    df = pd.read_parquet(tmp_path / "run" / "timeseries.parquet")
    ego = df[df["vehicle"] == "ego0"].set_index("time_s")
    before = ego.loc[30.0:39.0, "gap_m"].mean()
    during = ego.loc[40.0:45.0, "gap_m"].min()
    assert during < 0.6 * before  # the cut-in really halved the gap
    assert during > 5.0
    tail = ego.loc[100.0:110.0]
    np.testing.assert_allclose(tail["gap_m"], tail["desired_gap_m"], atol=1.0)


@pytest.mark.parametrize("controller", ["sumo-acc", "sumo-cacc"])
def test_sumo_baselines_run_and_follow(tmp_path: Path, controller: str) -> None:
    sc = scenario(
        "highway", **{"simulation.duration_s": 120.0, "ego.count": 4, "ego.controller": controller}
    )
    m = run_to_dir(sc, tmp_path / "run", progress=False, recording=False)
    assert m["complete"], m["error"]
    assert m["overall"]["collisions"] == 0
    df = pd.read_parquet(tmp_path / "run" / "timeseries.parquet")
    last = df[(df["role"] == "ego") & (df["time_s"] == df["time_s"].max())]
    lead = df[(df["role"] == "lead") & (df["time_s"] == df["time_s"].max())]
    # SUMO's own models follow the lead: speeds within 1 m/s of it at the end.
    np.testing.assert_allclose(last["speed_mps"], lead["speed_mps"].iloc[0], atol=1.0)


def test_outputs_and_recording_hold_the_run(tmp_path: Path) -> None:
    from analysis.recording import read_recording_summary, read_scalar_series

    sc = scenario("highway", **{"simulation.duration_s": 20.0, "ego.count": 2})
    out = tmp_path / "run"
    m = run_to_dir(sc, out, progress=False)
    names = {p.name for p in out.iterdir()}
    assert {"timeseries.parquet", "metrics.json", "recording.rrd", "scenario.toml",
            "speed_gap.png"} <= names
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp dir left
    df = pd.read_parquet(out / "timeseries.parquet")
    for col in ("time_s", "vehicle", "role", "x_m", "y_m", "z_m", "speed_mps", "accel_mps2",
                "gap_m", "desired_gap_m", "desired_speed_mps", "grade_pct", "control_u",
                "traction_force_n", "s1_mps", "s2_n", "step"):
        assert col in df.columns
    # The resolved scenario reloads to the same configuration.
    again = load_scenario(out / "scenario.toml")
    from scenarios.config.resolve import resolved

    assert resolved(again).to_dict() | {"base_dir": ""} == resolved(sc).to_dict() | {
        "base_dir": ""}
    written = json.loads((out / "metrics.json").read_text())
    assert written["complete"] == m["complete"]
    # Every stage's wall time, as written: disjoint stages add up to at most the run
    # (SUMO's steps are part of the loop; the run holds them all; the outputs, written
    # here in the process (no output workers for run_to_dir), are the output stage's).
    t = written["timings_s"]
    outputs = ("string_stability_s", "recording_s", "metrics_s", "parquet_s", "figures_s")
    stages = ("setup_s", "sumo_import_s", "sumo_start_s", "insertion_s", "loop_s",
              "sumo_close_s", "finish_s", *outputs)
    assert set(t) == {*stages, "sumo_step_s", "outputs_s", "run_s"}
    assert all(t[k] > 0.0 for k in t)
    assert t["sumo_step_s"] < t["loop_s"] and sum(t[k] for k in stages) <= t["run_s"]
    assert sum(t[k] for k in outputs) <= t["outputs_s"] <= t["run_s"]
    assert t["loop_s"] == written["loop_time_s"] and t["recording_s"] >= m["recording_time_s"]
    summary = read_recording_summary(out / "recording.rrd")
    ents = summary["entities"]
    n_steps = int(round(20.0 / 0.1)) + 1
    assert ents["vehicles/ego/speed"]["rows"] == n_steps
    assert "vehicles/ego/smc/s2" in ents
    assert ents["world/road"]["static_rows"] >= 1
    assert summary["has_blueprint"]
    t, v = read_scalar_series(out / "recording.rrd", "vehicles/ego/speed")
    for col, vid in enumerate(("ego0", "ego1")):
        ego = df[df["vehicle"] == vid]
        np.testing.assert_allclose(v[:, col], ego["speed_mps"].to_numpy(), rtol=1e-12)


def test_same_seed_same_numbers(tmp_path: Path) -> None:
    sc = scenario("highway", **{"simulation.duration_s": 30.0, "ego.count": 2})
    a = tidy_frame(run_cosim(sc, tmp_path, progress=False))
    b = tidy_frame(run_cosim(sc, tmp_path, progress=False))
    pd.testing.assert_frame_equal(a, b)


def test_traci_gives_the_same_run_as_libsumo(tmp_path: Path) -> None:
    # --gui runs over traci: the loop must behave the same over the socket.
    sc = scenario("cut_in", **{"simulation.duration_s": 50.0, "background.count": 4})
    a = tidy_frame(run_cosim(sc, tmp_path, progress=False))
    b = tidy_frame(run_cosim(sc, tmp_path, progress=False, use_traci=True))
    pd.testing.assert_frame_equal(a, b)


def _nearest_ahead(conn, vid: str) -> tuple[str, float] | None:
    """The nearest vehicle ahead of ``vid`` in its lane, and the bumper-to-bumper gap,
    from SUMO's positions and lengths alone (no getLeader)."""
    v = conn.vehicle
    lane, pos = v.getLaneID(vid), v.getLanePosition(vid)
    best = None
    for other in v.getIDList():
        if other == vid or v.getLaneID(other) != lane:
            continue
        gap = v.getLanePosition(other) - v.getLength(other) - pos
        if v.getLanePosition(other) > pos and (best is None or gap < best[1]):
            best = (other, gap)
    return best


def test_gaps_and_leaders_match_sumo_geometry(tmp_path: Path) -> None:
    """Every recorded gap equals SUMO's own geometry (positions and lengths of the cars in
    the lane), and every leader's speed and acceleration -- the cut-in car's included, a
    leader from outside the string -- equal SUMO's getSpeed / getAcceleration.  The ideal
    sensor: the truth it passes on (with the radar the recorded gap is still SUMO's, the
    leader values are the radar's estimates: `tests/scenarios/test_pipeline.py`)."""
    sc = scenario("cut_in", **{"simulation.duration_s": 60.0, "background.count": 4,
                               "ego.sensor.kind": "ideal"})
    seen: dict[int, dict[str, tuple[str, float, float, float]]] = {}

    def geometry(k: int, conn) -> None:  # SUMO at t_(k+1): row k + 1
        row = {}
        for vid in ("ego0", "ego1", "ego2"):
            ahead = _nearest_ahead(conn, vid)
            if ahead is not None and ahead[1] <= sc.ego.radar_range_m:
                row[vid] = (ahead[0], ahead[1], conn.vehicle.getSpeed(ahead[0]),
                            conn.vehicle.getAcceleration(ahead[0]))
        seen[k + 1] = row

    run = run_cosim(sc, tmp_path, progress=False, step_hook=geometry)
    assert run.complete, run.error
    sig = run.signals
    foreign_rows = 0
    for r, row in seen.items():
        if r >= run.time_s.size:
            continue
        for j, vid in enumerate(("ego0", "ego1", "ego2"), start=1):
            if vid not in row:
                assert np.isinf(sig["gap_m"][r, j]), (r, vid)
                continue
            leader, gap, v_l, a_l = row[vid]
            assert sig["gap_m"][r, j] == pytest.approx(gap, abs=1e-6), (r, vid, leader)
            assert sig["leader_speed_mps"][r, j] == pytest.approx(v_l, abs=1e-9)
            if r + 1 < run.time_s.size:  # the last row has no control: no law input
                assert sig["leader_accel_mps2"][r, j] == pytest.approx(a_l, abs=1e-9)
            if leader == "cutter" and abs(a_l) > 0.05:
                foreign_rows += 1
    assert foreign_rows > 10, "the cut-in car led ego0 while it accelerated or braked"


def test_warmup_is_simulated_but_not_recorded(tmp_path: Path) -> None:
    base = {"simulation.duration_s": 30.0, "ego.count": 2, "ego.controller": "pid"}
    full = run_cosim(scenario("highway", **base), tmp_path, progress=False)
    warm = run_cosim(scenario("highway", **base, **{"simulation.warmup_s": 10.0}), tmp_path,
                     progress=False)
    assert full.complete and warm.complete
    k0 = 100  # 10 s of 0.1 s steps
    assert warm.time_s[0] == pytest.approx(10.0) and warm.time_s.size == full.time_s.size - k0
    for name, arr in warm.signals.items():
        if name == "soc":  # the energy is counted from the end of the warm-up
            continue
        np.testing.assert_array_equal(arr, full.signals[name][k0:], err_msg=name)
    assert min(warm.background["time_s"]) >= 10.0
    assert warm.energy["distance_km"].sum() < full.energy["distance_km"].sum()


def test_a_leader_leaves_the_radar_beam_on_a_tight_curve(tmp_path: Path) -> None:
    """A 200 m circle, lead at 15 m/s, one ego at h = 7 s (desired gap 110 m).  The LRR3's
    +-15 degree beam reaches an arc of 2 R (15 deg) = 104.7 m ahead: behind the radar the
    ego loses its leader whenever the gap opens past that (speed mode, as beyond the
    range), closes in until the leader is back in the beam, and so hovers near it
    (measured: gap 100.7-110 m, gap mode 67 % of the steps); with the ideal sensor it
    follows at 110 m throughout."""
    r = 200.0
    phi = np.arange(0.0, 1.5 * np.pi, 5.0 / r)
    road = RoadProfile.from_points(r * np.sin(phi), r * (1 - np.cos(phi)),
                                   np.full(phi.size, 10.0), name="circle200")
    csv = write_road_csv(road, tmp_path / "circle200.csv")
    out = {}
    for kind in ("radar", "ideal"):
        sc = scenario("highway", **{
            "road.csv": str(csv), "simulation.duration_s": 30.0, "background.count": 0,
            "background.vehicles_per_hour": 0.0, "lead.profile.kind": "constant",
            "lead.profile.speed_mps": 15.0, "ego.time_gap_s": 7.0, "ego.sensor.kind": kind,
            "road.speed_limit_mps": 20.0, "ego.set_speed_mps": 20.0})
        (tmp_path / kind).mkdir()
        run = run_cosim(sc, tmp_path / kind, progress=False)
        assert run.complete, run.error
        assert not run.collisions
        out[kind] = (run.signals["gap_m"][:-1, 1], run.signals["gap_mode"][:-1, 1])
    gap, mode = out["radar"]
    assert np.isfinite(gap).all() and gap.max() < sc.ego.radar_range_m  # in range throughout
    assert 0.1 < 1.0 - np.mean(mode) < 0.6  # ... but out of the beam part of the time
    assert 2 * r * np.radians(15.0) - 5.0 < gap[mode == 0].min()
    np.testing.assert_array_equal(out["ideal"][1], 1.0)
    np.testing.assert_allclose(out["ideal"][0], 110.0, atol=1e-3)


def test_what_the_loop_hands_on_is_what_the_run_keeps(tmp_path: Path) -> None:
    # The figures start from on_loop_end's view, before the run's finish: every signal
    # in it must already be the run's final one (finish writes only FINISHED_SIGNALS),
    # over the same rows (a warm-up shifts them).
    from scenarios.cosim.recorder import FINISHED_SIGNALS

    sc = scenario("highway", **{"simulation.duration_s": 30.0, "ego.count": 2,
                                "ego.controller": "pid", "simulation.warmup_s": 5.0})
    seen: dict[str, object] = {}

    def at_loop_end(view) -> None:
        seen.update(time_s=view.time_s.copy(), steps=view.steps.copy(), ids=list(view.vehicle_ids),
                    events=list(view.events),
                    signals={k: v.copy() for k, v in view.signals.items()})

    run = run_cosim(sc, tmp_path, progress=False, on_loop_end=at_loop_end)
    assert run.complete
    np.testing.assert_array_equal(seen["time_s"], run.time_s)
    np.testing.assert_array_equal(seen["steps"], run.steps)
    assert seen["ids"] == run.vehicle_ids and seen["events"] == run.events
    signals = seen["signals"]
    assert set(signals) == set(run.signals) - set(FINISHED_SIGNALS)
    for name, arr in signals.items():
        np.testing.assert_array_equal(arr, run.signals[name], err_msg=name)
    assert np.isfinite(run.signals["x_m"]).all()  # what finish adds: not in the view

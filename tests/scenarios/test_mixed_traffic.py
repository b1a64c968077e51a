"""Mixed traffic (``[traffic]``): the population, SUMO's detectors and a real run."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scenarios.config.schema import (
    apply_overrides,
    bundled_scenario_path,
    load_scenario,
    scenario_from_dict,
)
from scenarios.cosim import traffic
from scenarios.cosim.sensor import LANE_END_DECEL_MPS2, apply_lane_ends, stop_room_m
from scenarios.cosim.state import StringState
from scenarios.outputs.writer import run_to_dir


def mixed(**overrides: object):
    return apply_overrides(load_scenario(bundled_scenario_path("mixed_traffic")), overrides)


#: A small mixed run of a few seconds: 60 cars, half of them egos, the lead 300 m
#: before the 3-to-2 drop, the loops 200 m after it, 60 s.
SMALL = {"traffic.vehicles": 60, "traffic.penetration": 0.5, "lead.start_pos_m": 8700.0,
         "traffic.detector_offset_m": 200.0, "simulation.duration_s": 60.0,
         "simulation.warmup_s": 0.0, "output.plots": False}


# ------------------------------------------------------------------------ the file
def test_strings_keep_their_files_and_mixed_traffic_round_trips() -> None:
    highway = load_scenario(bundled_scenario_path("highway"))
    assert "traffic" not in highway.to_dict()  # every string scenario keeps its hash
    sc = mixed()
    d = sc.to_dict()
    assert d["traffic"]["enabled"] is True and "count" not in d["ego"]
    again = scenario_from_dict(d, base_dir=sc.base_dir)
    assert again == sc and again.ego.count == 120


def test_penetration_sets_the_number_of_egos() -> None:
    for share, n in ((0.0, 0), (0.25, 100), (0.3, 120), (1.0, 400)):
        assert mixed(**{"traffic.penetration": share}).ego.count == n
    assert mixed(**{"traffic.vehicles": 7, "traffic.penetration": 0.5}).ego.count == 4


# ------------------------------------------------------------------ the population
def test_population_carries_the_demand_over_the_lanes() -> None:
    sc = mixed()
    v0 = 30.0
    pos, lane = traffic.population(sc, v0)
    assert pos.size == 400 and set(lane.tolist()) == {0, 1, 2}
    for k in range(3):  # each lane: the spacing that carries a third of the demand
        p = np.sort(pos[lane == k])[::-1]
        spacing = -np.diff(p)
        np.testing.assert_allclose(spacing, 3 * v0 / (6000.0 / 3600.0))
        assert 3600.0 * v0 / spacing.mean() == pytest.approx(6000.0 / 3)
    assert pos.max() < traffic.lead_start_m(sc) and np.all(np.diff(pos) < 0)


def test_egos_are_spread_evenly_front_to_back() -> None:
    sc = mixed()
    slots = traffic.ego_slots(sc)
    assert slots.size == 120 and np.all(np.diff(slots) > 0)
    assert set(np.diff(slots).tolist()) <= {3, 4}  # one in 3.33
    assert slots[0] == 1 and slots[-1] == 398
    assert traffic.ego_slots(mixed(**{"traffic.penetration": 1.0})).tolist() == list(range(400))
    assert traffic.ego_slots(mixed(**{"traffic.penetration": 0.0})).size == 0


def test_detectors_file_and_output(tmp_path: Path) -> None:
    sc = mixed()
    path = traffic.write_detectors(sc, tmp_path, ["road", "road.9000"], (0.0, 9004.0))
    loops = ET.parse(path).getroot().findall("inductionLoop")
    assert [(e.get("id"), e.get("lane")) for e in loops] == [
        ("throughput_0", "road.9000_0"), ("throughput_1", "road.9000_1")]
    assert {e.get("pos") for e in loops} == {"496.00"}  # 9500 m on the route
    assert {e.get("file") for e in loops} == {traffic.DETECTOR_OUTPUT}
    out = tmp_path / "det.xml"
    out.write_text(
        '<detector>\n'
        '<interval begin="0.00" end="10.00" id="throughput_0" nVehContrib="3" flow="1080"/>\n'
        '<interval begin="0.00" end="10.00" id="throughput_1" nVehContrib="4" flow="1440"/>\n'
        '<interval begin="10.00" end="20.00" id="throughput_0" nVehContrib="0" flow="0"/>\n'
        '<interval begin="10.00" end="20.00" id="throughput_1" nVehContrib="2" flow="720"/>\n'
        '</detector>\n')
    got = traffic.read_detectors(out)
    assert got["begin_s"] == [0.0, 10.0] and got["end_s"] == [10.0, 20.0]
    assert got["count"] == [7, 2]
    assert got["per_lane"] == {"throughput_0": [3, 0], "throughput_1": [4, 2]}
    assert traffic.read_detectors(tmp_path / "missing.xml")["count"] == []


# ------------------------------------------------------------ the lane's end ahead
def test_lane_end_is_a_gentle_stop_merged_with_the_leader() -> None:
    s = StringState(4)
    s.speed_mps[:] = 20.0
    s.gap_m[1:] = [30.0, 30.0, 30.0]
    s.has_leader[1:] = True
    s.leader_speed_mps[1:] = [20.0, 5.0, 20.0]
    s.leader_accel_mps2[1:] = [0.0, -3.0, 0.0]
    ends = np.array([100.0, 100.0, np.inf])
    apply_lane_ends(s, ends, standstill_m=5.0, time_gap_s=1.5)
    v_stop = np.sqrt(2.0 * LANE_END_DECEL_MPS2 * 95.0)  # a stop 5 m before the end
    # ego 1: the stop is stricter than its leader's speed; the nearer gap stays
    assert s.sensed_gap_m[1] == 30.0 and s.leader_speed_mps[1] == pytest.approx(v_stop)
    assert s.leader_accel_mps2[1] == -LANE_END_DECEL_MPS2
    # ego 2: its slow, braking leader is stricter than the stop
    assert (s.leader_speed_mps[2], s.leader_accel_mps2[2]) == (5.0, -3.0)
    # ego 3: no lane end ahead, nothing changes
    assert (s.sensed_gap_m[3], s.leader_speed_mps[3]) == (30.0, 20.0)
    # no leader: the virtual one at the desired gap, at the stop's speed
    s2 = StringState(2)
    s2.speed_mps[:] = 20.0
    apply_lane_ends(s2, np.array([3.0]), standstill_m=5.0, time_gap_s=1.5)
    assert s2.sensed_leader[1] and s2.sensed_gap_m[1] == 3.0  # the end, nearer than 35 m
    assert (s2.leader_speed_mps[1], s2.leader_accel_mps2[1]) == (0.0, 0.0)


def test_stop_room_is_the_lane_end_less_the_queue_ahead() -> None:
    at = np.array([8990.0, 8950.0, 8900.0, 8800.0])  # front to back
    room = np.array([7.5, 7.5, 9.5, 7.5])  # length plus SUMO's default minGap
    # the ego at 8900 m: the two cars ahead will stand in the last 15 m of the lane
    assert stop_room_m(9000.0, 8900.0, at, room) == pytest.approx(100.0 - 15.0)
    assert stop_room_m(9000.0, 8990.0, at, room) == pytest.approx(10.0)  # the front car
    assert stop_room_m(9000.0, 8700.0, at, room) == pytest.approx(300.0 - 32.0)


# ------------------------------------------------------------------ a real run
@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, pd.DataFrame, Path]:
    out = tmp_path_factory.mktemp("mixed") / "run"
    m = run_to_dir(mixed(**SMALL), out, progress=False, recording=False)
    return m, pd.read_parquet(out / "timeseries.parquet"), out


@pytest.mark.sumo
def test_mixed_run_completes_without_collisions(small_run: tuple[dict, pd.DataFrame, Path]
                                               ) -> None:
    m, df, out = small_run
    assert m["complete"], m["error"]
    assert m["overall"]["collisions"] == 0 and m["traffic"]["collisions"] == 0
    assert m["n_egos"] == 30 and m["traffic"]["egos"] == 30
    assert "string_stability" not in m  # spread egos are no string
    assert m["max_position_mismatch_m"] is None  # the positions are SUMO's own
    for f in (traffic.ADDITIONAL_FILE, traffic.DETECTOR_OUTPUT, traffic.LANE_CHANGE_OUTPUT):
        assert (out / f).is_file(), f
    assert traffic.ADDITIONAL_FILE in (out / "run.sumocfg").read_text()
    t = m["traffic"]
    assert t["egos"] == 30 and t["ego_lane_changes"] >= 1
    assert any(r.startswith("strategic") for r in t["ego_lane_change_reasons"])
    assert t["iso15622_compliant"] is not None
    assert 0.03 < t["hev_fuel_l_per_vehicle_km"] < 0.15  # 3-15 L/100 km
    assert json.loads((out / "metrics.json").read_text())["traffic"] == t


@pytest.mark.sumo
def test_route_positions_are_sumos_on_both_edges(small_run: tuple[dict, pd.DataFrame, Path]
                                                ) -> None:
    # The road is straight along x from x = 0: SUMO's own x of every car is its route
    # position, before and after the drop (and on the junction between).
    _, df, _ = small_run
    err = (df["x_m"] - df["pos_m"]).abs()
    assert err.max() < 0.05, df.loc[err.idxmax(), ["vehicle", "time_s", "x_m", "pos_m"]]
    assert (df["pos_m"] > 9100.0).any()  # cars on the edge after the drop


@pytest.mark.sumo
def test_detector_counts_the_cars_that_passed_it(small_run: tuple[dict, pd.DataFrame, Path]
                                                ) -> None:
    # SUMO's loops against the recorded trajectories: every car whose rear passed the
    # loop (front 4.5-5 m beyond it) by the last sample was counted, and none else.
    m, df, _ = small_run
    det = 9000.0 + SMALL["traffic.detector_offset_m"]  # type: ignore[operator]
    last = df.groupby("vehicle", observed=True)["pos_m"].max()
    passed = int((last > det + 5.5).sum())
    on_it = int(((last > det) & (last <= det + 5.5)).sum())
    total = m["traffic"]["detector_total_vehicles"]
    assert passed >= 10
    assert passed <= total <= passed + on_it


@pytest.mark.sumo
def test_egos_in_the_dropped_lane_get_past_the_drop(small_run: tuple[dict, pd.DataFrame, Path]
                                                   ) -> None:
    m, df, out = small_run
    changes = traffic.read_lane_changes(out / traffic.LANE_CHANGE_OUTPUT)
    left = {c["vehicle"] for c in changes if c["from"] == "road_2"}
    egos = df[df["role"] == "ego"]
    end = egos.groupby("vehicle", observed=True)["pos_m"].max()
    started = egos.groupby("vehicle", observed=True)["pos_m"].min()
    # every ego that is past the drop left lane 2 first, or never was on it
    assert (end > 9000.0).sum() >= 5
    routes = ET.parse(out / "routes.rou.xml").getroot()
    lane_of = {v.get("id"): v.get("departLane") for v in routes.iter("vehicle")}
    on_two = [v for v in end.index if lane_of[str(v)] == "2" and end[v] > 9000.0]
    assert on_two and set(on_two) <= left
    assert (started < 9000.0).all()


@pytest.mark.sumo
def test_same_seed_same_mixed_run(tmp_path: Path,
                                  small_run: tuple[dict, pd.DataFrame, Path]) -> None:
    m, df, _ = small_run
    m2 = run_to_dir(mixed(**SMALL), tmp_path / "again", progress=False, recording=False)
    df2 = pd.read_parquet(tmp_path / "again" / "timeseries.parquet")
    pd.testing.assert_frame_equal(df, df2)
    assert m2["traffic"] == m["traffic"]


@pytest.mark.sumo
def test_traci_gives_the_same_mixed_run(tmp_path: Path,
                                        small_run: tuple[dict, pd.DataFrame, Path]) -> None:
    # sumo-gui (--gui) talks traci: the same leaders, lane changes and numbers
    m, df, _ = small_run
    m2 = run_to_dir(mixed(**SMALL), tmp_path / "traci", progress=False, recording=False,
                    use_traci=True)
    assert m2["complete"], m2["error"]
    pd.testing.assert_frame_equal(df, pd.read_parquet(tmp_path / "traci" / "timeseries.parquet"))
    assert m2["traffic"] == m["traffic"]


@pytest.mark.sumo
def test_the_recording_draws_each_ego_in_the_lane_sumo_has_it_in(tmp_path: Path) -> None:
    # The 3-D scene's lanes come from where the egos departed and SUMO's lane-change
    # output; SUMO's own lane index of every ego after every step is the check.  The
    # road runs straight along +x: lane i's centre is at y = (i - (lanes - 1) / 2) w.
    import sys

    from scenarios.cosim.loop import run_cosim
    from scenarios.outputs.array_outputs import outputs_job, write_worker_outputs

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "analysis"))
    from test_recording import _entity, _origin

    sc = mixed(**{**SMALL, "simulation.duration_s": 40.0})
    egos = [f"ego{j}" for j in range(30)]
    seen: list[list[int]] = []

    def hook(k: int, conn: object) -> None:  # after SUMO's step k -> k + 1
        present = set(conn.vehicle.getIDList())  # type: ignore[attr-defined]
        seen.append([conn.vehicle.getLaneIndex(v) if v in present else -1  # type: ignore[attr-defined]
                     for v in egos])

    (tmp_path / "run").mkdir()
    run = run_cosim(sc, tmp_path / "run", progress=False, step_hook=hook)
    assert run.complete and run.collisions == []
    write_worker_outputs(**outputs_job(run, tmp_path / "run", None, recording=True))
    path = tmp_path / "run" / "recording.rrd"
    boxes = _entity(path, "world/vehicles/ego")
    assert boxes["static"]["Boxes3D:labels"] == egos  # every ego throughout
    y = np.array([r["Boxes3D:centers"] for r in boxes["rows"]])[..., 1] + _origin(path)[1]
    t_rec = np.round(np.asarray(boxes["time_s"]), 6)
    lanes = np.array(seen)  # row k: at time (k + 1) dt
    t_hook = np.round((np.arange(len(seen)) + 1) * sc.simulation.step_length_s, 6)
    rows = np.searchsorted(t_hook, t_rec)
    ok = (rows < len(t_hook)) & (t_hook[np.minimum(rows, len(t_hook) - 1)] == t_rec)
    lane = lanes[rows[ok]]
    assert (lane >= 0).all()
    w, n_lanes = sc.road.lane_width_m, sc.road.lanes
    np.testing.assert_allclose(y[ok], (lane - (n_lanes - 1) / 2) * w, atol=1e-3)
    assert len(set(lane.ravel().tolist())) >= 2  # the egos are in more than one lane
    changed = (np.diff(lanes, axis=0) != 0) & (lanes[1:] >= 0) & (lanes[:-1] >= 0)
    assert changed.any()  # and some change lane during the run

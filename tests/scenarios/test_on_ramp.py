"""On-ramp merges (``[road.on_ramp]``): the file, bad input, and a short real SUMO run
checked against SUMO's own lane indices and coordinates."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from acc_ctrl.errors import ConfigError
from analysis.manoeuvres import GAP_TOLERANCE_FRAC
from analysis.ramp import merge_events
from scenarios import cli
from scenarios.config.schema import (
    apply_overrides,
    bundled_scenario_path,
    load_scenario,
    scenario_from_dict,
)
from scenarios.cosim.loop import run_cosim
from scenarios.cosim.ramp import MERGE_EVENT, is_ramp_car, merge_allowed
from scenarios.outputs.writer import run_to_dir


def ramp(**overrides: object):
    return apply_overrides(load_scenario(bundled_scenario_path("on_ramp_merge")), overrides)


#: The bundled run cut to 75 s (its merges happen from 52 s on), no figures.
SHORT = {"simulation.duration_s": 75.0, "output.plots": False}


# ------------------------------------------------------------------------ the file
def test_other_scenarios_keep_their_files_and_the_ramp_round_trips() -> None:
    highway = load_scenario(bundled_scenario_path("highway"))
    assert "on_ramp" not in highway.to_dict()["road"]  # every other scenario keeps its hash
    sc = ramp()
    d = sc.to_dict()
    assert d["road"]["on_ramp"]["enabled"] is True
    assert scenario_from_dict(d, base_dir=sc.base_dir) == sc


@pytest.mark.parametrize(("overrides", "match"), [
    ({"road.on_ramp.flow_vehicles_per_hour": -5.0}, "road.on_ramp.flow_vehicles_per_hour: -5.0"),
    ({"road.on_ramp.accel_lane_m": 20.0}, "road.on_ramp.accel_lane_m: 20.0: too short"),
    ({"lead.lane": 1}, "lead.lane: 1: the on-ramp merges into lane 0"),
    ({"background.count": 5}, "background.count: 5: not with road.on_ramp"),
])
def test_bad_ramp_is_a_one_line_config_error(overrides: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        ramp(**overrides)
    assert "\n" not in str(info.value)


def test_ramp_beyond_the_road_exits_2_naming_the_field(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = ramp(**{"road.on_ramp.at_m": 19900.0})
    f = tmp_path / "far.toml"
    import tomli_w

    f.write_text(tomli_w.dumps(sc.to_dict()))
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "flat_20km.csv").write_text(
        (bundled_scenario_path("on_ramp_merge").parent / "data" / "flat_20km.csv").read_text())
    assert cli.main(["run", str(f), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "road.on_ramp.at_m: 19900.0" in err[0] and "20000 m road" in err[0]


# ------------------------------------------------------------------ a real SUMO run
@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The short run with SUMO's own view recorded at every step: each ramp car's lane
    and each car's x coordinate (the road runs along x from 0, straight and flat)."""
    sc = ramp(**SHORT)
    lanes: dict[str, list[tuple[float, str]]] = {}
    xs: dict[str, dict[float, float]] = {}
    dt = sc.simulation.step_length_s

    def hook(k: int, conn: Any) -> None:
        t = round((k + 1) * dt, 6)
        for vid in conn.vehicle.getIDList():
            if is_ramp_car(vid):
                lanes.setdefault(vid, []).append((t, conn.vehicle.getLaneID(vid)))
            xs.setdefault(vid, {})[t] = conn.vehicle.getPosition(vid)[0]

    data = run_cosim(sc, tmp_path_factory.mktemp("ramp_cosim"), progress=False, step_hook=hook)
    out = tmp_path_factory.mktemp("ramp_out")
    metrics = run_to_dir(sc, out, progress=False, recording=False)
    return {"sc": sc, "data": data, "lanes": lanes, "xs": xs, "metrics": metrics, "out": out}


@pytest.mark.sumo
def test_cars_merge_ahead_of_egos_without_collisions(short_run: dict[str, Any]) -> None:
    data = short_run["data"]
    assert data.complete and data.collisions == []
    merges = [e for e in data.events if e["event"] == MERGE_EVENT]
    assert len(merges) >= 3
    assert len({e["merging"] for e in merges}) == len(merges)  # one event per ramp car
    m = short_run["metrics"]
    assert m["overall"]["collisions"] == 0
    recs = [r for r in m["manoeuvres"] if r["kind"] == "on_ramp_merge"]
    assert [r["vehicles"] for r in recs] == [[e["merging"], e["vehicle"]] for e in merges]
    for r in recs:
        assert r["min_gap_m"] > 5.0 and r["min_time_gap_s"] > 0.5
        assert r["min_gap_m"] <= r["gap_at_entry_m"] + 1e-9
        assert r["iso15622_compliant"] is True
    assert json.loads((short_run["out"] / "metrics.json").read_text())["manoeuvres"] == recs


@pytest.mark.sumo
def test_a_merge_is_sumos_lane_change_into_the_string_lane(short_run: dict[str, Any]) -> None:
    """Each merge event's time is the step at which SUMO moved that ramp car from the
    acceleration lane (lane 0 beside it) into lane 1, the string's lane."""
    for e in (e for e in short_run["data"].events if e["event"] == MERGE_EVENT):
        track = short_run["lanes"][e["merging"]]
        changed = next(t for (t, lane), (_, before) in zip(track[1:], track, strict=False)
                       if lane == "road.accel_1" and before == "road.accel_0")
        assert e["time_s"] == pytest.approx(changed, abs=1e-6)
        assert e["lane"] == 1


@pytest.mark.sumo
def test_gaps_and_positions_are_sumos_coordinates(short_run: dict[str, Any]) -> None:
    """On the straight road along x, an ego's route position (over the three edges and
    their junctions) is SUMO's x of its front bumper, and its gap at a merge is the
    ramp car's rear x less the ego's front x."""
    data, xs = short_run["data"], short_run["xs"]
    pos = data.signals["pos_m"]
    times = np.round(data.time_s, 6)
    for j, vid in enumerate(data.vehicle_ids):
        rows = [i for i, t in enumerate(times.tolist()) if t in xs[vid]]
        assert len(rows) == times.size - 1  # every row after the first step
        x = np.array([xs[vid][times[i]] for i in rows])
        np.testing.assert_allclose(pos[rows, j], x, atol=0.05)
    for e in (e for e in data.events if e["event"] == MERGE_EVENT):
        t = round(e["time_s"], 6)
        rear = xs[e["merging"]][t] - 5.0  # SUMO's passenger car
        assert e["gap_m"] == pytest.approx(rear - xs[e["vehicle"]][t], abs=0.05)


@pytest.mark.sumo
def test_duration_is_when_the_gap_error_settles(short_run: dict[str, Any]) -> None:
    data = short_run["data"]
    recs = merge_events(data.time_s, data.signals, data.vehicle_ids, data.events,
                        data.scenario.ego.time_gap_s)
    settled = [r for r in recs if r["settled"]]
    assert settled
    for r in settled:
        j = data.vehicle_ids.index(r["vehicles"][1])
        i = int(np.searchsorted(data.time_s, r["time_s"] + r["duration_s"] - 1e-9))
        err = data.signals["gap_m"][:, j] - data.signals["desired_gap_m"][:, j]
        band = GAP_TOLERANCE_FRAC * data.signals["desired_gap_m"][:, j]
        assert np.all(np.abs(err[i:i + 51]) <= band[i:i + 51])  # 5 s within 5 %
        assert abs(err[i - 1]) > band[i - 1]  # and not the step before
        # the merge closed the gap: the ego was too close when it came in
        i0 = int(np.searchsorted(data.time_s, r["time_s"] - 1e-9))
        assert err[i0] < -band[i0]


@pytest.mark.sumo
def test_ramp_cars_route_positions_are_sumos_coordinates(short_run: dict[str, Any]) -> None:
    """The ramp cars' recorded positions (the time-space figure's background): on the
    road's edges and their junctions SUMO's x; on the ramp (straight from 40 m right of
    the road) at most its slant's difference from x."""
    bg = short_run["data"].background
    vid, x, pos = (np.asarray(bg[k]) for k in ("vehicle", "x_m", "pos_m"))
    ramp_cars = np.array([is_ramp_car(str(v)) for v in vid])
    at = short_run["sc"].road.on_ramp.at_m
    on_road = ramp_cars & (x > at + 1.0)
    assert on_road.sum() > 100
    np.testing.assert_allclose(pos[on_road], x[on_road], atol=0.05)
    on_ramp = ramp_cars & (x < at - 1.0)
    assert on_ramp.sum() > 100
    assert np.max(np.abs(pos[on_ramp] - x[on_ramp])) < 5.0


# -------------------------------------------------------------------- the merge gate
def test_merge_gate_is_the_closing_speed_stopping_distance() -> None:
    s0, tr, b = 2.0, 1.2, 3.5
    egos = np.array([900.0, 1000.0])  # front bumpers; the nearest behind a car counts
    v = np.array([20.0, 22.0])
    # equal speeds (ego 22 behind at 1000): any gap from s0 on
    assert merge_allowed(np.array([1002.0]), np.array([22.0]), egos, v, s0, tr, b).tolist() \
        == [True]
    assert merge_allowed(np.array([1001.9]), np.array([22.0]), egos, v, s0, tr, b).tolist() \
        == [False]
    # closing at 12 m/s: s0 + 12 tr + 12^2 / (2 b) = 2 + 14.4 + 20.571...
    need = 2.0 + 12.0 * 1.2 + 144.0 / 7.0
    ok = merge_allowed(np.array([1000.0 + need + 1e-6, 1000.0 + need - 1e-3]),
                       np.array([10.0, 10.0]), egos, v, s0, tr, b)
    assert ok.tolist() == [True, False]
    # faster than the ego: s0 is enough; no ego behind: always
    assert merge_allowed(np.array([1002.5, 850.0]), np.array([30.0, 0.0]), egos, v, s0, tr,
                         b).tolist() == [True, True]
    # the ego at 900 is the one behind a car at 950 (not the one at 1000, ahead of it)
    assert merge_allowed(np.array([950.0]), np.array([0.0]), egos, v, s0, tr, b).tolist() \
        == [False]


@pytest.mark.sumo
def test_gate_holds_slow_cars_back_where_the_ego_could_not_stop(tmp_path: Path) -> None:
    """Seed 1: cars queue at the end of the acceleration lane while the string passes.
    Without the gate three of them merged in front of ego7 closing at up to 17 m/s and it
    hit them (measured); with it none does, and every merge passed the gate by SUMO's
    own speeds and coordinates at the step of the lane change."""
    sc = ramp(**{**SHORT, "simulation.seed": 1, "simulation.duration_s": 80.0})
    held: set[str] = set()
    seen: dict[float, dict[str, tuple[float, float]]] = {}
    dt = sc.simulation.step_length_s

    def hook(k: int, conn: Any) -> None:
        t = round((k + 1) * dt, 6)
        for vid in conn.vehicle.getIDList():
            if conn.vehicle.getLaneID(vid) == "road.accel_0" \
                    and conn.vehicle.getLaneChangeMode(vid) == 0:
                held.add(vid)
            seen.setdefault(t, {})[vid] = (conn.vehicle.getPosition(vid)[0],
                                           conn.vehicle.getSpeed(vid))

    data = run_cosim(sc, tmp_path, progress=False, step_hook=hook)
    assert data.complete and data.collisions == []
    assert len(held) >= 3  # the queued cars were held
    reaction = 1.2  # the plant's actuator delay 0.2 s + lag 1.0 s
    for e in (e for e in data.events if e["event"] == MERGE_EVENT):
        before = seen[round(e["time_s"] - dt, 6)]  # the step SUMO decided the change in
        x_car, v_car = before[e["merging"]]
        x_ego, v_ego = before[e["vehicle"]]
        dv = max(v_ego - v_car, 0.0)
        need = sc.ego.standstill_gap_m + dv * reaction + dv * dv / (2 * 3.5)
        assert x_car - 5.0 - x_ego >= need - 0.5


@pytest.mark.sumo
def test_merges_reach_the_figure_and_the_recording_log(short_run: dict[str, Any]) -> None:
    from analysis.recording import manoeuvre_text
    from scenarios.outputs.array_outputs import manoeuvre_events_of

    merges = [e for e in short_run["data"].events if e["event"] == MERGE_EVENT]
    assert manoeuvre_events_of(short_run["data"].events) == merges  # what the figure marks
    text = manoeuvre_text(merges[0])
    assert text is not None and merges[0]["merging"] in text and merges[0]["vehicle"] in text

"""The sensor's shortcuts against SUMO itself, short real runs: the egos' positions
integrated from the plant's speed, the radar leaders from the lane's list of vehicles,
``getLeader`` only where another car is ahead on the lane, and the position check that
reports (and repairs) a divergence."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from scenarios.config.schema import apply_overrides, bundled_scenario_path, load_scenario
from scenarios.cosim import actuator as actuator_mod
from scenarios.cosim import sensor as sensor_mod
from scenarios.cosim.loop import run_cosim
from scenarios.cosim.routes import EGO_MIN_GAP_M

pytestmark = pytest.mark.sumo

EGOS = ("ego0", "ego1", "ego2")


def scenario(name: str, **overrides: object):
    return apply_overrides(load_scenario(bundled_scenario_path(name)), dict(overrides))


def counting_calls(monkeypatch: pytest.MonkeyPatch) -> Counter:
    """Count every SUMO call the sensor and the actuator bind, by (function, first
    argument)."""
    calls: Counter = Counter()
    real = sensor_mod.call

    def wrapped(conn, domain: str, name: str):
        fn = real(conn, domain, name)

        def counted(*args):
            calls[(name, args[0] if args else None)] += 1
            return fn(*args)
        return counted

    monkeypatch.setattr(sensor_mod, "call", wrapped)
    monkeypatch.setattr(actuator_mod, "call", wrapped)
    return calls


def sumo_leaders(record: dict[int, dict[str, tuple[str, float]]], radar_m: float):
    """A step hook that asks SUMO's getLeader for every ego after every step."""
    def hook(k: int, conn) -> None:
        record[k + 1] = {v: conn.vehicle.getLeader(v, radar_m) for v in EGOS}
    return hook


def test_cut_in_gaps_are_sumo_getleader_bit_for_bit_and_asked_only_after_the_cut_in(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every gap equals SUMO's getLeader distance plus the minGap, exactly (the lane
    list and positions where the predecessor leads; getLeader itself behind the
    cutter), and the sensor asks getLeader for an ego only once the cutter is in the
    ego lane ahead of it."""
    sc = scenario("cut_in", **{"simulation.duration_s": 50.0, "background.count": 4,
                               "cut_in.time_s": 20.0})
    calls = counting_calls(monkeypatch)
    asked: dict[int, int] = {}
    sumo: dict[int, dict[str, tuple[str, float]]] = {}
    ask_sumo = sumo_leaders(sumo, sc.ego.radar_range_m)

    def hook(k: int, conn) -> None:
        asked[k] = sum(n for (name, vid), n in calls.items()
                       if name == "getLeader" and vid in EGOS)
        ask_sumo(k, conn)

    run = run_cosim(sc, tmp_path, progress=False, step_hook=hook)
    assert run.complete, run.error
    gap = run.signals["gap_m"]
    behind_cutter = 0
    for r, row in sumo.items():
        if r >= run.time_s.size:
            continue
        for j, vid in enumerate(EGOS, start=1):
            leader, dist = row[vid]
            expected = dist + EGO_MIN_GAP_M if leader else np.inf
            if expected > sc.ego.radar_range_m:
                expected = np.inf
            assert gap[r, j] == expected, (r, vid, leader)  # exactly, not approximately
            behind_cutter += leader == "cutter"
    assert behind_cutter > 50
    lane_change_s = next(e["time_s"] for e in run.events if e["event"] == "cut_in_lane_change")
    k_change = round(lane_change_s / sc.simulation.step_length_s)
    assert asked[k_change - 1] == 0  # before the cutter is in the lane: no ego getLeader
    assert asked[max(asked)] > asked[k_change + 5] > 0  # behind it: SUMO is asked


def test_reserved_lane_egos_cost_one_sumo_call_per_step(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On a reserved lane the egos' only SUMO call of a step is the actuator's setSpeed,
    but for the position and speed checks once a second and what the sensor reads once
    (lane, length, minGap)."""
    sc = scenario("platoon_sine", **{"simulation.duration_s": 30.0, "ego.count": 3,
                                     "ego.controller": "pid"})
    calls = counting_calls(monkeypatch)
    run = run_cosim(sc, tmp_path, progress=False)
    assert run.complete, run.error
    n_steps = run.time_s.size - 1
    checks = n_steps // round(sc.output.background_every_s / sc.simulation.step_length_s)
    for vid in EGOS:
        per_ego = {name: n for (name, v), n in calls.items() if v == vid}
        # setSpeed every step but the last, a position read at the insertion, the first
        # step and every check, a speed read at every check; SUMO's length and minGap
        # once; nothing else
        once = {"getLength": 1, "getMinGap": 1}
        assert per_ego == {"setSpeed": n_steps, "getLanePosition": 2 + checks,
                           "getSpeed": checks, **once}, per_ego
    # the string's lane: the lead's, read once (a joiner may depart beside the string)
    assert calls[("getLaneID", "lead")] == 1
    assert run.position_mismatch_m == 0.0
    assert run.speed_mismatch_mps == 0.0


def test_a_position_divergence_is_reported_and_repaired(tmp_path: Path) -> None:
    """SUMO moves ego1 3 m ahead behind the plant's back: the next check reports the
    3 m (``max_position_mismatch_m``) and the sensor goes on from SUMO's position, so
    from then on the recorded gaps are SUMO's own again."""
    sc = scenario("highway", **{"simulation.duration_s": 20.0, "ego.count": 3,
                                "ego.controller": "pid", "background.count": 0,
                                "background.vehicles_per_hour": 0.0})
    sumo: dict[int, dict[str, tuple[str, float]]] = {}
    ask_sumo = sumo_leaders(sumo, sc.ego.radar_range_m)
    shift_at = 44  # after SUMO's step 44 (t = 4.5 s); the next check is at t = 5 s

    def hook(k: int, conn) -> None:
        if k == shift_at:
            lane = conn.vehicle.getLaneID("ego1")
            conn.vehicle.moveTo("ego1", lane, conn.vehicle.getLanePosition("ego1") + 3.0)
        ask_sumo(k, conn)

    run = run_cosim(sc, tmp_path, progress=False, step_hook=hook)
    assert run.complete, run.error
    assert run.position_mismatch_m == pytest.approx(3.0, abs=1e-6)
    gap = run.signals["gap_m"]
    check_row = 50
    # Between the shift and the check the sensor still used its own position of ego1 ...
    leader, dist = sumo[check_row - 1]["ego1"]
    assert gap[check_row - 1, 2] != dist + EGO_MIN_GAP_M
    # ... from the check on, SUMO's (ego1's gap and ego2's, to ego1's moved back).
    for r in range(check_row, run.time_s.size):
        for j, vid in ((2, "ego1"), (3, "ego2")):
            leader, dist = sumo[r][vid]
            assert gap[r, j] == dist + EGO_MIN_GAP_M, (r, vid)

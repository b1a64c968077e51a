"""The co-simulation step's pure pieces, without SUMO: radar gaps, leader matching, the
grade under and ahead of each car, V2V gating and the controller step on synthetic
arrays.  Every expected value is computed here from the definitions, not taken from
the code."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from acc_ctrl.params import PAPER_VEHICLE
from acc_ctrl.plant import resistive_force_n
from scenarios.config.schema import apply_overrides, bundled_scenario_path, load_scenario
from scenarios.cosim.control import StringControl
from scenarios.cosim.leaders import (
    NO_LEADER,
    match_leaders,
    normalise,
    predecessor_leads,
    radar_gaps,
    sumo_leader_distance_m,
)
from scenarios.cosim.roads import RoadSensor, ScenarioNetwork
from scenarios.cosim.routes import ego_vehicle_params
from scenarios.cosim.state import StringState
from sumo_nets.road import RoadProfile

IDS = ["lead", "ego0", "ego1", "ego2", "ego3"]
INDEX = {v: i for i, v in enumerate(IDS)}
PRED = np.array(IDS[:-1], dtype=object)


# ----------------------------------------------------------------------------- radar
def test_radar_gaps_add_the_min_gap_and_clip_to_the_range() -> None:
    ids = np.array(["lead", "", "ego1", "bg7"], dtype=object)
    dist = [20.0, -1.0, 148.0, 151.0]  # SUMO's distances leave out the follower's minGap
    out = np.zeros(4)
    seen = radar_gaps(dist, ids, min_gap_m=0.5, radar_range_m=150.0, out=out)
    np.testing.assert_array_equal(out, [20.5, np.inf, 148.5, np.inf])
    np.testing.assert_array_equal(seen, [True, False, True, False])


def test_traci_none_is_no_leader() -> None:
    assert normalise([None, ("a", 3.0), ()]) == [NO_LEADER, ("a", 3.0), NO_LEADER]


# ----------------------------------------------------------------------------- lane list
REAR_TO_FRONT = tuple(reversed(IDS))  # ego3, ego2, ego1, ego0, lead


def test_the_string_in_one_block_needs_no_getleader() -> None:
    # Background cars behind the last ego and ahead of the lead do not matter.
    assert predecessor_leads(REAR_TO_FRONT, REAR_TO_FRONT) is None
    assert predecessor_leads(("bg1", *REAR_TO_FRONT, "bg2", "bg3"), REAR_TO_FRONT) is None


def test_a_car_inside_the_string_sends_its_follower_to_getleader() -> None:
    lane = ("bg0", "ego3", "ego2", "ego1", "cutter", "ego0", "lead", "bg9")
    np.testing.assert_array_equal(predecessor_leads(lane, REAR_TO_FRONT),
                                  [True, False, True, True])  # ego0 .. ego3


def test_an_ego_off_the_lane_or_in_front_is_not_led_by_its_predecessor() -> None:
    # ego1 left the lane: it and ego2 (whose next car is ego0) are SUMO's to tell.
    np.testing.assert_array_equal(
        predecessor_leads(("ego3", "ego2", "ego0", "lead"), REAR_TO_FRONT),
        [True, False, False, True])
    # The lead gone (or behind): ego0 is at the front, the others still in order.
    np.testing.assert_array_equal(
        predecessor_leads(("lead", "ego3", "ego2", "ego1", "ego0"), REAR_TO_FRONT),
        [False, True, True, True])
    # Out of order: ego2 overtook ego1.
    np.testing.assert_array_equal(
        predecessor_leads(("ego3", "ego1", "ego2", "ego0", "lead"), REAR_TO_FRONT),
        [True, False, False, False])


def test_sumo_leader_distance_is_back_minus_front_minus_min_gap() -> None:
    pos = np.array([100.0, 80.0, 61.0, 30.0, 20.0])  # fronts, lead first
    length = np.array([5.0, 4.5, 4.5, 4.5, 4.5])
    min_gap = np.array([2.5, 0.5, 0.5, 0.5, 0.5])
    out = np.empty(4)
    got = sumo_leader_distance_m(pos, length, min_gap, out)
    assert got is out
    np.testing.assert_array_equal(out, [100 - 5 - 80 - 0.5, 80 - 4.5 - 61 - 0.5,
                                        61 - 4.5 - 30 - 0.5, 30 - 4.5 - 20 - 0.5])


# ----------------------------------------------------------------------------- leaders
def match(leaders: list[str], seen: list[bool]):
    return match_leaders(np.array(leaders, dtype=object), np.array(seen), PRED, INDEX)


def test_every_ego_behind_its_predecessor() -> None:
    m = match(["lead", "ego0", "ego1", "ego2"], [True] * 4)
    np.testing.assert_array_equal(m.index, [0, 1, 2, 3])
    assert m.is_predecessor.all() and m.in_string.all() and not m.foreign.any()


def test_cut_in_is_foreign_and_the_rest_still_match() -> None:
    # A car cut in ahead of ego1; ego3 sees nothing (its leader beyond the range).
    m = match(["lead", "cutter", "ego1", ""], [True, True, True, False])
    np.testing.assert_array_equal(m.foreign, [False, True, False, False])
    np.testing.assert_array_equal(m.in_string, [True, False, True, False])
    np.testing.assert_array_equal(m.index, [0, -1, 2, -1])
    np.testing.assert_array_equal(m.is_predecessor, [True, False, True, False])


def test_a_string_leader_that_is_not_the_predecessor() -> None:
    # ego1 left the lane: ego2 follows ego0 (ahead of it in the string, not its predecessor).
    m = match(["lead", "ego0", "ego0", "ego2"], [True] * 4)
    np.testing.assert_array_equal(m.index, [0, 1, 1, 3])
    np.testing.assert_array_equal(m.is_predecessor, [True, True, False, True])
    assert not m.foreign.any()


def test_a_leader_behind_in_the_string_is_read_as_foreign() -> None:
    # After a fault ego0 "follows" ego2: its values are not taken from the string arrays.
    m = match(["ego2", "ego0", "ego1", "ego2"], [True] * 4)
    np.testing.assert_array_equal(m.foreign, [True, False, False, False])
    assert m.index[0] == -1


def test_an_unseen_leader_is_neither() -> None:
    m = match(["lead", "ego0", "ego1", "ego2"], [False, True, True, True])
    assert not m.in_string[0] and not m.foreign[0] and not m.is_predecessor[0]


# ----------------------------------------------------------------------------- road
def _kinked_road() -> RoadProfile:
    """Flat for 500 m, then a 4 % climb (straight, in the x direction)."""
    d = np.array([0.0, 250.0, 500.0, 750.0, 1000.0])
    z = np.where(d <= 500.0, 0.0, 0.04 * (d - 500.0))
    return RoadProfile.from_points(d, np.zeros_like(d), z, d, name="kink")


def test_grade_under_and_ahead_follow_the_road_map() -> None:
    road = _kinked_road()
    net = ScenarioNetwork(path=Path("unused.net.xml"), edge_ids=["road"],
                          length_m=float(road.length3d_m), road=road)
    length_m = 4.0
    step_s = 0.25
    sensor = RoadSensor(net, np.full(3, length_m), None, step_s, with_ahead=True)
    state = StringState(3)
    # Fronts (as chainage) at 100 m (flat), 498 m (one step of 5 m before being astride
    # the kink), 700 m (on the climb).
    fronts = np.array([100.0, 498.0, 700.0])
    state.pos_m[:] = [float(road.dist_to_sumo_pos_m(f)) for f in fronts]
    state.speed_mps[:] = 20.0
    sensor.sense(state)
    np.testing.assert_allclose(state.dist_m, fronts, atol=1e-9)

    def z(s: np.ndarray) -> np.ndarray:  # the elevation, by hand
        return np.where(s <= 500.0, 0.0, 0.04 * (s - 500.0))

    def mean_grade(front: np.ndarray) -> np.ndarray:  # over the car, centred on its middle
        return np.arctan((z(front) - z(front - length_m)) / length_m)

    np.testing.assert_allclose(state.grade_rad, mean_grade(fronts), atol=1e-12)
    np.testing.assert_allclose(state.grade_ahead_rad, mean_grade(fronts + 20.0 * step_s),
                               atol=1e-12)
    assert state.grade_rad[1] == 0.0
    assert state.grade_ahead_rad[1] == pytest.approx(np.arctan(0.04 * 3.0 / 4.0))


@pytest.mark.parametrize("smoothing_m", [None, 30.0, 0.0])
@pytest.mark.parametrize("with_ahead", [True, False])
def test_road_sensor_is_grade_under_rad_to_the_last_bit(smoothing_m, with_ahead) -> None:
    """The sensor's constants made once give `grade_under_rad`'s grades exactly, under
    the cars and one travel ahead, for cars of different lengths on a hilly road."""
    from scenarios.cosim.roads import grade_under_rad

    rng = np.random.default_rng(2)
    d = np.cumsum(rng.uniform(5.0, 40.0, 200))
    road = RoadProfile.from_points(d, np.zeros_like(d), np.cumsum(rng.normal(0, 0.6, 200)), d,
                                   name="hills")
    net = ScenarioNetwork(path=Path("unused.net.xml"), edge_ids=["road"],
                          length_m=float(road.length3d_m), road=road)
    lengths = rng.uniform(3.5, 12.0, 6)
    step_s = 0.1
    sensor = RoadSensor(net, lengths, smoothing_m, step_s, with_ahead=with_ahead)
    state = StringState(6)
    for _ in range(20):
        state.pos_m[:] = rng.uniform(0.0, float(road.length3d_m), 6)
        state.speed_mps[:] = rng.uniform(0.0, 35.0, 6)
        sensor.sense(state)
        dist = road.sumo_pos_to_dist_m(state.pos_m)
        assert np.array_equal(state.dist_m, dist)
        assert np.array_equal(state.grade_rad,
                              grade_under_rad(road, dist, lengths, smoothing_m))
        if with_ahead:
            assert np.array_equal(state.grade_ahead_rad, grade_under_rad(
                road, dist + state.speed_mps * step_s, lengths, smoothing_m))


# ----------------------------------------------------------------------------- control
def _control(n_egos: int, **over: object) -> tuple[StringControl, object]:
    sc = apply_overrides(load_scenario(bundled_scenario_path("highway")),
                         {"ego.count": n_egos, "background.count": 0, **over})
    rng = np.random.default_rng(0)
    params = ego_vehicle_params(sc, rng)
    n_steps = 3000
    zeros = np.zeros(n_steps + 1)
    ctl = StringControl(sc, params, ["lead"] + [f"ego{i}" for i in range(n_egos)],
                        np.full(n_steps + 1, 20.0), (np.full(n_steps + 1, 30.0), zeros, zeros),
                        plant_driven=sc.ego.controller in ("pid", "smc"))
    return ctl, sc


def _following(state: StringState, v_mps: float, gap_error_m: np.ndarray, sc) -> None:
    e = sc.ego
    state.speed_mps[:] = v_mps
    state.accel_mps2[:] = 0.0
    state.gap_m[1:] = e.standstill_gap_m + e.time_gap_s * v_mps + gap_error_m
    state.has_leader[1:] = True
    state.leader_speed_mps[1:] = v_mps
    state.leader_accel_mps2[1:] = 0.0
    state.leader_index[1:] = np.arange(state.n - 1)
    state.grade_rad[:] = 0.0
    state.grade_ahead_rad[:] = 0.0


@pytest.mark.parametrize(("controller", "steps", "tol"),
                         [("smc", 20, 1e-9), ("pid", 3000, 1e-4)])
def test_controller_step_holds_an_equilibrium_string(
    controller: str, steps: int, tol: float
) -> None:
    """The SMC holds the equilibrium it starts in at once; the PID starts with a zero
    integral (u = 0, not bumpless), so it coasts first and its integrator (pole
    -0.039 rad/s) brings it back: judged after 300 s."""
    ctl, sc = _control(3, **{"ego.controller": controller})
    state = StringState(4)
    _following(state, 20.0, np.zeros(3), sc)
    ctl.start(state, 20.0, np.random.default_rng(1))
    for k in range(steps):
        state.speed_mps[1:] = ctl.plant.speed_mps
        state.accel_mps2[1:] = ctl.plant.accel_mps2
        ctl.references(state, k)
        ctl.decide(state, k)
    # In equilibrium the law asks for the leader's speed, and the plant holds it with
    # exactly the force that balances drag and rolling resistance on the flat.
    np.testing.assert_allclose(state.desired_speed_mps[1:], 20.0, atol=tol)
    np.testing.assert_allclose(ctl.plant.speed_mps, 20.0, atol=tol)
    force = resistive_force_n(20.0, 0.0, PAPER_VEHICLE)
    np.testing.assert_allclose(state.traction_force_n[1:], force, rtol=10 * tol)
    np.testing.assert_allclose(state.desired_gap_m[1:], 5.0 + 1.5 * 20.0)
    assert (state.gap_mode[1:] == 1.0).all()


def test_a_gap_error_moves_the_reference_by_the_gap_gain() -> None:
    ctl, sc = _control(3, **{"ego.controller": "smc"})
    state = StringState(4)
    err = np.array([4.0, 0.0, -2.0])
    _following(state, 20.0, err, sc)
    ctl.start(state, 20.0, np.random.default_rng(1))
    ctl.decide(state, 0)
    # v_ref = v_l + k_g (gap - d0 - h v) with k_g = 0.25 /s
    np.testing.assert_allclose(state.desired_speed_mps[1:], 20.0 + 0.25 * err, atol=1e-12)
    u = state.control_u[1:]
    assert u[0] > u[1] > u[2]  # too far back: more traction; too close: less


def test_smc_raises_the_force_ahead_of_a_climb() -> None:
    """The grade rate from the road map ahead enters the SMC's dR/dt: approaching a
    climb it commands more than the flat equilibrium, before the grade arrives."""
    us = []
    for ahead_rad in (0.0, 0.004):
        ctl, sc = _control(1, **{"ego.controller": "smc"})
        state = StringState(2)
        _following(state, 20.0, np.zeros(1), sc)
        ctl.start(state, 20.0, np.random.default_rng(1))
        state.grade_ahead_rad[1] = ahead_rad
        ctl.decide(state, 0)
        us.append(float(state.control_u[1]))
    assert us[1] > us[0] + 1e-3


#: What the radar reports of each leader's acceleration and what each vehicle
#: broadcasts over V2V, m/s^2 (the lead first).
RADAR_ACCEL = np.array([0.0, -0.4, 0.3, -0.2])
OWN_ACCEL = np.array([-1.0, 0.5, 0.25, 0.125])


def _cooperative_three(period_s: float) -> tuple[Any, StringState, np.ndarray, np.ndarray]:
    """Three cooperative egos following at 20 m/s, a lossless link of 0.1 s latency."""
    ctl, sc = _control(3, **{"ego.controller": "sumo-acc", "ego.cooperative": True,
                             "v2v.latency_s": 0.1, "v2v.period_s": period_s})
    state = StringState(4)
    _following(state, 20.0, np.zeros(3), sc)
    ctl.start(state, 20.0, np.random.default_rng(1))
    state.accel_mps2[:] = OWN_ACCEL
    return ctl, state, RADAR_ACCEL, OWN_ACCEL


def test_v2v_feeds_forward_only_where_the_predecessor_leads() -> None:
    ctl, state, radar_accel, own_accel = _cooperative_three(0.1)
    state.leader_index[:] = [-1, 0, -1, 2]  # ego1 follows a cut-in
    for k in range(3):  # the first message needs the latency (one step) to arrive
        state.leader_accel_mps2[:] = radar_accel
        ctl.decide(state, k)
        if k == 0:
            np.testing.assert_array_equal(state.leader_accel_mps2, radar_accel)
    # ego0 and ego2 use their predecessor's broadcast acceleration, ego1 its radar's.
    np.testing.assert_array_equal(state.leader_accel_mps2[1:],
                                  [own_accel[0], radar_accel[2], own_accel[2]])


def test_v2v_follows_the_leader_of_the_string_after_a_leave() -> None:
    # ego1 has left: ego2's radar leader is ego0 (string index 1), not its predecessor.
    # ego2 drops what it held from ego1 and waits for ego0's next message, then feeds
    # ego0's acceleration forward; ego0 keeps the lead's.  Broadcasts every 3 steps
    # (k = 0, 3, ...), delivered one step later (k = 1, 4, ...).
    ctl, state, radar_accel, own_accel = _cooperative_three(0.3)
    seen = []
    for k in range(6):
        if k == 2:  # the leave
            state.leader_index[3] = 1
        state.leader_accel_mps2[:] = radar_accel
        ctl.decide(state, k)
        seen.append(state.leader_accel_mps2[1:].copy())
    np.testing.assert_array_equal(seen[1], own_accel[:3])  # the first delivery
    for k in (2, 3):  # ego2 radar-only until ego0's next message
        np.testing.assert_array_equal(seen[k], [own_accel[0], own_accel[1], radar_accel[3]])
    for k in (4, 5):
        np.testing.assert_array_equal(seen[k], [own_accel[0], own_accel[1], own_accel[1]])


# ----------------------------------------------------------------------------- the radar
def _circle(radius_m: float, step_m: float = 1.0) -> RoadProfile:
    phi = np.arange(0.0, 1.5 * np.pi, step_m / radius_m)
    return RoadProfile.from_points(radius_m * np.sin(phi), radius_m * (1.0 - np.cos(phi)),
                                   np.zeros(phi.size))


def test_bearing_of_a_leader_on_a_circle_is_half_the_arc_angle() -> None:
    """A chord subtending the arc s on a circle of radius R leaves the tangent at s/(2R);
    left bends are positive.  The polyline's piecewise-constant heading is off the
    tangent by at most half a segment's turn (step / (2R))."""
    from scenarios.cosim.roads import leader_bearing_rad

    r = 200.0
    road = _circle(r)
    front = np.array([50.3, 120.7, 300.2])
    gap = np.array([20.0, 80.0, 150.0])
    got = leader_bearing_rad(road, front, gap)
    np.testing.assert_allclose(got, gap / (2 * r), atol=1.0 / (2 * r) + 1e-4)
    mirrored = RoadProfile.from_points(road.x_m, -road.y_m, road.z_m)  # a right bend
    np.testing.assert_allclose(leader_bearing_rad(mirrored, front, gap), -got, atol=1e-12)
    assert leader_bearing_rad(road, front, np.full(3, np.inf)).tolist() == [0.0, 0.0, 0.0]


def test_the_bound_of_the_bearing_holds_and_decides_the_geometry() -> None:
    """On the circle the bound is the heading change over the range (+ one piece); on
    the bundled road (radii >= 700 m) a leader within 150 m stays in the +-15 degree
    beam, so the stage skips the bearings there."""
    from scenarios.cosim.roads import LeaderBearing
    from sumo_nets.road import bundled_road

    r = 200.0
    lb = LeaderBearing(_circle(r))
    bound = lb.max_bearing_rad(100.0)
    assert 100.0 / r <= bound <= 102.0 / r
    front = np.linspace(10.0, 600.0, 50)
    assert np.abs(lb(front, np.full(50, 100.0))).max() <= bound
    bundled = LeaderBearing(bundled_road())
    assert bundled.max_bearing_rad(150.0) < np.radians(15.0)
    assert bundled.max_bearing_rad(400.0) > np.radians(15.0)


def test_radar_stage_loses_a_far_leader_on_a_curve_and_never_passes_the_truth() -> None:
    """R = 200 m, LRR3 beam +-15 degrees: a leader is in the beam up to an arc of
    2 R (15 deg in rad) = 104.7 m.  The true gap stays in gap_m (the record); the ACC
    law's fields hold the radar's reports and estimates, not the true acceleration."""
    from acc_ctrl.radar import RadarParams
    from scenarios.cosim.radar import RadarStage

    road = _circle(200.0)
    state = StringState(4)
    state.dist_m[:] = [400.0, 300.0, 250.0, 120.0]
    gap = np.array([np.inf, 40.0, 100.0, 110.0])
    params = RadarParams(range_noise_m=0.0, range_rate_noise_mps=0.0, latency_s=0.0)
    stage = RadarStage(params, state, road, 0.1, np.random.default_rng(0), range_m=150.0)
    assert stage.beam_can_lose
    for k in range(5):
        state.gap_m[:] = gap
        state.has_leader[:] = np.isfinite(gap)
        state.speed_mps[:] = 20.0
        state.leader_speed_mps[1:] = 19.0
        state.leader_accel_mps2[1:] = 3.0  # the truth the ideal sensor would pass on
        stage.sense(state, k)
    np.testing.assert_array_equal(state.gap_m, gap)
    assert state.sensed_leader[1:].tolist() == [True, True, False]
    np.testing.assert_array_equal(state.sensed_gap_m[1:], [40.0, 100.0, np.inf])
    np.testing.assert_allclose(state.leader_speed_mps[1:], [19.0, 19.0, 0.0])
    np.testing.assert_array_equal(state.leader_accel_mps2[1:], 0.0)  # estimated: constant


def test_the_ideal_sensor_is_the_truth() -> None:
    state = StringState(3)
    state.gap_m[:] = [np.inf, 30.0, 12.0]
    assert state.sensed_gap_m is state.gap_m and state.sensed_leader is state.has_leader

"""An on-ramp (``[road.on_ramp]``): SUMO's drivers merge from a ramp into the string's lane.

The network (`sumo_nets.netbuild.build_network` with ``on_ramp``) is the road in three
edges, the middle one with an acceleration lane (lane 0) to the right of the road's
lanes, and a one-lane ramp that leads into it.  The string drives lane 0 of the road,
which is lane 1 beside the acceleration lane: its route is the three edges, and the
egos never change lane.  A flow of SUMO drivers (`RAMP_TYPE_ID`: Krauss, the
background's sigma and speed factors; ``flow_vehicles_per_hour`` evenly spaced from
``begin_s``) enters the ramp on the route ``ramp road.accel road.after``; the
acceleration lane leads nowhere, so SUMO's LC2013 model must move each of them into
lane 1, the string's lane, somewhere along it (or they stop at its end and wait).

What SUMO's lane-change model judges a merge ahead of an ego by is the ego's vType
(`ego_vtype_attributes`): the ACC's own time gap (``tau = ego.time_gap_s``) and
standstill gap (``minGap``), the ISO 15622 deceleration above 20 m/s (``decel``), as
mixed traffic's egos show it (`scenarios.cosim.traffic`), so a driver merges only
into a gap that leaves the ego about its time gap behind it; the plant in speed mode
0 ignores all of it for the egos' speed.  ``collisionMinGapFactor`` 0: a collision is
bodies touching.  The sensor reads the egos as mixed traffic's (`sensor.Spread`):
their route positions and ``getLeader`` every step.

That alone lets no car into the string: a car fits into a gap only where it leaves
the ego about its time gap behind it and itself its own headway ahead, about twice an
ego's gap at equilibrium; with SUMO's default ``lcAssertive`` of 1 every ramp car
waits at the end of the acceleration lane until the string has passed and joins
behind it (measured, six seeds).  ``road.on_ramp.lc_assertive`` (SUMO's
``lcAssertive``, the bundled scenario 3) divides the gaps a ramp driver accepts.
LC2013 divides both terms of its safe gap by it, the time gap and the braking
distances, so a car standing at the lane's end would then also merge in front of an
ego closing in at 17 m/s 39 m behind it, more than the ISO 15622 deceleration can
stop (measured: seed 1, three collisions).  The gate (`merge_allowed`) keeps that
term whole: a car on the acceleration lane keeps lane-change mode 0 (no change) while
the nearest ego behind it could not stop closing in on it, after the plant's reaction
(actuator delay plus lag) at the ISO deceleration, should the car keep its speed;
SUMO's default mode otherwise, and LC2013 picks the moment.

A merge (`RampMerges`) is the step at which an ego's leader by ``getLeader`` is
first a ramp car: that car has entered the string's lane ahead of that ego.  Its
event, ``manoeuvre_ramp_merge`` (``vehicle`` the ego, ``merging`` the ramp car,
``gap_m`` the ego's gap then), goes into the run's events, and `analysis.ramp`
measures it from the time series (``metrics.json``'s ``manoeuvres``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Any

import numpy as np

from scenarios.config.schema import Scenario
from scenarios.cosim.state import StringState

#: The ramp's flow (its cars are ``ramp.0``, ``ramp.1``, ...), route and vType.
RAMP_FLOW_ID = "ramp"
RAMP_ROUTE_ID = "ramp_route"
RAMP_TYPE_ID = "ramp_car"
#: The run event of a merge, and the manoeuvre kind it is measured as.
MERGE_EVENT = "manoeuvre_ramp_merge"
MERGE_KIND = "on_ramp_merge"
#: SUMO's default lane-change mode, and that of a ramp car the gate holds back (no change).
LANE_CHANGE_MODE_DEFAULT = 0b0110_0101_0101
LANE_CHANGE_MODE_HOLD = 0
#: Colour of the ramp's cars in sumo-gui (yellow).
RAMP_COLOUR = "1,0.85,0"
#: What SUMO's models are told an ego accelerates with (ISO 15622's limit), m/s^2, and
#: brakes with in an emergency (a car's full braking).
EGO_ACCEL_MPS2 = 2.0
EGO_EMERGENCY_DECEL_MPS2 = 9.0


def ego_vtype_attributes(sc: Scenario) -> dict[str, str]:
    """The egos' vType attributes in an on-ramp run (the module docstring)."""
    ego = sc.ego
    return dict(sigma="0", accel=f"{EGO_ACCEL_MPS2:g}",
                decel=f"{ego.iso15622.decel_high_speed_mps2:g}",
                emergencyDecel=f"{EGO_EMERGENCY_DECEL_MPS2:g}",
                minGap=f"{ego.standstill_gap_m:g}", tau=f"{ego.time_gap_s:g}",
                collisionMinGapFactor="0")


def ego_sumo_min_gap_m(sc: Scenario) -> float:
    """SUMO's minGap of an on-ramp run's egos (what the sensor adds back to getLeader's
    gaps), m."""
    return float(sc.ego.standstill_gap_m)


def write_ramp_flow(sc: Scenario, root: ET.Element, edges: list[str]) -> None:
    """The ramp's vType, route (the ramp, then the road's edges from the acceleration
    lane on) and flow into the route file's ``root``."""
    from scenarios.cosim.routes import BG_SPEED_FACTOR_CLIP
    from sumo_nets.netbuild import RAMP_EDGE_ID

    r, bg = sc.road.on_ramp, sc.background
    lo, hi = BG_SPEED_FACTOR_CLIP
    ET.SubElement(
        root, "vType", id=RAMP_TYPE_ID, vClass="passenger", carFollowModel="Krauss",
        sigma=f"{bg.sigma}", lcAssertive=f"{r.lc_assertive:g}",
        speedFactor=f"normc({bg.speed_factor_mean},{bg.speed_factor_std},{lo},{hi})",
        color=RAMP_COLOUR)
    ET.SubElement(root, "route", id=RAMP_ROUTE_ID, edges=" ".join([RAMP_EDGE_ID, *edges[1:]]))
    if r.flow_vehicles_per_hour > 0 and r.begin_s < sc.simulation.duration_s:
        ET.SubElement(
            root, "flow", id=RAMP_FLOW_ID, type=RAMP_TYPE_ID, route=RAMP_ROUTE_ID,
            begin=f"{r.begin_s:g}", end=f"{sc.simulation.duration_s:g}",
            vehsPerHour=f"{r.flow_vehicles_per_hour:g}", departLane="0",
            departSpeed="max", departPos="base")


def check_ramp_on_road(sc: Scenario, road_length_m: float) -> None:
    """`ConfigError` (naming ``road.on_ramp``'s field) where the ramp or its
    acceleration lane would not lie on the road (`sumo_nets.netbuild`'s rules)."""
    from sumo_nets.netbuild import check_on_ramp_position

    r = sc.road.on_ramp
    check_on_ramp_position(r.at_m, r.accel_lane_m, r.ramp_length_m, road_length_m)


def is_ramp_car(vid: str) -> bool:
    """Whether ``vid`` is one of the ramp's cars."""
    return vid.startswith(RAMP_FLOW_ID + ".")


def merge_allowed(rear_m: np.ndarray, speed_mps: np.ndarray, ego_pos_m: np.ndarray,
                  ego_speed_mps: np.ndarray, standstill_m: float, reaction_s: float,
                  decel_mps2: float) -> np.ndarray:
    """The merge gate: whether each car on the acceleration lane (rear bumper at route
    position ``rear_m``, speed ``speed_mps``) may change into the string's lane.

    The nearest ego behind it (front bumpers ``ego_pos_m``, speeds ``ego_speed_mps``)
    must be able to stop closing in on it after its reaction time within ISO 15622's
    deceleration should the car keep its speed: the gap ``rear - pos`` at least
    ``s0 + dv t_r + dv^2 / (2 b)`` with ``dv`` the closing speed (0 if the car is the
    faster).  With no ego behind it, it may."""
    rear = np.asarray(rear_m, float)[:, None]
    pos = np.asarray(ego_pos_m, float)[None, :]
    behind = pos < rear
    gap = np.where(behind, rear - pos, np.inf)
    f = np.argmin(gap, axis=1)  # the nearest ego behind each car
    g = gap[np.arange(rear.shape[0]), f]
    dv = np.maximum(np.asarray(ego_speed_mps, float)[f] - np.asarray(speed_mps, float), 0.0)
    need = standstill_m + dv * reaction_s + dv * dv / (2.0 * decel_mps2)
    return ~np.isfinite(g) | (g >= need)


class RampMerges:
    """Finds the merges of an on-ramp run, one event per ramp car: the first step at
    which it is an ego's leader (`SumoSensor.leader_ids`); and holds a car on the
    acceleration lane back while `merge_allowed` says no (its lane-change mode 0, SUMO's
    default again once it may)."""

    def __init__(self, sc: Scenario, ids: list[str], events: list[dict[str, Any]],
                 accel_start_m: float, car_length_m: float = 5.0) -> None:
        from scenarios.config.schema import vehicle_params
        from sumo_nets.netbuild import ACCEL_EDGE_ID

        self._ego_ids = ids[1:]
        self._events = events
        self._seen: set[str] = set()
        self._held: set[str] = set()
        self._lane_id = f"{ACCEL_EDGE_ID}_0"
        self._accel_start_m = float(accel_start_m)
        self._car_length_m = float(car_length_m)
        base = vehicle_params(sc)
        self._reaction_s = float(np.mean(base.actuator_delay_s) + np.mean(base.actuator_lag_s))
        self._standstill_m = float(sc.ego.standstill_gap_m)
        self._decel_mps2 = float(sc.ego.iso15622.decel_high_speed_mps2)
        #: Merges found so far, and step-decisions that held a car back.
        self.count = 0
        self.holds = 0

    def on_step(self, t_s: float, state: StringState, sensor: Any, actuator: Any) -> None:
        """After the sensor's read at SUMO time ``t_s``: a new ramp car ahead of an ego
        is a merge; then the gate for the cars on the acceleration lane."""
        for j, leader in enumerate(sensor.leader_ids.tolist()):
            if not leader or leader in self._seen or not is_ramp_car(leader):
                continue
            self._seen.add(leader)
            self.count += 1
            self._events.append({
                "time_s": round(t_s, 6), "event": MERGE_EVENT, "kind": MERGE_KIND,
                "vehicle": self._ego_ids[j], "merging": leader,
                "gap_m": round(float(state.gap_m[j + 1]), 4),
                "lane": int(sensor.lane_index(leader))})
        cars = sensor.lane_cars(self._lane_id)
        if not cars:
            return
        vids = [c[0] for c in cars]
        rear = np.array([c[1] for c in cars]) + self._accel_start_m - self._car_length_m
        ok = merge_allowed(rear, np.array([c[2] for c in cars]), state.pos_m[1:],
                           state.speed_mps[1:], self._standstill_m, self._reaction_s,
                           self._decel_mps2)
        for vid, allowed in zip(vids, ok.tolist(), strict=True):
            if not allowed and vid not in self._held:
                actuator.set_lane_change_mode(vid, LANE_CHANGE_MODE_HOLD)
                self._held.add(vid)
            elif allowed and vid in self._held:
                actuator.set_lane_change_mode(vid, LANE_CHANGE_MODE_DEFAULT)
                self._held.discard(vid)
            self.holds += not allowed

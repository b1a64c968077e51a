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


class RampMerges:
    """Finds the merges of an on-ramp run, one event per ramp car: the first step at
    which it is an ego's leader (`SumoSensor.leader_ids`)."""

    def __init__(self, ids: list[str], events: list[dict[str, Any]]) -> None:
        self._ego_ids = ids[1:]
        self._events = events
        self._seen: set[str] = set()
        #: Merges found so far.
        self.count = 0

    def on_step(self, t_s: float, state: StringState, leader_ids: np.ndarray,
                lane_index: Any) -> None:
        """After the sensor's read at SUMO time ``t_s``: a new ramp car ahead of an ego
        is a merge (``lane_index(vid)``: SUMO's lane index of a vehicle, for the event)."""
        for j, leader in enumerate(leader_ids.tolist()):
            if not leader or leader in self._seen or not is_ramp_car(leader):
                continue
            self._seen.add(leader)
            self.count += 1
            self._events.append({
                "time_s": round(t_s, 6), "event": MERGE_EVENT, "kind": MERGE_KIND,
                "vehicle": self._ego_ids[j], "merging": leader,
                "gap_m": round(float(state.gap_m[j + 1]), 4),
                "lane": int(lane_index(leader))})

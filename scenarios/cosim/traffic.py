"""Mixed traffic (``[traffic]``): the population, its detectors and SUMO's records of it.

With ``traffic.enabled`` a run is no string.  At t = 0 the lead stands
``TRAFFIC_FRONT_GAP_M`` (`scenarios.config.resolve`, 1 km) upstream of the lane drop
and a population of ``traffic.vehicles`` cars behind it, staggered over the lanes:
car ``i`` (0 the front one) is ``(i + 1) * s / lanes`` behind the lead in lane
``(lead.lane + i + 1) % lanes``, where
``s = lanes * v0 / q`` is the spacing in each lane that carries the demand ``q``
(``traffic.demand_vehicles_per_hour``) at the lead's initial speed ``v0``; every car
departs at ``v0``.  Of them ``round(penetration * vehicles)`` are HEV egos, evenly
spread from the front (`ego_slots`: ego ``j`` is car ``floor((j + 1/2) N / n)``), the
others SUMO drivers (``traffic.human_model``, sigma ``human_sigma``, tau
``human_tau_s``, speed factors as the background's).  The egos are ``ego0`` ... in that
order (front to back at the start); the lead drives its profile in its lane with lane
changes off, as in every run.  They are inserted as placed (``insertionChecks="none"``,
as a replayed platoon): SUMO's insertion margin for a car that brakes at 3.5 m/s^2
behind one that brakes at 4.5 would refuse the egos at the demand's spacing; the check
above (`population`) keeps every gap at least a human's minGap plus his headway.

The egos run the HEV plant (speed mode 0) with SUMO's default lane-change mode: SUMO's
LC2013 model decides their lane changes, the plant their speed.  Their vType
(`EGO_TYPE_ID`) tells SUMO's models what an ego brakes with (the ISO 15622 envelope's
deceleration above 20 m/s, 3.5 m/s^2) and the spacing its ACC law keeps: headway
``ego.time_gap_s`` and minGap ``ego.standstill_gap_m`` (`ego_sumo_min_gap_m`), so that
SUMO's lane-change model leaves an ego the room it needs when a human cuts in ahead of
it and when the ego itself changes lane.  With a SUMO driver's 1 s and the string's
0.5 m minGap the model let cars cut in 0.7 m ahead of a plant that answers after its
radar's latency and its actuator's lag: a few low-speed collisions per run at 80 %
penetration, measured.  Speed mode 0 ignores all of it for the egos' speed.  SUMO
counts a collision where a follower is closer than a share of its minGap
(``collisionMinGapFactor``); for the egos that share is 0, so that a collision is
bodies touching, as for the string's egos with their 0.5 m minGap.

The run directory gets ``detectors.add.xml`` (named in ``run.sumocfg``): an induction
loop on every lane `traffic.detector_offset_m` downstream of the drop, aggregated every
``detector_period_s`` into ``detectors.xml``, and SUMO's lane-change output
``lanechanges.xml`` (an option of the command, as SUMO's other outputs).  Both are read
at the end of the run (`read_detectors`, `read_lane_changes`).  (Replaying
``run.sumocfg`` with SUMO rewrites ``detectors.xml``.)
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from acc_ctrl.errors import ConfigError
from acc_ctrl.params import VehicleParams
from scenarios.config.resolve import lead_start_pos_m
from scenarios.config.schema import Scenario

#: vTypes of the mixed-traffic egos and of the human drivers.
EGO_TYPE_ID = "ego_mixed"
HUMAN_TYPE_ID = "human"
#: SUMO's car-following model of each ``traffic.human_model``.
HUMAN_MODELS = {"krauss": "Krauss", "idm": "IDM"}
#: What SUMO's models are told an ego brakes with: ISO 15622's deceleration limit above
#: 20 m/s (comfortable), and a car's full braking (emergency), m/s^2.
EGO_DECEL_MPS2 = 3.5
EGO_EMERGENCY_DECEL_MPS2 = 9.0
#: ... and accelerates with (ISO 15622's limit), m/s^2.
EGO_ACCEL_MPS2 = 2.0
#: SUMO's default minGap of the humans, m, and their length (SUMO's passenger car).
HUMAN_MIN_GAP_M = 2.5
HUMAN_LENGTH_M = 5.0
#: Files of the run directory.
ADDITIONAL_FILE = "detectors.add.xml"
DETECTOR_OUTPUT = "detectors.xml"
LANE_CHANGE_OUTPUT = "lanechanges.xml"
#: Id prefix of the throughput loops (one per lane after the drop).
DETECTOR_PREFIX = "throughput_"
#: Colour of the humans in sumo-gui.
HUMAN_COLOUR = "0.6,0.6,0.6"


def ego_sumo_min_gap_m(sc: Scenario) -> float:
    """SUMO's minGap of a mixed-traffic ego: its ACC law's standstill gap, m (SUMO's
    ``getLeader`` reports gaps without it; the sensor adds it back)."""
    return float(sc.ego.standstill_gap_m)


def lane_spacing_m(sc: Scenario, speed_mps: float) -> float:
    """Front-to-front spacing of the population in each lane, m: ``lanes * v0 / q``."""
    q_per_s = sc.traffic.demand_vehicles_per_hour / 3600.0
    return sc.road.lanes * speed_mps / q_per_s


def ego_slots(sc: Scenario) -> np.ndarray:
    """Which cars of the population (0 = the front one) are HEV egos, in order."""
    n_all, n = sc.traffic.vehicles, sc.ego.count
    if n <= 0:
        return np.zeros(0, dtype=int)
    return np.floor((np.arange(n) + 0.5) * n_all / n).astype(int)


def lead_start_m(sc: Scenario) -> float:
    """The lead's start: as set, or 1 km upstream of the drop (`lead_start_pos_m`), m."""
    return lead_start_pos_m(sc)


def population_lanes(sc: Scenario) -> np.ndarray:
    """The departure lane of each car of the population, front car first."""
    return (sc.lead.lane + np.arange(sc.traffic.vehicles) + 1) % sc.road.lanes


def string_start_lanes(sc: Scenario) -> dict[str, int]:
    """The departure lane of the lead and of each ego (``ego0`` the front one)."""
    lanes = population_lanes(sc)[ego_slots(sc)]
    return {"lead": int(sc.lead.lane), **{f"ego{j}": int(x) for j, x in enumerate(lanes)}}


def lane_records(lane_changes: list[dict[str, Any]], vehicles: set[str]) -> list[dict[str, Any]]:
    """SUMO's lane changes (`read_lane_changes`) of ``vehicles`` as ``lane_changed``
    records (``vehicle``, ``time_s``, ``from_lane``, ``to_lane``: lane indices, 0 the
    rightmost, on every edge of the road), in time order."""
    def index(lane_id: str) -> int | None:
        tail = lane_id.rsplit("_", 1)[-1]
        return int(tail) if tail.isdigit() else None

    out = []
    for c in lane_changes:
        to = index(str(c.get("to", "")))
        if c.get("vehicle") in vehicles and to is not None:
            out.append({"event": "lane_changed", "vehicle": c["vehicle"],
                        "time_s": float(c["time_s"]), "from_lane": index(str(c.get("from", ""))),
                        "to_lane": to})
    return sorted(out, key=lambda r: r["time_s"])


def population(sc: Scenario, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Lane positions (m, front bumpers) and lanes of the population, front car first.

    `ConfigError` where the demand is too dense to insert at ``speed_mps`` (the gap
    in a lane below a human's minGap plus ``human_tau_s`` of travel) or the last car
    would start off the road."""
    lanes = sc.road.lanes
    s = lane_spacing_m(sc, speed_mps)
    need = HUMAN_LENGTH_M + HUMAN_MIN_GAP_M + sc.traffic.human_tau_s * speed_mps
    if s < need:
        q_max = lanes * speed_mps * 3600.0 / need
        raise ConfigError("traffic.demand_vehicles_per_hour", sc.traffic.demand_vehicles_per_hour,
                          f"too dense to insert at {speed_mps:g} m/s over {lanes} lanes "
                          f"(at most {q_max:.0f} vehicles/h)")
    i = np.arange(sc.traffic.vehicles)
    pos = lead_start_m(sc) - (i + 1) * s / lanes
    lane = population_lanes(sc)
    if pos[-1] < HUMAN_LENGTH_M + 1.0:
        raise ConfigError("traffic.vehicles", sc.traffic.vehicles,
                          f"the population needs {lead_start_m(sc) - pos[-1] + 6:.0f} m "
                          f"behind the lead, the road gives {lead_start_m(sc):.0f} m")
    return pos, lane


def check_egos_stay(sc: Scenario, road_length_m: float, ego_front_m: float,
                    end_margin_m: float) -> None:
    """No ego may reach the road's end within the run (the egos are the run's arrays
    from start to end): the front ego at the larger of its set speed and the road's
    limit, 10 % above it, must stay ``end_margin_m`` short of the end."""
    if sc.ego.count == 0:
        return
    v = 1.1 * max(sc.ego.set_speed_mps, sc.road.speed_limit_mps)
    reach = ego_front_m + v * sc.simulation.duration_s
    if reach > road_length_m - end_margin_m:
        raise ConfigError("simulation.duration_s", sc.simulation.duration_s,
                          f"the front ego could reach the {road_length_m:.0f} m road's end "
                          f"(from {ego_front_m:.0f} m at up to {v:.1f} m/s); shorten the run "
                          "or move traffic.drop_start_m back")


def write_population(sc: Scenario, root: ET.Element, route_id: str, ego_params: VehicleParams,
                     speed_mps: float) -> tuple[list[str], list[float]]:
    """The vTypes, the lead and the population into the route file's ``root``; returns
    the string's ids (lead, then the egos front to back) and their lane positions."""
    t = sc.traffic
    from scenarios.cosim.routes import (
        BG_SPEED_FACTOR_CLIP,
        EGO_COLOURS,
        STRING_MAX_SPEED_MPS,
    )

    ego_len = round(float(np.mean(ego_params.length_m)), 3)

    ET.SubElement(
        root, "vType", id=EGO_TYPE_ID, vClass="passenger", length=f"{ego_len}",
        minGap=f"{ego_sumo_min_gap_m(sc):g}", accel=f"{EGO_ACCEL_MPS2}",
        decel=f"{EGO_DECEL_MPS2}", emergencyDecel=f"{EGO_EMERGENCY_DECEL_MPS2}", sigma="0",
        tau=f"{sc.ego.time_gap_s:g}", collisionMinGapFactor="0",
        maxSpeed=f"{STRING_MAX_SPEED_MPS:g}", speedFactor="1",
        color=EGO_COLOURS[sc.ego.controller])
    lo, hi = BG_SPEED_FACTOR_CLIP
    bg = sc.background
    ET.SubElement(
        root, "vType", id=HUMAN_TYPE_ID, vClass="passenger",
        carFollowModel=HUMAN_MODELS[t.human_model], sigma=f"{t.human_sigma}",
        tau=f"{t.human_tau_s}", length=f"{HUMAN_LENGTH_M}", minGap=f"{HUMAN_MIN_GAP_M}",
        speedFactor=f"normc({bg.speed_factor_mean},{bg.speed_factor_std},{lo},{hi})",
        color=HUMAN_COLOUR)
    lead_pos = lead_start_m(sc)
    ET.SubElement(root, "vehicle", id="lead", type="lead", route=route_id, depart="0",
                  departPos=f"{lead_pos:.3f}", departSpeed=f"{speed_mps:.4f}",
                  departLane=str(sc.lead.lane), insertionChecks="none")
    pos, lane = population(sc, speed_mps)
    is_ego = np.zeros(t.vehicles, dtype=bool)
    is_ego[ego_slots(sc)] = True
    ids, positions = ["lead"], [lead_pos]
    j = h = 0
    for i in range(t.vehicles):
        if is_ego[i]:
            vid, vtype = f"ego{j}", EGO_TYPE_ID
            ids.append(vid)
            positions.append(float(pos[i]))
            j += 1
        else:
            vid, vtype = f"h{h}", HUMAN_TYPE_ID
            h += 1
        ET.SubElement(root, "vehicle", id=vid, type=vtype, route=route_id, depart="0",
                      departPos=f"{pos[i]:.3f}", departSpeed=f"{speed_mps:.4f}",
                      departLane=str(int(lane[i])), insertionChecks="none")
    return ids, positions


def detector_lane_pos_m(sc: Scenario, edge_starts_m: tuple[float, ...]) -> float:
    """The throughput loops' position on the edge after the drop, m."""
    return sc.traffic.drop_start_m + sc.traffic.detector_offset_m - edge_starts_m[-1]


def write_detectors(sc: Scenario, work_dir: Path, edge_ids: list[str],
                    edge_starts_m: tuple[float, ...]) -> Path:
    """``detectors.add.xml``: an induction loop on every lane after the drop."""
    root = ET.Element("additional")
    pos = detector_lane_pos_m(sc, edge_starts_m)
    for lane in range(sc.traffic.lanes_after_drop):
        ET.SubElement(root, "inductionLoop", id=f"{DETECTOR_PREFIX}{lane}",
                      lane=f"{edge_ids[-1]}_{lane}", pos=f"{pos:.2f}",
                      period=f"{sc.traffic.detector_period_s:g}", file=DETECTOR_OUTPUT)
    ET.indent(root)
    path = work_dir / ADDITIONAL_FILE
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


def read_detectors(path: Path) -> dict[str, Any]:
    """SUMO's induction-loop output: per interval ``begin_s``, ``end_s`` and the vehicles
    counted on all the loops (``count``, SUMO's ``nVehContrib`` summed over the lanes);
    ``per_lane`` the counts of each loop.  Empty lists without the file."""
    out: dict[str, Any] = {"begin_s": [], "end_s": [], "count": [], "per_lane": {}}
    if not path.is_file():
        return out
    by_interval: dict[tuple[float, float], int] = {}
    for el in ET.parse(path).getroot().iter("interval"):
        key = (float(el.get("begin", "nan")), float(el.get("end", "nan")))
        n = int(float(el.get("nVehContrib", "0")))
        by_interval[key] = by_interval.get(key, 0) + n
        out["per_lane"].setdefault(el.get("id", ""), []).append(n)
    for (b, e), n in sorted(by_interval.items()):
        out["begin_s"].append(b)
        out["end_s"].append(e)
        out["count"].append(n)
    return out


def read_lane_changes(path: Path) -> list[dict[str, Any]]:
    """SUMO's lane-change output: one dict per change (``vehicle``, ``time_s``, ``from``,
    ``to``, ``reason``, ``speed_mps``, ``pos_m``); empty without the file."""
    if not path.is_file():
        return []
    out = []
    for el in ET.parse(path).getroot().iter("change"):
        out.append({"vehicle": el.get("id", ""), "time_s": float(el.get("time", "nan")),
                    "from": el.get("from", ""), "to": el.get("to", ""),
                    "reason": el.get("reason", ""),
                    "speed_mps": float(el.get("speed", "nan")),
                    "pos_m": float(el.get("pos", "nan"))})
    return out

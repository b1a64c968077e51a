"""The SUMO route file of a run: vehicle types, the string, the background traffic.

Every number SUMO is given is named here.  The string (lead, then the egos) departs
at t = 0 in the lead's lane, each ego ``initial_gap_m`` behind the one ahead; the
background is spread, seeded, over the other lanes around the string.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from acc_ctrl.errors import ConfigError
from acc_ctrl.params import VehicleParams
from scenarios.config.controllers import CONTROLLERS, controller_kind
from scenarios.config.resolve import (
    delay_bounds_s,
    departure_gaps_m,
    ego_speeds0_mps,
    lead_start_pos_m,
)
from scenarios.config.schema import Scenario, vehicle_params

#: The one route of a run (the network is a single edge).
ROUTE_ID = "road"
#: vClass of the lead and egos when the platoon lane is reserved for them.
PLATOON_VCLASS = "custom1"
#: SUMO's minGap of plant-driven egos: the ACC law owns the spacing; SUMO's radar
#: (getLeader) reports distances without it, the sensor adds it back.
EGO_MIN_GAP_M = 0.5
#: Plant-driven egos: limits SUMO would apply to a speed change, set far beyond any car
#: (speed mode 0 ignores them; this keeps them out of insertion checks too), m/s^2.
PLANT_EGO_ACCEL_LIMIT_MPS2 = 20.0
#: vType ``maxSpeed`` of the string, m/s: never the binding limit (the road's is).
STRING_MAX_SPEED_MPS = 70.0
#: The last ego must start at least this far from the road's start, m.
ROAD_START_CLEARANCE_M = 1.0
#: Background vehicles: clip of their speed-factor distribution (SUMO's ``normc``).
BG_SPEED_FACTOR_CLIP = (0.5, 1.6)
#: Background placement: never closer to the road's start / end than these, m.
BG_START_MIN_M = 5.0
BG_END_MARGIN_M = 50.0
#: Share of ``background.spread_m`` placed behind the last ego.
BG_BEHIND_SHARE = 0.25
#: Free space of a background slot that the seeded jitter may not use (a car and gap), m.
BG_SLOT_RESERVE_M = 12.0
#: A lead faster than the road's limit times this is rejected.
SPEED_LIMIT_TOLERANCE = 1.3
#: The lead must end this far short of the road's end, m.
ROAD_END_MARGIN_M = 20.0
#: Colours (r,g,b in [0, 1]) in sumo-gui, by role: the lead red, background cars grey
#: (on sumo-gui's black lanes), the cut-in car orange.
COLOURS = {"lead": "1,0,0", "background": "0.6,0.6,0.6", "cutter": "1,0.5,0"}
#: The egos' colour by controller: our HEV plant blue (SMC) or violet (PID), SUMO's
#: own models in greens.
EGO_COLOURS = {"smc": "0,0.6,1", "pid": "0.7,0.3,1", "sumo-acc": "0,0.8,0.3",
               "sumo-cacc": "0.6,1,0.2", "idm": "0,0.5,0.25", "krauss": "0.7,0.9,0.6"}
assert set(EGO_COLOURS) == set(CONTROLLERS), "a colour for every controller kind"


def ego_vehicle_params(sc: Scenario, rng: np.random.Generator) -> VehicleParams:
    """Per-ego parameters: the nominal vehicle, spread by ``[ego.heterogeneity]`` (seeded),
    with ``[ego.per_ego]``'s actuator lags and delays where given."""
    base = vehicle_params(sc)
    n = max(sc.ego.count, 1)
    het = sc.ego.heterogeneity
    mass = np.full(n, float(base.mass_kg))
    lag = np.full(n, float(base.actuator_lag_s))
    delay = np.full(n, float(base.actuator_delay_s))
    if het.mass_rel_std > 0:
        mass = mass * (1.0 + het.mass_rel_std * np.clip(rng.standard_normal(n), -3, 3))
    if het.lag_rel_std > 0:
        lag = lag * (1.0 + het.lag_rel_std * np.clip(rng.standard_normal(n), -3, 3))
    bounds = delay_bounds_s(sc)
    if bounds is not None:
        h = sc.simulation.plant_substep_s
        # Sub-step multiples inside the bounds (round() could step outside them).
        lo = math.ceil(bounds[0] / h - 1e-9)
        hi = math.floor(bounds[1] / h + 1e-9)
        if hi < lo:
            raise ConfigError(
                "ego.heterogeneity.delay_max_s", bounds[1],
                f"no multiple of plant_substep_s ({h} s) in [delay_min_s, delay_max_s]",
            )
        delay = rng.integers(lo, hi + 1, size=n) * h
    # Each ego's own lag and delay (``[ego.per_ego]``, e.g. a calibrated platoon), after
    # the draws so that the generator's stream stays as it was.
    own = sc.ego.per_ego
    if own.actuator_lag_s:
        lag = np.asarray(own.actuator_lag_s, float)
    if own.actuator_delay_s:
        delay = np.asarray(own.actuator_delay_s, float)
    meq_ratio = float(base.equivalent_mass_kg) / float(base.mass_kg)
    out = base.broadcast(n)
    if sc.ego.lengths_per_ego_m:  # per-ego lengths (a replayed measured platoon)
        out = dataclasses.replace(out, length_m=np.asarray(sc.ego.lengths_per_ego_m, float))
    return dataclasses.replace(
        out, mass_kg=mass, equivalent_mass_kg=mass * meq_ratio, actuator_lag_s=lag,
        actuator_delay_s=delay,
    )


def ego_lengths_m(sc: Scenario, ego_params: VehicleParams) -> np.ndarray:
    """Each ego's length, m (``(n_egos,)``)."""
    n = sc.ego.count
    return np.broadcast_to(np.asarray(ego_params.length_m, float), (max(n, 1),))[:n]


def check_against_road(
    sc: Scenario, road_length_m: float, speed_limit_mps: float, lead_start_m: float
) -> None:
    """Reject scenarios the road cannot hold: too fast for the limit, or too long."""
    from scenarios.config.profiles import profile_distance_m, profile_max_speed

    vmax = profile_max_speed(sc.lead.profile, sc.simulation.duration_s, sc.base_dir)
    if vmax > speed_limit_mps * SPEED_LIMIT_TOLERANCE + 1e-9:
        raise ConfigError(
            "lead.profile", round(vmax, 2),
            f"lead faster than the road allows ({speed_limit_mps:.1f} m/s limit, +30 % tolerance)",
        )
    dist = profile_distance_m(sc.lead.profile, sc.simulation.duration_s, sc.base_dir)
    if lead_start_m >= road_length_m - ROAD_END_MARGIN_M:
        raise ConfigError(
            "lead.start_pos_m", lead_start_m, f"beyond the {road_length_m:.0f} m road"
        )
    if lead_start_m + dist > road_length_m - ROAD_END_MARGIN_M:
        raise ConfigError(
            "simulation.duration_s", sc.simulation.duration_s,
            f"the lead would drive {dist:.0f} m from {lead_start_m:.0f} m and leave the "
            f"{road_length_m:.0f} m road",
        )


def ego_type_ids(sc: Scenario) -> list[str]:
    """The vType of each ego: ``ego`` for all, or ``ego0`` ... (one each) where
    ``ego.lengths_per_ego_m`` gives per-ego lengths or ``ego.per_ego.vtype`` per-ego
    vType attributes."""
    if sc.ego.lengths_per_ego_m or sc.ego.per_ego.vtype:
        return [f"ego{i}" for i in range(sc.ego.count)]
    return ["ego"] * sc.ego.count


def ego_vtype_attributes(sc: Scenario) -> list[dict[str, str]]:
    """Each ego's own vType attributes (``ego.per_ego.vtype``; empty tables without),
    written so that SUMO reads back the same doubles."""
    tables = sc.ego.per_ego.vtype or ()
    out = [{k: repr(float(v)) for k, v in t.values} for t in tables]
    return out + [{} for _ in range(sc.ego.count - len(out))]


def ego_min_gaps_m(sc: Scenario) -> np.ndarray:
    """SUMO's minGap of each SUMO-driven ego (``(n_egos,)``, m): ``ego.standstill_gap_m``
    unless ``ego.per_ego.vtype`` gives the ego its own."""
    return np.array([float(a.get("minGap", sc.ego.standstill_gap_m))
                     for a in ego_vtype_attributes(sc)])


def _vtypes(sc: Scenario, root: ET.Element, ego_params: VehicleParams) -> None:
    lead = sc.lead
    vclass = PLATOON_VCLASS if sc.road.reserved_lane else "passenger"
    max_speed = f"{STRING_MAX_SPEED_MPS:g}"
    ET.SubElement(
        root, "vType", id="lead", vClass=vclass, sigma="0", accel=f"{lead.accel_mps2}",
        decel=f"{lead.decel_mps2}", emergencyDecel=f"{lead.emergency_decel_mps2}",
        length=f"{lead.length_m}", maxSpeed=max_speed, speedFactor="1", color=COLOURS["lead"],
    )
    kind = controller_kind(sc.ego.controller)
    ego = sc.ego
    ego_len = round(float(np.mean(ego_params.length_m)), 3)
    common: dict[str, str] = dict(vClass=vclass, length=f"{ego_len}", maxSpeed=max_speed,
                                  speedFactor="1")
    if kind.plant_driven and sc.road.on_ramp.enabled:
        # An on-ramp: what SUMO's lane-change model judges a merge ahead of an ego by
        # (`scenarios.cosim.ramp.ego_vtype_attributes`); speed mode 0 ignores it.
        from scenarios.cosim.ramp import ego_vtype_attributes as ramp_ego_vtype

        ego_attrs = dict(id="ego", color=EGO_COLOURS[kind.name], **ramp_ego_vtype(sc),
                         **common)
    elif kind.plant_driven:
        # SUMO only moves these: the plant owns speed, SUMO's safety model is disabled;
        # tau = one step lets SUMO insert them at the small gaps of a tight string.
        limit = f"{PLANT_EGO_ACCEL_LIMIT_MPS2:g}"
        ego_attrs = dict(
            id="ego", sigma="0", accel=limit, decel=limit, emergencyDecel=limit,
            minGap=f"{EGO_MIN_GAP_M}", color=EGO_COLOURS[kind.name],
            tau=f"{sc.simulation.step_length_s}", **common,
        )
    else:
        # speedDev 0: speedFactor="1" alone is only the mean of the factor SUMO draws for
        # each car, and the models' desired speed is the limit times that factor.
        attrs: dict[str, str] = dict(
            carFollowModel=str(kind.sumo_model), tau=f"{ego.time_gap_s}",
            minGap=f"{ego.standstill_gap_m}", sigma="0", color=EGO_COLOURS[kind.name],
            speedDev="0", **kind.vtype, **common,
        )
        if kind.sumo_model == "CACC":
            attrs["tauCACCToACC"] = f"{ego.time_gap_s}"
        ego_attrs = {"id": "ego", **attrs}
    if ego.lengths_per_ego_m or ego.per_ego.vtype:
        lengths = [f"{x:g}" for x in ego.lengths_per_ego_m] or [ego_attrs["length"]] * ego.count
        for tid, length, own in zip(ego_type_ids(sc), lengths, ego_vtype_attributes(sc),
                                    strict=True):
            ET.SubElement(root, "vType", attrib={**ego_attrs, "id": tid, "length": length,
                                                 **own})
    else:
        ET.SubElement(root, "vType", attrib=ego_attrs)
    bg = sc.background
    lo, hi = BG_SPEED_FACTOR_CLIP
    ET.SubElement(
        root, "vType", id="bg", vClass="passenger", sigma=f"{bg.sigma}",
        speedFactor=f"normc({bg.speed_factor_mean},{bg.speed_factor_std},{lo},{hi})",
        color=COLOURS["background"],
    )
    ET.SubElement(root, "vType", id="cutter", vClass="passenger", sigma="0",
                  color=COLOURS["cutter"])


def write_routes(
    sc: Scenario,
    path: Path,
    edges: list[str],
    ego_params: VehicleParams,
    rng: np.random.Generator,
    road_length_m: float,
    lead_speed0_mps: float,
) -> tuple[list[str], np.ndarray]:
    """Write the SUMO route file; return the string's ids and departure positions (m)."""
    root = ET.Element("routes")
    _vtypes(sc, root, ego_params)
    ET.SubElement(root, "route", id=ROUTE_ID, edges=" ".join(edges))
    v0 = lead_speed0_mps
    if sc.traffic.enabled:  # mixed traffic: the population instead of string and background
        from scenarios.cosim.traffic import write_population

        ids, pos = write_population(sc, root, ROUTE_ID, ego_params, v0)
        ET.indent(root)
        ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
        return ids, np.asarray(pos)
    ids, pos = departure_positions_m(sc, ego_params, v0)
    lane_s = str(sc.lead.lane)
    types = ["lead", *ego_type_ids(sc)]
    speeds = [v0, *ego_speeds0_mps(sc)] if sc.ego.initial_speeds_mps else [v0] * len(ids)
    # Measured positions and speeds (a replayed platoon) are inserted as measured: SUMO's
    # own models would refuse a follower closer than their equilibrium at that speed.
    # So is a string that shows SUMO its ACC's time gap (an on-ramp).
    extra = {"insertionChecks": "none"} \
        if sc.ego.initial_gaps_m or sc.road.on_ramp.enabled else {}
    lanes = [lane_s] * len(ids)
    join = joiner(sc)
    if join is not None:  # the joiner departs beside the string
        lanes[join[0] + 1] = str(join[1])
    for vid, p, vtype, v, lane in zip(ids, pos, types, speeds, lanes, strict=True):
        ET.SubElement(
            root, "vehicle", id=vid, type=vtype, route=ROUTE_ID,
            depart="0", departPos=f"{p:.3f}", departSpeed=f"{v:.4f}", departLane=lane,
            attrib=extra if vid != "lead" else {},
        )
    _background(sc, root, rng, road_length_m, pos, v0)
    if sc.road.on_ramp.enabled:  # the ramp's drivers and their route
        from scenarios.cosim.ramp import write_ramp_flow

        write_ramp_flow(sc, root, edges)
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return ids, np.asarray(pos)


def adjacent_lane(sc: Scenario) -> int:
    """The lane next to the lead's: its lane + 1, or - 1 from the last lane."""
    lane = sc.lead.lane
    return lane + 1 if lane + 1 < sc.road.lanes else lane - 1


def joiner(sc: Scenario) -> tuple[int, int] | None:
    """A ``join``'s joiner: its ego index and the lane it departs in (``from_lane``, else
    `adjacent_lane`); None without a join."""
    for m in sc.manoeuvre:
        if m.kind == "join":
            return (m.ego_index or 0,
                    m.from_lane if m.from_lane is not None else adjacent_lane(sc))
    return None


def departure_positions_m(sc: Scenario, ego_params: VehicleParams,
                          lead_speed0_mps: float) -> tuple[list[str], list[float]]:
    """The string's ids and lane positions (m) at t = 0: each ego ``initial_gap_m`` behind
    the one ahead.  A join's joiner (`joiner`) departs in its own lane at its gap behind
    its string predecessor, beside the ego behind it, and the string closes up without
    it (the ego behind starts at its gap behind that predecessor).  `ConfigError` if the
    last ego would start off the road."""
    lead, ego = sc.lead, sc.ego
    v0 = lead_speed0_mps
    ids = ["lead"]
    gaps = departure_gaps_m(sc, v0)
    start = lead_start_pos_m(sc, v0, float(np.mean(ego_params.length_m)))
    pos = [start]
    front = start
    prev_len = lead.length_m
    join = joiner(sc)
    rear = np.inf  # the back of the rearmost ego
    for i in range(ego.count):
        ids.append(f"ego{i}")
        length = float(np.asarray(ego_params.length_m).reshape(-1)[i % max(ego.count, 1)])
        if join is not None and i == join[0]:  # beside the string: nobody behind it
            pos.append(front - prev_len - float(gaps[i]))
            rear = min(rear, pos[-1] - length)
            continue
        front = front - prev_len - float(gaps[i])
        pos.append(front)
        prev_len = length
        rear = min(rear, front - prev_len)
    if ego.count and rear < ROAD_START_CLEARANCE_M:
        raise ConfigError(
            "lead.start_pos_m", start,
            f"too close to the road start for {ego.count} egos "
            f"(needs >= {start - rear + ROAD_START_CLEARANCE_M:.0f} m)",
        )
    return ids, pos


def _background(sc: Scenario, root: ET.Element, rng: np.random.Generator,
                road_length_m: float, pos: list[float], v0: float) -> None:
    """Seeded background vehicles on the other lanes around the string, and the inflow."""
    bg = sc.background
    lanes = sc.road.lanes
    other_lanes = [k for k in range(lanes) if k != sc.lead.lane] or [sc.lead.lane]
    if bg.count:
        bg_start = max(BG_START_MIN_M, pos[-1] - BG_BEHIND_SHARE * bg.spread_m)
        bg_stop = min(road_length_m - BG_END_MARGIN_M,
                      bg_start + bg.spread_m + (pos[0] - pos[-1]))
        per_lane = np.array_split(np.arange(bg.count), len(other_lanes))
        k = 0
        for lane, members in zip(other_lanes, per_lane, strict=True):
            n = len(members)
            if n == 0:
                continue
            slots = np.linspace(bg_start, bg_stop, n, endpoint=False)
            spacing = (bg_stop - bg_start) / n
            jitter = rng.uniform(0.0, max(spacing - BG_SLOT_RESERVE_M, 0.0), size=n)
            for s in slots + jitter:
                ET.SubElement(
                    root, "vehicle", id=f"bg{k}", type="bg", route=ROUTE_ID, depart="0",
                    departPos=f"{s:.2f}", departSpeed=f"{v0:.3f}", departLane=str(lane),
                )
                k += 1
    if bg.vehicles_per_hour > 0:
        ET.SubElement(
            root, "flow", id="bgflow", type="bg", route=ROUTE_ID, begin="0",
            end=f"{sc.simulation.duration_s}", vehsPerHour=f"{bg.vehicles_per_hour}",
            departLane="free" if not sc.road.reserved_lane else str(other_lanes[0]),
            departSpeed="max", departPos="base",
        )

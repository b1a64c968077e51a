"""Values a scenario leaves to the tool, computed from the rest of the scenario.

A scenario file may leave out the lead's start position, its initial speed and the
egos' initial gap (None in the `Scenario`); these functions give the values a run
uses.  They are pure (no SUMO, no road): the co-simulation and the written
``scenario.toml`` (`Scenario.resolved`, `Scenario.to_dict`) use the same ones.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from scenarios.config.controllers import controller_kind
from scenarios.config.schema import Scenario, vehicle_params
from scenarios.config.sensors import sensor_latency_s, sensor_update_period_s

#: Space left ahead of the whole string when the lead's start is chosen, m.
LEAD_START_MARGIN_M = 100.0
#: SUMO refuses to insert a car-following model at exactly its equilibrium gap
#: (rounding makes the insertion speed look unsafe): SUMO-driven egos get this slack, m.
SUMO_INSERTION_SLACK_M = 0.5
#: The lead never starts closer to the road's start than this, m.
LEAD_START_MIN_M = 300.0
#: Mixed traffic (``traffic.enabled``): the lead's automatic start is this far upstream
#: of the lane drop, m (`scenarios.cosim.traffic`).
TRAFFIC_FRONT_GAP_M = 1000.0


def initial_lead_speed_mps(sc: Scenario) -> float:
    """The lead's speed at t = 0: as set, or its profile's first value (m/s)."""
    from scenarios.config.profiles import sample_profile

    if sc.lead.initial_speed_mps is not None:
        return float(sc.lead.initial_speed_mps)
    return float(sample_profile(sc.lead.profile, np.zeros(1), sc.base_dir).speed_mps[0])


def initial_gap_m(sc: Scenario, speed_mps: float | None = None) -> float:
    """Initial bumper-to-bumper gap of every ego: as set, or the desired gap at ``speed_mps``.

    ``speed_mps`` defaults to the lead's initial speed (the string starts at it).
    """
    from acc_ctrl.spacing import SpacingPolicy

    e = sc.ego
    if e.initial_gap_m is not None:
        return float(e.initial_gap_m)
    v = initial_lead_speed_mps(sc) if speed_mps is None else speed_mps
    policy = SpacingPolicy(standstill_gap_m=e.standstill_gap_m, time_gap_s=e.time_gap_s)
    return float(policy.desired_gap_m(v))


def departure_gap_m(sc: Scenario, speed_mps: float | None = None) -> float:
    """The gap each ego departs at: `initial_gap_m`, plus `SUMO_INSERTION_SLACK_M` for
    egos that SUMO's own models drive."""
    gap = initial_gap_m(sc, speed_mps)
    if not controller_kind(sc.ego.controller).plant_driven:
        gap += SUMO_INSERTION_SLACK_M
    return gap


def departure_gaps_m(sc: Scenario, speed_mps: float | None = None) -> np.ndarray:
    """The gap (m) each ego departs at, ``ego0`` first: ``ego.initial_gaps_m`` as given
    (a replayed platoon's measured gaps, no slack), else `departure_gap_m` for all (with
    per-ego time or standstill gaps ``[ego.per_ego]`` and no ``ego.initial_gap_m``: each
    ego's own desired gap at the speed)."""
    if sc.ego.initial_gaps_m:
        return np.asarray(sc.ego.initial_gaps_m, float)
    law = ego_law(sc)
    if sc.ego.initial_gap_m is None and np.ndim(law["time_gap_s"]) + np.ndim(
            law["standstill_gap_m"]) > 0:
        v = initial_lead_speed_mps(sc) if speed_mps is None else speed_mps
        gaps = law["standstill_gap_m"] + law["time_gap_s"] * max(float(v), 0.0)
        return np.broadcast_to(np.asarray(gaps, float), (sc.ego.count,)).copy()
    return np.full(sc.ego.count, departure_gap_m(sc, speed_mps))


#: The ACC law's parameters an ego may have of its own, and the scalar each defaults to.
LAW_FIELDS = ("time_gap_s", "standstill_gap_m", "gap_gain_per_s", "speed_gain")
#: ``speed_gain``'s value without ``ego.per_ego.speed_gain``: the law tracks the
#: leader's speed (`acc_ctrl.spacing.AccParams`).
DEFAULT_SPEED_GAIN = 1.0


def ego_law(sc: Scenario) -> dict[str, float | np.ndarray]:
    """The egos' ACC-law parameters: a float where every ego has the scalar setting,
    an array ``(count,)`` where ``[ego.per_ego]`` gives each its own."""
    e = sc.ego
    scalars = {"time_gap_s": e.time_gap_s, "standstill_gap_m": e.standstill_gap_m,
               "gap_gain_per_s": e.gap_gain_per_s, "speed_gain": DEFAULT_SPEED_GAIN}
    given = e.per_ego.given()
    return {name: (np.asarray(given[name], float) if name in given else float(scalars[name]))
            for name in LAW_FIELDS}


def uniform_law(sc: Scenario) -> dict[str, float] | None:
    """`ego_law` as floats when every ego has the same values, and the same actuator
    lag and delay where ``[ego.per_ego]`` gives them (one linear model for the string:
    its ``Gamma``), else None."""
    out: dict[str, float] = {}
    for name in ("actuator_lag_s", "actuator_delay_s"):
        a = np.asarray(getattr(sc.ego.per_ego, name), float)
        if a.size and np.ptp(a) > 0.0:
            return None
    for name, v in ego_law(sc).items():
        a = np.atleast_1d(np.asarray(v, float))
        if a.size and np.ptp(a) > 0.0:
            return None
        out[name] = float(a[0])
    return out


def ego_speeds0_mps(sc: Scenario) -> np.ndarray:
    """Each ego's speed at t = 0 (m/s), ``ego0`` first: ``ego.initial_speeds_mps``, else
    the lead's initial speed."""
    if sc.ego.initial_speeds_mps:
        return np.asarray(sc.ego.initial_speeds_mps, float)
    return np.full(sc.ego.count, initial_lead_speed_mps(sc))


def ego_length_m(sc: Scenario) -> float:
    """The egos' (mean) vehicle length in m."""
    return float(np.mean(vehicle_params(sc).length_m))


def lead_start_pos_m(sc: Scenario, speed_mps: float | None = None,
                     ego_length: float | None = None) -> float:
    """The lead's departure position: as set, or just ahead of the whole string.

    The automatic position leaves `LEAD_START_MARGIN_M` behind the last ego and is
    at least `LEAD_START_MIN_M`; in mixed traffic it is `TRAFFIC_FRONT_GAP_M` upstream
    of the lane drop.
    """
    if sc.lead.start_pos_m is not None:
        return float(sc.lead.start_pos_m)
    if sc.traffic.enabled:  # mixed traffic: the population's front near the drop
        return float(sc.traffic.drop_start_m - TRAFFIC_FRONT_GAP_M)
    length = ego_length_m(sc) if ego_length is None else ego_length
    if sc.ego.initial_gaps_m or sc.ego.lengths_per_ego_m or sc.ego.per_ego.given():
        each = sc.ego.lengths_per_ego_m
        lengths = np.asarray(each, float) if each else length
        string_m = float(np.sum(departure_gaps_m(sc, speed_mps) + lengths))
    else:
        string_m = sc.ego.count * (departure_gap_m(sc, speed_mps) + length)
    return max(LEAD_START_MIN_M, string_m + LEAD_START_MARGIN_M)


def grade_smoothing_m(sc: Scenario) -> float | None:
    """Length (m) over which the grade under a car is averaged; None: the car's own length."""
    v = sc.road.grade_smoothing_m
    return None if v is None else float(v)


def delay_bounds_s(sc: Scenario) -> tuple[float, float] | None:
    """``[ego.heterogeneity]`` actuator-delay bounds (s), or None for no spread."""
    het = sc.ego.heterogeneity
    if het.delay_min_s is None or het.delay_max_s is None:
        return None
    return float(het.delay_min_s), float(het.delay_max_s)


def resolved(sc: Scenario) -> Scenario:
    """The scenario with every value the tool would choose filled in.

    ``lead.initial_speed_mps``, ``ego.initial_gap_m``, ``lead.start_pos_m`` and the
    radar's ``update_period_s`` and ``latency_s`` take the values of the functions
    above (those a run uses), and a relative ``road.csv`` and a trace's
    ``lead.profile.csv`` become absolute.  ``road.grade_smoothing_m`` stays None (each
    car's own length: not one number) and so do the heterogeneity delay bounds without
    a spread.
    Idempotent; a resolved scenario loads and runs the same as the one it came from.
    ``resolved(sc).to_dict()`` is what a run writes to ``scenario.toml``.
    """
    lead = dataclasses.replace(sc.lead, initial_speed_mps=initial_lead_speed_mps(sc),
                               start_pos_m=lead_start_pos_m(sc))
    ego = dataclasses.replace(sc.ego, initial_gap_m=initial_gap_m(sc))
    if lead.profile.kind == "trace" and not Path(lead.profile.csv).is_absolute():
        prof = dataclasses.replace(
            lead.profile, csv=str((Path(sc.base_dir) / lead.profile.csv).resolve()))
        lead = dataclasses.replace(lead, profile=prof)
    if sc.ego.sensor.kind == "radar":
        ego = dataclasses.replace(ego, sensor=dataclasses.replace(
            sc.ego.sensor, update_period_s=sensor_update_period_s(sc),
            latency_s=sensor_latency_s(sc)))
    road = sc.road
    if road.csv != "bundled" and not Path(road.csv).is_absolute():
        road = dataclasses.replace(road, csv=str((Path(sc.base_dir) / road.csv).resolve()))
    return dataclasses.replace(sc, lead=lead, ego=ego, road=road)

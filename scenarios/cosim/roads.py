"""The scenario's road: its profile, its SUMO network, and lane position -> chainage."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acc_ctrl.errors import ConfigError
from scenarios.config.schema import Scenario
from scenarios.cosim.state import StringState
from sumo_nets.road import RoadProfile, bundled_road, read_road_csv


def load_road(sc: Scenario) -> RoadProfile:
    """The scenario's road profile (``road.csv``: ``"bundled"`` or a CSV path)."""
    if sc.road.csv == "bundled":
        return bundled_road()
    p = Path(sc.road.csv)
    if not p.is_absolute():
        p = Path(sc.base_dir) / p
    if not p.is_file():
        raise ConfigError("road.csv", sc.road.csv, "no such file")
    return read_road_csv(p)


@dataclass(frozen=True)
class ScenarioNetwork:
    """A built network and the mapping of its lane positions onto the road."""

    path: Path
    edge_ids: list[str]
    length_m: float
    road: RoadProfile
    #: Route position (m) where each edge starts: ``(0.0,)`` for the single edge; with
    #: a lane drop the second edge starts after the junction's internal lane.
    edge_starts_m: tuple[float, ...] = (0.0,)
    #: Length of each edge, m (the route's first edge: where the dropped lanes end).
    edge_lengths_m: tuple[float, ...] = ()
    #: An on-ramp: the route position that the start of the ramp's lane maps to (its
    #: cars' positions count on from there into the acceleration lane), m; None without.
    ramp_start_m: float | None = None
    #: An on-ramp: the route position where each junction's internal lanes start, m.
    junction_starts_m: tuple[tuple[str, float], ...] = ()

    def dist_m(self, lane_pos_m: np.ndarray) -> np.ndarray:
        """Road chainage (m) of SUMO lane positions (m, 3-D arc length) on the route."""
        return self.road.sumo_pos_to_dist_m(lane_pos_m)


def network_for(sc: Scenario, road: RoadProfile) -> ScenarioNetwork:
    """Build (or reuse from the cache) the scenario's SUMO network."""
    from sumo_nets.netbuild import build_network, network_info

    reserved = None
    if sc.road.reserved_lane:
        reserved = {sc.lead.lane: ["custom1"]}
    drop = None
    if sc.traffic.enabled:  # mixed traffic: the leftmost lanes end at the drop
        t = sc.traffic
        if t.drop_start_m + t.detector_offset_m > road.length3d_m - 50.0:
            raise ConfigError("traffic.drop_start_m", t.drop_start_m,
                              f"the drop and its detector ({t.detector_offset_m:g} m after it) "
                              f"must lie 50 m inside the {road.length3d_m:.0f} m road")
        drop = (t.drop_start_m, t.lanes_after_drop)
    ramp = sc.road.on_ramp
    if ramp.enabled:
        return _on_ramp_network(sc, road, reserved)
    net_path = build_network(
        road,
        lanes=sc.road.lanes,
        speed_limit_mps=sc.road.speed_limit_mps,
        lane_width_m=sc.road.lane_width_m,
        reserved_lanes=reserved,
        lane_drop=drop,
    )
    info = network_info(net_path)
    if len(info.edge_ids) != (1 if drop is None else 2):
        raise ConfigError("road.csv", sc.road.csv, "network must be a single edge route")
    starts: tuple[float, ...] = (0.0,)
    lengths: tuple[float, ...] = (float(info.length_m),)
    if drop is not None:
        lengths = info.edge_lengths_m
        starts = (0.0, float(road.length3d_m) - lengths[1])
    return ScenarioNetwork(
        path=Path(info.path), edge_ids=list(info.edge_ids), length_m=float(road.length3d_m),
        road=road, edge_starts_m=starts, edge_lengths_m=lengths,
    )


def _on_ramp_network(sc: Scenario, road: RoadProfile, reserved: dict | None
                     ) -> ScenarioNetwork:
    """The network of a road with an on-ramp (``road.on_ramp``): the route's three
    edges, where each starts on the route (after the junctions' internal lanes, as SUMO
    counts a car's odometer) and where the ramp's lane starts in those terms."""
    import sumolib

    from sumo_nets.netbuild import ACCEL_EDGE_ID, RAMP_EDGE_ID, build_network, network_info

    r = sc.road.on_ramp
    net_path = build_network(
        road, lanes=sc.road.lanes, speed_limit_mps=sc.road.speed_limit_mps,
        lane_width_m=sc.road.lane_width_m, reserved_lanes=reserved,
        on_ramp=(r.at_m, r.accel_lane_m, r.ramp_length_m, r.speed_limit_mps))
    info = network_info(net_path)
    net = sumolib.net.readNet(str(net_path), withInternal=True)
    edges = [net.getEdge(e) for e in info.edge_ids]
    lengths = tuple(float(e.getLength()) for e in edges)
    starts = [0.0]
    junctions: list[tuple[str, float]] = []
    for a, b in zip(edges, edges[1:], strict=False):
        end = starts[-1] + float(a.getLength())
        junctions.append((f":{a.getToNode().getID()}_", end))
        via = a.getConnections(b)[0].getViaLaneID()
        starts.append(end + (float(net.getLane(via).getLength()) if via else 0.0))
    ramp_edge = net.getEdge(RAMP_EDGE_ID)
    via = ramp_edge.getConnections(net.getEdge(ACCEL_EDGE_ID))[0].getViaLaneID()
    ramp_start = starts[1] - float(ramp_edge.getLength()) \
        - (float(net.getLane(via).getLength()) if via else 0.0)
    return ScenarioNetwork(
        path=Path(info.path), edge_ids=list(info.edge_ids), length_m=float(road.length3d_m),
        road=road, edge_starts_m=tuple(starts), edge_lengths_m=lengths,
        ramp_start_m=ramp_start, junction_starts_m=tuple(junctions))


def grade_under_rad(
    road: RoadProfile, front_dist_m: np.ndarray, length_m: np.ndarray, smoothing_m: float | None
) -> np.ndarray:
    """Grade angle (rad) under each vehicle: the mean slope over its length.

    SUMO's ``getSlope`` is piecewise constant per shape segment; the plant wants the
    grade the car actually stands on, so the elevation difference between the front
    and the rear axle region is averaged over the vehicle length (or over
    ``smoothing_m`` when the scenario sets one), centred on the vehicle's middle.
    """
    window = np.asarray(length_m if smoothing_m is None else smoothing_m, dtype=float)
    centre = front_dist_m - 0.5 * np.asarray(length_m, dtype=float)
    if np.all(window <= 0):
        return road.grade_rad(centre, 0.0)
    half = 0.5 * window
    rise = road.elevation_m(centre + half) - road.elevation_m(centre - half)
    return np.arctan(rise / window)


class RoadSensor:
    """The road under and just ahead of every car of the string: pure, no SUMO.

    Parameters
    ----------
    net : ScenarioNetwork
        Maps SUMO lane positions onto the road's chainage.
    lengths_m : ndarray (n,)
        Vehicle lengths of the string (lead first), m.
    smoothing_m : float or None
        Averaging length of the grade (None: each car's length).
    step_s : float
        Travel time, s: "ahead" is this long a travel at the car's speed (one step
        for a grade rate by forward difference; the SMC's grade-filter preview).
    with_ahead : bool
        Also the grade ahead (the SMC's grade rate or preview); plant-driven egos only.
    """

    def __init__(self, net: ScenarioNetwork, lengths_m: np.ndarray, smoothing_m: float | None,
                 step_s: float, *, with_ahead: bool) -> None:
        self._net = net
        self._road = net.road
        self._lengths = np.asarray(lengths_m, float)
        self._smoothing = smoothing_m
        self._step_s = step_s
        self._with_ahead = with_ahead
        # `grade_under_rad`'s constants for the cars (under them, then just ahead), made
        # once: the same doubles, so the same grades.
        lengths = np.concatenate([self._lengths, self._lengths]) if with_ahead \
            else self._lengths
        window = np.asarray(lengths if smoothing_m is None else smoothing_m, dtype=float)
        self._flat = bool(np.all(window <= 0))
        self._window = window
        self._half_window = 0.5 * window
        self._half_length = 0.5 * lengths
        self._front, self._centre, self._up, self._down = (np.empty(lengths.size)
                                                           for _ in range(4))

    def sense(self, state: StringState) -> None:
        """Chainage, grade under each car and (optionally) ``step_s`` of travel ahead,
        into ``state``: `grade_under_rad` of the fronts (and of the fronts one travel
        ahead), in one pass over both."""
        n = state.n
        state.dist_m[:] = self._net.dist_m(state.pos_m)
        front = self._front
        front[:n] = state.dist_m
        if self._with_ahead:
            ahead = np.multiply(state.speed_mps, self._step_s, out=front[n:])
            ahead += state.dist_m
        grade = self._grade_under(front)
        state.grade_rad[:] = grade[:n]
        if self._with_ahead:
            state.grade_ahead_rad[:] = grade[n:]

    def _grade_under(self, front_dist_m: np.ndarray) -> np.ndarray:
        """`grade_under_rad` of the fronts, with the constants made once (rad)."""
        road = self._road
        centre = np.subtract(front_dist_m, self._half_length, out=self._centre)
        if self._flat:
            return road.grade_rad(centre, 0.0)
        up = np.interp(np.add(centre, self._half_window, out=self._up), road.dist_m, road.z_m)
        down = np.interp(np.subtract(centre, self._half_window, out=self._down), road.dist_m,
                         road.z_m)
        rise = np.subtract(up, down, out=up)
        return np.arctan(np.divide(rise, self._window, out=rise), out=rise)


class LeaderBearing:
    """Bearing (rad, counter-clockwise positive) of each leader's rear from its ego's
    front, relative to the ego's heading: from the road geometry, no SUMO.

    The ego's front is at chainage ``front_dist_m`` (heading: the road's piece there,
    as `RoadProfile.heading_rad`), the leader's rear ``gap_m`` further along the road
    (the gap is measured along the lane); both on the road's centre line (a lane
    offset ``w`` changes a bearing by the fraction ``w / R`` of a curve of radius
    ``R``: under 1 % on the bundled road).  On a circle of radius ``R`` the bearing of
    a point an arc ``s`` ahead is ``s / (2 R)``.  Where the gap is not finite the
    bearing is 0.  The pieces' headings are computed once.
    """

    def __init__(self, road: RoadProfile) -> None:
        self._d, self._x, self._y = (np.array(a) for a in (road.dist_m, road.x_m, road.y_m))
        heading = np.arctan2(np.diff(road.y_m), np.diff(road.x_m))
        self._heading = np.unwrap(heading)
        self._cos, self._sin = np.cos(heading), np.sin(heading)
        self._last = heading.size - 1

    def max_bearing_rad(self, range_m: float) -> float:
        """An upper bound (rad) of ``|bearing|`` for any leader within ``range_m`` (m).

        The chord from the ego to its leader points between the least and the largest
        heading of the pieces it spans, so the bearing from the ego's piece is at most
        the spread of the headings over the pieces within ``range_m`` of it (taken from
        the end of the ego's piece, wherever in it the ego is).
        """
        d, h = self._d, self._heading
        ends = np.searchsorted(d, d[1:] + range_m, side="right")
        return max((float(np.ptp(h[i:max(j, i + 1)])) for i, j in enumerate(ends)),
                   default=0.0)

    def __call__(self, front_dist_m: np.ndarray, gap_m: np.ndarray) -> np.ndarray:
        d = self._d
        ahead = front_dist_m + np.where(np.isfinite(gap_m), gap_m, 0.0)
        dx = np.interp(ahead, d, self._x) - np.interp(front_dist_m, d, self._x)
        dy = np.interp(ahead, d, self._y) - np.interp(front_dist_m, d, self._y)
        idx = np.searchsorted(d, front_dist_m, side="right") - 1
        np.clip(idx, 0, self._last, out=idx)
        ch, sh = self._cos[idx], self._sin[idx]
        return np.arctan2(ch * dy - sh * dx, ch * dx + sh * dy)


def leader_bearing_rad(road: RoadProfile, front_dist_m: np.ndarray,
                       gap_m: np.ndarray) -> np.ndarray:
    """`LeaderBearing` of ``road`` once (rad; see there)."""
    return LeaderBearing(road)(front_dist_m, gap_m)

"""Every read-side SUMO call of a run: the one place that would switch to subscriptions.

Per step the sensor asks SUMO for the lead (speed, acceleration, lane position and its
own leader) and, once, for the list of vehicles on the string's lane.  For plant-driven
egos that is all:

* their speed and acceleration are the plant's state, which SUMO realises exactly
  (speed mode 0);
* their lane positions follow SUMO's own Euler update from that speed, ``pos(k+1) =
  pos(k) + v(k+1) * ts`` with SUMO's step ``ts`` (``step-method.ballistic`` is off in
  every run), computed here in the same double operations, so they are SUMO's
  positions bit for bit.  Every ``check_every`` steps the sensor reads SUMO's positions
  instead, keeps the largest difference (`position_mismatch_m`, ``metrics.json``'s
  ``max_position_mismatch_m``: 0 unless SUMO moved a car otherwise) and goes on from
  SUMO's, so a divergence is reported and never accumulates;
* their radar leaders come from the lane's list (`leaders.predecessor_leads`): where an
  ego's next vehicle on the lane is its predecessor, SUMO's ``getLeader`` distance is
  computed from the positions (`leaders.sumo_leader_distance_m`, the same doubles);
  only an ego with another vehicle ahead on the lane (a cut-in, background traffic
  sharing the lane) or off the lane is asked with ``getLeader``, as before.

So on a string whose lane no other vehicle enters, the egos' only per-step call is
the actuator's ``setSpeed``.

Mixed traffic (``spread``, `Spread`): the egos are no string.  They change lanes, and
the route has two edges (a lane drop), so each ego's position is its route position
from SUMO every step (its departure position plus SUMO's odometer, ``getDistance``:
nothing is integrated, and ``position_mismatch_m`` is None, no check), and every
ego's leader is ``getLeader``'s answer (any vehicle, any lane the ego is on).  An ego
on a lane that ends at the drop knows from the map where the lane ends
(`lane_end_gap_m`, within `LANE_END_PREVIEW_M`): the end less the room that the cars
ahead of it on that lane will take once they have stopped there (each its length
plus SUMO's default minGap; a Krauss driver brakes hard at a lane's end, too hard to
follow at a time gap).  Its ACC law plans a gentle stop there, merged with what it
senses of its leader (`apply_lane_ends`; SUMO holds a car at a lane's end, and the
plant in speed mode 0 would not stop by itself), until SUMO's lane-change model has
moved it over.

An on-ramp (``road.on_ramp``, `scenarios.cosim.ramp`) reads the string the same way:
its lane is lane 0, then lane 1 beside the acceleration lane, then lane 0 again, on
three edges, and cars from the ramp enter it anywhere along the acceleration lane, so
neither one lane's list nor one lane position holds; every ego's route position
(departure plus ``getDistance``) and ``getLeader`` are read every step (measured on
the bundled ``on_ramp_merge``, 8 egos, 1500 steps, medians of 3 on a loaded machine:
our part of the loop 1.24 s against 1.10 s with the ramp disabled, the string's
path).  No lane ends ahead of an ego there (`Spread.lanes_after_drop` is the road's
lane count).  Runs without a ramp keep the string's path above.

Egos that SUMO drives are read as before (lane position, speed, acceleration; their
leaders from the lane's list the same way).  With libsumo
a getter costs about 1 us; over traci (a socket) every call is a round trip, and the
same code runs there (``--gui``), only slower.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from scenarios.cosim.leaders import (
    match_leaders,
    normalise,
    predecessor_leads,
    radar_gaps,
    sumo_leader_distance_m,
)
from scenarios.cosim.state import StringState
from scenarios.cosim.sumo_io import call

#: SUMO's default minGap (the lead's vType keeps it); getLeader leaves it out of the gap.
SUMO_DEFAULT_MIN_GAP_M = 2.5


#: Mixed traffic: an ego on a lane that ends at the drop knows the lane's end from
#: this far before it (the map, not the radar), m: enough to stop from 33 m/s at
#: `LANE_END_DECEL_MPS2`.
LANE_END_PREVIEW_M = 400.0
#: ... and plans its stop there at this deceleration, m/s^2 (a comfortable stop).
LANE_END_DECEL_MPS2 = 1.5


def apply_lane_ends(state: StringState, lane_end_gap_m: np.ndarray, standstill_m: float,
                    time_gap_s: float) -> None:
    """Where an ego's lane ends ahead (``lane_end_gap_m``: the room to where it will have
    to stop, m; inf: none), its ACC law reads a virtual leader: at the ego's desired
    gap ``s0 + h v`` (or at the stop, if that is nearer), with the speed of a stop at
    `LANE_END_DECEL_MPS2` ``s0`` before it, ``sqrt(2 b (d - s0))``, and that
    deceleration.  It is merged with the sensed leader, each value the stricter: the
    smaller gap, the lower speed, the lower acceleration.  Behind the stop as a standing
    obstacle the constant-time-gap law would start braking only ``d_des + v / k``
    before it (about 170 m at 30 m/s), too late for the ISO 15622 deceleration; behind
    a leader that itself brakes hard at the lane's end it would follow too close.  So
    the ego brakes early and gently and waits at the lane's end for SUMO's lane change.
    The true gap (the record, the metrics) stays the gap to the vehicle ahead."""
    ahead = np.isfinite(lane_end_gap_m)
    if not ahead.any():
        return
    d = np.maximum(lane_end_gap_m[ahead], 0.0)
    room = np.maximum(d - standstill_m, 0.0)
    gap_v = np.minimum(d, standstill_m + time_gap_s * state.speed_mps[1:][ahead])
    speed_v = np.sqrt(2.0 * LANE_END_DECEL_MPS2 * room)
    accel_v = np.where(room > 0.0, -LANE_END_DECEL_MPS2, 0.0)
    seen = state.sensed_leader[1:][ahead]
    state.sensed_gap_m[1:][ahead] = np.where(
        seen, np.minimum(state.sensed_gap_m[1:][ahead], gap_v), gap_v)
    state.leader_speed_mps[1:][ahead] = np.where(
        seen, np.minimum(state.leader_speed_mps[1:][ahead], speed_v), speed_v)
    state.leader_accel_mps2[1:][ahead] = np.where(
        seen, np.minimum(state.leader_accel_mps2[1:][ahead], accel_v), accel_v)
    state.sensed_leader[1:][ahead] = True


def stop_room_m(lane_end_m: float, ego_at_m: float, cars_at_m: np.ndarray,
                cars_room_m: np.ndarray) -> float:
    """The distance from an ego at ``ego_at_m`` to where it will have to stop on a lane
    that ends at ``lane_end_m``: the end less the room (``cars_room_m``) of the cars
    ahead of it on that lane (at ``cars_at_m``, m), once they have all stopped there."""
    ahead = cars_at_m > ego_at_m
    return float(lane_end_m - ego_at_m - np.sum(cars_room_m[ahead]))


@dataclass(frozen=True)
class Spread:
    """Mixed traffic: what the sensor needs to read egos that are no string.

    ``edge_ids``, ``edge_starts_m`` and ``edge_lengths_m``: the route's edges, the route
    position where each starts and its length, m; ``lanes_after_drop``: the lanes of
    the first edge from this index on end with it (at ``edge_lengths_m[0]``)."""

    edge_ids: tuple[str, ...]
    edge_starts_m: tuple[float, ...]
    edge_lengths_m: tuple[float, ...]
    lanes_after_drop: int
    #: An on-ramp (`scenarios.cosim.ramp`): the ramp's edge, the route position its
    #: lane's start maps to, and where each junction's internal lanes (by id prefix)
    #: start on the route, m.
    ramp_edge_id: str | None = None
    ramp_start_m: float = 0.0
    junction_starts_m: tuple[tuple[str, float], ...] = ()

    def route_pos_m(self, road_id: str, lane_pos_m: float) -> float:
        """The route position of a lane position on ``road_id`` (an internal lane of the
        junction counts from the first edge's end), m."""
        for eid, start in zip(self.edge_ids, self.edge_starts_m, strict=True):
            if road_id == eid:
                return start + lane_pos_m
        if self.ramp_edge_id is not None:
            if road_id == self.ramp_edge_id:
                return self.ramp_start_m + lane_pos_m
            for prefix, start in self.junction_starts_m:
                if road_id.startswith(prefix):
                    return start + lane_pos_m
        return self.edge_lengths_m[0] + lane_pos_m


class SumoSensor:
    """Reads the string (and what the events need) from a SUMO connection.

    Parameters
    ----------
    conn : libsumo module or traci connection
    ids : list of str
        The string, lead first.
    plant_driven : bool
        The egos' speed and acceleration come from the plant, not from SUMO.
    ego_min_gap_m : float
        The egos' SUMO minGap, m (added back to SUMO's leader distances).
    radar_range_m : float
        The egos' radar range, m.
    normalise_leaders : bool
        traci answers ``None`` without a leader (libsumo ``("", -1)``).
    read_leader_accel : bool
        Fill ``leader_accel_mps2`` with the leaders' true accelerations (the ideal
        sensor).  False with the radar, which estimates them: the true ones are then
        neither read from SUMO nor copied (the lead's own acceleration still is: V2V
        sends it).
    step_s : float
        SUMO's step length, s (the plant-driven egos' positions advance by one step per
        `read` after the first).
    check_every : int
        Plant-driven egos: every this many reads (steps), SUMO's lane positions are read
        and compared with the integrated ones (`position_mismatch_m`); 0 never.
    spread : Spread, optional
        Mixed traffic: the egos are no string (see the module docstring).
    """

    def __init__(self, conn: Any, ids: list[str], *, plant_driven: bool, ego_min_gap_m: float,
                 radar_range_m: float, normalise_leaders: bool,
                 read_leader_accel: bool = True, step_s: float = 0.1,
                 check_every: int = 10, spread: Spread | None = None) -> None:
        self._simulation = conn.simulation
        self._get_leader = call(conn, "vehicle", "getLeader")
        self._get_lane_position = call(conn, "vehicle", "getLanePosition")
        self._get_speed = call(conn, "vehicle", "getSpeed")
        self._get_acceleration = call(conn, "vehicle", "getAcceleration")
        self._get_id_list = call(conn, "vehicle", "getIDList")
        self._get_position_3d = call(conn, "vehicle", "getPosition3D")
        self._get_lane_index = call(conn, "vehicle", "getLaneIndex")
        self._get_lane_id = call(conn, "vehicle", "getLaneID")
        self._get_length = call(conn, "vehicle", "getLength")
        self._get_min_gap = call(conn, "vehicle", "getMinGap")
        self._get_lane_vehicles = call(conn, "lane", "getLastStepVehicleIDs")
        self._get_distance = call(conn, "vehicle", "getDistance")
        self._get_road_id = call(conn, "vehicle", "getRoadID")
        self._spread = spread
        self._lengths: dict[str, float] = {}  # mixed traffic: every car's length, m
        self._depart_m = np.zeros(len(ids))  # mixed traffic: each car's departure position
        #: Mixed traffic: each ego's distance to the end of its lane where that lane ends
        #: at the drop within `LANE_END_PREVIEW_M`, m (inf elsewhere).
        self.lane_end_gap_m = np.full(len(ids) - 1, np.inf)
        self.ids = ids
        self.ego_ids = ids[1:]
        self._plant_driven = plant_driven
        self._ego_min_gap_m = ego_min_gap_m
        self._radar_range_m = radar_range_m
        self._normalise = normalise_leaders
        self._read_leader_accel = read_leader_accel
        self._index_of = {vid: i for i, vid in enumerate(ids)}
        self._predecessor_ids = np.array(ids[:-1], dtype=object)
        self._rear_to_front = tuple(reversed(ids))
        n_egos = len(ids) - 1
        self._ego_gap = np.zeros(n_egos)
        self._seen = np.zeros(n_egos, dtype=bool)
        self._unseen = np.zeros(n_egos, dtype=bool)
        self._rank = np.arange(1, len(ids))
        self._predecessor_index = self._rank - 1  # each ego's string predecessor
        # SUMO's step as SUMO computes it (its time is in whole milliseconds).
        self._ts = float(round(step_s * 1000.0)) / 1000.0
        self._check_every = int(check_every)
        self._reads = 0  # reads so far: the step index of the next read
        self._lane_id = ""  # the egos' lane (set at the first read)
        self._length_m = np.zeros(len(ids))  # SUMO's lengths and minGaps of the string
        self._min_gap_m = np.zeros(len(ids))
        self._ego_pos_m = np.zeros(n_egos)  # plant-driven egos: integrated lane positions
        self._advance_m = np.zeros(n_egos)
        #: Largest |SUMO's lane position - the integrated one| of a plant-driven ego, m
        #: (None in mixed traffic: the positions are SUMO's own every step).
        self.position_mismatch_m: float | None = None if spread is not None else 0.0
        #: getLeader calls made for egos (whose next vehicle on the lane was foreign).
        self.ego_leader_calls = 0
        #: Mixed traffic and on-ramp runs: each ego's leader by SUMO's getLeader at the
        #: last read (``""``: none within the radar range).
        self.leader_ids: np.ndarray = np.full(n_egos, "", dtype=object)

    # ------------------------------------------------------------------ the string
    def read(self, state: StringState, plant: Any = None) -> None:
        """Fill the measured part of ``state`` at the current SUMO time.

        Called once per SUMO step, in step order (plant-driven egos' positions advance
        by one step from the previous read).  ``plant``: the egos' `HevPlant` when they
        are plant-driven (their speed and acceleration are its state, which SUMO
        realises exactly).
        """
        radar = self._radar_range_m
        state.speed_mps[0] = self._get_speed("lead")
        state.accel_mps2[0] = self._get_acceleration("lead")
        if self._spread is None:
            state.pos_m[0] = self._get_lane_position("lead")
        else:
            if self._reads == 0:
                self._depart_m[0] = self._get_lane_position("lead")
            state.pos_m[0] = self._depart_m[0] + self._get_distance("lead")
        lead_leader = self._get_leader("lead", radar)
        if self.ego_ids and self._spread is not None:
            self._read_spread(state, plant)
        elif self.ego_ids:
            self._read_egos(state, plant)
        self._reads += 1
        # The lead's own leader (background traffic): its gap, for the record.
        if lead_leader and lead_leader[0] and lead_leader[1] < radar:
            state.gap_m[0] = lead_leader[1] + SUMO_DEFAULT_MIN_GAP_M
        else:
            state.gap_m[0] = np.inf

    def _start(self) -> None:
        """At the first read: the string's lane (the lead's: a joiner may depart beside
        it), SUMO's lengths and minGaps of the string."""
        self._lane_id = self._get_lane_id("lead")
        self._length_m[:] = [self._get_length(v) for v in self.ids]
        self._min_gap_m[:] = [self._get_min_gap(v) for v in self.ids]

    def _ego_positions(self, plant: Any) -> np.ndarray:
        """Plant-driven egos' lane positions now: SUMO's at the first read and every
        ``check_every`` reads (the difference kept), SUMO's Euler step otherwise."""
        k = self._reads
        pos = self._ego_pos_m
        if k == 0 or (self._check_every and k % self._check_every == 0):
            sumo_pos = np.array([self._get_lane_position(v) for v in self.ego_ids])
            if k:
                np.multiply(plant.speed_mps, self._ts, out=self._advance_m)
                pos += self._advance_m
                self.position_mismatch_m = max(self.position_mismatch_m,
                                               float(np.max(np.abs(sumo_pos - pos))))
            pos[:] = sumo_pos
        else:
            np.multiply(plant.speed_mps, self._ts, out=self._advance_m)
            pos += self._advance_m
        return pos

    def _read_egos(self, state: StringState, plant: Any) -> None:
        if self._reads == 0:
            self._start()
        radar = self._radar_range_m
        if plant is not None:
            state.pos_m[1:] = self._ego_positions(plant)
            state.speed_mps[1:] = plant.speed_mps
            state.accel_mps2[1:] = plant.accel_mps2
        else:
            get_pos = self._get_lane_position
            state.pos_m[1:] = [get_pos(v) for v in self.ego_ids]
            state.speed_mps[1:] = [self._get_speed(v) for v in self.ego_ids]
            state.accel_mps2[1:] = [self._get_acceleration(v) for v in self.ego_ids]
        gap = sumo_leader_distance_m(state.pos_m, self._length_m, self._min_gap_m,
                                     self._ego_gap)
        led = predecessor_leads(self._get_lane_vehicles(self._lane_id), self._rear_to_front)
        if led is None:
            # Every ego behind its predecessor on the lane: what getLeader would answer.
            gap += self._ego_min_gap_m
            seen = np.less_equal(gap, radar, out=self._seen)
            unseen = np.logical_not(seen, out=self._unseen)
            gap[unseen] = np.inf
            state.gap_m[1:] = gap
            state.has_leader[1:] = seen
            ls = state.leader_speed_mps[1:]
            ls[:] = state.speed_mps[:-1]
            ls[unseen] = 0.0
            if self._read_leader_accel:
                la = state.leader_accel_mps2[1:]
                la[:] = state.accel_mps2[:-1]
                la[unseen] = 0.0
            li = state.leader_index[1:]
            li[:] = self._predecessor_index
            li[unseen] = -1
            return
        leader_ids = self._predecessor_ids.copy()
        for j in np.flatnonzero(~led).tolist():  # SUMO tells who is ahead of these
            result = self._get_leader(self.ego_ids[j], radar)
            if self._normalise:
                result = normalise([result])[0]
            leader_ids[j], gap[j] = result
        self.ego_leader_calls += int(np.count_nonzero(~led))
        seen = radar_gaps(gap, leader_ids, self._ego_min_gap_m, radar, self._ego_gap)
        self._set_leaders(state, self._ego_gap, seen, leader_ids)

    def _set_leaders(self, state: StringState, gap_m: np.ndarray, seen: np.ndarray,
                     leader_ids: Any) -> None:
        """The egos' gaps and leaders into ``state``: a leader in the string is read
        from the string's own arrays, any other (a cut-in, background traffic, a human
        driver, an ego behind) from SUMO."""
        state.gap_m[1:] = gap_m
        state.has_leader[1:] = seen
        match = match_leaders(leader_ids, seen, self._predecessor_ids, self._index_of,
                              self._rank)
        # index is -1 outside the string: a valid position, masked out by in_string
        state.leader_speed_mps[1:] = np.where(match.in_string, state.speed_mps[match.index], 0.0)
        accel = self._read_leader_accel
        if accel:
            state.leader_accel_mps2[1:] = np.where(match.in_string,
                                                   state.accel_mps2[match.index], 0.0)
        for j in np.flatnonzero(match.foreign).tolist():
            state.leader_speed_mps[j + 1] = self._get_speed(leader_ids[j])
            if accel:
                state.leader_accel_mps2[j + 1] = self._get_acceleration(leader_ids[j])
        state.leader_index[1:] = match.index

    def _read_spread(self, state: StringState, plant: Any) -> None:
        """Mixed traffic: every ego's route position and leader from SUMO."""
        spread = self._spread
        assert spread is not None
        egos = self.ego_ids
        if self._reads == 0:
            self._length_m[:] = [self._get_length(v) for v in self.ids]
            self._min_gap_m[:] = [self._get_min_gap(v) for v in self.ids]
            self._depart_m[1:] = [self._get_lane_position(v) for v in egos]
        radar = self._radar_range_m
        get_distance = self._get_distance
        state.pos_m[1:] = self._depart_m[1:] + np.array([get_distance(v) for v in egos])
        if plant is not None:
            state.speed_mps[1:] = plant.speed_mps
            state.accel_mps2[1:] = plant.accel_mps2
        answers = [self._get_leader(v, radar) for v in egos]
        if self._normalise:
            answers = normalise(answers)
        leader_ids = np.array([a[0] for a in answers], dtype=object)
        self.leader_ids = leader_ids
        gap = self._ego_gap
        seen = radar_gaps([a[1] for a in answers], leader_ids, self._ego_min_gap_m, radar, gap)
        self.ego_leader_calls += len(egos)
        # The end of a lane that ends at the drop, from the map (`lane_end_gap_m`).
        lane_end_m = spread.edge_lengths_m[0]
        ends = self.lane_end_gap_m
        ends[:] = np.inf
        pos = state.pos_m[1:]
        near = (pos <= lane_end_m) & (pos >= lane_end_m - LANE_END_PREVIEW_M)
        queues: dict[int, tuple[dict[str, int], np.ndarray, np.ndarray]] = {}
        for j in np.flatnonzero(near).tolist():
            lane = self._get_lane_index(egos[j])
            if lane >= spread.lanes_after_drop \
                    and self._get_road_id(egos[j]) == spread.edge_ids[0]:
                if lane not in queues:
                    queues[lane] = self._lane_queue(f"{spread.edge_ids[0]}_{lane}",
                                                    lane_end_m - LANE_END_PREVIEW_M)
                ids, at, room = queues[lane]
                # what stands ahead of the ego once its lane's cars have stopped at the
                # end (the ego itself by its lane position in the list, not its own)
                own = ids.get(egos[j])
                mine = float(at[own]) if own is not None else float(pos[j])
                ends[j] = stop_room_m(lane_end_m, mine, at, room)
        self._set_leaders(state, gap, seen, leader_ids)

    def _lane_queue(self, lane_id: str, from_m: float
                    ) -> tuple[dict[str, int], np.ndarray, np.ndarray]:
        """Mixed traffic: the cars on a lane that ends, from ``from_m`` on (their index
        by id), their lane positions, m, and the room each takes in a queue at the
        lane's end (length plus SUMO's default minGap), m.  SUMO lists a lane's cars
        back to front: they are read from the front until one is behind ``from_m``
        (every one of them, should the list come out of order)."""
        vids = self._get_lane_vehicles(lane_id)
        get_pos = self._get_lane_position
        near: list[str] = []
        at: list[float] = []
        for v in reversed(vids):
            p = get_pos(v)
            if at and p > at[-1]:  # not back to front after all
                near, at = list(vids), [get_pos(u) for u in vids]
                break
            if p < from_m:
                break
            near.append(v)
            at.append(p)
        lengths = self._lengths
        for v in near:
            if v not in lengths:
                lengths[v] = self._get_length(v)
        room = np.array([lengths[v] + SUMO_DEFAULT_MIN_GAP_M for v in near], dtype=float)
        return {v: i for i, v in enumerate(near)}, np.array(at, dtype=float), room

    def lane_cars(self, lane_id: str) -> list[tuple[str, float, float]]:
        """``(id, lane position m, speed m/s)`` of every car on ``lane_id`` (the on-ramp's
        acceleration lane)."""
        return [(v, self._get_lane_position(v), self._get_speed(v))
                for v in self._get_lane_vehicles(lane_id)]

    def lane_positions_m(self) -> list[float]:
        """Lane positions of the string (m), lead first."""
        return [self._get_lane_position(v) for v in self.ids]

    def realised_speeds_mps(self) -> np.ndarray:
        """The egos' speeds as SUMO realised them (m/s)."""
        return np.array([self._get_speed(v) for v in self.ego_ids])

    # ------------------------------------------------------------------ the others
    def lane_index(self, vid: str) -> int:
        """The lane index ``vid`` is on now (the manoeuvres)."""
        return int(self._get_lane_index(vid))

    def set_string_lane(self, vid: str) -> None:
        """The string's lane is now ``vid``'s (after a lane change of the whole string):
        the lane whose list the sensor reads for the egos' leaders."""
        self._lane_id = self._get_lane_id(vid)

    def leader_of(self, vid: str) -> str:
        """The id of ``vid``'s leader within the radar range by SUMO's ``getLeader``
        (``""``: none; the manoeuvres)."""
        result = self._get_leader(vid, self._radar_range_m)
        return result[0] if result else ""

    def vehicle_ids(self) -> tuple[str, ...]:
        """Every vehicle in the simulation now."""
        return tuple(self._get_id_list())

    def background(self) -> list[tuple[str, tuple[float, float, float], float, int, float]]:
        """``(id, (x, y, z), speed, lane index, lane position)`` of every other vehicle
        (in mixed traffic the route position instead of the lane position)."""
        out = []
        spread = self._spread
        for vid in self._get_id_list():
            if vid in self._index_of:
                continue
            pos = self._get_lane_position(vid)
            if spread is not None:
                pos = spread.route_pos_m(self._get_road_id(vid), pos)
            out.append((vid, self._get_position_3d(vid), self._get_speed(vid),
                        self._get_lane_index(vid), pos))
        return out

    def collisions(self) -> Any:
        """SUMO's collisions of the last step (``collision.action warn``: every step of a
        contact), a sequence."""
        return self._simulation.getCollisions()

"""Scripted platoon manoeuvres (``[[manoeuvre]]``): the ``leave`` of an ego, the
``lane_change`` of the whole string, the ``join`` of an ego from the adjacent lane.

A leave runs through three phases, each ended by what SUMO reports, and appends an
event (``time_s``, ``event``, the vehicles) to the run's event list at each change:

``manoeuvre_commanded``   at ``time_s`` the leaver gets SUMO's lane-change mode
                          `LANE_CHANGE_MODE_SAFE_REQUEST` (no change of its own; a
                          requested change waits until the gaps in the target lane are
                          safe by SUMO's model) and the request to change to the adjacent
                          lane, held for the rest of the run.  Speed mode 0 stays: the
                          plant keeps driving its speed through the change.
``manoeuvre_lane_changed`` SUMO has moved it: its lane index is the target's.
``manoeuvre_leader_changed`` the follower (the next ego behind the leaver) now has
                          the vehicle ahead of the leaver (the ego in front, or the lead)
                          as its leader, from SUMO's ``getLeader``; the string sensor
                          already matches that leader into the string, so the ACC law
                          sees the larger gap and the spacing policy closes it through
                          the ISO 15622 demand shaper.

After the change the leaver drives on under its own ACC law in the other lane: it
follows whatever SUMO reports ahead of it there, else it runs at its set speed
(``ego.set_speed_mps``).  It stays one of the run's egos (its rows, its metrics).
In the cooperative mode the follower then listens to the V2V messages of its new
leader (`acc_ctrl.v2v`: the value held from the leaver is dropped; the feed-forward
resumes with the new leader's next message).

A ``lane_change`` moves the whole string, back to front, to the lane next to the
lead's (``to_lane``), each vehicle under the same lane-change mode as a leaver:

``manoeuvre_commanded``   the last ego at ``time_s``; each next vehicle towards the
                          front (the egos, then the lead) in the step its follower is
                          across.  Nobody is asked before the one behind it has moved,
                          so the string enters the new lane from its back.
``manoeuvre_lane_changed`` SUMO has moved that vehicle (its lane index is the target's).
``manoeuvre_string_reformed`` every ego's leader by SUMO's ``getLeader`` is its
                          string predecessor again (the first ego's the lead); the
                          sensor then reads the new lane's list (`SumoSensor.
                          set_string_lane`), as it read the old one.

While its predecessor is still in the old lane, the front-most ego already across
keeps its place behind it (`Manoeuvres.sense`): its ACC law reads the predecessor as
if it drove ahead in the new lane (the gap from the two lane positions, the
predecessor's speed and acceleration: what V2V would send), unless what SUMO reports
ahead of it in the new lane (background traffic) is nearer.  Without that it would
run at its set speed beside the string, or fall back behind a slower car, while the
next one waits for its gap.  The record keeps the true gap (to the vehicle ahead in
its lane); ``leader_speed_mps`` and ``leader_accel_mps2`` hold what the law read.
The vehicles still in the old lane keep following their predecessors there.

A ``join`` brings the joiner (the ego ``ego_index``, an ego of the run from the
start: its rows, its metrics, its place in the arrays) into the string from the
adjacent lane, where it departs beside its place (`routes.departure_positions_m`):

(before ``time_s``)       the joiner keeps station on its string predecessor in the
                          other lane (`Manoeuvres.sense`, as for a lane change's ego
                          across), unless SUMO reports a nearer car ahead of it there.
``manoeuvre_commanded``   at ``time_s`` the follower (the ego behind the joiner's
                          place) starts reading the joiner as if it drove ahead (the
                          same rule): its spacing policy sees a gap far too short and
                          opens it through the ISO 15622 demand shaper.
``manoeuvre_gap_opened``  the follower's gap to the joiner and the joiner's to its
                          predecessor (both across the lanes) are within
                          `JOIN_GAP_TOLERANCE_FRAC` of their desired gaps: the
                          joiner, its predecessor and the follower show SUMO their
                          ACC's time gap and deceleration (`set_gap_judgement`;
                          behind the lead at least the lead's), and
                          the joiner is asked to change to the lead's lane under
                          `LANE_CHANGE_MODE_SAFE_REQUEST`.
``manoeuvre_lane_changed`` SUMO has moved it (its lane index is the lead's); the three
                          get their vTypes' values back.
``manoeuvre_string_reformed`` the follower's leader by SUMO's ``getLeader`` is the
                          joiner and the joiner's its predecessor: the sensor reads
                          the string's lane as always.

What the manoeuvre did is measured from the time series afterwards
(`analysis.manoeuvres`, ``metrics.json``'s ``manoeuvres``).  SUMO is reached only
through the sensor and the actuator, as by the cut-in.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

import numpy as np

from scenarios.config.schema import ManoeuvreConfig, Scenario
from scenarios.cosim.actuator import SumoActuator
from scenarios.cosim.routes import PLANT_EGO_ACCEL_LIMIT_MPS2, adjacent_lane, joiner
from scenarios.cosim.sensor import SumoSensor
from scenarios.cosim.state import StringState

#: SUMO's lane-change mode for a leaver: bits 8-9 = 2 ("respect the speed and brake gaps
#: of others when changing lanes" for a TraCI request), every change of its own off.
LANE_CHANGE_MODE_SAFE_REQUEST = 0b10_0000_0000
#: The manoeuvres in which an ego's ACC law reads a vehicle in another lane
#: (`Manoeuvres.sense`): its sensed leader is then kept apart from the record's truth.
GUIDED_KINDS = ("lane_change", "join")
#: A join's gap is open when the follower's gap to the joiner and the joiner's to its
#: predecessor are each within this fraction of their desired gaps.
JOIN_GAP_TOLERANCE_FRAC = 0.05


class JoinPhase(enum.Enum):
    """Where a join is."""

    PENDING = "pending"       # before its time: the joiner keeps station beside the string
    OPENING = "opening"       # the follower opens the gap
    CHANGING = "changing"     # the joiner asked; SUMO has not moved it yet
    REFORMING = "reforming"   # in the lane; the follower's leader not yet the joiner
    DONE = "done"             # a member of the string


@dataclass
class _Join:
    cfg: ManoeuvreConfig
    joiner: str
    follower: str | None  # the ego behind the joiner's place, None for the last ego
    ahead: str            # the joiner's string predecessor (an ego or the lead)
    j: int                # the joiner's string index (the lead 0)
    lane: int             # the string's lane (the lead's), where it changes to
    from_lane: int        # the joiner's own lane before
    phase: JoinPhase = JoinPhase.PENDING


class LaneChangePhase(enum.Enum):
    """Where the string's lane change is."""

    PENDING = "pending"       # before its time
    CHANGING = "changing"     # one vehicle asked; SUMO has not moved it yet
    REFORMING = "reforming"   # all across; some ego's leader not yet its predecessor
    DONE = "done"             # the string follows itself in the new lane


@dataclass
class _LaneChange:
    cfg: ManoeuvreConfig
    order: list[str]          # rear to front: the last ego first, the lead last
    predecessor: list[tuple[str, str]]  # (ego, its string predecessor)
    lane: int
    index: dict[str, int]     # each vehicle's string index (the lead 0)
    asked: int = 0            # index into order of the vehicle asked now
    phase: LaneChangePhase = LaneChangePhase.PENDING


class LeavePhase(enum.Enum):
    """Where one leave is."""

    PENDING = "pending"       # before its time
    CHANGING = "changing"     # commanded; SUMO has not moved it yet
    CLOSING = "closing"       # in the other lane; the follower's leader not yet switched
    DONE = "done"             # the follower follows the car ahead of the leaver


@dataclass
class _Leave:
    cfg: ManoeuvreConfig
    leaver: str
    follower: str | None  # the next ego behind, None for the last ego
    ahead: str            # the vehicle ahead of the leaver in the string
    lane: int             # the lane it changes to
    phase: LeavePhase = LeavePhase.PENDING


def target_lane(sc: Scenario, m: ManoeuvreConfig | None = None) -> int:
    """The lane a manoeuvre changes to: a join's the lead's; else its ``to_lane`` where
    given, else the lead's lane + 1, or - 1 from the last lane."""
    if m is not None and m.kind == "join":  # the joiner goes to the string's lane
        return sc.lead.lane
    if m is not None and m.to_lane is not None:
        return m.to_lane
    return adjacent_lane(sc)


class Manoeuvres:
    """Every ``[[manoeuvre]]`` of a scenario, advanced once per step by the loop."""

    def __init__(self, sc: Scenario, ids: list[str], events: list[dict[str, Any]],
                 duration_s: float, lengths_m: Any = None) -> None:
        self._events = events
        self._lengths_m = np.asarray(lengths_m if lengths_m is not None else [], float)
        #: (tau_s, decel_mps2) an asked ego shows SUMO, and its vType's own afterwards.
        self._judge = (sc.ego.time_gap_s, sc.ego.iso15622.decel_high_speed_mps2)
        self._own = (sc.simulation.step_length_s, PLANT_EGO_ACCEL_LIMIT_MPS2)
        #: A join right behind the lead: the joiner and the follower show SUMO at
        #: least the lead's deceleration, so that SUMO's secure gaps rest on the time
        #: gap alone, as behind an ego (all three at the ISO limit), not on the lead
        #: braking harder than the ACC may (SUMO's model would then ask ~57 m at
        #: 25 m/s of a string that keeps 42.5 m).
        self._lead_decel_mps2 = sc.lead.decel_mps2
        self._duration_s = duration_s
        self._leaves = []
        self._lane_change: _LaneChange | None = None
        self._join: _Join | None = None
        self._state: StringState | None = None  # the string's state, kept by `sense`
        #: A join's gaps across the lanes at the last `sense`: the joiner's to its
        #: predecessor and the follower's to the joiner (nan: none), m.
        self.join_gaps_m = (np.nan, np.nan)
        for m in sc.manoeuvre:
            if m.kind == "join":
                place = joiner(sc)
                assert place is not None
                j = place[0] + 1
                self._join = _Join(m, ids[j], ids[j + 1] if j + 1 < len(ids) else None,
                                   ids[j - 1], j, sc.lead.lane, place[1])
                continue
            if m.kind == "lane_change":
                self._lane_change = _LaneChange(m, list(reversed(ids)),
                                                list(zip(ids[1:], ids[:-1], strict=True)),
                                                target_lane(sc, m),
                                                {v: i for i, v in enumerate(ids)})
                continue
            j = (m.ego_index or 0) + 1  # string index (0: the lead)
            self._leaves.append(_Leave(m, ids[j], ids[j + 1] if j + 1 < len(ids) else None,
                                       ids[j - 1], target_lane(sc, m)))
        self.active = (bool(self._leaves) or self._lane_change is not None
                       or self._join is not None)

    @property
    def guiding(self) -> bool:
        """Whether an ego across follows its predecessor in the old lane now (`sense`)."""
        lc = self._lane_change
        return lc is not None and lc.phase is LaneChangePhase.CHANGING and lc.asked > 0

    @property
    def senses(self) -> bool:
        """Whether `sense` runs every step (a string's lane change or a join:
        ``state.sensed_*`` are then arrays of their own, apart from the record's truth)."""
        return self._lane_change is not None or self._join is not None

    def sense(self, state: StringState, copy_truth: bool) -> None:
        """Every step of a run with a string's lane change, after the sensor (and the
        radar): with the ideal sensor (``copy_truth``) the ACC law's view of the leader
        is first set to the truth; then, while `guiding`, the front-most ego across
        follows its predecessor still in the old lane, as if that drove ahead in the
        new lane, unless its own leader there is nearer (the module docstring)."""
        if copy_truth:
            state.sensed_gap_m[:] = state.gap_m
            state.sensed_leader[:] = state.has_leader
        self._state = state
        jn = self._join
        if jn is not None:
            self._sense_join(jn, state)
            return
        if not self.guiding:
            return
        lc = self._lane_change
        assert lc is not None
        j = lc.index[lc.order[lc.asked - 1]]  # the ego across
        p = lc.index[lc.order[lc.asked]]      # its predecessor, in the old lane
        self._follow_across(state, j, p)

    def _follow_across(self, state: StringState, j: int, p: int) -> float:
        """String vehicle ``j``'s ACC law reads ``p`` (in another lane) as if it drove
        ahead in its own, unless its sensed leader is nearer; returns that gap, m.
        ``p`` is then its leader for the V2V link too (cooperative mode: the messages
        come from the vehicle it follows)."""
        gap_m = float(state.pos_m[p] - self._lengths_m[p] - state.pos_m[j])
        if not state.sensed_leader[j] or gap_m < state.sensed_gap_m[j]:
            state.sensed_gap_m[j] = gap_m
            state.sensed_leader[j] = True
            state.leader_speed_mps[j] = state.speed_mps[p]
            state.leader_accel_mps2[j] = state.accel_mps2[p]
            state.leader_index[j] = p
        return gap_m

    def _sense_join(self, jn: _Join, state: StringState) -> None:
        """A join: until SUMO has moved it, the joiner keeps station on its predecessor;
        from the command until then the follower follows the joiner."""
        if jn.phase in (JoinPhase.REFORMING, JoinPhase.DONE):
            self.join_gaps_m = (np.nan, np.nan)
            return
        gap_j = self._follow_across(state, jn.j, jn.j - 1)
        gap_f = np.nan
        if jn.follower is not None and jn.phase is not JoinPhase.PENDING:
            gap_f = self._follow_across(state, jn.j + 1, jn.j)
        self.join_gaps_m = (gap_j, gap_f)

    def on_step(self, t_s: float, sensor: SumoSensor, actuator: SumoActuator) -> None:
        """Advance the manoeuvres at SUMO time ``t_s`` (after the string's speeds are set)."""
        if self._join is not None:
            self.active = self._step_join(self._join, t_s, sensor, actuator)
            return
        if self._lane_change is not None:
            self.active = self._step_lane_change(self._lane_change, t_s, sensor, actuator)
            return
        busy = False
        for lv in self._leaves:
            if lv.phase is LeavePhase.PENDING and t_s >= lv.cfg.time_s - 1e-9:
                actuator.request_lane(lv.leaver, lv.lane, LANE_CHANGE_MODE_SAFE_REQUEST,
                                      max(self._duration_s - t_s, 1.0))
                self._event(t_s, "manoeuvre_commanded", lv, to_lane=lv.lane)
                lv.phase = LeavePhase.CHANGING
            elif lv.phase is LeavePhase.CHANGING:
                if sensor.lane_index(lv.leaver) == lv.lane:
                    self._event(t_s, "manoeuvre_lane_changed", lv, to_lane=lv.lane)
                    lv.phase = LeavePhase.CLOSING
            if lv.phase is LeavePhase.CLOSING:
                if lv.follower is None:  # the last ego: no gap to close
                    lv.phase = LeavePhase.DONE
                elif sensor.leader_of(lv.follower) == lv.ahead:
                    self._event(t_s, "manoeuvre_leader_changed", lv, leader=lv.ahead)
                    lv.phase = LeavePhase.DONE
            busy |= lv.phase is not LeavePhase.DONE
        self.active = busy

    def _step_lane_change(self, lc: _LaneChange, t_s: float, sensor: SumoSensor,
                          actuator: SumoActuator) -> bool:
        """One step of the string's lane change; whether it is still going on."""
        if lc.phase is LaneChangePhase.PENDING:
            if t_s < lc.cfg.time_s - 1e-9:
                return True
            self._ask(lc, t_s, actuator)
            lc.phase = LaneChangePhase.CHANGING
        elif lc.phase is LaneChangePhase.CHANGING:
            vid = lc.order[lc.asked]
            if sensor.lane_index(vid) == lc.lane:
                self._lc_event(t_s, "manoeuvre_lane_changed", lc, vid, order=lc.asked)
                if vid != lc.order[-1]:  # an ego: its vType's values again
                    actuator.set_gap_judgement(vid, *self._own)
                lc.asked += 1
                if lc.asked < len(lc.order):
                    self._ask(lc, t_s, actuator)
                else:
                    lc.phase = LaneChangePhase.REFORMING
        if lc.phase is LaneChangePhase.REFORMING:
            if all(sensor.leader_of(ego) == ahead for ego, ahead in lc.predecessor):
                self._lc_event(t_s, "manoeuvre_string_reformed", lc, None,
                               leaders=dict(lc.predecessor))
                sensor.set_string_lane(lc.order[0])
                lc.phase = LaneChangePhase.DONE
        return lc.phase is not LaneChangePhase.DONE

    def _join_gaps_open(self, jn: _Join) -> bool:
        """Whether the two gaps of a join (`join_gaps_m`, at this step's `sense`) are
        within `JOIN_GAP_TOLERANCE_FRAC` of the desired gaps of this step's record."""
        state = self._state
        if state is None:
            return False
        ok = True
        for gap, k in zip(self.join_gaps_m, (jn.j, jn.j + 1), strict=True):
            if k == jn.j + 1 and jn.follower is None:
                continue
            des = float(state.desired_gap_m[k])
            ok &= bool(abs(gap - des) <= JOIN_GAP_TOLERANCE_FRAC * des)
        return ok

    def _join_judges(self, jn: _Join) -> list[str]:
        """The egos whose gap judgement SUMO reads for the joiner's change: the joiner,
        its predecessor (unless the lead, SUMO's own driver) and the follower."""
        return [v for v in (jn.ahead, jn.joiner, jn.follower) if v is not None and v != "lead"]

    def _step_join(self, jn: _Join, t_s: float, sensor: SumoSensor,
                   actuator: SumoActuator) -> bool:
        """One step of a join; whether it is still going on."""
        if jn.phase is JoinPhase.PENDING:
            if t_s >= jn.cfg.time_s - 1e-9:
                self._join_event(t_s, "manoeuvre_commanded", jn)
                jn.phase = JoinPhase.OPENING
        if jn.phase is JoinPhase.OPENING:  # at the command: open only without a follower
            if self._join_gaps_open(jn):
                gap_j, gap_f = self.join_gaps_m
                self._join_event(t_s, "manoeuvre_gap_opened", jn, gap_m=round(gap_j, 6),
                                 follower_gap_m=None if jn.follower is None
                                 else round(gap_f, 6))
                tau_s, decel = self._judge
                if jn.ahead == "lead":
                    decel = max(decel, self._lead_decel_mps2)
                for vid in self._join_judges(jn):
                    actuator.set_gap_judgement(vid, tau_s, decel)
                actuator.request_lane(jn.joiner, jn.lane, LANE_CHANGE_MODE_SAFE_REQUEST,
                                      max(self._duration_s - t_s, 1.0))
                jn.phase = JoinPhase.CHANGING
        elif jn.phase is JoinPhase.CHANGING:
            if sensor.lane_index(jn.joiner) == jn.lane:
                self._join_event(t_s, "manoeuvre_lane_changed", jn)
                for vid in self._join_judges(jn):
                    actuator.set_gap_judgement(vid, *self._own)
                jn.phase = JoinPhase.REFORMING
        if jn.phase is JoinPhase.REFORMING:
            leaders = {jn.joiner: jn.ahead}
            if jn.follower is not None:
                leaders[jn.follower] = jn.joiner
            if all(sensor.leader_of(v) == ahead for v, ahead in leaders.items()):
                self._join_event(t_s, "manoeuvre_string_reformed", jn, leaders=leaders)
                jn.phase = JoinPhase.DONE
        return jn.phase is not JoinPhase.DONE

    def _join_event(self, t_s: float, event: str, jn: _Join, **extra: Any) -> None:
        self._events.append({"time_s": round(t_s, 6), "event": event, "kind": "join",
                             "vehicle": jn.joiner, "follower": jn.follower,
                             "ahead": jn.ahead, "to_lane": jn.lane,
                             "from_lane": jn.from_lane, **extra})

    def _ask(self, lc: _LaneChange, t_s: float, actuator: SumoActuator) -> None:
        vid = lc.order[lc.asked]
        if vid != lc.order[-1]:  # an ego (the lead, last, is SUMO's own driver)
            actuator.set_gap_judgement(vid, *self._judge)
        actuator.request_lane(vid, lc.lane, LANE_CHANGE_MODE_SAFE_REQUEST,
                              max(self._duration_s - t_s, 1.0))
        self._lc_event(t_s, "manoeuvre_commanded", lc, vid, order=lc.asked)

    def _lc_event(self, t_s: float, event: str, lc: _LaneChange, vid: str | None,
                  **extra: Any) -> None:
        self._events.append({"time_s": round(t_s, 6), "event": event, "kind": lc.cfg.kind,
                             "vehicle": vid, "to_lane": lc.lane, **extra})

    def _event(self, t_s: float, event: str, lv: _Leave, **extra: Any) -> None:
        self._events.append({"time_s": round(t_s, 6), "event": event, "kind": lv.cfg.kind,
                             "vehicle": lv.leaver, "follower": lv.follower,
                             "ahead": lv.ahead, **extra})

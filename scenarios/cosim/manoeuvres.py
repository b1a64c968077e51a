"""Scripted platoon manoeuvres (``[[manoeuvre]]``): the ``leave`` of an ego, the
``lane_change`` of the whole string.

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
from scenarios.cosim.routes import PLANT_EGO_ACCEL_LIMIT_MPS2
from scenarios.cosim.sensor import SumoSensor
from scenarios.cosim.state import StringState

#: SUMO's lane-change mode for a leaver: bits 8-9 = 2 ("respect the speed and brake gaps
#: of others when changing lanes" for a TraCI request), every change of its own off.
LANE_CHANGE_MODE_SAFE_REQUEST = 0b10_0000_0000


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
    """The lane a manoeuvre changes to: its ``to_lane`` where given, else the lead's
    lane + 1, or - 1 from the last lane."""
    if m is not None and m.to_lane is not None:
        return m.to_lane
    lane = sc.lead.lane
    return lane + 1 if lane + 1 < sc.road.lanes else lane - 1


class Manoeuvres:
    """Every ``[[manoeuvre]]`` of a scenario, advanced once per step by the loop."""

    def __init__(self, sc: Scenario, ids: list[str], events: list[dict[str, Any]],
                 duration_s: float, lengths_m: Any = None) -> None:
        self._events = events
        self._lengths_m = np.asarray(lengths_m if lengths_m is not None else [], float)
        #: (tau_s, decel_mps2) an asked ego shows SUMO, and its vType's own afterwards.
        self._judge = (sc.ego.time_gap_s, sc.ego.iso15622.decel_high_speed_mps2)
        self._own = (sc.simulation.step_length_s, PLANT_EGO_ACCEL_LIMIT_MPS2)
        self._duration_s = duration_s
        self._leaves = []
        self._lane_change: _LaneChange | None = None
        for m in sc.manoeuvre:
            if m.kind == "lane_change":
                self._lane_change = _LaneChange(m, list(reversed(ids)),
                                                list(zip(ids[1:], ids[:-1], strict=True)),
                                                target_lane(sc, m),
                                                {v: i for i, v in enumerate(ids)})
                continue
            j = (m.ego_index or 0) + 1  # string index (0: the lead)
            self._leaves.append(_Leave(m, ids[j], ids[j + 1] if j + 1 < len(ids) else None,
                                       ids[j - 1], target_lane(sc, m)))
        self.active = bool(self._leaves) or self._lane_change is not None

    @property
    def guiding(self) -> bool:
        """Whether an ego across follows its predecessor in the old lane now (`sense`)."""
        lc = self._lane_change
        return lc is not None and lc.phase is LaneChangePhase.CHANGING and lc.asked > 0

    @property
    def senses(self) -> bool:
        """Whether `sense` runs every step (a string's lane change: ``state.sensed_*``
        are then arrays of their own, apart from the record's truth)."""
        return self._lane_change is not None

    def sense(self, state: StringState, copy_truth: bool) -> None:
        """Every step of a run with a string's lane change, after the sensor (and the
        radar): with the ideal sensor (``copy_truth``) the ACC law's view of the leader
        is first set to the truth; then, while `guiding`, the front-most ego across
        follows its predecessor still in the old lane, as if that drove ahead in the
        new lane, unless its own leader there is nearer (the module docstring)."""
        lc = self._lane_change
        assert lc is not None
        if copy_truth:
            state.sensed_gap_m[:] = state.gap_m
            state.sensed_leader[:] = state.has_leader
        if not self.guiding:
            return
        j = lc.index[lc.order[lc.asked - 1]]  # the ego across
        p = lc.index[lc.order[lc.asked]]      # its predecessor, in the old lane
        gap_m = state.pos_m[p] - self._lengths_m[p] - state.pos_m[j]
        if not state.sensed_leader[j] or gap_m < state.sensed_gap_m[j]:
            state.sensed_gap_m[j] = gap_m
            state.sensed_leader[j] = True
            state.leader_speed_mps[j] = state.speed_mps[p]
            state.leader_accel_mps2[j] = state.accel_mps2[p]

    def on_step(self, t_s: float, sensor: SumoSensor, actuator: SumoActuator) -> None:
        """Advance the manoeuvres at SUMO time ``t_s`` (after the string's speeds are set)."""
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

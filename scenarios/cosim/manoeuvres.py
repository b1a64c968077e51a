"""Scripted platoon manoeuvres (``[[manoeuvre]]``): the ``leave`` of an ego.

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
The follower's V2V feed-forward (cooperative mode) applies only behind its string
predecessor, so after the leave the follower runs radar-only.

What the manoeuvre did is measured from the time series afterwards
(`analysis.manoeuvres`, ``metrics.json``'s ``manoeuvres``).  SUMO is reached only
through the sensor and the actuator, as by the cut-in.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

from scenarios.config.schema import ManoeuvreConfig, Scenario
from scenarios.cosim.actuator import SumoActuator
from scenarios.cosim.sensor import SumoSensor

#: SUMO's lane-change mode for a leaver: bits 8-9 = 2 ("respect the speed and brake gaps
#: of others when changing lanes" for a TraCI request), every change of its own off.
LANE_CHANGE_MODE_SAFE_REQUEST = 0b10_0000_0000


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
    phase: LeavePhase = LeavePhase.PENDING


def target_lane(sc: Scenario) -> int:
    """The lane a leaver changes to: the lead's lane + 1, or - 1 from the last lane."""
    lane = sc.lead.lane
    return lane + 1 if lane + 1 < sc.road.lanes else lane - 1


class Manoeuvres:
    """Every ``[[manoeuvre]]`` of a scenario, advanced once per step by the loop."""

    def __init__(self, sc: Scenario, ids: list[str], events: list[dict[str, Any]],
                 duration_s: float) -> None:
        self._events = events
        self._lane = target_lane(sc) if sc.manoeuvre else -1
        self._duration_s = duration_s
        self._leaves = []
        for m in sc.manoeuvre:
            j = m.ego_index + 1  # string index (0: the lead)
            self._leaves.append(_Leave(m, ids[j], ids[j + 1] if j + 1 < len(ids) else None,
                                       ids[j - 1]))
        self.active = bool(self._leaves)

    def on_step(self, t_s: float, sensor: SumoSensor, actuator: SumoActuator) -> None:
        """Advance the manoeuvres at SUMO time ``t_s`` (after the string's speeds are set)."""
        busy = False
        for lv in self._leaves:
            if lv.phase is LeavePhase.PENDING and t_s >= lv.cfg.time_s - 1e-9:
                actuator.request_lane(lv.leaver, self._lane, LANE_CHANGE_MODE_SAFE_REQUEST,
                                      max(self._duration_s - t_s, 1.0))
                self._event(t_s, "manoeuvre_commanded", lv, to_lane=self._lane)
                lv.phase = LeavePhase.CHANGING
            elif lv.phase is LeavePhase.CHANGING:
                if sensor.lane_index(lv.leaver) == self._lane:
                    self._event(t_s, "manoeuvre_lane_changed", lv, to_lane=self._lane)
                    lv.phase = LeavePhase.CLOSING
            if lv.phase is LeavePhase.CLOSING:
                if lv.follower is None:  # the last ego: no gap to close
                    lv.phase = LeavePhase.DONE
                elif sensor.leader_of(lv.follower) == lv.ahead:
                    self._event(t_s, "manoeuvre_leader_changed", lv, leader=lv.ahead)
                    lv.phase = LeavePhase.DONE
            busy |= lv.phase is not LeavePhase.DONE
        self.active = busy

    def _event(self, t_s: float, event: str, lv: _Leave, **extra: Any) -> None:
        self._events.append({"time_s": round(t_s, 6), "event": event, "kind": lv.cfg.kind,
                             "vehicle": lv.leaver, "follower": lv.follower,
                             "ahead": lv.ahead, **extra})

"""What happens to the string from outside: the scripted cut-in, collisions.

Each handler is called once per step by the loop, reads through the sensor, writes
through the actuator, and appends its events (dicts with ``time_s`` and ``event``)
to the run's event list.
"""

from __future__ import annotations

import enum
from typing import Any

import numpy as np

from scenarios.config.schema import Scenario
from scenarios.cosim.actuator import SumoActuator
from scenarios.cosim.routes import adjacent_lane
from scenarios.cosim.sensor import SumoSensor
from scenarios.cosim.state import StringState

#: The cut-in vehicle's id and vType.
CUTTER_ID = "cutter"


class CutInPhase(enum.Enum):
    """Where the scripted cut-in is."""

    OFF = "off"            # not in the scenario
    PENDING = "pending"    # before ``cut_in.time_s``
    INSERTING = "inserting"  # added beside the gap, SUMO inserts it at the next step
    DONE = "done"          # steered into the ego lane (or skipped)


class CutIn:
    """A car inserted in the next lane beside the gap ahead of ``cut_in.ego_index``, at
    ``cut_in.gap_fraction`` of that gap and the ego's speed, then steered into the
    string's lane over ``cut_in.duration_s`` (its own lane changes off)."""

    def __init__(self, sc: Scenario, ids: list[str], events: list[dict[str, Any]]) -> None:
        self._cfg = sc.cut_in
        self._string_lane = sc.lead.lane
        self._lane = adjacent_lane(sc)
        self._ids = ids
        self._events = events
        self.phase = CutInPhase.PENDING if self._cfg.enabled else CutInPhase.OFF

    def on_step(self, t_s: float, state: StringState, sensor: SumoSensor,
                actuator: SumoActuator) -> None:
        """Advance the cut-in at SUMO time ``t_s`` (after the string's speeds are set)."""
        if self.phase is CutInPhase.PENDING and t_s >= self._cfg.time_s:
            self._insert(t_s, state, actuator)
        elif self.phase is CutInPhase.INSERTING:
            if CUTTER_ID not in sensor.vehicle_ids():
                return  # not inserted yet (insertion happens at the next step)
            actuator.change_lane(CUTTER_ID, self._string_lane, self._cfg.duration_s)
            self._events.append({"time_s": t_s, "event": "cut_in_lane_change",
                                 "vehicle": CUTTER_ID})
            self.phase = CutInPhase.DONE

    def _insert(self, t_s: float, state: StringState, actuator: SumoActuator) -> None:
        j = self._cfg.ego_index + 1
        if not np.isfinite(state.gap_m[j]):
            self._events.append({"time_s": t_s, "event": "cut_in_skipped",
                                 "reason": "ego has no leader"})
            self.phase = CutInPhase.DONE
            return
        s = state.pos_m[j] + self._cfg.gap_fraction * state.gap_m[j]
        actuator.add_vehicle(CUTTER_ID, CUTTER_ID, self._lane, s, state.speed_mps[j])
        self._events.append({"time_s": t_s, "event": "cut_in_added", "ahead_of": self._ids[j],
                             "pos_m": s})
        self.phase = CutInPhase.INSERTING


class CollisionLog:
    """SUMO reports a contact at every step while it lasts (``collision.action warn``):
    one event per pair and contact episode, never hidden."""

    def __init__(self) -> None:
        self.events: list[dict[str, Any]] = []
        self._in_contact: set[tuple[str, str]] = set()

    def update(self, collisions: Any, t_s: float) -> None:
        """Record the new contacts among SUMO's collisions of the step that ended at ``t_s``."""
        touching = set()
        for c in collisions:
            pair = (c.collider, c.victim)
            touching.add(pair)
            if pair not in self._in_contact:
                self.events.append(
                    {"time_s": round(t_s, 6), "collider": c.collider, "victim": c.victim,
                     "type": c.type, "lane": c.lane, "speed_mps": c.colliderSpeed})
        self._in_contact = touching

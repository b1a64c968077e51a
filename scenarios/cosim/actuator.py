"""Every write-side SUMO call of a run (the egos' speeds: one setSpeed each per step, mapped
over libsumo's C setter)."""

from __future__ import annotations

from collections import deque
from typing import Any

from scenarios.cosim.routes import ROUTE_ID
from scenarios.cosim.sumo_io import call

#: SUMO's speed mode 0: no safety checks, SUMO realises the speed it is given.
SPEED_MODE_PLANT = 0
#: Lane-change mode 0: the vehicle never changes lane on its own.
LANE_CHANGE_MODE_NONE = 0


class SumoActuator:
    """Writes to a SUMO connection: speeds, modes, added vehicles, lane changes."""

    def __init__(self, conn: Any, ids: list[str]) -> None:
        vehicle = conn.vehicle
        self._vehicle = vehicle
        self._set_speed = call(conn, "vehicle", "setSpeed")
        self.ego_ids = ids[1:]

    def take_control(self, plant_driven: bool, *, ego_lane_changes: bool = False) -> None:
        """After insertion: plant-driven egos in speed mode 0; no string vehicle changes
        lane on its own, unless ``ego_lane_changes`` (mixed traffic): the egos then keep
        SUMO's default lane-change mode (SUMO's model decides their lane changes, the
        plant still their speed)."""
        for vid in self.ego_ids:
            if plant_driven:
                self._vehicle.setSpeedMode(vid, SPEED_MODE_PLANT)
            if not ego_lane_changes:
                self._vehicle.setLaneChangeMode(vid, LANE_CHANGE_MODE_NONE)
        self._vehicle.setLaneChangeMode("lead", LANE_CHANGE_MODE_NONE)

    def act(self, lead_speed_mps: float, plant: Any = None) -> None:
        """The step's writes: the lead's next profile speed, the plant's new speeds."""
        self.set_lead_speed(lead_speed_mps)
        if plant is not None:
            self.set_ego_speeds(plant.speed_mps)

    def set_lead_speed(self, speed_mps: float) -> None:
        """The lead's next speed (SUMO's default speed mode keeps the lead safe)."""
        self._set_speed("lead", speed_mps)

    def set_ego_speeds(self, speed_mps: Any) -> None:
        """The plant's speeds for the egos (realised exactly under speed mode 0)."""
        speeds = speed_mps.tolist()
        if len(speeds) != len(self.ego_ids):
            raise ValueError(f"{len(speeds)} speeds for {len(self.ego_ids)} egos")
        # libsumo's C setter mapped and consumed in C: no Python bytecode per ego
        deque(map(self._set_speed, self.ego_ids, speeds), maxlen=0)

    def add_vehicle(self, vid: str, type_id: str, lane: int, pos_m: float,
                    speed_mps: float) -> None:
        """Insert a vehicle on the road now."""
        self._vehicle.add(vid, ROUTE_ID, typeID=type_id, depart="now", departLane=str(lane),
                          departPos=f"{pos_m:.2f}", departSpeed=f"{speed_mps:.3f}")

    def change_lane(self, vid: str, lane: int, duration_s: float) -> None:
        """Make ``vid`` change to ``lane`` now (its own lane changes off)."""
        self._vehicle.setLaneChangeMode(vid, LANE_CHANGE_MODE_NONE)
        self._vehicle.changeLane(vid, lane, duration_s)

    def set_gap_judgement(self, vid: str, tau_s: float, decel_mps2: float) -> None:
        """The headway and deceleration SUMO's models read for ``vid`` (its own lane-change
        model judges a gap ahead by them; speed mode 0 keeps its speed the plant's)."""
        self._vehicle.setTau(vid, tau_s)
        self._vehicle.setDecel(vid, decel_mps2)

    def set_lane_change_mode(self, vid: str, mode: int) -> None:
        """SUMO's lane-change mode of ``vid`` (an on-ramp's gate)."""
        self._vehicle.setLaneChangeMode(vid, mode)

    def request_lane(self, vid: str, lane: int, mode: int, duration_s: float) -> None:
        """Ask SUMO to move ``vid`` to ``lane`` under lane-change mode ``mode`` (which
        says how the request treats the other cars' gaps), held for ``duration_s``."""
        self._vehicle.setLaneChangeMode(vid, mode)
        self._vehicle.changeLane(vid, lane, duration_s)

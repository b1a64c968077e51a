"""What a run keeps: the signal buffers, the background samples, the energy, `RunData`.

The recorder owns the buffers of every string signal (`analysis.signals`), shape
``(rows, n)`` preallocated for the whole run, and copies the string's state into
row ``k`` once the step ``k`` is read and decided.  The first ``simulation.warmup_s``
are simulated but not recorded (no rows, no background samples, no energy), so
nothing of the warm-up reaches the metrics.  The powertrain (energy and state of
charge of the egos; no feedback on the control) integrates the recorded rows in blocks
of `PT_BLOCK_STEPS` once the loop is over (`Recorder.finish`): nothing of it is on a
step's path.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from analysis.signals import BACKGROUND_SIGNALS, signal_names
from scenarios.config.schema import Scenario
from scenarios.cosim.state import StringState

#: Signals decided by the control of a step (NaN on a run's last row).
_DECIDED = ("gap_mode", "control_u", "traction_force_n", "s1_mps", "s2_n", "saturated")
#: Rows the powertrain integrates at once (its battery window is shared over a block).
PT_BLOCK_STEPS = 10
#: Tidy columns of a background sample (the signals of `BACKGROUND_SIGNALS` and more).
BACKGROUND_COLUMNS = ("step", "time_s", "vehicle", "x_m", "y_m", "z_m", "speed_mps", "lane",
                      "pos_m")
assert set(BACKGROUND_SIGNALS) <= set(BACKGROUND_COLUMNS)


@dataclass
class RunData:
    """Everything a run produced, in arrays (string vehicles: lead first, then egos)."""

    scenario: Scenario
    time_s: np.ndarray
    steps: np.ndarray  # step index k of each row (time_s = k * step_length_s)
    vehicle_ids: list[str]
    signals: dict[str, np.ndarray]  # name -> (n_rows, n_string)
    background: dict[str, np.ndarray]  # tidy columns for background vehicles
    collisions: list[dict[str, Any]]
    n_steps_done: int
    complete: bool
    error: str | None
    wall_time_s: float
    sumo_time_s: float
    energy: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    road_xyz: np.ndarray | None = None
    lengths_m: np.ndarray | None = None  # of the string (lead first), m
    speed_mismatch_mps: float = 0.0  # max |SUMO speed - plant speed|, sampled each second
    # max |SUMO's lane position - the one integrated from the plant's speed|, m, sampled
    # at the same cadence (`scenarios.cosim.sensor.SumoSensor`)
    position_mismatch_m: float | None = 0.0  # None: not checked (mixed traffic)
    loop_time_s: float = 0.0  # wall time of the stepping loop alone (no set-up, no outputs)
    # Wall time of the run's stages, s (`scenarios.cosim.clock.StageClock`): set-up, SUMO
    # start, insertion, loop (of which SUMO's steps), SUMO close, finish; the writer adds
    # the output stages.
    timings_s: dict[str, float] = field(default_factory=dict)
    # Per plant-driven ego: the drawn mass_kg, actuator_lag_s, actuator_delay_s.
    ego_parameters: dict[str, dict[str, float]] = field(default_factory=dict)
    # Mixed traffic (`scenarios.cosim.traffic`): SUMO's detector counts and lane changes
    # and where the dropped lanes end; None otherwise.
    traffic: dict[str, Any] | None = None

    @property
    def ego_ids(self) -> list[str]:
        return self.vehicle_ids[1:]


#: Signals `Recorder.finish` writes or changes after the loop (3-D positions, SOC, the
#: leader values without a leader): not in a `LoopEnd`.
FINISHED_SIGNALS = ("x_m", "y_m", "z_m", "soc", "leader_speed_mps", "leader_accel_mps2")


@dataclass(frozen=True)
class LoopEnd:
    """What a run's loop recorded, before `Recorder.finish` (the powertrain, the 3-D
    positions): the attributes of `RunData` that the run's figures read, so that they
    can start while the run finishes.  ``signals``: views of the recorded rows of every
    signal but `FINISHED_SIGNALS`; ``background`` is empty (its columns are made by
    `finish`)."""

    scenario: Scenario
    time_s: np.ndarray
    steps: np.ndarray
    vehicle_ids: list[str]
    signals: dict[str, np.ndarray]
    events: list[dict[str, Any]]
    lengths_m: np.ndarray | None = None
    road_xyz: np.ndarray | None = None
    background: dict[str, np.ndarray] = field(default_factory=dict)
    traffic: dict[str, Any] | None = None


def _buffers(shape: tuple[int, int], shared: bool) -> dict[str, np.ndarray]:
    """A NaN-filled ``shape`` buffer per signal, in one shared region if ``shared`` (and
    shared memory is available), else plain arrays."""
    names = signal_names()
    if shared:
        from scenarios.cosim import shared_buffers

        if shared_buffers.available():
            region = shared_buffers.SharedRegion(
                shared_buffers.SharedRegion.nbytes_for([shape] * len(names), 8))
            return {name: region.array(shape, np.float64, np.nan) for name in names}
    return {name: np.full(shape, np.nan) for name in names}


class Recorder:
    """Buffers of one run (see the module docstring).

    Parameters
    ----------
    time_s : ndarray (n_steps + 1,)
        The run's time grid, s.
    n_vehicles : int
        Length of the string (lead + egos).
    first_step : int
        Index of the first recorded step (the end of the warm-up).
    background_every : int
        Background vehicles are sampled every this many steps.
    powertrain : Powertrain or None
        The egos' powertrain (plant-driven egos only).
    shared : bool
        Keep the buffers in shared memory (`scenarios.cosim.shared_buffers`, where it is
        available), so that output workers map them instead of receiving a copy.
    """

    def __init__(self, time_s: np.ndarray, n_vehicles: int, *, first_step: int,
                 background_every: int, powertrain: Any = None,
                 shared: bool = False) -> None:
        self.time_s = time_s
        self.first_step = first_step
        rows = max(time_s.size - first_step, 0)
        self.buffers = _buffers((rows, n_vehicles), shared)
        # The background samples as the sensor gave them, step by step (their tidy
        # columns are made once, at the end: `_background_columns`).
        self._background_samples: list[tuple[int, float, list[tuple[Any, ...]]]] = []
        self._background_every = background_every
        self._powertrain = powertrain
        self.rows_done = 0
        self.speed_mismatch_mps = 0.0  # max |SUMO's realised speed - the plant's|
        self._dt_s = float(time_s[1] - time_s[0]) if time_s.size > 1 else 0.0

    def record(self, k: int, state: StringState, *, decided: bool) -> None:
        """Row of step ``k`` from the state (``decided``: the control of step ``k`` ran)."""
        r = k - self.first_step
        if r < 0:
            return
        b = self.buffers
        b["pos_m"][r] = state.pos_m
        b["speed_mps"][r] = state.speed_mps
        b["accel_mps2"][r] = state.accel_mps2
        b["gap_m"][r] = state.gap_m
        b["grade_pct"][r] = np.tan(state.grade_rad) * 100.0
        b["leader_speed_mps"][r] = state.leader_speed_mps  # masked where no leader: finish
        b["desired_speed_mps"][r, 0] = state.desired_speed_mps[0]
        b["desired_gap_m"][r, 1:] = state.desired_gap_m[1:]
        if decided:
            b["desired_speed_mps"][r, 1:] = state.desired_speed_mps[1:]
            b["leader_accel_mps2"][r] = state.leader_accel_mps2
            for name in _DECIDED:
                b[name][r, 1:] = getattr(state, name)[1:]
        self.rows_done = r + 1

    def check_realised(self, realised_mps: np.ndarray, plant_mps: np.ndarray) -> None:
        """Keep the largest difference between SUMO's realised and the plant's speeds."""
        if realised_mps.size:
            diff = float(np.max(np.abs(realised_mps - plant_mps)))
            self.speed_mismatch_mps = max(self.speed_mismatch_mps, diff)

    def wants_check(self, k: int) -> bool:
        """Whether step ``k`` checks SUMO's realised speeds (at the background cadence)."""
        return k % self._background_every == 0

    def wants_background(self, k: int) -> bool:
        """Whether step ``k`` samples the background vehicles."""
        return k >= self.first_step and k % self._background_every == 0

    def record_background(self, k: int, t_s: float, samples: list[tuple[Any, ...]]) -> None:
        """Keep the sensor's background samples of step ``k`` (time ``t_s``)."""
        if samples:
            self._background_samples.append((k, t_s, samples))

    def _background_columns(self) -> dict[str, np.ndarray]:
        """The tidy columns (`BACKGROUND_COLUMNS`) of every background sample kept."""
        cols: dict[str, list[Any]] = {k: [] for k in BACKGROUND_COLUMNS}
        for k, t_s, samples in self._background_samples:
            vid, xyz, speed, lane, pos = zip(*samples, strict=True)
            x, y, z = zip(*xyz, strict=True)
            cols["step"].extend([k] * len(samples))
            cols["time_s"].extend([t_s] * len(samples))
            for name, values in (("vehicle", vid), ("x_m", x), ("y_m", y), ("z_m", z),
                                 ("speed_mps", speed), ("lane", lane), ("pos_m", pos)):
                cols[name].extend(values)
        return {k: np.asarray(v) for k, v in cols.items()}

    def _powertrain_rows(self, stop: int) -> None:
        """Energy of the egos over rows ``[0, stop)``, in blocks of `PT_BLOCK_STEPS` (the
        last may be shorter); writes their SOC."""
        if stop > 0:
            b = self.buffers
            b["soc"][:stop, 1:] = self._powertrain.run_blocks(
                b["speed_mps"][:stop, 1:], b["traction_force_n"][:stop, 1:], self._dt_s,
                PT_BLOCK_STEPS)

    def loop_end(self, sc: Scenario, ids: list[str], *, events: list[dict[str, Any]],
                 lengths_m: np.ndarray | None = None,
                 traffic: dict[str, Any] | None = None) -> LoopEnd:
        """The rows recorded so far as a `LoopEnd` (views, before `finish`)."""
        rows, t0 = self.rows_done, self.first_step
        return LoopEnd(scenario=sc, time_s=self.time_s[t0:t0 + rows],
                       steps=np.arange(t0, t0 + rows), vehicle_ids=ids,
                       signals={name: arr[:rows] for name, arr in self.buffers.items()
                                if name not in FINISHED_SIGNALS},
                       events=events, lengths_m=lengths_m, traffic=traffic)

    def finish(self, sc: Scenario, ids: list[str], net: Any, **status: Any) -> RunData:
        """The run's `RunData`: rows recorded so far, 3-D positions from the road geometry
        (no per-step SUMO call), the energy totals.  ``status``: the remaining `RunData`
        fields (``collisions``, ``complete``, ``error``...)."""
        rows = self.rows_done
        energy: dict[str, np.ndarray] = {}
        if self._powertrain is not None:
            # Every row with a control: the last row of a run has none.
            self._powertrain_rows(min(rows, self.buffers["pos_m"].shape[0] - 1))
            energy = {k: np.asarray(v) for k, v in self._powertrain.summary().items()}
        b = self.buffers
        # No leader in radar range (the gap is inf), and the lead (its leader is not
        # read): no leader values.
        no_leader = ~np.isfinite(b["gap_m"])
        no_leader[:, 0] = True
        for name in ("leader_speed_mps", "leader_accel_mps2"):
            b[name][no_leader] = np.nan
        d = b["pos_m"]
        road = net.road
        x, y, z = road.xyz_at(net.dist_m(np.nan_to_num(d, nan=0.0)))
        valid = np.isfinite(d)
        b["x_m"][:] = np.where(valid, x, np.nan)
        b["y_m"][:] = np.where(valid, y, np.nan)
        b["z_m"][:] = np.where(valid, z, np.nan)
        t0 = self.first_step
        return RunData(
            scenario=sc, time_s=self.time_s[t0:t0 + rows], steps=np.arange(t0, t0 + rows),
            vehicle_ids=ids,
            signals={name: arr[:rows] for name, arr in b.items()},
            background=self._background_columns(),
            energy=energy, road_xyz=np.column_stack([road.x_m, road.y_m, road.z_m]),
            **status,
        )

"""Scenario files: TOML loaded into typed, frozen configuration with units in the names.

A scenario file has the sections below; every key is optional (the defaults are
the bundled highway scenario).  Unknown keys (with a "did you mean"), wrong types,
values out of range and fields that do not apply to the chosen ``[lead.profile]``
kind are all reported at once, as `scenarios.config.errors.ConfigErrors` (a
`ConfigError` holding one ``section.key: value: reason`` per error).

``[simulation]``  step, duration, seed, plant sub-step.
``[road]``        the road file (``"bundled"`` or a CSV path relative to the scenario
                  file), lanes, speed limit, optional reserved platoon lane.
``[lead]``        the SUMO lead vehicle and its speed profile ``[lead.profile]``.
``[ego]``         the controlled string: count, controller, spacing policy, ACC
                  settings, vehicle parameters ``[ego.vehicle]``, heterogeneity
                  ``[ego.heterogeneity]``, gains ``[ego.pid]`` / ``[ego.smc]``,
                  the sensor ``[ego.sensor]`` (a radar, or the ideal oracle).
``[v2v]``         the simulated V2V link for the cooperative mode.
``[background]``  SUMO background traffic.
``[cut_in]``      an optional cut-in by a background vehicle.
``[[manoeuvre]]`` scripted platoon manoeuvres (``kind = "leave"``, ``"lane_change"`` or ``"join"``),
                  one table each.
``[output]``      recording, plots, sampling and SUMO's own output files.
``[energy]``      which model gives the egos' energy figures (ours or FASTSim's).

Every field is documented in the ``Attributes`` section of its class below; those
texts, the types, the defaults and the bounds in the fields' metadata are also what
``hev-acc schema`` prints as a JSON Schema (`scenarios.config.jsonschema`).

Values left to the tool ("auto") are ``None`` in the configuration and absent from a
file: ``lead.start_pos_m``, ``lead.initial_speed_mps``, ``ego.initial_gap_m`` (computed
by `scenarios.config.resolve`), ``road.grade_smoothing_m`` (each car's own length) and
``ego.heterogeneity.delay_min_s`` / ``delay_max_s`` (no spread).
``scenarios.config.resolve.resolved`` fills in the first three (what a run writes to
``scenario.toml``), and `apply_overrides` works on the scenario as given, so
overriding ``ego.time_gap_s`` still moves an automatic initial gap.

Why hand-written and not a validation library
---------------------------------------------
We weighed pydantic v2 and msgspec against these frozen dataclasses and kept the
dataclasses (the standard library; no new dependency):

* msgspec stops at the first validation error, and reporting every error of a file
  at once is a requirement; its error texts are its own.
* pydantic v2 collects every error and writes JSON Schema, but every error type would
  need translating into our one-line ``field: value: reason`` contract (with the value's
  ``repr`` and the same reasons as `acc_ctrl.errors`, which `acc_ctrl.params` shares
  and which must not depend on pydantic); its lax mode coerces ``1`` to ``true`` and
  ``"1.5"`` to 1.5, so every model needs strict mode and custom validators for NaN,
  the cross-field rules and the per-kind profile fields anyway; and the co-simulation
  relies on plain frozen dataclasses (``dataclasses.replace``, equality, hashing).
  It is also a compiled dependency (pydantic-core) for a few hundred lines of checks.
* What a library would have given us -- collecting errors, "did you mean", the JSON
  Schema -- is about 250 lines here (`scenarios.config.errors`, this module,
  `scenarios.config.jsonschema`), tested by the hypothesis fuzz tests of
  ``tests/scenarios/test_bad_input.py``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from acc_ctrl.errors import (
    ConfigError,
    check_nonnegative,
    check_positive,
    check_range,
)
from scenarios.config.errors import Collector, ConfigErrors, did_you_mean

Controller = Literal["pid", "smc", "sumo-acc", "sumo-cacc", "idm", "krauss"]
ProfileKind = Literal["paper", "constant", "steps", "sine", "brake", "stop_and_go", "trace",
                      "multisine"]
#: SUMO's own output files a run can write (`scenarios.cosim.sumo_io.SUMO_OUTPUTS`).
SumoOutput = Literal["fcd", "emission", "tripinfo", "summary"]

#: The ``[lead.profile]`` fields each kind reads (`scenarios.config.profiles`); any
#: other field given with that kind is an error.  ``kind`` itself always applies.
PROFILE_FIELDS: dict[str, tuple[str, ...]] = {
    "paper": ("scale", "filter_time_s"),
    "constant": ("speed_mps", "filter_time_s"),
    "steps": ("speed_mps", "times_s", "speeds_mps", "filter_time_s"),
    "sine": ("speed_mps", "amplitude_mps", "frequency_hz", "start_s", "filter_time_s"),
    "brake": ("speed_mps", "start_s", "decel_mps2", "low_speed_mps", "hold_s", "accel_mps2",
              "filter_time_s"),
    "stop_and_go": ("speed_mps", "start_s", "decel_mps2", "low_speed_mps", "hold_s",
                    "period_s", "accel_mps2", "filter_time_s"),
    "trace": ("csv", "trace_filter_s"),
    "multisine": ("speed_mps", "amplitude_mps", "frequencies_hz", "start_s", "filter_time_s"),
}
assert set(PROFILE_FIELDS) == set(get_args(ProfileKind))

# Bounds that keep a run within what SUMO accepts and the run's arrays fit in memory.
MIN_STEP_LENGTH_S = 1e-3  # SUMO counts time in milliseconds
MAX_STEPS = 1e7  # duration_s / step_length_s: ~1.4 GB of signals per vehicle
MAX_SUBSTEPS = 1000  # plant sub-steps per SUMO step
MAX_SEED = 2**31 - 1  # SUMO's --seed is a 32-bit int
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


# --------------------------------------------------------------------------- field kinds
# The bounds live in the field's metadata: the checks and the JSON Schema read them.
def _positive(default: Any) -> Any:
    """Finite and > 0."""
    return field(default=default, metadata={"bounds": ("gt", 0.0, None)})


def _nonneg(default: Any) -> Any:
    """Finite and >= 0."""
    return field(default=default, metadata={"bounds": ("ge", 0.0, None)})


def _within(default: Any, lo: float, hi: float) -> Any:
    """Finite and in [lo, hi]."""
    return field(default=default, metadata={"bounds": ("ge", lo, hi)})


def _check_bounds(obj: Any, path: str, col: Collector) -> None:
    for f in dataclasses.fields(obj):
        bounds = f.metadata.get("bounds")
        value = getattr(obj, f.name)
        if bounds is None or value is None:
            continue
        fp = _dotted(path, f.name)
        kind, lo, hi = bounds
        items = list(enumerate(value)) if isinstance(value, tuple) else [(None, value)]
        for i, v in items:
            where = fp if i is None else f"{fp}[{i}]"
            if not col.ok(where):
                continue
            try:
                if kind == "gt":
                    check_positive(where, v)
                elif hi is None:
                    check_nonnegative(where, v)
                else:
                    check_range(where, v, lo, hi)
            except ConfigError as exc:
                # an old file's -1.0 "automatic" sentinel: say how to ask for it now
                hint = " (leave it out for the automatic value)" if f.default is None else ""
                col.add(exc.field, exc.value, exc.reason + hint)


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class SimulationConfig:
    """Time base of the co-simulation.

    Attributes
    ----------
    step_length_s : float
        SUMO's step and the controller period, s (0.001 to 1).
    duration_s : float
        Simulated time, s (at most 1e7 steps).
    plant_substep_s : float
        Integration step of the HEV plant, s; divides ``step_length_s`` (and the
        actuator delay), at most 1000 sub-steps per step.
    seed : int
        Seed of SUMO and of every random draw of the run (0 to 2**31 - 1).
    warmup_s : float
        Time at the start of the run left out of the metrics, s.
    """

    step_length_s: float = field(default=0.1, metadata={
        "bounds": ("gt", 0.0, None), "schema": {"minimum": MIN_STEP_LENGTH_S, "maximum": 1.0}})
    duration_s: float = _positive(300.0)
    plant_substep_s: float = _positive(0.1)
    seed: int = field(default=0, metadata={"schema": {"minimum": 0, "maximum": MAX_SEED}})
    warmup_s: float = _nonneg(0.0)

    def validate(self, p: str, col: Collector) -> None:
        step = f"{p}.step_length_s"
        if col.ok(step):
            if self.step_length_s > 1.0:
                col.add(step, self.step_length_s, "must be <= 1 s")
            elif self.step_length_s < MIN_STEP_LENGTH_S:
                col.add(step, self.step_length_s,
                        "must be >= 0.001 s (SUMO's time resolution)")
        if col.ok(step, f"{p}.duration_s") and self.duration_s / self.step_length_s > MAX_STEPS:
            col.add(f"{p}.duration_s", self.duration_s,
                    f"more than {MAX_STEPS:.0e} steps of step_length_s")
        sub = f"{p}.plant_substep_s"
        if col.ok(step, sub):
            ratio = self.step_length_s / self.plant_substep_s
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                col.add(sub, self.plant_substep_s, "must divide step_length_s")
            elif round(ratio) > MAX_SUBSTEPS:
                col.add(sub, self.plant_substep_s,
                        f"more than {MAX_SUBSTEPS} sub-steps per step_length_s")
        if col.ok(f"{p}.seed") and not 0 <= self.seed <= MAX_SEED:
            col.add(f"{p}.seed", self.seed, f"must be in [0, {MAX_SEED}] (SUMO's --seed)")


@dataclass(frozen=True)
class OnRampConfig:
    """An on-ramp ``[road.on_ramp]``: a one-lane ramp joins the road at ``at_m`` on an
    acceleration lane to the right of lane 0 (`sumo_nets.netbuild`), and a flow of
    SUMO's drivers (Krauss, ``background.sigma``, the background's speed factors)
    enters from it and merges into lane 0, the string's lane, under SUMO's lane-change
    model (`scenarios.cosim.ramp`).

    Attributes
    ----------
    enabled : bool
        Whether the road has the ramp (needs lead.lane 0, ego.controller pid or smc).
    at_m : float
        Where the ramp's lane joins the road (the acceleration lane's start): position
        along the road, m (from its start).
    accel_lane_m : float
        Length of the acceleration lane beside lane 0, m (at least 50).
    ramp_length_m : float
        Length of the ramp before the acceleration lane, m.
    speed_limit_mps : float
        Speed limit on the ramp, m/s.
    flow_vehicles_per_hour : float
        Cars entering the ramp, vehicles/h (evenly spaced, SUMO's ``vehsPerHour``).
    begin_s : float
        When the first ramp car enters the ramp, s.
    lc_assertive : float
        The ramp drivers' assertiveness in SUMO's LC2013 model (``lcAssertive``; 1:
        SUMO's default): the gaps they accept ahead and behind are their secure gaps
        divided by it.
    """

    enabled: bool = False
    at_m: float = _positive(2000.0)
    accel_lane_m: float = _positive(250.0)
    ramp_length_m: float = _positive(300.0)
    speed_limit_mps: float = _within(25.0, 1.0, 70.0)
    flow_vehicles_per_hour: float = _within(600.0, 0.0, 3600.0)
    begin_s: float = _nonneg(0.0)
    lc_assertive: float = _within(1.0, 0.1, 10.0)

    def validate(self, p: str, col: Collector) -> None:
        from sumo_nets.netbuild import RAMP_MIN_ACCEL_LANE_M

        if self.enabled and col.ok(f"{p}.accel_lane_m") \
                and self.accel_lane_m < RAMP_MIN_ACCEL_LANE_M:
            col.add(f"{p}.accel_lane_m", self.accel_lane_m,
                    f"too short: an acceleration lane needs >= {RAMP_MIN_ACCEL_LANE_M:g} m")


@dataclass(frozen=True)
class RoadConfig:
    """The road and the SUMO network built from it.

    Attributes
    ----------
    csv : str
        The road file: ``"bundled"`` (the 10 km Nowra - Batemans Bay road) or a CSV
        path, relative to the scenario file (Table 1 layout or x_m, y_m, z_m).
    lanes : int
        Lanes of the road (1 to 8).
    speed_limit_mps : float
        Speed limit of every lane, m/s.
    lane_width_m : float
        Width of a lane, m.
    reserved_lane : bool
        Reserve the lead's lane for the lead and the egos (a platoon lane; needs
        lanes >= 2).
    grade_smoothing_m : float
        Length over which the grade under a car is averaged, m (0: the grade at the
        car's middle).  Left out: each car's own length.
    on_ramp : table
        ``[road.on_ramp]``: an on-ramp merging into lane 0 (left out of files while
        disabled).
    """

    csv: str = "bundled"
    lanes: int = _within(3, 1, 8)
    speed_limit_mps: float = _within(33.33, 1.0, 70.0)
    lane_width_m: float = _within(3.5, 2.0, 6.0)
    reserved_lane: bool = False
    grade_smoothing_m: float | None = _nonneg(None)
    # Left out of files and hashes while it is the default (disabled): every scenario
    # without a ramp keeps its hash.
    on_ramp: OnRampConfig = field(default_factory=OnRampConfig,
                                  metadata={"omit_default": True})

    def validate(self, p: str, col: Collector) -> None:
        if self.reserved_lane and col.ok(f"{p}.lanes") and self.lanes < 2:
            col.add(f"{p}.reserved_lane", True, "needs lanes >= 2")
        if self.on_ramp.enabled and self.reserved_lane:
            col.add(f"{p}.reserved_lane", True, "not with road.on_ramp (it merges into lane 0)")


@dataclass(frozen=True)
class ProfileConfig:
    """Speed profile of the lead (or set speed of a lone ego), m/s over time.

    Each kind reads only some of the fields (`PROFILE_FIELDS`); giving another one is
    an error.  ``paper``: the steps and ramps of MODEL.md Sec. 8, deviations from
    20 m/s times ``scale``.  ``constant``: ``speed_mps``.  ``steps``: ``speed_mps``
    until the first of ``times_s``, then ``speeds_mps``, held.  ``sine``:
    ``speed_mps + amplitude_mps sin(2 pi frequency_hz (t - start_s))`` from ``start_s``.
    ``brake``: cruise at ``speed_mps``, brake at ``decel_mps2`` from ``start_s`` down to
    ``low_speed_mps``, hold ``hold_s``, accelerate back at ``accel_mps2``.
    ``stop_and_go``: brake-hold-accelerate cycles like ``brake`` every ``period_s``.
    ``multisine``: ``speed_mps`` plus one sinusoid of ``amplitude_mps`` at each of
    ``frequencies_hz`` from ``start_s``, with Schroeder's phases (low peak speed) and a
    1/f amplitude roll-off above 0.1 Hz (bounded acceleration), for a string gain
    measured at several frequencies in one run.
    Every kind but ``trace`` passes through a first-order filter of ``filter_time_s``.
    ``trace``: a measured speed trace from the CSV file ``csv`` (``time_s, speed_mps``
    [, ``grade_pct``]; `scenarios.config.traces`), interpolated linearly, unfiltered
    unless ``trace_filter_s`` > 0; it must cover the run.

    Attributes
    ----------
    kind : str
        The profile's shape (see above).
    speed_mps : float
        Cruise (or base) speed, m/s.
    times_s : list of float
        Times of the speed steps (``steps``), s, increasing.
    speeds_mps : list of float
        Speeds after each step (``steps``), m/s, one per entry of ``times_s``.
    amplitude_mps : float
        Amplitude of the sinusoid (``sine``) or of each component up to 0.1 Hz
        (``multisine``), m/s; at most ``speed_mps`` (``sine``) or the peak of the
        multisine at most ``speed_mps``.
    frequency_hz : float
        Frequency of the sinusoid (``sine``), Hz.
    frequencies_hz : list of float
        Component frequencies (``multisine``), Hz, increasing.
    start_s : float
        Start of the excitation (``sine``, ``brake``, ``stop_and_go``), s.
    decel_mps2 : float
        Braking rate (``brake``, ``stop_and_go``), m/s^2.
    low_speed_mps : float
        Speed braked down to (``brake``, ``stop_and_go``), m/s.
    hold_s : float
        Time held at ``low_speed_mps``, s.
    period_s : float
        Period of the stop-and-go cycle, s.
    accel_mps2 : float
        Rate of the speed-up after the hold (``brake``, ``stop_and_go``), m/s^2.
    filter_time_s : float
        Time constant of the first-order filter, s (0: no filter).
    scale : float
        Scale of the paper profile's deviations from its 20 m/s start (``paper``).
    csv : str
        The trace file (``trace``): a CSV path relative to the scenario file, columns
        ``time_s, speed_mps`` and optionally ``grade_pct`` (not used in SUMO, where the
        road has its own elevation).
    trace_filter_s : float
        Time constant of a first-order filter on the trace (``trace``), s (0: none).
    """

    kind: ProfileKind = "paper"
    speed_mps: float = _within(25.0, 0.0, 70.0)
    times_s: tuple[float, ...] = ()
    speeds_mps: tuple[float, ...] = _within((), 0.0, 70.0)
    amplitude_mps: float = _nonneg(2.0)
    frequency_hz: float = _within(0.05, 1e-4, 5.0)
    frequencies_hz: tuple[float, ...] = _within((), 1e-4, 5.0)
    start_s: float = _nonneg(20.0)
    decel_mps2: float = _positive(4.0)
    low_speed_mps: float = _within(0.0, 0.0, 70.0)
    hold_s: float = _nonneg(10.0)
    period_s: float = _positive(60.0)
    accel_mps2: float = _positive(1.5)
    filter_time_s: float = _nonneg(2.0)
    scale: float = _within(1.0, 0.05, 3.0)
    csv: str = ""
    trace_filter_s: float = _nonneg(0.0)

    @staticmethod
    def check_given(data: dict[str, Any], p: str, col: Collector) -> None:
        """Fields given in a file that the chosen ``kind`` does not read."""
        kind = data.get("kind", "paper")
        if not isinstance(kind, str) or kind not in PROFILE_FIELDS:
            return  # reported as a bad kind
        applies = PROFILE_FIELDS[kind]
        for key, value in data.items():
            if key != "kind" and key in PROFILE_FIELDS_ALL and key not in applies:
                col.add(_dotted(p, key), value,
                        f"does not apply to kind {kind!r} (it reads "
                        + ", ".join(applies) + ")")

    def validate(self, p: str, col: Collector) -> None:
        if not col.ok(f"{p}.kind"):
            return
        if self.kind == "steps" and col.ok(f"{p}.times_s", f"{p}.speeds_mps"):
            if len(self.times_s) == 0 or len(self.times_s) != len(self.speeds_mps):
                col.add(f"{p}.times_s", list(self.times_s),
                        "needs one time per entry of speeds_mps")
            elif list(self.times_s) != sorted(self.times_s):
                col.add(f"{p}.times_s", list(self.times_s), "must increase")
        amp = f"{p}.amplitude_mps"
        if (self.kind == "sine" and col.ok(amp, f"{p}.speed_mps")
                and self.amplitude_mps > self.speed_mps):
            col.add(amp, self.amplitude_mps, "must not exceed speed_mps (no reversing)")
        items = [f"{p}.frequencies_hz[{i}]" for i in range(len(self.frequencies_hz))]
        if self.kind == "multisine" and col.ok(f"{p}.frequencies_hz", *items):
            self._validate_multisine(p, col)

    def _validate_multisine(self, p: str, col: Collector) -> None:
        from scenarios.config.multisine import multisine_peak_mps

        freqs = list(self.frequencies_hz)
        fp = f"{p}.frequencies_hz"
        if not freqs:
            col.add(fp, freqs, "needs at least one frequency")
        elif any(b <= a for a, b in zip(freqs, freqs[1:], strict=False)):
            col.add(fp, freqs, "must increase strictly")
        elif col.ok(f"{p}.amplitude_mps", f"{p}.speed_mps"):
            peak = multisine_peak_mps(self)
            if peak > self.speed_mps:
                col.add(f"{p}.amplitude_mps", self.amplitude_mps,
                        f"the multisine's peak {peak:.3g} m/s exceeds speed_mps "
                        f"{self.speed_mps:g} (no reversing)")


PROFILE_FIELDS_ALL = frozenset(f.name for f in dataclasses.fields(ProfileConfig)) - {"kind"}
assert all(set(v) <= PROFILE_FIELDS_ALL for v in PROFILE_FIELDS.values())


@dataclass(frozen=True)
class LeadConfig:
    """The SUMO lead vehicle: SUMO's own car-following keeps it safe.

    Attributes
    ----------
    start_pos_m : float
        Departure position on the road, m.  Left out: just far enough along the road
        for the string behind it (100 m ahead of the last ego, at least 300 m).
    initial_speed_mps : float
        Speed at t = 0, m/s (also the egos').  Left out: the profile's value at t = 0.
    lane : int
        Lane of the lead and the egos (0: the rightmost).
    accel_mps2 : float
        SUMO's maximum acceleration of the lead, m/s^2.
    decel_mps2 : float
        SUMO's comfortable deceleration of the lead, m/s^2.
    emergency_decel_mps2 : float
        SUMO's emergency deceleration of the lead, m/s^2.
    length_m : float
        Length of the lead, m.
    profile : table
        The lead's speed profile ``[lead.profile]``.
    """

    start_pos_m: float | None = _nonneg(None)
    initial_speed_mps: float | None = _within(None, 0.0, 70.0)
    lane: int = _nonneg(0)
    accel_mps2: float = _positive(2.6)
    decel_mps2: float = _positive(4.5)
    emergency_decel_mps2: float = _positive(9.0)
    length_m: float = _positive(4.54)
    profile: ProfileConfig = field(default_factory=ProfileConfig)


@dataclass(frozen=True)
class VehicleOverrides:
    """Overrides of `acc_ctrl.params.VehicleParams` (any subset of its fields)."""

    values: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class HeterogeneityConfig:
    """Per-vehicle parameter spread (seeded): a heterogeneous string.

    Mass and actuator lag are drawn from a normal distribution with the given relative
    standard deviation (clipped to +-3 sigma); the delay is drawn uniformly from
    ``[delay_min_s, delay_max_s]`` on the plant sub-step grid (exact delay line).

    Attributes
    ----------
    mass_rel_std : float
        Relative standard deviation of the mass (0 to 0.3).
    lag_rel_std : float
        Relative standard deviation of the actuator lag (0 to 0.3).
    delay_min_s : float
        Smallest actuator delay, s (give both bounds).  Left out: no spread, every
        ego has ``[ego.vehicle]``'s ``actuator_delay_s``.
    delay_max_s : float
        Largest actuator delay, s (>= delay_min_s).
    """

    mass_rel_std: float = _within(0.0, 0.0, 0.3)
    lag_rel_std: float = _within(0.0, 0.0, 0.3)
    delay_min_s: float | None = _within(None, 0.0, 2.0)
    delay_max_s: float | None = _within(None, 0.0, 2.0)

    def validate(self, p: str, col: Collector) -> None:
        lo, hi = f"{p}.delay_min_s", f"{p}.delay_max_s"
        if not col.ok(lo, hi):
            return
        if (self.delay_min_s is None) != (self.delay_max_s is None):
            given = lo if self.delay_min_s is not None else hi
            col.add(given, self.delay_min_s if self.delay_min_s is not None else self.delay_max_s,
                    "give both delay bounds")
        elif self.delay_min_s is not None and self.delay_max_s < self.delay_min_s:  # type: ignore[operator]
            col.add(hi, self.delay_max_s, "must be >= delay_min_s")


@dataclass(frozen=True)
class PidConfig:
    """Gains of the PID speed controller (defaults: the paper's).

    Attributes
    ----------
    kp : float
        Proportional gain (control signal per m/s).
    ki : float
        Integral gain (control signal per m).
    kd : float
        Derivative gain (control signal per m/s^2).
    derivative_filter_s : float
        Time constant of the derivative's filter, s.
    derivative_on : str
        Differentiate the measured speed (no kick on set-point steps) or the error
        (the paper's Fig. 5).
    """

    kp: float = _nonneg(2.14)
    ki: float = _nonneg(0.08)
    kd: float = _nonneg(1.81)
    derivative_filter_s: float = _positive(0.1)
    derivative_on: Literal["measurement", "error"] = "measurement"


@dataclass(frozen=True)
class SmcConfig:
    """Gains of the sliding mode controller (MODEL.md Sec. 7).

    Attributes
    ----------
    k1_per_s : float
        Gain of the outer sliding surface, 1/s.
    k2_per_s : float
        Gain of the inner sliding surface, 1/s.
    eta_n_per_s : float
        Switching gain, N/s (0: no switching term).
    boundary_layer_n : float
        Width of the boundary layer of the switching term, N.
    grade_filter_s : float
        Time constant of the low-pass on the grade the SMC uses in R and dR/dt, fed
        with the road map that far ahead, s (0: the grade under the car and its rate,
        the paper's law; the default 0.7 s halves the control reversals of steady
        following on the bundled road with the ideal sensor, see the README).
    """

    k1_per_s: float = _positive(0.5)
    k2_per_s: float = _positive(1.5)
    eta_n_per_s: float = _nonneg(0.0)
    boundary_layer_n: float = _positive(200.0)
    grade_filter_s: float = _within(0.7, 0.0, 10.0)


@dataclass(frozen=True)
class Iso15622Config:
    """The ACC law's envelope after ISO 15622:2018 and ISO 22179:2009
    (`acc_ctrl.spacing.IsoEnvelope`; defaults: the standards' values).  Compliance in
    ``metrics.json`` is always judged against the standards' values, whatever is set
    here.

    Attributes
    ----------
    enabled : bool
        Shape the ACC law's demand inside the envelope (false: the unlimited law).
    demand_fraction : float
        Share of the deceleration limits the demand may use (the acceleration side
        has ``accel_fraction``), leaving room for the speed controller and the
        actuator lag, which realise the demand with some overshoot (0.75: measured on
        the bundled scenarios, README).
    jerk_fraction : float
        Share of the jerk limits the demand may use (0.6, measured likewise).
    accel_fraction : float
        Share of the acceleration limit the demand may use, on its own so that the
        braking keeps ``demand_fraction`` (0.6: behind the default radar the
        realised acceleration rides a noise wobble on top of the demand; measured on
        the bundled scenarios, README).
    accel_max_mps2 : float
        Largest acceleration, m/s^2.
    decel_high_speed_mps2 : float
        Largest deceleration above ``high_speed_mps``, m/s^2.
    decel_low_speed_mps2 : float
        Largest deceleration below ``low_speed_mps``, m/s^2 (linear between).
    jerk_high_speed_mps3 : float
        Largest rate of change of the acceleration above ``high_speed_mps``, m/s^3.
    jerk_low_speed_mps3 : float
        Largest rate of change of the acceleration below ``low_speed_mps``, m/s^3.
    low_speed_mps : float
        Speed below which the low-speed limits hold, m/s.
    high_speed_mps : float
        Speed above which the high-speed limits hold, m/s.
    """

    enabled: bool = True
    demand_fraction: float = _within(0.75, 0.05, 1.0)
    jerk_fraction: float = _within(0.6, 0.05, 1.0)
    accel_fraction: float = _within(0.6, 0.05, 1.0)
    accel_max_mps2: float = _within(2.0, 0.01, 20.0)
    decel_high_speed_mps2: float = _within(3.5, 0.01, 20.0)
    decel_low_speed_mps2: float = _within(5.0, 0.01, 20.0)
    jerk_high_speed_mps3: float = _within(2.5, 0.01, 100.0)
    jerk_low_speed_mps3: float = _within(5.0, 0.01, 100.0)
    low_speed_mps: float = _within(5.0, 0.0, 70.0)
    high_speed_mps: float = _within(20.0, 0.01, 70.0)

    def validate(self, p: str, col: Collector) -> None:
        lo, hi = f"{p}.low_speed_mps", f"{p}.high_speed_mps"
        if col.ok(lo, hi) and self.low_speed_mps >= self.high_speed_mps:
            col.add(lo, self.low_speed_mps, "must be below high_speed_mps")


SensorKind = Literal["radar", "ideal"]
SensorEstimator = Literal["tracker", "derivative"]


@dataclass(frozen=True)
class SensorConfig:
    """What each ego knows of its leader ``[ego.sensor]`` (`acc_ctrl.radar`).

    ``radar`` (the default): range and range-rate measured every update period with
    noise and bias, reported after a latency, within the detection range
    ``ego.radar_range_m`` and the azimuth field of view (a leader outside the beam on
    a curve is lost: speed mode); the leader's speed is the ego's own plus the
    range-rate, its acceleration that speed differentiated through a first-order
    low-pass of ``accel_filter_s``.  ``ideal``: the true gap, leader speed and leader
    acceleration read from SUMO (an oracle; the other fields are not read).  In the
    cooperative mode the V2V message is the only source of the leader's true
    acceleration.  Defaults: the Bosch LRR3 as tabulated by de Ponte Mueller (2017),
    *Survey on ranging sensors and cooperative techniques for relative positioning of
    vehicles*, Sensors 17(2):271 (accuracy 0.1 m and 0.12 m/s, +-15 degrees, 80 ms
    cycle, 250 m).

    Attributes
    ----------
    kind : str
        ``radar`` or ``ideal``.
    range_noise_m : float
        Standard deviation of the range noise, m.
    range_rate_noise_mps : float
        Standard deviation of the range-rate noise, m/s.
    range_bias_m : float
        Constant range error, m.
    range_rate_bias_mps : float
        Constant range-rate error, m/s.
    update_period_s : float
        Measurement cycle, s; a whole multiple of ``simulation.step_length_s``.  Left
        out: the LRR3's 80 ms rounded up to whole steps.
    latency_s : float
        Delay from a measurement to its report, s; a whole multiple of
        ``simulation.step_length_s``.  Left out: one update period.
    field_of_view_deg : float
        Azimuth field of view, degrees in all (centred on the ego's heading), in
        (0, 180].
    accel_filter_s : float
        Time constant of the leader-acceleration filter, s (0: a plain difference);
        read with ``estimator = "derivative"`` only.
    estimator : str
        How the leader's range, speed and acceleration are estimated from the reports:
        ``tracker`` (default: a steady-state Kalman tracker of the leader's position,
        speed and acceleration, `acc_ctrl.radar.tracker_gains`) or ``derivative`` (the
        raw report and the filtered derivative of the leader speed, the estimate
        before the tracker).
    tracker_jerk_psd_m2ps5 : float
        The tracker's process noise: spectral density of the leader's white jerk,
        m^2/s^5.
    """

    kind: SensorKind = "radar"
    range_noise_m: float = _nonneg(0.1)
    range_rate_noise_mps: float = _nonneg(0.12)
    range_bias_m: float = _within(0.0, -100.0, 100.0)
    range_rate_bias_mps: float = _within(0.0, -10.0, 10.0)
    update_period_s: float | None = _positive(None)
    latency_s: float | None = _within(None, 0.0, 10.0)
    field_of_view_deg: float = field(default=30.0, metadata={
        "bounds": ("gt", 0.0, None), "schema": {"maximum": 180.0}})
    accel_filter_s: float = _within(0.8, 0.0, 100.0)
    estimator: SensorEstimator = "derivative"
    tracker_jerk_psd_m2ps5: float = _within(0.3, 1e-6, 1e4)

    def validate(self, p: str, col: Collector) -> None:
        fov = f"{p}.field_of_view_deg"
        if col.ok(fov) and self.field_of_view_deg > 180.0:
            col.add(fov, self.field_of_view_deg, "must be in (0, 180]")


#: The ACC-law and actuator parameters an ego of the HEV plant may have of its own
#: (``[ego.per_ego]``), with their bounds: the same as the scalar fields' where one
#: exists; the speed gain and the actuator's lag and delay have none.
PER_EGO_BOUNDS: dict[str, tuple[float, float]] = {
    "time_gap_s": (1e-3, 10.0),
    "standstill_gap_m": (0.0, 50.0),
    "gap_gain_per_s": (1e-3, 10.0),
    "speed_gain": (0.0, 2.0),
    "actuator_lag_s": (1e-3, 10.0),
    "actuator_delay_s": (0.0, 5.0),
    "accel_max_mps2": (0.05, 20.0),
}


def _per_ego(name: str) -> Any:
    lo, hi = PER_EGO_BOUNDS[name]
    return field(default=(), metadata={"bounds": ("ge", lo, hi), "omit_empty": True})


@dataclass(frozen=True)
class VTypeAttributes:
    """SUMO vType attributes of one ego (``{tau = 1.1, accel = 1.6}``), as numbers."""

    values: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class PerEgoConfig:
    """Parameters of each ego of its own ``[ego.per_ego]``: a string of different cars
    (a calibrated measured platoon, `scenarios.replay`).  Each field is a list with one
    entry per ego, ``ego0`` first; a field left out keeps the scalar setting for every
    ego.  The ACC-law and actuator fields are for the HEV plant's egos (``pid``,
    ``smc``); ``vtype`` is for SUMO-model egos.

    Attributes
    ----------
    time_gap_s : list of float
        Time gap of each ego's spacing policy, s (replaces ``ego.time_gap_s``).
    standstill_gap_m : list of float
        Standstill gap, m (replaces ``ego.standstill_gap_m``).
    gap_gain_per_s : list of float
        Gain from the gap error to the desired speed, 1/s (``ego.gap_gain_per_s``).
    speed_gain : list of float
        Weight k_v of the relative speed in the desired speed (dimensionless; 1, the
        default for every ego, tracks the leader's speed).
    actuator_lag_s : list of float
        The powertrain's first-order lag, s (``[ego.vehicle]``'s ``actuator_lag_s``;
        replaces any ``[ego.heterogeneity]`` spread of it).
    actuator_delay_s : list of float
        The powertrain's pure delay, s, each a whole number of plant sub-steps
        (replaces ``[ego.vehicle]``'s ``actuator_delay_s`` and any spread).
    accel_max_mps2 : list of float
        The ACC's own acceleration limit, m/s^2 (a car's ACC accelerates no harder):
        replaces ``[ego.iso15622]``'s ``accel_max_mps2`` in the demand shaper, at most
        that (needs the envelope enabled).
    vtype : list of table
        SUMO-model egos (``sumo-acc``, ``sumo-cacc``, ``idm``, ``krauss``): each ego's
        own vType attributes, the calibrated parameters of `acc_ctrl.car_following` by
        their SUMO names (``tau``, ``minGap``, ``accel``, ``decel``, the ACC's and the
        CACC's gains, the CACC's ``tauCACCToACC``, the IDM's ``delta``), each inside
        its bounds; an ego's table may leave any out
        (the scenario's value).  Left out: the same vType for every ego.
    """

    time_gap_s: tuple[float, ...] = _per_ego("time_gap_s")
    standstill_gap_m: tuple[float, ...] = _per_ego("standstill_gap_m")
    gap_gain_per_s: tuple[float, ...] = _per_ego("gap_gain_per_s")
    speed_gain: tuple[float, ...] = _per_ego("speed_gain")
    actuator_lag_s: tuple[float, ...] = _per_ego("actuator_lag_s")
    actuator_delay_s: tuple[float, ...] = _per_ego("actuator_delay_s")
    accel_max_mps2: tuple[float, ...] = _per_ego("accel_max_mps2")
    vtype: tuple[VTypeAttributes, ...] = field(default=(), metadata={"omit_empty": True})

    def given(self) -> dict[str, tuple[float, ...]]:
        """The HEV plant's fields set, by name (not ``vtype``)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name != "vtype" and getattr(self, f.name)}

    def check(self, p: str, ego: EgoConfig, col: Collector) -> None:
        """One table per ego, known attributes of the ego's model, values in bounds."""
        from acc_ctrl.car_following import FOLLOWER_MODELS

        where = f"{p}.vtype"
        if not self.vtype or not col.ok(where, "ego.count", "ego.controller"):
            return
        shown = [dict(t.values) for t in self.vtype]
        model = FOLLOWER_MODELS.get(ego.controller)
        if model is None:
            col.add(where, shown, "only for SUMO-model controllers ("
                    + ", ".join(FOLLOWER_MODELS) + f"), not {ego.controller}")
            return
        if len(self.vtype) != ego.count:
            col.add(where, shown, f"needs one entry per ego ({ego.count}), has {len(self.vtype)}")
            return
        names = [q.vtype_attr for q in model.params]
        for i, table in enumerate(self.vtype):
            for key, value in table.values:
                fp = _dotted(f"{where}[{i}]", key)
                if key not in names:
                    close = did_you_mean(key, names)
                    col.add(fp, value, f"not a calibrated vType attribute of {model.name}"
                            + (f" (did you mean {close}?)" if close else "")
                            + f"; have {', '.join(names)}")
                    continue
                spec = model.spec(key)
                if not spec.lower <= value <= spec.upper:
                    col.add(fp, value, f"must be in [{spec.lower:g}, {spec.upper:g}] {spec.unit}")


@dataclass(frozen=True)
class EgoConfig:
    """The controlled vehicles: a string of ``count`` egos behind the lead.

    Attributes
    ----------
    count : int
        Egos in the string (0 to 1000).
    controller : str
        Who drives the egos: the HEV plant under ``pid`` or ``smc``, or one of
        SUMO's models (``sumo-acc``, ``sumo-cacc``, ``idm``, ``krauss``).
    time_gap_s : float
        Time gap of the constant-time-gap spacing policy, s.
    standstill_gap_m : float
        Gap at standstill of the spacing policy, m.
    radar_range_m : float
        Range of the radar, m; no leader within it: speed mode.
    set_speed_mps : float
        The driver's set speed, m/s.
    set_speed_profile : bool
        Use the lead's profile as the set speed (a lone ego tracking the paper's
        profile, or a drive cycle's ``trace``).
    gap_gain_per_s : float
        Gain from the gap error to the desired speed, 1/s.
    cooperative : bool
        Feed the predecessor's acceleration forward over V2V (``[v2v]``).
    feedforward_gain_s : float
        Gain of the V2V acceleration feed-forward, s.
    initial_gap_m : float
        Bumper-to-bumper gap of every ego at t = 0, m.  Left out: the desired gap at
        the initial speed.
    vehicle : table
        Overrides of the vehicle parameters ``[ego.vehicle]`` (any field of
        `acc_ctrl.params.VehicleParams`).
    heterogeneity : table
        Per-vehicle spread ``[ego.heterogeneity]``.
    pid : table
        PID gains ``[ego.pid]``.
    smc : table
        SMC gains ``[ego.smc]``.
    sensor : table
        What the egos know of their leader ``[ego.sensor]``: a radar or the ideal
        sensor.
    iso15622 : table
        The ACC law's ISO 15622 envelope ``[ego.iso15622]``.
    initial_speeds_mps : list of float
        Speed of each ego at t = 0, m/s, ``ego0`` first (one entry per ego; a replayed
        measured platoon).  Left out: the lead's initial speed.
    initial_gaps_m : list of float
        Bumper-to-bumper gap of each ego to the car ahead at t = 0, m, ``ego0`` first
        (one entry per ego).  Left out: ``initial_gap_m`` for every ego.
    lengths_per_ego_m : list of float
        Length of each ego, m, ``ego0`` first (one entry per ego).  Left out:
        ``[ego.vehicle]``'s ``length_m`` for every ego.
    per_ego : table
        Each ego's own parameters ``[ego.per_ego]`` (`PerEgoConfig`): a string of
        different cars (HEV plant: ACC-law and actuator values; SUMO models: vType
        attributes).
    """

    count: int = _within(1, 0, 1000)
    controller: Controller = "smc"
    time_gap_s: float = _within(1.5, 1e-3, 10.0)
    standstill_gap_m: float = _nonneg(5.0)
    radar_range_m: float = _positive(150.0)
    set_speed_mps: float = _within(30.0, 0.0, 70.0)
    set_speed_profile: bool = False
    gap_gain_per_s: float = _within(0.25, 1e-3, 10.0)
    cooperative: bool = False
    feedforward_gain_s: float = _within(1.0, 0.0, 3.0)
    initial_gap_m: float | None = _nonneg(None)
    vehicle: VehicleOverrides = field(default_factory=VehicleOverrides)
    heterogeneity: HeterogeneityConfig = field(default_factory=HeterogeneityConfig)
    pid: PidConfig = field(default_factory=PidConfig)
    smc: SmcConfig = field(default_factory=SmcConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    iso15622: Iso15622Config = field(default_factory=Iso15622Config)
    # Per-ego values (left out of files and hashes while empty, so that every scenario
    # without them keeps its hash).
    initial_speeds_mps: tuple[float, ...] = field(
        default=(), metadata={"bounds": ("ge", 0.0, 70.0), "omit_empty": True})
    initial_gaps_m: tuple[float, ...] = field(
        default=(), metadata={"bounds": ("gt", 0.0, None), "omit_empty": True})
    lengths_per_ego_m: tuple[float, ...] = field(
        default=(), metadata={"bounds": ("gt", 0.0, None), "omit_empty": True})
    per_ego: PerEgoConfig = field(default_factory=PerEgoConfig,
                                  metadata={"omit_empty": True})

    def validate(self, p: str, col: Collector) -> None:
        if not col.ok(f"{p}.count"):
            return
        lists = [(f"{p}.{name}", getattr(self, name))
                 for name in ("initial_speeds_mps", "initial_gaps_m", "lengths_per_ego_m")]
        lists += [(f"{p}.per_ego.{name}", v) for name, v in self.per_ego.given().items()]
        for where, values in lists:
            if values and col.ok(where) and len(values) != self.count:
                col.add(where, list(values),
                        f"needs one entry per ego ({self.count}), has {len(values)}")
        given = self.per_ego.given()
        if given and self.controller not in ("pid", "smc") and col.ok(f"{p}.controller"):
            name = next(iter(given))
            col.add(f"{p}.per_ego.{name}", list(given[name]),
                    f"is a parameter of the HEV plant's egos (pid, smc), not of {self.controller}")
        own_accel = self.per_ego.accel_max_mps2
        where = f"{p}.per_ego.accel_max_mps2"
        if own_accel and col.ok(where, f"{p}.iso15622.accel_max_mps2", f"{p}.iso15622.enabled"):
            limit = self.iso15622.accel_max_mps2
            if not self.iso15622.enabled:
                col.add(where, list(own_accel), "needs the envelope (ego.iso15622.enabled)")
            elif max(own_accel) > limit:
                col.add(where, list(own_accel),
                        f"must be at most ego.iso15622.accel_max_mps2 ({limit:g} m/s^2)")
        self.per_ego.check(f"{p}.per_ego", self, col)


@dataclass(frozen=True)
class V2VConfig:
    """The simulated V2V link: the predecessor's acceleration as feed-forward.

    Attributes
    ----------
    period_s : float
        Time between two messages, s.
    latency_s : float
        Delay of a message, s.
    packet_loss : float
        Probability that a message is lost (0 to 1).
    """

    period_s: float = _positive(0.1)
    latency_s: float = _nonneg(0.1)
    packet_loss: float = _within(0.0, 0.0, 1.0)


@dataclass(frozen=True)
class BackgroundConfig:
    """SUMO background traffic (Krauss drivers with lane changes).

    Attributes
    ----------
    count : int
        Background cars on the road at the start (0 to 5000).
    vehicles_per_hour : float
        Inflow of further background cars, vehicles/h.
    sigma : float
        Krauss driver imperfection (0 to 1).
    speed_factor_mean : float
        Mean of the drivers' speed factor (their speed over the limit).
    speed_factor_std : float
        Standard deviation of the speed factor.
    spread_m : float
        Length of road over which the initial cars are spread, m.
    """

    count: int = _within(20, 0, 5000)
    vehicles_per_hour: float = _within(0.0, 0.0, 10000.0)
    sigma: float = _within(0.5, 0.0, 1.0)
    speed_factor_mean: float = _within(1.0, 0.3, 2.0)
    speed_factor_std: float = _within(0.1, 0.0, 0.5)
    spread_m: float = _positive(2000.0)


@dataclass(frozen=True)
class CutInConfig:
    """A background vehicle that changes into the ego lane just ahead of an ego.

    Attributes
    ----------
    enabled : bool
        Whether the cut-in happens (needs road.lanes >= 2).
    time_s : float
        When the cut-in starts, s.
    ego_index : int
        The ego it cuts in ahead of (0: the first behind the lead).
    gap_fraction : float
        Where in that ego's gap it lands, as a fraction of the gap (0.1 to 0.9).
    duration_s : float
        Duration of the lane change, s.
    """

    enabled: bool = False
    time_s: float = _nonneg(60.0)
    ego_index: int = _nonneg(0)
    gap_fraction: float = _within(0.5, 0.1, 0.9)
    duration_s: float = _within(3.0, 0.1, 10.0)


ManoeuvreKind = Literal["leave", "lane_change", "join"]


@dataclass(frozen=True)
class ManoeuvreConfig:
    """A scripted platoon manoeuvre (one ``[[manoeuvre]]`` table).

    Run by `scenarios.cosim.manoeuvres`, measured by `analysis.manoeuvres`.

    ``leave``: at ``time_s`` the ego ``ego_index`` is asked to change to the adjacent
    lane (``to_lane``; by default the lead's lane + 1, or - 1 where that is the last
    lane); SUMO's lane-change model decides when the change is safe while the ego's
    HEV plant keeps driving its speed.  The ego behind it then follows the ego ahead of
    the leaver, and its spacing policy closes the gap; the leaver drives on under its
    ACC in the other lane.

    ``lane_change``: the whole string (the egos and the lead) changes to the adjacent
    lane ``to_lane``, back to front: at ``time_s`` the last ego is asked, each next
    vehicle towards the front once the one behind it is across, each moved by SUMO's
    lane-change model when the gaps there are safe.  The string re-forms in the new
    lane.  It is a scenario's only manoeuvre and takes no ``ego_index``.

    ``join``: the ego ``ego_index`` is the joiner.  It departs in the adjacent lane
    ``from_lane``, beside its place in the string (which departs closed up without
    it), and keeps station on its string predecessor there; at ``time_s`` the ego
    behind that place starts following the joiner as if it drove ahead, so its
    spacing policy opens the gap through the ISO 15622 demand shaper; once both gaps
    are at their desired values the joiner is asked to change to the lead's lane,
    SUMO's lane-change model moves it while its HEV plant keeps driving it, and it
    follows as a member of the string.  It is a scenario's only manoeuvre; the
    egos keep their array order (``ego<ego_index>`` is the joiner).

    Attributes
    ----------
    kind : str
        The manoeuvre: ``leave``, ``lane_change`` or ``join``.
    ego_index : int
        ``leave``: the ego that leaves; ``join``: the ego that joins (0: the first
        behind the lead; 0 if left out).
    time_s : float
        When the manoeuvre is commanded, s (within the run, after the warm-up).
    to_lane : int
        ``leave``, ``lane_change``: the lane to change to, next to the lead's (left
        out: the lead's lane + 1, or - 1 where that is the last lane).
    from_lane : int
        ``join``: the lane the joiner drives in before it joins, next to the lead's
        (left out: as ``to_lane``'s default).
    """

    kind: ManoeuvreKind = "leave"
    # None (left out of files): 0 for a leave or a join; a lane change has none.
    ego_index: int | None = _nonneg(None)
    time_s: float = _nonneg(60.0)
    to_lane: int | None = _nonneg(None)
    from_lane: int | None = _nonneg(None)


@dataclass(frozen=True)
class OutputConfig:
    """What a run writes.

    Attributes
    ----------
    recording : bool
        Write the Rerun recording ``recording.rrd``.
    background_every_s : float
        Sampling period of the background cars in ``timeseries.parquet``, s.
    plots : bool
        Write the run figures (``speed_gap.png``, ``time_space.png``,
        ``string_amplification.png``; `analysis.plots.write_run_figures`).
    sumo : list of str
        SUMO's own output files to write into the run directory: any of ``fcd``,
        ``emission``, ``tripinfo``, ``summary`` (``fcd.xml``, ... at every step of
        the run).  Needs a run directory (``--out``).
    """

    recording: bool = True
    background_every_s: float = _positive(1.0)
    plots: bool = True
    # Left out of files and hashes while empty: a run without SUMO outputs keeps the
    # scenario hash it had before this field existed (sweeps resume by it).
    sumo: tuple[SumoOutput, ...] = field(default=(), metadata={"omit_empty": True})

    def validate(self, p: str, col: Collector) -> None:
        where = f"{p}.sumo"
        if col.ok(where):
            twice = sorted({s for s in self.sumo if self.sumo.count(s) > 1})
            if twice:
                col.add(where, list(self.sumo), f"{', '.join(twice)} given more than once")


@dataclass(frozen=True)
class EnergyConfig:
    """Which model gives the egos' energy figures in ``metrics.json``.

    Attributes
    ----------
    model : str
        ``builtin``: our HEV powertrain (`acc_ctrl.powertrain`), integrated during the
        run.  ``fastsim``: NREL's FASTSim 3.1 model of ``fastsim_vehicle``, run after
        the run on each ego's realised speed and grade (at whole seconds); the fuel
        figures are then FASTSim's (charge sustaining by its own SOC balancing) and ours
        are kept as ``builtin_cs_fuel_l_per_100km``.  Needs the optional ``fastsim``
        package (``pip install -e ".[fastsim]"``).
    fastsim_vehicle : str
        FASTSim's vehicle resource (``fastsim.Vehicle.list_resources()``).
    """

    model: Literal["builtin", "fastsim"] = "builtin"
    fastsim_vehicle: str = "2016_TOYOTA_Prius_Two.yaml"

    def validate(self, p: str, col: Collector) -> None:
        if self.model == "fastsim" and col.ok(f"{p}.model"):
            import importlib.util

            if importlib.util.find_spec("fastsim") is None:
                col.add(f"{p}.model", self.model,
                        "needs FASTSim (pip install -e \".[fastsim]\")")


HumanModel = Literal["krauss", "idm"]


@dataclass(frozen=True)
class TrafficConfig:
    """Mixed traffic ``[traffic]``: HEV-ACC egos spread among human drivers on a
    multi-lane road with a lane drop (`scenarios.cosim.traffic`).

    With ``enabled`` the run is no string: at t = 0 a population of ``vehicles`` cars
    stands on the road behind the lead, staggered over ``road.lanes`` lanes at the
    spacing that carries ``demand_vehicles_per_hour`` at the lead's initial speed; a
    share ``penetration`` of them (evenly spread, front to back) are HEV egos under
    ``ego.controller``, the others SUMO drivers of ``human_model``.  ``ego.count`` is
    then ``round(penetration * vehicles)`` (leave it out).  Each ego's leader is
    whatever SUMO says is ahead on its lane, and it changes lanes under SUMO's own
    lane-change model; the plant keeps its speed.  The road has ``road.lanes`` lanes up
    to ``drop_start_m`` and ``lanes_after_drop`` after it (the leftmost ones end); a
    loop detector on every lane ``detector_offset_m`` downstream of the drop counts the
    throughput.  ``metrics.json``'s ``traffic`` block holds the measures
    (`analysis.traffic`).

    Attributes
    ----------
    enabled : bool
        Run mixed traffic instead of a string (needs road.lanes >= 2, ego.controller
        pid or smc).
    penetration : float
        Share of the population that are HEV egos (0 to 1).
    vehicles : int
        The population behind the lead: HEV egos and human drivers (1 to 1000).
    demand_vehicles_per_hour : float
        Flow the population carries at the lead's initial speed over all lanes,
        vehicles/h: it sets the spacing of the cars in each lane.
    human_model : str
        SUMO's car-following model of the human drivers: ``krauss`` or ``idm``.
    human_sigma : float
        The human drivers' imperfection (SUMO's sigma, 0 to 1; 0.5: SUMO's default).
    human_tau_s : float
        The human drivers' desired time headway (SUMO's tau), s.
    drop_start_m : float
        Where the dropped lanes end: position along the road, m (from its start).
    lanes_after_drop : int
        Lanes after the drop (1 to road.lanes - 1).
    detector_offset_m : float
        The throughput detector's distance downstream of the drop, m.
    detector_period_s : float
        The detectors' aggregation period, s.
    wave_low_mps : float
        A stop-and-go wave starts where the local mean speed falls below this, m/s.
    wave_high_mps : float
        ... and ends where it recovers above this, m/s (> wave_low_mps: the hysteresis).
    """

    enabled: bool = False
    penetration: float = _within(0.3, 0.0, 1.0)
    vehicles: int = _within(300, 1, 1000)
    demand_vehicles_per_hour: float = _within(6000.0, 1.0, 20000.0)
    human_model: HumanModel = "krauss"
    human_sigma: float = _within(0.5, 0.0, 1.0)
    human_tau_s: float = _within(1.0, 0.1, 5.0)
    drop_start_m: float = _positive(9000.0)
    lanes_after_drop: int = _within(2, 1, 7)
    detector_offset_m: float = _positive(500.0)
    detector_period_s: float = _positive(10.0)
    wave_low_mps: float = _within(5.0, 0.0, 70.0)
    wave_high_mps: float = _within(10.0, 0.0, 70.0)

    def validate(self, p: str, col: Collector) -> None:
        lo, hi = f"{p}.wave_low_mps", f"{p}.wave_high_mps"
        if col.ok(lo, hi) and self.wave_high_mps <= self.wave_low_mps:
            col.add(hi, self.wave_high_mps, "must be above wave_low_mps (the hysteresis)")


def traffic_ego_count(traffic: TrafficConfig) -> int:
    """HEV egos in a mixed-traffic population: ``penetration * vehicles``, rounded half up."""
    return int(math.floor(traffic.penetration * traffic.vehicles + 0.5))


@dataclass(frozen=True)
class Scenario:
    """A complete scenario (left-out values are None: see `resolved`).

    Attributes
    ----------
    name : str
        Name of the scenario (in outputs and summaries).
    description : str
        One line on what the scenario is for (``hev-acc list``).
    simulation : table
        ``[simulation]``.
    road : table
        ``[road]``.
    lead : table
        ``[lead]``.
    ego : table
        ``[ego]``.
    v2v : table
        ``[v2v]``.
    background : table
        ``[background]``.
    cut_in : table
        ``[cut_in]``.
    manoeuvre : list of tables
        ``[[manoeuvre]]``: scripted platoon manoeuvres (left out of files while empty).
    output : table
        ``[output]``.
    energy : table
        ``[energy]``.
    traffic : table
        ``[traffic]``: mixed traffic instead of a string (left out of files while
        disabled).
    """

    name: str = "highway"
    description: str = ""
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    road: RoadConfig = field(default_factory=RoadConfig)
    lead: LeadConfig = field(default_factory=LeadConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)
    v2v: V2VConfig = field(default_factory=V2VConfig)
    background: BackgroundConfig = field(default_factory=BackgroundConfig)
    cut_in: CutInConfig = field(default_factory=CutInConfig)
    # Left out of files and hashes while empty: every scenario without manoeuvres keeps
    # its hash.
    manoeuvre: tuple[ManoeuvreConfig, ...] = field(default=(), metadata={"omit_empty": True})
    output: OutputConfig = field(default_factory=OutputConfig)
    energy: EnergyConfig = field(default_factory=EnergyConfig)
    # Left out of files and hashes while it is the default (disabled), so that every
    # scenario without mixed traffic keeps its hash.
    traffic: TrafficConfig = field(default_factory=TrafficConfig,
                                   metadata={"omit_default": True})
    base_dir: str = "."

    def validate(self, p: str, col: Collector) -> None:
        if col.ok("lead.lane", "road.lanes") and self.lead.lane >= self.road.lanes:
            col.add("lead.lane", self.lead.lane, f"road has {self.road.lanes} lanes")
        if self.cut_in.enabled:
            if col.ok("road.lanes") and self.road.lanes < 2:
                col.add("cut_in.enabled", True, "needs road.lanes >= 2")
            if (col.ok("cut_in.ego_index", "ego.count")
                    and self.cut_in.ego_index >= max(self.ego.count, 1)):
                col.add("cut_in.ego_index", self.cut_in.ego_index, f"only {self.ego.count} egos")
        _check_vehicle(self, col)
        if self.lead.profile.kind == "trace" and col.ok("lead.profile.csv"):
            from scenarios.config.traces import trace_errors

            dur = self.simulation.duration_s if col.ok("simulation.duration_s") else None
            for exc in trace_errors(self.lead.profile.csv, self.base_dir, dur):
                col.add_error(exc)
        _check_sensor_steps(self, col)
        _check_per_ego_delays(self, col)
        if self.manoeuvre:
            _check_manoeuvres(self, col)
        if self.traffic.enabled:
            _check_traffic(self, col)
        if self.road.on_ramp.enabled:
            _check_on_ramp(self, col)

    # ------------------------------------------------------------------ helpers
    def replace(self, **changes: Any) -> Scenario:
        """Copy with top-level sections replaced, re-validated."""
        new = dataclasses.replace(self, **changes)
        col = Collector()
        _validate_tree(new, "", col)
        col.raise_if_any()
        return new

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (TOML-serialisable) of the scenario as given.

        Left-out values (None) are left out; ``[lead.profile]`` holds only the fields
        its kind reads; ``scenario_from_dict(sc.to_dict()) == sc``.  The values a run
        uses (automatic ones filled in): ``scenarios.config.resolve.resolved(sc)``.
        """
        return _to_dict(self)


# --------------------------------------------------------------------------- loading
def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Raises
    ------
    ConfigError
        For a missing file or TOML syntax errors; `ConfigErrors` (a `ConfigError`)
        with every unknown key, wrong type and value out of range; each names the
        field and the value.
    """
    path = Path(path)
    data = read_toml(path, "scenario")
    return scenario_from_dict(data, base_dir=path.resolve().parent)


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """Parse a TOML file; any failure is a `ConfigError` named ``what`` (one line)."""
    if not path.is_file():
        raise ConfigError(what, str(path), "no such file")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(what, str(path), f"invalid TOML: {' '.join(str(exc).split())}") from None
    except UnicodeDecodeError:
        raise ConfigError(what, str(path), "not a UTF-8 text file") from None
    except ValueError as exc:  # tomllib: an integer longer than int's max str digits
        raise ConfigError(what, str(path), f"invalid TOML: {' '.join(str(exc).split())}") from None
    except OSError as exc:  # permission denied, an I/O error
        reason = os.strerror(exc.errno).lower() if exc.errno else str(exc)
        raise ConfigError(what, str(path), f"cannot read: {reason}") from None


def scenario_from_dict(data: dict[str, Any], base_dir: str | Path = ".") -> Scenario:
    """Build a validated `Scenario` from a (TOML-shaped) dict.

    Raises `ConfigErrors` with every error found (see `load_scenario`).
    """
    data = dict(data)
    data.pop("base_dir", None)
    col = Collector()
    sc = _build(Scenario, data, "", col)
    sc = dataclasses.replace(sc, base_dir=str(base_dir))
    if sc.traffic.enabled:
        sc = _with_traffic_egos(sc, data, col)
    _validate_tree(sc, "", col)
    col.raise_if_any()
    return sc


def _with_traffic_egos(sc: Scenario, data: dict[str, Any], col: Collector) -> Scenario:
    """Mixed traffic: ``ego.count`` is the population's share of egos (given: an error
    unless it is that number)."""
    n = traffic_ego_count(sc.traffic)
    ego = data.get("ego")
    given = ego.get("count") if isinstance(ego, dict) else None
    if given is not None and given != n:
        col.add("ego.count", given,
                f"set by traffic.penetration x traffic.vehicles in mixed traffic ({n}); "
                "leave it out")
    return dataclasses.replace(sc, ego=dataclasses.replace(sc.ego, count=n))


def apply_overrides(sc: Scenario, overrides: dict[str, Any]) -> Scenario:
    """Set dotted fields (``{"ego.time_gap_s": 1.2}``), with the same checks as a file.

    Works on the scenario as given (not resolved), so an automatic value follows
    the fields it depends on.  Changing ``lead.profile.kind`` drops the profile fields
    the new kind does not read (unless they are overridden too).
    """
    data = _to_dict(sc)
    col = Collector()
    for dotted, value in overrides.items():
        keys = dotted.split(".")
        reason = _unknown_path(keys)
        if reason is not None:
            col.add(dotted, value, reason)
            continue
        node = data
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    col.raise_if_any()
    traffic = data.get("traffic")
    if isinstance(traffic, dict) and traffic.get("enabled") is True \
            and "ego.count" not in overrides and isinstance(data.get("ego"), dict):
        data["ego"].pop("count", None)  # mixed traffic sets it (`traffic_ego_count`)
    kind = overrides.get("lead.profile.kind")
    if isinstance(kind, str) and kind in PROFILE_FIELDS and kind != sc.lead.profile.kind:
        prof = data["lead"]["profile"]
        for k in list(prof):
            keep = k == "kind" or k in PROFILE_FIELDS[kind] or f"lead.profile.{k}" in overrides
            if not keep:
                del prof[k]
    return scenario_from_dict(data, base_dir=sc.base_dir)


def _unknown_path(keys: list[str]) -> str | None:
    """Why a dotted override path names no field (with a suggestion), or None."""
    cls: Any = Scenario
    for i, k in enumerate(keys):
        if cls is VehicleOverrides:
            if i == len(keys) - 1:
                return None  # [ego.vehicle] keys are checked against VehicleParams
            return "unknown field"
        if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
            return "unknown field"
        names = _field_names(cls)
        if k not in names:
            return _unknown_reason(cls, k, ".".join(keys[:i]))
        cls = typing.get_type_hints(cls)[k]
    return None


def _field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.name != "base_dir"]  # type: ignore[arg-type]


def _all_paths(cls: type = Scenario, prefix: str = "") -> list[str]:
    """Every dotted field of the schema (sections included)."""
    out = []
    hints = typing.get_type_hints(cls)
    for name in _field_names(cls):
        dotted = _dotted(prefix, name)
        out.append(dotted)
        tp = hints[name]
        if dataclasses.is_dataclass(tp) and tp is not VehicleOverrides:
            out.extend(_all_paths(tp, dotted))  # type: ignore[arg-type]
    return out


def _unknown_reason(cls: type, key: str, path: str) -> str:
    """``unknown field``, with the closest name of the section or an exact one elsewhere."""
    close = did_you_mean(key, _field_names(cls))
    if close is not None:
        return f"unknown field (did you mean {_dotted(path, close)}?)"
    elsewhere = [p for p in _all_paths() if p.rsplit(".", 1)[-1] == key]
    if elsewhere:
        return f"unknown field (did you mean {elsewhere[0]}?)"
    return "unknown field"


def _check_vehicle(sc: Scenario, col: Collector) -> None:
    """``[ego.vehicle]``: every key a field of `VehicleParams` with a valid value."""
    from acc_ctrl.params import VehicleParams

    names = [f.name for f in dataclasses.fields(VehicleParams)]
    if not col.ok("ego.vehicle"):
        return
    for k, v in sc.ego.vehicle.values:
        fp = _dotted("ego.vehicle", k)
        if k not in names:
            close = did_you_mean(k, names)
            col.add(fp, v, "unknown field" + (f" (did you mean ego.vehicle.{close}?)"
                                              if close else ""))
            continue
        try:
            VehicleParams(**{k: v})
        except ConfigError as exc:
            col.add(f"ego.vehicle.{exc.field}", exc.value, exc.reason)


def _check_per_ego_delays(sc: Scenario, col: Collector) -> None:
    """``ego.per_ego.actuator_delay_s``: whole multiples of the plant's sub-step (the
    delay line is exact)."""
    h = sc.simulation.plant_substep_s
    if not col.ok("simulation.plant_substep_s"):
        return
    for i, d in enumerate(sc.ego.per_ego.actuator_delay_s):
        where = f"ego.per_ego.actuator_delay_s[{i}]"
        ratio = d / h
        if col.ok(where) and abs(ratio - round(ratio)) > 1e-6:
            col.add(where, d,
                    f"must be a whole multiple of simulation.plant_substep_s ({h:g} s)")


def _check_on_ramp(sc: Scenario, col: Collector) -> None:
    """An on-ramp (``road.on_ramp.enabled``): what it cannot be combined with (its
    position on the road is checked with the road, `scenarios.cosim.roads`)."""
    if col.ok("lead.lane") and sc.lead.lane != 0:
        col.add("lead.lane", sc.lead.lane, "the on-ramp merges into lane 0: the string's lane")
    if col.ok("ego.controller") and sc.ego.controller not in ("pid", "smc"):
        col.add("ego.controller", sc.ego.controller, "the on-ramp runs the HEV plant: pid or smc")
    for name, on in (("traffic.enabled", sc.traffic.enabled),
                     ("cut_in.enabled", sc.cut_in.enabled)):
        if on:
            col.add(name, True, "not with road.on_ramp")
    if sc.manoeuvre:
        col.add("manoeuvre", [m.kind for m in sc.manoeuvre], "not with road.on_ramp")
    if col.ok("background.count") and sc.background.count:
        col.add("background.count", sc.background.count,
                "not with road.on_ramp (its flow is the traffic; 0)")


def _check_traffic(sc: Scenario, col: Collector) -> None:
    """Mixed traffic (``traffic.enabled``): what it cannot be combined with."""
    if col.ok("road.lanes") and sc.road.lanes < 2:
        col.add("road.lanes", sc.road.lanes, "mixed traffic (traffic.enabled) needs >= 2 "
                "(a lane drop)")
    elif col.ok("road.lanes", "traffic.lanes_after_drop") \
            and sc.traffic.lanes_after_drop >= sc.road.lanes:
        col.add("traffic.lanes_after_drop", sc.traffic.lanes_after_drop,
                f"must be below road.lanes ({sc.road.lanes})")
    elif col.ok("lead.lane", "traffic.lanes_after_drop") \
            and sc.lead.lane >= sc.traffic.lanes_after_drop:
        col.add("lead.lane", sc.lead.lane,
                f"ends at the lane drop (lanes 0..{sc.traffic.lanes_after_drop - 1} go on); "
                "the lead never changes lane")
    if col.ok("ego.controller") and sc.ego.controller not in ("pid", "smc"):
        col.add("ego.controller", sc.ego.controller,
                "mixed traffic runs the HEV plant: pid or smc")
    for name, on in (("road.reserved_lane", sc.road.reserved_lane),
                     ("cut_in.enabled", sc.cut_in.enabled)):
        if on:
            col.add(name, True, "not with traffic.enabled (mixed traffic)")
    for name in ("initial_speeds_mps", "initial_gaps_m", "lengths_per_ego_m"):
        if getattr(sc.ego, name) and col.ok(f"ego.{name}"):
            col.add(f"ego.{name}", list(getattr(sc.ego, name)),
                    "not with traffic.enabled (the population sets the egos)")
    for name, values in {**sc.ego.per_ego.given(), "vtype": sc.ego.per_ego.vtype}.items():
        if values and col.ok(f"ego.per_ego.{name}"):
            shown = [dict(t.values) for t in values] if name == "vtype" else list(values)
            col.add(f"ego.per_ego.{name}", shown,
                    "not with traffic.enabled (the population sets the egos)")


def _check_manoeuvres(sc: Scenario, col: Collector) -> None:
    """``[[manoeuvre]]``: an ego that exists and drives the HEV plant, a second lane to
    change to (next to the lead's), a time within the run, at most one manoeuvre per
    ego; a ``lane_change`` alone and without ``ego_index``; a ``join`` alone, with a
    ``from_lane`` (no ``to_lane``) and no replayed departure of the egos."""
    if sc.traffic.enabled:
        col.add("manoeuvre", [m.kind for m in sc.manoeuvre],
                "not with traffic.enabled (mixed traffic has no string)")
        return
    if col.ok("road.lanes") and sc.road.lanes < 2:
        col.add("manoeuvre[0].kind", sc.manoeuvre[0].kind, "needs road.lanes >= 2")
    if col.ok("ego.controller") and sc.ego.controller not in ("pid", "smc"):
        col.add("ego.controller", sc.ego.controller,
                "a manoeuvre needs the HEV plant: pid or smc")
    sim = sc.simulation
    seen: dict[int, int] = {}
    kinds = [m.kind for m in sc.manoeuvre]
    alone_told = False
    for i, m in enumerate(sc.manoeuvre):
        where = f"manoeuvre[{i}]"
        idx = f"{where}.ego_index"
        if (m.kind in ("lane_change", "join") and len(kinds) > 1 and col.ok(f"{where}.kind")
                and not alone_told):
            col.add(f"{where}.kind", m.kind,
                    f"a {m.kind} is a scenario's only manoeuvre (here: {kinds})")
            alone_told = True  # once: the first such manoeuvre
        if m.kind == "join":
            _check_join(sc, m, where, col)
        elif m.from_lane is not None and col.ok(f"{where}.from_lane"):
            col.add(f"{where}.from_lane", m.from_lane, f"not for kind {m.kind} (only join)")
        if m.kind == "lane_change":
            if m.ego_index is not None and col.ok(idx):
                col.add(idx, m.ego_index,
                        "not for kind lane_change (the whole string changes lane)")
        elif col.ok(idx, "ego.count"):
            ego = 0 if m.ego_index is None else m.ego_index
            if ego >= sc.ego.count:
                col.add(idx, ego, f"only {sc.ego.count} egos")
            elif ego in seen:
                col.add(idx, ego, f"ego {ego} already leaves in manoeuvre[{seen[ego]}]")
            else:
                seen[ego] = i
        for name in ("to_lane", "from_lane"):
            lane, value = f"{where}.{name}", getattr(m, name)
            if (value is not None and col.ok(lane, "road.lanes", "lead.lane")
                    and sc.road.lanes >= 2):  # one lane: reported above
                if value >= sc.road.lanes:
                    col.add(lane, value, f"road has {sc.road.lanes} lanes")
                elif abs(value - sc.lead.lane) != 1:
                    col.add(lane, value,
                            f"must be next to the lead's lane (lead.lane = {sc.lead.lane})")
        t = f"{where}.time_s"
        if col.ok(t, "simulation.duration_s", "simulation.warmup_s"):
            if m.time_s >= sim.duration_s:
                col.add(t, m.time_s, f"must be before the run's end "
                        f"(simulation.duration_s = {sim.duration_s:g} s)")
            elif m.time_s < sim.warmup_s:
                col.add(t, m.time_s, f"must be after the warm-up "
                        f"(simulation.warmup_s = {sim.warmup_s:g} s)")


def _check_join(sc: Scenario, m: ManoeuvreConfig, where: str, col: Collector) -> None:
    """A join's own rules: its lane is ``from_lane`` (it changes to the lead's), and
    the string departs at the computed gaps (the joiner's place is made there)."""
    if m.to_lane is not None and col.ok(f"{where}.to_lane"):
        col.add(f"{where}.to_lane", m.to_lane,
                "not for kind join (the joiner changes to the lead's lane; its own "
                "lane is from_lane)")
    if sc.ego.initial_gaps_m and col.ok("ego.initial_gaps_m"):
        col.add("ego.initial_gaps_m", list(sc.ego.initial_gaps_m),
                "not with a join (the string departs closed up without the joiner)")


def _check_sensor_steps(sc: Scenario, col: Collector) -> None:
    """The radar's given cycle and latency: whole multiples of the step."""
    step = sc.simulation.step_length_s
    if sc.ego.sensor.kind != "radar" or not col.ok("simulation.step_length_s"):
        return
    for name, minimum in (("update_period_s", 1), ("latency_s", 0)):
        value = getattr(sc.ego.sensor, name)
        where = f"ego.sensor.{name}"
        if value is None or not col.ok(where):
            continue
        ratio = value / step
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < minimum:
            col.add(where, value,
                    f"must be a whole multiple of simulation.step_length_s ({step:g} s)")


def vehicle_params(sc: Scenario) -> Any:
    """The egos' nominal `VehicleParams` (defaults overridden by ``[ego.vehicle]``)."""
    from acc_ctrl.params import VehicleParams

    col = Collector()
    _check_vehicle(sc, col)
    col.raise_if_any()
    return VehicleParams(**dict(sc.ego.vehicle.values))


class _Bad(Exception):
    """A value was rejected (and recorded): leave the field at its default."""


def _build(cls: type, data: Any, path: str, col: Collector) -> Any:
    if cls is VTypeAttributes:
        if not isinstance(data, dict):
            col.add(path, data, "must be a table of vType attributes")
            raise _Bad
        attrs = []
        for k, v in data.items():
            fp = _dotted(path, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                col.add(fp, v, "must be a number")
                continue
            x = _as_float(v, fp)
            if not math.isfinite(x):
                col.add(fp, v, "must be finite")
                continue
            attrs.append((k, x))
        return VTypeAttributes(values=tuple(attrs))
    if cls is VehicleOverrides:
        if not isinstance(data, dict):
            col.add(path, data, "must be a table")
            return VehicleOverrides()
        vals = []
        for k, v in data.items():
            fp = _dotted(path, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                col.add(fp, v, "must be a number")
                continue
            try:
                vals.append((k, _as_float(v, fp)))
            except ConfigError as exc:
                col.add_error(exc)
        return VehicleOverrides(values=tuple(vals))
    if not isinstance(data, dict):
        col.add(path or "scenario", data, "must be a table")
        return cls()
    hints = typing.get_type_hints(cls)
    names = _field_names(cls)
    if cls is ProfileConfig:
        ProfileConfig.check_given(data, path, col)
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        fp = _dotted(path, key)
        if key not in names:
            col.add(fp, value, _unknown_reason(cls, key, path))
            continue
        if not col.ok(fp):
            continue
        try:
            kwargs[key] = _coerce(hints[key], value, fp, col)
        except _Bad:
            col.broken.add(fp)
    return cls(**kwargs)


def _coerce(tp: Any, value: Any, fp: str, col: Collector) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, fp, col)  # type: ignore[arg-type]
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in get_args(tp) if a is not type(None)]
        if len(inner) != 1:
            raise TypeError(f"unsupported union at {fp}")
        if value is None:  # a dict may say "left out" so
            return None
        return _coerce(inner[0], value, fp, col)
    try:
        return _scalar(tp, origin, value, fp, col)
    except ConfigError as exc:
        col.add_error(exc)
        raise _Bad from None


def _scalar(tp: Any, origin: Any, value: Any, fp: str, col: Collector) -> Any:
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed or isinstance(value, bool):
            reason = "must be one of " + ", ".join(map(str, allowed))
            close = did_you_mean(value, allowed) if isinstance(value, str) else None
            raise ConfigError(fp, value, reason + (f" (did you mean {close}?)" if close else ""))
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(fp, value, "must be true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(fp, value, "must be an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(fp, value, "must be a number")
        x = _as_float(value, fp)
        if not math.isfinite(x):
            raise ConfigError(fp, value, "must be finite")
        return x
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(fp, value, "must be a string")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(fp, value, "must be a list")
        (inner, _ell) = get_args(tp)
        out, bad = [], False
        for i, v in enumerate(value):
            if inner is VTypeAttributes or dataclasses.is_dataclass(inner):
                # a list of tables ([ego.per_ego] vtype, [[manoeuvre]])
                try:
                    out.append(_build(inner, v, f"{fp}[{i}]", col))  # type: ignore[arg-type]
                except _Bad:
                    bad = True
                continue
            try:
                out.append(_scalar(inner, get_origin(inner), v, f"{fp}[{i}]", col))
            except ConfigError as exc:
                col.add_error(exc)
                bad = True
        if bad:
            raise _Bad
        return tuple(out)
    raise TypeError(f"unsupported type {tp!r} at {fp}")


def _dotted(path: str, key: str) -> str:
    """``path.key``; a key that is not a bare TOML key is quoted (``ego.'a b'``), so an
    unknown key with a line break still gives a one-line message."""
    shown = key if _BARE_KEY.fullmatch(key) else repr(key)
    return f"{path}.{shown}" if path else shown


def _as_float(value: int | float, fp: str) -> float:
    try:
        return float(value)
    except OverflowError:  # a TOML integer beyond the float range
        raise ConfigError(fp, value, "must be finite") from None


def _validate_tree(obj: Any, path: str, col: Collector) -> None:
    """Each section's field bounds, then its cross-field rules (a ``validate`` method,
    for the sections that have one), depth first."""
    for f in dataclasses.fields(obj):
        child = getattr(obj, f.name)
        if dataclasses.is_dataclass(child) and not isinstance(child, VehicleOverrides):
            _validate_tree(child, _dotted(path, f.name), col)
        elif f.name == "manoeuvre":  # a list of tables, each checked as a section
            for i, item in enumerate(child):
                _validate_tree(item, f"{_dotted(path, f.name)}[{i}]", col)
    _check_bounds(obj, path, col)
    rules = getattr(obj, "validate", None)
    if rules is not None:
        rules(path, col)


def _to_dict(obj: Any) -> Any:
    if isinstance(obj, VTypeAttributes):
        return dict(obj.values)
    if isinstance(obj, VehicleOverrides):
        return dict(obj.values)
    if dataclasses.is_dataclass(obj):
        names = [f.name for f in dataclasses.fields(obj)]
        if isinstance(obj, ProfileConfig):
            names = ["kind", *PROFILE_FIELDS[obj.kind]]
        omit = {f.name for f in dataclasses.fields(obj) if f.metadata.get("omit_empty")}
        default = {f.name for f in dataclasses.fields(obj) if f.metadata.get("omit_default")
                   and getattr(obj, f.name) == f.default_factory()}  # type: ignore[misc]
        out = {n: _to_dict(getattr(obj, n)) for n in names if n not in default}
        if isinstance(obj, Scenario) and obj.traffic.enabled:
            out["ego"].pop("count", None)  # the population's share (`traffic_ego_count`)
        return {k: v for k, v in out.items() if v is not None and not (k in omit and not v)}
    if isinstance(obj, tuple):
        return [_to_dict(v) for v in obj]
    return obj


def bundled_scenario_path(name: str) -> Path:
    """Path of a bundled scenario (``highway`` -> ``scenarios/highway.toml``)."""
    here = Path(__file__).resolve().parents[1]  # scenarios/: the bundled catalog
    p = here / (name if name.endswith(".toml") else f"{name}.toml")
    if "/" in name or "\\" in name or not p.is_file():
        avail = sorted(q.stem for q in here.glob("*.toml"))
        close = did_you_mean(name.removesuffix(".toml"), avail)
        hint = f" (did you mean {close}?)" if close else ""
        raise ConfigError("scenario", name,
                          f"no bundled scenario{hint}; have " + ", ".join(avail))
    return p


__all__ = [
    "PROFILE_FIELDS", "BackgroundConfig", "ConfigError", "ConfigErrors", "Controller",
    "CutInConfig", "EgoConfig", "EnergyConfig", "HeterogeneityConfig", "LeadConfig",
    "ManoeuvreConfig", "ManoeuvreKind", "OnRampConfig",
    "OutputConfig", "PerEgoConfig", "PidConfig", "ProfileConfig", "ProfileKind", "RoadConfig",
    "Scenario", "SensorConfig", "SensorKind", "SimulationConfig",
    "SmcConfig", "SumoOutput", "TrafficConfig", "V2VConfig", "VTypeAttributes",
    "VehicleOverrides", "apply_overrides", "traffic_ego_count",
    "bundled_scenario_path", "load_scenario", "read_toml", "scenario_from_dict", "vehicle_params",
]

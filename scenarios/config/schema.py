"""Scenario files: TOML loaded into typed, frozen configuration with units in the names.

A scenario file has the sections below; every key is optional (the defaults are
the bundled highway scenario) but an unknown key, a wrong type or a value out of
range is rejected with a `ConfigError` of the form ``section.key: value: reason``.

``[simulation]``  step, duration, seed, plant sub-step.
``[road]``        the road file (``"bundled"`` or a CSV path relative to the scenario
                  file), lanes, speed limit, optional reserved platoon lane.
``[lead]``        the SUMO lead vehicle and its speed profile ``[lead.profile]``.
``[ego]``         the controlled string: count, controller, spacing policy, ACC
                  settings, vehicle parameters ``[ego.vehicle]``, heterogeneity
                  ``[ego.heterogeneity]``, gains ``[ego.pid]`` / ``[ego.smc]``.
``[v2v]``         the simulated V2V link for the cooperative mode.
``[background]``  SUMO background traffic.
``[cut_in]``      an optional cut-in by a background vehicle.
``[output]``      recording and sampling options.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import tomllib

from acc_ctrl.errors import (
    ConfigError,
    check_finite,
    check_nonnegative,
    check_positive,
    check_range,
)
from scenarios.config.controllers import CONTROLLERS

Controller = Literal["pid", "smc", "sumo-acc", "sumo-cacc", "idm", "krauss"]
assert set(get_args(Controller)) == set(CONTROLLERS), "the Literal follows the registry"
ProfileKind = Literal["paper", "constant", "steps", "sine", "brake", "stop_and_go"]

# Bounds that keep a run within what SUMO accepts and the run's arrays fit in memory.
MIN_STEP_LENGTH_S = 1e-3  # SUMO counts time in milliseconds
MAX_STEPS = 1e7  # duration_s / step_length_s: ~1.4 GB of signals per vehicle
MAX_SUBSTEPS = 1000  # plant sub-steps per SUMO step
MAX_SEED = 2**31 - 1  # SUMO's --seed is a 32-bit int
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class SimulationConfig:
    """Time base of the co-simulation.

    ``step_length_s`` is SUMO's step and the controller period; the plant integrates
    with ``plant_substep_s`` (a divisor of the step, and of the actuator delay).
    """

    step_length_s: float = 0.1
    duration_s: float = 300.0
    plant_substep_s: float = 0.1
    seed: int = 0
    warmup_s: float = 0.0

    def validate(self, p: str) -> None:
        _positive(p, "step_length_s", self.step_length_s)
        _positive(p, "duration_s", self.duration_s)
        _positive(p, "plant_substep_s", self.plant_substep_s)
        _nonneg(p, "warmup_s", self.warmup_s)
        if self.step_length_s > 1.0:
            raise ConfigError(f"{p}.step_length_s", self.step_length_s, "must be <= 1 s")
        if self.step_length_s < MIN_STEP_LENGTH_S:
            raise ConfigError(f"{p}.step_length_s", self.step_length_s,
                              "must be >= 0.001 s (SUMO's time resolution)")
        if self.duration_s / self.step_length_s > MAX_STEPS:
            raise ConfigError(f"{p}.duration_s", self.duration_s,
                              f"more than {MAX_STEPS:.0e} steps of step_length_s")
        ratio = self.step_length_s / self.plant_substep_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"{p}.plant_substep_s", self.plant_substep_s, "must divide step_length_s"
            )
        if round(ratio) > MAX_SUBSTEPS:
            raise ConfigError(
                f"{p}.plant_substep_s", self.plant_substep_s,
                f"more than {MAX_SUBSTEPS} sub-steps per step_length_s",
            )
        if not 0 <= self.seed <= MAX_SEED:
            raise ConfigError(f"{p}.seed", self.seed, f"must be in [0, {MAX_SEED}] (SUMO's --seed)")


@dataclass(frozen=True)
class RoadConfig:
    """The road and the SUMO network built from it."""

    csv: str = "bundled"
    lanes: int = 3
    speed_limit_mps: float = 33.33
    lane_width_m: float = 3.5
    reserved_lane: bool = False
    grade_smoothing_m: float = -1.0  # < 0: the vehicle length

    def validate(self, p: str) -> None:
        if not 1 <= self.lanes <= 8:
            raise ConfigError(f"{p}.lanes", self.lanes, "must be in [1, 8]")
        _range(p, "speed_limit_mps", self.speed_limit_mps, 1.0, 70.0)
        _range(p, "lane_width_m", self.lane_width_m, 2.0, 6.0)
        if self.reserved_lane and self.lanes < 2:
            raise ConfigError(f"{p}.reserved_lane", True, "needs lanes >= 2")
        _finite(p, "grade_smoothing_m", self.grade_smoothing_m)


@dataclass(frozen=True)
class ProfileConfig:
    """Speed profile of the lead (or set speed of a lone ego), m/s over time.

    kinds: ``paper`` (steps and ramps of MODEL.md Sec. 8, scaled by ``scale``),
    ``constant`` (``speed_mps``), ``steps`` (``times_s``/``speeds_mps``, held),
    ``sine`` (``speed_mps`` + ``amplitude_mps`` sin(2 pi ``frequency_hz`` (t - start_s))),
    ``brake`` (cruise at ``speed_mps``, brake at ``decel_mps2`` from ``start_s`` down
    to ``low_speed_mps``, hold ``hold_s``, resume), ``stop_and_go`` (cycles between
    ``speed_mps`` and ``low_speed_mps`` with ``period_s``).
    ``filter_time_s`` passes the result through a first-order filter.
    """

    kind: ProfileKind = "paper"
    speed_mps: float = 25.0
    times_s: tuple[float, ...] = ()
    speeds_mps: tuple[float, ...] = ()
    amplitude_mps: float = 2.0
    frequency_hz: float = 0.05
    start_s: float = 20.0
    decel_mps2: float = 4.0
    low_speed_mps: float = 0.0
    hold_s: float = 10.0
    period_s: float = 60.0
    accel_mps2: float = 1.5
    filter_time_s: float = 2.0
    scale: float = 1.0

    def validate(self, p: str) -> None:
        _range(p, "speed_mps", self.speed_mps, 0.0, 70.0)
        _nonneg(p, "amplitude_mps", self.amplitude_mps)
        _range(p, "frequency_hz", self.frequency_hz, 1e-4, 5.0)
        _nonneg(p, "start_s", self.start_s)
        _positive(p, "decel_mps2", self.decel_mps2)
        _positive(p, "accel_mps2", self.accel_mps2)
        _range(p, "low_speed_mps", self.low_speed_mps, 0.0, 70.0)
        _nonneg(p, "hold_s", self.hold_s)
        _positive(p, "period_s", self.period_s)
        _nonneg(p, "filter_time_s", self.filter_time_s)
        _range(p, "scale", self.scale, 0.05, 3.0)
        if self.kind == "steps":
            if len(self.times_s) == 0 or len(self.times_s) != len(self.speeds_mps):
                raise ConfigError(
                    f"{p}.times_s", list(self.times_s), "needs one time per entry of speeds_mps"
                )
            if list(self.times_s) != sorted(self.times_s):
                raise ConfigError(f"{p}.times_s", list(self.times_s), "must increase")
            for i, v in enumerate(self.speeds_mps):
                _range(p, f"speeds_mps[{i}]", v, 0.0, 70.0)
        if self.kind == "sine" and self.amplitude_mps > self.speed_mps:
            raise ConfigError(
                f"{p}.amplitude_mps", self.amplitude_mps, "must not exceed speed_mps (no reversing)"
            )


@dataclass(frozen=True)
class LeadConfig:
    """The SUMO lead vehicle: SUMO's own car-following keeps it safe."""

    start_pos_m: float = -1.0  # < 0: just far enough along the road for the string behind it
    initial_speed_mps: float = -1.0  # < 0: the profile's value at t = 0
    lane: int = 0
    accel_mps2: float = 2.6
    decel_mps2: float = 4.5
    emergency_decel_mps2: float = 9.0
    length_m: float = 4.54
    profile: ProfileConfig = field(default_factory=ProfileConfig)

    def validate(self, p: str) -> None:
        _finite(p, "start_pos_m", self.start_pos_m)
        _finite(p, "initial_speed_mps", self.initial_speed_mps)
        if self.lane < 0:
            raise ConfigError(f"{p}.lane", self.lane, "must be >= 0")
        _positive(p, "accel_mps2", self.accel_mps2)
        _positive(p, "decel_mps2", self.decel_mps2)
        _positive(p, "emergency_decel_mps2", self.emergency_decel_mps2)
        _positive(p, "length_m", self.length_m)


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
    """

    mass_rel_std: float = 0.0
    lag_rel_std: float = 0.0
    delay_min_s: float = -1.0  # < 0: no spread (the vehicle's actuator_delay_s)
    delay_max_s: float = -1.0

    def validate(self, p: str) -> None:
        _range(p, "mass_rel_std", self.mass_rel_std, 0.0, 0.3)
        _range(p, "lag_rel_std", self.lag_rel_std, 0.0, 0.3)
        _finite(p, "delay_min_s", self.delay_min_s)
        _finite(p, "delay_max_s", self.delay_max_s)
        if (self.delay_min_s >= 0) != (self.delay_max_s >= 0):
            raise ConfigError(f"{p}.delay_max_s", self.delay_max_s, "give both delay bounds")
        if self.delay_min_s >= 0 and self.delay_max_s < self.delay_min_s:
            raise ConfigError(f"{p}.delay_max_s", self.delay_max_s, "must be >= delay_min_s")
        if self.delay_max_s > 2.0:
            raise ConfigError(f"{p}.delay_max_s", self.delay_max_s, "must be <= 2 s")


@dataclass(frozen=True)
class PidConfig:
    """Gains of the PID speed controller (defaults: the paper's)."""

    kp: float = 2.14
    ki: float = 0.08
    kd: float = 1.81
    derivative_filter_s: float = 0.1
    derivative_on: Literal["measurement", "error"] = "measurement"

    def validate(self, p: str) -> None:
        _nonneg(p, "kp", self.kp)
        _nonneg(p, "ki", self.ki)
        _nonneg(p, "kd", self.kd)
        _positive(p, "derivative_filter_s", self.derivative_filter_s)


@dataclass(frozen=True)
class SmcConfig:
    """Gains of the sliding mode controller (MODEL.md Sec. 7)."""

    k1_per_s: float = 0.5
    k2_per_s: float = 1.5
    eta_n_per_s: float = 0.0
    boundary_layer_n: float = 200.0

    def validate(self, p: str) -> None:
        _positive(p, "k1_per_s", self.k1_per_s)
        _positive(p, "k2_per_s", self.k2_per_s)
        _nonneg(p, "eta_n_per_s", self.eta_n_per_s)
        _positive(p, "boundary_layer_n", self.boundary_layer_n)


@dataclass(frozen=True)
class EgoConfig:
    """The controlled vehicles: a string of ``count`` egos behind the lead."""

    count: int = 1
    controller: Controller = "smc"
    time_gap_s: float = 1.5
    standstill_gap_m: float = 5.0
    radar_range_m: float = 150.0
    set_speed_mps: float = 30.0
    set_speed_profile: bool = False
    gap_gain_per_s: float = 0.25
    cooperative: bool = False
    feedforward_gain_s: float = 1.0
    initial_gap_m: float = -1.0  # < 0: the desired gap at the initial speed
    vehicle: VehicleOverrides = field(default_factory=VehicleOverrides)
    heterogeneity: HeterogeneityConfig = field(default_factory=HeterogeneityConfig)
    pid: PidConfig = field(default_factory=PidConfig)
    smc: SmcConfig = field(default_factory=SmcConfig)

    def validate(self, p: str) -> None:
        if not 0 <= self.count <= 1000:
            raise ConfigError(f"{p}.count", self.count, "must be in [0, 1000]")
        _range(p, "time_gap_s", self.time_gap_s, 1e-3, 10.0)
        _nonneg(p, "standstill_gap_m", self.standstill_gap_m)
        _positive(p, "radar_range_m", self.radar_range_m)
        _range(p, "set_speed_mps", self.set_speed_mps, 0.0, 70.0)
        _range(p, "gap_gain_per_s", self.gap_gain_per_s, 1e-3, 10.0)
        _range(p, "feedforward_gain_s", self.feedforward_gain_s, 0.0, 3.0)
        _finite(p, "initial_gap_m", self.initial_gap_m)


@dataclass(frozen=True)
class V2VConfig:
    """The simulated V2V link: the predecessor's acceleration as feed-forward."""

    period_s: float = 0.1
    latency_s: float = 0.1
    packet_loss: float = 0.0

    def validate(self, p: str) -> None:
        _positive(p, "period_s", self.period_s)
        _nonneg(p, "latency_s", self.latency_s)
        _range(p, "packet_loss", self.packet_loss, 0.0, 1.0)


@dataclass(frozen=True)
class BackgroundConfig:
    """SUMO background traffic (Krauss drivers with lane changes)."""

    count: int = 20
    vehicles_per_hour: float = 0.0
    sigma: float = 0.5
    speed_factor_mean: float = 1.0
    speed_factor_std: float = 0.1
    spread_m: float = 2000.0

    def validate(self, p: str) -> None:
        if not 0 <= self.count <= 5000:
            raise ConfigError(f"{p}.count", self.count, "must be in [0, 5000]")
        _range(p, "vehicles_per_hour", self.vehicles_per_hour, 0.0, 10000.0)
        _range(p, "sigma", self.sigma, 0.0, 1.0)
        _range(p, "speed_factor_mean", self.speed_factor_mean, 0.3, 2.0)
        _range(p, "speed_factor_std", self.speed_factor_std, 0.0, 0.5)
        _positive(p, "spread_m", self.spread_m)


@dataclass(frozen=True)
class CutInConfig:
    """A background vehicle that changes into the ego lane just ahead of an ego."""

    enabled: bool = False
    time_s: float = 60.0
    ego_index: int = 0
    gap_fraction: float = 0.5
    duration_s: float = 3.0

    def validate(self, p: str) -> None:
        _nonneg(p, "time_s", self.time_s)
        if self.ego_index < 0:
            raise ConfigError(f"{p}.ego_index", self.ego_index, "must be >= 0")
        _range(p, "gap_fraction", self.gap_fraction, 0.1, 0.9)
        _range(p, "duration_s", self.duration_s, 0.1, 10.0)


@dataclass(frozen=True)
class OutputConfig:
    """What a run writes."""

    recording: bool = True
    background_every_s: float = 1.0
    plots: bool = True

    def validate(self, p: str) -> None:
        _positive(p, "background_every_s", self.background_every_s)


@dataclass(frozen=True)
class Scenario:
    """A complete, resolved scenario."""

    name: str = "highway"
    description: str = ""
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    road: RoadConfig = field(default_factory=RoadConfig)
    lead: LeadConfig = field(default_factory=LeadConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)
    v2v: V2VConfig = field(default_factory=V2VConfig)
    background: BackgroundConfig = field(default_factory=BackgroundConfig)
    cut_in: CutInConfig = field(default_factory=CutInConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    base_dir: str = "."

    def validate(self, p: str) -> None:
        if self.lead.lane >= self.road.lanes:
            raise ConfigError("lead.lane", self.lead.lane, f"road has {self.road.lanes} lanes")
        if self.cut_in.enabled:
            if self.road.lanes < 2:
                raise ConfigError("cut_in.enabled", True, "needs road.lanes >= 2")
            if self.cut_in.ego_index >= max(self.ego.count, 1):
                raise ConfigError(
                    "cut_in.ego_index", self.cut_in.ego_index, f"only {self.ego.count} egos"
                )
        _vehicle_params(self)  # validates [ego.vehicle]

    # ------------------------------------------------------------------ helpers
    def replace(self, **changes: Any) -> Scenario:
        """Copy with top-level sections replaced, re-validated."""
        new = dataclasses.replace(self, **changes)
        _validate_tree(new, "")
        return new

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (TOML-serialisable) of the resolved scenario."""
        return _to_dict(self)


# --------------------------------------------------------------------------- loading
def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Raises
    ------
    ConfigError
        For a missing file, TOML syntax errors, unknown keys, wrong types and values
        out of range; the message names the field and the value.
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
    """Build a validated `Scenario` from a (TOML-shaped) dict."""
    data = dict(data)
    data.pop("base_dir", None)
    sc = _build(Scenario, data, "")
    sc = dataclasses.replace(sc, base_dir=str(base_dir))
    _validate_tree(sc, "")
    return sc


def apply_overrides(sc: Scenario, overrides: dict[str, Any]) -> Scenario:
    """Set dotted fields (``{"ego.time_gap_s": 1.2}``), with the same checks as a file."""
    data = sc.to_dict()
    for dotted, value in overrides.items():
        keys = dotted.split(".")
        node = data
        for k in keys[:-1]:
            if not isinstance(node.get(k), dict):
                raise ConfigError(dotted, value, "unknown field")
            node = node[k]
        if keys[-1] not in node and not _is_vehicle_path(keys):
            raise ConfigError(dotted, value, "unknown field")
        node[keys[-1]] = value
    return scenario_from_dict(data, base_dir=sc.base_dir)


def _is_vehicle_path(keys: list[str]) -> bool:
    return len(keys) == 3 and keys[0] == "ego" and keys[1] == "vehicle"


def _vehicle_params(sc: Scenario) -> Any:
    from acc_ctrl.params import VehicleParams

    names = {f.name for f in dataclasses.fields(VehicleParams)}
    kw = dict(sc.ego.vehicle.values)
    for k, v in kw.items():
        if k not in names:
            raise ConfigError(_dotted("ego.vehicle", k), v, "unknown field")
    try:
        return VehicleParams(**kw)
    except ConfigError as exc:
        raise ConfigError(f"ego.vehicle.{exc.field}", exc.value, exc.reason) from None


def vehicle_params(sc: Scenario) -> Any:
    """The egos' nominal `VehicleParams` (defaults overridden by ``[ego.vehicle]``)."""
    return _vehicle_params(sc)


def _build(cls: type, data: Any, path: str) -> Any:
    if cls is VehicleOverrides:
        if not isinstance(data, dict):
            raise ConfigError(path, data, "must be a table")
        vals = []
        for k, v in data.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(_dotted(path, k), v, "must be a number")
            vals.append((k, _as_float(v, _dotted(path, k))))
        return VehicleOverrides(values=tuple(vals))
    if not isinstance(data, dict):
        raise ConfigError(path or "scenario", data, "must be a table")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.name != "base_dir"]
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        fp = _dotted(path, key)
        if key not in names:
            raise ConfigError(fp, value, "unknown field")
        kwargs[key] = _coerce(hints[key], value, fp)
    return cls(**kwargs)


def _coerce(tp: Any, value: Any, fp: str) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, fp)  # type: ignore[arg-type]
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise ConfigError(fp, value, "must be one of " + ", ".join(map(str, allowed)))
        return value
    if origin in (typing.Union, types.UnionType):
        raise TypeError(f"unsupported union at {fp}")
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
        return tuple(_coerce(inner, v, f"{fp}[{i}]") for i, v in enumerate(value))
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


def _validate_tree(obj: Any, path: str) -> None:
    for f in dataclasses.fields(obj):
        child = getattr(obj, f.name)
        if dataclasses.is_dataclass(child) and hasattr(child, "validate"):
            _validate_tree(child, f"{path}.{f.name}" if path else f.name)
    obj.validate(path)


def _to_dict(obj: Any) -> Any:
    if isinstance(obj, VehicleOverrides):
        return dict(obj.values)
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [_to_dict(v) for v in obj]
    return obj


# --------------------------------------------------------------------------- checks
# The shared checks of `acc_ctrl.errors`, with the field named by its dotted path.
def _finite(p: str, name: str, v: float) -> None:
    check_finite(f"{p}.{name}", v)


def _positive(p: str, name: str, v: float) -> None:
    check_positive(f"{p}.{name}", v)


def _nonneg(p: str, name: str, v: float) -> None:
    check_nonnegative(f"{p}.{name}", v)


def _range(p: str, name: str, v: float, lo: float, hi: float) -> None:
    check_range(f"{p}.{name}", v, lo, hi)


def bundled_scenario_path(name: str) -> Path:
    """Path of a bundled scenario (``highway`` -> ``scenarios/highway.toml``)."""
    here = Path(__file__).resolve().parents[1]  # scenarios/: the bundled catalog
    p = here / (name if name.endswith(".toml") else f"{name}.toml")
    if not p.is_file():
        avail = sorted(q.stem for q in here.glob("*.toml"))
        raise ConfigError("scenario", name, "no bundled scenario; have " + ", ".join(avail))
    return p

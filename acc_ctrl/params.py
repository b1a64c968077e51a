"""Physical parameters of the HEV, as frozen dataclasses with units in the names.

Every field may hold a float (one vehicle, or the same value for all) or a 1-D
``numpy`` array with one entry per vehicle (a heterogeneous string), so one call of
the vectorised plant advances a whole platoon.  `VehicleParams.stack` builds the
array form from a list of per-vehicle instances.

Presets cite their source.  ``PAPER_VEHICLE`` is Ganji et al. (2013), Sec. 2 and
Table 2 as restated in ``MODEL.md`` Sec. 1-4; the values the paper does not give are
marked *(ours)* and come from a Prius-class mid-size HEV (3rd generation Toyota
Prius public data sheets: 1.8 L 73 kW engine, 60 kW motor, 100 kW system power,
1.3 kWh NiMH battery, 195/65R15 tyres).  ``PRIUS_POWERTRAIN`` is the 2016 (4th
generation) Toyota Prius Two's: Toyota's 2016 specifications (71 kW engine, 53 kW
motor) and FASTSim 3.1's vehicle file of that car (efficiency maps, driveline,
battery efficiency, accessory load); see `PowertrainParams`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from acc_ctrl.errors import ConfigError

FloatOrArray = float | np.ndarray

_T = TypeVar("_T")


def _validate(obj: Any) -> None:
    """Check every field against its ``metadata['check']`` (one of the rules below)."""
    for f in dataclasses.fields(obj):
        rule = f.metadata.get("check")
        if rule is None:
            continue
        raw = getattr(obj, f.name)
        arr = np.asarray(raw, dtype=float) if _is_number_like(raw) else None
        if arr is None:
            raise ConfigError(f.name, raw, "must be a number")
        bad = ~np.isfinite(arr)
        if np.any(bad):
            raise ConfigError(f.name, _first(raw, bad), "must be finite")
        lo, hi, lo_open = rule
        bad = (arr <= lo) if lo_open else (arr < lo)
        if np.any(bad):
            raise ConfigError(f.name, _first(raw, bad), f"must be {'>' if lo_open else '>='} {lo}")
        if hi is not None and np.any(arr > hi):
            raise ConfigError(f.name, _first(raw, arr > hi), f"must be <= {hi}")


def _is_number_like(x: Any) -> bool:
    if isinstance(x, bool):
        return False
    if isinstance(x, (int, float, np.floating, np.integer)):
        return True
    return isinstance(x, np.ndarray) and x.dtype.kind in "fiu"


def _first(raw: Any, mask: np.ndarray) -> Any:
    if np.ndim(raw) == 0:
        return float(raw)
    return float(np.asarray(raw)[np.argmax(mask)])


def positive(default: float) -> Any:
    """Field that must be finite and > 0."""
    return field(default=default, metadata={"check": (0.0, None, True)})


def nonneg(default: float) -> Any:
    """Field that must be finite and >= 0."""
    return field(default=default, metadata={"check": (0.0, None, False)})


def unit_interval(default: float) -> Any:
    """Field that must lie in [0, 1]."""
    return field(default=default, metadata={"check": (0.0, 1.0, False)})


def any_finite(default: float) -> Any:
    """Field that may be any finite number (a head wind may be negative)."""
    return field(default=default, metadata={"check": (-np.inf, None, False)})


class _Stackable:
    """Mixin: build an instance whose fields are per-vehicle arrays."""

    @classmethod
    def stack(cls: type[_T], items: Sequence[_T]) -> _T:
        """Stack per-vehicle instances into one instance of 1-D arrays (validated)."""
        if len(items) == 0:
            raise ConfigError(cls.__name__, [], "needs at least one vehicle")
        kwargs = {
            f.name: np.array([np.asarray(getattr(it, f.name), float) for it in items])
            for f in dataclasses.fields(cls)  # type: ignore[arg-type]
        }
        return cls(**kwargs)

    def broadcast(self: _T, n: int) -> _T:
        """Return an instance whose fields are arrays of length ``n``."""
        kwargs = {
            f.name: np.broadcast_to(np.asarray(getattr(self, f.name), float), (n,)).copy()
            for f in dataclasses.fields(self)  # type: ignore[arg-type]
        }
        return type(self)(**kwargs)

    def replace(self: _T, **changes: Any) -> _T:
        """`dataclasses.replace`, validated."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


@dataclass(frozen=True)
class VehicleParams(_Stackable):
    """Longitudinal model of one vehicle (MODEL.md Sec. 1, 3, 4).

    Parameters
    ----------
    mass_kg : float
        Vehicle mass M in kg (grade and rolling forces).
    equivalent_mass_kg : float
        Equivalent (inertia-inclusive) mass M_eq in kg; the paper's ~1500 kg.
    drag_coeff_ns2pm2 : float
        Total aerodynamic coefficient c_d = 0.5 rho C_D A in N/(m/s)^2; paper 0.72.
    rolling_coeff : float
        Rolling resistance coefficient C_rr (dimensionless). The paper's design model
        has none (Eq. 9); 0.009 is a low-rolling-resistance tyre *(ours)*.
    gravity_mps2 : float
        Gravitational acceleration g in m/s^2; paper 9.8.
    actuator_gain_n : float
        C1 in N per unit of control signal u; paper 743.
    actuator_lag_s : float
        First-order actuator time constant T in s; paper 1.0.
    actuator_delay_s : float
        Pure delay tau in s; paper 0.2.  Simulated exactly by a delay line.
    headwind_mps : float
        Head-wind speed v_w in m/s (positive against the motion).
    max_traction_force_n : float
        Low-speed traction force limit at the wheels in N *(ours: ~3.3 m/s^2)*.
    max_power_w : float
        System power limit at the wheels in W (traction force <= P / v) *(ours: 100 kW)*.
    max_brake_force_n : float
        Friction + regenerative braking force limit in N *(ours: 0.8 g)*.
    length_m : float
        Vehicle length in m (spacing, grade smoothing) *(ours: Prius 4.54 m)*.
    """

    mass_kg: FloatOrArray = positive(1500.0)
    equivalent_mass_kg: FloatOrArray = positive(1500.0)
    drag_coeff_ns2pm2: FloatOrArray = nonneg(0.72)
    rolling_coeff: FloatOrArray = nonneg(0.009)
    gravity_mps2: FloatOrArray = positive(9.8)
    actuator_gain_n: FloatOrArray = positive(743.0)
    actuator_lag_s: FloatOrArray = positive(1.0)
    actuator_delay_s: FloatOrArray = nonneg(0.2)
    headwind_mps: FloatOrArray = any_finite(0.0)
    max_traction_force_n: FloatOrArray = positive(5000.0)
    max_power_w: FloatOrArray = positive(100e3)
    max_brake_force_n: FloatOrArray = positive(11760.0)
    length_m: FloatOrArray = positive(4.54)

    def __post_init__(self) -> None:
        _validate(self)


#: Operating-line efficiency of the 2016 Prius engine (brake power over fuel power)
#: against its power as a fraction of ``engine_max_power_w``: the fuel-converter table of
#: NREL's FASTSim 3.1 vehicle file ``2016_TOYOTA_Prius_Two.yaml`` (NREL, FASTSim 3.1.0:
#: its validated model of that car).  It peaks at 0.38 from 14 to 20 % of full power,
#: below Toyota's published 40 % peak thermal efficiency of the 2ZR-FXE (Toyota, "New
#: Prius" technical press release, 2015).
PRIUS_ENGINE_EFFICIENCY_MAP: tuple[tuple[float, ...], tuple[float, ...]] = (
    (0.0, 0.005, 0.015, 0.04, 0.06, 0.1, 0.14, 0.2, 0.4, 0.6, 0.8, 1.0),
    (0.08, 0.1, 0.26, 0.33, 0.355, 0.37, 0.38, 0.38, 0.35, 0.34, 0.33, 0.32),
)
#: Motor-and-inverter efficiency of the 2016 Prius against its mechanical power as a
#: fraction of ``motor_max_power_w`` (same source, the electric-machine table).
PRIUS_MOTOR_EFFICIENCY_MAP: tuple[tuple[float, ...], tuple[float, ...]] = (
    (0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0),
    (0.85, 0.85, 0.87, 0.89, 0.9, 0.91, 0.93, 0.94, 0.94, 0.93, 0.92),
)


@dataclass(frozen=True)
class PowertrainParams:
    """Parallel HEV driveline and energy storage (MODEL.md Sec. 2) of a 2016 Toyota Prius.

    The defaults are the 2016 Toyota Prius Two's where a source gives them: engine and
    motor power (71 kW, 53 kW: Toyota's 2016 Prius specifications), the engine's and the
    motor's efficiency tables, the driveline efficiency, the accessory load and the
    battery's efficiency (FASTSim 3.1's validated vehicle file for that car, NREL).
    Our own choices are marked *(ours)*.

    Parameters
    ----------
    wheel_radius_m : float
        Effective wheel radius r_w in m (195/65R15: 0.317 m).
    final_drive_ratio : float
        Final drive ratio f_r (dimensionless).
    gear_ratios : tuple of float
        Gear ratios g_r, lowest gear first (a 5-speed schedule, our choice: the
        paper's Eq. 6-7 use a speed-dependent g_r(v)).  They set the coupling speed,
        hence the engine's and the motor's torque limits.
    upshift_speeds_mps : tuple of float
        Speeds in m/s at which the schedule moves to the next gear (len = gears - 1).
    final_drive_efficiency : float
        eta_f in [0, 1]: the whole mechanical driveline, 0.98 (FASTSim's Prius
        transmission efficiency).
    transmission_efficiency : float
        eta (transmission) in [0, 1]: 1.0, the Prius's power-split device has no
        stepped gearbox (its electrical path's losses are the motor's efficiency).
    engine_max_power_w, engine_max_torque_nm : float
        Engine limits (71 kW; 142 N m).
    engine_efficiency_map : pair of tuples
        ``(power fractions, efficiencies)``: the engine's efficiency (brake power over
        fuel power) along its operating line against its power as a fraction of
        ``engine_max_power_w``, linear in between (`PRIUS_ENGINE_EFFICIENCY_MAP`).
        Empty tuples: the Willans line below instead.
    engine_indicated_efficiency : float
        Willans-line slope: brake power per unit fuel power above the friction loss
        (only without an ``engine_efficiency_map``).
    engine_friction_power_w : float
        Willans-line offset: fuel power burnt at zero brake power while running (W).
    motor_max_power_w, motor_max_torque_nm : float
        Traction motor limits (53 kW; 207 N m).
    motor_efficiency_map : pair of tuples
        ``(power fractions, efficiencies)`` of the motor and inverter against its
        mechanical power as a fraction of ``motor_max_power_w``, both directions
        (`PRIUS_MOTOR_EFFICIENCY_MAP`).  Empty tuples: ``motor_efficiency``.
    motor_efficiency : float
        Constant motor and inverter efficiency (only without a ``motor_efficiency_map``).
    battery_capacity_j : float
        Battery energy in J (1.31 kWh = 4.716e6 J; with the SOC window 0.52 kWh
        usable, FASTSim's Prius has the same 1.89 MJ usable).
    battery_efficiency : float
        Charge and discharge efficiency, each way (0.985: FASTSim's Prius, 0.97 round
        trip).
    accessory_power_w : float
        Electrical accessory load in W (1050 W: FASTSim's Prius), from the battery while
        the engine is off, from the engine (through the motor as a generator) while it
        runs.
    soc_initial, soc_min, soc_max : float
        State-of-charge window (fractions).
    soc_target : float
        Charge-sustaining target *(ours)*: below it a running engine works at least at
        its most efficient power and charges the battery with the surplus.
    ev_power_threshold_w : float
        Below this coupling power (and speed) the car drives electrically *(ours)*.
    ev_max_speed_mps : float
        Electric-only driving above this speed is not allowed *(ours)*.
    fuel_lhv_jpkg : float
        Lower heating value of petrol in J/kg.
    fuel_density_kgpl : float
        Petrol density in kg/L.
    charge_equivalence : float
        Fuel energy per unit of (internal) battery energy, to charge-correct the totals:
        what it costs to put that energy back with the engine at its best point,
        ``1 / (eta_e,best eta_m(P_best) eta_b) = 1 / (0.38 x 0.9275 x 0.985) = 2.88``
        (`acc_ctrl.powertrain.charge_equivalence_of` computes it from the other fields).
    """

    wheel_radius_m: float = positive(0.317)
    final_drive_ratio: float = positive(3.267)
    gear_ratios: tuple[float, ...] = (3.5, 2.1, 1.4, 1.0, 0.8)
    upshift_speeds_mps: tuple[float, ...] = (5.0, 10.0, 16.0, 23.0)
    final_drive_efficiency: float = unit_interval(0.98)
    transmission_efficiency: float = unit_interval(1.0)
    engine_max_power_w: float = positive(71e3)
    engine_max_torque_nm: float = positive(142.0)
    engine_efficiency_map: tuple[tuple[float, ...], tuple[float, ...]] = (
        PRIUS_ENGINE_EFFICIENCY_MAP)
    engine_indicated_efficiency: float = unit_interval(0.40)
    engine_friction_power_w: float = nonneg(3000.0)
    motor_max_power_w: float = positive(53e3)
    motor_max_torque_nm: float = positive(207.0)
    motor_efficiency_map: tuple[tuple[float, ...], tuple[float, ...]] = (
        PRIUS_MOTOR_EFFICIENCY_MAP)
    motor_efficiency: float = unit_interval(0.90)
    battery_capacity_j: float = positive(4.716e6)
    battery_efficiency: float = unit_interval(0.985)
    accessory_power_w: float = nonneg(1050.0)
    soc_initial: float = unit_interval(0.6)
    soc_min: float = unit_interval(0.4)
    soc_max: float = unit_interval(0.8)
    soc_target: float = unit_interval(0.6)
    ev_power_threshold_w: float = nonneg(10e3)
    ev_max_speed_mps: float = nonneg(18.0)
    fuel_lhv_jpkg: float = positive(43.0e6)
    fuel_density_kgpl: float = positive(0.745)
    charge_equivalence: float = positive(2.88)

    def __post_init__(self) -> None:
        _validate(self)
        if len(self.gear_ratios) == 0 or any(not (g > 0) for g in self.gear_ratios):
            raise ConfigError("gear_ratios", self.gear_ratios, "needs positive ratios")
        if len(self.upshift_speeds_mps) != len(self.gear_ratios) - 1:
            raise ConfigError(
                "upshift_speeds_mps", self.upshift_speeds_mps, "needs one entry fewer than gears"
            )
        if list(self.upshift_speeds_mps) != sorted(self.upshift_speeds_mps):
            raise ConfigError("upshift_speeds_mps", self.upshift_speeds_mps, "must increase")
        if not float(np.min(self.soc_min)) < float(np.max(self.soc_max)):
            raise ConfigError("soc_min", self.soc_min, "must be below soc_max")
        for name in ("engine_efficiency_map", "motor_efficiency_map"):
            _check_map(name, getattr(self, name))

    def replace(self, **changes: Any) -> PowertrainParams:
        """`dataclasses.replace`, validated.  One powertrain per scenario (not stacked)."""
        return dataclasses.replace(self, **changes)


def _check_map(name: str, table: Any) -> None:
    """An efficiency table: empty, or increasing fractions from 0 to 1 and efficiencies
    in (0, 1], one per fraction."""
    try:
        fracs, effs = (tuple(float(x) for x in col) for col in table)
    except (TypeError, ValueError):
        raise ConfigError(name, table, "must be (power fractions, efficiencies)") from None
    if not fracs and not effs:
        return
    if len(fracs) < 2 or len(fracs) != len(effs):
        raise ConfigError(name, table, "needs two or more fractions, one efficiency each")
    if fracs[0] != 0.0 or fracs[-1] != 1.0 or bool(np.any(np.diff(fracs) <= 0.0)):
        raise ConfigError(name, fracs, "fractions must increase from 0 to 1")
    if any(not (0.0 < e <= 1.0) for e in effs):
        raise ConfigError(name, effs, "efficiencies must be in (0, 1]")


#: The paper's vehicle (Ganji et al. 2013; MODEL.md Sec. 3) with our Prius-class limits.
PAPER_VEHICLE = VehicleParams()

#: The 2016 Toyota Prius powertrain used for the energy figures (sources above).
PRIUS_POWERTRAIN = PowertrainParams()

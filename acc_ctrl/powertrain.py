"""Parallel HEV powertrain and energy bookkeeping (MODEL.md Sec. 2), vectorised over vehicles.

The plant (`acc_ctrl.plant`) gives the traction force ``F_d`` at the wheels and the
speed ``v``; this module splits the power between engine, motor and friction brakes
and integrates fuel and battery charge.  It does not feed back into the plant (the
plant's force limits stand for the powertrain's; see `acc_ctrl.params`).

Driveline (Eq. 6-7), zero slip, constant efficiencies ``eta_d = eta_f eta``:

* ``omega_c = v g_r(v) f_r / r_w`` at the coupling (engine and motor share it);
* traction: ``T_c = F_d r_w / (g_r f_r eta_d)``; braking: ``T_c = F_d r_w eta_d / (g_r f_r)``
  (the losses always take from the power flow), so the coupling power is
  ``P_c = F_d v / eta_d`` or ``F_d v eta_d``;
* ``g_r(v)``: the gear of the schedule ``gear_ratios`` / ``upshift_speeds_mps``
  (gear ``k`` from ``upshift_speeds_mps[k-1]`` inclusive).

Split rules, one mode per vehicle and step *(ours)*; ``P_aux`` is the electrical
accessory load, ``eta_m(P)`` the motor's efficiency at mechanical power ``P`` (its map),
``eta_b`` the battery's (each way):

1. **Standstill or zero power** (``P_c == 0``): engine off, no fuel (engine stop); the
   battery feeds the accessories (``P_aux / eta_b``).
2. **Electric (EV)** when ``0 < P_c <= ev_power_threshold_w``, ``v <= ev_max_speed_mps``
   and the motor can deliver ``P_c`` within its power and its torque (``T_max
   omega_c``), with the charge above ``soc_min`` covering it and the accessories in
   this step. Engine off.
3. **Hybrid** for any other traction demand: the engine runs and covers the demand
   ``P_c + P_aux / eta_m(P_aux)`` (the accessories through the motor as a generator),
   within ``P_e,max = min(engine_max_power_w, engine_max_torque_nm omega_c)``; the motor
   assists with the rest, within its limits and the charge above ``soc_min``.
   **Charge sustaining:** below ``soc_target`` the engine works at least at its most
   efficient power ``P_best`` (the first maximum of its map) and the surplus charges the
   battery through the motor, within the motor's limits and ``soc_max``. What neither
   can give is recorded as ``unmet_energy_j`` (the plant's own limit should keep it near
   zero).
4. **Braking** (``P_c < 0``): fuel cut, engine off. The motor regenerates
   ``min(|P_c|, motor_max_power_w, motor_max_torque_nm omega_c)`` as long as the
   battery stays at or below ``soc_max``; friction brakes take the rest; the battery
   feeds the accessories.

Battery (internal energy, ``E = soc capacity``): motoring at ``P_m`` draws
``P_m / (eta_m eta_b)``, charging at ``P_m`` stores ``P_m eta_m eta_b``. The SOC stays in
``[soc_min, soc_max]`` by construction (the limits above are computed from the energy
left in this step), except that the accessories alone may take it a little below
``soc_min`` while the engine is off (at standstill or braking without regeneration);
it is clipped to ``[0, 1]``.

Engine fuel: fuel power is ``P_e / eta_e(P_e / engine_max_power_w)`` from the engine's
efficiency map (its operating line: the power-split Prius chooses the engine speed);
without a map, the Willans line ``(P_e + engine_friction_power_w) /
engine_indicated_efficiency``. The fuel mass rate is that over ``fuel_lhv_jpkg``.
Integration is by the rectangle rule on the values given to `Powertrain.step`.

Charge-sustaining fuel: a run rarely ends at the SOC it started from, so
`Powertrain.summary` also gives ``cs_fuel_l_per_100km``, the fuel plus the net battery
energy drawn times ``charge_equivalence`` (the fuel it costs to put it back with the
engine at its best point), in litres per 100 km; it equals the charge-corrected energy.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike

from acc_ctrl.errors import ConfigError, NumericalError, check_positive
from acc_ctrl.params import PowertrainParams

_J_PER_KWH = 3.6e6
#: `Powertrain.run_blocks` prepares about this many values per array at once.
_PREPARE_ELEMENTS = 50_000


class Mode(IntEnum):
    """Powertrain mode of a vehicle in one step."""

    OFF = 0
    EV = 1
    HYBRID = 2
    BRAKE = 3


def gear_ratio(speed_mps: ArrayLike, pt: PowertrainParams) -> np.ndarray:
    """Gear ratio g_r(v) of the schedule (dimensionless).

    Parameters
    ----------
    speed_mps : float or ndarray
        Vehicle speed in m/s.
    pt : PowertrainParams
        Powertrain parameters (``gear_ratios``, ``upshift_speeds_mps``).
    """
    gear = np.searchsorted(np.asarray(pt.upshift_speeds_mps), speed_mps, side="right")
    return np.asarray(pt.gear_ratios, dtype=float)[gear]


def _map_efficiency(power_w: ArrayLike, max_power_w: float,
                    table: tuple[tuple[float, ...], tuple[float, ...]]) -> np.ndarray:
    """Efficiency at ``|power_w|`` from a ``(fractions of max_power_w, efficiencies)`` map,
    linear in between and held beyond full power."""
    frac = np.abs(np.asarray(power_w, dtype=float)) / max_power_w
    return np.interp(frac, np.asarray(table[0], float), np.asarray(table[1], float))


def engine_efficiency(power_w: ArrayLike, pt: PowertrainParams) -> np.ndarray:
    """Engine efficiency (brake power over fuel power) at brake power ``power_w`` in W."""
    if len(pt.engine_efficiency_map[0]) == 0:  # the Willans line
        p = np.asarray(power_w, dtype=float)
        return pt.engine_indicated_efficiency * p / (p + pt.engine_friction_power_w)
    return _map_efficiency(power_w, pt.engine_max_power_w, pt.engine_efficiency_map)


def engine_best_power_w(pt: PowertrainParams) -> float:
    """The engine's most efficient power in W (the first maximum of its map; the Willans
    line's is full power)."""
    fracs, effs = pt.engine_efficiency_map
    if len(fracs) == 0:
        return float(pt.engine_max_power_w)
    return float(fracs[int(np.argmax(effs))] * pt.engine_max_power_w)


def motor_efficiency(power_w: ArrayLike, pt: PowertrainParams) -> np.ndarray:
    """Motor-and-inverter efficiency at mechanical power ``|power_w|`` in W."""
    if len(pt.motor_efficiency_map[0]) == 0:
        return np.full(np.shape(power_w), float(pt.motor_efficiency))
    return _map_efficiency(power_w, pt.motor_max_power_w, pt.motor_efficiency_map)


def coupling_torque_speed(
    force_n: ArrayLike, speed_mps: ArrayLike, pt: PowertrainParams
) -> tuple[np.ndarray, np.ndarray]:
    """Torque and speed at the mechanical coupling (Eq. 6-7).

    Parameters
    ----------
    force_n : float or ndarray
        Traction force F_d at the wheels in N (negative when braking).
    speed_mps : float or ndarray
        Vehicle speed v in m/s.
    pt : PowertrainParams
        Powertrain parameters.

    Returns
    -------
    torque_nm, speed_radps : ndarray
        ``T_c`` in N m (efficiencies divide when driving, multiply when braking) and
        ``omega_c`` in rad/s.
    """
    f = np.asarray(force_n, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    ratio = gear_ratio(v, pt) * pt.final_drive_ratio
    eta = pt.final_drive_efficiency * pt.transmission_efficiency
    torque_wheel_side = f * pt.wheel_radius_m / ratio
    torque_nm = np.where(f >= 0.0, torque_wheel_side / eta, torque_wheel_side * eta)
    speed_radps = v * ratio / pt.wheel_radius_m
    return torque_nm, speed_radps


class Powertrain:
    """Rule-based power split and energy accounting for ``n_vehicles`` HEVs.

    Parameters
    ----------
    pt : PowertrainParams
        Powertrain parameters (one set for all vehicles).
    n_vehicles : int
        Number of vehicles.

    Attributes
    ----------
    soc : ndarray
        State of charge (fraction of ``battery_capacity_j``).
    fuel_kg, distance_m, engine_on_s : ndarray
        Accumulated fuel mass in kg, distance in m, engine running time in s.
    battery_out_j, battery_in_j : ndarray
        Internal battery energy drawn and stored in J.
    regen_j : ndarray
        Mechanical energy recovered by the motor at the coupling in J.
    engine_charge_j : ndarray
        Mechanical energy of the engine spent charging the battery in J.
    friction_brake_j : ndarray
        Energy dissipated in the friction brakes, at the coupling, in J.
    unmet_j : ndarray
        Traction energy at the coupling that engine and motor could not give, in J.
    mode : ndarray of int
        `Mode` of the last step.
    engine_power_w, motor_power_w : ndarray
        Coupling-side engine and motor power of the last step in W (motor < 0: regen).
    """

    def __init__(self, pt: PowertrainParams, n_vehicles: int) -> None:
        if int(n_vehicles) != n_vehicles or n_vehicles < 1:
            raise ConfigError("n_vehicles", n_vehicles, "must be a positive integer")
        self.pt = pt
        self.n_vehicles = int(n_vehicles)
        self.reset()

    def reset(self, soc: ArrayLike | None = None) -> None:
        """Zero the accumulators; SOC to ``soc`` (default ``pt.soc_initial``)."""
        n = self.n_vehicles
        soc0 = self.pt.soc_initial if soc is None else soc
        self.soc = np.broadcast_to(np.asarray(soc0, dtype=float), (n,)).copy()
        if np.any(~np.isfinite(self.soc)) or np.any((self.soc < 0.0) | (self.soc > 1.0)):
            raise ConfigError("soc", soc0, "must be in [0, 1]")
        self.soc_initial = self.soc.copy()
        self.fuel_kg = np.zeros(n)
        self.distance_m = np.zeros(n)
        self.engine_on_s = np.zeros(n)
        self.battery_out_j = np.zeros(n)
        self.battery_in_j = np.zeros(n)
        self.regen_j = np.zeros(n)
        self.engine_charge_j = np.zeros(n)
        self.friction_brake_j = np.zeros(n)
        self.unmet_j = np.zeros(n)
        self.engine_power_w = np.zeros(n)
        self.motor_power_w = np.zeros(n)
        self.mode = np.zeros(n, dtype=np.int8)

    def step(self, speed_mps: ArrayLike, traction_force_n: ArrayLike, dt_s: float) -> None:
        """Split the power of one step of ``dt_s`` and accumulate energy and fuel.

        Parameters
        ----------
        speed_mps : float or ndarray
            Vehicle speed v in m/s over the step (>= 0).
        traction_force_n : float or ndarray
            Traction force F_d at the wheels in N over the step.
        dt_s : float
            Step length in s.

        Raises
        ------
        NumericalError
            If a speed or force is not finite (names the vehicle and the signal).
        """
        n = self.n_vehicles
        v = np.broadcast_to(np.asarray(speed_mps, dtype=float), (n,))
        f = np.broadcast_to(np.asarray(traction_force_n, dtype=float), (n,))
        self.step_block(v[None, :], f[None, :], dt_s)

    def step_block(
        self, speed_mps: np.ndarray, traction_force_n: np.ndarray, dt_s: float
    ) -> np.ndarray:
        """Advance ``B`` steps at once: rows of ``(B, n)`` speed (m/s) and force (N) arrays.

        Every rule above is applied per row; the battery's charge window (the energy
        left above ``soc_min`` / below ``soc_max``) is shared evenly over the block's
        rows from the SOC at its start, so the window is never overrun.  For ``B = 1`` this
        is `step`; for larger blocks the result is identical while the window does not
        bind, and the EV / regeneration limits engage up to one block early near its
        edges, and the charge-sustaining decision (SOC below ``soc_target``) is taken on
        the SOC at the block's start.

        Returns
        -------
        ndarray (B, n)
            SOC at the start of each row's step.
        """
        return self.run_blocks(speed_mps, traction_force_n, dt_s, block_rows=None)

    def run_blocks(
        self, speed_mps: np.ndarray, traction_force_n: np.ndarray, dt_s: float,
        block_rows: int | None,
    ) -> np.ndarray:
        """`step_block` on consecutive blocks of ``block_rows`` rows of ``(R, n)`` arrays
        (the last block may be shorter; None: one block), to the last bit the same as
        calling it block by block.

        What does not depend on the charge (the coupling's torque, speed and power, the
        engine's and motor's limits, the EV test without its budget, the regeneration
        the motor could take) is computed for many blocks at once; only the rest runs
        block by block from the SOC the previous block left.  The co-simulation
        integrates a whole run this way after its loop (blocks of one second), so the
        powertrain costs the loop nothing.

        Returns
        -------
        ndarray (R, n)
            SOC at the start of each row's step.
        """
        dt = check_positive("dt_s", dt_s)
        v = np.asarray(speed_mps, dtype=float)
        f = np.asarray(traction_force_n, dtype=float)
        if v.ndim != 2 or v.shape[1] != self.n_vehicles or f.shape != v.shape:
            raise ConfigError(
                "speed_mps", v.shape, f"must be (B, {self.n_vehicles}) like the force"
            )
        for signal, arr in (("speed_mps", v), ("traction_force_n", f)):
            if not np.isfinite(arr).all():
                bad = np.argwhere(~np.isfinite(arr))[0]
                raise NumericalError(signal, int(bad[1]), float(arr[tuple(bad)]))
        rows = v.shape[0]
        block = rows if block_rows is None else int(block_rows)
        if block < 1:
            raise ConfigError("block_rows", block_rows, "must be >= 1")
        soc_start = np.empty_like(v)
        # Blocks prepared together: about PREPARE_ELEMENTS values per array (bounded memory).
        chunk = block * max(1, _PREPARE_ELEMENTS // max(block * self.n_vehicles, 1))
        for c0 in range(0, rows, chunk):
            c1 = min(c0 + chunk, rows)
            pre = self._prepare(v[c0:c1], f[c0:c1])
            for b0 in range(0, c1 - c0, block):
                b1 = min(b0 + block, c1 - c0)
                soc_start[c0 + b0:c0 + b1] = self._block(
                    {name: arr[b0:b1] for name, arr in pre.items()}, dt)
        return soc_start

    def _internal_draw(self, p_mech: np.ndarray) -> np.ndarray:
        """Internal battery power, W, of motoring at ``p_mech`` >= 0."""
        return p_mech / (motor_efficiency(p_mech, self.pt) * self.pt.battery_efficiency)

    def _internal_store(self, p_mech: np.ndarray) -> np.ndarray:
        """Internal battery power, W, stored by generating at ``p_mech`` >= 0."""
        return p_mech * motor_efficiency(p_mech, self.pt) * self.pt.battery_efficiency

    def _prepare(self, v: np.ndarray, f: np.ndarray) -> dict[str, np.ndarray]:
        """The charge-independent part of the split, for rows of ``(R, n)`` arrays."""
        pt = self.pt
        v = np.maximum(v, 0.0)
        torque_nm, omega = coupling_torque_speed(f, v, pt)
        p_c = torque_nm * omega  # coupling power in W, < 0 when braking
        motor_cap_w = np.minimum(pt.motor_max_power_w, pt.motor_max_torque_nm * omega)
        engine_cap_w = np.minimum(pt.engine_max_power_w, pt.engine_max_torque_nm * omega)
        aux_battery_w = float(pt.accessory_power_w) / pt.battery_efficiency
        traction = p_c > 0.0
        # EV but for the discharge budget (the map is monotone enough near the operating
        # points: the draw at p_c, checked against the budget per block).
        ev_but_budget = (
            traction
            & (p_c <= pt.ev_power_threshold_w)
            & (v <= pt.ev_max_speed_mps)
            & (p_c <= motor_cap_w)
        )
        braking = p_c < 0.0
        regen_w = np.where(braking, np.minimum(-p_c, motor_cap_w), 0.0)
        return {
            "v": v, "p_c": p_c, "motor_cap_w": motor_cap_w, "engine_cap_w": engine_cap_w,
            "traction": traction, "ev_but_budget": ev_but_budget, "braking": braking,
            "ev_draw_w": self._internal_draw(np.maximum(p_c, 0.0)) + aux_battery_w,
            "regen_w": regen_w, "regen_store_w": self._internal_store(regen_w),
        }

    def _block(self, pre: dict[str, np.ndarray], dt: float) -> np.ndarray:
        """One block of prepared rows from the SOC now; returns the SOC at each row's start."""
        pt = self.pt
        v, p_c = pre["v"], pre["p_c"]
        motor_cap_w, engine_cap_w = pre["motor_cap_w"], pre["engine_cap_w"]
        traction, braking = pre["traction"], pre["braking"]
        rows = v.shape[0]
        eta_b = pt.battery_efficiency
        capacity = pt.battery_capacity_j
        # Internal battery power each row may draw / store without leaving the window.
        span_s = rows * dt
        discharge_w = np.maximum(self.soc - pt.soc_min, 0.0) * capacity / span_s
        charge_w = np.maximum(pt.soc_max - self.soc, 0.0) * capacity / span_s
        aux_w = float(pt.accessory_power_w)
        aux_battery_w = aux_w / eta_b  # internal, with the engine off
        aux_mech_w = aux_w / float(motor_efficiency(aux_w, pt)) if aux_w > 0.0 else 0.0
        internal_draw, internal_store = self._internal_draw, self._internal_store

        ev = pre["ev_but_budget"] & (pre["ev_draw_w"] <= discharge_w)
        hybrid = traction & ~ev

        demand_w = np.where(hybrid, p_c + aux_mech_w, 0.0)
        p_best = engine_best_power_w(pt)
        wants_charge = hybrid & (self.soc < pt.soc_target)
        engine_w = np.where(hybrid, np.minimum(demand_w, engine_cap_w), 0.0)
        # Assist from the battery for what the engine cannot give.
        short_w = demand_w - engine_w
        assist_w = np.where(hybrid & (short_w > 0.0),
                            np.minimum(short_w, motor_cap_w), 0.0)
        over = internal_draw(assist_w) > discharge_w
        if np.any(over):  # scale the assist down to the budget (efficiency at the cap)
            eff = motor_efficiency(assist_w, pt) * eta_b
            assist_w = np.where(over, discharge_w * eff, assist_w)
        unmet_w = np.where(hybrid, short_w - assist_w, 0.0)
        # Charge sustaining: raise the engine to its best power, surplus to the battery.
        raise_w = np.where(wants_charge & (short_w <= 0.0),
                           np.clip(np.minimum(p_best, engine_cap_w) - engine_w, 0.0, None),
                           0.0)
        gen_w = np.minimum(raise_w, motor_cap_w)
        too_much = internal_store(gen_w) > charge_w
        if np.any(too_much):
            eff = motor_efficiency(gen_w, pt) * eta_b
            gen_w = np.where(too_much, charge_w / eff, gen_w)
        engine_w = engine_w + gen_w
        motor_drive_w = np.where(ev, p_c, assist_w)
        regen_w, regen_store_w = pre["regen_w"], pre["regen_store_w"]
        too_much = regen_store_w > charge_w
        if np.any(too_much):
            eff = motor_efficiency(regen_w, pt) * eta_b
            regen_w = np.where(too_much & braking, charge_w / eff, regen_w)
            regen_store_w = internal_store(regen_w)
        friction_w = np.where(braking, -p_c - regen_w, 0.0)

        engine_off = ~hybrid
        out_j = (internal_draw(motor_drive_w) + np.where(engine_off, aux_battery_w, 0.0)) * dt
        in_j = (regen_store_w + internal_store(gen_w)) * dt
        soc_path = self.soc + np.cumsum((in_j - out_j) / capacity, axis=0)
        soc_start = np.vstack([self.soc[None, :], soc_path[:-1]])
        self.soc = np.clip(soc_path[-1], 0.0, 1.0)
        fuel_w = np.where(hybrid, engine_w / np.maximum(engine_efficiency(engine_w, pt), 1e-9),
                          0.0)
        self.fuel_kg += fuel_w.sum(axis=0) * (dt / pt.fuel_lhv_jpkg)
        self.battery_out_j += out_j.sum(axis=0)
        self.battery_in_j += in_j.sum(axis=0)
        self.regen_j += regen_w.sum(axis=0) * dt
        self.engine_charge_j += gen_w.sum(axis=0) * dt
        self.friction_brake_j += friction_w.sum(axis=0) * dt
        self.unmet_j += unmet_w.sum(axis=0) * dt
        self.engine_on_s += hybrid.sum(axis=0) * dt
        self.distance_m += v.sum(axis=0) * dt
        self.engine_power_w = engine_w[-1]
        self.motor_power_w = motor_drive_w[-1] - regen_w[-1]
        self.mode = np.select(
            [ev[-1], hybrid[-1], braking[-1]], [Mode.EV, Mode.HYBRID, Mode.BRAKE], Mode.OFF
        ).astype(np.int8)
        return np.clip(soc_start, 0.0, 1.0)

    def summary(self) -> dict[str, np.ndarray]:
        """Per-vehicle totals.

        Returns
        -------
        dict of ndarray
            ``fuel_l_per_100km`` (L/100 km), ``battery_energy_kwh`` (net internal energy
            drawn from the battery, kWh; negative if it gained charge),
            ``charge_corrected_energy_kwh_per_100km`` (fuel energy plus
            ``charge_equivalence`` times the net battery energy, kWh/100 km),
            ``cs_fuel_l_per_100km`` (the same as fuel: charge-sustaining fuel use, L/100 km),
            ``final_soc``, ``fuel_kg``, ``distance_km``, ``engine_on_s``, ``regen_kwh``,
            ``engine_charge_kwh``, ``friction_brake_kwh``, ``unmet_kwh``.  Per-distance
            values are NaN for a vehicle that did not move.
        """
        pt = self.pt
        per_100km = np.divide(
            1e5, self.distance_m, out=np.full(self.n_vehicles, np.nan), where=self.distance_m > 0
        )
        net_battery_j = self.battery_out_j - self.battery_in_j
        fuel_j = self.fuel_kg * pt.fuel_lhv_jpkg
        return {
            "fuel_l_per_100km": self.fuel_kg / pt.fuel_density_kgpl * per_100km,
            "battery_energy_kwh": net_battery_j / _J_PER_KWH,
            "charge_corrected_energy_kwh_per_100km": (
                (fuel_j + pt.charge_equivalence * net_battery_j) / _J_PER_KWH * per_100km
            ),
            "cs_fuel_l_per_100km": (
                (fuel_j + pt.charge_equivalence * net_battery_j)
                / (pt.fuel_lhv_jpkg * pt.fuel_density_kgpl) * per_100km
            ),
            "final_soc": self.soc.copy(),
            "fuel_kg": self.fuel_kg.copy(),
            "distance_km": self.distance_m / 1e3,
            "engine_on_s": self.engine_on_s.copy(),
            "regen_kwh": self.regen_j / _J_PER_KWH,
            "engine_charge_kwh": self.engine_charge_j / _J_PER_KWH,
            "friction_brake_kwh": self.friction_brake_j / _J_PER_KWH,
            "unmet_kwh": self.unmet_j / _J_PER_KWH,
        }


def charge_equivalence_of(pt: PowertrainParams) -> float:
    """Fuel energy per unit of battery energy put back by the engine at its best point.

    ``1 / (eta_e(P_best) eta_m(P_best) eta_b)``, ``P_best`` the engine's most efficient
    power (the first maximum of its map; the Willans line's is full power).
    """
    p_best = engine_best_power_w(pt)
    return float(1.0 / (engine_efficiency(p_best, pt) * motor_efficiency(p_best, pt)
                        * pt.battery_efficiency))

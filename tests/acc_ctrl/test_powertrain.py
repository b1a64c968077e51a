"""HEV powertrain: driveline kinematics, split rules and energy bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from acc_ctrl.errors import ConfigError, NumericalError
from acc_ctrl.params import PAPER_VEHICLE, PRIUS_POWERTRAIN
from acc_ctrl.plant import resistive_force_n
from acc_ctrl.powertrain import Mode, Powertrain, coupling_torque_speed, gear_ratio

PT = PRIUS_POWERTRAIN
ETA_D = 0.98 * 1.0  # final drive x transmission (FASTSim's Prius: 0.98 in all)
ETA_B = 0.985  # battery, each way
AUX_W = 1050.0
#: The simple powertrain of the first tests: Willans-line engine, constant 0.90 motor,
#: no accessories, no charge sustaining (their energy flows are checked by hand).
SIMPLE = PT.replace(engine_efficiency_map=((), ()), motor_efficiency_map=((), ()),
                    accessory_power_w=0.0, soc_target=0.0)
ETA_CHAIN = 0.90 * ETA_B  # motor x battery of SIMPLE


def _lin(x: float, x0: float, x1: float, y0: float, y1: float) -> float:
    """Linear interpolation by hand (the bracket is chosen by the test)."""
    assert x0 <= x <= x1
    return y0 + (y1 - y0) * (x - x0) / (x1 - x0)


def test_gear_schedule_upshifts_at_the_listed_speeds():
    v = np.array([0.0, 4.99, 5.0, 9.0, 10.0, 15.9, 16.0, 22.9, 23.0, 40.0])
    np.testing.assert_array_equal(
        gear_ratio(v, PT), [3.5, 3.5, 2.1, 2.1, 1.4, 1.4, 1.0, 1.0, 0.8, 0.8]
    )


def test_coupling_conserves_power_up_to_driveline_losses():
    v = np.array([3.0, 12.0, 30.0, 30.0])
    f = np.array([2000.0, 800.0, 500.0, -1500.0])
    torque, omega = coupling_torque_speed(f, v, PT)
    # Eq. 7 kinematics by hand for the first vehicle (1st gear).
    assert omega[0] == pytest.approx(3.0 * 3.5 * 3.267 / 0.317, rel=1e-14)
    p_wheel = f * v
    p_c = torque * omega
    np.testing.assert_allclose(p_c[:3], p_wheel[:3] / ETA_D, rtol=1e-12)  # engine/motor give more
    assert p_c[3] == pytest.approx(p_wheel[3] * ETA_D, rel=1e-12)  # braking: less reaches it


def _cruise(speed_mps: float, force_n: float, duration_s: float, dt_s: float = 1.0, **pt_changes):
    pt = PT.replace(**pt_changes) if pt_changes else PT
    pw = Powertrain(pt, 1)
    for _ in range(int(duration_s / dt_s)):
        pw.step(speed_mps, force_n, dt_s)
    return pw


def test_steady_25_mps_cruise_fuel_from_willans_line():
    v = 25.0
    force = float(resistive_force_n(v, 0.0, PAPER_VEHICLE))  # 0.72 v^2 + 0.009 M g
    pw = _cruise(v, force, 400.0, **_simple())
    # Reference by hand: engine alone (above ev_max_speed), Willans line.
    p_engine_w = force * v / ETA_D
    fuel_w = (p_engine_w + 3000.0) / 0.40
    fuel_kg_per_100km = fuel_w * (1e5 / v) / 43.0e6
    expected_l = fuel_kg_per_100km / 0.745
    s = pw.summary()
    assert s["fuel_l_per_100km"][0] == pytest.approx(expected_l, rel=1e-12)
    assert 3.0 < s["fuel_l_per_100km"][0] < 6.0  # Prius-class at 90 km/h
    assert s["battery_energy_kwh"][0] == 0.0 and s["final_soc"][0] == PT.soc_initial
    assert s["engine_on_s"][0] == pytest.approx(400.0)
    assert pw.mode[0] == Mode.HYBRID
    # Charge-corrected energy is just the fuel energy here.
    fuel_kwh_per_100km = fuel_kg_per_100km * 43.0e6 / 3.6e6
    assert s["charge_corrected_energy_kwh_per_100km"][0] == pytest.approx(fuel_kwh_per_100km)
    assert s["cs_fuel_l_per_100km"][0] == pytest.approx(expected_l, rel=1e-12)


def _simple() -> dict:
    return {f: getattr(SIMPLE, f) for f in ("engine_efficiency_map", "motor_efficiency_map",
                                            "accessory_power_w", "soc_target")}


def test_steady_25_mps_cruise_of_the_prius_from_its_maps():
    # FASTSim's Prius glider at 25 m/s: road load at the wheels, the accessories through
    # the motor as a generator, the engine's map at that power (no charging: SOC at target).
    rho_cda = 0.5 * 1.2 * 0.306 * 2.22
    force = rho_cda * 25.0**2 + 0.0064 * 1635.0 * 9.81
    pw = _cruise(25.0, force, 400.0)
    aux_mech = AUX_W / 0.85  # 1050 W is 2 % of the 53 kW motor: 0.85 (its map, flat there)
    p_e = force * 25.0 / ETA_D + aux_mech
    assert 0.14 * 71e3 <= p_e <= 0.2 * 71e3  # the map's flat top, 0.38
    fuel_w = p_e / 0.38
    expected_l = fuel_w * (1e5 / 25.0) / 43.0e6 / 0.745
    s = pw.summary()
    assert s["fuel_l_per_100km"][0] == pytest.approx(expected_l, rel=1e-12)
    assert s["cs_fuel_l_per_100km"][0] == pytest.approx(expected_l, rel=1e-12)
    assert s["battery_energy_kwh"][0] == 0.0 and s["engine_charge_kwh"][0] == 0.0
    assert 3.3 < expected_l < 3.5  # FASTSim 3.1: 3.34 L/100 km, SOC-balanced


def test_engine_map_interpolates_linearly():
    from acc_ctrl.powertrain import engine_best_power_w, engine_efficiency, motor_efficiency

    # 25 kW is 0.352 of 71 kW: between 0.2 (0.38) and 0.4 (0.35).
    assert float(engine_efficiency(25e3, PT)) == pytest.approx(
        _lin(25e3 / 71e3, 0.2, 0.4, 0.38, 0.35), rel=1e-12)
    # 3 kW of the 53 kW motor (0.0566): between 0.04 (0.87) and 0.06 (0.89).
    assert float(motor_efficiency(-3e3, PT)) == pytest.approx(
        _lin(3e3 / 53e3, 0.04, 0.06, 0.87, 0.89), rel=1e-12)
    assert engine_best_power_w(PT) == pytest.approx(0.14 * 71e3)  # first of the 0.38s
    from acc_ctrl.powertrain import charge_equivalence_of

    assert charge_equivalence_of(PT) == pytest.approx(PT.charge_equivalence, abs=0.005)


def test_below_target_soc_the_engine_charges_at_its_best_power():
    # 20 m/s (above the EV speed), 250 N: 5.1 kW at the coupling, below P_best = 9.94 kW.
    v, force = 20.0, 250.0
    pw = Powertrain(PT, 1)
    pw.reset(soc=0.5)
    pw.step(v, force, 1.0)
    p_best = 0.14 * 71e3
    assert pw.engine_power_w[0] == pytest.approx(p_best, rel=1e-12)
    gen_w = p_best - force * v / ETA_D - AUX_W / 0.85
    eta_gen = _lin(gen_w / 53e3, 0.06, 0.08, 0.89, 0.9)
    stored_j = gen_w * eta_gen * ETA_B
    assert pw.soc[0] == pytest.approx(0.5 + stored_j / PT.battery_capacity_j, rel=1e-12)
    assert pw.summary()["engine_charge_kwh"][0] == pytest.approx(gen_w / 3.6e6, rel=1e-12)
    assert pw.fuel_kg[0] == pytest.approx(p_best / 0.38 / 43.0e6, rel=1e-12)
    # At the target the engine gives only the demand.
    pw.reset(soc=PT.soc_target)
    pw.step(v, force, 1.0)
    assert pw.engine_power_w[0] == pytest.approx(force * v / ETA_D + AUX_W / 0.85, rel=1e-12)
    # Charge sustaining over a long cruise: the SOC comes up to the target and stays.
    pw = _cruise(v, force, 2000.0)
    pw.reset(soc=0.45)
    for _ in range(2000):
        pw.step(v, force, 1.0)
    assert PT.soc_target <= pw.soc[0] < PT.soc_target + 0.002


def test_ev_only_at_low_power_burns_no_fuel_and_draws_the_battery():
    v, force = 8.0, 400.0  # 3.2 kW at the wheels, below the 10 kW EV threshold
    pw = _cruise(v, force, 100.0, **_simple())
    s = pw.summary()
    assert s["fuel_kg"][0] == 0.0 and s["engine_on_s"][0] == 0.0
    assert pw.mode[0] == Mode.EV
    drawn_j = force * v / ETA_D / ETA_CHAIN * 100.0
    assert s["battery_energy_kwh"][0] == pytest.approx(drawn_j / 3.6e6, rel=1e-12)
    assert s["final_soc"][0] == pytest.approx(0.6 - drawn_j / PT.battery_capacity_j, rel=1e-12)
    # Charge-corrected: charge_equivalence x battery energy, per 100 km.
    expected = PT.charge_equivalence * drawn_j / 3.6e6 * 1e5 / (v * 100.0)
    assert s["charge_corrected_energy_kwh_per_100km"][0] == pytest.approx(expected, rel=1e-12)
    litres = PT.charge_equivalence * drawn_j / (43.0e6 * 0.745) * 1e5 / (v * 100.0)
    assert s["cs_fuel_l_per_100km"][0] == pytest.approx(litres, rel=1e-12)


def test_ev_with_the_prius_maps_and_accessories():
    v, force = 8.0, 400.0
    pw = _cruise(v, force, 10.0)
    p_c = force * v / ETA_D  # 3265 W: 0.0616 of the motor's 53 kW
    eta_m = _lin(p_c / 53e3, 0.06, 0.08, 0.89, 0.90)
    drawn_j = (p_c / (eta_m * ETA_B) + AUX_W / ETA_B) * 10.0
    s = pw.summary()
    assert pw.mode[0] == Mode.EV and s["fuel_kg"][0] == 0.0
    assert s["battery_energy_kwh"][0] == pytest.approx(drawn_j / 3.6e6, rel=1e-12)


def test_battery_stays_in_soc_window_and_engine_takes_over():
    # Long EV drive: the battery empties towards soc_min; when one more step of EV would
    # cross it, the engine takes over (and gives all the power: no assist left).
    pw = _cruise(8.0, 400.0, 3000.0, **_simple())
    s = pw.summary()
    one_step_soc = 400.0 * 8.0 / ETA_D / ETA_CHAIN * 1.0 / PT.battery_capacity_j
    assert PT.soc_min <= s["final_soc"][0] < PT.soc_min + one_step_soc
    drawn_kwh = (PT.soc_initial - s["final_soc"][0]) * PT.battery_capacity_j / 3.6e6
    assert s["battery_energy_kwh"][0] == pytest.approx(drawn_kwh, rel=1e-9)
    assert s["fuel_kg"][0] > 0.0 and pw.mode[0] == Mode.HYBRID
    # Long regenerative braking: fills to soc_max exactly, rest to the friction brakes.
    pw = _cruise(20.0, -1000.0, 3000.0, **_simple())
    s = pw.summary()
    assert s["final_soc"][0] == pytest.approx(PT.soc_max, abs=1e-12)
    stored_j = (PT.soc_max - PT.soc_initial) * PT.battery_capacity_j
    assert -s["battery_energy_kwh"][0] == pytest.approx(stored_j / 3.6e6, rel=1e-9)
    braking_j = 1000.0 * 20.0 * ETA_D * 3000.0
    total_kwh = s["regen_kwh"][0] + s["friction_brake_kwh"][0]
    assert total_kwh == pytest.approx(braking_j / 3.6e6, rel=1e-12)
    assert s["fuel_kg"][0] == 0.0


def _omega(speed_mps: float) -> float:
    """Coupling speed in rad/s by hand (Eq. 7) in the gear for ``speed_mps``."""
    gear = {30.0: 0.8, 35.0: 0.8, 40.0: 0.8}[speed_mps]
    return speed_mps * gear * 3.267 / 0.317


def test_regeneration_capped_by_motor_power_and_torque():
    # 40 m/s, 3000 N braking: 120 kW at the wheels, 118 kW at the coupling. The motor's
    # torque limit allows 207 N m x 330 rad/s = 68 kW, so its 60 kW power limit binds.
    # 30 m/s, 3000 N: 90 kW; at 247 rad/s the 207 N m torque limit (51 kW) binds.
    # 30 m/s, 1000 N: 29 kW at the coupling, all regenerated.
    v = np.array([40.0, 30.0, 30.0])
    f = np.array([-3000.0, -3000.0, -1000.0])
    PT = SIMPLE.replace(motor_max_power_w=60e3)  # noqa: N806 (the module's name, shadowed)
    pw = Powertrain(PT, 3)
    pw.step(v, f, 1.0)
    regen_w = np.array([60e3, 207.0 * _omega(30.0), 1000.0 * 30.0 * ETA_D])
    assert 207.0 * _omega(40.0) > 60e3
    np.testing.assert_allclose(-pw.motor_power_w, regen_w, rtol=1e-12)
    s = pw.summary()
    np.testing.assert_allclose(
        s["friction_brake_kwh"], (-f * v * ETA_D - regen_w) / 3.6e6, rtol=1e-9, atol=1e-15
    )
    np.testing.assert_allclose(-s["battery_energy_kwh"], regen_w * ETA_CHAIN / 3.6e6, rtol=1e-12)
    assert np.all(pw.mode == Mode.BRAKE)


def test_motor_assists_beyond_engine_power():
    # 35 m/s, 2500 N: 87.5 kW at the wheels; the engine gives what its torque allows.
    PT = SIMPLE.replace(engine_max_power_w=73e3)  # noqa: N806
    pw = Powertrain(PT, 1)
    pw.step(35.0, 2500.0, 0.1)
    p_c = 2500.0 * 35.0 / ETA_D
    engine_w = min(73e3, 142.0 * _omega(35.0))
    assert pw.engine_power_w[0] == pytest.approx(engine_w, rel=1e-12)
    assert pw.motor_power_w[0] == pytest.approx(p_c - engine_w, rel=1e-12)
    assert pw.summary()["unmet_kwh"][0] == 0.0
    fuel_kg = (engine_w + 3000.0) / 0.40 * 0.1 / 43.0e6
    assert pw.fuel_kg[0] == pytest.approx(fuel_kg, rel=1e-12)


def test_standstill_costs_nothing_and_summary_is_nan_without_distance():
    pw = _cruise(0.0, 500.0, 10.0, **_simple())
    s = pw.summary()
    assert s["fuel_kg"][0] == 0.0 and s["battery_energy_kwh"][0] == 0.0
    # The accessories alone, from the battery, with the engine off.
    pw = _cruise(0.0, 500.0, 10.0)
    assert pw.summary()["battery_energy_kwh"][0] == pytest.approx(
        AUX_W / ETA_B * 10.0 / 3.6e6, rel=1e-12)
    assert pw.fuel_kg[0] == 0.0
    assert np.isnan(s["fuel_l_per_100km"][0])
    assert pw.mode[0] == Mode.OFF


def test_bad_powertrain_parameters_name_the_field():
    with pytest.raises(ConfigError, match="^soc_min:"):
        PT.replace(soc_min=0.9)
    with pytest.raises(ConfigError, match="^engine_indicated_efficiency:"):
        PT.replace(engine_indicated_efficiency=1.5)
    with pytest.raises(ConfigError, match="^engine_efficiency_map:.*from 0 to 1"):
        PT.replace(engine_efficiency_map=((0.0, 0.5), (0.3, 0.4)))
    with pytest.raises(ConfigError, match="^motor_efficiency_map:.*in \\(0, 1\\]"):
        PT.replace(motor_efficiency_map=((0.0, 1.0), (0.9, 1.2)))
    with pytest.raises(ConfigError, match="^dt_s:"):
        Powertrain(PT, 1).step(10.0, 100.0, 0.0)
    with pytest.raises(NumericalError, match=r"traction_force_n\[1\]"):
        Powertrain(PT, 2).step(10.0, np.array([100.0, np.nan]), 0.1)


def test_block_equals_steps_while_the_charge_window_does_not_bind() -> None:
    rng = np.random.default_rng(3)
    b, n, dt = 10, 4, 0.1
    v = rng.uniform(5.0, 30.0, size=(b, n))
    f = rng.uniform(-3000.0, 3000.0, size=(b, n))
    # The charge-sustaining decision is taken on the SOC at a block's start: off here.
    pt = PRIUS_POWERTRAIN.replace(soc_target=0.0)
    one, blk = Powertrain(pt, n), Powertrain(pt, n)
    socs = []
    for k in range(b):
        socs.append(one.soc.copy())
        one.step(v[k], f[k], dt)
    soc_rows = blk.step_block(v, f, dt)
    np.testing.assert_allclose(soc_rows, np.array(socs), rtol=0, atol=1e-12)
    for key, val in one.summary().items():
        np.testing.assert_allclose(blk.summary()[key], val, rtol=1e-12, err_msg=key)


def test_block_never_overruns_the_charge_window() -> None:
    pt = PRIUS_POWERTRAIN
    n = 3
    blk = Powertrain(pt, n)
    blk.reset(soc=pt.soc_min + 1e-4)  # almost empty: 10 s of EV demand cannot be met
    v = np.full((100, n), 8.0)
    f = np.full((100, n), 800.0)  # 6.4 kW at the wheels: EV territory
    soc = blk.step_block(v, f, 0.1)
    assert soc.min() >= pt.soc_min - 1e-12
    assert blk.soc.min() >= pt.soc_min - 1e-12
    assert np.all(blk.fuel_kg > 0)  # the engine took over


@pytest.mark.parametrize("prepare_elements", [50_000, 7])
def test_run_blocks_is_step_block_block_by_block_to_the_last_bit(
        monkeypatch: pytest.MonkeyPatch, prepare_elements: int) -> None:
    """The run's integration after its loop (`run_blocks`) against `step_block` called on
    each block in turn, over rows where the charge window binds both ways, the charge
    sustaining switches and the last block is short; with the prepared part made for
    all rows at once and for a few blocks at a time (a chunk boundary inside the run)."""
    import acc_ctrl.powertrain as powertrain

    monkeypatch.setattr(powertrain, "_PREPARE_ELEMENTS", prepare_elements)
    rng = np.random.default_rng(11)
    rows, n, block, dt = 437, 3, 10, 0.1
    v = np.abs(rng.normal(12.0, 8.0, size=(rows, n)))
    f = rng.normal(0.0, 2500.0, size=(rows, n))
    f[:120, 0] = 900.0  # EV demand that drains the battery of vehicle 0 to its floor
    f[200:320, 1] = -2500.0  # regeneration that fills vehicle 1 to its ceiling
    pt = PRIUS_POWERTRAIN
    start_soc = np.array([pt.soc_min + 2e-4, pt.soc_max - 2e-4, pt.soc_target - 1e-3])
    one, run = Powertrain(pt, n), Powertrain(pt, n)
    one.reset(soc=start_soc)
    run.reset(soc=start_soc)
    socs = [one.step_block(v[b:b + block], f[b:b + block], dt) for b in range(0, rows, block)]
    got = run.run_blocks(v, f, dt, block)
    assert np.array_equal(got, np.vstack(socs))
    assert got.min() <= pt.soc_min + 1e-3 and got.max() >= pt.soc_max - 1e-3  # both bind
    for key, val in one.summary().items():
        assert np.array_equal(run.summary()[key], val, equal_nan=True), key
    assert np.array_equal(run.mode, one.mode)
    assert np.array_equal(run.motor_power_w, one.motor_power_w)

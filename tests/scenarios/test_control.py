"""The decide phase without SUMO: the egos' speed controller on the HEV plant."""

from __future__ import annotations

import numpy as np
import pytest

from acc_ctrl.plant import HevPlant
from scenarios.config.schema import bundled_scenario_path, load_scenario, vehicle_params
from scenarios.cosim.control import make_controller


@pytest.mark.parametrize("grade_pct", [0.0, 3.0])
def test_the_pid_starts_bumpless_from_the_plants_equilibrium(grade_pct: float) -> None:
    """Plant reset in equilibrium at 20 m/s (flat, and a 3 % climb), the desired speed
    held at 20 m/s: the PID's first output is the control of the force the plant holds
    (its integral starts there) and over 10 s the speed stays within 1 cm/s.  From a
    zero integral the first output was 0 and the car sagged (0.34 m/s on paper_pid)."""
    sc = load_scenario(bundled_scenario_path("paper_pid"))
    veh = vehicle_params(sc)
    n, dt = 2, sc.simulation.step_length_s
    plant = HevPlant(veh, n, substep_s=sc.simulation.plant_substep_s)
    grade = np.full(n, np.arctan(grade_pct / 100.0))
    plant.reset(np.full(n, 20.0), grade)
    ctl = make_controller(sc, veh, n)
    u0_expected = plant.traction_force_n / float(veh.actuator_gain_n)
    assert np.all(u0_expected > 0.1)
    v_d = np.full(n, 20.0)
    zeros = np.zeros(n)
    speeds = []
    for k in range(int(10.0 / dt)):
        u, _, _ = ctl.step(plant.speed_mps.copy(), v_d, zeros, zeros, plant.traction_force_n,
                           plant.accel_mps2, grade, zeros, dt)
        if k == 0:
            np.testing.assert_allclose(u, u0_expected, rtol=1e-9)
        plant.step(u, grade, dt)
        speeds.append(plant.speed_mps.copy())
    assert np.max(np.abs(np.array(speeds) - 20.0)) < 0.01

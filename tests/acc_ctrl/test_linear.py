"""The linearised plant against Eq. 18 and against the nonlinear plant."""

from __future__ import annotations

import control
import numpy as np
import pytest

from acc_ctrl.errors import ConfigError
from acc_ctrl.linear import (
    EQ18_DEN,
    EQ18_NUM,
    linear_ss,
    linearise,
    pade_unit_constant,
    paper_eq18,
    tf_coefficients,
)
from acc_ctrl.params import PAPER_VEHICLE, VehicleParams
from acc_ctrl.plant import HevPlant


def test_linearise_at_20_mps_is_eq18():
    num, den = tf_coefficients(linearise(PAPER_VEHICLE, 20.0))
    # Exact expansion of 743 (1 - 0.1 s) / ((s + 1)(0.1 s + 1)(1500 s + 28.8)).
    np.testing.assert_allclose(num, [-74.3, 743.0], rtol=1e-14)
    np.testing.assert_allclose(den, [150.0, 1652.88, 1531.68, 28.8], rtol=1e-14)
    # ... which the paper prints rounded to integers (28.8 kept).
    np.testing.assert_array_equal(np.round(den[:3]), EQ18_DEN[:3])
    assert den[3] == pytest.approx(EQ18_DEN[3], rel=1e-14)
    pnum, pden = tf_coefficients(paper_eq18())
    np.testing.assert_array_equal(pnum, EQ18_NUM)
    np.testing.assert_array_equal(pden, EQ18_DEN)


def test_rounding_of_eq18_barely_moves_its_poles_and_gain():
    ours, paper = linearise(PAPER_VEHICLE, 20.0), paper_eq18()
    assert control.dcgain(ours) == pytest.approx(743.0 / 28.8, rel=1e-12)
    assert control.dcgain(paper) == pytest.approx(control.dcgain(ours), rel=1e-12)
    np.testing.assert_allclose(np.sort(ours.poles().real), np.sort(paper.poles().real), rtol=2e-3)
    np.testing.assert_allclose(np.sort(ours.poles().real), [-10.0, -1.0, -0.0192], rtol=1e-9)


def test_tf_coefficients_normalises_to_paper_scaling():
    tf = control.tf([-2.0, 20.0], [300.0, 3306.0, 3064.0, 57.6])  # Eq. 18 times 20/743
    num, den = tf_coefficients(tf, num_constant=743.0)
    np.testing.assert_allclose(num, EQ18_NUM, rtol=1e-12)
    np.testing.assert_allclose(den, np.array([300.0, 3306.0, 3064.0, 57.6]) * 743.0 / 20.0)


@pytest.mark.parametrize("order", [1, 3, 6])
def test_pade_factor_has_unit_constant_terms_and_unit_gain(order):
    tf = pade_unit_constant(0.2, order)
    num, den = tf_coefficients(tf)
    assert num[-1] == den[-1] == 1.0
    assert len(den) == order + 1
    # All-pass: |e^{-tau j w}| = 1 at every frequency.
    mag = np.abs(tf(1j * np.logspace(-2, 2, 20)))
    np.testing.assert_allclose(mag, 1.0, rtol=1e-10)


def test_linear_ss_matches_transfer_function_without_delay():
    p = PAPER_VEHICLE.replace(headwind_mps=4.0, equivalent_mass_kg=1620.0)
    tf_ss = control.ss2tf(linear_ss(p, 25.0))
    tf = linearise(p, 25.0, pade_order=0)
    w = 1j * np.logspace(-3, 2, 30)
    np.testing.assert_allclose(tf_ss(w), tf(w), rtol=1e-10)
    # Head wind: the drag slope is 2 c_d (v0 + v_w).
    assert -linear_ss(p, 25.0).A[0, 0] == pytest.approx(2 * 0.72 * 29.0 / 1620.0, rel=1e-14)


def test_per_vehicle_arrays_must_be_uniform():
    p = VehicleParams.stack([PAPER_VEHICLE, PAPER_VEHICLE.replace(actuator_lag_s=0.5)])
    with pytest.raises(ConfigError, match="actuator_lag_s"):
        linearise(p, 20.0)
    linearise(VehicleParams.stack([PAPER_VEHICLE, PAPER_VEHICLE]), 20.0)


def _nonlinear_small_step(rel_step: float, duration_s: float = 120.0):
    """Speed change of the nonlinear plant after a step of ``rel_step * u0`` at 20 m/s."""
    plant = HevPlant(PAPER_VEHICLE, 1, substep_s=0.01)
    plant.reset(20.0)
    u0 = float(plant.u_delayed[0])
    du = rel_step * u0
    dt = 0.5
    n = int(duration_s / dt)
    t = np.arange(n + 1) * dt
    dv = np.zeros(n + 1)
    for k in range(1, n + 1):
        plant.step(u0 + du, 0.0, dt)
        dv[k] = plant.speed_mps[0] - 20.0
    return t, dv, du


def _delayed_linear_step(t: np.ndarray) -> np.ndarray:
    """Unit-step response of `linear_ss` delayed by tau (exact delay), at times ``t``."""
    tau = PAPER_VEHICLE.actuator_delay_s
    t_fine = np.arange(0.0, t[-1] + 0.005, 0.01)
    y = control.step_response(linear_ss(PAPER_VEHICLE, 20.0), t_fine).outputs
    return np.interp(t - tau, t_fine, y, left=0.0)


def test_linear_model_matches_nonlinear_plant_for_small_step():
    t, dv, du = _nonlinear_small_step(0.005)
    lin_exact = du * _delayed_linear_step(t)
    # High-order Padé transfer function.
    lin_pade = du * control.step_response(linearise(PAPER_VEHICLE, 20.0, pade_order=8), t).outputs
    scale = np.max(np.abs(dv))
    assert scale > 0.05  # a real change: ~0.07 m/s after 120 s (time constant 52 s)
    # The neglected quadratic drag term is ~ dv / (2 v0) ~ 0.1-0.2 % of dv.
    assert np.max(np.abs(dv - lin_exact)) < 2e-3 * scale
    assert np.max(np.abs(dv - lin_pade)) < 2e-3 * scale
    # The residual shrinks with the step (quadratic term): a 5 % step is ~10x worse.
    t, dv_big, du_big = _nonlinear_small_step(0.05)
    lin_big = du_big * _delayed_linear_step(t)
    ratio = (np.max(np.abs(dv_big - lin_big)) / du_big) / (np.max(np.abs(dv - lin_exact)) / du)
    assert ratio == pytest.approx(10.0, rel=0.15)

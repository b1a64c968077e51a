"""Frequency-domain string stability (analysis.string_freq): no SUMO."""

from __future__ import annotations

import numpy as np
import pytest

from acc_ctrl.controller import Observation
from acc_ctrl.params import PAPER_VEHICLE
from acc_ctrl.pid import PidController, PidParams
from acc_ctrl.smc import SmcController, SmcParams
from analysis.string_freq import (
    SCENARIO_PID,
    gamma_frequency_response,
    gamma_interconnect,
    gamma_peak,
    min_stable_time_gap,
    min_stable_time_gap_sumo,
    smc_linear_gains,
    sumo_acc_gamma,
)

W = np.logspace(-2, 1, 300)


@pytest.mark.parametrize("controller", ["pid", "smc"])
@pytest.mark.parametrize("h", [0.6, 1.5, 3.0])
def test_direct_evaluation_matches_control_interconnect(controller: str, h: float) -> None:
    """|Gamma| from the closed form equals python-control's block diagram (Pade 8) within 1 %."""
    direct = np.abs(gamma_frequency_response(controller, W, time_gap_s=h))
    blocks = np.abs(gamma_interconnect(controller, time_gap_s=h, pade_order=8)(W))
    np.testing.assert_allclose(direct, blocks, rtol=1e-2)
    # and in fact to rounding: the Pade approximant is all-pass, its phase error is tiny here
    assert np.max(np.abs(direct / blocks - 1.0)) < 1e-6


def test_interconnect_with_v2v_and_error_derivative() -> None:
    pid = PidParams(kp=2.14, ki=0.08, kd=1.81, derivative_filter_s=0.1, derivative_on="error")
    kw = dict(time_gap_s=1.0, v2v_accel_gain_s=0.8, v2v_latency_s=0.2)
    for ctl in (pid, SmcParams()):
        direct = np.abs(gamma_frequency_response(ctl, W, **kw))
        blocks = np.abs(gamma_interconnect(ctl, pade_order=8, **kw)(W))
        np.testing.assert_allclose(direct, blocks, rtol=1e-2)


def test_smc_linear_gains_are_the_jacobian_of_the_law() -> None:
    """K_v, K_F, K_r, K_a equal finite differences of SmcController.step at v0."""
    v0 = 25.0
    veh = PAPER_VEHICLE
    ctl = SmcController(SmcParams(), veh)
    f0 = float(ctl.resistance_n(np.array([v0]), np.array([0.0]))[0])

    def u_of(v: float, f: float, vr: float, ar: float) -> float:
        obs = Observation(
            speed_mps=np.array([v]), desired_speed_mps=np.array([vr]),
            desired_accel_mps2=np.array([ar]), desired_jerk_mps3=np.array([0.0]),
            traction_force_n=np.array([f]), accel_mps2=np.array([0.0]),
            grade_rad=np.array([0.0]),
        )
        u, _ = ctl.step(obs, ctl.reset(1), 0.1)
        return float(u[0])

    base = (v0, f0, v0, 0.0)
    steps = (1e-4, 1e-2, 1e-4, 1e-5)
    num = []
    for i, d in enumerate(steps):
        hi = list(base)
        lo = list(base)
        hi[i] += d
        lo[i] -= d
        num.append((u_of(*hi) - u_of(*lo)) / (2 * d))
    np.testing.assert_allclose(num, smc_linear_gains(SmcParams(), veh, v0), rtol=1e-6, atol=1e-12)


def test_sampled_pid_matches_the_discrete_controller() -> None:
    """The sampled PID's K_r, K_v reproduce PidController driven by a sampled sinusoid."""
    dt, f_hz = 0.1, 0.2
    w = 2 * np.pi * f_hz
    n = 3000
    t = np.arange(n) * dt
    vr = np.sin(w * t)
    ctl = PidController(SCENARIO_PID)
    state = ctl.reset(1)
    u = np.empty(n)
    for k in range(n):
        obs = Observation(speed_mps=np.zeros(1), desired_speed_mps=np.array([vr[k]]),
                          desired_accel_mps2=np.zeros(1), desired_jerk_mps3=np.zeros(1),
                          traction_force_n=np.zeros(1), accel_mps2=np.zeros(1),
                          grade_rad=np.zeros(1))
        uk, state = ctl.step(obs, state, dt)
        u[k] = uk[0]
    # expected: K_r(z) = Kp + Ki dt / (z - 1) (derivative on the measurement: v = 0)
    z = np.exp(1j * w * dt)
    k_r = SCENARIO_PID.kp + SCENARIO_PID.ki * dt / (z - 1.0)
    sel = t > 100.0
    # the integral's DC offset from the start is a constant: fit it away
    basis = np.column_stack([np.sin(w * t[sel]), np.cos(w * t[sel]), np.ones(sel.sum())])
    (a, b, _c), *_ = np.linalg.lstsq(basis, u[sel], rcond=None)
    measured = a + 1j * b  # u = Im(K e^{jwt}) = Re K sin + Im K cos
    assert abs(measured - k_r) < 1e-6


def test_gamma_is_one_at_low_frequency_and_rolls_off() -> None:
    for c in ("pid", "smc"):
        g = np.abs(gamma_frequency_response(c, np.array([1e-4, 50.0]), time_gap_s=1.5))
        assert abs(g[0] - 1.0) < 1e-4
        assert g[1] < 0.05


def test_large_gap_stable_small_gap_unstable() -> None:
    for c in ("pid", "smc"):
        for dt in (None, 0.1):
            assert gamma_peak(c, time_gap_s=3.0, sample_time_s=dt)[0] <= 1.0 + 1e-9
            assert gamma_peak(c, time_gap_s=0.5, sample_time_s=dt)[0] > 1.05


@pytest.mark.parametrize("controller", ["pid", "smc"])
def test_min_stable_time_gap_is_the_boundary(controller: str) -> None:
    h = min_stable_time_gap(controller, sample_time_s=0.1)
    assert 0.5 < h < 3.0
    assert gamma_peak(controller, time_gap_s=h, sample_time_s=0.1)[0] <= 1.0 + 1e-9
    assert gamma_peak(controller, time_gap_s=h - 2e-3, sample_time_s=0.1)[0] > 1.0 + 1e-9


def test_sumo_acc_continuous_limit_has_the_closed_form_boundary() -> None:
    """s^2 + (kv + ks h) s + ks with numerator kv s + ks: stable iff 2 kv h + ks h^2 >= 2."""
    regimes = {"gap_closing": (0.04, 0.8), "collision_avoidance": (0.8, 0.23)}
    for regime, (ks, kv) in regimes.items():
        exact = (-2 * kv + np.sqrt(4 * kv * kv + 8 * ks)) / (2 * ks)
        found = min_stable_time_gap_sumo("sumo-acc", regime, sample_time_s=1e-3, h_tol_s=1e-4)
        assert found == pytest.approx(exact, abs=0.01)
        g = np.abs(sumo_acc_gamma(W, time_gap_s=exact * 1.05, regime=regime, sample_time_s=None))
        assert g.max() <= 1.0 + 1e-9

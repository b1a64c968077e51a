"""Frequency-domain string stability (analysis.string_freq): no SUMO.

Two independent references:

* continuous time: `gamma_interconnect`, python-control's block diagram of the loop with
  Pade delays;
* sampled time (``sample_time_s = dt``, what the co-simulation measures):
  `_sampled_loop_reference` below, a python-control block diagram of discrete systems
  built here from the loop of the module docstring (ZOH plant by ``control.c2d``,
  ``z^-n`` delays, Euler gap integrator, backward differences, forward-Euler integral,
  backward-Euler filtered derivative) with the SMC's gains taken from finite
  differences of `SmcController.step` itself.  `gamma_interconnect` has no sampled
  form, so before this reference the sampled Gamma was only checked against itself
  (the boundary tests use the module's own `gamma_peak`) and through the PID's K_r:
  the gap integrator one sample late (``dt/(z-1)`` for ``dt z/(z-1)``) moved the PID's
  minimum stable gap from 1.611 s to 1.635 s and every test still passed.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from acc_ctrl.controller import Observation
from acc_ctrl.params import PAPER_VEHICLE, VehicleParams
from acc_ctrl.pid import PidController, PidParams
from acc_ctrl.radar import RadarParams, tracker_gains
from acc_ctrl.smc import SmcController, SmcParams
from analysis.string_freq import (
    DEFAULT_OMEGA_RAD_S,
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
    """Complex Gamma against the Pade-8 block diagram; measured agreement 2e-13."""
    pid = PidParams(kp=2.14, ki=0.08, kd=1.81, derivative_filter_s=0.1, derivative_on="error")
    kw = dict(time_gap_s=1.0, v2v_accel_gain_s=0.8, v2v_latency_s=0.2)
    for ctl in (pid, SmcParams()):
        direct = gamma_frequency_response(ctl, W, **kw)
        blocks = gamma_interconnect(ctl, pade_order=8, **kw)(W)
        np.testing.assert_allclose(direct, blocks, rtol=1e-9)


def _smc_u(ctl: SmcController, v: float, f: float, vr: float, ar: float) -> float:
    """One step of the real SMC law on a level road, zero jerk feed-forward."""
    obs = Observation(
        speed_mps=np.array([v]), desired_speed_mps=np.array([vr]),
        desired_accel_mps2=np.array([ar]), desired_jerk_mps3=np.array([0.0]),
        traction_force_n=np.array([f]), accel_mps2=np.array([0.0]),
        grade_rad=np.array([0.0]),
    )
    u, _ = ctl.step(obs, ctl.reset(1), 0.1)
    return float(u[0])


def _smc_jacobian(smc: SmcParams, vehicle: VehicleParams, v0: float) -> list[float]:
    """du/dv, du/dF, du/dv_r, du/da_r of `SmcController.step` at the equilibrium at v0
    (central differences; the law is a cubic in v, so they are exact to ~1e-10)."""
    ctl = SmcController(smc, vehicle)
    f0 = float(ctl.resistance_n(np.array([v0]), np.array([0.0]))[0])
    base = (v0, f0, v0, 0.0)
    steps = (1e-4, 1e-2, 1e-4, 1e-5)
    num = []
    for i, d in enumerate(steps):
        hi = list(base)
        lo = list(base)
        hi[i] += d
        lo[i] -= d
        num.append((_smc_u(ctl, *hi) - _smc_u(ctl, *lo)) / (2 * d))
    return num


def test_smc_linear_gains_are_the_jacobian_of_the_law() -> None:
    """K_v, K_F, K_r, K_a equal finite differences of SmcController.step at v0."""
    for smc in (SmcParams(), SmcParams(k1_per_s=0.8, k2_per_s=2.0, eta_n_per_s=100.0)):
        np.testing.assert_allclose(_smc_jacobian(smc, PAPER_VEHICLE, 25.0),
                                   smc_linear_gains(smc, PAPER_VEHICLE, 25.0),
                                   rtol=1e-6, atol=1e-12)


# ------------------------------------------------------------- sampled form, reference
def _sampled_loop_reference(
    ctl: PidParams | SmcParams, *, time_gap_s: float, dt: float, gap_gain_per_s: float = 0.25,
    v2v_accel_gain_s: float = 0.0, v2v_latency_s: float = 0.0,
    vehicle: VehicleParams = PAPER_VEHICLE, v0_mps: float = 25.0,
    sensor: RadarParams | None = None,
) -> control.StateSpace:
    """The sampled follower loop, v_p -> v, as python-control discrete blocks (timebase dt).

    Built from the co-simulation's description, not from the module's formulas:
    the linearised plant ``M dv = F - 2 c_d |v0 + v_w| v``, ``T dF = C1 u - F`` discretised
    by ``control.c2d(..., "zoh")``; the actuator delay and the V2V latency as ``z^-n``;
    SUMO's Euler position update ``x_{k+1} = x_k + dt v_{k+1}``, so the gap is
    ``dt z/(z-1)`` of ``v_p - v``; accelerations by backward differences
    ``(1 - z^-1)/dt``; the ACC law ``v_r = v_p + k_g (g - h v) + k_a a_l``,
    ``a_r = a_l + k_g (v_p - v - h a)``; PID ``Kp + Ki dt/(z-1)`` and
    ``Kd (1 - z^-1)/(Tf + dt - Tf z^-1)`` on ``-v`` or on the error; SMC as the
    Jacobian of `SmcController.step` in (v, F, v_r, a_r).  With a radar
    (`acc_ctrl.radar`): its report is the moving average of the last N samples delayed
    by L, on the gap and on the range-rate ``v_p - v``; the leader speed is ``v`` plus
    the reported range-rate, and (without V2V) the leader acceleration is that speed
    through ``(1 - z^-1)/(T_a + dt - T_a z^-1)``.
    """
    m = float(vehicle.equivalent_mass_kg)
    c1 = float(vehicle.actuator_gain_n)
    lag = float(vehicle.actuator_lag_s)
    b = 2.0 * float(vehicle.drag_coeff_ns2pm2) * abs(v0_mps + float(vehicle.headwind_mps))
    h, kg, ka = time_gap_s, gap_gain_per_s, v2v_accel_gain_s
    n_tau = round(float(vehicle.actuator_delay_s) / dt)
    n_lat = round(v2v_latency_s / dt)
    assert abs(n_tau * dt - float(vehicle.actuator_delay_s)) < 1e-12
    assert abs(n_lat * dt - v2v_latency_s) < 1e-12

    def blk(sys: object, inp: str, out: str, name: str) -> control.StateSpace:
        return control.ss(sys, inputs=[inp], outputs=[out], name=name)

    def gain(row: list[float], inputs: list[str], out: str, name: str) -> control.StateSpace:
        return control.ss([], [], [], [row], inputs=inputs, outputs=[out], name=name, dt=dt)

    def z_minus(n: int) -> control.TransferFunction:
        return control.tf([1.0], [1.0] + [0.0] * n, dt)

    plant = control.c2d(
        control.ss([[-b / m, 1.0 / m], [0.0, -1.0 / lag]], [[0.0], [c1 / lag]], np.eye(2),
                   np.zeros((2, 1))), dt, method="zoh")
    backward_diff = control.tf([1.0, -1.0], [dt, 0.0], dt)
    blocks = [
        control.ss(plant, inputs=["u_late"], outputs=["v", "F"], name="plant"),
        blk(z_minus(n_tau), "u", "u_late", "actuator_delay"),
        control.summing_junction(["v_p", "-v"], "dv", name="rel"),
        blk(control.tf([dt, 0.0], [1.0, -1.0], dt), "dv", "g", "gap"),
        blk(backward_diff, "v", "a", "accel"),
        blk(backward_diff, "v_p", "a_p", "accel_pred"),
        gain([1.0, kg, -kg * h, ka], ["v_hat", "g_hat", "v", "a_l"], "v_r", "vref"),
        gain([1.0, kg, -kg, -kg * h], ["a_l", "v_hat", "v", "a"], "a_r", "aref"),
    ]
    radar_accel = sensor is not None and ka == 0.0
    if sensor is None:
        blocks += [gain([1.0], ["g"], "g_hat", "gap_report"),
                   gain([1.0], ["v_p"], "v_hat", "speed_report")]
    else:
        n_upd = round(sensor.update_period_s / dt)
        n_rep = round(sensor.latency_s / dt)
        # FIR: (1/N) sum_{i<N} z^-(L+i), as a transfer function in z
        num = [0.0] * n_rep + [1.0 / n_upd] * n_upd  # descending powers of z
        report = control.tf(num, [1.0] + [0.0] * (n_rep + n_upd - 1), dt)
        t_a = float(sensor.accel_filter_s)
        if sensor.estimator == "tracker":
            # The tracker in the ego's odometer frame (SUMO's Euler position of its own
            # speed): it measures r + d_e and (v_p - v) + v, both reported; its state
            # x = A x[-1] + K y is ss(A, K, A, K); the ACC reads x_r - d_e(report),
            # x_v and x_a.
            assert n_upd == 1, "the reference's tracker runs at every step"
            g = tracker_gains(sensor, dt)
            blocks += [
                blk(control.tf([dt, 0.0], [1.0, -1.0], dt), "v", "d_e", "odometer"),
                control.summing_junction(["g", "d_e"], "p_m", name="position_meas"),
                control.summing_junction(["dv", "v"], "vp_m", name="speed_meas"),
                blk(report, "p_m", "y_p", "position_report"),
                blk(report, "vp_m", "y_v", "speed_report_raw"),
                blk(report, "d_e", "d_rep", "odometer_report"),
                control.ss(g.closed, g.gain, g.closed, g.gain, dt, inputs=["y_p", "y_v"],
                           outputs=["x_r", "x_v", "x_a"], name="tracker"),
                control.summing_junction(["x_r", "-d_rep"], "g_hat", name="gap_estimate"),
                gain([1.0], ["x_v"], "v_hat", "speed_estimate"),
            ]
            if radar_accel:
                blocks.append(gain([1.0], ["x_a"], "a_l", "accel_estimate"))
        else:
            blocks += [blk(report, "g", "g_hat", "gap_report"),
                       blk(report, "dv", "rr", "rate_report"),
                       control.summing_junction(["v", "rr"], "v_hat", name="speed_report")]
            if radar_accel:
                blocks.append(blk(control.tf([1.0, -1.0], [t_a + dt, -t_a], dt), "v_hat",
                                  "a_l", "accel_filter"))
    if not radar_accel:
        blocks.append(blk(z_minus(n_lat), "a_p", "a_l", "v2v"))
    ignore = ["F"]
    if sensor is not None and sensor.estimator == "tracker" and not radar_accel:
        ignore.append("x_a")
    if isinstance(ctl, SmcParams):
        blocks.append(gain(_smc_jacobian(ctl, vehicle, v0_mps), ["v", "F", "v_r", "a_r"], "u",
                           "smc"))
        ignore = [x for x in ignore if x != "F"]
    else:
        kp, ki, kd, tf_s = (float(x) for x in (ctl.kp, ctl.ki, ctl.kd, ctl.derivative_filter_s))
        pi = control.tf([kp, ki * dt - kp], [1.0, -1.0], dt)
        deriv = control.tf([kd, -kd], [tf_s + dt, -tf_s], dt)
        blocks += [control.summing_junction(["v_r", "-v"], "e", name="err"),
                   blk(pi, "e", "u_pi", "pi"),
                   control.summing_junction(["u_pi", "u_d"], "u", name="pid")]
        if ctl.derivative_on == "error":
            blocks.append(blk(deriv, "e", "u_d", "d"))
        else:
            blocks += [gain([-1.0], ["v"], "nv", "neg"), blk(deriv, "nv", "u_d", "d")]
        ignore += ["a_r"]
    sys = control.interconnect(blocks, inputs=["v_p"], outputs=["v"], ignore_outputs=ignore)
    assert sys.dt == dt
    return sys


def _reference_gamma(sys: control.StateSpace, w: np.ndarray) -> np.ndarray:
    return np.asarray(control.frequency_response(sys, w).complex).ravel()


PID_ON_ERROR = PidParams(kp=2.14, ki=0.08, kd=1.81, derivative_filter_s=0.1,
                         derivative_on="error")
SMC_BOUNDARY = SmcParams(k1_per_s=0.8, k2_per_s=2.0, eta_n_per_s=100.0)


RADARS = {"lrr3": RadarParams(), "slow": RadarParams(update_period_s=0.3, latency_s=0.2,
                                                   accel_filter_s=0.5),
          "tracker": RadarParams(estimator="tracker"),
          "tracker-fast": RadarParams(estimator="tracker", latency_s=0.2,
                                      tracker_jerk_psd_m2ps5=5.0, range_noise_m=0.3)}


@pytest.mark.parametrize("dt", [0.1])
@pytest.mark.parametrize("ka", [0.0, 0.8], ids=["radar", "radar+v2v"])
@pytest.mark.parametrize("radar", list(RADARS))
@pytest.mark.parametrize("ctl", [SCENARIO_PID, PID_ON_ERROR, SmcParams()],
                         ids=["pid-measurement", "pid-error", "smc"])
def test_sampled_gamma_with_radar_matches_discrete_block_diagram(
    ctl: PidParams | SmcParams, radar: str, ka: float, dt: float
) -> None:
    """With the radar's report (latency, cycle) and acceleration filter in the loop.

    Measured agreement ~1e-12; tolerance 1e-9.  (The cycle's hold is a moving average
    here and in the module: both are its component at the input frequency.)
    """
    w = np.logspace(-3.0, np.log10(0.99 * np.pi / dt), 300)
    sensor = RADARS[radar]
    for h in (0.8, 2.0):
        got = gamma_frequency_response(ctl, w, time_gap_s=h, v2v_accel_gain_s=ka,
                                       v2v_latency_s=0.1 if ka else 0.0, sample_time_s=dt,
                                       sensor=sensor)
        ref = _reference_gamma(_sampled_loop_reference(
            ctl, time_gap_s=h, dt=dt, v2v_accel_gain_s=ka, v2v_latency_s=0.1 if ka else 0.0,
            sensor=sensor), w)
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=0.0, err_msg=f"h = {h}")


def test_radar_moves_the_boundary_as_measured() -> None:
    """The default radar (0.1 s latency and cycle, T_a = 0.8 s) at dt = 0.1 s: the PID
    (which does not read the leader's acceleration) loses only to the latency, 1.611 ->
    1.667 s; the SMC, whose law feeds the leader's acceleration forward, 1.468 ->
    2.210 s.  A radar without latency leaves the PID's boundary where it was."""
    r = RadarParams()
    assert min_stable_time_gap("pid", sample_time_s=0.1, sensor=r) == pytest.approx(1.667,
                                                                                    abs=2e-3)
    assert min_stable_time_gap("smc", sample_time_s=0.1, sensor=r) == pytest.approx(2.210,
                                                                                    abs=2e-3)
    no_latency = RadarParams(latency_s=0.0)
    np.testing.assert_allclose(
        gamma_frequency_response("pid", W, time_gap_s=1.5, sample_time_s=0.1, sensor=no_latency),
        gamma_frequency_response("pid", W, time_gap_s=1.5, sample_time_s=0.1), rtol=1e-12)


def test_tracker_boundaries_as_measured() -> None:
    """The object tracker (q = 0.3 m^2/s^5) behind the LRR3 at dt = 0.1 s: the PID 1.723
    s (1.667 with the derivative filter: its gap and leader speed now lag by the
    tracker's filter), the SMC 2.192 s (2.210).  A fast tracker (q = 30) brings the SMC
    to 1.400 s, below even the ideal sensor's 1.468 s (whose acceleration is SUMO's
    backward difference, half a step late)."""
    trk = RadarParams(estimator="tracker")
    fast = RadarParams(estimator="tracker", tracker_jerk_psd_m2ps5=30.0)
    # the boundary brackets (min_stable_time_gap gives 1.7226, 2.1916, 1.4004): the peak
    # is above 1 just below it and at most 1 just above (two peaks, not a bisection)
    for ctl, sensor, h_min in (("pid", trk, 1.723), ("smc", trk, 2.192), ("smc", fast, 1.400)):
        below = gamma_peak(ctl, time_gap_s=h_min - 3e-3, sample_time_s=0.1, sensor=sensor)[0]
        above = gamma_peak(ctl, time_gap_s=h_min + 3e-3, sample_time_s=0.1, sensor=sensor)[0]
        assert below > 1.0 + 1e-9 and above <= 1.0 + 1e-9, (ctl, h_min, below, above)


@pytest.mark.parametrize("dt", [0.1, 0.05])
@pytest.mark.parametrize(("ka", "latency"), [(0.0, 0.0), (0.8, 0.0), (0.8, 0.2)],
                         ids=["radar", "v2v", "v2v-latency"])
@pytest.mark.parametrize("ctl", [SCENARIO_PID, PID_ON_ERROR, SmcParams(), SMC_BOUNDARY],
                         ids=["pid-measurement", "pid-error", "smc", "smc-eta"])
def test_sampled_gamma_matches_discrete_block_diagram(
    ctl: PidParams | SmcParams, ka: float, latency: float, dt: float
) -> None:
    """Complex sampled Gamma equals the python-control discrete block diagram up to Nyquist.

    Measured agreement: 1e-12 (PID), 3e-12 (SMC, its gains by finite differences);
    tolerance 1e-9.  The gap integrator one sample late changes Gamma by 2e-3 (SMC at
    dt = 0.05 s) to 4e-2 (PID).
    """
    w = np.logspace(-3.0, np.log10(0.99 * np.pi / dt), 400)
    for h in (0.6, 1.6, 3.0):
        got = gamma_frequency_response(ctl, w, time_gap_s=h, v2v_accel_gain_s=ka,
                                       v2v_latency_s=latency, sample_time_s=dt)
        ref = _reference_gamma(_sampled_loop_reference(
            ctl, time_gap_s=h, dt=dt, v2v_accel_gain_s=ka, v2v_latency_s=latency), w)
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=0.0, err_msg=f"h = {h}")


@pytest.mark.parametrize("controller", ["pid", "smc"])
def test_sampled_min_stable_time_gap_is_the_reference_boundary(controller: str) -> None:
    """min_stable_time_gap at dt = 0.1 s is where the reference's |Gamma| peak crosses 1.

    The reference peak on the module's default grid (capped below Nyquist) is <= 1 at the
    returned h and > 1 two bisection widths (2e-3 s) below it.  Measured: PID h = 1.6114
    s, reference peak 1 - 5e-6 there (at the grid's lowest frequency) and 1 + 2.3e-4 at
    h - 2e-3; SMC h = 1.4678 s, 1 - 7e-6 and 1 + 3.0e-4.  With the gap integrator one
    sample late the PID's h moves to 1.635 s, and the reference is stable 2e-3 below it.
    """
    dt = 0.1
    ctl = SCENARIO_PID if controller == "pid" else SmcParams()
    h = min_stable_time_gap(controller, sample_time_s=dt)
    w = DEFAULT_OMEGA_RAD_S[DEFAULT_OMEGA_RAD_S < 0.999 * np.pi / dt]

    def ref_peak(h_s: float) -> float:
        return float(np.abs(_reference_gamma(_sampled_loop_reference(
            ctl, time_gap_s=h_s, dt=dt), w)).max())

    assert ref_peak(h) <= 1.0 + 1e-9
    assert ref_peak(h - 2e-3) > 1.0 + 1e-9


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

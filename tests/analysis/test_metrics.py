"""Step and traffic metrics against python-control's step_info and analytic results."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acc_ctrl.errors import ConfigError
from analysis.metrics import (
    detect_steps,
    max_abs_jerk_mps3,
    min_gap_m,
    profile_step_metrics,
    rms,
    step_metrics,
    time_to_collision_s,
)

# Same samples, same rules: agreement is to rounding (rtol 1e-9).
RTOL = 1e-9

SYSTEMS = {
    "2nd_order_underdamped": control.tf([1.0], [1.0, 0.6, 1.0]),
    # (2s+1)/(s^3+2.2s^2+2.6s+1): zero at -0.5, poles in the left half plane
    "3rd_order_with_zero": control.tf([2.0, 1.0], [1.0, 2.2, 2.6, 1.0]),
    "downward_step": control.tf([-3.0], [1.0, 1.0, 2.0]),  # dc gain -1.5
    "paper_pid_loop": control.feedback(
        control.tf([1.81, 2.14, 0.08], [1.0, 0.0])
        * control.tf([-74.3, 743.0], [150.0, 1653.0, 1532.0, 28.8]),
        1,
    ),
}


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_step_metrics_match_control_step_info(name: str) -> None:
    sys = SYSTEMS[name]
    t = np.linspace(0.0, 200.0 if name == "paper_pid_loop" else 40.0, 20001)
    resp = control.step_response(sys, t)
    y = np.asarray(resp.outputs).ravel()
    info = control.step_info(sys, T=t)
    y_final = float(np.real(sys.dcgain()))
    m = step_metrics(t, y, 0.0, y_final)
    assert m.overshoot_pct == pytest.approx(info["Overshoot"], rel=RTOL, abs=1e-12)
    assert m.undershoot_pct == pytest.approx(info["Undershoot"], rel=RTOL, abs=1e-12)
    assert m.rise_time_s == pytest.approx(info["RiseTime"], rel=RTOL)
    assert m.settling_time_s == pytest.approx(info["SettlingTime"], rel=RTOL)
    assert abs(m.peak) == pytest.approx(info["Peak"], rel=RTOL)
    assert m.peak_time_s == pytest.approx(info["PeakTime"], rel=RTOL)


def test_nonzero_initial_value_is_shift_invariant() -> None:
    sys = SYSTEMS["2nd_order_underdamped"]
    t = np.linspace(0.0, 40.0, 4001)
    y = np.asarray(control.step_response(sys, t).outputs).ravel()
    base = step_metrics(t, y, 0.0, 1.0)
    # speed step 20 -> 22 m/s with the same shape: same percentages and times
    shifted = step_metrics(t, 20.0 + 2.0 * y, 20.0, 22.0)
    assert shifted.overshoot_pct == pytest.approx(base.overshoot_pct, rel=1e-12)
    assert shifted.settling_time_s == pytest.approx(base.settling_time_s)
    assert shifted.rise_time_s == pytest.approx(base.rise_time_s)
    assert shifted.peak == pytest.approx(20.0 + 2.0 * base.peak)
    assert shifted.iae == pytest.approx(2.0 * base.iae, rel=1e-12)
    # and downward 22 -> 20
    down = step_metrics(t, 22.0 - 2.0 * y, 22.0, 20.0)
    assert down.overshoot_pct == pytest.approx(base.overshoot_pct, rel=1e-12)
    assert down.peak < 20.0


def test_underdamped_overshoot_equals_analytic() -> None:
    zeta = 0.3
    t = np.linspace(0.0, 40.0, 40001)
    y = np.asarray(control.step_response(control.tf([1.0], [1.0, 2 * zeta, 1.0]), t).outputs)
    m = step_metrics(t, y.ravel(), 0.0, 1.0)
    expected = 100.0 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2))
    assert m.overshoot_pct == pytest.approx(expected, abs=1e-3)  # dt = 1 ms
    assert m.peak_time_s == pytest.approx(np.pi / np.sqrt(1 - zeta**2), abs=1e-3)


def test_iae_itae_first_order_analytic() -> None:
    tau = 2.0
    t = np.linspace(0.0, 60.0, 60001)
    y = 1.0 - np.exp(-t / tau)
    m = step_metrics(t, y, 0.0, 1.0)
    assert m.iae == pytest.approx(tau, rel=1e-5)  # integral of e^{-t/tau}
    assert m.itae == pytest.approx(tau**2, rel=1e-5)  # integral of t e^{-t/tau}
    assert m.overshoot_pct == 0.0 and m.undershoot_pct == 0.0
    assert m.rise_time_s == pytest.approx(tau * np.log(9.0), abs=2e-3)
    assert m.settling_time_s == pytest.approx(tau * np.log(50.0), abs=2e-3)


def test_not_settled_and_not_risen_give_nan() -> None:
    t = np.linspace(0.0, 1.0, 11)
    m = step_metrics(t, 0.5 * t, 0.0, 1.0)
    assert np.isnan(m.rise_time_s) and np.isnan(m.settling_time_s)


def test_step_metrics_rejects_bad_input() -> None:
    t = np.linspace(0.0, 1.0, 11)
    with pytest.raises(ConfigError, match="y_final"):
        step_metrics(t, t, 1.0, 1.0)
    with pytest.raises(ConfigError, match="time_s"):
        step_metrics(t[::-1], t, 0.0, 1.0)
    with pytest.raises(ConfigError, match="time_s"):
        step_metrics(t[:5], t, 0.0, 1.0)


def _profile_response(zeta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(0.0, 180.0, 0.01)
    ref = np.where(t < 60.0, 25.0, np.where(t < 120.0, 22.0, 30.0))
    ref[t < 1.0] = 20.0  # initial steady value, then step to 25 at t = 1 s
    sys = control.tf([1.0], [1.0, 2 * zeta, 1.0])
    y = np.asarray(control.forced_response(sys, t, ref - 20.0).outputs).ravel() + 20.0
    return t, ref, y


def test_profile_step_metrics_detects_steps_with_known_overshoot() -> None:
    zeta = 0.5
    t, ref, y = _profile_response(zeta)
    df = profile_step_metrics(t, y, t, ref)
    assert list(df["v_from"]) == [20.0, 25.0, 22.0]
    assert list(df["v_to"]) == [25.0, 22.0, 30.0]
    assert df["t_start_s"].to_numpy() == pytest.approx([0.99, 59.99, 119.99], abs=1e-9)
    # A linear system's overshoot in percent of the step does not depend on step size.
    expected = 100.0 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2))  # 16.30 %
    assert df["overshoot_pct"].to_numpy() == pytest.approx([expected] * 3, abs=0.05)
    assert (df["settling_time_s"] < 15.0).all()


def test_profile_step_metrics_with_explicit_steps_and_ramp() -> None:
    t = np.arange(0.0, 100.0, 0.05)
    ref = np.clip(20.0 + (t - 10.0) * 0.5, 20.0, 30.0)  # ramp 10 s -> 30 s
    steps = detect_steps(t, ref)
    assert len(steps) == 1
    assert steps[0][1:] == (20.0, 30.0)
    assert steps[0][0] == pytest.approx(10.0)
    y = ref.copy()  # perfect tracking
    df = profile_step_metrics(t, y, steps=steps)
    assert df.loc[0, "overshoot_pct"] == 0.0
    assert df.loc[0, "rise_time_s"] == pytest.approx(16.0, abs=0.06)  # 10 % -> 90 % of 20 s ramp
    with pytest.raises(ConfigError):
        profile_step_metrics(t, y)


def test_time_to_collision() -> None:
    ttc = time_to_collision_s(
        np.array([20.0, 20.0, 20.0, 0.0]), np.array([25.0, 20.0, 15.0, 25.0]), 20.0
    )
    assert ttc[0] == pytest.approx(4.0)
    assert np.isinf(ttc[1]) and np.isinf(ttc[2])
    assert ttc[3] == 0.0


def test_rms_jerk_gap() -> None:
    t = np.linspace(0.0, 2 * np.pi, 100001)
    assert rms(np.sin(t)) == pytest.approx(1 / np.sqrt(2), rel=1e-4)
    assert rms(np.ones((3, 4)), axis=0) == pytest.approx(np.ones(4))
    assert min_gap_m(np.array([np.nan, 5.0, 3.0])) == 3.0
    assert np.isnan(min_gap_m(np.array([np.nan])))


@settings(max_examples=30, deadline=None)
@given(dt=st.floats(0.001, 0.5), slope=st.floats(-5.0, 5.0))
def test_jerk_of_a_ramp_is_step_length_independent(dt: float, slope: float) -> None:
    t = np.arange(0.0, 10.0, dt)
    if t.size < 2:
        return
    assert max_abs_jerk_mps3(t, slope * t) == pytest.approx(abs(slope), rel=1e-6, abs=1e-9)


def test_jerk_nonuniform_steps() -> None:
    t = np.array([0.0, 0.1, 0.3, 0.35, 1.0])
    a = 2.0 * t
    a[3] += 0.1  # a kink: 0.1 / 0.05 + 2 = 4 m/s^3
    assert max_abs_jerk_mps3(t, a) == pytest.approx(4.0)


def test_run_overshoot_is_step_metrics_overshoot_to_the_bit() -> None:
    # analysis.run_metrics computes the overshoot alone (fast); it must be the number
    # step_metrics gives, bit for bit, over rising and falling steps, NaN samples and
    # windows too short to count.
    from analysis.run_metrics import max_overshoot_pct

    rng = np.random.default_rng(5)
    t = np.arange(4001) * 0.1
    windows = [(10.0, 60.0, 20.0, 25.0), (60.0, 150.0, 25.0, 18.0),
               (150.0, 150.15, 18.0, 30.0), (150.0, 300.0, 18.0, 18.0 + 1e-3),
               (300.0, 400.0, 22.0, 22.0)]
    for trial in range(20):
        v = 20.0 + np.cumsum(rng.normal(scale=0.05, size=t.size))
        if trial % 3 == 0:
            v[rng.integers(0, t.size)] = np.nan
        expected = None
        for t0, t1, v0, v1 in windows:
            m = (t >= t0) & (t < t1)
            if m.sum() < 3 or abs(v1 - v0) < 1e-6:
                continue
            ov = step_metrics(t[m], v[m], v0, v1).overshoot_pct
            expected = ov if expected is None else max(expected, ov)
        got = max_overshoot_pct(t, v, windows)
        assert (got == expected) or (np.isnan(got) and np.isnan(expected)), (got, expected)
    assert max_overshoot_pct(t, t * 0.0 + 20.0, []) is None

"""Spacing policy and ACC law: gap, mode switches, analytic derivative of v_ref."""

from __future__ import annotations

import numpy as np
import pytest

from acc_ctrl.errors import ConfigError
from acc_ctrl.spacing import AccParams, DemandShaper, IsoEnvelope, SpacingPolicy, acc_reference

POLICY = SpacingPolicy(standstill_gap_m=2.0, time_gap_s=1.5)
ACC = AccParams(set_speed_mps=30.0, radar_range_m=120.0, gap_gain_per_s=0.25)


def test_desired_gap():
    np.testing.assert_allclose(POLICY.desired_gap_m(np.array([0.0, 10.0, 30.0])), [2, 17, 47])


def test_mode_switch_at_radar_range_and_set_speed():
    n = 5
    gap = np.array([40.0, 119.9, 120.1, 80.0, 40.0])
    vl = np.array([20.0, 20.0, 20.0, 35.0, 20.0])
    has = np.array([True, True, True, True, False])
    v = np.full(n, 25.0)
    vref, aref, mode = acc_reference(gap, vl, np.zeros(n), has, v, np.zeros(n), POLICY, ACC)
    # in range, slower leader: gap law v_l + k (gap - d_des)
    assert mode[0] and vref[0] == pytest.approx(20.0 + 0.25 * (40.0 - 39.5))
    # just inside the range: the gap law asks for 40.1 m/s > set speed -> speed mode
    assert not mode[1] and vref[1] == 30.0
    assert not mode[2] and vref[2] == 30.0  # beyond radar range
    assert not mode[3] and vref[3] == 30.0  # fast leader: law above set speed
    assert not mode[4] and vref[4] == 30.0 and aref[4] == 0.0  # no leader
    # just inside range with a slow leader that keeps the law below set speed
    vr, _, m = acc_reference(np.array([119.9]), np.array([5.0]), np.zeros(1), np.array([True]),
                             np.array([25.0]), np.zeros(1), POLICY, ACC)
    assert m[0] and vr[0] == pytest.approx(5.0 + 0.25 * (119.9 - 39.5))
    # clipped at zero when far too close
    vr, ar, m = acc_reference(np.array([3.0]), np.array([0.5]), np.zeros(1), np.array([True]),
                              np.array([10.0]), np.zeros(1), POLICY, ACC)
    assert m[0] and vr[0] == 0.0 and ar[0] == 0.0


@pytest.mark.parametrize("speed_gain, seed", [(1.0, 0), (0.6, 1)])
def test_analytic_derivative_equals_finite_difference(speed_gain, seed):
    """Integrate leader and ego kinematics; d v_ref / dt by central differences."""
    acc = AccParams(set_speed_mps=40.0, radar_range_m=200.0, gap_gain_per_s=0.3,
                    speed_gain=speed_gain, accel_min_mps2=-50.0, accel_max_mps2=50.0)
    rng = np.random.default_rng(seed)
    n = 6
    f_l, f_e = rng.uniform(0.2, 1.0, n), rng.uniform(0.2, 1.0, n)
    t0, h = 1.3, 1e-4

    def kin(t):
        # smooth accelerations; positions/speeds by exact integration
        a_l, a_e = 0.8 * np.sin(f_l * t), 0.6 * np.cos(f_e * t)
        v_l, v_e = 20.0 + 0.8 * (1 - np.cos(f_l * t)) / f_l, 22.0 + 0.6 * np.sin(f_e * t) / f_e
        x_l = 60.0 + 20.0 * t + 0.8 * (t - np.sin(f_l * t) / f_l) / f_l
        x_e = 22.0 * t + 0.6 * (1 - np.cos(f_e * t)) / f_e**2
        return x_l - x_e, v_l, a_l, v_e, a_e

    def ref(t):
        gap, v_l, a_l, v_e, a_e = kin(t)
        return acc_reference(gap, v_l, a_l, np.ones(n, bool), v_e, a_e, POLICY, acc)

    v_plus, _, m1 = ref(t0 + h)
    v_minus, _, m2 = ref(t0 - h)
    _, a_ref, mode = ref(t0)
    assert mode.all() and m1.all() and m2.all()
    np.testing.assert_allclose(a_ref, (v_plus - v_minus) / (2 * h), rtol=1e-6, atol=1e-7)


def test_comfort_limits_clip_desired_accel():
    acc = AccParams(accel_min_mps2=-2.0, accel_max_mps2=1.0)
    _, a, m = acc_reference(np.array([30.0]), np.array([10.0]), np.array([-6.0]),
                            np.array([True]), np.array([15.0]), np.zeros(1), POLICY, acc)
    assert m[0] and a[0] == -2.0


@pytest.mark.parametrize(
    "cls, kwargs, field",
    [
        (SpacingPolicy, dict(time_gap_s=-1.0), "time_gap_s"),
        (SpacingPolicy, dict(standstill_gap_m=float("nan")), "standstill_gap_m"),
        (AccParams, dict(gap_gain_per_s=0.0), "gap_gain_per_s"),
        (AccParams, dict(accel_max_mps2=-1.0), "accel_max_mps2"),
        (AccParams, dict(accel_min_mps2=0.5), "accel_min_mps2"),
    ],
)
def test_bad_parameters(cls, kwargs, field):
    with pytest.raises(ConfigError) as info:
        cls(**kwargs)
    assert info.value.field == field


# ------------------------------------------------------------------ ISO 15622 envelope
def test_shaper_is_the_identity_inside_the_envelope() -> None:
    """A sine demand well inside the limits (0.5 m/s^2, 0.25 m/s^3) passes unchanged:
    the small-signal law (string stability) is not touched."""
    dt = 0.1
    t = np.arange(0.0, 60.0, dt)
    v_raw = 25.0 + np.sin(2 * np.pi * 0.08 * t)[:, None] * np.array([1.0, 0.5])
    a_raw = np.gradient(v_raw, dt, axis=0)
    shaper = DemandShaper(IsoEnvelope(), 0.75, 0.6)
    for k in range(t.size):
        v, a, _ = shaper.shape(v_raw[k], a_raw[k], v_raw[k], dt)
        np.testing.assert_allclose(v, v_raw[k], atol=1e-12)


def test_shaper_limits_a_step_and_lands_without_overshoot() -> None:
    """A +8 m/s step of the demand at 22 m/s and a -15 m/s step at 20 m/s: rate at most
    the fraction of 2.0 m/s^2 and of the speed-dependent deceleration, its change over
    any 1 s at most the fraction of the jerk limit (the standards' 1 s average), and the
    target reached without overshoot (beyond one step of the jerk limit)."""
    dt = 0.1
    env = IsoEnvelope()
    f, fj = 0.75, 0.6
    for v0, v1 in ((22.0, 30.0), (20.0, 5.0)):
        shaper = DemandShaper(env, f, fj)
        shaper.shape(np.array([v0]), np.zeros(1), np.array([v0]), dt)
        v_prev, a_hist = v0, [0.0] * 10
        out = []
        for _ in range(400):
            v, a, j = shaper.shape(np.array([v1]), np.zeros(1), np.array([v_prev]), dt)
            assert a[0] <= f * env.accel_max_mps2 + 1e-12
            assert -a[0] <= f * float(env.decel_limit_mps2(v_prev)) + 1e-12
            assert abs(a[0] - a_hist[-10]) <= fj * float(env.jerk_limit_mps3(v_prev)) + 1e-12
            assert j[0] == pytest.approx((a[0] - a_hist[-1]) / dt)
            v_prev = float(v[0])
            a_hist.append(float(a[0]))
            out.append(v_prev)
        out = np.array(out)
        assert out[-1] == pytest.approx(v1, abs=1e-9)
        tol = fj * float(env.jerk_limit_mps3(v1)) * dt**2
        assert (np.max(out) <= v1 + tol) if v1 > v0 else (np.min(out) >= v1 - tol)
        # and it took as long as the limits say at least
        assert np.argmax(np.abs(out - v1) < 1e-6) * dt >= abs(v1 - v0) / (f * 5.0)


def test_envelope_rejects_bad_limits() -> None:
    with pytest.raises(ConfigError):
        IsoEnvelope(low_speed_mps=25.0)
    with pytest.raises(ConfigError):
        DemandShaper(IsoEnvelope(), 0.0)


def test_shaper_accel_fraction_caps_the_acceleration_side_only() -> None:
    """``accel_fraction`` 0.5 with ``fraction`` 0.75: a +8 m/s step of the demand is
    followed at no more than 0.5 x 2.0 m/s^2 (and reaches it), a -15 m/s step still
    brakes at the full 0.75 x the deceleration limit (reached); left out, the
    acceleration takes ``fraction`` as before."""
    dt = 0.1
    env = IsoEnvelope()

    def extremes(shaper: DemandShaper, v0: float, v1: float) -> tuple[float, float]:
        shaper.shape(np.array([v0]), np.zeros(1), np.array([v0]), dt)
        v_prev, a_all = v0, []
        for _ in range(400):
            v, a, _ = shaper.shape(np.array([v1]), np.zeros(1), np.array([v_prev]), dt)
            v_prev = float(v[0])
            a_all.append(float(a[0]))
        return max(a_all), min(a_all)

    up, _ = extremes(DemandShaper(env, 0.75, 0.6, accel_fraction=0.5), 22.0, 30.0)
    assert up == pytest.approx(0.5 * env.accel_max_mps2)
    _, down = extremes(DemandShaper(env, 0.75, 0.6, accel_fraction=0.5), 30.0, 15.0)
    assert -down == pytest.approx(0.75 * env.decel_high_speed_mps2, rel=1e-3)
    up, _ = extremes(DemandShaper(env, 0.75, 0.6), 22.0, 30.0)
    assert up == pytest.approx(0.75 * env.accel_max_mps2)
    for bad in (0.0, 1.5):
        with pytest.raises(ConfigError) as info:
            DemandShaper(env, 0.75, 0.6, accel_fraction=bad)
        assert info.value.field == "accel_fraction"


def test_shaper_own_accel_limit_per_vehicle() -> None:
    """Each vehicle's own acceleration limit (a calibrated car's ACC) replaces the
    envelope's for that vehicle only: a +8 m/s step is followed at 0.75 x 0.6 m/s^2 by
    the first vehicle and 0.75 x 2.0 m/s^2 by the second; braking is untouched, and a
    limit above the envelope's is refused."""
    dt = 0.1
    env = IsoEnvelope()
    shaper = DemandShaper(env, 0.75, 0.6, accel_max_mps2=np.array([0.6, 2.0]))
    v_prev = np.full(2, 22.0)
    shaper.shape(v_prev, np.zeros(2), v_prev, dt)
    a_all = []
    for _ in range(400):
        v, a, _ = shaper.shape(np.full(2, 30.0), np.zeros(2), v_prev, dt)
        v_prev = v
        a_all.append(a)
    up = np.max(np.array(a_all), axis=0)
    np.testing.assert_allclose(up, [0.75 * 0.6, 0.75 * env.accel_max_mps2])
    with pytest.raises(ConfigError) as info:
        DemandShaper(env, 0.75, 0.6, accel_max_mps2=np.array([1.0, 2.5]))
    assert info.value.field == "accel_max_mps2"


def _noisy_demand(sigma_mps: float, seed: int = 3) -> tuple[np.ndarray, np.ndarray, float]:
    """The law's demand behind a noisy sensor: a slow sine (0.5 m/s^2 at most) plus
    white noise of ``sigma_mps`` on every sample; its rate is the sine's exact one."""
    dt = 0.1
    t = np.arange(0.0, 120.0, dt)
    w = 2 * np.pi * 0.08
    v = 25.0 + np.sin(w * t)[:, None] * np.array([1.0, 0.5])
    a = np.cos(w * t)[:, None] * np.array([1.0, 0.5]) * w
    noise = np.random.default_rng(seed).normal(0.0, sigma_mps, v.shape)
    return v + noise, a, dt


def test_shaper_passes_the_sensor_noise_and_the_laws_rate() -> None:
    """Behind a noisy sensor (0.12 m/s per sample, the radar's range-rate) the law's
    demand inside the limits passes: ``v_cmd = v_raw`` and ``a_cmd = a_raw`` (the law's
    own rate, not the noise differenced) at all but the rare sample whose change falls
    outside the band.  Without the band the noise's 1.7 m/s^2 of sample-to-sample rate
    is shaped nearly everywhere (the lag that made long strings collide)."""
    sigma = 0.12
    v_raw, a_raw, dt = _noisy_demand(sigma)
    band = 3.0 * np.sqrt(2.0) * sigma

    def run(band_mps: float) -> tuple[float, float, float]:
        shaper = DemandShaper(IsoEnvelope(), 0.75, 0.6, accel_fraction=0.6, band_mps=band_mps)
        same, a_same, lag = [], [], []
        for k in range(v_raw.shape[0]):
            v, a, _ = shaper.shape(v_raw[k], a_raw[k], v_raw[k], dt)
            same.append(v == v_raw[k])
            a_same.append(a == a_raw[k])
            lag.append(np.abs(v - v_raw[k]))
        return float(np.mean(same)), float(np.mean(a_same)), float(np.mean(lag))

    passed, a_passed, lag = run(band)
    assert passed > 0.985 and a_passed == pytest.approx(passed)
    assert lag < 0.01  # m/s: the rare shaped sample is taken back at once
    passed0, _, lag0 = run(0.0)
    assert passed0 < 0.15 and lag0 > 0.05


def test_shaper_shapes_a_step_beyond_the_band_and_returns() -> None:
    """A 4 m/s step of a noisy demand (beyond the 0.51 m/s band): shaped at the
    acceleration share, then the law's demand is taken over again, without overshoot
    beyond the band."""
    sigma = 0.12
    v_raw, a_raw, dt = _noisy_demand(sigma, seed=5)
    v_raw = v_raw.copy()
    k0 = 400
    v_raw[k0:] += 4.0
    env = IsoEnvelope()
    shaper = DemandShaper(env, 0.75, 0.6, accel_fraction=0.6, band_mps=3.0 * np.sqrt(2.0) * sigma)
    out, acc, passed = [], [], []
    for k in range(v_raw.shape[0]):
        v, a, _ = shaper.shape(v_raw[k], a_raw[k], v_raw[k], dt)
        out.append(v)
        acc.append(a)
        passed.append(shaper.passed.copy())
    out, acc, passed = np.array(out), np.array(acc), np.array(passed)
    assert not passed[k0].any()
    assert np.max(acc) <= 0.6 * env.accel_max_mps2 + 1e-12
    # it takes at least 4 m/s / 1.2 m/s^2 to catch up, and is back on the law later
    assert np.all(out[k0 + 30] < v_raw[k0 + 30] - 0.3)
    assert passed[k0 + 300:].mean() > 0.98
    assert np.max(out[k0:] - v_raw[k0:]) < 0.6


def test_shaper_rejects_a_negative_band() -> None:
    with pytest.raises(ConfigError) as info:
        DemandShaper(IsoEnvelope(), 0.75, 0.6, band_mps=-0.1)
    assert info.value.field == "band_mps"


def test_the_tube_holds_the_demand_near_a_car_that_lags_it() -> None:
    """A car that does not move (its speed held at 20 m/s) under a demand that steps to
    30 m/s and one that steps to 10 m/s: with the tube (k = 0.5 /s, the SMC's k1) the
    demand stays within (1 - 0.6) x 2.0 / 0.5 = 1.6 m/s above and (1 - 0.75) x 3.5 /
    0.5 = 1.75 m/s below the car's speed at 20 m/s (so the controller's catch-up adds at
    most the margins the shares leave); without it the demand runs off to the target."""
    dt = 0.1
    env = IsoEnvelope()
    for target, bound in ((30.0, 20.0 + 1.6), (10.0, 20.0 - 1.75)):
        tubed = DemandShaper(env, 0.75, 0.6, accel_fraction=0.6, catch_up_gain_per_s=0.5)
        free = DemandShaper(env, 0.75, 0.6, accel_fraction=0.6)
        car = np.array([20.0])
        for shaper in (tubed, free):
            shaper.shape(car, np.zeros(1), car, dt)
        for _ in range(300):
            v, _, _ = tubed.shape(np.array([target]), np.zeros(1), car, dt)
            v_free, _, _ = free.shape(np.array([target]), np.zeros(1), car, dt)
        assert v[0] == pytest.approx(bound, abs=1e-9)
        assert v_free[0] == pytest.approx(target, abs=1e-6)
    with pytest.raises(ConfigError):
        DemandShaper(env, 0.75, 0.6, catch_up_gain_per_s=0.0)

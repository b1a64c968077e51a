"""The radar model (acc_ctrl.radar) against its documented equations, without SUMO.

Independent references: the report is checked sample by sample against the index
formula of the module docstring (delay L, hold N); the acceleration estimate's complex
gain at one frequency (a least-squares sine fit of a long run) against the closed-form
operators ``S`` and ``F`` that `analysis.string_freq` uses; the noise against its
sample statistics (its closed-form standard deviation is derived in the docstring,
checked here by simulation).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from acc_ctrl.errors import ConfigError
from acc_ctrl.radar import (
    Radar,
    RadarParams,
    accel_noise_std_mps2,
    tracker_gains,
    tracker_noise_std,
)

DT = 0.1
QUIET = dict(range_noise_m=0.0, range_rate_noise_mps=0.0)


def _drive(params: RadarParams, gap: np.ndarray, rel: np.ndarray, ego_v: np.ndarray,
           bearing: np.ndarray | None = None, seed: int = 0) -> dict[str, np.ndarray]:
    """Run one radar (n = 1) over the given true signals; its outputs per step."""
    n_steps = gap.size
    radar = Radar(params, 1, DT, np.random.default_rng(seed))
    out = {k: np.empty(n_steps) for k in ("gap", "rr", "vl", "al", "seen")}
    b = np.zeros(n_steps) if bearing is None else bearing
    for k in range(n_steps):
        radar.step(k, gap[k:k + 1], rel[k:k + 1], b[k:k + 1], ego_v[k:k + 1])
        out["gap"][k], out["rr"][k] = radar.gap_m[0], radar.range_rate_mps[0]
        out["vl"][k], out["al"][k] = radar.leader_speed_mps[0], radar.leader_accel_mps2[0]
        out["seen"][k] = radar.seen[0]
    return out


@pytest.mark.parametrize(("n_upd", "n_lat"), [(1, 0), (1, 1), (3, 2), (4, 0)])
def test_report_is_the_held_measurement_latency_steps_late(n_upd: int, n_lat: int) -> None:
    """gap_hat[k] = gap[N floor((k - L) / N)] (k >= L; before: the first report)."""
    k = np.arange(200)
    gap = 30.0 + np.sin(0.37 * k)
    rel = 0.5 * np.cos(0.21 * k)
    p = RadarParams(**QUIET, update_period_s=n_upd * DT, latency_s=n_lat * DT)
    out = _drive(p, gap, rel, np.full(k.size, 20.0))
    src = np.maximum(n_upd * ((k - n_lat) // n_upd), 0)
    np.testing.assert_array_equal(out["gap"], gap[src])
    np.testing.assert_array_equal(out["rr"], rel[src])
    np.testing.assert_allclose(out["vl"], 20.0 + rel[src], rtol=0, atol=1e-12)


def _fit(x: np.ndarray, w: float, t: np.ndarray) -> complex:
    """Complex amplitude c of x = Im(c e^{jwt}) + offset, by least squares."""
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones(t.size)])
    (a, b, _), *_ = np.linalg.lstsq(basis, x, rcond=None)
    return complex(a, b)


@pytest.mark.parametrize(("n_upd", "n_lat", "t_a", "tol"),
                         [(1, 1, 0.8, 1e-9), (1, 0, 0.0, 1e-9), (3, 1, 0.8, 2e-3)])
def test_estimates_have_the_analysis_transfer_functions(
    n_upd: int, n_lat: int, t_a: float, tol: float
) -> None:
    """Ego at rest, leader speed sin(wt): v_l_hat = S v_l, a_l_hat = F S v_l with
    S = z^-L (1 - z^-N)/(N (1 - z^-1)) and F = (1 - z^-1)/(T_a + dt - T_a z^-1).

    N = 1 is linear time-invariant: exact to rounding.  N = 3 is periodic; its
    component at w is the hold's average over phases, which the fit over an
    incommensurate 600 s reproduces to 2e-3.
    """
    w = 2 * np.pi * 0.0813
    t = np.arange(7000 if n_upd > 1 else 2000) * DT
    vl = np.sin(w * t)
    p = RadarParams(**QUIET, update_period_s=n_upd * DT, latency_s=n_lat * DT,
                    accel_filter_s=t_a)
    out = _drive(p, np.full(t.size, 40.0), vl, np.zeros(t.size))
    zi = np.exp(-1j * w * DT)
    s_op = zi**n_lat * (1 - zi**n_upd) / (n_upd * (1 - zi))
    f_op = (1 - zi) / (t_a + DT - t_a * zi)
    sel = t > 100.0
    assert abs(_fit(out["vl"][sel], w, t[sel]) - s_op) < tol
    assert abs(_fit(out["al"][sel], w, t[sel]) - f_op * s_op) < tol


def test_noise_statistics_and_the_closed_form_accel_noise() -> None:
    """Constant truth: the range error has the bias as mean and sigma_r as std; the
    estimate's std equals sigma_rr sqrt(2/(1+c))/(T_a + dt) (4 % on 8000 samples)."""
    p = RadarParams(range_noise_m=0.4, range_rate_noise_mps=0.12, range_bias_m=0.3,
                    range_rate_bias_mps=-0.05, latency_s=0.0)
    n = 8000
    out = _drive(p, np.full(n, 40.0), np.zeros(n), np.full(n, 25.0), seed=3)
    err = out["gap"][100:] - 40.0
    assert err.mean() == pytest.approx(0.3, abs=0.03)
    assert err.std() == pytest.approx(0.4, rel=0.04)
    assert (out["rr"][100:]).mean() == pytest.approx(-0.05, abs=0.005)
    assert out["al"][100:].std() == pytest.approx(accel_noise_std_mps2(p, DT), rel=0.04)
    assert accel_noise_std_mps2(RadarParams(), DT) == pytest.approx(0.137, abs=1e-3)
    again = _drive(p, np.full(n, 40.0), np.zeros(n), np.full(n, 25.0), seed=3)
    np.testing.assert_array_equal(out["gap"], again["gap"])  # seeded: the same draws


def test_a_leader_outside_the_beam_is_lost() -> None:
    """+-15 degrees: at 14.9 degrees seen, at 15.1 not (no gap, no speed, no accel)."""
    n = 40
    bearing = np.where(np.arange(n) < 20, math.radians(14.9), math.radians(15.1))
    out = _drive(RadarParams(**QUIET, latency_s=0.0), np.full(n, 60.0), np.full(n, -1.0),
                 np.full(n, 25.0), bearing=bearing)
    assert out["seen"][:20].all() and not out["seen"][20:].any()
    assert np.isinf(out["gap"][20:]).all()
    assert (out["vl"][20:] == 0.0).all() and (out["al"][20:] == 0.0).all()
    np.testing.assert_allclose(out["vl"][:20], 24.0)


def test_a_new_target_starts_a_new_track() -> None:
    """A cut-in: the range drops 20 m and the range-rate jumps by -3 m/s.  The estimate
    restarts (no -3 / (T_a + dt) spike); a noise-sized range change does not restart it."""
    n = 60
    gap = np.where(np.arange(n) < 30, 40.0, 20.0)
    rel = np.where(np.arange(n) < 30, 0.0, -3.0)
    radar = Radar(RadarParams(**QUIET, latency_s=0.0), 1, DT, np.random.default_rng(0))
    acc = []
    for k in range(n):
        radar.step(k, gap[k:k + 1], rel[k:k + 1], np.zeros(1), np.full(1, 25.0))
        acc.append(radar.leader_accel_mps2[0])
    assert max(abs(a) for a in acc) == 0.0
    assert radar.new_tracks == 2  # the first target and the cut-in
    small = np.where(np.arange(n) < 30, 40.0, 41.0)  # a 1 m step: the same car
    radar = Radar(RadarParams(**QUIET, latency_s=0.0), 1, DT, np.random.default_rng(0))
    for k in range(n):
        radar.step(k, small[k:k + 1], np.zeros(1), np.zeros(1), np.full(1, 25.0))
    assert radar.new_tracks == 1


@pytest.mark.parametrize(("kwargs", "field", "reason"), [
    ({"range_noise_m": -0.1}, "range_noise_m", "must be finite and >= 0"),
    ({"range_rate_noise_mps": math.nan}, "range_rate_noise_mps", "must be finite and >= 0"),
    ({"field_of_view_deg": 0.0}, "field_of_view_deg", "must be in (0, 180]"),
    ({"field_of_view_deg": 181.0}, "field_of_view_deg", "must be in (0, 180]"),
    ({"update_period_s": 0.0}, "update_period_s", "must be finite and > 0"),
    ({"accel_filter_s": -1.0}, "accel_filter_s", "must be finite and >= 0"),
])
def test_bad_parameters(kwargs: dict, field: str, reason: str) -> None:
    with pytest.raises(ConfigError) as exc:
        RadarParams(**kwargs)
    assert exc.value.field == field and exc.value.reason == reason


@pytest.mark.parametrize(("kwargs", "field"), [({"update_period_s": 0.15}, "update_period_s"),
                                               ({"latency_s": 0.05}, "latency_s")])
def test_cycle_and_latency_are_whole_steps(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        Radar(RadarParams(**kwargs), 2, DT, np.random.default_rng(0))
    assert exc.value.field == field
    assert "whole multiple of the 0.1 s step" in exc.value.reason


# ----------------------------------------------------------------------- the tracker
TRACKER = dict(estimator="tracker")


def _tracker_reference(p: RadarParams, w: float, n_upd: int, n_lat: int) -> np.ndarray:
    """The tracker's (gap, leader speed, leader accel) per unit leader speed at ``w``,
    from python-control: ``x[m] = A x[m-1] + K y[m]`` is ``ss(A, K, A, K, T_u)``, fed
    with the reported leader position (``dt z/(z-1)`` of its speed: the Euler position)
    and speed; the report ``S`` as in `test_estimates_have_the_analysis_transfer_functions`."""
    import control

    g = tracker_gains(p, n_upd * DT)
    trk = control.ss(g.closed, g.gain, g.closed, g.gain, n_upd * DT)
    m = np.asarray(control.frequency_response(trk, [w]).complex).reshape(3, 2)
    z = np.exp(1j * w * DT)
    s_op = z**-n_lat * (1 - z**-n_upd) / (n_upd * (1 - 1 / z))
    return s_op * (m[:, 0] * DT * z / (z - 1) + m[:, 1])


@pytest.mark.parametrize(("n_upd", "n_lat", "q", "tol"),
                         [(1, 1, 0.3, 1e-9), (1, 0, 5.0, 1e-9), (3, 1, 0.3, 2e-3)])
def test_tracker_estimates_have_their_transfer_functions(n_upd: int, n_lat: int, q: float,
                                                         tol: float) -> None:
    """Ego at a constant 20 m/s, leader speed 20 + sin(wt): the gap, leader-speed and
    leader-acceleration estimates at w against python-control's response of the
    tracker (exact for N = 1; N = 3 periodic, its component at w to 2e-3)."""
    w = 2 * np.pi * 0.0813
    t = np.arange(7000 if n_upd > 1 else 2000) * DT
    vl = 20.0 + np.sin(w * t)
    ego = np.full(t.size, 20.0)
    gap = 40.0 + np.cumsum(DT * (vl - ego))  # SUMO's Euler positions
    p = RadarParams(update_period_s=n_upd * DT, latency_s=n_lat * DT,
                    tracker_jerk_psd_m2ps5=q, **TRACKER)
    radar = Radar(p, 1, DT, np.random.default_rng(0))
    radar._noisy = False  # the tracker designed for the LRR3's noise, run without it
    est = np.empty((3, t.size))
    for k in range(t.size):
        radar.step(k, gap[k:k + 1], (vl - ego)[k:k + 1], np.zeros(1), ego[k:k + 1])
        est[:, k] = radar.gap_m[0], radar.leader_speed_mps[0], radar.leader_accel_mps2[0]
    ref = _tracker_reference(p, w, n_upd, n_lat)
    sel = t > 100.0
    for i in range(3):
        assert abs(_fit(est[i][sel], w, t[sel]) - ref[i]) < tol, i


def test_tracker_error_is_its_design_covariance() -> None:
    """A leader moving as the tracker's model says (constant acceleration driven by white
    jerk of density q, exactly discretised), measured with the radar's noise: the
    estimation errors have the steady-state Kalman filter's posterior covariance
    ``(I - K H) P`` (P from the Riccati equation) on the diagonal, to 5 % over 20000
    cycles.  Any other gain (a swapped index, a sign) gives larger errors."""
    import scipy.linalg

    p = RadarParams(latency_s=0.0, **TRACKER)
    q, n = p.tracker_jerk_psd_m2ps5, 20000
    phi = np.array([[1.0, DT, DT * DT / 2], [0.0, 1.0, DT], [0.0, 0.0, 1.0]])
    qm = q * np.array([[DT**5 / 20, DT**4 / 8, DT**3 / 6], [DT**4 / 8, DT**3 / 3, DT**2 / 2],
                       [DT**3 / 6, DT**2 / 2, DT]])
    hm = np.eye(3)[:2]
    rm = np.diag([p.range_noise_m**2, p.range_rate_noise_mps**2])
    prior = scipy.linalg.solve_discrete_are(phi.T, hm.T, qm, rm)
    kk = prior @ hm.T @ np.linalg.inv(hm @ prior @ hm.T + rm)
    post = (np.eye(3) - kk @ hm) @ prior
    rng = np.random.default_rng(7)
    jerk = rng.multivariate_normal(np.zeros(3), qm, size=n)
    x = np.zeros((n, 3))
    x[0] = (100.0, 22.0, 0.0)
    for k in range(1, n):
        x[k] = phi @ x[k - 1] + jerk[k]
    ego_v = 22.0
    ego_pos = 60.0 + DT * ego_v * np.arange(n)
    radar = Radar(p, 1, DT, np.random.default_rng(8))
    err = np.empty((n, 3))
    for k in range(n):
        radar.step(k, np.array([x[k, 0] - ego_pos[k]]), np.array([x[k, 1] - ego_v]),
                   np.zeros(1), np.array([ego_v]))
        err[k] = (radar.gap_m[0] - (x[k, 0] - ego_pos[k]), radar.leader_speed_mps[0] - x[k, 1],
                  radar.leader_accel_mps2[0] - x[k, 2])
    np.testing.assert_allclose(err[200:].std(axis=0), np.sqrt(np.diag(post)), rtol=0.05)


def test_tracker_noise_is_the_closed_form() -> None:
    """Constant truth, the LRR3's noise: the estimates' standard deviations are
    `tracker_noise_std` (the impulse responses' root sum of squares), 4 % on 8000
    samples; the tracker quiets the leader speed 0.12 -> 0.068 m/s and its acceleration
    estimate is 0.164 m/s^2 (the derivative filter's: 0.137 m/s^2)."""
    p = RadarParams(latency_s=0.0, **TRACKER)
    n = 8000
    out = _drive(p, np.full(n, 40.0), np.zeros(n), np.full(n, 25.0), seed=3)
    got = [out["gap"][200:].std(), out["vl"][200:].std(), out["al"][200:].std()]
    np.testing.assert_allclose(got, tracker_noise_std(p, DT), rtol=0.04)
    np.testing.assert_allclose(tracker_noise_std(p, DT), [0.033, 0.068, 0.164], atol=1e-3)


def test_tracker_restarts_on_a_new_target() -> None:
    """A cut-in (range -20 m, range-rate -3 m/s): the track restarts on the new car with
    its range and speed and no acceleration (no -3/dt spike), while a noise-sized jump
    keeps the track; the ego's own speed change does not show as the leader's."""
    n = 60
    k = np.arange(n)
    gap = np.where(k < 30, 40.0, 20.0 - 3.0 * DT * (k - 30))  # closing at 3 m/s
    rel = np.where(k < 30, 0.0, -3.0)
    out = _drive(RadarParams(**QUIET, latency_s=0.0, **TRACKER), gap, rel, np.full(n, 25.0))
    assert np.max(np.abs(out["al"])) < 1e-9
    assert out["gap"][30] == 20.0 and out["vl"][30] == pytest.approx(22.0)
    radar = Radar(RadarParams(**QUIET, latency_s=0.0, **TRACKER), 1, DT,
                  np.random.default_rng(0))
    for k in range(n):
        radar.step(k, np.array([40.0 if k < 30 else 41.0]), np.zeros(1), np.zeros(1),
                   np.full(1, 25.0))
    assert radar.new_tracks == 1
    # the ego brakes at 1 m/s^2 behind a leader at a constant 25 m/s: a_l_hat stays 0
    ego = 25.0 - 0.1 * np.maximum(np.arange(n) - 10, 0)
    gap2 = 40.0 + np.cumsum(DT * (25.0 - ego))
    out = _drive(RadarParams(**QUIET, **TRACKER), gap2, 25.0 - ego, ego)
    assert np.max(np.abs(out["al"])) < 1e-9
    np.testing.assert_allclose(out["vl"][1:], 25.0, atol=1e-9)


@pytest.mark.parametrize(("kwargs", "field", "reason"), [
    ({"estimator": "kalman"}, "estimator", "must be tracker or derivative"),
    ({"tracker_jerk_psd_m2ps5": 0.0}, "tracker_jerk_psd_m2ps5", "must be finite and > 0"),
])
def test_bad_tracker_parameters(kwargs: dict, field: str, reason: str) -> None:
    with pytest.raises(ConfigError) as exc:
        RadarParams(**kwargs)
    assert exc.value.field == field and exc.value.reason == reason

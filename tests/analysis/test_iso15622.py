"""ISO 15622 compliance of realised motion: each clause on motions whose answer is known
by hand, vectorised over vehicles."""

from __future__ import annotations

import numpy as np
import pytest

from acc_ctrl.spacing import IsoEnvelope
from analysis.iso15622 import (
    REVERSAL_DEAD_BAND_PER_S,
    REVERSAL_SWING_U,
    control_reversals_per_s,
    control_swing_reversals_per_s,
    iso15622_blocks,
    jerk_1s_mps3,
    overall_block,
    steady_following,
)

DT = 0.1
T = np.arange(0.0, 60.0 + DT / 2, DT)


def _blocks(v: np.ndarray, a: np.ndarray, gap: np.ndarray | None = None,
            vl: np.ndarray | None = None, u: np.ndarray | None = None,
            time_gap_s: float = 1.5) -> list[dict]:
    gap = np.full_like(v, np.nan) if gap is None else gap
    vl = v if vl is None else vl
    u = np.zeros_like(v) if u is None else u
    return iso15622_blocks(T, v, a, gap, vl, np.isfinite(gap), u, time_gap_s)


def test_envelope_limits_blend_linearly_in_speed() -> None:
    env = IsoEnvelope()
    np.testing.assert_allclose(env.decel_limit_mps2([0.0, 5.0, 12.5, 20.0, 30.0]),
                               [5.0, 5.0, 4.25, 3.5, 3.5])
    np.testing.assert_allclose(env.jerk_limit_mps3([2.0, 5.0, 12.5, 20.0, 40.0]),
                               [5.0, 5.0, 3.75, 2.5, 2.5])


def test_accel_and_speed_dependent_decel_clauses() -> None:
    # column 0: +1.9 m/s^2 then -4.0 m/s^2 at 10 m/s (limit 4.5): compliant;
    # column 1: +2.1 m/s^2: accel fails; column 2: -4.0 m/s^2 at 25 m/s (limit 3.5).
    a = np.zeros((T.size, 3))
    a[100:110, 0], a[300:310, 0] = 1.9, -4.0
    a[100:110, 1] = 2.1
    a[300:310, 2] = -4.0
    v = np.column_stack([np.full(T.size, 10.0), np.full(T.size, 10.0), np.full(T.size, 25.0)])
    b = _blocks(v, a)
    assert b[0]["pass"]["accel"] and b[0]["pass"]["decel"]
    assert b[0]["max_decel_mps2"] == pytest.approx(4.0)
    assert b[0]["decel_limit_mps2"] == pytest.approx(4.5)
    assert not b[1]["pass"]["accel"] and b[1]["max_accel_mps2"] == pytest.approx(2.1)
    assert not b[2]["pass"]["decel"] and b[2]["decel_limit_mps2"] == pytest.approx(3.5)
    # the steps of a in column 0 (0 -> -4 in one sample) average to 4 m/s^3 over 1 s,
    # inside the 4.17 m/s^3 allowed at 10 m/s
    assert b[0]["max_jerk_1s_mps3"] == pytest.approx(4.0)
    assert b[0]["jerk_limit_mps3"] == pytest.approx(5.0 - 2.5 * 5.0 / 15.0)
    assert [x["compliant"] for x in b] == [True, False, False]


def test_jerk_is_the_one_second_average_not_the_per_step_slope() -> None:
    a = np.zeros((T.size, 2))
    a[200, 0] = 0.2  # a one-sample blip: 2 m/s^3 per step, 0.2 m/s^3 over 1 s
    ramp = np.clip((T - 10.0) * 3.0, 0.0, 1.5)  # 3 m/s^3 for 0.5 s: 1.5 m/s^3 over 1 s
    a[:, 1] = ramp
    j1 = jerk_1s_mps3(T, a)
    assert np.all(np.isnan(j1[:10]))
    assert np.nanmax(np.abs(j1[:, 0])) == pytest.approx(0.2)
    assert np.nanmax(j1[:, 1]) == pytest.approx(1.5)
    v = np.full((T.size, 2), 25.0)  # limit 2.5 m/s^3 above 20 m/s
    b = _blocks(v, a)
    assert b[0]["pass"]["jerk"] and b[1]["pass"]["jerk"]
    assert b[1]["jerk_limit_mps3"] == pytest.approx(2.5)
    a[:, 1] = np.clip((T - 10.0) * 3.0, 0.0, 3.0)  # 3 m/s^3 held for a full second
    assert not _blocks(v, a)[1]["pass"]["jerk"]


def test_steady_state_time_gap_and_its_definition() -> None:
    v = np.full((T.size, 2), 25.0)
    a = np.zeros_like(v)
    gap = np.column_stack([np.full(T.size, 2.0 + 0.5 * 25.0),   # h = 0.5 s, d0 = 2 m
                           np.full(T.size, 2.0 + 1.5 * 25.0)])
    b = _blocks(v, a, gap=gap, time_gap_s=0.5)
    assert b[0]["min_steady_time_gap_s"] == pytest.approx(14.5 / 25.0)
    assert not b[0]["pass"]["time_gap"] and not b[1]["pass"]["time_gap"]  # the setting
    b = _blocks(v, a, gap=gap, time_gap_s=1.5)
    assert not b[0]["pass"]["time_gap"] and b[1]["pass"]["time_gap"]  # measured
    # a closing leader (relative speed 1 m/s) is no steady following; nor is a stretch
    # shorter than 5 s
    vl = v.copy()
    vl[:, 0] -= 1.0
    vl[:300, 1] -= 1.0
    vl[340:, 1] -= 1.0  # steady only 30.0 <= t < 34.0 s
    st = steady_following(T, v, a, vl, np.ones_like(v, bool))
    assert not st.any()
    assert _blocks(v, a, gap=gap, vl=vl)[0]["min_steady_time_gap_s"] is None
    # nor is a gap still far from the desired one (opening again after a cut-in)
    desired = np.full_like(v, 2.0 + 1.5 * 25.0)
    st = steady_following(T, v, a, v, np.ones_like(v, bool), gap, desired)
    assert not st[:, 0].any() and st[:, 1].all()
    b = iso15622_blocks(T, v, a, gap, v, np.ones_like(v, bool), np.zeros_like(v), 1.5,
                        desired_gap_m=desired)
    assert b[0]["min_steady_time_gap_s"] is None and b[0]["pass"]["time_gap"]


def test_control_reversal_rate() -> None:
    u = np.column_stack([
        np.sin(2 * np.pi * 1.0 * T),                              # 1 Hz: 2 reversals / s
        1e-3 * np.sin(2 * np.pi * 1.0 * T),                       # inside the dead band
        0.05 * T,                                                 # monotone
    ])
    assert np.max(np.abs(np.diff(u[:, 1]) / DT)) < REVERSAL_DEAD_BAND_PER_S
    r = control_reversals_per_s(T, u)
    assert r[0] == pytest.approx(2.0, abs=0.05)
    assert r[1] == 0.0 and r[2] == 0.0
    mask = np.zeros_like(u, bool)
    mask[:301] = True  # the first 30 s only
    assert control_reversals_per_s(T, u, mask)[0] == pytest.approx(2.0, abs=0.05)


def _swing_reference(u: np.ndarray, swing: float) -> int:
    """Reversals of one signal by more than ``swing``, by a different route: the turning
    points of the zig-zag that keeps only moves larger than ``swing`` (alternate
    searches for the next sample ``swing`` beyond the running extremum)."""
    x = list(u)
    i0 = next((i for i in range(1, len(x)) if abs(x[i] - x[0]) > swing
               or max(x[:i + 1]) - min(x[:i + 1]) > swing), None)
    if i0 is None:
        return 0
    seg = x[:i0 + 1]
    up = x[i0] - min(seg) > swing
    ext, n = x[i0], 0
    for v in x[i0 + 1:]:
        if (v > ext) if up else (v < ext):
            ext = v
        elif abs(v - ext) > swing:
            n, up, ext = n + 1, not up, v
    return n


def test_swing_reversals_count_only_swings_beyond_the_hysteresis() -> None:
    """A 0.5 Hz sine of amplitude 0.2 with noise of 0.03: 1 reversal a second by the
    swing count (the noise never moves u back by 0.1), several by the sign count; a
    wiggle of 0.09 peak to peak never counts, one of 0.11 twice per period; columns
    are independent and agree with a one-signal reference; a break in the mask starts
    afresh (no swing across it)."""
    rng = np.random.default_rng(1)
    noise = 0.03 * rng.standard_normal(T.size)
    u = np.column_stack([
        0.2 * np.sin(2 * np.pi * 0.5 * T) + np.clip(noise, -0.045, 0.045),
        0.045 * np.sin(2 * np.pi * 1.0 * T),                      # 0.09 peak to peak
        0.055 * np.sin(2 * np.pi * 1.0 * T),                      # 0.11 peak to peak
        np.cumsum(0.02 * rng.standard_normal(T.size)),           # a random walk
    ])
    sw = control_swing_reversals_per_s(T, u)
    covered = (T.size - 1) * DT
    assert sw[0] == pytest.approx(1.0, abs=0.03)
    assert control_reversals_per_s(T, u[:, :1])[0] > 2.0  # the noise's sign changes
    assert sw[1] == 0.0
    assert sw[2] == pytest.approx(2.0, abs=0.05)
    for j in range(u.shape[1]):
        assert sw[j] * covered == pytest.approx(_swing_reference(u[:, j], REVERSAL_SWING_U))
    # a break: u rises by 0.08 before and falls by 0.08 after it: no reversal across it
    step = np.where(T < 30.0, 0.08 * np.minimum(T / 10.0, 1.0),
                    0.08 - 0.08 * np.minimum((T - 30.0) / 10.0, 1.0))[:, None]
    assert control_swing_reversals_per_s(T, step)[0] == 0.0
    vee = np.where(T < 30.0, 0.3 * T / 30.0, 0.3 - 0.3 * (T - 30.0) / 30.0)[:, None]
    assert control_swing_reversals_per_s(T, vee)[0] * covered == pytest.approx(1.0)
    mask = np.abs(T - 30.0) > 1.0  # the turn at 30 s masked out: two stretches
    assert control_swing_reversals_per_s(T, vee, mask[:, None])[0] == 0.0


def test_swing_reversals_with_gaps_and_masks_equal_the_reference_per_stretch() -> None:
    # Random walks, noisy sines and rounded noise (ties, plateaus) with NaN samples and
    # a random mask: each column's count is the reference's summed over its unbroken
    # stretches of finite, masked-in samples.
    rng = np.random.default_rng(5)
    for trial in range(24):
        n_t, n = int(rng.integers(3, 400)), int(rng.integers(1, 6))
        t = np.arange(n_t) * DT
        kind = trial % 3
        if kind == 0:
            u = np.cumsum(rng.normal(0.0, 0.05, (n_t, n)), axis=0)
        elif kind == 1:
            u = (np.sin(t[:, None] * rng.uniform(0.1, 3.0, n)) * rng.uniform(0.02, 0.5, n)
                 + rng.normal(0.0, 0.02, (n_t, n)))
        else:
            u = np.round(rng.normal(0.0, 0.1, (n_t, n)), 1)
        u[rng.random((n_t, n)) < 0.03] = np.nan
        mask = rng.random((n_t, n)) > 0.05
        got = control_swing_reversals_per_s(t, u, mask)
        ok = np.isfinite(u) & mask
        for j in range(n):
            runs = np.split(np.arange(n_t), np.flatnonzero(np.diff(ok[:, j].astype(int))) + 1)
            want = sum(_swing_reference(u[r, j], REVERSAL_SWING_U) for r in runs
                       if ok[r[0], j])
            covered = (ok[1:, j] & ok[:-1, j]).sum() * DT
            if covered == 0:
                assert np.isnan(got[j])
            else:
                assert got[j] * covered == pytest.approx(want), (trial, j)


def test_vehicles_are_independent_columns_and_overall_is_the_worst() -> None:
    rng = np.random.default_rng(0)
    v = 20.0 + rng.normal(0.0, 0.5, (T.size, 3)).cumsum(axis=0) * 0.01
    a = np.gradient(v, DT, axis=0)
    a[50, 2] = 2.5
    u = rng.normal(0.0, 1.0, v.shape)
    together = _blocks(v, a, u=u)
    for j in range(3):
        alone = _blocks(v[:, j:j + 1], a[:, j:j + 1], u=u[:, j:j + 1])[0]
        assert alone == together[j]
    ov = overall_block(together)
    assert ov["max_accel_mps2"] == max(b["max_accel_mps2"] for b in together)
    assert ov["compliant"] is False and not ov["pass"]["accel"]
    assert ov["egos_compliant"] == sum(b["compliant"] for b in together)

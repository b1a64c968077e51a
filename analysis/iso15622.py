"""Compliance of the realised motion with the ACC envelope of ISO 15622, vectorised over
vehicles.

The limits are `acc_ctrl.spacing.IsoEnvelope`'s defaults: ISO 15622:2018 (Intelligent
transport systems - Adaptive cruise control systems - Performance requirements and test
procedures, clause 6.4 "Operational limits") and ISO 22179:2009 (Full speed range
adaptive cruise control), as this project reads them; compliance is always judged
against these values, whatever envelope the ACC law was given.  The clauses, on the
realised acceleration ``a`` (the plant's ``dv/dt``, every sample of the run):

``accel``     ``max a <= 2.0 m/s^2``.
``decel``     ``-a <= d(v)`` at every sample, ``d`` 5.0 m/s^2 below 5 m/s, 3.5 m/s^2
              above 20 m/s, linear between, at the sample's speed.  The standards
              average the deceleration over 2 s; checking every sample is stricter.
``jerk``      the 1 s-averaged jerk ``j1(t) = (a(t) - a(t - 1 s)) / 1 s``, the mean of
              ``da/dt`` over the last second, ``|j1| <= j(v)`` with ``j`` 5 m/s^3
              below 5 m/s, 2.5 m/s^3 above 20 m/s, linear between, at the window's mean
              speed.  Our reading: the standards bound the average rate of change of the
              automatic deceleration over 1 s; we apply it to both signs (a change of
              the acceleration in either direction), which is stricter.
``time_gap``  the shortest selectable time gap is at least 0.8 s: the scenario's
              setting ``time_gap_s`` and the smallest time gap ``gap / v`` measured in
              steady-state following (`steady_following`).

A clause without samples to judge (no steady following) passes.  Besides the clauses
the block reports the control-reversal rate (`control_reversals_per_s`), the measure of
chattering, and beside it in steady following the rate of reversals by more than a
stated swing (`control_swing_reversals_per_s`, amplitude hysteresis of
`REVERSAL_SWING_U`): the first counts every wiggle of ``du/dt``'s sign beyond a slope
dead band, however small its amplitude (behind the radar a PID reverses 5 times a second
with 56 N of force noise); the second only swings of a physically felt size.

This module imports numpy only (and `acc_ctrl.spacing` for the limits).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from acc_ctrl.kernels import kernels_module
from acc_ctrl.spacing import IsoEnvelope

__all__ = [
    "JERK_WINDOW_S",
    "REVERSAL_DEAD_BAND_PER_S",
    "REVERSAL_SWING_U",
    "STEADY_ACCEL_MPS2",
    "STEADY_GAP_ERROR_FRAC",
    "STEADY_MIN_S",
    "STEADY_REL_SPEED_MPS",
    "control_reversals_per_s",
    "control_swing_reversals_per_s",
    "iso15622_blocks",
    "jerk_1s_mps3",
    "steady_following",
]

#: The averaging window of the jerk clause, s.
JERK_WINDOW_S = 1.0
#: Steady-state following: |leader speed - speed| below this (m/s) ...
STEADY_REL_SPEED_MPS = 0.5
#: ... and |acceleration| below this (m/s^2) and the gap within this fraction of the
#: desired gap (settled, not still opening after a cut-in) ...
STEADY_ACCEL_MPS2 = 0.3
STEADY_GAP_ERROR_FRAC = 0.1
#: ... in gap mode, above `STEADY_MIN_SPEED_MPS`, without a break for at least this long (s).
STEADY_MIN_S = 5.0
#: Below this speed (m/s) no time gap is measured (gap / v diverges at standstill).
STEADY_MIN_SPEED_MPS = 1.0
#: A change of the control signal slower than this (|du/dt|, 1/s; 37 N/s of demanded
#: force with the paper's C1 = 743 N) has no direction: it does not count as a reversal.
REVERSAL_DEAD_BAND_PER_S = 0.05
#: The swing of the control signal (dimensionless ``u``) that makes a reversal in
#: `control_swing_reversals_per_s` *(ours)*: 0.1 is 74 N of demanded force with the
#: paper's C1 = 743 N, 0.05 m/s^2 on its 1500 kg equivalent mass -- the acceleration a
#: 0.5 % change of grade gives (g x 0.005), which the bundled road's grade vertices
#: impose every few seconds; a swing smaller than that is not a change of intent that
#: an occupant could tell from the road.
REVERSAL_SWING_U = 0.1
#: Rounding slack of the comparisons with the limits.
_TOL = 1e-9


def _window_steps(time_s: np.ndarray, window_s: float) -> int:
    dt = float(np.median(np.diff(time_s))) if time_s.size > 1 else window_s
    return max(1, int(round(window_s / dt)))


def jerk_1s_mps3(time_s: np.ndarray, accel_mps2: np.ndarray) -> np.ndarray:
    """The 1 s-averaged jerk ``(a(t) - a(t - 1 s)) / 1 s`` (m/s^3), shape ``(T, N)``;
    NaN for the first second (no full window).

    Parameters
    ----------
    time_s : ndarray (T,)
        Uniform sample times, s.
    accel_mps2 : ndarray (T, N)
        Acceleration of N vehicles, m/s^2.
    """
    a = np.asarray(accel_mps2, float)
    n = _window_steps(np.asarray(time_s, float), JERK_WINDOW_S)
    out = np.full(a.shape, np.nan)
    if a.shape[0] > n:
        out[n:] = (a[n:] - a[:-n]) / (n * float(np.median(np.diff(time_s))))
    return out


def steady_following(time_s: np.ndarray, speed_mps: np.ndarray, accel_mps2: np.ndarray,
                     leader_speed_mps: np.ndarray, gap_mode: np.ndarray,
                     gap_m: np.ndarray | None = None,
                     desired_gap_m: np.ndarray | None = None) -> np.ndarray:
    """Samples of steady-state following, ``(T, N)`` bool: in gap mode, above
    `STEADY_MIN_SPEED_MPS`, ``|v_l - v| < STEADY_REL_SPEED_MPS``, ``|a| <
    STEADY_ACCEL_MPS2`` and (given the gaps) ``|gap - desired gap| <=
    STEADY_GAP_ERROR_FRAC * desired gap``, in an unbroken stretch of at least
    `STEADY_MIN_S`."""
    with np.errstate(invalid="ignore"):
        ok = (np.asarray(gap_mode, bool) & (speed_mps > STEADY_MIN_SPEED_MPS)
              & (np.abs(leader_speed_mps - speed_mps) < STEADY_REL_SPEED_MPS)
              & (np.abs(accel_mps2) < STEADY_ACCEL_MPS2))
        if gap_m is not None and desired_gap_m is not None:
            ok &= np.abs(gap_m - desired_gap_m) <= STEADY_GAP_ERROR_FRAC * desired_gap_m
    n_min = _window_steps(np.asarray(time_s, float), STEADY_MIN_S)
    t_len, n_veh = ok.shape
    # Length of the stretch each sample belongs to: run labels by cumulative breaks.
    pad = np.zeros((1, n_veh), bool)
    edges = np.diff(np.vstack([pad, ok, pad]).astype(np.int8), axis=0)
    out = np.zeros_like(ok)
    for j in np.flatnonzero(ok.any(axis=0)):  # per vehicle with any candidate sample
        starts = np.flatnonzero(edges[:, j] == 1)
        ends = np.flatnonzero(edges[:, j] == -1)
        for s, e in zip(starts, ends, strict=True):
            if e - s >= n_min:
                out[s:e, j] = True
    return out


def control_reversals_per_s(time_s: np.ndarray, control_u: np.ndarray,
                            mask: np.ndarray | None = None) -> np.ndarray:
    """Reversals of the control signal per second, ``(N,)``: sign changes of ``du/dt``
    between consecutive samples whose ``|du/dt|`` exceeds `REVERSAL_DEAD_BAND_PER_S`
    (samples inside the dead band are skipped, so a pause does not hide a reversal),
    divided by the time covered (``mask``: only the steps whose both ends are in it);
    NaN where no time is covered.

    Parameters
    ----------
    time_s : ndarray (T,)
        Uniform sample times, s.
    control_u : ndarray (T, N)
        Control signal (dimensionless), NaN where undefined.
    mask : ndarray of bool (T, N), optional
        Samples to judge (default: every finite one).
    """
    t = np.asarray(time_s, float)
    u = np.asarray(control_u, float)
    n_veh = u.shape[1]
    out = np.full(n_veh, np.nan)
    if t.size < 3:
        return out
    dt = float(np.median(np.diff(t)))
    du = np.diff(u, axis=0) / dt
    keep = np.isfinite(du)
    if mask is not None:
        m = np.asarray(mask, bool)
        keep &= m[1:] & m[:-1]
    covered = keep.sum(axis=0) * dt
    sign = np.where(keep & (np.abs(np.nan_to_num(du)) > REVERSAL_DEAD_BAND_PER_S),
                    np.sign(np.nan_to_num(du)), 0.0)
    for j in range(n_veh):  # the nonzero signs of one vehicle, in order
        s = sign[:, j][sign[:, j] != 0.0]
        if covered[j] > 0:
            out[j] = np.count_nonzero(s[1:] != s[:-1]) / covered[j]
    return out


def control_swing_reversals_per_s(time_s: np.ndarray, control_u: np.ndarray,
                                  mask: np.ndarray | None = None,
                                  swing_u: float = REVERSAL_SWING_U) -> np.ndarray:
    """Reversals of the control signal per second with amplitude hysteresis, ``(N,)``:
    a reversal counts when ``u`` has moved back by more than ``swing_u`` from its last
    extremum (the extremum since the previous reversal), so a wiggle smaller than the
    swing never counts however often ``du/dt`` changes sign.  The first swing of a
    stretch sets the direction and is not a reversal.  Time covered as in
    `control_reversals_per_s`; each unbroken stretch of ``mask`` is judged on its own
    (no swing across a break).  NaN where no time is covered.

    Parameters
    ----------
    time_s : ndarray (T,)
        Uniform sample times, s.
    control_u : ndarray (T, N)
        Control signal (dimensionless), NaN where undefined.
    mask : ndarray of bool (T, N), optional
        Samples to judge (default: every finite one).
    swing_u : float
        The swing (in ``u``, > 0) that makes a reversal (default `REVERSAL_SWING_U`).
    """
    t = np.asarray(time_s, float)
    u = np.asarray(control_u, float)
    n_veh = u.shape[1]
    out = np.full(n_veh, np.nan)
    if t.size < 3:
        return out
    dt = float(np.median(np.diff(t)))
    ok = np.isfinite(u)
    if mask is not None:
        ok &= np.asarray(mask, bool)
    covered = (ok[1:] & ok[:-1]).sum(axis=0) * dt
    # One pass over time, vectorised over the vehicles: direction 0 (not yet set),
    # +1 (rising: hi is the running maximum) or -1 (falling: lo the running minimum).
    # Both extrema are carried every step (fmax/fmin: a NaN one takes x): the one of
    # the other direction is never read before a reversal sets it to x.  In place, on
    # buffers of the step: about 20 array operations a step instead of 45.
    kernels = kernels_module()
    if kernels is not None and n_veh:  # the same scan, compiled (acc_ctrl._kernels)
        counts = np.empty(n_veh)
        kernels.swing_reversals(counts, np.ascontiguousarray(u, dtype=float),
                                np.ascontiguousarray(ok, dtype=bool), float(swing_u))
        has = covered > 0
        out[has] = counts.astype(np.int64)[has] / covered[has]
        return out
    x_all = np.where(ok, u, np.nan)
    breaks = ~ok.all(axis=1)
    count = np.zeros(n_veh, dtype=np.int64)
    direction = np.zeros(n_veh)
    hi = np.full(n_veh, np.nan)
    lo = np.full(n_veh, np.nan)
    up = np.empty(n_veh, bool)
    down = np.empty(n_veh, bool)
    move = np.empty(n_veh)
    flag = np.empty(n_veh, bool)
    for i in range(u.shape[0]):
        x = x_all[i]  # NaN off the mask: no comparison holds
        np.fmax(hi, x, out=hi)
        np.fmin(lo, x, out=lo)
        np.greater(np.subtract(x, lo, out=move), swing_u, out=up)
        up &= np.less_equal(direction, 0.0, out=flag)
        np.greater(np.subtract(hi, x, out=move), swing_u, out=down)
        down &= np.greater_equal(direction, 0.0, out=flag)
        # a reversal: up while falling or down while rising (never both at once)
        np.logical_or(up, down, out=flag)
        flag &= direction != 0.0
        count += flag
        np.copyto(direction, 1.0, where=up)
        np.copyto(direction, -1.0, where=down)
        np.copyto(hi, x, where=up)
        np.copyto(lo, x, where=down)
        if breaks[i]:  # a break: start afresh
            off = ~ok[i]
            direction[off] = 0.0
            hi[off] = np.nan
            lo[off] = np.nan
    has = covered > 0
    out[has] = count[has] / covered[has]
    return out


def _at(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    return np.take_along_axis(values, idx[None, :], axis=0)[0]


def iso15622_blocks(
    time_s: np.ndarray,
    speed_mps: np.ndarray,
    accel_mps2: np.ndarray,
    gap_m: np.ndarray,
    leader_speed_mps: np.ndarray,
    gap_mode: np.ndarray,
    control_u: np.ndarray,
    time_gap_setting_s: float,
    envelope: IsoEnvelope | None = None,
    desired_gap_m: np.ndarray | None = None,
) -> list[dict[str, Any]]:
    """The ``iso15622`` block of each of N egos (see the module docstring).

    Parameters
    ----------
    time_s : ndarray (T,)
        Uniform sample times, s.
    speed_mps, accel_mps2, gap_m, leader_speed_mps : ndarray (T, N)
        Realised speed (m/s), acceleration (m/s^2), gap to the radar leader (m; NaN: no
        leader) and the leader's speed (m/s); NaN where an ego has no sample.
    gap_mode : ndarray of bool (T, N)
        Whether the ACC law was in gap (following) mode.
    control_u : ndarray (T, N)
        The speed controller's output (NaN where undefined).
    time_gap_setting_s : float
        The scenario's time gap, s.
    envelope : IsoEnvelope, optional
        The limits judged against (default: the standards', ``IsoEnvelope()``).
    desired_gap_m : ndarray (T, N), optional
        The spacing policy's gap (m): steady following needs the gap settled near it.

    Returns
    -------
    list of dict
        One block per ego: ``max_accel_mps2``, ``max_decel_mps2`` with the speed and
        the limit at that sample, ``max_jerk_1s_mps3`` with its limit, the smallest
        steady-state time gap, the control-reversal rates, a pass per clause
        (``pass``) and ``compliant``.
    """
    env = IsoEnvelope() if envelope is None else envelope
    t = np.asarray(time_s, float)
    v = np.asarray(speed_mps, float)
    a = np.asarray(accel_mps2, float)
    gap = np.asarray(gap_m, float)
    n_veh = v.shape[1]
    fin = np.isfinite(a) & np.isfinite(v)
    a0 = np.where(fin, a, 0.0)
    have = fin.any(axis=0)
    # accel
    a_max = np.where(have, np.max(np.where(fin, a, -np.inf), axis=0), np.nan)
    # decel: the sample nearest its speed-dependent limit
    d_lim = env.decel_limit_mps2(np.where(fin, v, 0.0))
    ratio_d = np.where(fin, -a0 / d_lim, -np.inf)
    i_d = np.argmax(ratio_d, axis=0)
    # 1 s jerk, its limit at the window's mean speed
    j1 = jerk_1s_mps3(t, a)
    n_w = _window_steps(t, JERK_WINDOW_S)
    v_mean = np.full(v.shape, np.nan)
    if v.shape[0] > n_w:
        v_mean[n_w:] = 0.5 * (v[n_w:] + v[:-n_w])
    j_ok = np.isfinite(j1) & np.isfinite(v_mean)
    j_lim = env.jerk_limit_mps3(np.where(j_ok, v_mean, 0.0))
    ratio_j = np.where(j_ok, np.abs(np.nan_to_num(j1)) / j_lim, -np.inf)
    i_j = np.argmax(ratio_j, axis=0)
    have_j = j_ok.any(axis=0)
    # steady-state time gap
    mode = np.asarray(gap_mode, bool) & np.isfinite(gap)
    steady = steady_following(t, v, a, leader_speed_mps, mode, gap, desired_gap_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        tg = np.where(steady, gap / np.where(v > 0, v, np.nan), np.inf)
    tg_min = np.min(tg, axis=0)
    rev = control_reversals_per_s(t, control_u)
    rev_steady = control_reversals_per_s(t, control_u, steady)
    swing_steady = control_swing_reversals_per_s(t, control_u, steady)
    setting_ok = float(time_gap_setting_s) >= env.min_time_gap_s - _TOL
    blocks = []
    for j in range(n_veh):
        if not have[j]:
            blocks.append({"compliant": None})
            continue
        dec = float(-a0[i_d[j], j])
        dec_lim = float(d_lim[i_d[j], j])
        jm = float(abs(j1[i_j[j], j])) if have_j[j] else None
        jl = float(j_lim[i_j[j], j]) if have_j[j] else None
        tgj = float(tg_min[j]) if np.isfinite(tg_min[j]) else None
        clauses = {
            "accel": bool(a_max[j] <= env.accel_max_mps2 + _TOL),
            "decel": bool(ratio_d[i_d[j], j] <= 1.0 + _TOL),
            "jerk": bool(not have_j[j] or ratio_j[i_j[j], j] <= 1.0 + _TOL),
            "time_gap": bool(setting_ok and (tgj is None or tgj >= env.min_time_gap_s - _TOL)),
        }
        blocks.append({
            "max_accel_mps2": float(a_max[j]),
            "accel_limit_mps2": float(env.accel_max_mps2),
            "max_decel_mps2": max(dec, 0.0),
            "decel_limit_mps2": dec_lim,
            "decel_speed_mps": float(v[i_d[j], j]),
            "max_decel_ratio": float(ratio_d[i_d[j], j]),
            "max_jerk_1s_mps3": jm,
            "jerk_limit_mps3": jl,
            "max_jerk_ratio": float(ratio_j[i_j[j], j]) if have_j[j] else None,
            "time_gap_setting_s": float(time_gap_setting_s),
            "min_steady_time_gap_s": tgj,
            "min_time_gap_limit_s": float(env.min_time_gap_s),
            "steady_following_s": float(steady[:, j].sum() * (t[1] - t[0])) if t.size > 1
            else 0.0,
            "control_reversals_per_s": None if np.isnan(rev[j]) else float(rev[j]),
            "control_reversals_per_s_steady": (None if np.isnan(rev_steady[j])
                                               else float(rev_steady[j])),
            "control_swing_reversals_per_s_steady": (None if np.isnan(swing_steady[j])
                                                     else float(swing_steady[j])),
            "pass": clauses,
            "compliant": all(clauses.values()),
        })
    return blocks


def overall_block(blocks: list[dict[str, Any]]) -> dict[str, Any]:
    """The worst case over the egos' blocks (None where no ego has a value)."""
    real = [b for b in blocks if b.get("compliant") is not None]
    if not real:
        return {"compliant": None}

    def worst(key: str, fn: Any) -> Any:
        vals = [b[key] for b in real if b.get(key) is not None]
        return fn(vals) if vals else None

    clauses = {c: all(b["pass"][c] for b in real) for c in real[0]["pass"]}
    return {
        "max_accel_mps2": worst("max_accel_mps2", max),
        "max_decel_ratio": worst("max_decel_ratio", max),
        "max_jerk_1s_mps3": worst("max_jerk_1s_mps3", max),
        "max_jerk_ratio": worst("max_jerk_ratio", max),
        "min_steady_time_gap_s": worst("min_steady_time_gap_s", min),
        "control_reversals_per_s": worst("control_reversals_per_s", max),
        "control_reversals_per_s_steady": worst("control_reversals_per_s_steady", max),
        "control_swing_reversals_per_s_steady": worst("control_swing_reversals_per_s_steady",
                                                      max),
        "pass": clauses,
        "compliant": all(clauses.values()),
        "egos_compliant": sum(1 for b in real if b["compliant"]),
    }

"""Measured against simulated platoons: errors per follower and the amplification of
the largest disturbance (pure numpy; `scenarios.replay` feeds it, `analysis.replay_plot`
draws it).

Per follower: the RMSE of its speed and of its spacing (bumper to bumper, in front of
it) over the replayed time, and its smallest spacing, simulated and measured.  The
spacing RMSE is the error measure the car-following calibration literature recommends
(Punzo and Montanino 2016, *Speed or spacing? Cumulative variables, and convolution of
model errors and time in traffic flow models validation and calibration*,
Transportation Research Part B 91, 21-33).

The largest disturbance (`largest_disturbance`): the lead's largest speed drop within
`DROP_WINDOW_S` whose lowest speed stays above `MIN_TROUGH_MPS` and, where the record
ends at a stop, comes more than `STOP_MARGIN_S` before it (the stop ends the run: it is
not a disturbance), from the highest speed before it to the lowest (reached: the first
sample within `TROUGH_SHARE` of the drop of it; the peak likewise the last sample so
close to the highest); its window runs from
`PRE_S` before the lead's peak to `POST_S` after the lead's trough, so that the
followers' delayed responses and their undershoot are inside it.  In that window each
vehicle's speed has a peak-to-peak range; per link, the follower's range over its
leader's; overall, the last vehicle's over the lead's (the measure of the OpenACC
studies: Makridis et al. 2021, Transportation Research Part C 125, 103047).  The same
window serves the measured and the simulated speeds.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Longest time over which a speed drop counts as one disturbance, s.
DROP_WINDOW_S = 60.0
#: The disturbance's window: before the lead's peak and after its trough, s.
PRE_S = 5.0
POST_S = 30.0
#: A drop counts as a disturbance only if its trough stays at or above this speed
#: (m/s): braking to a stop (the end of a run) is not one (unless the lead never moves).
MIN_TROUGH_MPS = 5.0
#: Where the record ends at a stop, troughs this close before it are not counted, s.
STOP_MARGIN_S = 30.0
#: The trough is the first sample within this share of the drop of the lowest speed.
TROUGH_SHARE = 0.05


def rmse(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Root mean square of ``a - b`` over axis 0 (NaN rows left out)."""
    d = np.asarray(a, float) - np.asarray(b, float)
    return np.sqrt(np.nanmean(d * d, axis=0))


def largest_disturbance(time_s: np.ndarray, lead_speed_mps: np.ndarray,
                        window_s: float = DROP_WINDOW_S) -> dict[str, float]:
    """The lead's largest speed drop within ``window_s``: its peak and trough times and
    speeds, and the analysis window (``start_s``, ``end_s``) around them."""
    t = np.asarray(time_s, float)
    v = np.asarray(lead_speed_mps, float)
    dt = float(np.median(np.diff(t)))
    w = max(1, int(round(window_s / dt)))
    best, k_peak, k_trough = -np.inf, 0, 0
    moving = v >= MIN_TROUGH_MPS
    if moving.any() and not moving[-1]:
        # The record ends at a stop: the braking into it is no disturbance either.
        last = int(np.flatnonzero(moving)[-1])
        moving[max(0, last - int(round(STOP_MARGIN_S / dt))):] = False
    for k in range(v.size):  # one pass of a running maximum over the last w samples
        if moving.any() and not moving[k]:
            continue  # a stop ends the run: not a disturbance passed down the string
        lo = max(0, k - w)
        j = lo + int(np.argmax(v[lo:k + 1]))
        drop = v[j] - v[k]
        if drop > best:
            best, k_peak, k_trough = drop, j, k
    # The trough: where the drop is first (nearly) complete, not a later wobble of a
    # plateau that happens to be a few cm/s lower; the peak: where it (nearly) begins,
    # the last sample of the plateau before it.
    span = v[k_peak:k_trough + 1]
    k_trough = k_peak + int(np.argmax(span <= v[k_trough] + TROUGH_SHARE * best))
    span = v[k_peak:k_trough + 1]
    high = np.flatnonzero(span >= v[k_peak] - TROUGH_SHARE * best)
    k_peak = k_peak + int(high[-1])
    return {"peak_s": float(t[k_peak]), "trough_s": float(t[k_trough]),
            "peak_mps": float(v[k_peak]), "trough_mps": float(v[k_trough]),
            "drop_mps": float(best),
            "start_s": float(max(t[0], t[k_peak] - PRE_S)),
            "end_s": float(min(t[-1], t[k_trough] + POST_S))}


def _ptp(time_s: np.ndarray, speed_mps: np.ndarray, start_s: float,
         end_s: float) -> np.ndarray:
    t = np.asarray(time_s, float)
    inside = (t >= start_s - 1e-9) & (t <= end_s + 1e-9)
    v = np.asarray(speed_mps, float)[inside]
    return v.max(axis=0) - v.min(axis=0)


def amplification(time_s: np.ndarray, speed_mps: np.ndarray, start_s: float,
                  end_s: float, leader_speed_mps: np.ndarray | None = None) -> dict[str, Any]:
    """Peak-to-peak speed of each vehicle (columns, lead first) in ``[start_s, end_s]``,
    per link (follower over leader) and overall (last over lead).

    ``leader_speed_mps`` (same shape): each follower's leader is not the column before
    it but this one's (a link-mode replay: the measured leader); then ``overall`` is the
    product of the per-link gains (what a string of these links would amplify).
    """
    ptp = _ptp(time_s, speed_mps, start_s, end_s)
    if leader_speed_mps is None:
        return {"peak_to_peak_mps": ptp.tolist(), "per_link": (ptp[1:] / ptp[:-1]).tolist(),
                "overall": float(ptp[-1] / ptp[0])}
    lead_ptp = _ptp(time_s, leader_speed_mps, start_s, end_s)
    per_link = ptp[1:] / lead_ptp[:-1]
    return {"peak_to_peak_mps": ptp.tolist(), "per_link": per_link.tolist(),
            "overall": float(np.prod(per_link))}


def compare(time_s: np.ndarray, measured_speed_mps: np.ndarray,
            measured_spacing_m: np.ndarray, simulated_speed_mps: np.ndarray,
            simulated_spacing_m: np.ndarray, *, link: bool = False) -> dict[str, Any]:
    """The validation of a replay, all arrays on one time grid.

    Parameters
    ----------
    time_s : ndarray (n_t,)
    measured_speed_mps, simulated_speed_mps : ndarray (n_t, n)
        Speeds of the platoon, lead first, m/s.
    measured_spacing_m, simulated_spacing_m : ndarray (n_t, n - 1)
        Spacing in front of each follower, m.
    link : bool
        Each simulated follower followed its measured leader (a link-mode replay):
        its per-link gain is over the measured leader's range (`amplification`).

    Returns
    -------
    dict
        ``followers`` (one entry per follower: ``rmse_speed_mps``, ``rmse_spacing_m``,
        ``min_spacing_simulated_m``, ``min_spacing_measured_m``), ``overall`` (the mean
        and the largest of the followers' RMSEs, the smallest spacings) and
        ``disturbance`` (`largest_disturbance`, with the measured and simulated
        `amplification`).
    """
    vm, vs = np.asarray(measured_speed_mps, float), np.asarray(simulated_speed_mps, float)
    sm, ss = np.asarray(measured_spacing_m, float), np.asarray(simulated_spacing_m, float)
    e_v = rmse(vs[:, 1:], vm[:, 1:])
    e_s = rmse(ss, sm)
    followers = [{"rmse_speed_mps": float(e_v[j]), "rmse_spacing_m": float(e_s[j]),
                  "min_spacing_simulated_m": float(np.nanmin(ss[:, j])),
                  "min_spacing_measured_m": float(np.nanmin(sm[:, j]))}
                 for j in range(sm.shape[1])]
    dist = largest_disturbance(time_s, vm[:, 0])
    dist["measured"] = amplification(time_s, vm, dist["start_s"], dist["end_s"])
    dist["simulated"] = amplification(time_s, vs, dist["start_s"], dist["end_s"],
                                      leader_speed_mps=vm if link else None)
    overall = {"mean_rmse_speed_mps": float(np.mean(e_v)),
               "max_rmse_speed_mps": float(np.max(e_v)),
               "mean_rmse_spacing_m": float(np.mean(e_s)),
               "max_rmse_spacing_m": float(np.max(e_s)),
               "min_spacing_simulated_m": float(np.nanmin(ss)),
               "min_spacing_measured_m": float(np.nanmin(sm))}
    return {"followers": followers, "overall": overall, "disturbance": dist}

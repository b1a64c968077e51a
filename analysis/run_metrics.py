"""Metrics of one co-simulation run, from its tidy time series.

Works on the tidy table a run writes (``timeseries.parquet``), so the numbers can be
recomputed from the file alone.  Definitions (per ego, then the worst or mean over
the egos for ``overall``):

``collisions``               collisions SUMO reported with this ego as collider or victim.
``min_gap_m``                smallest bumper-to-bumper gap to the radar leader.
``min_time_to_collision_s``  smallest gap / closing speed while closing in faster than
                             `MIN_CLOSING_SPEED_MPS` (null if never).
``rms_gap_error_m``          RMS of gap - desired gap while in gap (following) mode.
``rms_speed_error_mps``      RMS of speed - the ACC law's desired speed.
``max_abs_jerk_mps3``        largest |d accel / dt|.
``overshoot_pct``            largest overshoot of the ego's speed over the steps of
                             the reference profile (lead's, or the set speed's),
                             in percent of each step (`analysis.metrics.step_metrics`),
                             each step judged until the profile next changes;
                             null when the profile has no steps.
``iso15622``                 compliance with the ACC envelope of ISO 15622 and the
                             control-reversal rate (`analysis.iso15622`); ``overall``
                             holds the worst case.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis.iso15622 import iso15622_blocks, overall_block
from analysis.metrics import max_abs_jerk_mps3, step_metrics, time_to_collision_s

if TYPE_CHECKING:  # pandas only for the tidy-table entry points
    import pandas as pd

#: Closing speeds below this (m/s) are steady following, not an approach: a string
#: that holds its gap closes and opens by millimetres per second, and gap / 0.0025 m/s
#: is no time to collision anyone would act on.
MIN_CLOSING_SPEED_MPS = 0.1

#: A step of a reference profile: (t_start_s, t_end_s, v_from, v_to).
StepWindow = tuple[float, float, float, float]


def max_overshoot_pct(
    time_s: np.ndarray, speed_mps: np.ndarray, windows: Sequence[StepWindow]
) -> float | None:
    """Largest step overshoot (%) of ``speed_mps`` over the step windows; None if none.

    `analysis.metrics.step_metrics`'s ``overshoot_pct``, computed alone (the same
    operations, so the same bits: its other figures cost a run of hundreds of egos
    ~1 ms per ego); a window it would refuse is still handed to it, to raise."""
    best: float | None = None
    v = np.asarray(speed_mps, dtype=float)
    t = np.asarray(time_s, dtype=float)
    fast = v.ndim == 1 and t.shape == v.shape and bool(np.all(np.diff(t) > 0.0))
    for t0, t1, v0, v1 in windows:
        m = (time_s >= t0) & (time_s < t1)
        if m.sum() < 3 or abs(v1 - v0) < 1e-6:
            continue
        step = float(v1) - float(v0)
        if fast and np.isfinite(step):
            z = (v[m] - float(v0)) / step
            ov = max(float(z.max()) - 1.0, 0.0) * 100.0
        else:
            ov = step_metrics(time_s[m], speed_mps[m], v0, v1).overshoot_pct
        best = ov if best is None else max(best, ov)
    return best


def ego_metrics(
    g: pd.DataFrame,
    steps: Sequence[StepWindow],
    collisions: int,
) -> dict[str, Any]:
    """Metrics of one ego from its rows of the tidy table (sorted by time)."""
    v = g["speed_mps"].to_numpy()
    return ego_metrics_arrays(
        g["time_s"].to_numpy(), v, g["gap_m"].to_numpy(), g["desired_gap_m"].to_numpy(),
        g["desired_speed_mps"].to_numpy(), g["accel_mps2"].to_numpy(),
        g["leader_speed_mps"].to_numpy() if "leader_speed_mps" in g
        else np.full_like(v, np.nan),
        g["gap_mode"].to_numpy(dtype=float, na_value=np.nan) if "gap_mode" in g else None,
        steps, collisions)


def ego_metrics_arrays(
    t: np.ndarray, v: np.ndarray, gap: np.ndarray, des_gap: np.ndarray, vref: np.ndarray,
    acc: np.ndarray, lead_v: np.ndarray, mode: np.ndarray | None,
    steps: Sequence[StepWindow], collisions: int,
) -> dict[str, Any]:
    """`ego_metrics` from one ego's samples (time order): time (s), speed and desired
    speed (m/s), gap and desired gap (m; NaN or inf: no leader in range), acceleration
    (m/s^2), the leader's speed (m/s), the gap-mode flag (1/0, NaN undecided; None:
    following whenever a leader is in range)."""
    if mode is None:
        mode = np.isfinite(gap).astype(float)
    following = np.isfinite(gap)
    ttc = time_to_collision_s(np.where(following, gap, np.nan), v, lead_v,
                              min_closing_speed_mps=MIN_CLOSING_SPEED_MPS)
    ttc = ttc[np.isfinite(ttc)]
    gm = (mode > 0.5) & following & np.isfinite(des_gap)
    gap_err = (gap - des_gap)[gm]
    sp_err = (v - vref)[np.isfinite(vref)]
    ok = np.isfinite(acc)
    overshoot = max_overshoot_pct(t, v, steps)
    return {
        "collisions": int(collisions),
        "min_gap_m": float(np.min(gap[following])) if following.any() else math.inf,
        "min_time_to_collision_s": float(np.min(ttc)) if ttc.size else None,
        "rms_gap_error_m": float(np.sqrt(np.mean(gap_err**2))) if gap_err.size else None,
        "rms_speed_error_mps": float(np.sqrt(np.mean(sp_err**2))) if sp_err.size else None,
        "max_abs_jerk_mps3": max_abs_jerk_mps3(t[ok], acc[ok]) if ok.sum() > 2 else None,
        "overshoot_pct": overshoot,
        "time_in_gap_mode_frac": float(np.mean(mode > 0.5)) if mode.size else 0.0,
    }


def run_metrics(
    tidy: pd.DataFrame,
    ego_ids: Sequence[str],
    steps: Sequence[StepWindow],
    collisions: Sequence[dict[str, Any]],
    energy: dict[str, np.ndarray] | None = None,
    *,
    time_gap_setting_s: float | None = None,
) -> dict[str, Any]:
    """Per-ego and overall metrics (``overall``: worst case, energy as the mean).
    ``time_gap_setting_s`` (the scenario's time gap, s) adds the ``iso15622`` blocks."""
    per: dict[str, dict[str, Any]] = {}
    # Row positions per vehicle, then one ego's rows at a time: no copy of the table.
    is_ego = (tidy["role"] == "ego").to_numpy()
    rows = tidy.groupby("vehicle", sort=False, observed=True).indices
    iso = (_iso_blocks(tidy, ego_ids, rows, is_ego, time_gap_setting_s)
           if time_gap_setting_s is not None else None)
    for i, vid in enumerate(ego_ids):
        n_col = _collisions_of(vid, collisions)
        pos = rows.get(vid)
        g = None if pos is None else tidy.iloc[pos[is_ego[pos]]]
        if g is None or len(g) == 0:
            per[vid] = {"collisions": n_col}
            continue
        per[vid] = _with_energy(ego_metrics(g.sort_values("time_s"), steps, n_col), energy, i)
        if iso is not None:
            per[vid]["iso15622"] = iso[i]
    return _summary(per, collisions, energy, iso)


def run_metrics_arrays(
    time_s: np.ndarray,
    signals: Mapping[str, np.ndarray],
    vehicle_ids: Sequence[str],
    steps: Sequence[StepWindow],
    collisions: Sequence[dict[str, Any]],
    energy: dict[str, np.ndarray] | None = None,
    *,
    time_gap_setting_s: float | None = None,
) -> dict[str, Any]:
    """`run_metrics` from a run's wide arrays, without the tidy table: ``signals``
    maps the tidy column names to ``(T, n)`` arrays whose column ``j`` is
    ``vehicle_ids[j]`` (the lead first, then the egos, each sampled at ``time_s``).
    The same numbers as `run_metrics` of the run's tidy table."""
    per: dict[str, dict[str, Any]] = {}
    t = np.asarray(time_s, dtype=float)
    for i, vid in enumerate(vehicle_ids[1:]):
        j = i + 1
        n_col = _collisions_of(vid, collisions)
        if t.size == 0:
            per[vid] = {"collisions": n_col}
            continue
        mode = signals["gap_mode"][:, j] if "gap_mode" in signals else None
        if mode is not None:  # the table's nullable flag: 1/0, NaN where undecided
            mode = np.where(np.isnan(mode), np.nan, (mode > 0.5).astype(float))
        lead_v = signals["leader_speed_mps"][:, j] if "leader_speed_mps" in signals \
            else np.full(t.size, np.nan)
        m = ego_metrics_arrays(
            t, signals["speed_mps"][:, j], signals["gap_m"][:, j],
            signals["desired_gap_m"][:, j], signals["desired_speed_mps"][:, j],
            signals["accel_mps2"][:, j], lead_v, mode, steps, n_col)
        per[vid] = _with_energy(m, energy, i)
    iso = None
    if time_gap_setting_s is not None and t.size and len(vehicle_ids) > 1:
        iso = _iso_blocks_arrays(t, signals, float(time_gap_setting_s))
        for i, vid in enumerate(vehicle_ids[1:]):
            per[vid]["iso15622"] = iso[i]
    return _summary(per, collisions, energy, iso)


#: Egos whose ``iso15622`` blocks are evaluated at once.  The evaluation makes about
#: twenty temporaries the size of its columns (500 egos over 600 s: ~210 MB at once,
#: the run's peak memory); each ego's block depends on its own column only, so the
#: chunks give the same blocks.
ISO_CHUNK_EGOS = 128


def _iso_blocks_arrays(time_s: np.ndarray, signals: Mapping[str, np.ndarray],
                       time_gap_setting_s: float) -> list[dict[str, Any]]:
    """The egos' ``iso15622`` blocks from the wide arrays (columns 1.. are the egos),
    `ISO_CHUNK_EGOS` egos at a time."""
    n = np.asarray(signals["speed_mps"]).shape[1] - 1
    blocks: list[dict[str, Any]] = []
    for first in range(0, n, ISO_CHUNK_EGOS):
        cols = slice(1 + first, 1 + min(n, first + ISO_CHUNK_EGOS))

        def egos(name: str, cols: slice = cols) -> np.ndarray:
            return np.asarray(signals[name], dtype=float)[:, cols]

        mode = egos("gap_mode") if "gap_mode" in signals else None
        mode_b = (np.ones_like(egos("speed_mps"), dtype=bool) if mode is None
                  else np.nan_to_num(mode, nan=0.0) > 0.5)
        nan = np.full_like(egos("speed_mps"), np.nan)
        blocks += iso15622_blocks(
            time_s, egos("speed_mps"), egos("accel_mps2"), egos("gap_m"),
            egos("leader_speed_mps") if "leader_speed_mps" in signals else nan, mode_b,
            egos("control_u") if "control_u" in signals else nan, time_gap_setting_s,
            desired_gap_m=egos("desired_gap_m") if "desired_gap_m" in signals else None)
    return blocks


def _collisions_of(vid: str, collisions: Sequence[dict[str, Any]]) -> int:
    return sum(1 for c in collisions if vid in (c.get("collider"), c.get("victim")))


def _with_energy(m: dict[str, Any], energy: dict[str, np.ndarray] | None,
                 i: int) -> dict[str, Any]:
    if energy:
        for k, arr in energy.items():
            m[k] = float(np.asarray(arr)[i])
    return m


def _summary(per: dict[str, dict[str, Any]], collisions: Sequence[dict[str, Any]],
             energy: dict[str, np.ndarray] | None,
             iso: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    overall: dict[str, Any] = {"collisions": len(collisions)}

    def worst(key: str, fn: Any) -> Any:
        vals = [m[key] for m in per.values() if m.get(key) is not None]
        return fn(vals) if vals else None

    overall["min_gap_m"] = worst("min_gap_m", min)
    overall["min_time_to_collision_s"] = worst("min_time_to_collision_s", min)
    overall["rms_gap_error_m"] = worst("rms_gap_error_m", max)
    overall["rms_speed_error_mps"] = worst("rms_speed_error_mps", max)
    overall["max_abs_jerk_mps3"] = worst("max_abs_jerk_mps3", max)
    overall["overshoot_pct"] = worst("overshoot_pct", max)
    if energy:
        for k in energy:
            overall[f"mean_{k}"] = worst(k, lambda xs: float(np.mean(xs)))
    if iso is not None:
        overall["iso15622"] = overall_block(iso)
    return {"overall": _clean(overall), "per_ego": {k: _clean(v) for k, v in per.items()}}


def _iso_blocks(tidy: pd.DataFrame, ego_ids: Sequence[str], rows: dict[Any, np.ndarray],
                is_ego: np.ndarray, time_gap_setting_s: float) -> list[dict[str, Any]]:
    """The egos' ``iso15622`` blocks, from (steps x egos) arrays of their rows."""
    step = tidy["step"].to_numpy() if "step" in tidy else None
    n = len(ego_ids)
    pos = [rows.get(vid) for vid in ego_ids]
    pos = [None if p is None else p[is_ego[p]] for p in pos]
    if step is None or not any(p is not None and p.size for p in pos):
        return [{"compliant": None} for _ in range(n)]
    k_all = np.concatenate([step[p] for p in pos if p is not None and p.size])
    k0 = int(k_all.min())
    t_len = int(k_all.max()) - k0 + 1
    time_s = np.full(t_len, np.nan)
    names = ("speed_mps", "accel_mps2", "gap_m", "leader_speed_mps", "control_u",
             "desired_gap_m")
    cols = {c: tidy[c].to_numpy(dtype=float, na_value=np.nan) for c in names if c in tidy}
    mode_col = (tidy["gap_mode"].to_numpy(dtype=float, na_value=0.0) > 0.5
                if "gap_mode" in tidy else None)
    mats = {c: np.full((t_len, n), np.nan) for c in names}
    mode = np.zeros((t_len, n), bool)
    t_col = tidy["time_s"].to_numpy(dtype=float)
    for j, p in enumerate(pos):
        if p is None or not p.size:
            continue
        k = step[p] - k0
        time_s[k] = t_col[p]
        for c, col in cols.items():
            mats[c][k, j] = col[p]
        mode[k, j] = True if mode_col is None else mode_col[p]
    # the time grid of the steps (uniform), also where no ego has a row
    ok = np.isfinite(time_s)
    idx = np.flatnonzero(ok)
    if idx.size >= 2:
        dt = (time_s[idx[-1]] - time_s[idx[0]]) / (idx[-1] - idx[0])
        time_s = time_s[idx[0]] + (np.arange(t_len) - idx[0]) * dt
    return iso15622_blocks(time_s, mats["speed_mps"], mats["accel_mps2"], mats["gap_m"],
                           mats["leader_speed_mps"], mode, mats["control_u"],
                           float(time_gap_setting_s), desired_gap_m=mats["desired_gap_m"])


def _clean(d: dict[str, Any]) -> dict[str, Any]:
    """Plain floats; an undefined value (NaN) is None.  Infinities stay floats (the
    writer spells them for JSON)."""
    return {k: (None if math.isnan(v) else float(v)) if isinstance(v, (float, np.floating))
            else v for k, v in d.items()}

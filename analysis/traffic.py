"""Traffic measures of a mixed-traffic run (``metrics.json``'s ``traffic`` block).

Pure numpy on what a run records; no SUMO, no scenario.  Definitions:

``throughput_veh_per_h``
    Vehicles counted by SUMO's induction loops downstream of the lane drop (one loop
    per lane, their counts summed), over the aggregation intervals that lie wholly in
    the measurement window ``[warmup_s, duration_s]``, per hour of those intervals.
    It is the bottleneck's discharge only while a queue stands upstream of it:
    ``population_passed`` says whether every car of the population (and the lead)
    had been counted by the window's end, after which the loops count nothing.
``mean_speed_mps``, ``speed_var_m2ps2``
    Over the time-space region from `SECTION_UPSTREAM_M` upstream of the drop to the
    detector and the measurement window: the mean and the variance of every sample of
    every vehicle in it (humans, egos and the lead, each sampled every
    ``output.background_every_s``).  With equal sampling that mean is Edie's (1963)
    space-mean speed of the region, total distance over total time spent; the
    variance is that of speeds over vehicles and time.
``stop_and_go_waves``
    At each of the `WAVE_SITES_UPSTREAM_M` (upstream of the drop) the local speed is
    the mean speed of the vehicles within `WAVE_HALF_WIDTH_M` of the site at each
    sample; a wave is an episode in which it falls below ``wave_low_mps`` and later
    recovers above ``wave_high_mps`` (the hysteresis: a dip that does not recover
    above ``wave_high_mps`` before falling again is one wave, a speed that stays low is
    none until it recovers), counted at the recovery (`count_waves`).  A wave running
    upstream passes several sites, so the count is the largest over the sites
    (``waves_per_site`` lists them all; ``waves_open_at_end``: sites low at the end).
    The defaults, 5 and 10 m/s (18 and 36 km/h): 5 m/s is well below the 30-60 km/h of
    the synchronised flow that a bottleneck's queue moves at, so only a near-stop
    counts; 10 m/s asks for a real "go" phase before the next "stop", so that a speed
    hovering around 5 m/s is one wave, not many; averaging the vehicles of all lanes
    over 100 m keeps one dawdling driver from being a wave.  A queue that stands (or
    crawls) until the run ends is no wave: it never recovers.
``hev_fuel_l_per_vehicle_km``
    The egos' fuel (our powertrain) over their distance driven in the window, litres
    per vehicle-km (and charge-sustaining, ``hev_cs_fuel_l_per_vehicle_km``).
``iso15622_compliant``, ``iso15622_egos_compliant``
    ISO 15622 compliance of the egos (`analysis.iso15622`): all of them, and how many.
``collisions``, ``collisions_with_egos``
    SUMO's collisions of the run (every vehicle), and those that involve an ego.
``lane_changes``, ``ego_lane_changes``, ``ego_lane_change_reasons``
    SUMO's lane-change record: every vehicle's, the egos', and the egos' by SUMO's
    reason (``strategic``, ``speedGain``, ``keepRight``, ``cooperative``, ...).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: The speed statistics' section starts this far upstream of the drop, m.
SECTION_UPSTREAM_M = 1000.0
#: Where the waves are counted: this far upstream of the drop, m.
WAVE_SITES_UPSTREAM_M = (100.0, 300.0, 500.0, 700.0, 900.0)
#: A site's local speed averages the vehicles within this distance of it, m.
WAVE_HALF_WIDTH_M = 50.0


def count_waves(speed_mps: np.ndarray, low_mps: float, high_mps: float) -> tuple[int, bool]:
    """Stop-and-go waves in a speed signal: ``(completed, open_at_end)``.

    A wave starts where the speed falls below ``low_mps`` and is counted where it then
    rises above ``high_mps`` (``high_mps > low_mps``: the hysteresis).  NaN samples
    (no vehicle there) change nothing.  ``open_at_end``: a wave started and not yet
    recovered at the last sample.
    """
    if not high_mps > low_mps:
        raise ValueError("high_mps must be above low_mps")
    waves, low = 0, False
    for v in np.asarray(speed_mps, dtype=float).tolist():
        if v != v:  # NaN
            continue
        if not low and v < low_mps:
            low = True
        elif low and v > high_mps:
            low = False
            waves += 1
    return waves, low


def throughput(begin_s: Sequence[float], end_s: Sequence[float], count: Sequence[int],
               t0_s: float, t1_s: float) -> tuple[float | None, int, float]:
    """``(veh/h, vehicles, seconds)`` over the detector intervals wholly in ``[t0, t1]``
    (None without such an interval)."""
    b, e, n = (np.asarray(x, dtype=float) for x in (begin_s, end_s, count))
    inside = (b >= t0_s - 1e-9) & (e <= t1_s + 1e-9) & (e > b)
    seconds = float(np.sum(e[inside] - b[inside]))
    vehicles = int(np.sum(n[inside]))
    return (3600.0 * vehicles / seconds if seconds > 0 else None), vehicles, seconds


def site_speeds(time_s: np.ndarray, pos_m: np.ndarray, speed_mps: np.ndarray,
                sites_m: Sequence[float], half_width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The local mean speed at each site per sample time: ``(times, (T, sites))``, NaN
    where no vehicle is within ``half_width_m`` of a site."""
    t = np.asarray(time_s, dtype=float)
    times, inverse = np.unique(t, return_inverse=True)
    out = np.full((times.size, len(sites_m)), np.nan)
    for j, site in enumerate(sites_m):
        near = np.abs(np.asarray(pos_m, dtype=float) - site) <= half_width_m
        if not near.any():
            continue
        total = np.bincount(inverse[near], weights=np.asarray(speed_mps)[near],
                            minlength=times.size)
        n = np.bincount(inverse[near], minlength=times.size)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[:, j] = np.where(n > 0, total / n, np.nan)
    return times, out


def traffic_metrics(
    *, time_s: np.ndarray, pos_m: np.ndarray, speed_mps: np.ndarray, vehicle: np.ndarray,
    ego_ids: Sequence[str], detectors: Mapping[str, Any], lane_changes: Sequence[Mapping[str, Any]],
    collisions: Sequence[Mapping[str, Any]], drop_start_m: float, detector_m: float,
    window_s: tuple[float, float], wave_low_mps: float, wave_high_mps: float,
    population: int, energy: Mapping[str, np.ndarray] | None = None,
    iso_overall: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``traffic`` block (see the module docstring).

    ``time_s``, ``pos_m`` (route position), ``speed_mps``, ``vehicle``: every vehicle's
    samples (one row each); ``detectors``: `scenarios.cosim.traffic.read_detectors`'s
    dict; ``energy``: the egos' powertrain totals (``fuel_l_per_100km``,
    ``cs_fuel_l_per_100km``, ``distance_km``, one entry per ego).
    """
    t0, t1 = window_s
    t = np.asarray(time_s, dtype=float)
    pos = np.asarray(pos_m, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    in_window = (t >= t0 - 1e-9) & (t <= t1 + 1e-9) & np.isfinite(v) & np.isfinite(pos)
    q, counted, seconds = throughput(detectors.get("begin_s", []), detectors.get("end_s", []),
                                     detectors.get("count", []), t0, t1)
    region = in_window & (pos >= drop_start_m - SECTION_UPSTREAM_M) & (pos <= detector_m)
    sites = [drop_start_m - d for d in WAVE_SITES_UPSTREAM_M]
    _, local = site_speeds(t[in_window], pos[in_window], v[in_window], sites, WAVE_HALF_WIDTH_M)
    waves = [count_waves(local[:, j], wave_low_mps, wave_high_mps) for j in range(len(sites))]
    egos = set(ego_ids)
    ego_changes = [c for c in lane_changes if c.get("vehicle") in egos]
    out: dict[str, Any] = {
        "throughput_veh_per_h": q,
        "throughput_vehicles": counted,
        "throughput_window_s": seconds,
        "detector_total_vehicles": int(np.sum(detectors.get("count", []))),
        "population_passed": bool(int(np.sum(detectors.get("count", []))) >= population + 1),
        "detector_interval_s": [float(e - b) for b, e in zip(
            detectors.get("begin_s", [])[:1], detectors.get("end_s", [])[:1], strict=True)],
        "detector_counts": [int(n) for n in detectors.get("count", [])],
        "mean_speed_mps": float(np.mean(v[region])) if region.any() else None,
        "speed_var_m2ps2": float(np.var(v[region])) if region.any() else None,
        "speed_samples": int(np.count_nonzero(region)),
        "section_m": [drop_start_m - SECTION_UPSTREAM_M, detector_m],
        "stop_and_go_waves": max((w for w, _ in waves), default=0),
        "waves_per_site": [w for w, _ in waves],
        "waves_open_at_end": [bool(o) for _, o in waves],
        "wave_sites_m": sites,
        "collisions": len(collisions),
        "collisions_with_egos": sum(1 for c in collisions
                                    if c.get("collider") in egos or c.get("victim") in egos),
        "lane_changes": len(lane_changes),
        "ego_lane_changes": len(ego_changes),
        "ego_lane_change_reasons": dict(sorted(Counter(
            str(c.get("reason", "")) for c in ego_changes).items())),
        "egos": len(ego_ids),
    }
    out.update(_fuel(energy))
    iso = iso_overall or {}
    out["iso15622_compliant"] = iso.get("compliant") if ego_ids else None
    out["iso15622_egos_compliant"] = iso.get("egos_compliant") if ego_ids else None
    return out


def _fuel(energy: Mapping[str, np.ndarray] | None) -> dict[str, float | None]:
    """The egos' fuel per vehicle-km: their litres over their kilometres, L/km."""
    keys = ("hev_fuel_l_per_vehicle_km", "hev_cs_fuel_l_per_vehicle_km", "hev_vehicle_km")
    if not energy or "distance_km" not in energy:
        return dict.fromkeys(keys)
    d = np.asarray(energy["distance_km"], dtype=float)
    ok = np.isfinite(d) & (d > 0)
    km = float(np.sum(d[ok]))
    if km <= 0:
        return dict.fromkeys(keys)
    out: dict[str, float | None] = {}
    for key, name in (("fuel_l_per_100km", keys[0]), ("cs_fuel_l_per_100km", keys[1])):
        per_100 = np.asarray(energy[key], dtype=float)[ok]
        out[name] = float(np.sum(per_100 * d[ok] / 100.0) / km)
    out[keys[2]] = km
    return out

"""Traffic measures of mixed traffic against hand counts and closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.traffic import (
    SECTION_UPSTREAM_M,
    count_waves,
    site_speeds,
    throughput,
    traffic_metrics,
)


# ----------------------------------------------------------------------------- waves
def test_waves_need_the_recovery_above_the_high_threshold() -> None:
    v = np.array([20, 4, 8, 4, 12, 20, 3, 11, 2, 2], dtype=float)
    # 20 -> 4 (starts) -> 8, 4 (still the same wave: never above 10) -> 12 (counted)
    # 3 (second) -> 11 (counted) -> 2, 2 (a third, open at the end)
    assert count_waves(v, 5.0, 10.0) == (2, True)


def test_a_speed_that_stays_low_is_no_wave() -> None:
    assert count_waves(np.full(50, 3.0), 5.0, 10.0) == (0, True)
    assert count_waves(np.full(50, 25.0), 5.0, 10.0) == (0, False)


def test_waves_of_a_sinusoid_are_its_periods() -> None:
    # 15 +- 12 m/s, 7 full periods: each period dips below 5 and recovers above 10
    t = np.linspace(0.0, 7.0, 7001)
    v = 15.0 + 12.0 * np.cos(2 * np.pi * t)
    assert count_waves(v, 5.0, 10.0) == (7, False)
    # a swing that never reaches the low threshold: none
    assert count_waves(15.0 + 4.0 * np.cos(2 * np.pi * t), 5.0, 10.0) == (0, False)


def test_nan_samples_change_nothing() -> None:
    v = np.array([20, np.nan, 4, np.nan, np.nan, 12, np.nan], dtype=float)
    assert count_waves(v, 5.0, 10.0) == (1, False)


def test_waves_reject_thresholds_without_hysteresis() -> None:
    with pytest.raises(ValueError, match="high_mps"):
        count_waves(np.zeros(3), 5.0, 5.0)


# ------------------------------------------------------------------------ throughput
def test_throughput_counts_whole_intervals_in_the_window() -> None:
    begin = [0.0, 10.0, 20.0, 30.0, 40.0]
    end = [10.0, 20.0, 30.0, 40.0, 50.0]
    count = [9, 10, 12, 11, 50]
    # window [10, 45]: the intervals 10-20, 20-30, 30-40 (40-50 is cut by the window)
    q, n, s = throughput(begin, end, count, 10.0, 45.0)
    assert (n, s) == (33, 30.0)
    assert q == pytest.approx(3600.0 * 33 / 30.0)
    assert throughput(begin, end, count, 12.0, 19.0) == (None, 0, 0.0)


# ----------------------------------------------------------------------- site speeds
def test_site_speeds_match_a_loop_over_samples() -> None:
    rng = np.random.default_rng(3)
    t = np.repeat(np.arange(20.0), 30)
    pos = rng.uniform(0.0, 1000.0, t.size)
    v = rng.uniform(0.0, 30.0, t.size)
    sites = [200.0, 500.0, 990.0]
    times, local = site_speeds(t, pos, v, sites, 50.0)
    assert np.array_equal(times, np.arange(20.0))
    for i, ti in enumerate(times):
        for j, s in enumerate(sites):
            near = (t == ti) & (np.abs(pos - s) <= 50.0)
            expected = v[near].mean() if near.any() else np.nan
            np.testing.assert_allclose(local[i, j], expected, equal_nan=True)


# ------------------------------------------------------------------------- the block
def _uniform_traffic(speed_mps: float, n: int = 40, spacing_m: float = 30.0,
                     duration_s: float = 200.0) -> dict[str, np.ndarray]:
    """``n`` cars at one constant speed, ``spacing_m`` apart, sampled every second."""
    t = np.arange(0.0, duration_s + 0.5, 1.0)
    start = 8000.0 - spacing_m * np.arange(n)
    tt, ss = np.meshgrid(t, start, indexing="ij")
    return {"time_s": tt.ravel(), "pos_m": (ss + speed_mps * tt).ravel(),
            "speed_mps": np.full(tt.size, speed_mps),
            "vehicle": np.tile(np.array([f"v{i}" for i in range(n)], dtype=object), t.size)}


def _metrics(samples: dict[str, np.ndarray], **kw: object) -> dict[str, object]:
    args: dict[str, object] = dict(
        ego_ids=["v0", "v5"], detectors={}, lane_changes=[], collisions=[],
        drop_start_m=9000.0, detector_m=9500.0, window_s=(0.0, 200.0), wave_low_mps=5.0,
        wave_high_mps=10.0, population=40)
    args.update(kw)
    return traffic_metrics(**samples, **args)  # type: ignore[arg-type]


def test_speed_statistics_are_edies_space_mean_speed() -> None:
    # Two groups at 10 and 20 m/s: samples at a fixed cadence weigh each vehicle by
    # its time in the section, so the mean is Edie's total distance / total time.
    a, b = _uniform_traffic(10.0, n=20), _uniform_traffic(20.0, n=20)
    b["vehicle"] = np.char.add("w", b["vehicle"].astype(str)).astype(object)
    both = {k: np.concatenate([a[k], b[k]]) for k in a}
    m = _metrics(both)
    lo, hi = 9000.0 - SECTION_UPSTREAM_M, 9500.0
    inside = (both["pos_m"] >= lo) & (both["pos_m"] <= hi)
    time_spent = np.count_nonzero(inside) * 1.0  # one second per sample
    distance = float(np.sum(both["speed_mps"][inside] * 1.0))
    assert m["mean_speed_mps"] == pytest.approx(distance / time_spent)
    w10 = np.count_nonzero(inside & (both["speed_mps"] == 10.0))
    w20 = np.count_nonzero(inside & (both["speed_mps"] == 20.0))
    mean = (10.0 * w10 + 20.0 * w20) / (w10 + w20)
    var = (w10 * (10.0 - mean) ** 2 + w20 * (20.0 - mean) ** 2) / (w10 + w20)
    assert m["speed_var_m2ps2"] == pytest.approx(var)
    assert m["stop_and_go_waves"] == 0


def test_a_standing_queue_that_moves_off_is_one_wave_at_every_site() -> None:
    # Every car stands at its place for 60 s, then all drive off at 25 m/s: at each
    # wave site the local speed is 0, then (once cars pass) 25: one wave each.
    n, spacing = 60, 20.0
    t = np.arange(0.0, 200.5, 1.0)
    start = 8990.0 - spacing * np.arange(n)
    tt, ss = np.meshgrid(t, start, indexing="ij")
    moving = np.clip(tt - 60.0, 0.0, None)
    samples = {"time_s": tt.ravel(), "pos_m": (ss + 25.0 * moving).ravel(),
               "speed_mps": np.where(tt > 60.0, 25.0, 0.0).ravel(),
               "vehicle": np.tile(np.array([f"v{i}" for i in range(n)], dtype=object),
                                  t.size)}
    m = _metrics(samples, population=n)
    assert m["waves_per_site"] == [1, 1, 1, 1, 1]
    assert m["stop_and_go_waves"] == 1
    assert m["waves_open_at_end"] == [False] * 5


def test_block_counts_detectors_collisions_lane_changes_and_fuel() -> None:
    det = {"begin_s": [0.0, 100.0], "end_s": [100.0, 200.0], "count": [30, 11]}
    changes = [{"vehicle": "v0", "reason": "speedGain"}, {"vehicle": "v3", "reason": "keepRight"},
               {"vehicle": "v5", "reason": "strategic"}, {"vehicle": "v5", "reason": "strategic"}]
    coll = [{"collider": "v3", "victim": "v4"}, {"collider": "v9", "victim": "v5"}]
    energy = {"fuel_l_per_100km": np.array([4.0, 6.0]),
              "cs_fuel_l_per_100km": np.array([4.5, 6.5]),
              "distance_km": np.array([1.0, 3.0])}
    m = _metrics(_uniform_traffic(20.0), detectors=det, lane_changes=changes, collisions=coll,
                 energy=energy, iso_overall={"compliant": True, "egos_compliant": 2})
    assert m["throughput_veh_per_h"] == pytest.approx(3600.0 * 41 / 200.0)
    assert m["detector_total_vehicles"] == 41
    assert m["population_passed"] is True  # 40 cars and the lead
    assert (m["collisions"], m["collisions_with_egos"]) == (2, 1)
    assert (m["lane_changes"], m["ego_lane_changes"]) == (4, 3)
    assert m["ego_lane_change_reasons"] == {"speedGain": 1, "strategic": 2}
    # litres over kilometres: (0.04 * 1 + 0.06 * 3) / 4
    assert m["hev_fuel_l_per_vehicle_km"] == pytest.approx(0.055)
    assert m["hev_cs_fuel_l_per_vehicle_km"] == pytest.approx(0.06)
    assert m["hev_vehicle_km"] == pytest.approx(4.0)
    assert m["iso15622_compliant"] is True and m["iso15622_egos_compliant"] == 2


def test_block_without_egos_has_no_fuel_and_no_iso() -> None:
    m = _metrics(_uniform_traffic(20.0), ego_ids=[], iso_overall={"compliant": True})
    assert m["egos"] == 0
    assert m["hev_fuel_l_per_vehicle_km"] is None
    assert m["iso15622_compliant"] is None
    assert m["throughput_veh_per_h"] is None  # no detector intervals

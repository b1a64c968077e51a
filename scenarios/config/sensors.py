"""The egos' sensor of a scenario (``[ego.sensor]``) as `acc_ctrl.radar` parameters,
with the automatic values (the LRR3's cycle rounded up to whole steps, a latency of one
cycle) filled in.  Below `scenarios.config.resolve` and `scenarios.config.controllers`,
which both need it."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from scenarios.config.schema import Scenario

if TYPE_CHECKING:
    from acc_ctrl.radar import RadarParams

__all__ = ["radar_params", "sensor_latency_s", "sensor_update_period_s"]


def sensor_update_period_s(sc: Scenario) -> float:
    """The radar's cycle (s): as set, or the LRR3's 80 ms rounded up to whole steps."""
    from acc_ctrl.radar import LRR3_CYCLE_S

    if sc.ego.sensor.update_period_s is not None:
        return float(sc.ego.sensor.update_period_s)
    dt = sc.simulation.step_length_s
    return max(1, math.ceil(LRR3_CYCLE_S / dt - 1e-9)) * dt


def sensor_latency_s(sc: Scenario) -> float:
    """The radar's latency (s): as set, or one update period."""
    if sc.ego.sensor.latency_s is not None:
        return float(sc.ego.sensor.latency_s)
    return sensor_update_period_s(sc)


def radar_params(sc: Scenario) -> RadarParams | None:
    """The egos' `RadarParams` (automatic values filled in); None for the ideal sensor."""
    from acc_ctrl.radar import RadarParams

    s = sc.ego.sensor
    if s.kind != "radar":
        return None
    return RadarParams(
        range_noise_m=s.range_noise_m, range_rate_noise_mps=s.range_rate_noise_mps,
        range_bias_m=s.range_bias_m, range_rate_bias_mps=s.range_rate_bias_mps,
        update_period_s=sensor_update_period_s(sc), latency_s=sensor_latency_s(sc),
        field_of_view_deg=s.field_of_view_deg, accel_filter_s=s.accel_filter_s,
        estimator=s.estimator, tracker_jerk_psd_m2ps5=s.tracker_jerk_psd_m2ps5)

"""Glue between a scenario and the controllers of `acc_ctrl` (no SUMO here).

Builds the egos' speed controller (PID or SMC) with the scenario's gains and each
vehicle's actuator limits, and evaluates the ACC law with a time-varying set speed.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from acc_ctrl.controller import Observation
from acc_ctrl.params import VehicleParams
from acc_ctrl.pid import PidController, PidParams
from acc_ctrl.smc import SmcController, SmcParams
from acc_ctrl.spacing import AccParams, SpacingPolicy, acc_reference
from acc_ctrl.v2v import V2VLink
from scenarios.config.schema import Scenario

_NO_SET_SPEED_MPS = 1e6  # the ACC law is evaluated without its set-speed cap, see acc_law


class PlantController:
    """The egos' speed controller with explicit state, one call per step for the string."""

    def __init__(self, sc: Scenario, vehicle: VehicleParams, n: int) -> None:
        veh = vehicle.broadcast(n)
        u_min = -np.asarray(veh.max_brake_force_n) / np.asarray(veh.actuator_gain_n)
        u_max = np.asarray(veh.max_traction_force_n) / np.asarray(veh.actuator_gain_n)
        self.kind = sc.ego.controller
        self._n = n
        if self.kind == "pid":
            g = sc.ego.pid
            self._ctl: Any = PidController(
                PidParams(
                    kp=g.kp, ki=g.ki, kd=g.kd, derivative_filter_s=g.derivative_filter_s,
                    derivative_on=g.derivative_on, u_min=u_min, u_max=u_max,
                )
            )
        else:
            g2 = sc.ego.smc
            self._ctl = SmcController(
                SmcParams(
                    k1_per_s=g2.k1_per_s, k2_per_s=g2.k2_per_s, eta_n_per_s=g2.eta_n_per_s,
                    boundary_layer_n=g2.boundary_layer_n, u_min=float(np.min(u_min)),
                    u_max=float(np.max(u_max)),
                ),
                veh,
            )
        self._state: Any = None
        self._nan = np.full(n, np.nan)

    def step(
        self,
        speed_mps: np.ndarray,
        desired_speed_mps: np.ndarray,
        desired_accel_mps2: np.ndarray,
        desired_jerk_mps3: np.ndarray,
        traction_force_n: np.ndarray,
        accel_mps2: np.ndarray,
        grade_rad: np.ndarray,
        grade_rate_radps: np.ndarray,
        dt_s: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Control signal ``u`` and the SMC surfaces (NaN for PID) for the string."""
        obs = Observation(
            speed_mps=speed_mps, desired_speed_mps=desired_speed_mps,
            desired_accel_mps2=desired_accel_mps2, desired_jerk_mps3=desired_jerk_mps3,
            traction_force_n=traction_force_n, accel_mps2=accel_mps2, grade_rad=grade_rad,
            grade_rate_radps=grade_rate_radps,
        )
        if self._state is None:
            self._state = self._ctl.reset(self._n, obs)
        u, self._state = self._ctl.step(obs, self._state, dt_s)
        if self.kind == "smc":
            return u, self._state.s1_mps, self._state.s2_n
        return u, self._nan, self._nan


def make_controller(sc: Scenario, vehicle: VehicleParams, n: int) -> PlantController:
    """The egos' PID or SMC."""
    return PlantController(sc, vehicle, n)


def make_acc(sc: Scenario) -> tuple[SpacingPolicy, AccParams]:
    """Spacing policy and ACC gains of the scenario (set speed applied per step)."""
    e = sc.ego
    policy = SpacingPolicy(standstill_gap_m=e.standstill_gap_m, time_gap_s=e.time_gap_s)
    acc = AccParams(
        set_speed_mps=_NO_SET_SPEED_MPS, radar_range_m=e.radar_range_m,
        gap_gain_per_s=e.gap_gain_per_s,
        v2v_accel_gain_s=e.feedforward_gain_s if e.cooperative else 0.0,
    )
    return policy, acc


def acc_law(
    acc: tuple[SpacingPolicy, AccParams],
    gap_m: np.ndarray,
    leader_speed_mps: np.ndarray,
    leader_accel_mps2: np.ndarray,
    has_leader: np.ndarray,
    speed_mps: np.ndarray,
    accel_mps2: np.ndarray,
    set_speed_mps: float,
    set_accel_mps2: float,
    feedforward_on: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`acc_reference` with a set speed (and its rate) that may change every step.

    The law is evaluated uncapped, then the set speed is applied exactly as
    `acc_reference` would: speed mode wherever the gap law asks for at least the set
    speed (or no leader is seen), with the set speed's own rate as ``a_ref``.
    ``feedforward_on`` (bool per vehicle) keeps the V2V feed-forward gain only where a
    V2V message is held; the others run radar-only (gain 0).
    """
    policy, params = acc
    if feedforward_on is not None:
        gain_s = np.where(feedforward_on, params.v2v_accel_gain_s, 0.0)
        params = dataclasses.replace(params, v2v_accel_gain_s=gain_s)
    v_ref, a_ref, mode = acc_reference(
        gap_m, leader_speed_mps, leader_accel_mps2, has_leader, speed_mps, accel_mps2,
        policy, params,
    )
    mode &= v_ref < set_speed_mps
    v_ref = np.where(mode, v_ref, set_speed_mps)
    a_ref = np.where(mode, a_ref, set_accel_mps2)
    return v_ref, a_ref, mode


def make_v2v(sc: Scenario, n: int, rng: np.random.Generator) -> V2VLink:
    """The string's V2V link (index 0 = lead)."""
    v = sc.v2v
    return V2VLink(n, sc.simulation.step_length_s, v.period_s, v.latency_s, v.packet_loss, rng)

"""The decide phase of the co-simulation: the controllers of `acc_ctrl` for a scenario.

No SUMO here.  Builds the egos' speed controller (PID or SMC) with the scenario's
gains and each vehicle's actuator limits, evaluates the ACC law with a time-varying
set speed, and (`StringControl`) runs one step of the whole string on its state:
ACC law, V2V feed-forward, speed controller, HEV plant.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from acc_ctrl.controller import Observation
from acc_ctrl.errors import NumericalError
from acc_ctrl.kernels import kernel_vector, kernels_module
from acc_ctrl.params import VehicleParams
from acc_ctrl.pid import PidController
from acc_ctrl.plant import HevPlant
from acc_ctrl.smc import SmcController, SmcParams
from acc_ctrl.spacing import AccParams, DemandShaper, IsoEnvelope, SpacingPolicy, acc_reference
from acc_ctrl.v2v import V2VLink
from scenarios.config.controllers import controller_params
from scenarios.config.schema import Scenario
from scenarios.cosim.state import StringState

_NO_SET_SPEED_MPS = 1e6  # the ACC law is evaluated without its set-speed cap, see acc_law


class PlantController:
    """The egos' speed controller with explicit state, one call per step for the string.

    The kind (PID or SMC) follows from the scenario's parameters
    (`scenarios.config.controllers.controller_params`); the output limits are each
    vehicle's force limits over its actuator gain.
    """

    def __init__(self, sc: Scenario, vehicle: VehicleParams, n: int) -> None:
        veh = vehicle.broadcast(n)
        u_min = -np.asarray(veh.max_brake_force_n) / np.asarray(veh.actuator_gain_n)
        u_max = np.asarray(veh.max_traction_force_n) / np.asarray(veh.actuator_gain_n)
        params = controller_params(sc)
        self._n = n
        self._gain_n = np.asarray(veh.actuator_gain_n, float)
        self._sliding = isinstance(params, SmcParams)
        if isinstance(params, SmcParams):
            self._ctl: Any = SmcController(
                dataclasses.replace(params, u_min=float(np.min(u_min)),
                                    u_max=float(np.max(u_max))), veh)
        else:
            self._ctl = PidController(dataclasses.replace(params, u_min=u_min, u_max=u_max))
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
        grade_preview_rad: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Control signal ``u`` and the SMC surfaces (NaN for PID) for the string."""
        obs = Observation(
            speed_mps=speed_mps, desired_speed_mps=desired_speed_mps,
            desired_accel_mps2=desired_accel_mps2, desired_jerk_mps3=desired_jerk_mps3,
            traction_force_n=traction_force_n, accel_mps2=accel_mps2, grade_rad=grade_rad,
            grade_rate_radps=grade_rate_radps, grade_preview_rad=grade_preview_rad,
        )
        if self._state is None:
            self._state = self._ctl.reset(self._n, obs)
            if not self._sliding:
                # Bumpless start: the integrator holds the control of the force the
                # plant was reset with (its equilibrium on the grade), as in the
                # paper's experiments; from zero, the car would first coast and sag
                # (paper_pid: -0.34 m/s over 2.5 s, about 20 s to recover).
                self._state = dataclasses.replace(
                    self._state, integral=np.asarray(traction_force_n, float) / self._gain_n)
        u, self._state = self._ctl.step(obs, self._state, dt_s)
        if self._sliding:
            return u, self._state.s1_mps, self._state.s2_n
        return u, self._nan, self._nan


def make_controller(sc: Scenario, vehicle: VehicleParams, n: int) -> PlantController:
    """The egos' PID or SMC."""
    return PlantController(sc, vehicle, n)


def make_acc(sc: Scenario) -> tuple[SpacingPolicy, AccParams]:
    """Spacing policy and ACC gains of the scenario (set speed applied per step); each
    ego's own where ``[ego.per_ego]`` gives them."""
    from scenarios.config.resolve import ego_law

    e = sc.ego
    law = ego_law(sc)  # floats, or one value per ego (``[ego.per_ego]``)
    policy = SpacingPolicy(standstill_gap_m=law["standstill_gap_m"],
                           time_gap_s=law["time_gap_s"])
    acc = AccParams(
        set_speed_mps=_NO_SET_SPEED_MPS, radar_range_m=e.radar_range_m,
        gap_gain_per_s=law["gap_gain_per_s"], speed_gain=law["speed_gain"],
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


class AccLaw:
    """`acc_law` for a string of ``n`` egos, by the compiled kernel where it is built
    (`acc_ctrl.kernels`: the same operations, no temporaries), else by `acc_law`."""

    def __init__(self, acc: tuple[SpacingPolicy, AccParams], n: int) -> None:
        self.acc = acc
        policy, params = acc
        kernels = kernels_module()

        def vec(x: Any) -> np.ndarray:  # one value per ego, or one for all
            a = kernel_vector(x)
            return a if a.size in (1, n) else np.ascontiguousarray(np.broadcast_to(a, (n,)))

        law_set = np.asarray(params.set_speed_mps, float)
        self._kernel = None if kernels is None or law_set.ndim else kernels.acc_law
        self._law_set_mps = float(law_set) if not law_set.ndim else 0.0
        self._params = tuple(vec(x) for x in (
            policy.standstill_gap_m, policy.time_gap_s, params.speed_gain,
            params.gap_gain_per_s, params.v2v_accel_gain_s, params.radar_range_m,
            params.accel_min_mps2, params.accel_max_mps2))

    def __call__(self, gap_m: np.ndarray, leader_speed_mps: np.ndarray,
                 leader_accel_mps2: np.ndarray, has_leader: np.ndarray,
                 speed_mps: np.ndarray, accel_mps2: np.ndarray, set_speed_mps: float,
                 set_accel_mps2: float, feedforward_on: np.ndarray | None = None,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(v_ref, a_ref, gap_mode)`` as `acc_law` (fresh arrays)."""
        if self._kernel is None:
            return acc_law(self.acc, gap_m, leader_speed_mps, leader_accel_mps2, has_leader,
                           speed_mps, accel_mps2, set_speed_mps, set_accel_mps2,
                           feedforward_on=feedforward_on)
        d0, th, kv, kg, ka, range_m, a_min, a_max = self._params
        if feedforward_on is not None:
            ka = np.where(feedforward_on, self.acc[1].v2v_accel_gain_s, 0.0)
        n = speed_mps.shape[0]
        v_ref, a_ref, mode = np.empty(n), np.empty(n), np.empty(n, bool)
        self._kernel(v_ref, a_ref, mode, gap_m, leader_speed_mps, leader_accel_mps2,
                     has_leader, speed_mps, accel_mps2, d0, th, kv, kg, ka, range_m,
                     a_min, a_max, self._law_set_mps, set_speed_mps, set_accel_mps2)
        return v_ref, a_ref, mode


def make_shaper(sc: Scenario) -> DemandShaper | None:
    """The ISO 15622 envelope of the egos' demand (``[ego.iso15622]``); None if off."""
    c = sc.ego.iso15622
    if not c.enabled:
        return None
    env = IsoEnvelope(
        accel_max_mps2=c.accel_max_mps2, decel_high_speed_mps2=c.decel_high_speed_mps2,
        decel_low_speed_mps2=c.decel_low_speed_mps2,
        jerk_high_speed_mps3=c.jerk_high_speed_mps3, jerk_low_speed_mps3=c.jerk_low_speed_mps3,
        low_speed_mps=c.low_speed_mps, high_speed_mps=c.high_speed_mps,
        min_time_gap_s=IsoEnvelope().min_time_gap_s,
    )
    own = sc.ego.per_ego.accel_max_mps2  # each car's ACC limit, within the envelope's
    return DemandShaper(env, c.demand_fraction, c.jerk_fraction, accel_fraction=c.accel_fraction,
                        band_mps=sensor_band_mps(sc), catch_up_gain_per_s=catch_up_gain_per_s(sc),
                        accel_max_mps2=np.asarray(own, float) if own else None)


def catch_up_gain_per_s(sc: Scenario) -> float | None:
    """The egos' speed controller's acceleration per m/s of speed error, 1/s, for the
    shaper's tube: the SMC's speed-surface rate ``k1`` (its law asks ``dv_d/dt - k1
    s1``, so a car lagging its demand by ``e`` is asked ``k1 e`` more: measured behind
    the radar, the SMC platoons reached 2.2-2.4 m/s^2 in the recovery after a brake
    without the tube).  None for the PID: its catch-up is no fixed gain (the integral
    state, the derivative on the measurement), its runs comply without a tube, and one
    of ``K_p C1 / M_eq`` (0.75 m/s wide) stalled ``paper_pid`` into a collision."""
    if sc.ego.controller == "smc":
        return float(sc.ego.smc.k1_per_s)
    return None


#: Standard deviations of a sample-to-sample change of the law's desired speed that
#: the shaper takes as the sensor's noise (about 1 in 370 changes of Gaussian noise
#: falls outside 3 of them and is shaped as a step).
NOISE_BAND_SIGMAS = 3.0


def sensor_band_mps(sc: Scenario) -> float | np.ndarray:
    """How far the sensor's noise alone moves the ACC law's desired speed from one
    report to the next, m/s: ``NOISE_BAND_SIGMAS`` standard deviations of the change of
    ``k_v v_l + k_g gap`` between two independent reports, ``sqrt(2 ((k_v s_rr)^2 +
    (k_g s_r)^2))`` (0 for the ideal sensor); one per ego (an array) where
    ``[ego.per_ego]`` gives each its own gains."""
    sensor = sc.ego.sensor
    if sensor.kind == "ideal":
        return 0.0
    params = make_acc(sc)[1]
    kv = np.asarray(params.speed_gain, float)
    kg = np.asarray(params.gap_gain_per_s, float)
    sigma = np.hypot(kv * sensor.range_rate_noise_mps, kg * sensor.range_noise_m)
    band = NOISE_BAND_SIGMAS * np.sqrt(2.0) * sigma
    return float(band) if band.ndim == 0 else band


def make_v2v(sc: Scenario, n: int, rng: np.random.Generator) -> V2VLink:
    """The string's V2V link (index 0 = lead)."""
    v = sc.v2v
    return V2VLink(n, sc.simulation.step_length_s, v.period_s, v.latency_s, v.packet_loss, rng)


class ControlFault(RuntimeError):
    """The plant met a non-finite input (names the vehicle, the time and the signal)."""


class StringControl:
    """The decide phase of a step for the whole string: references, the ACC law with its
    V2V feed-forward, the speed controller and the plant.  No SUMO.

    Parameters
    ----------
    sc : Scenario
    ego_params : VehicleParams
        The egos' (possibly heterogeneous) parameters.
    ids : list of str
        The string, lead first.
    lead_speed_mps : ndarray (n_steps + 1,)
        The lead's profile on the run's time grid (its reference speed).
    set_speed : tuple of ndarray
        The egos' set speed, its rate and its jerk on the run's time grid.
    plant_driven : bool
        The egos run on the HEV plant (else SUMO drives them; only the ACC law's
        outputs are computed, for the record).
    """

    def __init__(self, sc: Scenario, ego_params: VehicleParams, ids: list[str],
                 lead_speed_mps: np.ndarray,
                 set_speed: tuple[np.ndarray, np.ndarray, np.ndarray], *,
                 plant_driven: bool) -> None:
        self._sc = sc
        self._ego_params = ego_params
        self._ids = ids
        self.n_egos = len(ids) - 1
        self.dt_s = sc.simulation.step_length_s
        self._lead_speed = lead_speed_mps
        self._set_speed, self._set_accel, self._set_jerk = set_speed
        self.plant_driven = plant_driven and self.n_egos > 0
        self._acc = make_acc(sc)
        self._acc_law = AccLaw(self._acc, self.n_egos)
        self._shaper = make_shaper(sc) if plant_driven else None
        self.policy = self._acc[0]
        self.plant: Any = None
        self._controller: PlantController | None = None
        self._v2v: V2VLink | None = None
        smc_filter_s = sc.ego.smc.grade_filter_s if sc.ego.controller == "smc" else 0.0
        #: Travel time (s) ahead at which the road sensor reads the grade: the SMC's
        #: grade-filter preview, else one step (the grade rate by a forward difference).
        self.grade_ahead_s = smc_filter_s if smc_filter_s > 0.0 else self.dt_s

    def start(self, state: StringState, speed0_mps: float | np.ndarray,
              rng: np.random.Generator) -> None:
        """After insertion: the plant in equilibrium at ``speed0_mps`` (one speed for
        every ego, or one per ego) on the grade under each ego, the controller, and the
        V2V link (seeded after the route file's draws)."""
        n_ego = self.n_egos
        if self.plant_driven:
            sim = self._sc.simulation
            self.plant = HevPlant(self._ego_params, n_ego, substep_s=sim.plant_substep_s)
            speed0 = np.broadcast_to(np.asarray(speed0_mps, float), (n_ego,)).copy()
            self.plant.reset(speed0, state.grade_rad[1:])
            self._controller = make_controller(self._sc, self._ego_params, n_ego)
        if self._sc.ego.cooperative:
            self._v2v = make_v2v(self._sc, n_ego + 1, rng)
            self._predecessor_index = np.arange(n_ego + 1) - 1

    def references(self, state: StringState, k: int) -> None:
        """What every step records: the lead's reference speed, the egos' desired gaps."""
        state.desired_speed_mps[0] = self._lead_speed[k]
        state.desired_gap_m[1:] = self.policy.desired_gap_m(state.speed_mps[1:])

    def decide(self, state: StringState, k: int) -> None:
        """The egos' references and, on the plant, their control for step ``k -> k + 1``.

        Raises
        ------
        ControlFault
            If the plant meets a non-finite input.
        """
        if not self.n_egos:
            return
        ff_on = None
        if self._v2v is not None:
            # Where the radar leader is a vehicle of the string (the predecessor, or
            # the one ahead of it after a leave) and a message from it has arrived, the
            # acceleration received over V2V replaces the radar's and feeds forward;
            # elsewhere (nothing received yet, every packet lost, a leader from outside
            # the string) the law runs radar-only.  An ego listens to its radar leader
            # where that is of the string, else to its predecessor.
            in_string = state.leader_index >= 0
            source = np.where(in_string, state.leader_index, self._predecessor_index)
            received = self._v2v.step(k, state.accel_mps2, source)
            ff_on = in_string[1:] & self._v2v.valid[1:]
            state.leader_accel_mps2[1:] = np.where(ff_on, received[1:],
                                                   state.leader_accel_mps2[1:])
        ref_v, ref_a, mode = self._acc_law(
            state.sensed_gap_m[1:], state.leader_speed_mps[1:],
            state.leader_accel_mps2[1:], state.sensed_leader[1:], state.speed_mps[1:],
            state.accel_mps2[1:],
            float(self._set_speed[k]), float(self._set_accel[k]), feedforward_on=ff_on,
        )
        ref_j = np.where(mode, 0.0, self._set_jerk[k])
        if self._shaper is not None:
            # The demand inside the ISO 15622 envelope (identity while it is inside).
            ref_v, ref_a, jerk = self._shaper.shape(ref_v, ref_a, state.speed_mps[1:],
                                                    self.dt_s)
            # its jerk feeds forward in speed mode (in gap mode no jerk is fed forward,
            # as without the envelope: a kick of T M j / C1 in u where a limit binds
            # would hand the followers a harder transient)
            ref_j = np.where(mode, 0.0, jerk)
        state.desired_speed_mps[1:] = ref_v
        state.gap_mode[1:] = mode
        if not self.plant_driven:
            return
        plant, controller, dt = self.plant, self._controller, self.dt_s
        assert controller is not None
        grade = state.grade_rad[1:]
        # Grade rate from the road map just ahead (what the car will drive onto).
        ahead = state.grade_ahead_rad[1:]
        u, s1, s2 = controller.step(
            state.speed_mps[1:], ref_v, ref_a, ref_j,
            plant.traction_force_n, plant.accel_mps2, grade,
            (ahead - grade) / self.grade_ahead_s, dt, grade_preview_rad=ahead,
        )
        state.control_u[1:] = u
        state.traction_force_n[1:] = plant.traction_force_n
        state.s1_mps[1:] = s1
        state.s2_n[1:] = s2
        try:
            plant.step(u, grade, dt)
        except NumericalError as exc:
            raise ControlFault(
                f"numerical fault: {self._ids[exc.vehicle + 1]} at t={k * dt:.2f} s: {exc}"
            ) from None
        state.saturated[1:] = plant.saturated

    def ego_parameters(self) -> dict[str, dict[str, float]]:
        """The drawn per-ego parameters, keyed by ego id (for metrics.json)."""
        if not self.plant_driven:
            return {}
        ego_ids = self._ids[1:]
        n = len(ego_ids)
        cols = {name: np.broadcast_to(np.asarray(getattr(self._ego_params, name), float),
                                      (max(n, 1),))
                for name in ("mass_kg", "actuator_lag_s", "actuator_delay_s")}
        return {vid: {name: float(c[i]) for name, c in cols.items()}
                for i, vid in enumerate(ego_ids)}

"""Many HEV followers behind one measured leader at once, without SUMO: the
calibration's model of one car.

A `FollowerBank` holds ``P`` copies of one follower of a replay (the same car, each
with its own ACC-law and actuator parameters: the particles of a swarm) behind the
same leader, that leader's measured speed.  Each step is the co-simulation's own
decide stage (`scenarios.cosim.control.StringControl`: the ACC law, the ISO 15622
shaper, the PID or SMC and the HEV plant) and, with the radar sensor, its radar stage
(`scenarios.cosim.radar.RadarStage`); what SUMO does in a replay is done here the way
SUMO does it on the replay's straight flat one-lane road:

* the leader drives the measured speed exactly (it is far inside its acceleration
  limits) and SUMO moves it by its Euler update, ``x_(k+1) = x_k + v_(k+1) dt``;
* a follower's speed is its plant's (speed mode 0: SUMO realises it), its position
  advances by the same Euler update;
* the gap is the leader's back less the follower's front; the grade is zero;
* the cars start where the route file puts them (`DEPART_POS_DECIMALS`) and the lead
  at the speed it writes (`DEPART_SPEED_DECIMALS`): a string near standstill with a
  string-unstable follower turns a quarter-millimetre into metres.

So a bank of one particle is the SUMO replay of that follower in link mode, up to
rounding and the radar's noise draws (a bank's particles share one noise sequence,
`SharedNoise`, so that their costs differ by their parameters only).
``tests/scenarios/test_calibration.py`` holds the bank against the SUMO run.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from scenarios.config.schema import Scenario, scenario_from_dict
from scenarios.config.sensors import radar_params

#: The parameters of one HEV follower the bank (and the calibration) can vary, in the
#: order of a parameter row; each is a field of ``[ego.per_ego]``.
HEV_PARAMS = ("time_gap_s", "standstill_gap_m", "gap_gain_per_s", "speed_gain",
              "actuator_lag_s", "actuator_delay_s", "accel_max_mps2")


#: Decimals of the route file's ``departPos`` and the lead's ``departSpeed``
#: (`scenarios.cosim.routes.write_routes`): SUMO starts from the rounded values.
DEPART_POS_DECIMALS = 3
DEPART_SPEED_DECIMALS = 4


class SharedNoise:
    """A generator whose normal draws are one column repeated for every vehicle: the
    bank's particles see the same radar noise (common random numbers)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def standard_normal(self, shape: tuple[int, int]) -> np.ndarray:
        rows, n = shape
        return np.repeat(self._rng.standard_normal((rows, 1)), n, axis=1)


def bank_scenario(followers: list[tuple[Scenario, np.ndarray]]) -> Scenario:
    """One scenario for the bank: the first follower's replay with one ego per
    parameter row (columns `HEV_PARAMS`) of every follower, each with its follower's
    initial speed, gap and length, in the order given."""
    from scenarios.config.resolve import ego_length_m

    d = followers[0][0].to_dict()
    e = d["ego"]
    rows, speeds, gaps, lengths = [], [], [], []
    for sc, params in followers:
        r = np.atleast_2d(np.asarray(params, float))
        if r.shape[1] != len(HEV_PARAMS):
            raise ValueError(f"params need {len(HEV_PARAMS)} columns ({', '.join(HEV_PARAMS)})")
        if sc.ego.count != 1 or not sc.ego.initial_gaps_m:
            raise ValueError("a bank copies single followers of a replay (one ego each)")
        if sc.ego.controller != followers[0][0].ego.controller:
            raise ValueError("one controller for the whole bank")
        rows.append(r)
        speeds += list(sc.ego.initial_speeds_mps) * len(r)
        gaps += list(sc.ego.initial_gaps_m) * len(r)
        lengths += list(sc.ego.lengths_per_ego_m or [ego_length_m(sc)]) * len(r)
    allrows = np.vstack(rows)
    e["count"] = len(allrows)
    e["initial_speeds_mps"], e["initial_gaps_m"], e["lengths_per_ego_m"] = speeds, gaps, lengths
    e["per_ego"] = {name: [float(x) for x in allrows[:, j]] for j, name in enumerate(HEV_PARAMS)}
    d["output"] = {"recording": False}
    return scenario_from_dict(d, base_dir=followers[0][0].base_dir)


@dataclasses.dataclass
class BankRun:
    """What a bank's run gives, each ``(n_t, P)`` on the run's grid ``time_s``."""

    time_s: np.ndarray
    speed_mps: np.ndarray
    gap_m: np.ndarray
    #: Whether the run reached the end (a numerical fault of a plant stops all).
    complete: bool


def _lead(sc: Scenario, time_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The replay's lead as SUMO drives it: speed, acceleration and position on the grid."""
    from acc_ctrl.car_following import leader_positions_m
    from scenarios.config.profiles import sample_profile
    from scenarios.config.resolve import initial_lead_speed_mps

    dt = sc.simulation.step_length_s
    v = sample_profile(sc.lead.profile, time_s, sc.base_dir).speed_mps.copy()
    v[0] = float(f"{initial_lead_speed_mps(sc):.{DEPART_SPEED_DECIMALS}f}")  # as SUMO got it
    a = np.concatenate([[0.0], np.diff(v) / dt])
    return v, a, leader_positions_m(v, dt, float(sc.lead.start_pos_m))


def run_bank(followers: list[tuple[Scenario, np.ndarray]]) -> BankRun:
    """Run copies of single followers behind their leads, all in one bank.

    Parameters
    ----------
    followers : list of (Scenario, ndarray (P_j, len(HEV_PARAMS)))
        Each a replay of one follower (`scenarios.replay.build.replay_scenario` with
        one follower; all with the same controller, ``pid`` or ``smc``, step and
        duration) and the parameter rows of its copies (the actuator delay a whole
        number of plant sub-steps).  The bank's columns are the copies in this order.
    """
    from scenarios.config.profiles import sample_profile
    from scenarios.config.resolve import ego_speeds0_mps
    from scenarios.cosim.control import ControlFault, StringControl
    from scenarios.cosim.radar import RadarStage
    from scenarios.cosim.roads import load_road
    from scenarios.cosim.routes import ego_vehicle_params
    from scenarios.cosim.state import StringState

    bank = bank_scenario(followers)
    sim = bank.simulation
    dt = sim.step_length_s
    n_steps = int(round(sim.duration_s / dt))
    time_s = np.arange(n_steps + 1) * dt
    counts = [len(np.atleast_2d(p)) for _, p in followers]
    leads = [_lead(sc, time_s) for sc, _ in followers]
    lead_v, lead_a, lead_x = (np.repeat(np.column_stack([ld[i] for ld in leads]), counts, axis=1)
                              for i in range(3))
    lead_len = np.repeat([float(sc.lead.length_m) for sc, _ in followers], counts)
    rng = np.random.default_rng(sim.seed)
    ego_params = ego_vehicle_params(bank, rng)
    p = bank.ego.count
    ids = ["lead"] + [f"ego{i}" for i in range(p)]
    zeros = np.zeros(n_steps + 1)
    set_speed = (np.full(n_steps + 1, bank.ego.set_speed_mps), zeros, zeros)
    prof = sample_profile(bank.lead.profile, time_s, bank.base_dir)
    control = StringControl(bank, ego_params, ids, prof.speed_mps, set_speed, plant_driven=True)
    state = StringState(p + 1)
    rp = radar_params(bank)
    radar = None if rp is None else RadarStage(
        rp, state, load_road(bank), dt, SharedNoise(rng.spawn(1)[0]),  # type: ignore[arg-type]
        range_m=bank.ego.radar_range_m)
    # the route file's departure positions, as SUMO reads them
    pos = np.array([float(f"{x:.{DEPART_POS_DECIMALS}f}") for x in
                    lead_x[0] - lead_len - np.asarray(bank.ego.initial_gaps_m, float)])
    speed_out = np.full((n_steps + 1, p), np.nan)
    gap_out = np.full((n_steps + 1, p), np.nan)
    range_m = float(bank.ego.radar_range_m)
    complete = True
    speed0 = ego_speeds0_mps(bank)
    predecessor = np.arange(p)  # each ego's string predecessor (as the sensor reports it)
    for k in range(n_steps + 1):
        # the lead of the bank's string (index 0) is not anyone's leader here
        state.pos_m[0] = state.dist_m[0] = 0.0
        state.speed_mps[0] = lead_v[k, 0]
        if k == 0:
            state.speed_mps[1:] = speed0
            control.start(state, speed0, rng)
        plant: Any = control.plant
        state.pos_m[1:] = state.dist_m[1:] = pos
        state.speed_mps[1:] = plant.speed_mps
        state.accel_mps2[1:] = plant.accel_mps2
        gap = lead_x[k] - lead_len - pos
        seen = gap <= range_m
        state.gap_m[1:] = np.where(seen, gap, np.inf)
        state.has_leader[1:] = seen
        state.leader_index[1:] = np.where(seen, predecessor, -1)
        state.leader_speed_mps[1:] = np.where(seen, lead_v[k], 0.0)
        state.leader_accel_mps2[1:] = np.where(seen, lead_a[k], 0.0)
        if radar is not None:
            radar.sense(state, k)
        control.references(state, k)
        speed_out[k] = state.speed_mps[1:]
        gap_out[k] = gap
        if k == n_steps:
            break
        try:
            control.decide(state, k)
        except ControlFault:
            complete = False
            break
        pos = pos + plant.speed_mps * dt
    return BankRun(time_s=time_s, speed_mps=speed_out, gap_m=gap_out, complete=complete)

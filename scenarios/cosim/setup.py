"""Set-up of one run: the road and its network, the time grid, the string, the route
file and the SUMO command.  Bad input raises `ConfigError` here, before SUMO starts."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acc_ctrl.params import VehicleParams
from scenarios.config.controllers import controller_kind
from scenarios.config.profiles import SampledProfile, sample_profile
from scenarios.config.resolve import grade_smoothing_m, initial_lead_speed_mps, lead_start_pos_m
from scenarios.config.schema import Scenario
from scenarios.cosim import sumo_io
from scenarios.cosim.roads import ScenarioNetwork, load_road, network_for
from scenarios.cosim.routes import (
    check_against_road,
    departure_positions_m,
    ego_lengths_m,
    ego_vehicle_params,
    write_routes,
)

#: SUMO options of every run beyond `sumo_io.sumo_command`'s: Euler position updates
#: (the sampled string-stability analysis assumes them).
EXTRA_SUMO_OPTIONS = ("--step-method.ballistic", "false")


@dataclass
class RunSetup:
    """What a run needs before SUMO starts (see `prepare_run`)."""

    sc: Scenario
    net: ScenarioNetwork
    time_s: np.ndarray
    lead_profile: SampledProfile
    set_speed: tuple[np.ndarray, np.ndarray, np.ndarray]
    ids: list[str]
    ego_params: VehicleParams
    lengths_m: np.ndarray
    grade_smoothing_m: float | None
    lead_speed0_mps: float
    plant_driven: bool
    command: list[str]
    rng: np.random.Generator

    @property
    def n_steps(self) -> int:
        return self.time_s.size - 1


def check_fits_road(sc: Scenario) -> None:
    """Every check of `prepare_run` that needs no SUMO and no network: the road file
    reads, the lead stays within the road's speed limit and length, the string starts
    on the road.  `ConfigError` otherwise (``--dry-run`` calls it)."""
    ego_params = ego_vehicle_params(sc, np.random.default_rng(sc.simulation.seed))
    _check_fits(sc, float(load_road(sc).length3d_m), ego_params, initial_lead_speed_mps(sc))


def _check_fits(sc: Scenario, road_length_m: float, ego_params: VehicleParams,
                lead_speed0_mps: float) -> None:
    """The lead within the road's limit and length, the string's start on the road."""
    lead_start = lead_start_pos_m(sc, lead_speed0_mps, float(np.mean(ego_params.length_m)))
    check_against_road(sc, road_length_m, sc.road.speed_limit_mps, lead_start)
    departure_positions_m(sc, ego_params, lead_speed0_mps)


def prepare_run(sc: Scenario, work_dir: Path, *, gui: bool = False) -> RunSetup:
    """Road, network (cached), time grid, profiles, the egos' parameters (seeded), the
    route file in ``work_dir`` and the SUMO command line."""
    sim = sc.simulation
    dt = sim.step_length_s
    n_steps = int(round(sim.duration_s / dt))
    rng = np.random.default_rng(sim.seed)
    net = network_for(sc, load_road(sc))
    time_s = np.arange(n_steps + 1) * dt
    prof = sample_profile(sc.lead.profile, time_s)
    v_lead0 = initial_lead_speed_mps(sc)
    ego_params = ego_vehicle_params(sc, rng)
    _check_fits(sc, float(net.length_m), ego_params, v_lead0)
    route_file = work_dir / "routes.rou.xml"
    ids, _ = write_routes(sc, route_file, net.edge_ids, ego_params, rng, float(net.length_m),
                          v_lead0)
    # The egos' own set speed (speed mode): constant, or the paper's profile.
    if sc.ego.set_speed_profile:
        set_speed = (prof.speed_mps, prof.accel_mps2, prof.jerk_mps3)
    else:
        zeros = np.zeros(n_steps + 1)
        set_speed = (np.full(n_steps + 1, sc.ego.set_speed_mps), zeros, zeros)
    lengths = np.concatenate([[sc.lead.length_m], ego_lengths_m(sc, ego_params)])
    cmd = sumo_io.sumo_command(net.path, route_file, dt, sim.seed, gui=gui,
                               extra=list(EXTRA_SUMO_OPTIONS))
    return RunSetup(
        sc=sc, net=net, time_s=time_s, lead_profile=prof, set_speed=set_speed, ids=ids,
        ego_params=ego_params, lengths_m=lengths, grade_smoothing_m=grade_smoothing_m(sc),
        lead_speed0_mps=v_lead0, plant_driven=controller_kind(sc.ego.controller).plant_driven,
        command=cmd, rng=rng,
    )

"""Set-up of one run: the road and its network, the time grid, the string, the run
directory's SUMO files and the SUMO command.  Bad input raises `ConfigError` here,
before SUMO starts.

The SUMO files a run writes into its directory make it a SUMO configuration of its
own: ``routes.rou.xml``, ``network.net.xml`` (a copy of the cached network) and
``run.sumocfg`` (both by relative path, with every simulation option of the run).
SUMO is started from that file, so ``sumo -c run.sumocfg`` in the directory sets up
the same traffic -- but SUMO alone then drives the lead and the egos with its own
models (`CONFIG_COMMENT`).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acc_ctrl.errors import ConfigError, check_nonnegative
from acc_ctrl.params import VehicleParams
from scenarios.config.controllers import controller_kind
from scenarios.config.profiles import SampledProfile, sample_profile
from scenarios.config.resolve import (
    ego_speeds0_mps,
    grade_smoothing_m,
    initial_lead_speed_mps,
    lead_start_pos_m,
)
from scenarios.config.schema import Scenario
from scenarios.cosim import sumo_io
from scenarios.cosim.roads import ScenarioNetwork, load_road, network_for
from scenarios.cosim.routes import (
    ROAD_START_CLEARANCE_M,
    check_against_road,
    departure_positions_m,
    ego_lengths_m,
    ego_vehicle_params,
    write_routes,
)

#: SUMO options of every run beyond `sumo_io.simulation_options`': Euler position
#: updates (the sampled string-stability analysis assumes them).
EXTRA_SUMO_OPTIONS = (("step-method.ballistic", "false"),)
#: At the top of ``run.sumocfg`` (no double hyphen: it is an XML comment).
CONFIG_COMMENT = (
    "Written by hev-acc run: this run's traffic for SUMO's own tools (sumo, sumo-gui, "
    "netedit); paths are relative to this file. During the run, hev-acc set over TraCI "
    "the lead's speed (its profile), the speeds of plant-driven egos (the HEV plant under "
    "PID or SMC) and any cut-in. Replayed from this file alone, SUMO drives those cars "
    "with its own car-following models: the same network, vehicles, seed and options, not "
    "the run's numbers (timeseries.parquet holds those). SUMO's outputs are options of the "
    "run's command, not of this file, so a replay never overwrites them; to record a "
    "replay, give one on the command line (fcd-output replay.xml)."
)
#: sumo-gui's view (`gui_view`): the string vehicles it shows around the tracked first
#: ego at the start (the lead and ego1, ego2), the margin on that, the least span.
GUI_VIEW_VEHICLES = 4
GUI_VIEW_MARGIN = 1.2
GUI_VIEW_MIN_SPAN_M = 50.0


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
    #: Each ego's speed at t = 0 (m/s): the lead's, or ``ego.initial_speeds_mps``.
    ego_speeds0_mps: np.ndarray | None = None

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
    if sc.traffic.enabled:  # mixed traffic: the population fits, no ego leaves the road
        from scenarios.cosim.routes import ROAD_END_MARGIN_M
        from scenarios.cosim.traffic import check_egos_stay, ego_slots, population

        pos, _ = population(sc, lead_speed0_mps)
        front = float(pos[ego_slots(sc)[0]]) if sc.ego.count else 0.0
        check_egos_stay(sc, road_length_m, front, ROAD_END_MARGIN_M)
        return
    departure_positions_m(sc, ego_params, lead_speed0_mps)
    ramp = sc.road.on_ramp
    if ramp.enabled:  # the ramp on the road (`sumo_nets.netbuild` checks it again)
        from scenarios.cosim.ramp import check_ramp_on_road

        check_ramp_on_road(sc, road_length_m)
    if ramp.enabled and lead_start > ramp.at_m - ROAD_START_CLEARANCE_M:
        raise ConfigError("road.on_ramp.at_m", ramp.at_m,
                          f"the string must start before the ramp (the lead at "
                          f"{lead_start:.0f} m)")


def prepare_run(sc: Scenario, work_dir: Path, *, gui: bool = False,
                gui_delay_ms: float | None = None) -> RunSetup:
    """Road, network (cached), time grid, profiles, the egos' parameters (seeded), the
    SUMO files in ``work_dir`` (route file, network copy, ``run.sumocfg``) and the SUMO
    command line (with SUMO's outputs of ``output.sumo`` into ``work_dir``).

    ``gui`` needs a display (`sumo_io.check_display`); ``gui_delay_ms`` (sumo-gui's
    ``--delay``, >= 0) needs ``gui``.
    """
    if gui_delay_ms is not None:
        if not gui:
            raise ConfigError("gui_delay_ms", gui_delay_ms, "needs gui (sumo-gui)")
        check_nonnegative("gui_delay_ms", gui_delay_ms)
    if gui:
        sumo_io.check_display()
    sim = sc.simulation
    dt = sim.step_length_s
    n_steps = int(round(sim.duration_s / dt))
    rng = np.random.default_rng(sim.seed)
    net = network_for(sc, load_road(sc))
    time_s = np.arange(n_steps + 1) * dt
    prof = sample_profile(sc.lead.profile, time_s, sc.base_dir)
    v_lead0 = initial_lead_speed_mps(sc)
    ego_params = ego_vehicle_params(sc, rng)
    _check_fits(sc, float(net.length_m), ego_params, v_lead0)
    route_file = work_dir / sumo_io.ROUTE_FILE
    ids, _ = write_routes(sc, route_file, net.edge_ids, ego_params, rng, float(net.length_m),
                          v_lead0)
    # The egos' own set speed (speed mode): constant, or the paper's profile.
    if sc.ego.set_speed_profile:
        set_speed = (prof.speed_mps, prof.accel_mps2, prof.jerk_mps3)
    else:
        zeros = np.zeros(n_steps + 1)
        set_speed = (np.full(n_steps + 1, sc.ego.set_speed_mps), zeros, zeros)
    lengths = np.concatenate([[sc.lead.length_m], ego_lengths_m(sc, ego_params)])
    config = write_sumo_files(sc, net, work_dir, n_steps)
    cmd = sumo_io.sumo_command(config, gui=gui, gui_delay_ms=gui_delay_ms,
                               outputs=sc.output.sumo)
    if sc.traffic.enabled:  # SUMO's record of every lane change, read after the run
        from scenarios.cosim.traffic import LANE_CHANGE_OUTPUT

        cmd += ["--lanechange-output", str(work_dir / LANE_CHANGE_OUTPUT)]
    return RunSetup(
        sc=sc, net=net, time_s=time_s, lead_profile=prof, set_speed=set_speed, ids=ids,
        ego_params=ego_params, lengths_m=lengths, grade_smoothing_m=grade_smoothing_m(sc),
        lead_speed0_mps=v_lead0, plant_driven=controller_kind(sc.ego.controller).plant_driven,
        command=cmd, rng=rng, ego_speeds0_mps=ego_speeds0_mps(sc),
    )


def write_sumo_files(sc: Scenario, net: ScenarioNetwork, work_dir: Path, n_steps: int) -> Path:
    """The network copy and ``run.sumocfg`` in ``work_dir`` (next to the route file);
    returns the configuration's path.

    The network is copied, never linked: the cache may be rebuilt or cleaned, and a
    run directory must not change with it.  ``end`` is the run's last SUMO step plus
    one (SUMO steps while its time is below ``end``): the run's first SUMO step, at
    0 s, inserts the string, and its row k is SUMO's step at k times the step.
    """
    dt = sc.simulation.step_length_s
    shutil.copyfile(net.path, work_dir / sumo_io.NETWORK_FILE)
    extra = EXTRA_SUMO_OPTIONS
    if sc.traffic.enabled:  # mixed traffic: the throughput loops
        from scenarios.cosim.traffic import write_detectors

        add = write_detectors(sc, work_dir, net.edge_ids, net.edge_starts_m)
        extra = (*extra, ("additional-files", add.name))
    options = sumo_io.simulation_options(dt, sc.simulation.seed, (n_steps + 1) * dt,
                                         extra=extra)
    return sumo_io.write_config(work_dir / sumo_io.CONFIG_FILE, options, comment=CONFIG_COMMENT)


def gui_view(ids: list[str], pos_m: np.ndarray, lengths_m: np.ndarray) -> tuple[str, float]:
    """What sumo-gui shows: the vehicle it tracks and the span of its view, m.

    The view tracks the first ego (the lead if there is none) and its shorter side
    spans the lead ahead and the next two egos behind at the start: twice the largest
    distance from the tracked car's front to the front of one of them plus that car's
    length, plus 20 %, at least 50 m.  ``pos_m`` are the string's lane positions (front
    bumpers, lead first) and ``lengths_m`` its lengths.
    """
    tracked = 1 if len(ids) > 1 else 0
    shown = [i for i in range(min(len(ids), GUI_VIEW_VEHICLES)) if i != tracked]
    reach_m = max((abs(float(pos_m[i] - pos_m[tracked])) + float(lengths_m[i]) for i in shown),
                  default=0.0)
    return ids[tracked], max(GUI_VIEW_MIN_SPAN_M, 2.0 * reach_m * GUI_VIEW_MARGIN)

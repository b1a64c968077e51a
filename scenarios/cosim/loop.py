"""The co-simulation loop: SUMO drives the lead and the traffic, our HEV plant the egos.

A step reads like its diagram, and values flow one way through it::

    sensor.read -> road.sense -> radar.sense -> control.references   (what holds at t_k)
    control.decide -> actuator.act                         (the step t_k -> t_k+1)
    recorder.record (+ background samples)                 (row k)
    cut_in.on_step -> manoeuvres.on_step -> SUMO step -> collisions   (advance)

* `SumoSensor` makes every read-side SUMO call: the lead, the list of vehicles on the
  string's lane (the egos' radar leaders where the next vehicle on the lane is the
  string predecessor), ``getLeader`` only for egos with another vehicle ahead on the
  lane; lane position, speed and acceleration of SUMO-driven egos and of leaders from
  outside the string.  Plant-driven egos' positions follow SUMO's own Euler update
  of the plant's speed (checked against SUMO's every second, like the speeds);
  `leaders` matches leaders to the string (pure numpy).
* `RadarStage` (``ego.sensor.kind = "radar"``) turns the true gap and leader speed into
  each ego's radar reports and its estimate of the leader's acceleration
  (`acc_ctrl.radar`); with the ideal sensor the ACC law reads the truth.
* `StringControl` runs the ACC law (constant time gap, with V2V feed-forward in the
  cooperative mode), PID or SMC and the HEV plant for the whole string at once, on
  the grade under each car (`RoadSensor`, from the road map, averaged over the car).
* `SumoActuator` makes every write: the lead follows its profile under SUMO's default
  speed mode (SUMO keeps it safe); plant-driven egos run in speed mode 0 with lane
  changes off, so the speed SUMO realises is the plant's.
* `Recorder` keeps the rows, the background samples and the egos' energy.
* `Manoeuvres` (``[[manoeuvre]]``, `scenarios.cosim.manoeuvres`): a leaver, or the
  whole string back to front, is asked to change lane under SUMO's lane-change model;
  during a string's lane change the front-most ego across reads its predecessor in
  the old lane, during a join the joiner and the ego behind its place read each other
  across the lanes (`Manoeuvres.sense`); the events go into the run's list.
* Egos under ``sumo-acc``, ``sumo-cacc``, ``idm`` or ``krauss`` are driven by SUMO's own
  models and only read.  Collisions come from ``simulation.getCollisions()`` and are
  counted (`CollisionLog`), never teleported away.
* Mixed traffic (``[traffic]``, `scenarios.cosim.traffic`): the same step for egos
  spread among human drivers; the sensor reads each ego's route position and its
  leader from SUMO (`sensor.Spread`), the ACC law sees the ends of the dropped lanes
  from the map (`sensor.apply_lane_ends`), the egos keep SUMO's lane changes, and
  SUMO's loop detectors and lane-change record are read into ``RunData.traffic`` at
  the end.

SIGINT, SIGTERM and SIGHUP are held for the SUMO session and end the loop between
two steps (SUMO is closed in step, then the signal is delivered).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.config.schema import Scenario
from scenarios.config.sensors import radar_params
from scenarios.cosim import sumo_io
from scenarios.cosim.actuator import SumoActuator
from scenarios.cosim.clock import StageClock
from scenarios.cosim.control import ControlFault, StringControl
from scenarios.cosim.events import CollisionLog, CutIn
from scenarios.cosim.manoeuvres import GUIDED_KINDS, Manoeuvres
from scenarios.cosim.radar import RadarStage
from scenarios.cosim.recorder import LoopEnd, Recorder, RunData
from scenarios.cosim.roads import RoadSensor
from scenarios.cosim.routes import EGO_MIN_GAP_M, ego_min_gaps_m
from scenarios.cosim.sensor import SumoSensor
from scenarios.cosim.setup import RunSetup, gui_view, prepare_run
from scenarios.cosim.state import StringState

__all__ = ["RunData", "run_cosim"]

#: The progress bar advances in steps of this many simulation steps.
PROGRESS_EVERY = 10


class _Sumo:
    """The simulation clock: SUMO's steps, their wall time, the SUMO time reached."""

    def __init__(self, conn: Any) -> None:
        self._step = conn.simulation.step
        self.wall_s = 0.0
        self.time_s = 0.0  # SUMO's time, for fault reports

    def step(self, to_time_s: float) -> None:
        t0 = time.perf_counter()
        self._step()
        self.wall_s += time.perf_counter() - t0
        self.time_s = to_time_s


@dataclass
class _Pipeline:
    """The pieces of a step (see the module docstring)."""

    run: RunSetup
    sumo: _Sumo
    sensor: SumoSensor
    actuator: SumoActuator
    state: StringState
    road: RoadSensor
    radar: RadarStage | None  # None: the ideal sensor
    control: StringControl
    recorder: Recorder
    cut_in: CutIn
    collisions: CollisionLog
    manoeuvres: Manoeuvres
    lane_ends: bool = False  # mixed traffic: the ACC law sees the dropped lanes' ends
    ramp: Any = None  # an on-ramp: its merges (`scenarios.cosim.ramp.RampMerges`)


def run_cosim(
    sc: Scenario,
    work_dir: Path,
    *,
    gui: bool = False,
    gui_delay_ms: float | None = None,
    use_traci: bool = False,
    progress: bool = True,
    step_hook: Any = None,
    on_loop_end: Callable[[LoopEnd], None] | None = None,
    shared_buffers: bool = False,
) -> RunData:
    """Run one scenario in SUMO; return the collected arrays (never raises for SUMO faults).

    A SUMO failure mid-run ends the loop: the data up to that step is returned with
    ``complete=False`` and the error text.  Bad input raises `ConfigError` before SUMO
    starts.  ``work_dir`` receives the run's SUMO files (`prepare_run`) and SUMO's own
    outputs (``output.sumo``).  ``gui`` runs sumo-gui over traci: once the string is
    inserted its view tracks the first ego, zoomed on the string (`gui_view`), and
    nothing else is asked of it per step; ``gui_delay_ms`` is sumo-gui's ``--delay``.
    ``step_hook(k, conn)``, if given, is called after every SUMO step (tests use it to
    remove vehicles, insert cars, make SUMO raise mid-run or take sumo-gui screenshots).
    ``on_loop_end(view)``, if given, is called once SUMO is closed, before the run's
    finish (the powertrain, the 3-D positions), with what the loop recorded
    (`scenarios.cosim.recorder.LoopEnd`): the writer starts the figures with it.
    ``shared_buffers``: the recorder's buffers in shared memory, for output workers to
    map (`scenarios.cosim.shared_buffers`); the same values.
    """
    t_wall0 = time.perf_counter()
    clock = StageClock()
    with clock.stage("setup_s"):
        run = prepare_run(sc, work_dir, gui=gui, gui_delay_ms=gui_delay_ms)
    with clock.stage("sumo_import_s"):  # the first import of libsumo (~0.2 s), traci
        errors = sumo_io.sumo_exceptions()
    error: str | None = None
    loop_s = 0.0
    events: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    with sumo_io.session(run.command, use_traci=use_traci or gui) as (conn, held):
        p = _pipeline(run, conn, events, traci=use_traci or gui, shared=shared_buffers)
        clock.add("sumo_start_s", time.perf_counter() - t_start)
        try:
            with clock.stage("insertion_s"):
                _insert(p)
                if gui:
                    sumo_io.follow_in_gui(conn, *gui_view(run.ids, p.state.pos_m,
                                                          run.lengths_m))
            t_loop0 = time.perf_counter()
            _loop(p, held, None if step_hook is None else lambda k: step_hook(k, conn),
                  _progress_bar(run, progress))
            loop_s = time.perf_counter() - t_loop0
        except errors as exc:
            error = f"SUMO error at t={p.sumo.time_s:.2f} s: {sumo_io.one_line(exc)}"
        except (sumo_io.SumoError, ControlFault) as exc:
            error = str(exc)
        t_close = time.perf_counter()
    clock.add("sumo_close_s", time.perf_counter() - t_close)
    traffic = _traffic_records(run, work_dir)
    clock.add("loop_s", loop_s)
    clock.add("sumo_step_s", p.sumo.wall_s)
    rec = p.recorder
    if on_loop_end is not None:
        on_loop_end(rec.loop_end(sc, run.ids, events=events, lengths_m=run.lengths_m,
                                 traffic=traffic))
    n_done = rec.rows_done + rec.first_step
    t_finish = time.perf_counter()
    data = rec.finish(
        sc, run.ids, run.net, collisions=p.collisions.events, n_steps_done=n_done,
        complete=error is None and n_done == run.n_steps + 1, error=error,
        wall_time_s=time.perf_counter() - t_wall0, sumo_time_s=p.sumo.wall_s, events=events,
        speed_mismatch_mps=rec.speed_mismatch_mps,
        position_mismatch_m=p.sensor.position_mismatch_m, loop_time_s=loop_s,
        ego_parameters=p.control.ego_parameters(), lengths_m=run.lengths_m,
        timings_s=clock.seconds, traffic=traffic,
    )
    clock.add("finish_s", time.perf_counter() - t_finish)  # data.timings_s is clock.seconds
    return data


def _loop(p: _Pipeline, held: list[int], hook: Any, bar: Any) -> None:
    """Steps 0..n: read, decide, act, record, advance (the module docstring's diagram)."""
    dt, n_steps = p.run.sc.simulation.step_length_s, p.run.n_steps
    lead_speed = p.run.lead_profile.speed_mps
    state, control, recorder = p.state, p.control, p.recorder
    for k in range(n_steps + 1):
        p.sensor.read(state, control.plant)
        if p.ramp is not None:  # an on-ramp: its merges, and its gate
            p.ramp.on_step(k * dt, state, p.sensor, p.actuator)
        p.road.sense(state)
        if p.radar is not None:
            p.radar.sense(state, k)
        if p.lane_ends:  # mixed traffic: the ends of the dropped lanes, from the map
            _lane_ends(p, state)
        if p.manoeuvres.senses:  # a lane change or a join: egos follow across lanes
            p.manoeuvres.sense(state, copy_truth=p.radar is None)
        control.references(state, k)
        if control.plant_driven and k > 0 and recorder.wants_check(k):
            recorder.check_realised(p.sensor.realised_speeds_mps(), state.speed_mps[1:])
        last = k == n_steps
        if not last:
            control.decide(state, k)
            p.actuator.act(float(lead_speed[k + 1]), control.plant)
        recorder.record(k, state, decided=not last)
        if recorder.wants_background(k):
            recorder.record_background(k, k * dt, p.sensor.background())
        if last:
            break
        p.cut_in.on_step(k * dt, state, p.sensor, p.actuator)
        if p.manoeuvres.active:
            p.manoeuvres.on_step(k * dt, p.sensor, p.actuator)
        p.sumo.step((k + 1) * dt)
        p.collisions.update(p.sensor.collisions(), (k + 1) * dt)
        if hook is not None:
            hook(k)  # fault injection and instrumentation (tests)
        if bar is not None and k % PROGRESS_EVERY == 0:
            bar.update(PROGRESS_EVERY)
        if held:
            raise sumo_io.StopRequested()
    if bar is not None:
        bar.close()


def _lane_ends(p: _Pipeline, state: StringState) -> None:
    """Mixed traffic: the sensed leader (the radar's reports, or with the ideal sensor
    a copy of the truth), then the ends of the dropped lanes (`apply_lane_ends`)."""
    from scenarios.cosim.sensor import apply_lane_ends

    if p.radar is None:
        state.sensed_gap_m[:] = state.gap_m
        state.sensed_leader[:] = state.has_leader
    ego = p.run.sc.ego
    apply_lane_ends(state, p.sensor.lane_end_gap_m, ego.standstill_gap_m, ego.time_gap_s)


def _traffic_records(run: RunSetup, work_dir: Path) -> dict[str, Any] | None:
    """Mixed traffic: SUMO's detector counts and lane changes (its files are complete
    once SUMO is closed), with what the measures need of the network."""
    sc = run.sc
    if not sc.traffic.enabled:
        return None
    from scenarios.cosim.traffic import (
        DETECTOR_OUTPUT,
        LANE_CHANGE_OUTPUT,
        read_detectors,
        read_lane_changes,
    )

    return {"detectors": read_detectors(work_dir / DETECTOR_OUTPUT),
            "lane_changes": read_lane_changes(work_dir / LANE_CHANGE_OUTPUT),
            "lane_end_m": run.net.edge_lengths_m[0]}


def _ego_min_gap_m(run: RunSetup) -> float | np.ndarray:
    """SUMO's minGap of the egos, m (one per ego where SUMO's models drive them with
    their own vTypes): what the sensor adds back to ``getLeader``'s gaps."""
    if run.sc.traffic.enabled:
        from scenarios.cosim.traffic import ego_sumo_min_gap_m

        return ego_sumo_min_gap_m(run.sc)
    if run.sc.road.on_ramp.enabled and run.plant_driven:
        from scenarios.cosim.ramp import ego_sumo_min_gap_m as ramp_min_gap_m

        return ramp_min_gap_m(run.sc)
    return EGO_MIN_GAP_M if run.plant_driven else ego_min_gaps_m(run.sc)


def _spread(run: RunSetup) -> Any:
    """The sensor's `Spread` in mixed traffic and with an on-ramp, else None."""
    from scenarios.cosim.sensor import Spread

    net = run.net
    if run.sc.road.on_ramp.enabled:  # no lane of the route ends ahead of an ego
        from sumo_nets.netbuild import RAMP_EDGE_ID

        return Spread(tuple(net.edge_ids), net.edge_starts_m, net.edge_lengths_m,
                      run.sc.road.lanes, ramp_edge_id=RAMP_EDGE_ID,
                      ramp_start_m=float(net.ramp_start_m or 0.0),
                      junction_starts_m=net.junction_starts_m)
    if not run.sc.traffic.enabled:
        return None
    return Spread(tuple(net.edge_ids), net.edge_starts_m, net.edge_lengths_m,
                  run.sc.traffic.lanes_after_drop)


def _pipeline(run: RunSetup, conn: Any, events: list[dict[str, Any]], *, traci: bool,
              shared: bool = False) -> _Pipeline:
    """The pieces of a run's step, wired to a SUMO connection."""
    from acc_ctrl.params import PRIUS_POWERTRAIN
    from acc_ctrl.powertrain import Powertrain

    sc = run.sc
    dt = sc.simulation.step_length_s
    control = StringControl(sc, run.ego_params, run.ids, run.lead_profile.speed_mps,
                            run.set_speed, plant_driven=run.plant_driven)
    # Background samples and the checks of SUMO's realised speeds and positions: every
    # this many steps.
    every = max(1, int(round(sc.output.background_every_s / dt)))
    powertrain = Powertrain(PRIUS_POWERTRAIN, control.n_egos) if control.plant_driven else None
    state = StringState(len(run.ids))
    radar = _radar(run, state)
    lane_ends = sc.traffic.enabled and control.plant_driven
    guided = any(m.kind in GUIDED_KINDS for m in sc.manoeuvre)  # `Manoeuvres.sense`
    if (lane_ends or guided) and radar is None:  # the sensed leader apart from the true one
        state.sensed_gap_m = np.full(state.n, np.inf)
        state.sensed_leader = np.zeros(state.n, dtype=bool)
    return _Pipeline(
        run=run, sumo=_Sumo(conn),
        sensor=SumoSensor(
            conn, run.ids, plant_driven=run.plant_driven,
            ego_min_gap_m=_ego_min_gap_m(run),
            radar_range_m=sc.ego.radar_range_m, normalise_leaders=traci,
            read_leader_accel=radar is None, step_s=dt, check_every=every,
            spread=_spread(run)),
        actuator=SumoActuator(conn, run.ids), state=state,
        road=RoadSensor(run.net, run.lengths_m, run.grade_smoothing_m, control.grade_ahead_s,
                        with_ahead=run.plant_driven),
        radar=radar, control=control,
        recorder=Recorder(
            run.time_s, len(run.ids), first_step=int(round(sc.simulation.warmup_s / dt)),
            background_every=every,
            powertrain=powertrain, shared=shared),
        cut_in=CutIn(sc, run.ids, events), collisions=CollisionLog(),
        manoeuvres=Manoeuvres(sc, run.ids, events, sc.simulation.duration_s, run.lengths_m),
        lane_ends=lane_ends, ramp=_ramp(run, events),
    )


def _ramp(run: RunSetup, events: list[dict[str, Any]]) -> Any:
    """An on-ramp run's merge finder (`scenarios.cosim.ramp.RampMerges`), else None."""
    if not run.sc.road.on_ramp.enabled:
        return None
    from scenarios.cosim.ramp import RampMerges

    return RampMerges(run.sc, run.ids, events, run.net.edge_starts_m[1])


def _radar(run: RunSetup, state: StringState) -> RadarStage | None:
    """The egos' radars (``ego.sensor.kind = "radar"``, plant-driven egos: SUMO's own
    models perceive by themselves); None for the ideal sensor.  The noise comes from a
    child of the run's seeded generator, so the draws of the V2V link stay as they were."""
    params = radar_params(run.sc)
    if params is None or not run.plant_driven or len(run.ids) < 2:
        return None
    return RadarStage(params, state, run.net.road, run.sc.simulation.step_length_s,
                      run.rng.spawn(1)[0], range_m=run.sc.ego.radar_range_m)


def _insert(p: _Pipeline) -> None:
    """The first SUMO step inserts everything departing at t = 0; then the egos are
    handed to the plant, which starts in equilibrium on the grade under each car."""
    p.sumo.step(0.0)
    present = set(p.sensor.vehicle_ids())
    missing = [v for v in p.run.ids if v not in present]
    if missing:
        raise sumo_io.SumoError(
            f"vehicles not inserted at t=0: {', '.join(missing[:5])} "
            "(positions overlap or off the road?)")
    p.actuator.take_control(p.run.plant_driven,
                            ego_lane_changes=p.run.sc.traffic.enabled)
    p.state.pos_m[:] = p.sensor.lane_positions_m()
    p.road.sense(p.state)
    # Each ego's own initial speed (``ego.initial_speeds_mps``; else all the lead's).
    speed0 = (p.run.ego_speeds0_mps if p.run.sc.ego.initial_speeds_mps
              else p.run.lead_speed0_mps)
    p.control.start(p.state, speed0, p.run.rng)


def _progress_bar(run: RunSetup, progress: bool) -> Any:
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=run.n_steps, unit="step", desc=run.sc.name, leave=False, mininterval=0.5)

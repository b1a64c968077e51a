"""The co-simulation loop: SUMO drives the lead and the traffic, our HEV plant the egos.

Per step (``simulation.step_length_s``), for every ego under ``pid``/``smc``:

1. read the radar leader (``getLeader``, clipped to the radar range) and the lane
   position (``getLanePosition``) from SUMO: two calls per ego (plus ``getSpeed`` /
   ``getAcceleration`` only when the leader is not one of our egos);
2. the ACC law (constant time gap) gives the desired speed; the speed controller
   gives ``u``; the plant integrates one step on the grade under the car, smoothed
   over the vehicle length -- all vectorised over the string;
3. ``setSpeed`` imposes the plant's speed on SUMO (speed mode 0: SUMO's safety
   checks are off for the egos only; lane changes off), so the speed SUMO realises is
   the plant's.

The lead follows its profile with ``setSpeed`` under SUMO's default speed mode (SUMO
keeps it safe).  Egos under ``sumo-acc``, ``sumo-cacc``, ``idm`` or ``krauss`` are
driven by SUMO's own car-following models and only read.  Collisions come from
``simulation.getCollisions()`` and are counted, never teleported away.  Outputs are
collected in preallocated arrays and turned into a tidy table at the end.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from acc_ctrl.errors import ConfigError
from acc_ctrl.params import VehicleParams
from scenarios.config.controllers import controller_kind
from scenarios.config.profiles import SampledProfile, sample_profile
from scenarios.config.resolve import (
    delay_bounds_s,
    grade_smoothing_m,
    initial_gap_m,
    initial_lead_speed_mps,
    lead_start_pos_m,
)
from scenarios.config.schema import Scenario, vehicle_params

# vClass of the lead and egos when the platoon lane is reserved for them.
PLATOON_VCLASS = "custom1"
EGO_MIN_GAP_M = 0.5  # SUMO's minGap of plant-driven egos (the ACC law owns the spacing)
SUMO_INSERTION_SLACK_M = 0.5  # extra initial gap for SUMO-driven egos, see write_routes
SUMO_DEFAULT_MIN_GAP_M = 2.5  # the lead's minGap (SUMO's default): getLeader leaves it out
PT_BLOCK_STEPS = 10  # the powertrain integrates buffered rows in blocks (no feedback)


@dataclass
class RunData:
    """Everything a run produced, in arrays (string vehicles: lead first, then egos)."""

    scenario: Scenario
    time_s: np.ndarray
    vehicle_ids: list[str]
    signals: dict[str, np.ndarray]  # name -> (n_steps, n_string)
    background: dict[str, np.ndarray]  # tidy columns for background vehicles
    collisions: list[dict[str, Any]]
    n_steps_done: int
    complete: bool
    error: str | None
    wall_time_s: float
    sumo_time_s: float
    energy: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    road_xyz: np.ndarray | None = None
    speed_mismatch_mps: float = 0.0  # max |SUMO speed - plant speed|, sampled each second
    loop_time_s: float = 0.0  # wall time of the stepping loop alone (no set-up, no outputs)
    # Per plant-driven ego: the drawn mass_kg, actuator_lag_s, actuator_delay_s.
    ego_parameters: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def ego_ids(self) -> list[str]:
        return self.vehicle_ids[1:]


SIGNALS = (
    "x_m", "y_m", "z_m", "pos_m", "speed_mps", "accel_mps2", "gap_m", "desired_gap_m",
    "desired_speed_mps", "grade_pct", "control_u", "traction_force_n", "s1", "s2",
    "soc", "gap_mode", "leader_speed_mps", "saturated",
)


def _ego_vehicle_params(sc: Scenario, rng: np.random.Generator) -> VehicleParams:
    """Per-ego parameters: the nominal vehicle, spread by ``[ego.heterogeneity]``."""
    base = vehicle_params(sc)
    n = max(sc.ego.count, 1)
    het = sc.ego.heterogeneity
    mass = np.full(n, float(base.mass_kg))
    lag = np.full(n, float(base.actuator_lag_s))
    delay = np.full(n, float(base.actuator_delay_s))
    if het.mass_rel_std > 0:
        mass = mass * (1.0 + het.mass_rel_std * np.clip(rng.standard_normal(n), -3, 3))
    if het.lag_rel_std > 0:
        lag = lag * (1.0 + het.lag_rel_std * np.clip(rng.standard_normal(n), -3, 3))
    bounds = delay_bounds_s(sc)
    if bounds is not None:
        h = sc.simulation.plant_substep_s
        # Sub-step multiples inside the bounds (round() could step outside them).
        lo = math.ceil(bounds[0] / h - 1e-9)
        hi = math.floor(bounds[1] / h + 1e-9)
        if hi < lo:
            raise ConfigError(
                "ego.heterogeneity.delay_max_s", bounds[1],
                f"no multiple of plant_substep_s ({h} s) in [delay_min_s, delay_max_s]",
            )
        delay = rng.integers(lo, hi + 1, size=n) * h
    meq_ratio = float(base.equivalent_mass_kg) / float(base.mass_kg)
    out = base.broadcast(n)
    return dataclasses.replace(
        out, mass_kg=mass, equivalent_mass_kg=mass * meq_ratio, actuator_lag_s=lag,
        actuator_delay_s=delay,
    )


# ------------------------------------------------------------------------------ routes
def write_routes(
    sc: Scenario,
    path: Path,
    edges: list[str],
    ego_params: VehicleParams,
    rng: np.random.Generator,
    road_length_m: float,
    lead_speed0_mps: float,
) -> tuple[list[str], np.ndarray]:
    """Write the SUMO route file; return the string ids and their departure positions."""
    root = ET.Element("routes")
    lanes = sc.road.lanes
    lead = sc.lead
    vclass = PLATOON_VCLASS if sc.road.reserved_lane else "passenger"
    ET.SubElement(
        root, "vType", id="lead", vClass=vclass, sigma="0", accel=f"{lead.accel_mps2}",
        decel=f"{lead.decel_mps2}", emergencyDecel=f"{lead.emergency_decel_mps2}",
        length=f"{lead.length_m}", maxSpeed="70", speedFactor="1", color="1,0,0",
    )
    kind = controller_kind(sc.ego.controller)
    ego = sc.ego
    ego_len = round(float(np.mean(ego_params.length_m)), 3)
    common = dict(vClass=vclass, length=f"{ego_len}", maxSpeed="70", speedFactor="1")
    if kind.plant_driven:
        # SUMO only moves these: the plant owns speed, SUMO's safety model is disabled.
        ET.SubElement(
            root, "vType", id="ego", sigma="0", accel="20", decel="20", emergencyDecel="20",
            minGap=f"{EGO_MIN_GAP_M}", color="0,0.6,1", tau=f"{sc.simulation.step_length_s}",
            **common,
        )
    else:
        model = kind.sumo_model
        attrs = dict(
            carFollowModel=model, tau=f"{ego.time_gap_s}", minGap=f"{ego.standstill_gap_m}",
            sigma="0", color="0,0.8,0.3", **kind.vtype, **common,
        )
        if model == "CACC":
            attrs["tauCACCToACC"] = f"{ego.time_gap_s}"
        ET.SubElement(root, "vType", id="ego", **attrs)
    bg = sc.background
    ET.SubElement(
        root, "vType", id="bg", vClass="passenger", sigma=f"{bg.sigma}",
        speedFactor=f"normc({bg.speed_factor_mean},{bg.speed_factor_std},0.5,1.6)",
        color="0.6,0.6,0.6",
    )
    ET.SubElement(root, "vType", id="cutter", vClass="passenger", sigma="0", color="1,0.5,0")
    ET.SubElement(root, "route", id="road", edges=" ".join(edges))

    v0 = lead_speed0_mps
    ids = ["lead"]
    gap0 = initial_gap_m(sc, v0)
    if not kind.plant_driven:
        # SUMO refuses to insert a car-following model at exactly its equilibrium gap
        # (rounding makes the insertion speed look unsafe); a small slack avoids it.
        gap0 += SUMO_INSERTION_SLACK_M
    start = lead_start_pos_m(sc, v0, float(np.mean(ego_params.length_m)))
    pos = [start]
    front = start
    prev_len = lead.length_m
    for i in range(ego.count):
        front = front - prev_len - gap0
        ids.append(f"ego{i}")
        pos.append(front)
        prev_len = float(np.asarray(ego_params.length_m).reshape(-1)[i % max(ego.count, 1)])
    if ego.count and pos[-1] - prev_len < 1.0:
        raise ConfigError(
            "lead.start_pos_m", lead.start_pos_m,
            f"too close to the road start for {ego.count} egos "
            f"(needs >= {start - pos[-1] + prev_len + 1:.0f} m)",
        )

    lane_s = str(lead.lane)
    vehicles: list[tuple[float, ET.Element]] = []
    for vid, p in zip(ids, pos, strict=False):
        el = ET.Element(
            "vehicle", id=vid, type="lead" if vid == "lead" else "ego", route="road", depart="0",
            departPos=f"{p:.3f}", departSpeed=f"{v0:.4f}", departLane=lane_s,
        )
        vehicles.append((0.0, el))
    # Background: seeded positions on the other lanes around the string.
    other_lanes = [k for k in range(lanes) if k != lead.lane] or [lead.lane]
    if bg.count:
        bg_start = max(5.0, pos[-1] - 0.25 * bg.spread_m)
        bg_stop = min(road_length_m - 50.0, bg_start + bg.spread_m + (pos[0] - pos[-1]))
        per_lane = np.array_split(np.arange(bg.count), len(other_lanes))
        k = 0
        for lane, members in zip(other_lanes, per_lane, strict=False):
            n = len(members)
            if n == 0:
                continue
            slots = np.linspace(bg_start, bg_stop, n, endpoint=False)
            spacing = (bg_stop - bg_start) / n
            jitter = rng.uniform(0.0, max(spacing - 12.0, 0.0), size=n)
            for s in slots + jitter:
                el = ET.Element(
                    "vehicle", id=f"bg{k}", type="bg", route="road", depart="0",
                    departPos=f"{s:.2f}", departSpeed=f"{v0:.3f}", departLane=str(lane),
                )
                vehicles.append((0.0, el))
                k += 1
    for _, el in vehicles:
        root.append(el)
    if bg.vehicles_per_hour > 0:
        ET.SubElement(
            root, "flow", id="bgflow", type="bg", route="road", begin="0",
            end=f"{sc.simulation.duration_s}", vehsPerHour=f"{bg.vehicles_per_hour}",
            departLane="free" if not sc.road.reserved_lane else str(other_lanes[0]),
            departSpeed="max", departPos="base",
        )
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return ids, np.asarray(pos)


# ------------------------------------------------------------------------------ helpers
def lead_profile(sc: Scenario, time_s: np.ndarray) -> SampledProfile:
    """The lead's sampled speed profile."""
    return sample_profile(sc.lead.profile, time_s)


def check_against_road(
    sc: Scenario, road_length_m: float, speed_limit_mps: float, lead_start_m: float
) -> None:
    """Reject scenarios the road cannot hold: too fast for the limit, or too long."""
    from scenarios.config.profiles import profile_distance_m, profile_max_speed

    vmax = profile_max_speed(sc.lead.profile, sc.simulation.duration_s)
    if vmax > speed_limit_mps * 1.3 + 1e-9:
        raise ConfigError(
            "lead.profile", round(vmax, 2),
            f"lead faster than the road allows ({speed_limit_mps:.1f} m/s limit, +30 % tolerance)",
        )
    dist = profile_distance_m(sc.lead.profile, sc.simulation.duration_s)
    if lead_start_m >= road_length_m - 20.0:
        raise ConfigError(
            "lead.start_pos_m", lead_start_m, f"beyond the {road_length_m:.0f} m road"
        )
    if lead_start_m + dist > road_length_m - 20.0:
        raise ConfigError(
            "simulation.duration_s", sc.simulation.duration_s,
            f"the lead would drive {dist:.0f} m from {lead_start_m:.0f} m and leave the "
            f"{road_length_m:.0f} m road",
        )


class _StringState:
    """Preallocated per-step buffers of the string (lead + egos), shape (n_steps, n)."""

    def __init__(self, n_steps: int, n: int) -> None:
        self.data = {name: np.full((n_steps, n), np.nan, dtype=np.float64) for name in SIGNALS}


def _no_leader(res: Any) -> bool:
    """libsumo returns ('', -1.0) without a leader, traci returns None."""
    return res is None or not res[0]


def run_cosim(
    sc: Scenario,
    work_dir: Path,
    *,
    gui: bool = False,
    use_traci: bool = False,
    progress: bool = True,
    step_hook: Any = None,
) -> RunData:
    """Run one scenario in SUMO; return the collected arrays (never raises for SUMO faults).

    A SUMO failure mid-run ends the loop: the data up to that step is returned with
    ``complete=False`` and the error text.  Bad input raises `ConfigError` before SUMO
    starts.  ``step_hook(k, conn)``, if given, is called after every SUMO step (tests
    use it to remove vehicles or make SUMO raise mid-run).
    """
    from acc_ctrl.params import PRIUS_POWERTRAIN
    from acc_ctrl.plant import HevPlant, NumericalError
    from acc_ctrl.powertrain import Powertrain
    from scenarios.cosim import control as ctl
    from scenarios.cosim import sumo_io
    from scenarios.cosim.roads import grade_under_rad, load_road, network_for

    t_wall0 = time.perf_counter()
    sim = sc.simulation
    dt = sim.step_length_s
    n_steps = int(round(sim.duration_s / dt))
    rng = np.random.default_rng(sim.seed)
    road = load_road(sc)
    net = network_for(sc, road)
    road_len = float(net.length_m)
    time_s = np.arange(n_steps + 1) * dt
    prof = lead_profile(sc, time_s)
    v_lead0 = initial_lead_speed_mps(sc)
    n_ego = sc.ego.count
    plant_ctrl = controller_kind(sc.ego.controller).plant_driven
    ego_p = _ego_vehicle_params(sc, rng)
    check_against_road(
        sc, road_len, sc.road.speed_limit_mps,
        lead_start_pos_m(sc, v_lead0, float(np.mean(ego_p.length_m))),
    )
    route_file = work_dir / "routes.rou.xml"
    ids, depart_pos = write_routes(sc, route_file, net.edge_ids, ego_p, rng, road_len, v_lead0)
    n = len(ids)
    ego_ids = ids[1:]
    index_of = {vid: i for i, vid in enumerate(ids)}

    # Set speed: the ego's own reference in speed mode (the paper profile if asked).
    if sc.ego.set_speed_profile:
        set_speed = prof.speed_mps
        set_accel, set_jerk = prof.accel_mps2, prof.jerk_mps3
    else:
        set_speed = np.full(n_steps + 1, sc.ego.set_speed_mps)
        set_accel = set_jerk = np.zeros(n_steps + 1)

    buf = _StringState(n_steps + 1, n).data
    ego_len = np.broadcast_to(ego_p.length_m, (max(n_ego, 1),))[:n_ego]
    lengths = np.concatenate([[sc.lead.length_m], ego_len])
    smoothing = grade_smoothing_m(sc)

    cmd = sumo_io.sumo_command(
        net.path, route_file, dt, sim.seed, gui=gui,
        extra=["--step-method.ballistic", "false"],
    )
    # SIGINT/SIGTERM/SIGHUP are held for the session and end the loop between two
    # steps (``held``), so that SUMO is closed in step, then they are delivered.
    sumo_session = contextlib.ExitStack()
    conn, held = sumo_session.enter_context(sumo_io.session(cmd, use_traci=use_traci or gui))
    V = conn.vehicle
    S = conn.simulation
    errors = sumo_io.sumo_exceptions()
    collisions: list[dict[str, Any]] = []
    in_contact: set[tuple[str, str]] = set()
    events: list[dict[str, Any]] = []
    bg_rows: dict[str, list[Any]] = {
        k: [] for k in ("time_s", "vehicle", "x_m", "y_m", "z_m", "speed_mps", "lane", "pos_m")
    }
    bg_every = max(1, int(round(sc.output.background_every_s / dt)))
    error: str | None = None
    mismatch = 0.0
    k_done = 0
    t_sumo = 0.0
    loop_s = 0.0
    t_now = 0.0  # SUMO's time, for fault reports
    plant = None
    controller = None
    powertrain = None
    pt_done = 0  # rows already given to the powertrain
    try:
        t0 = time.perf_counter()
        S.step()  # insert everything departing at t = 0
        t_sumo += time.perf_counter() - t0
        present = set(V.getIDList())
        missing = [v for v in ids if v not in present]
        if missing:
            raise sumo_io.SumoError(
                f"vehicles not inserted at t=0: {', '.join(missing[:5])} "
                "(positions overlap or off the road?)"
            )
        for vid in ego_ids:
            if plant_ctrl:
                V.setSpeedMode(vid, 0)
            V.setLaneChangeMode(vid, 0)
        V.setLaneChangeMode("lead", 0)

        # State at t = 0 (after insertion).
        pos0 = np.array([V.getLanePosition(v) for v in ids])
        grade0 = grade_under_rad(road, net.dist_m(pos0), lengths, smoothing)
        if plant_ctrl and n_ego:
            plant = HevPlant(ego_p, n_ego, substep_s=sim.plant_substep_s)
            plant.reset(np.full(n_ego, v_lead0), grade0[1:])
            controller = ctl.make_controller(sc, ego_p, n_ego)
            powertrain = Powertrain(PRIUS_POWERTRAIN, n_ego)
        acc = ctl.make_acc(sc)
        v2v = ctl.make_v2v(sc, n, rng) if sc.ego.cooperative else None
        get_leader = V.getLeader
        get_pos = V.getLanePosition
        set_speed_fn = V.setSpeed
        ego_gap = np.zeros(n_ego)
        ego_rank = np.arange(1, n_ego + 1)  # string index of each ego
        # Each ego's string predecessor (its usual radar leader), for a vectorised match.
        pred_ids = np.array(ids[:-1], dtype=object)
        pred_rank = ego_rank - 1
        no_lead = ("", -1.0)  # libsumo's answer without a leader (traci: None)
        # Grade under the car and just ahead of it, in one call on stacked arrays.
        lengths2 = np.concatenate([lengths, lengths])

        speed = np.full(n, v_lead0)
        accel = np.zeros(n)
        pos = pos0.copy()
        gap = np.full(n, np.inf)
        lspeed = np.zeros(n)
        laccel = np.zeros(n)
        has_leader = np.zeros(n, dtype=bool)
        radar = sc.ego.radar_range_m
        min_gap_sumo = EGO_MIN_GAP_M if plant_ctrl else sc.ego.standstill_gap_m
        cut = sc.cut_in
        cut_state = "pending" if cut.enabled else "off"
        it = range(n_steps + 1)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n_steps, unit="step", desc=sc.name, leave=False, mininterval=0.5)
        t_loop0 = time.perf_counter()
        for k in it:
            t = k * dt
            # ---- read SUMO ----------------------------------------------------------------
            speed[0] = V.getSpeed("lead")
            accel[0] = V.getAcceleration("lead")
            pos[0] = V.getLanePosition("lead")
            lres = V.getLeader("lead", radar)
            if n_ego:
                # Two SUMO calls per ego (radar leader, lane position), as list
                # comprehensions; everything else is vectorised over the string.
                res_l = [get_leader(v, radar) for v in ego_ids]
                pos[1:] = [get_pos(v) for v in ego_ids]
                if not plant_ctrl:
                    speed[1:] = [V.getSpeed(v) for v in ego_ids]
                    accel[1:] = [V.getAcceleration(v) for v in ego_ids]
                if use_traci or gui:
                    res_l = [r if r else no_lead for r in res_l]
                lid_t, dist_t = zip(*res_l, strict=False)
                lid_arr = np.array(lid_t, dtype=object)
                ego_gap[:] = dist_t
                ego_gap[lid_arr == ""] = np.inf
                ego_gap += min_gap_sumo
                seen = ego_gap <= radar
                ego_gap[~seen] = np.inf
                gap[1:] = ego_gap
                has_leader[1:] = seen
                # Usually the leader is the string predecessor: match all at once, look
                # the others (another ego after a fault, a cut-in, background) up by id.
                is_pred = lid_arr == pred_ids
                li = np.where(is_pred, pred_rank, -1)
                for j in np.flatnonzero(~is_pred & seen).tolist():
                    li[j] = index_of.get(lid_t[j], -1)
                in_string = seen & (li >= 0) & (li < ego_rank)
                li_safe = np.where(in_string, li, 0)
                lspeed[1:] = np.where(in_string, speed[li_safe], 0.0)
                laccel[1:] = np.where(in_string, accel[li_safe], 0.0)
                # A leader outside the string (a cut-in, background traffic): read it.
                for j in np.flatnonzero(seen & ~in_string).tolist():
                    lspeed[j + 1] = V.getSpeed(lid_t[j])
                    laccel[j + 1] = V.getAcceleration(lid_t[j])
                predecessor_is_string = in_string & (li == ego_rank - 1)
            if not _no_leader(lres) and lres[1] < radar:
                gap[0] = lres[1] + SUMO_DEFAULT_MIN_GAP_M
            else:
                gap[0] = np.inf
            # ---- record what SUMO holds at t --------------------------------------------
            dist_m = net.dist_m(pos)
            if plant_ctrl and n_ego:
                both = grade_under_rad(
                    road, np.concatenate([dist_m, dist_m + speed * dt]), lengths2, smoothing
                )
                grade, ahead = both[:n], both[n:]
            else:
                grade = grade_under_rad(road, dist_m, lengths, smoothing)
            row = {name: arr[k] for name, arr in buf.items()}
            row["pos_m"][:] = pos
            row["speed_mps"][:] = speed
            row["accel_mps2"][:] = accel
            row["gap_m"][:] = gap
            row["grade_pct"][:] = np.tan(grade) * 100.0
            row["leader_speed_mps"][:] = np.where(has_leader, lspeed, np.nan)
            row["desired_speed_mps"][0] = prof.speed_mps[k]
            row["desired_gap_m"][1:] = sc.ego.standstill_gap_m + sc.ego.time_gap_s * speed[1:]
            if k % bg_every == 0:
                _sample_background(V, t, index_of, bg_rows)
                if plant_ctrl and k > 0:
                    realised = np.array([V.getSpeed(v) for v in ego_ids])
                    mismatch = max(mismatch, float(np.max(np.abs(realised - speed[1:]))))
            if k == n_steps:
                k_done = k + 1
                break
            # ---- control -----------------------------------------------------------------
            V.setSpeed("lead", float(prof.speed_mps[k + 1]))
            if n_ego:
                ff_on = None
                if v2v is not None:
                    # Cooperative: where the radar leader is the string predecessor and a
                    # message from it has arrived, the acceleration received over V2V
                    # replaces the radar's and feeds forward; elsewhere (nothing received
                    # yet, every packet lost, a leader from outside the string) the law
                    # runs radar-only on the radar's leader acceleration.
                    rx = v2v.step(k, accel)
                    ff_on = predecessor_is_string & v2v.valid[1:]
                    laccel[1:] = np.where(ff_on, rx[1:], laccel[1:])
                ref_v, ref_a, mode = ctl.acc_law(
                    acc, gap[1:], lspeed[1:], laccel[1:], has_leader[1:], speed[1:], accel[1:],
                    float(set_speed[k]), float(set_accel[k]), feedforward_on=ff_on,
                )
                row["desired_speed_mps"][1:] = ref_v
                row["gap_mode"][1:] = mode
                if plant_ctrl:
                    assert plant is not None and controller is not None and powertrain is not None
                    # Grade rate from the road map just ahead (what the car will drive onto),
                    # computed with ``grade`` above (``speed`` has not changed since).
                    u, s1, s2 = controller.step(
                        speed[1:], ref_v, ref_a, np.where(mode, 0.0, set_jerk[k]),
                        plant.traction_force_n, plant.accel_mps2, grade[1:],
                        (ahead[1:] - grade[1:]) / dt, dt,
                    )
                    row["control_u"][1:] = u
                    row["traction_force_n"][1:] = plant.traction_force_n
                    row["s1"][1:] = s1
                    row["s2"][1:] = s2
                    try:
                        plant.step(u, grade[1:], dt)
                    except NumericalError as exc:
                        raise sumo_io.SumoError(
                            f"numerical fault: {ego_ids[exc.vehicle]} at t={t:.2f} s: {exc}"
                        ) from None
                    if (k + 1) % PT_BLOCK_STEPS == 0:
                        pt_done = _powertrain_block(powertrain, buf, pt_done, k + 1, dt)
                    row["saturated"][1:] = plant.saturated
                    speed[1:] = plant.speed_mps
                    accel[1:] = plant.accel_mps2
                    for vid, v_mps in zip(ego_ids, speed[1:].tolist(), strict=False):
                        set_speed_fn(vid, v_mps)
            # ---- cut-in ----------------------------------------------------------------------
            if cut_state == "pending" and t >= cut.time_s:
                cut_state = _start_cut_in(conn, sc, ids, pos, speed, gap, events, t)
            elif cut_state == "changing":
                cut_state = _follow_cut_in(conn, sc, events, t)
            # ---- advance SUMO ----------------------------------------------------------------
            k_done = k + 1  # row k is complete (read, recorded, controlled)
            t0 = time.perf_counter()
            S.step()
            t_sumo += time.perf_counter() - t0
            t_now = t + dt
            # SUMO reports a contact at every step while it lasts (collision.action warn):
            # one event per pair and contact episode.
            touching = set()
            for c in S.getCollisions():
                pair = (c.collider, c.victim)
                touching.add(pair)
                if pair not in in_contact:
                    collisions.append(
                        {"time_s": round(t + dt, 6), "collider": c.collider, "victim": c.victim,
                         "type": c.type, "lane": c.lane, "speed_mps": c.colliderSpeed}
                    )
            in_contact = touching
            if step_hook is not None:
                step_hook(k, conn)  # fault injection and instrumentation (tests)
            if bar is not None and k % 10 == 0:
                bar.update(10)
            if held:
                raise sumo_io.StopRequested()
        if bar is not None:
            bar.close()
        loop_s = time.perf_counter() - t_loop0
    except errors as exc:
        error = f"SUMO error at t={t_now:.2f} s: {sumo_io.one_line(exc)}"
    except sumo_io.SumoError as exc:
        error = str(exc)
    finally:
        sumo_session.close()  # closes SUMO, then delivers a held signal
    if powertrain is not None:  # the rows not yet integrated (the last row has no control)
        _powertrain_block(powertrain, buf, pt_done, min(k_done, n_steps), dt)
    # Positions in 3-D from the road geometry (no per-step SUMO call).
    d = buf["pos_m"]
    x, y, z = road.xyz_at(net.dist_m(np.nan_to_num(d, nan=0.0)))
    valid = np.isfinite(d)
    buf["x_m"][:] = np.where(valid, x, np.nan)
    buf["y_m"][:] = np.where(valid, y, np.nan)
    buf["z_m"][:] = np.where(valid, z, np.nan)
    energy: dict[str, np.ndarray] = {}
    if powertrain is not None:
        energy = {k2: np.asarray(v2) for k2, v2 in powertrain.summary().items()}
    kk = k_done
    sl = slice(0, kk)
    bg = {k2: np.asarray(v2) for k2, v2 in bg_rows.items()}
    rx, ry, rz = road.x_m, road.y_m, road.z_m
    return RunData(
        scenario=sc, time_s=time_s[sl], vehicle_ids=ids,
        signals={name: arr[sl] for name, arr in buf.items()}, background=bg,
        collisions=collisions, n_steps_done=kk, complete=error is None and kk == n_steps + 1,
        error=error, wall_time_s=time.perf_counter() - t_wall0, sumo_time_s=t_sumo,
        energy=energy, events=events, road_xyz=np.column_stack([rx, ry, rz]),
        speed_mismatch_mps=mismatch, loop_time_s=loop_s,
        ego_parameters=_ego_parameters(ego_p, ego_ids) if plant_ctrl else {},
    )


def _ego_parameters(p: VehicleParams, ego_ids: list[str]) -> dict[str, dict[str, float]]:
    """The drawn per-ego parameters, keyed by ego id (for metrics.json)."""
    n = len(ego_ids)
    cols = {name: np.broadcast_to(np.asarray(getattr(p, name), float), (max(n, 1),))
            for name in ("mass_kg", "actuator_lag_s", "actuator_delay_s")}
    return {vid: {name: float(c[i]) for name, c in cols.items()} for i, vid in enumerate(ego_ids)}


def _powertrain_block(pt: Any, buf: dict[str, np.ndarray], start: int, stop: int, dt: float) -> int:
    """Energy of the egos over rows ``[start, stop)``; writes their SOC; returns ``stop``."""
    if stop > start:
        buf["soc"][start:stop, 1:] = pt.step_block(
            buf["speed_mps"][start:stop, 1:], buf["traction_force_n"][start:stop, 1:], dt
        )
    return stop


def _sample_background(
    V: Any, t: float, index_of: dict[str, int], rows: dict[str, list[Any]]
) -> None:
    for vid in V.getIDList():
        if vid in index_of:
            continue
        x, y, z = V.getPosition3D(vid)
        rows["time_s"].append(t)
        rows["vehicle"].append(vid)
        rows["x_m"].append(x)
        rows["y_m"].append(y)
        rows["z_m"].append(z)
        rows["speed_mps"].append(V.getSpeed(vid))
        rows["lane"].append(V.getLaneIndex(vid))
        rows["pos_m"].append(V.getLanePosition(vid))


def _start_cut_in(
    conn: Any, sc: Scenario, ids: list[str], pos: np.ndarray, speed: np.ndarray,
    gap: np.ndarray, events: list[dict[str, Any]], t: float,
) -> str:
    """Insert the cutter beside the gap ahead of the chosen ego and steer it in."""
    cut = sc.cut_in
    j = cut.ego_index + 1
    if not np.isfinite(gap[j]):
        events.append({"time_s": t, "event": "cut_in_skipped", "reason": "ego has no leader"})
        return "done"
    lane = sc.lead.lane + 1 if sc.lead.lane + 1 < sc.road.lanes else sc.lead.lane - 1
    s = pos[j] + cut.gap_fraction * gap[j]
    conn.vehicle.add(
        "cutter", "road", typeID="cutter", depart="now", departLane=str(lane),
        departPos=f"{s:.2f}", departSpeed=f"{speed[j]:.3f}",
    )
    events.append({"time_s": t, "event": "cut_in_added", "ahead_of": ids[j], "pos_m": s})
    return "changing"


def _follow_cut_in(conn: Any, sc: Scenario, events: list[dict[str, Any]], t: float) -> str:
    V = conn.vehicle
    if "cutter" not in V.getIDList():
        return "changing"  # not inserted yet (insertion happens at the next step)
    V.setLaneChangeMode("cutter", 0)
    V.changeLane("cutter", sc.lead.lane, sc.cut_in.duration_s)
    events.append({"time_s": t, "event": "cut_in_lane_change", "vehicle": "cutter"})
    return "done"

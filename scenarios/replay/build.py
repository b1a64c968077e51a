"""A measured platoon as a scenario: the lead on its measured speed, the followers
inserted where and as fast as they were.

Everything is an ordinary `Scenario` of the schema, so a replay runs through the same
co-simulation as any run and its ``scenario.toml`` reloads:

* the road: a straight, flat, one-lane road (`road_csv`) long enough for the lead's
  start and the distance it drives, plus `ROAD_END_MARGIN_M`; no background traffic;
* the lead: ``[lead.profile] kind = "trace"`` on the measured speed of the platoon's
  vehicle 1 (or, in link mode, of the follower's measured leader), its length the
  measured car's, its acceleration limits wide enough never to bind;
* the followers: ``ego.count`` of them in data order (``ego0`` is data vehicle 2),
  each with its measured initial speed (``ego.initial_speeds_mps``), spacing
  (``ego.initial_gaps_m``, bumper to bumper as the data) and length
  (``ego.lengths_per_ego_m``), under the chosen controller with the scenario defaults of its
  parameters (uncalibrated).

The lead's trace and the road are written as CSV files into a content-addressed
cache (`input_dir`), so that the run's ``scenario.toml`` names files that outlive the
run's staging directory; the replay also copies them into its output directory.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np

from scenarios.config.schema import Scenario, scenario_from_dict
from scenarios.replay.data import Platoon

#: The simulation step of a replay, s: the OpenACC files' 10 Hz.
STEP_S = 0.1
#: Road beyond the lead's end position, m.
ROAD_END_MARGIN_M = 200.0
#: Space ahead of the road's start behind the last follower, m.
ROAD_START_MARGIN_M = 100.0
#: Points of the straight road every this many metres.
ROAD_POINT_EVERY_M = 500.0
#: The road's length is a whole number of these, m.
ROAD_LENGTH_QUANTUM_M = 5000.0
#: The road's speed limit (m/s): at least this, and above the fastest measured car by
#: `SPEED_LIMIT_MARGIN_MPS` (the limit caps SUMO's models and the lead; the data's
#: followers overshoot the lead's speed).
MIN_SPEED_LIMIT_MPS = 36.0
SPEED_LIMIT_MARGIN_MPS = 6.0
#: The lead's SUMO acceleration limits, m/s^2: above anything a measured car does.
LEAD_ACCEL_MPS2 = 6.0
LEAD_DECEL_MPS2 = 9.0


def input_dir() -> Path:
    """The cache of replay inputs: ``$HEV_ACC_CACHE/replay`` or ``~/.cache/hev-acc/replay``."""
    from sumo_nets.netbuild import cache_root

    return cache_root().parent / "replay"


def _cached(name: str, text: str) -> Path:
    """``text`` as a file named by its content's hash in `input_dir` (written once)."""
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    d = input_dir()
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{name}-{digest}.csv"
    if not path.is_file():
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    return path


def trace_csv(time_s: np.ndarray, speed_mps: np.ndarray) -> str:
    """A trace file's text (``time_s, speed_mps``) of a measured speed."""
    lines = ["time_s,speed_mps"]
    lines += [f"{t:.3f},{v:.6f}" for t, v in zip(time_s, speed_mps, strict=True)]
    return "\n".join(lines) + "\n"


def road_csv(length_m: float) -> str:
    """A straight flat road (metres layout) of at least ``length_m``, rounded up to
    whole `ROAD_LENGTH_QUANTUM_M` (replays of one file share a cached network)."""
    length_m = math.ceil(length_m / ROAD_LENGTH_QUANTUM_M) * ROAD_LENGTH_QUANTUM_M
    n = max(2, math.ceil(length_m / ROAD_POINT_EVERY_M) + 1)
    x = np.linspace(0.0, (n - 1) * ROAD_POINT_EVERY_M, n)
    return "x_m,y_m,z_m\n" + "".join(f"{xi:.1f},0.0,0.0\n" for xi in x)


def replay_scenario(platoon: Platoon, controller: str, *, duration_s: float | None = None,
                    leader: int = 0, followers: list[int] | None = None,
                    time_gap_s: float | None = None, seed: int = 0,
                    recording: bool = True, name: str | None = None,
                    per_ego: dict[str, list] | None = None) -> Scenario:
    """The scenario replaying ``platoon`` (or a part of it).

    Parameters
    ----------
    platoon : Platoon
    controller : str
        ``ego.controller``: pid, smc, sumo-acc, sumo-cacc, idm, krauss.
    duration_s : float, optional
        Replayed time from the record's start, s (default: the whole record).
    leader : int
        Data index (0-based) of the vehicle whose measured speed drives the lead.
    followers : list of int, optional
        Data indices (0-based) of the followers, each directly behind the one before
        (default: every vehicle behind ``leader``).
    time_gap_s : float, optional
        ``ego.time_gap_s`` (default: the scenario default).
    seed, recording, name
        ``simulation.seed``, ``output.recording``, the scenario's name.
    per_ego : dict, optional
        ``[ego.per_ego]``: each follower's own parameters (lists, one entry per
        follower; a calibration's, `scenarios.replay.calibrate`).
    """
    follow = list(range(leader + 1, platoon.n_vehicles)) if followers is None else followers
    if follow != list(range(leader + 1, leader + 1 + len(follow))):
        raise ValueError(f"followers {follow} must be the vehicles directly behind {leader}")
    dur = platoon.duration_s if duration_s is None else float(duration_s)
    dur = math.floor(dur / STEP_S + 1e-9) * STEP_S
    t, v_lead = platoon.time_s, platoon.speed_mps[:, leader]
    trace = _cached("lead", trace_csv(t, v_lead))
    keep = t <= dur + 1e-9
    lead_dist = float(np.trapezoid(v_lead[keep], t[keep]))
    gaps0 = platoon.spacing_m[0, [j - 1 for j in follow]]
    lengths = platoon.lengths_m
    string_m = float(np.sum(gaps0) + np.sum(lengths[follow]))
    lead_start = ROAD_START_MARGIN_M + string_m + float(lengths[leader])
    road = _cached("road", road_csv(lead_start + lead_dist + ROAD_END_MARGIN_M))
    limit = max(MIN_SPEED_LIMIT_MPS, float(np.max(platoon.speed_mps)) + SPEED_LIMIT_MARGIN_MPS)
    ego: dict[str, object] = {
        "count": len(follow), "controller": controller,
        "set_speed_mps": round(limit, 2),
        "initial_speeds_mps": [round(float(x), 6) for x in platoon.speed_mps[0, follow]],
        "initial_gaps_m": [round(float(x), 6) for x in gaps0],
        "lengths_per_ego_m": [round(float(x), 6) for x in lengths[follow]],
    }
    if time_gap_s is not None:
        ego["time_gap_s"] = float(time_gap_s)
    if per_ego:
        ego["per_ego"] = per_ego
    data = {
        "name": name or f"replay_{Path(platoon.path).stem}",
        "description": f"replay of {Path(platoon.path).name} (vehicle {leader + 1} leads, "
                       f"{controller} followers)",
        "simulation": {"step_length_s": STEP_S, "plant_substep_s": STEP_S,
                       "duration_s": round(dur, 6), "seed": seed},
        "road": {"csv": str(road), "lanes": 1, "speed_limit_mps": round(limit, 2)},
        "lead": {"start_pos_m": round(lead_start, 3),
                 "initial_speed_mps": round(float(v_lead[0]), 6),
                 "length_m": round(float(lengths[leader]), 6),
                 "accel_mps2": LEAD_ACCEL_MPS2, "decel_mps2": LEAD_DECEL_MPS2,
                 "emergency_decel_mps2": max(LEAD_DECEL_MPS2, 9.0),
                 "profile": {"kind": "trace", "csv": str(trace)}},
        "ego": ego,
        "background": {"count": 0},
        "output": {"recording": recording},
    }
    return scenario_from_dict(data, base_dir=Path.cwd())

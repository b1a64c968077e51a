"""``hev-acc calibrate``: each follower of a measured platoon fitted to the data.

Per follower (data vehicles 2..N), the parameters of the chosen model that make it
follow its *measured* leader as the measured car did: the project's hybrid chaotic
PSO (`acc_ctrl.pso.swarms_minimise`: one swarm per follower, all moved in lock step)
minimises the root mean square of the spacing error over the record,

    cost = sqrt(mean_k (s_sim(t_k) - s_meas(t_k))^2),

the measure the car-following calibration literature recommends over speed or
headway errors (Punzo and Montanino 2016, *Speed or spacing? Cumulative variables,
and convolution of model errors and time in traffic flow models validation and
calibration*, Transportation Research Part B 91; Punzo, Ciuffo and Montanino 2012,
*Can results of car-following model calibration based on trajectory data be
trusted?*, Transportation Research Record 2315): a spacing error integrates the
speed error, so a fit on spacing cannot drift away from the leader.

The swarm's candidates are simulated in numpy, all followers' particles in one
vectorised run: for the HEV models (``pid``, ``smc``) `scenarios.replay.bank` (the
co-simulation's own decide stage, with the radar); for SUMO's models the numpy
replicas of `acc_ctrl.car_following`.  The winners are then checked in SUMO: a
link-mode replay with the calibrated parameters (`scenarios.replay.run.replay`),
whose spacing RMSE is what ``calibration.json`` reports (with the numpy one beside
it).

HEV parameters and their bounds (`HEV_BOUNDS`): the ACC law's time gap, standstill
gap, gap gain and speed gain, the actuator's lag and delay (the delay on the
plant's sub-step grid, 0.1 s in a replay: the swarm moves it continuously and the
model rounds it), and the ACC's acceleration limit (the demand shaper's, within ISO
15622's 2 m/s^2: the cars accelerate more gently than their leaders, and a gap that
opens on every acceleration is otherwise unexplained).  Each calibrated follower also
gets its analytic string-stability
verdict (peak ``|Gamma|`` of `analysis.string_freq` and its frequency, at the car's
mean measured speed), as Gunter et al. (2021, *Are commercially implemented adaptive
cruise control systems string stable?*, IEEE Transactions on Intelligent
Transportation Systems 22(11)) report for their fitted models.

``calibration.json``: ``{model, data, cost, bounds, pso, followers: [{vehicle,
type_id, params, rmse_spacing_m, rmse_speed_mps, rmse_spacing_numpy_m, min_spacing_m,
string_stability}], check}``; `replay` takes it (``--calibration``), matching each
replayed follower to the calibrated car of its type id (``Labels.csv``), so that a
car keeps its parameters in another platoon order.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from acc_ctrl.errors import ConfigError
from scenarios.config.controllers import CONTROLLERS
from scenarios.config.schema import Scenario
from scenarios.replay.bank import HEV_PARAMS
from scenarios.replay.build import replay_scenario
from scenarios.replay.data import Platoon, check_duration, on_grid, read_platoon

#: The output kind in the directory's marker.
KIND = "calibration"
#: The calibration file's name in the output directory.
CALIBRATION_FILE = "calibration.json"
#: Models ``calibrate`` fits: every controller kind.
MODELS = tuple(CONTROLLERS)
HEV_MODELS = ("pid", "smc")

#: Bounds of the HEV follower's parameters: ``name: (lower, upper, why)``.
HEV_BOUNDS: dict[str, tuple[float, float, str]] = {
    "time_gap_s": (0.5, 3.0, "the ISO 15622 settings (>= 0.8 s) with room either side; "
                             "OpenACC's cars at their shortest setting: 1.1-1.2 s"),
    "standstill_gap_m": (1.0, 15.0, "a car length either side of typical 2-8 m"),
    "gap_gain_per_s": (0.02, 1.0, "from a lazy gap loop to one as fast as the plant"),
    "speed_gain": (0.0, 1.5, "0: no relative-speed term; 1: the leader's speed"),
    "actuator_lag_s": (0.1, 3.0, "the powertrain's first-order lag; response times of "
                                 "the OpenACC cars 1.7-2.5 s (Makridis et al. 2020)"),
    "actuator_delay_s": (0.0, 1.5, "pure delay, on the 0.1 s grid"),
    "accel_max_mps2": (0.3, 2.0, "the ACC's own acceleration limit, up to ISO 15622's "
                                 "2 m/s^2 (the envelope's)"),
}

#: The cost of a candidate whose simulation failed (a numerical fault), m.
FAILED_COST_M = 1e6


def _followers(platoon: Platoon, model: str, duration_s: float | None,
               seed: int) -> list[Scenario]:
    """One link-mode replay scenario per follower (its measured leader ahead)."""
    stem = Path(platoon.path).stem
    return [replay_scenario(platoon, model, duration_s=duration_s, leader=j - 1, followers=[j],
                            seed=seed, recording=False, name=f"calibrate_{stem}_v{j + 1}")
            for j in range(1, platoon.n_vehicles)]


def _snap_delay(rows: np.ndarray, substep_s: float) -> np.ndarray:
    """``rows`` with the delay column on the plant's sub-step grid."""
    out = np.array(rows, float)
    j = HEV_PARAMS.index("actuator_delay_s")
    out[..., j] = np.round(out[..., j] / substep_s) * substep_s
    return out


def _spacing_rmse_m(gap_m: np.ndarray, measured_m: np.ndarray) -> np.ndarray:
    """The cost ``(F, m)``: spacing RMSE of candidate spacings ``(n_t, F, m)`` against
    the measured ``(n_t, F)``, m; `FAILED_COST_M` where a run is not finite."""
    err = gap_m - measured_m[:, :, None]
    cost = np.sqrt(np.mean(err * err, axis=0))
    return np.where(np.isfinite(cost), cost, FAILED_COST_M)


class _HevCost:
    """The swarms' cost for the HEV models: every candidate of every follower in one
    `run_bank`; its spacing RMSE against the follower's measured spacing."""

    def __init__(self, scenarios: list[Scenario], measured_spacing_m: np.ndarray) -> None:
        self.scenarios = scenarios
        self.measured = measured_spacing_m  # (n_t, F)
        self.substep_s = scenarios[0].simulation.plant_substep_s

    def simulate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """Spacings and speeds ``(n_t, F, m)`` of candidates ``x`` ``(F, m, d)``."""
        from scenarios.replay.bank import run_bank

        rows = _snap_delay(x, self.substep_s)
        n_f, m, _ = rows.shape
        run = run_bank([(sc, rows[i]) for i, sc in enumerate(self.scenarios)])
        n_t = run.gap_m.shape[0]
        return (run.gap_m.reshape(n_t, n_f, m), run.speed_mps.reshape(n_t, n_f, m),
                run.complete)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        gap, _, complete = self.simulate(x)
        cost = _spacing_rmse_m(gap, self.measured)
        if not complete:  # a plant fault stopped the bank: no candidate is trusted
            return np.full_like(cost, FAILED_COST_M)
        return cost


class _SumoModelCost:
    """The swarms' cost for SUMO's models: the numpy replica of the model
    (`acc_ctrl.car_following`), one call per follower."""

    def __init__(self, model: Any, scenarios: list[Scenario], platoon: Platoon,
                 time_s: np.ndarray, measured_spacing_m: np.ndarray) -> None:
        from acc_ctrl.car_following import leader_positions_m

        self.model = model
        self.measured = measured_spacing_m
        self.dt_s = scenarios[0].simulation.step_length_s
        self.inputs = []
        for j, sc in enumerate(scenarios, start=1):
            v = np.interp(time_s, platoon.time_s, platoon.speed_mps[:, j - 1])
            x = leader_positions_m(v, self.dt_s, float(sc.lead.start_pos_m))
            self.inputs.append((x, v, float(platoon.lengths_m[j - 1]),
                                float(platoon.spacing_m[0, j - 1]),
                                float(platoon.speed_mps[0, j]),
                                float(sc.road.speed_limit_mps)))

    def simulate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        gaps, speeds = [], []
        for i, (lx, lv, length, gap0, v0, limit) in enumerate(self.inputs):
            v, g = self.model.simulate(x[i], lx, lv, length, gap0, v0, self.dt_s,
                                       speed_limit_mps=limit)
            gaps.append(g.T)
            speeds.append(v.T)
        return np.stack(gaps, axis=1), np.stack(speeds, axis=1), True

    def __call__(self, x: np.ndarray) -> np.ndarray:
        gap, _, _ = self.simulate(x)
        return _spacing_rmse_m(gap, self.measured)


def bounds_of(model: str) -> dict[str, tuple[float, float, str]]:
    """The calibrated parameters of ``model`` and their bounds ``(lower, upper, why)``."""
    if model in HEV_MODELS:
        return dict(HEV_BOUNDS)
    from acc_ctrl.car_following import FOLLOWER_MODELS

    spec = FOLLOWER_MODELS[model]
    return {p.name: (float(p.lower), float(p.upper), str(p.source)) for p in spec.params}


def _verdict(sc: Scenario, params: dict[str, float], speed_mps: float) -> dict[str, Any]:
    """Peak ``|Gamma|`` and its frequency of a calibrated HEV follower at ``speed_mps``."""
    from analysis.string_freq import gamma_peak
    from scenarios.config.controllers import controller_params, loop_kwargs
    from scenarios.config.schema import scenario_from_dict

    d = sc.to_dict()
    d["ego"]["per_ego"] = {k: [float(v)] for k, v in params.items()}
    one = scenario_from_dict(d, base_dir=sc.base_dir)
    kw = loop_kwargs(one)
    kw["v0_mps"] = float(speed_mps)
    peak, w = gamma_peak(controller_params(one), time_gap_s=params["time_gap_s"],
                         sample_time_s=one.simulation.step_length_s, **kw)
    return {"peak_gain": peak, "freq_hz": w / (2.0 * math.pi),
            "string_stable": bool(peak <= 1.0 + 1e-9), "at_speed_mps": float(speed_mps),
            "model": "analytic Gamma of the linearised follower (analysis.string_freq)"}


def _sumo_verdict(model: Any, row: np.ndarray, speed_mps: float, *,
                  speed_limit_mps: float, dt_s: float) -> dict[str, Any]:
    """Peak ``|Gamma|`` and its frequency of a calibrated SUMO-model follower, its step
    linearised at ``speed_mps`` (`acc_ctrl.car_following.FollowerModel.string_gain`)."""
    what = f"analytic Gamma of SUMO's {model.sumo_model} step, linearised " \
           "(acc_ctrl.car_following)"
    try:
        peak, f_hz = model.string_gain(row, speed_mps, speed_limit_mps=speed_limit_mps,
                                       dt_s=dt_s)
    except ConfigError as exc:  # no linear regime there (an unstable loop, an override)
        return {"peak_gain": None, "freq_hz": None, "string_stable": None,
                "at_speed_mps": float(speed_mps), "model": what, "why_none": str(exc)}
    return {"peak_gain": float(peak), "freq_hz": float(f_hz),
            "string_stable": bool(peak <= 1.0 + 1e-9), "at_speed_mps": float(speed_mps),
            "model": what}


def calibrate(data: str | Path, model: str, out: str | Path, *,
              labels: str | Path | None = None, duration_s: float | None = None,
              particles: int = 20, iterations: int = 30, seed: int = 0,
              check: bool = True, overwrite: bool = False, progress: bool = False,
              command_line: str | None = None) -> dict[str, Any]:
    """Calibrate every follower of ``data`` for ``model`` into ``out``; return the
    content of ``calibration.json``.

    Every check (the data file, its labels, the model, the output path, the swarm's
    size) runs before anything is written: bad input raises `ConfigError`.
    """
    from acc_ctrl.pso import PsoConfig, swarms_minimise
    from scenarios.cosim.setup import check_fits_road
    from scenarios.outputs.files import StagedOutput, check_output_dir
    from scenarios.outputs.jsonable import jsonable

    if model not in MODELS:
        raise ConfigError("--model", model, "must be one of " + ", ".join(MODELS))
    platoon = read_platoon(data, labels)
    check_duration(platoon, duration_s)
    try:
        cfg = PsoConfig(n_particles=particles, n_iterations=iterations, seed=seed)
    except ConfigError as exc:  # name the flag, not the field of PsoConfig
        flag = {"n_particles": "--particles", "n_iterations": "--iterations"}.get(exc.field)
        if flag is None:
            raise
        raise ConfigError(flag, exc.value, exc.reason) from None
    protect = [Path(data)] + ([Path(labels)] if labels is not None else [])
    check_output_dir(Path(out), KIND, overwrite=overwrite, protect=protect)
    scenarios = _followers(platoon, model, duration_s, seed)
    for sc in scenarios:
        check_fits_road(sc)
    dt = scenarios[0].simulation.step_length_s
    n_steps = int(round(scenarios[0].simulation.duration_s / dt))
    time_s = np.arange(n_steps + 1) * dt
    v_meas, s_meas = on_grid(platoon, time_s)
    bounds = bounds_of(model)
    names = list(bounds)
    lo = np.array([bounds[n][0] for n in names])
    hi = np.array([bounds[n][1] for n in names])
    n_f = len(scenarios)
    if model in HEV_MODELS:
        cost: Any = _HevCost(scenarios, s_meas)
    else:
        from acc_ctrl.car_following import FOLLOWER_MODELS

        cost = _SumoModelCost(FOLLOWER_MODELS[model], scenarios, platoon, time_s, s_meas)
    results = swarms_minimise(cost, np.tile(lo, (n_f, 1)), np.tile(hi, (n_f, 1)), cfg)
    best = np.stack([r.gains for r in results])[:, None, :]
    if model in HEV_MODELS:
        best = _snap_delay(best, scenarios[0].simulation.plant_substep_s)
    gap, speed, _ = cost.simulate(best)
    followers = []
    for i, r in enumerate(results):
        j = i + 1  # data index of the follower
        params = {n: float(best[i, 0, k]) for k, n in enumerate(names)}
        e_s = gap[:, i, 0] - s_meas[:, i]
        e_v = speed[:, i, 0] - v_meas[:, j]
        mean_v = float(np.mean(v_meas[:, j]))
        verdict = (_verdict(scenarios[i], params, mean_v) if model in HEV_MODELS else
                   _sumo_verdict(cost.model, best[i, 0], mean_v,
                                 speed_limit_mps=float(scenarios[i].road.speed_limit_mps),
                                 dt_s=cost.dt_s))
        followers.append({
            "vehicle": j + 1,
            "type_id": platoon.type_ids[j] if platoon.type_ids else None,
            "params": params,
            "rmse_spacing_numpy_m": float(np.sqrt(np.mean(e_s * e_s))),
            "rmse_speed_numpy_mps": float(np.sqrt(np.mean(e_v * e_v))),
            "rmse_spacing_m": None, "rmse_speed_mps": None, "min_spacing_m": None,
            "min_spacing_measured_m": float(np.min(s_meas[:, i])),
            "cost_history_m": r.history.tolist(),
            "string_stability": verdict,
        })
    report: dict[str, Any] = {
        "model": model,
        "data": {"file": str(Path(platoon.path).resolve()), "layout": platoon.layout,
                 "vehicles": platoon.n_vehicles, "record_s": platoon.duration_s,
                 "calibrated_s": float(time_s[-1]), "labels": platoon.labels,
                 "type_ids": list(platoon.type_ids) if platoon.type_ids else None},
        "cost": "spacing RMSE against the measured leader (link mode), m",
        "bounds": {n: {"lower": b[0], "upper": b[1], "why": b[2]} for n, b in bounds.items()},
        "pso": {"particles": particles, "iterations": iterations, "seed": seed,
                "chaotic_candidates": cfg.n_chaos,
                "evaluations_per_follower": results[0].n_evaluations,
                "elapsed_s": results[0].elapsed_s},
        "followers": followers,
        "check": None,
        "command_line": command_line,
    }
    with StagedOutput(Path(out), KIND, overwrite=overwrite, protect=protect) as stage:
        cal_path = stage.path / CALIBRATION_FILE
        cal_path.write_text(json.dumps(jsonable(report), indent=2))
        if check:
            from scenarios.replay.run import replay

            rep = replay(data, stage.path / "check", controller=model, link=True,
                         duration_s=duration_s, labels=labels, seed=seed,
                         calibration=cal_path, recording=False, progress=progress,
                         command_line=command_line)
            for f, g in zip(followers, rep["followers"], strict=True):
                f["rmse_spacing_m"] = g["rmse_spacing_m"]
                f["rmse_speed_mps"] = g["rmse_speed_mps"]
                f["min_spacing_m"] = g["min_spacing_simulated_m"]
            report["check"] = {"replay": "check/validation.json", "mode": "link",
                               "complete": rep["complete"], "collisions": rep["collisions"],
                               "errors": rep["errors"]}
            cal_path.write_text(json.dumps(jsonable(report), indent=2))
        stage.commit()
    return report


# ----------------------------------------------------------------------------- replay
def load_calibration(path: str | Path) -> dict[str, Any]:
    """A ``calibration.json``, checked (`ConfigError` naming ``--calibration``)."""
    p = Path(path)
    try:
        cal = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError("--calibration", str(path), "no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError("--calibration", str(path), f"not a calibration file ({exc})") from None
    if not isinstance(cal, dict) or cal.get("model") not in MODELS or not isinstance(
            cal.get("followers"), list) or not cal["followers"]:
        raise ConfigError("--calibration", str(path),
                          "not a calibration file (needs model and followers)")
    names = set(bounds_of(cal["model"]))
    for i, f in enumerate(cal["followers"]):
        params = f.get("params") if isinstance(f, dict) else None
        if not isinstance(params, dict) or set(params) != names or not all(
                isinstance(v, (int, float)) and math.isfinite(v) for v in params.values()):
            raise ConfigError(f"--calibration followers[{i}].params", str(path),
                              f"needs the {cal['model']} parameters " + ", ".join(sorted(names)))
    return cal


def params_for(platoon: Platoon, cal: dict[str, Any], path: str | Path) -> list[dict[str, Any]]:
    """The calibrated parameters of each follower of ``platoon`` (data vehicles 2..N):
    the calibrated car of the same type id where both have type ids (the car keeps its
    parameters in another order), else the follower at the same position."""
    fs = cal["followers"]
    by_type = {f.get("type_id"): f for f in fs if f.get("type_id") is not None}
    out = []
    for j in range(1, platoon.n_vehicles):
        tid = platoon.type_ids[j] if platoon.type_ids else None
        if tid is not None and by_type:
            if tid not in by_type:
                raise ConfigError("--calibration", str(path),
                                  f"has no car of type {tid} (data vehicle {j + 1}); it has "
                                  + ", ".join(str(t) for t in sorted(by_type)))
            f = by_type[tid]
            out.append({"vehicle": j + 1, "type_id": tid, "from_vehicle": f.get("vehicle"),
                        "matched_by": "type_id", "params": dict(f["params"])})
        else:
            if j - 1 >= len(fs):
                raise ConfigError("--calibration", str(path),
                                  f"has {len(fs)} followers, the data {platoon.n_vehicles - 1}")
            f = fs[j - 1]
            out.append({"vehicle": j + 1, "type_id": tid, "from_vehicle": f.get("vehicle"),
                        "matched_by": "position", "params": dict(f["params"])})
    return out

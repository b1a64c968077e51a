"""``hev-acc replay``: a measured OpenACC platoon replayed in SUMO, measured against
simulated.

String mode (the default): one run, SUMO's lead on the measured speed of vehicle 1,
followers 2..N under the chosen controller, each following its *simulated*
predecessor; errors grow down the string as they would in a model of the platoon.
Link mode (``link=True``): one run per follower, with a lead on the measured speed
of that follower's *measured* leader, so that each car-following model is judged
on its own input (no error carried from the car ahead).  In both, ``ego0`` is data
vehicle 2, and ``time_s`` is the file's ``Time`` less its first value.

The output directory (a staged hev-acc output of kind ``replay``):

``validation.json``     `analysis.replay_validation.compare` of the run(s) against
                        the data, with what was replayed (file, layout, labels,
                        controller, mode, duration) and whether the runs completed.
``replay_overlay.png``  measured and simulated speeds and spacings
                        (`analysis.replay_plot`).
``run/``                string mode: the run's usual outputs (``hev-acc run --out``).
``link_v2/`` ...        link mode: one run per follower (named by data vehicle).
``inputs/``             the generated road and lead trace(s) the runs read.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from acc_ctrl.errors import ConfigError
from scenarios.config.schema import Scenario
from scenarios.replay.build import replay_scenario
from scenarios.replay.data import Platoon, check_duration, on_grid, read_platoon

#: The output kind in the directory's marker.
KIND = "replay"


def per_ego_table(controller: str, params: list[dict[str, float]]) -> dict[str, list] | None:
    """``[ego.per_ego]`` of followers with calibrated ``params`` (one dict each)."""
    if not params:
        return None
    from scenarios.replay.calibrate import HEV_MODELS

    if controller in HEV_MODELS:
        return {name: [float(p[name]) for p in params] for name in params[0]}
    from acc_ctrl.car_following import FOLLOWER_MODELS

    model = FOLLOWER_MODELS[controller]
    return {"vtype": [{q.vtype_attr: float(p[q.name]) for q in model.params}
                      for p in params]}


def _scenarios(platoon: Platoon, controller: str, link: bool, duration_s: float | None,
               time_gap_s: float | None, seed: int, recording: bool,
               params: list[dict[str, float]] | None = None) -> list[tuple[str, Scenario]]:
    """The runs of a replay: ``[(subdirectory, scenario), ...]``; ``params``: each
    follower's calibrated parameters (data vehicles 2..N), or None."""
    if not link:
        return [("run", replay_scenario(platoon, controller, duration_s=duration_s,
                                        time_gap_s=time_gap_s, seed=seed, recording=recording,
                                        per_ego=per_ego_table(controller, params or [])))]
    stem = Path(platoon.path).stem
    return [(f"link_v{j + 1}", replay_scenario(
        platoon, controller, duration_s=duration_s, leader=j - 1, followers=[j],
        time_gap_s=time_gap_s, seed=seed, recording=recording,
        name=f"replay_{stem}_link_v{j + 1}",
        per_ego=per_ego_table(controller, [params[j - 1]] if params else [])))
        for j in range(1, platoon.n_vehicles)]


def _pivot(ts: Any, vehicles: list[str], column: str) -> np.ndarray:
    """``column`` of the tidy table as ``(n_t, len(vehicles))``, in row order."""
    return np.column_stack([ts.loc[ts["vehicle"] == v, column].to_numpy(float)
                            for v in vehicles])


def replay(data: str | Path, out: str | Path, *, controller: str | None = None,
           link: bool = False, duration_s: float | None = None,
           labels: str | Path | None = None, time_gap_s: float | None = None, seed: int = 0,
           calibration: str | Path | None = None, overwrite: bool = False,
           recording: bool = True, progress: bool = False,
           command_line: str | None = None) -> dict[str, Any]:
    """Replay ``data`` into ``out``; return the content of ``validation.json``.

    ``controller`` defaults to the calibration's model, else ``smc``.  With
    ``calibration`` (a ``calibration.json`` of `scenarios.replay.calibrate`) each
    follower gets the parameters of the calibrated car of its type id.  Every check
    (the data file, its labels, the calibration, the scenario built from them, the
    output path) runs before anything is written: bad input raises `ConfigError`.
    """
    from scenarios.cosim.setup import check_fits_road
    from scenarios.outputs.files import StagedOutput, check_output_dir
    from scenarios.outputs.jsonable import jsonable
    from scenarios.outputs.writer import run_scenario

    platoon = read_platoon(data, labels)
    cal = mapping = None
    if calibration is not None:
        from scenarios.replay.calibrate import load_calibration, params_for

        cal = load_calibration(calibration)
        if controller is not None and controller != cal["model"]:
            raise ConfigError("--controller", controller,
                              f"the calibration {calibration} is of {cal['model']}")
        controller = cal["model"]
        mapping = params_for(platoon, cal, calibration)
        if time_gap_s is not None and "time_gap_s" in mapping[0]["params"]:
            raise ConfigError("--time-gap", time_gap_s, "the calibration sets each car's")
    controller = controller or "smc"
    check_duration(platoon, duration_s)
    protect = [Path(data)] + ([Path(labels)] if labels is not None else [])
    protect += [Path(calibration)] if calibration is not None else []
    check_output_dir(Path(out), KIND, overwrite=overwrite, protect=protect)
    runs = _scenarios(platoon, controller, link, duration_s, time_gap_s, seed, recording,
                      params=[m["params"] for m in mapping] if mapping else None)
    for _, sc in runs:
        check_fits_road(sc)
    with StagedOutput(Path(out), KIND, overwrite=overwrite, protect=protect) as stage:
        results = [(name, run_scenario(sc, stage.path / name, progress=progress,
                                       command_line=command_line, protect=protect))
                   for name, sc in runs]
        inputs = stage.path / "inputs"
        inputs.mkdir()
        for name, sc in runs:
            shutil.copyfile(sc.road.csv, inputs / f"road_{name}.csv")
            shutil.copyfile(sc.lead.profile.csv, inputs / f"lead_{name}.csv")
        report = _validation(platoon, controller, link, runs, results)
        if cal is not None:
            assert calibration is not None and mapping is not None
            report["calibration"] = {"file": str(Path(calibration).resolve()),
                                     "model": cal["model"],
                                     "calibrated_on": cal.get("data", {}).get("file"),
                                     "followers": mapping}
        if report["disturbance"] is not None:
            _figure(platoon, report, results, link, stage.path / "replay_overlay.png")
        report["command_line"] = command_line
        (stage.path / "validation.json").write_text(json.dumps(jsonable(report), indent=2))
        stage.commit()
    return report


def _simulated(results: list[tuple[str, Any]], link: bool,
               n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time grid, simulated speeds (lead first) and spacings of the replay's runs."""
    tables = [r.timeseries for _, r in results]
    # A run that ended early (a SUMO fault) has fewer rows: the rows all runs have.
    rows = min(int((ts["vehicle"] == "lead").sum()) for ts in tables)
    if not link:
        ts = tables[0]
        ids = ["lead"] + [f"ego{i}" for i in range(n - 1)]
        t = ts.loc[ts["vehicle"] == "lead", "time_s"].to_numpy(float)[:rows]
        return (t, _pivot(ts, ids, "speed_mps")[:rows], _pivot(ts, ids[1:], "gap_m")[:rows])
    t = tables[0].loc[tables[0]["vehicle"] == "lead", "time_s"].to_numpy(float)[:rows]
    speed = [_pivot(tables[0], ["lead"], "speed_mps")[:rows]]
    speed += [_pivot(ts, ["ego0"], "speed_mps")[:rows] for ts in tables]
    gaps = [_pivot(ts, ["ego0"], "gap_m")[:rows] for ts in tables]
    return t, np.hstack(speed), np.hstack(gaps)


def _validation(platoon: Platoon, controller: str, link: bool,
                runs: list[tuple[str, Scenario]], results: list[tuple[str, Any]]) -> dict[str, Any]:
    from analysis.replay_validation import compare

    n = platoon.n_vehicles
    t, v_sim, s_sim = _simulated(results, link, n)
    errors = [f"{name}: {r.metrics.get('error')}" for name, r in results if not r.complete]
    if t.size < 2:  # nothing to compare: a run failed at its start
        cmp: dict[str, Any] = {"followers": [], "overall": None, "disturbance": None}
    else:
        v_meas, s_meas = on_grid(platoon, t)
        cmp = compare(t, v_meas, s_meas, v_sim, s_sim, link=link)
    for j, f in enumerate(cmp["followers"]):
        f["vehicle"] = j + 2
        f["ego"] = "ego0" if link else f"ego{j}"
        f["run"] = runs[j][0] if link else runs[0][0]
        f["type_id"] = platoon.type_ids[j + 1] if platoon.type_ids else None
        f["length_m"] = float(platoon.lengths_m[j + 1])
    complete = [bool(r.complete) for _, r in results]
    return {
        "data": {"file": str(Path(platoon.path).resolve()), "layout": platoon.layout,
                 "vehicles": n, "first_time_s": platoon.time0_s,
                 "record_s": platoon.duration_s, "labels": platoon.labels,
                 "type_ids": list(platoon.type_ids) if platoon.type_ids else None,
                 "lengths_m": platoon.lengths_m.tolist()},
        "controller": controller, "mode": "link" if link else "string",
        "calibration": None,
        "replayed_s": float(t[-1]) if t.size else 0.0,
        "runs": [name for name, _ in runs],
        "complete": all(complete),
        "errors": errors,
        "collisions": int(sum(int(r.metrics.get("overall", {}).get("collisions") or 0)
                              for _, r in results)),
        **cmp,
    }


def _figure(platoon: Platoon, report: dict[str, Any], results: list[tuple[str, Any]],
            link: bool, png: Path) -> None:
    from analysis.replay_plot import labels_of, plot_replay

    t, v_sim, s_sim = _simulated(results, link, platoon.n_vehicles)
    v_meas, s_meas = on_grid(platoon, t)
    d = report["disturbance"]
    title = (f"{Path(platoon.path).name}: {report['controller']}, {report['mode']} mode "
             "(solid measured, dashed simulated; shaded: the largest disturbance)")
    plot_replay(t, v_meas, v_sim, s_meas, s_sim, png,
                labels=labels_of(platoon.n_vehicles, platoon.type_ids),
                window_s=(d["start_s"], d["end_s"]), title=title)

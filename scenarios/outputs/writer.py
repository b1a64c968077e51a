"""Run a scenario and write its outputs to a directory, atomically.

Outputs (all in ``DIR``):

``scenario.toml``          the resolved scenario (every default filled in).
``timeseries.parquet``     tidy table, one row per vehicle and sample.
``metrics.json``           per ego and overall metrics, run status, energy, collisions.
``recording.rrd``          the Rerun recording (unless disabled).
``speed_gap.png``          speeds and gaps of the lead and the egos.
``routes.rou.xml``         the SUMO route file the run used.

Everything is written into a temporary sibling directory that is renamed to ``DIR``
at the end, so an interrupted run never leaves a directory that looks complete.  A
run that SUMO ends early (an error mid-step) still writes what it recorded, with
``"complete": false`` and the error in ``metrics.json``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from analysis.signals import BACKGROUND_SIGNALS, ROLES, signal_names
from scenarios.config.schema import Scenario
from scenarios.cosim.loop import RunData, run_cosim
from scenarios.outputs.files import StagedOutput
from scenarios.outputs.jsonable import jsonable


def tidy_frame(run: RunData, *, consume: bool = False) -> pd.DataFrame:
    """The run as a tidy table: ``time_s, vehicle, role`` then the signals.

    Built column by column into arrays of the final length (string rows, then the
    background rows), so the table costs one copy of the signals.  ``consume=True``
    drops each signal from ``run.signals`` once copied (the caller no longer needs
    them), so the buffers are freed while the table is built.
    """
    n_t = run.time_s.size
    n = len(run.vehicle_ids)
    n_s = n_t * n
    b = run.background if run.background and len(run.background.get("time_s", [])) else None
    n_b = len(b["time_s"]) if b is not None else 0

    def column(string_part: np.ndarray, bg_part: Any = None) -> np.ndarray:
        out = np.empty(n_s + n_b, dtype=np.float64)
        out[:n_s] = string_part.reshape(-1)
        out[n_s:] = np.nan if bg_part is None else np.asarray(bg_part, dtype=np.float64)
        return out

    vehicle = np.empty(n_s + n_b, dtype=object)
    vehicle[:n_s] = np.tile(np.array(run.vehicle_ids, dtype=object), n_t)
    codes = np.empty(n_s + n_b, dtype=np.int8)
    codes[:n_s] = np.tile(np.array([0] + [1] * (n - 1), dtype=np.int8), n_t)
    if b is not None:
        vehicle[n_s:] = np.asarray(b["vehicle"], dtype=object)
        codes[n_s:] = 2
    frame: dict[str, Any] = {
        "time_s": column(np.repeat(run.time_s, n), b["time_s"] if b is not None else None),
        "vehicle": pd.Series(vehicle, copy=False).astype("string"),
        "role": pd.Categorical.from_codes(codes, categories=list(ROLES)),
    }
    del vehicle
    for c in signal_names():
        bg_part = b[c] if (b is not None and c in BACKGROUND_SIGNALS) else None
        frame[c] = column(run.signals[c], bg_part)
        if consume:
            del run.signals[c]
    # No leader within radar range: no gap measurement (NaN, not inf).
    gap = frame["gap_m"]
    gap[np.isinf(gap)] = np.nan
    return pd.DataFrame(frame, copy=False)


def _scenario_toml(sc: Scenario) -> str:
    import tomli_w

    d = sc.to_dict()
    d.pop("base_dir", None)
    return tomli_w.dumps(_drop_none(d))


def _drop_none(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    return d


def write_outputs(
    run: RunData, out_dir: Path, recording: bool = True, plots: bool = True, *,
    consume: bool = False,
) -> dict[str, Any]:
    """Write the files of a finished (or ended-early) run into ``out_dir`` (existing).

    ``consume=True``: ``run.signals`` is emptied into the tidy table (less memory).
    """
    from analysis.run_metrics import run_metrics
    from scenarios.config.profiles import sample_profile

    sc = run.scenario
    # From the run's own arrays, before the tidy table takes them over.
    rec_time_s = _write_recording(run, out_dir) if recording else None
    string_stability = _string_stability(run) if sc.ego.count >= 2 else None
    df = tidy_frame(run, consume=consume)
    df.to_parquet(out_dir / "timeseries.parquet", index=False)
    prof = sample_profile(sc.lead.profile, run.time_s) if run.time_s.size else None
    steps = prof.step_windows() if prof is not None else []
    metrics = run_metrics(df, run.ego_ids, steps, run.collisions, run.energy or None)
    status = {
        "scenario": sc.name,
        "controller": sc.ego.controller,
        "n_egos": sc.ego.count,
        "complete": run.complete,
        "error": run.error,
        "simulated_s": float(run.time_s[-1]) if run.time_s.size else 0.0,
        "wall_time_s": run.wall_time_s,
        "sumo_time_s": run.sumo_time_s,
        "loop_time_s": run.loop_time_s,
        "steps": int(run.n_steps_done),
        "max_speed_mismatch_mps": run.speed_mismatch_mps,
        "collision_events": run.collisions[:1000],
        "events": run.events,
    }
    metrics = {**status, **metrics}
    if run.ego_parameters:  # the (possibly heterogeneous) plant parameters of each ego
        metrics["ego_parameters"] = run.ego_parameters
    if string_stability is not None:
        metrics["string_stability"] = string_stability
    if rec_time_s is not None:
        metrics["recording_time_s"] = rec_time_s
    (out_dir / "metrics.json").write_text(json.dumps(jsonable(metrics), indent=2))
    if plots:
        from analysis.plots import plot_speed_gap

        plot_speed_gap(df, out_dir / "speed_gap.png")
    return metrics


def _write_recording(run: RunData, out_dir: Path) -> float:
    """The Rerun recording straight from the run's arrays; returns its wall time in s."""
    from analysis.recording import RECORDED_COLUMNS, StringSignals, write_recording_arrays

    t0 = time.perf_counter()
    ids = run.vehicle_ids
    blocks = [StringSignals("lead", run.time_s, ids[:1],
                            {c: run.signals[c][:, :1] for c in RECORDED_COLUMNS})]
    if len(ids) > 1:
        blocks.append(StringSignals("ego", run.time_s, ids[1:],
                                    {c: run.signals[c][:, 1:] for c in RECORDED_COLUMNS}))
    b = run.background
    bg = pd.DataFrame({k: b[k] for k in ("time_s", "vehicle", "speed_mps", "x_m", "y_m", "z_m")}) \
        if b and len(b.get("time_s", [])) else None
    write_recording_arrays(out_dir / "recording.rrd", blocks, bg, run.road_xyz,
                           recording_name=run.scenario.name)
    return time.perf_counter() - t0


def _string_stability(run: RunData) -> dict[str, Any]:
    """Time-domain string stability of the string from the run's arrays."""
    from analysis.string_stability import string_stability_from_arrays

    try:
        sp = run.signals["gap_m"] - run.signals["desired_gap_m"]
        sp[~np.isfinite(sp)] = np.nan
        ss = string_stability_from_arrays(run.time_s, run.signals["speed_mps"], sp,
                                          run.vehicle_ids)
        return dict(jsonable(ss))
    except Exception as exc:  # noqa: BLE001 - reported, not hidden
        return {"error": str(exc)}


def run_to_dir(
    sc: Scenario,
    out_dir: Path,
    *,
    gui: bool = False,
    use_traci: bool = False,
    progress: bool = True,
    recording: bool | None = None,
    overwrite: bool = False,
    protect: Sequence[Path] = (),
) -> dict[str, Any]:
    """Run ``sc`` and write its outputs to ``out_dir``; return the metrics dict.

    The outputs are staged and moved into place at the end (`StagedOutput`): an
    existing ``out_dir`` must be empty or a previous run (replaced only with
    ``overwrite``); ``protect`` names inputs (the scenario file) whose directory is
    never a target.  Raises `ConfigError` (before anything is written) for bad input,
    `OutputPathError` (a `ConfigError`) for an output path that is refused.
    """
    with StagedOutput(Path(out_dir), "run", overwrite=overwrite, protect=protect) as stage:
        tmp = stage.path
        run = run_cosim(sc, tmp, gui=gui, use_traci=use_traci, progress=progress)
        (tmp / "scenario.toml").write_text(_scenario_toml(sc))
        rec = sc.output.recording if recording is None else recording
        metrics = write_outputs(run, tmp, recording=rec, plots=sc.output.plots, consume=True)
        stage.commit()
    return metrics

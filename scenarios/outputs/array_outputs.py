"""A run's files written straight from its arrays (`RunData`), without a tidy table.

* `timeseries_table`: the Arrow table of ``timeseries.parquet``, column by column from
  the signal buffers (each string signal is one zero-copy chunk of its ``(rows, n)``
  buffer, the background rows a second chunk), with the pandas metadata that makes
  ``pandas.read_parquet`` give the tidy table of `scenarios.outputs.writer.tidy_frame`
  (the same values and dtypes); `write_timeseries_table` writes it with Parquet's
  dictionary encoding for the id columns (``vehicle``, ``role``) only: the float
  signals have few repeats, and trying a dictionary for each of them cost more than
  half of the write.
* `verdict_job` / `string_verdict`: metrics.json's ``string_stability`` (the run's
  string-stability verdict, `scenarios.experiments.string_model.run_verdict`) from the
  speeds and spacing errors, in an output worker that imported the study (with
  python-control and scipy) while the loop ran, or in this process.
* `outputs_job` / `write_worker_outputs`: the recording and the figures from the
  string's wide arrays (`analysis.recording.StringSignals` blocks and
  `analysis.plots.StringSeries`, views of the same buffers), in the output worker
  (`scenarios.outputs.worker`) or in this process: the same function, the same files.

This module imports neither pandas, matplotlib nor rerun-sdk at import time.
"""

from __future__ import annotations

import json
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from analysis.signals import (
    BACKGROUND_SIGNALS,
    INDEX_COLUMNS,
    ROLES,
    STRING_SIGNALS,
    is_flag,
    signal_names,
)

__all__ = ["RECORDED_COLUMNS", "mixed_traffic_lanes", "outputs_job", "string_verdict",
           "timeseries_table", "verdict_job", "write_string_figure", "write_timeseries_table",
           "write_worker_outputs"]

#: Simulated times are written rounded to this many decimals (as `writer.TIME_DECIMALS`).
TIME_DECIMALS = 9
#: The string signals a recording takes (`analysis.recording.RECORDED_COLUMNS`): the
#: positions, then every signal with a Rerun entity.
RECORDED_COLUMNS: tuple[str, ...] = ("x_m", "y_m", "z_m", "pos_m",
                                     *(s.name for s in STRING_SIGNALS if s.entity is not None))
#: The figures' signals (`analysis.plots.StringSeries`).
FIGURE_COLUMNS: tuple[str, ...] = ("speed_mps", "pos_m", "gap_m", "desired_gap_m")
#: Background columns the recording draws.
_BACKGROUND_RECORDED = ("time_s", "vehicle", "x_m", "y_m", "z_m", "pos_m")


# ----------------------------------------------------------------------------- parquet
def _pandas_metadata(names: list[str]) -> bytes:
    """The ``pandas`` schema metadata `pyarrow.Table.from_pandas` writes for the tidy
    table's dtypes (int64 step, float64 signals, string vehicle, categorical role,
    nullable boolean flags; no index)."""
    def col(name: str) -> dict[str, Any]:
        if name == "step":
            pandas_type, numpy_type, meta = "int64", "int64", None
        elif name == "vehicle":
            pandas_type, numpy_type, meta = "object", "string", None
        elif name == "role":
            pandas_type, numpy_type = "categorical", "int8"
            meta = {"num_categories": len(ROLES), "ordered": False}
        elif is_flag(name):
            pandas_type, numpy_type, meta = "bool", "boolean", None
        else:
            pandas_type, numpy_type, meta = "float64", "float64", None
        return {"name": name, "field_name": name, "pandas_type": pandas_type,
                "numpy_type": numpy_type, "metadata": meta}

    try:
        pandas_version = version("pandas")
    except PackageNotFoundError:  # pragma: no cover - pandas is a dependency
        pandas_version = "unknown"
    import pyarrow as pa

    return json.dumps({
        "index_columns": [], "column_indexes": [], "columns": [col(n) for n in names],
        "attributes": {}, "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": pandas_version}).encode()


def timeseries_table(run: Any) -> Any:  # (RunData) -> pyarrow.Table
    """The tidy table of `scenarios.outputs.writer.tidy_frame` as an Arrow table, from
    the run's arrays: ``step, time_s, vehicle, role``, then the signals (string rows at
    each sample in string order, then the background rows), every field with its
    ``unit`` and ``description``.  The string signals are zero-copy views of the
    buffers (``gap_m`` is copied: inf, no leader in range, becomes NaN)."""
    return timeseries_table_of(run.time_s, run.steps, run.vehicle_ids, run.signals,
                               run.background)


def timeseries_table_of(time_s: np.ndarray, steps: np.ndarray, vehicle_ids: list[str],
                        signals: dict[str, np.ndarray],
                        background: dict[str, np.ndarray] | None) -> Any:
    """`timeseries_table` from the pieces of a `RunData`."""
    import pyarrow as pa

    n_t = time_s.size
    ids = list(vehicle_ids)
    n = len(ids)
    b = background if background and len(background.get("time_s", [])) else None
    n_b = len(b["time_s"]) if b is not None else 0

    def chunks(string_part: np.ndarray, bg_part: Any = None, mask_nan: bool = False) -> Any:
        flat = np.ascontiguousarray(string_part).reshape(-1)
        parts = [flat]
        if n_b:
            parts.append(np.full(n_b, np.nan) if bg_part is None
                         else np.asarray(bg_part, dtype=np.float64))
        return pa.chunked_array([pa.array(p) for p in parts], type=pa.float64())

    step_parts = [np.repeat(np.asarray(steps, dtype=np.int64), n)]
    time_parts = [np.round(np.repeat(np.asarray(time_s, dtype=np.float64), n),
                           TIME_DECIMALS)]
    codes = [np.tile(np.arange(n, dtype=np.int32), n_t)]
    role_codes = [np.tile(np.array([0] + [1] * (n - 1), dtype=np.int8), n_t)]
    dictionary = ids
    if b is not None:
        step_parts.append(np.asarray(b["step"], dtype=np.int64))
        time_parts.append(np.round(np.asarray(b["time_s"], dtype=np.float64), TIME_DECIMALS))
        bg_ids, inverse = np.unique(np.asarray(b["vehicle"]).astype(str), return_inverse=True)
        dictionary = ids + [str(v) for v in bg_ids]
        codes.append(inverse.astype(np.int32) + n)
        role_codes.append(np.full(n_b, 2, dtype=np.int8))
    vehicle = pa.DictionaryArray.from_arrays(
        pa.array(np.concatenate(codes)), pa.array(dictionary, type=pa.large_string()))
    columns: dict[str, Any] = {
        "step": pa.chunked_array([pa.array(p) for p in step_parts]),
        "time_s": pa.chunked_array([pa.array(p) for p in time_parts]),
        "vehicle": vehicle.cast(pa.large_string()),
        "role": pa.DictionaryArray.from_arrays(pa.array(np.concatenate(role_codes)),
                                               pa.array(list(ROLES))),
    }
    for c in signal_names():
        bg_part = b[c] if (b is not None and c in BACKGROUND_SIGNALS) else None
        values = signals[c]
        if c == "gap_m":  # no leader within radar range: no gap measurement (NaN, not inf)
            values = np.where(np.isinf(values), np.nan, values)
        if is_flag(c):  # a nullable boolean: the values, and null where NaN
            flat = values.reshape(-1)
            parts = [pa.array(flat > 0.5, mask=np.isnan(flat))]
            if n_b:
                parts.append(pa.nulls(n_b, type=pa.bool_()))
            columns[c] = pa.chunked_array(parts, type=pa.bool_())
        else:
            columns[c] = chunks(values, bg_part)
    known = {s.name: s for s in (*INDEX_COLUMNS, *STRING_SIGNALS)}
    fields = []
    for name, col in columns.items():
        s = known[name]
        fields.append(pa.field(name, col.type, metadata={
            b"unit": s.unit.encode(), b"description": s.description.encode()}))
    names = list(columns)
    units = {name: known[name].unit for name in names}
    schema = pa.schema(fields, metadata={b"pandas": _pandas_metadata(names),
                                         b"hev-acc:units": json.dumps(units).encode()})
    return pa.Table.from_arrays([columns[c] for c in names], schema=schema)


def write_timeseries_table(table: Any, path: Path) -> Path:
    """``table`` (`timeseries_table`) as Parquet; dictionary encoding for the ids only."""
    import pyarrow.parquet as pq

    pq.write_table(table, path, use_dictionary=["vehicle", "role"])
    return path


# ----------------------------------------------------------------------------- verdict
def verdict_job(run: Any) -> dict[str, Any]:
    """The arguments of `string_verdict` for a run (`RunData`): the string's speeds and
    spacing errors (gap minus desired gap; NaN where there is no gap)."""
    sp = run.signals["gap_m"] - run.signals["desired_gap_m"]
    sp[~np.isfinite(sp)] = np.nan
    return {"scenario": run.scenario, "time_s": run.time_s,
            "speed_mps": run.signals["speed_mps"], "spacing_error_m": sp,
            "vehicle_ids": list(run.vehicle_ids)}


def string_verdict(*, scenario: Any, time_s: np.ndarray, speed_mps: np.ndarray,
                   spacing_error_m: np.ndarray, vehicle_ids: list[str]) -> dict[str, Any]:
    """metrics.json's ``string_stability`` of a run of two or more egos (JSON values;
    ``{"error": ...}`` if the verdict fails: reported, not hidden), and in
    ``string_stability_s`` its wall time (s, the study's import included)."""
    from scenarios.outputs.jsonable import jsonable

    t0 = time.perf_counter()
    try:
        from scenarios.experiments.string_model import run_verdict

        ss: dict[str, Any] = dict(jsonable(run_verdict(scenario, time_s, speed_mps,
                                                       spacing_error_m, vehicle_ids)))
    except Exception as exc:  # noqa: BLE001 - reported, not hidden
        ss = {"error": str(exc)}
    return {"string_stability": ss, "string_stability_s": time.perf_counter() - t0}


def write_string_figure(*, out_dir: str, string_stability: dict[str, Any]) -> dict[str, float]:
    """``string_amplification.png`` of ``string_stability`` (when it has pairs: what
    `analysis.plots.write_run_figures` draws last), apart from the other figures so that
    these need not wait for the verdict; returns ``figures_s``."""
    t0 = time.perf_counter()
    if isinstance(string_stability, dict) and string_stability.get("pairs"):
        from analysis.plots import plot_string_amplification

        plot_string_amplification(string_stability, Path(out_dir) / "string_amplification.png")
    return {"figures_s": time.perf_counter() - t0}


# ----------------------------------------------------------------------------- figures, recording
def outputs_job(run: Any, out_dir: Path, string_stability: dict[str, Any] | None, *,
                recording: bool = False, plots: bool = False,
                parquet: bool = False) -> dict[str, Any]:
    """The arguments of `write_worker_outputs` for the chosen outputs of a run (views of
    its arrays: only the signals those outputs read)."""
    cols = set(RECORDED_COLUMNS if recording else ()) | set(FIGURE_COLUMNS if plots else ())
    if parquet:
        cols = set(signal_names())
    b = run.background
    has_bg = bool(b) and len(b.get("time_s", [])) > 0
    bg_cols = list(b) if parquet else list(_BACKGROUND_RECORDED)
    sc = run.scenario
    return {
        "out_dir": str(out_dir),
        "time_s": run.time_s,
        "steps": run.steps,
        "vehicle_ids": list(run.vehicle_ids),
        "signals": {c: run.signals[c] for c in signal_names() if c in cols},
        "lengths_m": run.lengths_m,
        "road_xyz": run.road_xyz,
        "background": {k: np.asarray(b[k]) for k in bg_cols}
        if (has_bg and (recording or parquet)) else None,
        "recording_name": sc.name,
        "layout": (sc.road.lanes, sc.road.lane_width_m, sc.lead.lane),
        "string_stability": string_stability,
        "recording": recording,
        "plots": plots,
        "parquet": parquet,
        "events": manoeuvre_events_of(run.events),
        **mixed_traffic_lanes(run),
    }


def mixed_traffic_lanes(run: Any) -> dict[str, Any]:
    """Mixed traffic: the lanes the lead and the egos departed in and SUMO's lane
    changes of them, for the recording's 3-D scene (nothing otherwise)."""
    if not run.traffic:
        return {}
    from scenarios.cosim.traffic import lane_records, string_start_lanes

    starts = string_start_lanes(run.scenario)
    return {"lane_changes": lane_records(run.traffic.get("lane_changes", []), set(starts)),
            "start_lanes": starts}


def manoeuvre_events_of(events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The manoeuvres' events of a run (`scenarios.cosim.manoeuvres`): what the
    time-space diagram marks and the recording notes."""
    return [e for e in events if str(e.get("event", "")).startswith("manoeuvre_")]


def write_worker_outputs(*, out_dir: str, time_s: np.ndarray, steps: np.ndarray,
                         vehicle_ids: list[str], signals: dict[str, np.ndarray],
                         lengths_m: np.ndarray | None, road_xyz: np.ndarray | None,
                         background: dict[str, np.ndarray] | None, recording_name: str,
                         layout: tuple[int, float, int],
                         string_stability: dict[str, Any] | None, recording: bool,
                         plots: bool, parquet: bool,
                         events: list[dict[str, Any]] | None = None,
                         lane_changes: list[dict[str, Any]] | None = None,
                         start_lanes: dict[str, int] | None = None) -> dict[str, float]:
    """``timeseries.parquet`` (``parquet``), ``recording.rrd`` (``recording``) and the
    figures (``plots``) of a run into ``out_dir``; returns the wall time (s) of each:
    ``parquet_s`` (the table included), ``recording_s``, ``figures_s`` (each with its
    library's import, if not yet imported)."""
    d = Path(out_dir)
    timings: dict[str, float] = {}
    if parquet:
        t0 = time.perf_counter()
        write_timeseries_table(timeseries_table_of(time_s, steps, vehicle_ids, signals,
                                                   background), d / "timeseries.parquet")
        timings["parquet_s"] = time.perf_counter() - t0
    if recording:
        t0 = time.perf_counter()
        _write_recording(d / "recording.rrd", time_s, vehicle_ids, signals, lengths_m,
                         road_xyz, background, recording_name, layout, string_stability,
                         events or [], lane_changes or [], start_lanes)
        timings["recording_s"] = time.perf_counter() - t0
    if plots:
        t0 = time.perf_counter()
        from analysis.plots import StringSeries, write_run_figures

        gap = signals["gap_m"]
        series = StringSeries(time_s=np.asarray(time_s, dtype=float),
                              vehicles=tuple(vehicle_ids), n_lead=1,
                              speed_mps=signals["speed_mps"], pos_m=signals["pos_m"],
                              gap_m=np.where(np.isinf(gap), np.nan, gap),
                              desired_gap_m=signals["desired_gap_m"])
        write_run_figures(series, d, string_stability, events or ())
        timings["figures_s"] = time.perf_counter() - t0
    return timings


def _write_recording(path: Path, time_s: np.ndarray, ids: list[str],
                     signals: dict[str, np.ndarray], lengths: np.ndarray | None,
                     road_xyz: np.ndarray | None, background: dict[str, np.ndarray] | None,
                     name: str, layout: tuple[int, float, int],
                     string_stability: dict[str, Any] | None,
                     events: list[dict[str, Any]] | None = None,
                     lane_changes: list[dict[str, Any]] | None = None,
                     start_lanes: dict[str, int] | None = None) -> None:
    import pandas as pd

    from analysis.recording import RoadLayout, StringSignals, write_recording_arrays

    blocks = [StringSignals("lead", time_s, ids[:1],
                            {c: signals[c][:, :1] for c in RECORDED_COLUMNS},
                            None if lengths is None else lengths[:1])]
    if len(ids) > 1:
        blocks.append(StringSignals("ego", time_s, ids[1:],
                                    {c: signals[c][:, 1:] for c in RECORDED_COLUMNS},
                                    None if lengths is None else lengths[1:]))
    bg = None if background is None else pd.DataFrame(
        {k: background[k] for k in _BACKGROUND_RECORDED})
    write_recording_arrays(path, blocks, bg, road_xyz, recording_name=name,
                           layout=RoadLayout(*layout), string_stability=string_stability,
                           events=events or (), lane_changes=lane_changes or (),
                           start_lanes=start_lanes)

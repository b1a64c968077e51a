"""Rerun recordings of a run: columnar writing and reading back (the viewer: `analysis.viewer`).

Layout written by :func:`write_recording` (timeline ``sim_time``, a duration in s):

- ``vehicles/<role>/<signal>`` for the lead and the egos: `rerun.Scalars` with one
  instance per vehicle (string order, named ``"<vehicle> <signal>"``), for every signal
  with at least one finite sample; NaN samples are gaps.  Signals: ``speed,
  desired_speed, gap, desired_gap, accel, control, smc/s1, smc/s2, grade, soc``.
- Background vehicles: positions only (``world/vehicles/background``); their speeds are
  in the tidy table.
- ``world/road``: static `rerun.LineStrips3D` of the road centre line with elevation.
- ``world/vehicles/<role>``: `rerun.Points3D`, all vehicles of a role at each time
  (one row per time, partitioned with ``send_columns``), so vehicles may enter and leave.
- A blueprint: speed and gap time-series views of the lead and egos, plus the 3-D view.

Every series goes out with one ``send_columns`` call (no ``rr.log`` per step).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

from acc_ctrl.errors import ConfigError
from analysis.signals import ROLES, STRING_SIGNALS

__all__ = [
    "RECORDED_COLUMNS",
    "SIGNALS",
    "read_recording_summary",
    "read_scalar_series",
    "rerun_cli",
    "verify_recording",
    "StringSignals",
    "write_recording",
    "write_recording_arrays",
]

TIMELINE = "sim_time"

#: tidy column -> entity sub-path under ``vehicles/<role>/`` (from `analysis.signals`)
SIGNALS: dict[str, str] = {s.name: s.entity for s in STRING_SIGNALS if s.entity is not None}
#: Columns of the string that a recording takes: its time series and the 3-D positions.
RECORDED_COLUMNS: tuple[str, ...] = ("x_m", "y_m", "z_m", *SIGNALS)
_ROLE_COLORS = {"lead": (230, 80, 60), "ego": (40, 140, 240), "background": (150, 150, 150)}
_ROLE_RADII_M = {"lead": 1.5, "ego": 1.5, "background": 0.8}


def _vehicle_path(role: str, vehicle: str) -> str:
    return f"vehicles/{role}/{rr.escape_entity_path_part(str(vehicle))}"


def _check_tidy(tidy: pd.DataFrame) -> None:
    for col in ("time_s", "vehicle", "role"):
        if col not in tidy.columns:
            raise ConfigError("tidy", col, "missing column")
    bad = set(tidy["role"].unique()) - set(ROLES)
    if bad:
        raise ConfigError("tidy.role", sorted(bad), f"must be one of {ROLES}")
    pairs = tidy[["vehicle", "role"]].drop_duplicates()
    dup = pairs["vehicle"].duplicated(keep=False)
    if dup.any():
        raise ConfigError("tidy.role", sorted(map(str, pairs.loc[dup, "vehicle"].unique())),
                          "a vehicle must keep one role")


@dataclass(frozen=True)
class StringSignals:
    """Signals of the vehicles of one role (lead or egos) on a common time grid.

    ``signals`` maps tidy column names (``speed_mps``, ...; see `SIGNALS`, plus
    ``x_m, y_m, z_m``) to ``(T, n)`` arrays whose column ``j`` is ``vehicles[j]``.
    """

    role: str
    time_s: np.ndarray
    vehicles: list[str]
    signals: dict[str, np.ndarray]


def _string_blocks_from_tidy(tidy: pd.DataFrame) -> list[StringSignals]:
    """Lead and ego rows of a tidy table as wide blocks (one per role)."""
    cols = [c for c in (*SIGNALS, "x_m", "y_m", "z_m") if c in tidy.columns]
    blocks = []
    by_role = {str(r): g for r, g in tidy.groupby("role", sort=False, observed=True)}
    for role in ("lead", "ego"):
        sub = by_role.get(role)
        if sub is None or sub.empty:
            continue
        order = [str(v) for v in pd.unique(sub["vehicle"])]
        wide = sub.set_index(["time_s", "vehicle"])[cols].unstack("vehicle").sort_index()
        blocks.append(StringSignals(
            role, wide.index.to_numpy(dtype=float), order,
            {c: wide[c].reindex(columns=order).to_numpy(dtype=float) for c in cols},
        ))
    return blocks


def _send_string(rec: rr.RecordingStream, blk: StringSignals) -> list[str]:
    """One entity per signal (an instance per vehicle) and the vehicles' 3-D points.

    ``vehicles/<role>/<signal>`` holds one scalar per vehicle at every time, named by a
    static `rerun.SeriesLines`; a NaN (or inf) sample, e.g. no leader in radar range,
    is a gap.  That is one ``send_columns`` per signal whatever the string length.
    """
    paths: list[str] = []
    t = np.asarray(blk.time_s, dtype=float)
    n = len(blk.vehicles)
    time_col = rr.TimeColumn(TIMELINE, duration=t)
    for col, sub in SIGNALS.items():
        block = blk.signals.get(col)
        if block is None:
            continue
        block = np.asarray(block, dtype=float)
        finite = np.isfinite(block)
        if not finite.any():
            continue
        if not finite.all():
            block = np.where(finite, block, np.nan)
        path = f"vehicles/{blk.role}/{sub}"
        rec.log(path, rr.SeriesLines(names=[f"{v} {sub}" for v in blk.vehicles]), static=True)
        rec.send_columns(
            path, indexes=[time_col],
            columns=rr.Scalars.columns(scalars=block.reshape(-1)).partition([n] * t.size),
        )
        rec.flush()  # hand each signal to the file now: memory stays at one signal's worth
        paths.append(path)
    if {"x_m", "y_m"} <= set(blk.signals):
        x = np.asarray(blk.signals["x_m"], dtype=float)
        y = np.asarray(blk.signals["y_m"], dtype=float)
        z = np.asarray(blk.signals.get("z_m", np.zeros_like(x)), dtype=float)
        xyz = np.stack([x, y, z], axis=-1)  # (T, n, 3)
        path = f"world/vehicles/{blk.role}"
        ok = np.isfinite(xyz).all(axis=-1)
        if ok.all():  # labels once, static; positions per time
            rec.log(path, rr.Points3D.from_fields(
                colors=[_ROLE_COLORS[blk.role]], radii=[_ROLE_RADII_M[blk.role]],
                labels=blk.vehicles), static=True)
            rec.send_columns(path, indexes=[time_col],
                             columns=rr.Points3D.columns(positions=xyz.reshape(-1, 3))
                             .partition([n] * t.size))
        elif ok.any():
            rows = ok.any(axis=1)
            labels = np.broadcast_to(np.array(blk.vehicles, dtype=object), ok.shape)[ok]
            rec.log(path, rr.Points3D.from_fields(colors=[_ROLE_COLORS[blk.role]],
                                                  radii=[_ROLE_RADII_M[blk.role]]), static=True)
            rec.send_columns(
                path, indexes=[rr.TimeColumn(TIMELINE, duration=t[rows])],
                columns=rr.Points3D.columns(positions=xyz[ok], labels=labels.astype(str))
                .partition(ok.sum(axis=1)[rows]),
            )
        paths.append(path)
    return paths


def _send_background(rec: rr.RecordingStream, bg: pd.DataFrame) -> list[str]:
    """Background vehicles come and go: their 3-D points per sample time.

    Their speeds stay in ``timeseries.parquet``: a series per passing car would cost an
    entity each (a quarter of a millisecond apiece) for data nobody plots.
    """
    paths: list[str] = []
    if bg.empty:
        return paths
    if {"x_m", "y_m"} <= set(bg.columns):
        xyz = np.column_stack([
            bg["x_m"].to_numpy(float), bg["y_m"].to_numpy(float),
            bg["z_m"].to_numpy(float) if "z_m" in bg.columns else np.zeros(len(bg)),
        ])
        tt = bg["time_s"].to_numpy(float)
        ok = np.isfinite(xyz).all(axis=1)
        if ok.any():
            order = np.argsort(tt[ok], kind="stable")
            times, counts = np.unique(tt[ok][order], return_counts=True)
            path = "world/vehicles/background"
            rec.log(path, rr.Points3D.from_fields(colors=[_ROLE_COLORS["background"]],
                                                  radii=[_ROLE_RADII_M["background"]]),
                    static=True)
            rec.send_columns(
                path, indexes=[rr.TimeColumn(TIMELINE, duration=times)],
                columns=rr.Points3D.columns(positions=xyz[ok][order]).partition(counts),
            )
            paths.append(path)
    return paths


def _blueprint(scalar_paths: Iterable[str]) -> rrb.Blueprint:
    def pick(*names: str) -> list[str]:
        return [f"+ /{p}" for p in scalar_paths
                if not p.startswith("vehicles/background/") and p.rsplit("/", 1)[-1] in names]

    speeds = rrb.TimeSeriesView(name="Speeds (m/s)", origin="/vehicles",
                                contents=pick("speed", "desired_speed") or "-/**")
    gaps = rrb.TimeSeriesView(name="Gaps (m)", origin="/vehicles",
                              contents=pick("gap", "desired_gap") or "-/**")
    control_view = rrb.TimeSeriesView(name="Accel and control", origin="/vehicles",
                                      contents=pick("accel", "control") or "-/**")
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(speeds, gaps, row_shares=[1, 1]),
            rrb.Vertical(rrb.Spatial3DView(name="Road", origin="/world"), control_view,
                         row_shares=[2, 1]),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


def write_recording(
    path: str | os.PathLike[str],
    tidy: pd.DataFrame,
    road_xyz: np.ndarray | None,
    application_id: str = "hev-acc",
    recording_name: str | None = None,
) -> Path:
    """Write a run to a ``.rrd`` file, atomically.

    Parameters
    ----------
    path : path-like
        Target file (``.rrd``). Written as a temporary file in the same directory, then
        renamed, so a reader never sees a half-written recording.
    tidy : pandas.DataFrame
        Columns ``time_s`` (s), ``vehicle``, ``role`` (``lead``/``ego``/``background``)
        and any of ``x_m, y_m, z_m`` (m), ``speed_mps, desired_speed_mps`` (m/s),
        ``gap_m, desired_gap_m`` (m), ``accel_mps2`` (m/s**2), ``control_u``, ``s1_mps``
        (m/s), ``s2_n`` (N), ``grade_pct`` (%), ``soc`` (-).
    road_xyz : numpy.ndarray, shape (k, 3), m, or None
        Road centre line with elevation, in the same frame as ``x_m, y_m, z_m``.
    application_id : str, optional
        Rerun application id (the viewer keys blueprints by it).
    recording_name : str, optional
        Name shown in the viewer; default: the file's stem.

    Returns
    -------
    pathlib.Path
        The path written.
    """
    _check_tidy(tidy)
    bg = tidy[tidy["role"] == "background"]
    return _write(path, _string_blocks_from_tidy(tidy), bg, road_xyz, application_id,
                  recording_name)


def write_recording_arrays(
    path: str | os.PathLike[str],
    blocks: Sequence[StringSignals],
    background: pd.DataFrame | None,
    road_xyz: np.ndarray | None,
    application_id: str = "hev-acc",
    recording_name: str | None = None,
) -> Path:
    """`write_recording` from wide arrays (what the co-simulation holds): no table.

    Parameters
    ----------
    blocks : sequence of StringSignals
        The lead and the egos, one block per role.
    background : pandas.DataFrame or None
        Tidy rows of the background vehicles (``time_s, vehicle, speed_mps, x_m, y_m,
        z_m``), sampled at their own rate.
    """
    for blk in blocks:
        if blk.role not in ("lead", "ego"):
            raise ConfigError("blocks.role", blk.role, "must be lead or ego")
    bg = background if background is not None else pd.DataFrame(
        {"time_s": [], "vehicle": [], "speed_mps": []})
    return _write(path, list(blocks), bg, road_xyz, application_id, recording_name)


def _write(
    path: str | os.PathLike[str],
    blocks: list[StringSignals],
    bg: pd.DataFrame,
    road_xyz: np.ndarray | None,
    application_id: str,
    recording_name: str | None,
) -> Path:
    road = None
    if road_xyz is not None:
        road = np.asarray(road_xyz, dtype=float)
        if road.ndim != 2 or road.shape[1] != 3 or road.shape[0] < 2:
            raise ConfigError("road_xyz", road.shape, "must have shape (k >= 2, 3)")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{uuid.uuid4().hex}.tmp")

    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    try:
        rec.save(tmp)
        rec.send_recording_name(recording_name or out.stem)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if road is not None:
            rec.log("world/road", rr.LineStrips3D([road], colors=[(90, 90, 90)], radii=[0.5]),
                    static=True)
        scalar_paths: list[str] = []
        for blk in blocks:
            scalar_paths += _send_string(rec, blk)
        scalar_paths += _send_background(rec, bg)
        rec.send_blueprint(_blueprint(scalar_paths), make_active=True, make_default=True)
        rec.flush()
        rec.disconnect()  # closes the file sink and writes the footer
        os.replace(tmp, out)
    except BaseException:
        rec.disconnect()
        tmp.unlink(missing_ok=True)
        raise
    return out


def rerun_cli() -> str:
    """Path of the ``rerun`` executable (next to this Python first, then on PATH)."""
    local = Path(sys.executable).with_name("rerun")
    if local.exists():
        return str(local)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("rerun CLI not found (pip install rerun-sdk)")
    return found


def verify_recording(path: str | os.PathLike[str]) -> None:
    """Run ``rerun rrd verify`` on a file; raise `RuntimeError` with its output on failure."""
    proc = subprocess.run([rerun_cli(), "rrd", "verify", str(path)],
                          capture_output=True, text=True, timeout=120, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"rerun rrd verify {path}: {proc.stderr.strip() or proc.stdout}")


def read_recording_summary(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What a ``.rrd`` file holds, read with Rerun's own reader (`rerun.chunk.RrdReader`).

    Parameters
    ----------
    path : path-like
        A ``.rrd`` file.

    Returns
    -------
    dict
        ``application_id``, ``recording_id``, ``entities``: ``{entity_path: {"rows":
        int, "static_rows": int, "static": bool, "components": [str], "timelines":
        [str]}}`` (paths without the leading ``/``; ``rows`` counts temporal rows and
        ``static_rows`` static ones, summed over chunks; ``static`` is True iff the entity
        has static data only; ``/__properties`` left out),
        ``time_range_s``: ``(t_min, t_max)`` on ``sim_time`` or None,
        ``has_blueprint``: bool, ``blueprint_entities``: number of blueprint entities.
    """
    from rerun.chunk import RrdReader

    reader = RrdReader(Path(path))
    recordings = reader.recordings()
    if not recordings:
        raise ConfigError("path", str(path), "no recording store in file")
    store = recordings[0]
    entities: dict[str, dict[str, Any]] = {}
    t_min, t_max = np.inf, -np.inf
    for chunk in reader.stream(store=store).to_chunks():
        ent = chunk.entity_path.lstrip("/")
        if ent.startswith("__properties"):
            continue
        batch = chunk.to_record_batch()
        comps = [f.name for f in batch.schema
                 if (f.metadata or {}).get(b"rerun:kind") == b"data"]
        info = entities.setdefault(ent, {"rows": 0, "static_rows": 0, "static": True,
                                         "components": [], "timelines": []})
        info["static_rows" if chunk.is_static else "rows"] += chunk.num_rows
        info["static"] = info["static"] and chunk.is_static
        info["components"] = sorted(set(info["components"]) | set(comps))
        info["timelines"] = sorted(set(info["timelines"]) | set(chunk.timeline_names))
        if TIMELINE in batch.schema.names and chunk.num_rows:
            ns = batch.column(TIMELINE).cast("int64").to_numpy()
            t_min = min(t_min, ns.min() * 1e-9)
            t_max = max(t_max, ns.max() * 1e-9)
    blueprints = reader.blueprints()
    n_bp = sum(len({c.entity_path for c in reader.stream(store=b).to_chunks()})
               for b in blueprints)
    return {
        "application_id": store.application_id,
        "recording_id": store.recording_id,
        "entities": dict(sorted(entities.items())),
        "time_range_s": (float(t_min), float(t_max)) if np.isfinite(t_min) else None,
        "has_blueprint": bool(blueprints) and n_bp > 0,
        "blueprint_entities": n_bp,
    }


def read_scalar_series(
    path: str | os.PathLike[str], entity_path: str
) -> tuple[np.ndarray, np.ndarray]:
    """Read one Scalars series back: ``(time_s, values)`` sorted by time.

    Parameters
    ----------
    path : path-like
        A ``.rrd`` file.
    entity_path : str
        e.g. ``"vehicles/ego/speed"`` (with or without leading ``/``).

    Returns
    -------
    time_s : ndarray (T,)
    values : ndarray (T,) for one instance per time, (T, n) for n (one per vehicle)
    """
    from rerun.chunk import RrdReader

    want = "/" + entity_path.lstrip("/")
    times, values = [], []
    width = 1
    for chunk in RrdReader(Path(path)).stream().to_chunks():
        if chunk.entity_path != want or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        col = batch.column("Scalars:scalars")
        times.append(batch.column(TIMELINE).cast("int64").to_numpy() * 1e-9)
        flat = col.flatten().to_numpy(zero_copy_only=False)
        width = max(1, flat.size // max(len(col), 1))
        values.append(flat.reshape(len(col), width))
    if not times:
        raise KeyError(entity_path)
    t = np.concatenate(times)
    v = np.concatenate(values)
    order = np.argsort(t, kind="stable")
    v = v[order]
    return t[order], (v[:, 0] if width == 1 else v)

"""Rerun recordings of a run: columnar writing, reading back, opening the viewer.

Layout written by :func:`write_recording` (timeline ``sim_time``, a duration in s):

- ``vehicles/<role>/<signal>`` for the lead and the egos: `rerun.Scalars` with one
  instance per vehicle (string order, named ``"<vehicle> <signal>"``), for every signal
  with at least one finite sample; NaN samples are gaps.  Signals: ``speed,
  desired_speed, gap, desired_gap, accel, control, smc/s1, smc/s2, grade, soc``.
- ``vehicles/background/<vehicle>/speed``: one series per background vehicle.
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
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

from acc_ctrl.errors import ConfigError

__all__ = [
    "SIGNALS",
    "read_recording_summary",
    "read_scalar_series",
    "rerun_cli",
    "verify_recording",
    "view_main",
    "write_recording",
]

TIMELINE = "sim_time"

#: tidy column -> entity sub-path under ``vehicles/<role>/<vehicle>/``
SIGNALS: dict[str, str] = {
    "speed_mps": "speed",
    "desired_speed_mps": "desired_speed",
    "gap_m": "gap",
    "desired_gap_m": "desired_gap",
    "accel_mps2": "accel",
    "control_u": "control",
    "s1": "smc/s1",
    "s2": "smc/s2",
    "grade_pct": "grade",
    "soc": "soc",
}
ROLES = ("lead", "ego", "background")
_BACKGROUND_SIGNALS = ("speed_mps",)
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


def _send_scalars(rec: rr.RecordingStream, tidy: pd.DataFrame) -> list[str]:
    """Scalar series; returns the entity paths written.

    Lead and egos: one entity per (role, signal), ``vehicles/<role>/<signal>``, holding
    one scalar per vehicle at every time (an instance per vehicle, named by a static
    `rerun.SeriesLines`; a NaN sample, e.g. no leader in radar range, is a gap).  That
    is one ``send_columns`` per signal whatever the string length, so the recording
    costs the same for 5 or 500 egos.  Background vehicles come and go: one entity per
    vehicle, ``vehicles/background/<vehicle>/speed``.
    """
    paths: list[str] = []
    present = [c for c in SIGNALS if c in tidy.columns]
    by_role = {str(r): g for r, g in tidy.groupby("role", sort=False, observed=True)}
    for role in ("lead", "ego"):
        sub = by_role.get(role)
        if sub is None or sub.empty:
            continue
        order = pd.unique(sub["vehicle"])
        wide = sub.set_index(["time_s", "vehicle"])[present].unstack("vehicle")
        wide = wide.sort_index()
        t = wide.index.to_numpy(dtype=float)
        n = len(order)
        time_col = rr.TimeColumn(TIMELINE, duration=t)
        for col in present:
            block = wide[col].reindex(columns=order).to_numpy(dtype=float)
            if not np.isfinite(block).any():
                continue
            path = f"vehicles/{role}/{SIGNALS[col]}"
            rec.log(path, rr.SeriesLines(names=[f"{v} {SIGNALS[col]}" for v in order]),
                    static=True)
            rec.send_columns(
                path, indexes=[time_col],
                columns=rr.Scalars.columns(scalars=block.reshape(-1)).partition([n] * t.size),
            )
            paths.append(path)
    bg = by_role.get("background", tidy.iloc[:0])
    for vehicle, g in bg.groupby("vehicle", sort=True, observed=True):
        g = g.sort_values("time_s")
        t = g["time_s"].to_numpy(dtype=float)
        for col in _BACKGROUND_SIGNALS:
            y = g[col].to_numpy(dtype=float) if col in g.columns else np.array([])
            ok = np.isfinite(y)
            if not ok.any():
                continue
            path = f"{_vehicle_path('background', str(vehicle))}/{SIGNALS[col]}"
            rec.send_columns(
                path,
                indexes=[rr.TimeColumn(TIMELINE, duration=t[ok])],
                columns=rr.Scalars.columns(scalars=y[ok]),
            )
            paths.append(path)
    return paths


def _send_points(rec: rr.RecordingStream, tidy: pd.DataFrame) -> list[str]:
    """Vehicle positions, one Points3D entity per role, partitioned per time."""
    if not {"x_m", "y_m"} <= set(tidy.columns):
        return []
    paths = []
    for role, g in tidy.groupby("role", sort=True):
        xyz = np.column_stack([
            g["x_m"].to_numpy(float), g["y_m"].to_numpy(float),
            g["z_m"].to_numpy(float) if "z_m" in g.columns else np.zeros(len(g)),
        ])
        ok = np.isfinite(xyz).all(axis=1)
        if not ok.any():
            continue
        g = g.loc[ok]
        xyz = xyz[ok]
        order = np.argsort(g["time_s"].to_numpy(float), kind="stable")
        t_sorted = g["time_s"].to_numpy(float)[order]
        times, counts = np.unique(t_sorted, return_counts=True)
        path = f"world/vehicles/{role}"
        rec.log(path, rr.Points3D.from_fields(colors=[_ROLE_COLORS[str(role)]],
                                              radii=[_ROLE_RADII_M[str(role)]]), static=True)
        fields: dict[str, Any] = {"positions": xyz[order]}
        if role != "background":  # labels for the few controlled cars only
            fields["labels"] = g["vehicle"].astype(str).to_numpy()[order]
        rec.send_columns(
            path,
            indexes=[rr.TimeColumn(TIMELINE, duration=times)],
            columns=rr.Points3D.columns(**fields).partition(counts),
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
        ``gap_m, desired_gap_m`` (m), ``accel_mps2`` (m/s**2), ``control_u``, ``s1``
        (m/s), ``s2`` (N), ``grade_pct`` (%), ``soc`` (-).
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
        scalar_paths = _send_scalars(rec, tidy)
        _send_points(rec, tidy)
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


def view_main(run_dir: str | os.PathLike[str]) -> subprocess.Popen[bytes]:
    """Open ``run_dir/recording.rrd`` in the Rerun viewer (non-blocking).

    Returns
    -------
    subprocess.Popen
        The viewer process.
    """
    rrd = Path(run_dir) / "recording.rrd"
    if not rrd.is_file():
        raise FileNotFoundError(rrd)
    return subprocess.Popen([rerun_cli(), str(rrd)])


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

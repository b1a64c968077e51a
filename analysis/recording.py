"""Rerun recordings of a run: columnar writing and reading back (the viewer: `analysis.viewer`).

Layout written by :func:`write_recording` (timeline ``sim_time``, a duration in s):

Time series, at every sample:

- ``vehicles/<role>/<signal>`` for the lead and the egos: `rerun.Scalars` with one
  instance per vehicle (string order), for every signal with at least one finite
  sample; NaN samples are gaps.  Signals (`analysis.signals`): ``speed,
  desired_speed, gap, desired_gap, accel, control, force, smc/s1, smc/s2, grade,
  soc``.  A static `rerun.SeriesLines` names each line ``"<vehicle> <signal>"`` and
  colours it: the lead red, the egos from blue (the first) to green (the last), a
  desired value (``desired_speed``, ``desired_gap``) in a light tint of its
  vehicle's colour and half as wide as the measured one.
- Background vehicles have no time series (their speeds are in the tidy table).

String gains, static, when a string-stability result is given (strings of two or more
egos; see `analysis.string_stability`):

- ``string/l2_gain``: `rerun.BarChart` of the L2 speed gain of each link,
  ``||e_v,k|| / ||e_v,k-1||``, against the follower's position ``k = 1..n`` in the
  string (``ego0`` is 1, its predecessor the lead);
- ``string/amplification``: ``||e_v,k|| / ||e_v,lead||``, the amplification from the
  lead down to position ``k``.
  A link whose predecessor is not excited has no gain: it is drawn as 0.

Manoeuvres (``[[manoeuvre]]``; `scenarios.cosim.manoeuvres`), when the run had any:

- ``events/manoeuvres``: `rerun.TextLog`, one line per event at its time (commanded,
  a join's gap open, lane changed, the follower's new leader, a re-formed string), shown
  in a text-log view beside the 3-D scene.  The 3-D scene draws a vehicle that
  changed lane in a manoeuvre (a leaver, a joiner, a string changing lane) in the lane
  it was in at each time, from these events (`lane_offsets_m`): the box moves across at
  the step SUMO moved it (SUMO's lane change is instantaneous, as its vehicles are).
  In mixed traffic the lead and the egos are drawn the same way from the lanes they
  departed in and SUMO's lane-change output.

3-D scene under ``world`` (Z up, m), at most `SCENE_RATE_HZ` samples per second and
at most `SCENE_MAX_POSES` vehicle poses of the string in all (every `scene_stride`-th
sample: every sample at the default 0.1 s step, every 10th at 0.01 s; a 500-ego
string of 600 s at every 2nd, 5 Hz, which keeps the peak memory of such a run under
1 GiB; the time series keep every sample).  Its coordinates are the network's
less a local origin, the road's first point (``x, y``; elevation kept), stored on
``world`` as static ``origin_x_m, origin_y_m`` (`rerun.AnyValues`): networks in
projected coordinates (the bundled road's are ~10^7 m) would otherwise lose the
metres to Rerun's 32-bit floats.

- ``world/road``: static `rerun.Mesh3D`, the road surface as a ribbon ``lanes *
  lane_width_m`` wide about the centre line (the lanes spread about it, as
  `sumo_nets.netbuild` builds them), at the road's elevation;
  ``world/road/lanes``: static `rerun.LineStrips3D`, the lanes' boundaries.
- ``world/vehicles/lead``: the lead's pose over time as a `rerun.Transform3D` (box
  centre and rotation) and its static `rerun.Boxes3D` at that transform's origin
  (labelled with its id), so that the 3-D view can follow the lead.
- ``world/vehicles/ego`` and ``world/vehicles/background``: `rerun.Boxes3D`, one
  instance per vehicle present at each time (the background at its own sample times,
  ``output.background_every_s``); the egos' labelled with their ids (the viewer
  shows the labels of an entity with few instances by itself; for a long string,
  switch them on in the view).

A box is length x 1.8 m x 1.5 m: the lead's and each ego's length as the run sized
them, 5 m for background cars (`SUMO_CAR_SIZE_M`, SUMO's passenger car; no vehicle
type of a run sets a width or a height).  It sits on the road with its front at the
vehicle's position (SUMO's position is the front bumper), rotated to the road's
direction (heading and grade) on the segment of the centre line under the front
bumper, found from ``pos_m`` (SUMO's lane position, a 3-D arc length); without
``pos_m`` or a road a box faces east.  Colours by role: lead red, egos blue,
background grey.  The lead and the egos are drawn in their lane
(`RoadLayout.string_lane`, or the lane a manoeuvre moved them to: their recorded
``x_m, y_m`` lie on the centre line);
background positions are SUMO's own, in their lanes.

Blueprint (the layout the viewer opens on):

- left, tabs: **String** (opens first): speeds with the desired speeds, gaps with the
  desired gaps, control u, traction force and, when the egos' sliding surfaces are
  finite (SMC), s1 and s2; these views show the lead, the first and the last ego
  (the other egos are hidden there by a per-view ``visible_series`` override, so
  that 500 egos stay readable); **All egos** (more than two egos): the same views
  with every ego (legend off beyond 10 egos); **Accel, SoC, grade**.
- right: the 3-D view, following the lead (`rerun.blueprint.EyeControls3D` with
  ``tracking_entity`` the lead; the eye starts ahead of it, to the left and above,
  looking back at it and the string behind), and the string gains (tabs: per link,
  from the lead).

Every series goes out with one ``send_columns`` call per entity (no ``rr.log`` per
step).
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Iterable, Mapping, Sequence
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
    "SCENE_RATE_HZ",
    "SCENE_MAX_POSES",
    "SUMO_CAR_SIZE_M",
    "RoadLayout",
    "lane_offsets_m",
    "read_blueprint",
    "scene_stride",
    "string_gains",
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
#: Columns of the string that a recording takes: its time series and what places the
#: vehicles in 3-D (``pos_m`` orients them along the road).
RECORDED_COLUMNS: tuple[str, ...] = ("x_m", "y_m", "z_m", "pos_m", *SIGNALS)
#: The 3-D scene is sampled at most this often (the time series keep every sample), Hz.
SCENE_RATE_HZ = 10.0
#: ... and holds at most this many vehicle poses of the string (28 bytes each, about
#: twice that while Rerun writes them).
SCENE_MAX_POSES = 1_600_000
#: SUMO's passenger car (length, width, height), m: the size of every vehicle type a
#: run does not size itself (none sets width or height; the background sets nothing).
SUMO_CAR_SIZE_M = (5.0, 1.8, 1.5)
#: Entity of the lead's pose, which the 3-D view follows.
LEAD_ENTITY = "world/vehicles/lead"
#: Time-series entities that are desired values (drawn in a light tint, thinner).
_DESIRED = ("desired_speed", "desired_gap")
_ROLE_COLORS = {"lead": (230, 70, 50), "ego": (40, 120, 240), "background": (150, 150, 150)}
#: Ego lines go from the first colour (first ego) to the second (last ego).
_EGO_RAMP = ((40, 110, 235), (30, 170, 90))
_LINE_WIDTH = 2.0
_ROAD_COLOR = (72, 75, 82)
_LANE_LINE_COLOR = (235, 235, 235)
_LANE_LINE_RADIUS_M = 0.08
_LANE_LINE_LIFT_M = 0.05  # above the surface, so the lines are not hidden in it
#: Where the 3-D eye starts, relative to the lead: ahead, to the left, above (m); it
#: looks back at the lead, the string behind it.
_EYE_AHEAD_M, _EYE_LEFT_M, _EYE_UP_M = 30.0, 15.0, 12.0
#: Beyond this many egos the "All egos" views hide their legend (one entry per ego).
_LEGEND_MAX_EGOS = 10
#: A series of at least this many values is flushed to the file as soon as it is sent.
_FLUSH_VALUES = 1_000_000
_GAIN_COLOR = (40, 120, 240)
_AMPLIFICATION_COLOR = (230, 120, 40)


@dataclass(frozen=True)
class RoadLayout:
    """The road's cross-section as the 3-D view draws it.

    Attributes
    ----------
    lanes : int
        Lanes of the road, spread about its centre line.
    lane_width_m : float
        Width of a lane, m.
    string_lane : int
        Lane of the lead and the egos (0: the rightmost, as in SUMO).
    """

    lanes: int = 1
    lane_width_m: float = 3.5
    string_lane: int = 0

    def __post_init__(self) -> None:
        if int(self.lanes) != self.lanes or self.lanes < 1:
            raise ConfigError("layout.lanes", self.lanes, "must be an integer >= 1")
        if not (np.isfinite(self.lane_width_m) and self.lane_width_m > 0):
            raise ConfigError("layout.lane_width_m", self.lane_width_m, "must be > 0")
        if int(self.string_lane) != self.string_lane or not 0 <= self.string_lane < self.lanes:
            raise ConfigError("layout.string_lane", self.string_lane,
                              f"must be a lane index in 0..{self.lanes - 1}")

    @property
    def width_m(self) -> float:
        """Width of the road, m."""
        return self.lanes * self.lane_width_m

    @property
    def string_offset_m(self) -> float:
        """Distance of the string's lane centre to the right of the centre line, m."""
        return ((self.lanes - 1) / 2 - self.string_lane) * self.lane_width_m


def scene_stride(time_s: np.ndarray, n_vehicles: int = 1) -> int:
    """Every how many samples the 3-D scene of ``n_vehicles`` is written: at most
    `SCENE_RATE_HZ`, at most `SCENE_MAX_POSES` poses."""
    t = np.asarray(time_s, dtype=float)
    if t.size < 2:
        return 1
    step_s = float(np.median(np.diff(t)))
    by_rate = math.ceil(1.0 / (SCENE_RATE_HZ * step_s) - 1e-9) if step_s > 0 else 1
    rows_max = SCENE_MAX_POSES // max(n_vehicles, 1)  # ceil(size / stride) <= rows_max
    by_size = math.ceil(t.size / rows_max) if rows_max >= 1 else t.size
    return max(1, by_rate, by_size)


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
    ``x_m, y_m, z_m, pos_m``) to ``(T, n)`` arrays whose column ``j`` is
    ``vehicles[j]``.  ``lengths_m`` (``(n,)``, m) sizes their boxes in 3-D (None:
    `SUMO_CAR_SIZE_M`).
    """

    role: str
    time_s: np.ndarray
    vehicles: list[str]
    signals: dict[str, np.ndarray]
    lengths_m: np.ndarray | None = None


def _string_blocks_from_tidy(tidy: pd.DataFrame,
                             lengths_m: Mapping[str, float] | None) -> list[StringSignals]:
    """Lead and ego rows of a tidy table as wide blocks (one per role)."""
    cols = [c for c in RECORDED_COLUMNS if c in tidy.columns]
    blocks = []
    by_role = {str(r): g for r, g in tidy.groupby("role", sort=False, observed=True)}
    for role in ("lead", "ego"):
        sub = by_role.get(role)
        if sub is None or sub.empty:
            continue
        order = [str(v) for v in pd.unique(sub["vehicle"])]
        wide = sub.set_index(["time_s", "vehicle"])[cols].unstack("vehicle").sort_index()
        lengths = None if lengths_m is None else np.array(
            [lengths_m.get(v, SUMO_CAR_SIZE_M[0]) for v in order], dtype=float)
        blocks.append(StringSignals(
            role, wide.index.to_numpy(dtype=float), order,
            {c: wide[c].reindex(columns=order).to_numpy(dtype=float) for c in cols}, lengths,
        ))
    return blocks


# ----------------------------------------------------------------------------- colours
def _series_colors(role: str, n: int) -> np.ndarray:
    """``(n, 3)`` uint8 line colours of a role's vehicles (egos: a ramp down the string)."""
    if role != "ego":
        return np.tile(np.array(_ROLE_COLORS[role], dtype=np.uint8), (n, 1))
    a, b = (np.array(c, dtype=float) for c in _EGO_RAMP)
    w = np.linspace(0.0, 1.0, n)[:, None] if n > 1 else np.zeros((1, 1))
    return np.rint(a + (b - a) * w).astype(np.uint8)


def _tint(colors: np.ndarray, share_white: float = 0.55) -> np.ndarray:
    """Colours mixed with white (the desired values' lines)."""
    return np.rint(colors + (255.0 - colors) * share_white).astype(np.uint8)


# ----------------------------------------------------------------------------- time series
def _send_series(rec: rr.RecordingStream, blk: StringSignals) -> list[str]:
    """One entity per signal, an instance per vehicle, in one ``send_columns`` each.

    ``vehicles/<role>/<signal>`` holds one scalar per vehicle at every time, named and
    coloured by a static `rerun.SeriesLines`; a NaN (or inf) sample, e.g. no leader
    in radar range, is a gap.
    """
    paths: list[str] = []
    t = np.asarray(blk.time_s, dtype=float)
    n = len(blk.vehicles)
    time_col = rr.TimeColumn(TIMELINE, duration=t)
    colors = _series_colors(blk.role, n)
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
        desired = sub in _DESIRED
        path = f"vehicles/{blk.role}/{sub}"
        rec.log(path, rr.SeriesLines(
            names=[f"{v} {sub}" for v in blk.vehicles],
            colors=_tint(colors) if desired else colors,
            widths=np.full(n, _LINE_WIDTH / 2 if desired else _LINE_WIDTH, dtype=np.float32),
        ), static=True)
        rec.send_columns(
            path, indexes=[time_col],
            columns=rr.Scalars.columns(scalars=block.reshape(-1)).partition([n] * t.size),
        )
        if block.size >= _FLUSH_VALUES:  # hand it to the file now: memory stays at one
            rec.flush()  # signal's worth (a flush costs ~4 ms: not for small ones)
        paths.append(path)
    return paths


# ----------------------------------------------------------------------------- 3-D
@dataclass(frozen=True)
class _RoadFrame:
    """Per segment of the centre line: where it starts (3-D arc length) and its axes."""

    start_m: np.ndarray  # (k,) 3-D arc length of each point of the centre line, m
    tangent: np.ndarray  # (k-1, 3) unit direction of travel (with the grade)
    up: np.ndarray  # (k-1, 3) unit normal of the road surface (perpendicular to tangent)
    right: np.ndarray  # (k-1, 3) unit horizontal, to the right of the direction of travel
    quat_xyzw: np.ndarray  # (k-1, 4) the rotation taking x to tangent and z to up


def _road_frame(road: np.ndarray | None) -> _RoadFrame:
    """Axes of each segment of ``road`` (``(k, 3)``, m); a flat road east without one."""
    if road is None:
        road = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    d = np.diff(road, axis=0)
    horizontal = np.hypot(d[:, 0], d[:, 1])
    heading = np.arctan2(d[:, 1], d[:, 0])
    pitch = np.arctan2(d[:, 2], np.maximum(horizontal, 1e-12))
    ch, sh, cp, sp = np.cos(heading), np.sin(heading), np.cos(pitch), np.sin(pitch)
    tangent = np.column_stack([cp * ch, cp * sh, sp])
    up = np.column_stack([-sp * ch, -sp * sh, cp])
    right = np.column_stack([sh, -ch, np.zeros_like(ch)])
    # yaw about z (heading) after a rotation about y by -pitch (nose up on a climb)
    s1, c1 = np.sin(heading / 2), np.cos(heading / 2)
    s2, c2 = np.sin(-pitch / 2), np.cos(-pitch / 2)
    quat = np.column_stack([-s1 * s2, c1 * s2, s1 * c2, c1 * c2])
    start = np.concatenate([[0.0], np.cumsum(np.linalg.norm(d, axis=1))])
    return _RoadFrame(start, tangent, up, right, quat)


def _segment(frame: _RoadFrame, pos_m: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
    """Index of the segment under each lane position (m); 0 without positions."""
    if pos_m is None or frame.tangent.shape[0] == 1:
        return np.zeros(shape, dtype=np.int32)
    idx = np.searchsorted(frame.start_m, pos_m, side="right").astype(np.int32)  # NaN: the end
    idx -= 1
    return np.clip(idx, 0, frame.tangent.shape[0] - 1, out=idx)


def _box_poses(frame: _RoadFrame, front_xyz: np.ndarray, seg: np.ndarray,
               length_m: np.ndarray | float, height_m: float,
               offset_m: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``(..., 3)`` and rotations ``(..., 4)`` (xyzw), float32, of boxes whose
    front is at ``front_xyz`` (float32, m; overwritten by the centres) moved
    ``offset_m`` to the right (one offset, or one per box: ``seg``'s shape), on
    segments ``seg``."""
    # In place, through one scratch array: at 500 egos x 6000 samples each (..., 3)
    # float32 array is 36 MB, and the run's buffers are all in memory.
    centre = front_xyz
    if np.ndim(offset_m) == 0:
        shift = (offset_m * frame.right + 0.5 * height_m * frame.up).astype(np.float32)
        scratch = np.take(shift, seg, axis=0)
        centre += scratch
    else:  # per box (vehicles that changed lane)
        scratch = np.take(frame.right.astype(np.float32), seg, axis=0)
        scratch *= np.asarray(offset_m, dtype=np.float32)[..., None]
        centre += scratch
        np.take((0.5 * height_m * frame.up).astype(np.float32), seg, axis=0, out=scratch)
        centre += scratch
    np.take(frame.tangent.astype(np.float32), seg, axis=0, out=scratch)
    scratch *= (0.5 * np.asarray(length_m, dtype=np.float32))[..., None]
    centre -= scratch
    del scratch
    return centre, np.take(frame.quat_xyzw.astype(np.float32), seg, axis=0)


def _solid(**fields: Any) -> rr.Boxes3D:
    return rr.Boxes3D.from_fields(fill_mode=rr.components.FillMode.Solid, **fields)


def _send_boxes(rec: rr.RecordingStream, path: str, t_s: np.ndarray, centre: np.ndarray,
                quat: np.ndarray, half_sizes: np.ndarray, labels: Sequence[str] | None,
                color: tuple[int, int, int]) -> None:
    """``(R, n)`` boxes at ``R`` times: one instance per finite centre at each time.

    All present throughout: sizes and labels once (static), centres and rotations per
    time.  Otherwise sizes and labels go with each time's instances.
    """
    ok = np.isfinite(centre).all(axis=-1)
    n = ok.shape[1]
    if ok.all():
        rec.log(path, _solid(half_sizes=half_sizes, labels=labels, colors=[color]), static=True)
        columns = rr.Boxes3D.columns(centers=centre.reshape(-1, 3),
                                     quaternions=quat.reshape(-1, 4)).partition([n] * len(t_s))
    else:
        rec.log(path, _solid(colors=[color]), static=True)
        extra: dict[str, Any] = {}
        if labels is not None:
            extra["labels"] = np.broadcast_to(np.array(labels, dtype=object), ok.shape)[ok] \
                .astype(str)
        columns = rr.Boxes3D.columns(
            half_sizes=np.broadcast_to(half_sizes, (*ok.shape, 3))[ok], centers=centre[ok],
            quaternions=quat[ok], **extra,
        ).partition(ok.sum(axis=1))  # a time without any vehicle clears the boxes
    rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t_s)], columns=columns)


def _half_sizes(lengths_m: np.ndarray | None, n: int) -> np.ndarray:
    length, width, height = SUMO_CAR_SIZE_M
    lengths = np.full(n, length) if lengths_m is None else np.asarray(lengths_m, dtype=float)
    if lengths.shape != (n,) or not (np.isfinite(lengths) & (lengths > 0)).all():
        raise ConfigError("lengths_m", lengths.tolist()[:5], f"must be {n} lengths > 0 (m)")
    return np.column_stack([lengths / 2, np.full(n, width / 2), np.full(n, height / 2)]) \
        .astype(np.float32)


@dataclass(frozen=True)
class _Eye:
    """Where the 3-D view looks first: the lead's first pose."""

    look_target: np.ndarray
    position: np.ndarray


#: Events that move a vehicle to another lane: a manoeuvre's (`scenarios.cosim.
#: manoeuvres`) and SUMO's own lane changes of mixed traffic (`scenarios.cosim.traffic.
#: lane_records`).
LANE_CHANGE_EVENTS = ("manoeuvre_lane_changed", "lane_changed")


def lane_offsets_m(vehicles: Sequence[str], time_s: np.ndarray,
                   events: Sequence[Mapping[str, Any]], layout: RoadLayout,
                   start_lanes: Mapping[str, int] | None = None) -> np.ndarray | None:
    """Each vehicle's offset right of the centre line at each time ``(T, n)``, m, from
    its lane changes (`LANE_CHANGE_EVENTS`: ``vehicle``, ``time_s``, ``to_lane``).  The
    lane a vehicle starts in is ``start_lanes``' where given (mixed traffic: where it
    departed), else its first change's ``from_lane`` where that has one, else the
    string's.  None where every one of ``vehicles`` stays in the string's lane."""
    index = {v: j for j, v in enumerate(vehicles)}
    changes = sorted((ev for ev in events
                      if ev.get("event") in LANE_CHANGE_EVENTS
                      and ev.get("vehicle") in index and ev.get("to_lane") is not None),
                     key=lambda ev: float(ev["time_s"]))
    starts = {index[v]: int(x) for v, x in (start_lanes or {}).items() if v in index}
    if not changes and all(x == layout.string_lane for x in starts.values()):
        return None
    t = np.asarray(time_s, dtype=float)
    lane = np.full((t.size, len(vehicles)), float(layout.string_lane))
    for j, x in starts.items():
        lane[:, j] = float(x)
    seen: set[int] = set(starts)
    for ev in changes:
        j = index[ev["vehicle"]]
        if j not in seen and ev.get("from_lane") is not None:
            lane[:, j] = float(ev["from_lane"])
        seen.add(j)
        lane[t >= float(ev["time_s"]) - 1e-9, j] = float(ev["to_lane"])
    return ((layout.lanes - 1) / 2 - lane) * layout.lane_width_m


def _send_string_scene(rec: rr.RecordingStream, blk: StringSignals, frame: _RoadFrame,
                       layout: RoadLayout, origin: np.ndarray, stride: int,
                       events: Sequence[Mapping[str, Any]] = (),
                       start_lanes: Mapping[str, int] | None = None,
                       ) -> tuple[str | None, _Eye | None]:
    """The vehicles of a block as boxes in their lane (the lead: a transform and a box),
    in the scene's coordinates (less ``origin``, m), every ``stride``-th sample; a
    vehicle that changed lane in a manoeuvre (``events``, `lane_offsets_m`) in the lane
    it was in at each time."""
    if not {"x_m", "y_m"} <= set(blk.signals):
        return None, None
    rows = slice(None, None, stride)
    t = np.asarray(blk.time_s, dtype=float)[rows]
    x = np.asarray(blk.signals["x_m"], dtype=float)[rows]
    front = np.zeros((*x.shape, 3), dtype=np.float32)  # in float32 from the start: memory
    for axis, col in enumerate(("x_m", "y_m", "z_m")):
        if col in blk.signals:
            np.subtract(np.asarray(blk.signals[col], dtype=float)[rows], origin[axis],
                        out=front[..., axis], casting="same_kind")
    pos = blk.signals.get("pos_m")
    seg = _segment(frame, None if pos is None else np.asarray(pos, dtype=float)[rows], x.shape)
    n = len(blk.vehicles)
    half = _half_sizes(blk.lengths_m, n)
    offsets = lane_offsets_m(blk.vehicles, t, events, layout, start_lanes)
    centre, quat = _box_poses(frame, front, seg, 2 * half[:, 0], SUMO_CAR_SIZE_M[2],
                              layout.string_offset_m if offsets is None else offsets)
    color = _ROLE_COLORS[blk.role]
    if blk.role != "lead":
        del seg, front  # (front is now the centres)
        path = f"world/vehicles/{blk.role}"
        _send_boxes(rec, path, t, centre, quat, half, blk.vehicles, color)
        return path, None
    # The lead: its pose as the entity's transform (what the 3-D view follows).
    ok = np.isfinite(centre[:, 0]).all(axis=-1)
    rec.log(LEAD_ENTITY, _solid(half_sizes=half[:1], labels=blk.vehicles[:1], colors=[color]),
            static=True)
    if not ok.any():
        return LEAD_ENTITY, None
    rec.send_columns(LEAD_ENTITY, indexes=[rr.TimeColumn(TIMELINE, duration=t[ok])],
                     columns=rr.Transform3D.columns(translation=centre[ok, 0],
                                                    quaternion=quat[ok, 0]))
    first = int(np.argmax(ok))
    s = seg[first, 0]
    target = centre[first, 0].astype(float)
    eye = (target + _EYE_AHEAD_M * frame.tangent[s] - _EYE_LEFT_M * frame.right[s]
           + _EYE_UP_M * np.array([0.0, 0.0, 1.0]))
    return LEAD_ENTITY, _Eye(target, eye)


def _send_background(rec: rr.RecordingStream, bg: pd.DataFrame, frame: _RoadFrame,
                     origin: np.ndarray) -> list[str]:
    """Background vehicles come and go: boxes of those present at each sample time.

    Their speeds stay in ``timeseries.parquet``: a series per passing car would cost an
    entity each (a quarter of a millisecond apiece) for data nobody plots.
    """
    if bg.empty or not {"x_m", "y_m"} <= set(bg.columns):
        return []
    front = (np.column_stack([
        bg["x_m"].to_numpy(float), bg["y_m"].to_numpy(float),
        bg["z_m"].to_numpy(float) if "z_m" in bg.columns else np.zeros(len(bg)),
    ]) - origin).astype(np.float32)
    tt = bg["time_s"].to_numpy(float)
    ok = np.isfinite(front).all(axis=1)
    if not ok.any():
        return []
    order = np.flatnonzero(ok)[np.argsort(tt[ok], kind="stable")]
    times, counts = np.unique(tt[order], return_counts=True)
    pos = bg["pos_m"].to_numpy(float)[order] if "pos_m" in bg.columns else None
    seg = _segment(frame, pos, (order.size,))
    length, width, height = SUMO_CAR_SIZE_M
    centre, quat = _box_poses(frame, front[order], seg, length, height, 0.0)
    half = np.tile(np.array([length / 2, width / 2, height / 2], dtype=np.float32),
                   (order.size, 1))
    path = "world/vehicles/background"
    rec.log(path, _solid(colors=[_ROLE_COLORS["background"]]), static=True)
    rec.send_columns(
        path, indexes=[rr.TimeColumn(TIMELINE, duration=times)],
        columns=rr.Boxes3D.columns(half_sizes=half, centers=centre, quaternions=quat)
        .partition(counts),
    )
    return [path]


def _road_ribbon(road: np.ndarray, width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(2k, 3)`` (left and right edge at each point) and triangles
    ``(2(k-1), 3)`` of a strip ``width_m`` wide about the centre line ``road``."""
    left = _left_normals(road)
    half = 0.5 * width_m * left
    vertices = np.empty((2 * road.shape[0], 3))
    vertices[0::2] = road + half
    vertices[1::2] = road - half
    i = 2 * np.arange(road.shape[0] - 1)
    triangles = np.concatenate([np.column_stack([i, i + 1, i + 2]),
                                np.column_stack([i + 1, i + 3, i + 2])]).astype(np.uint32)
    return vertices, triangles


def _left_normals(road: np.ndarray) -> np.ndarray:
    """Unit horizontal normals to the left of the centre line at its points (the mean
    direction of the two segments at a point), ``(k, 3)``."""
    d = np.diff(road[:, :2], axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = np.empty((road.shape[0], 2))
    t[0], t[-1] = d[0], d[-1]
    t[1:-1] = d[:-1] + d[1:]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return np.column_stack([-t[:, 1], t[:, 0], np.zeros(road.shape[0])])


def _send_road(rec: rr.RecordingStream, road: np.ndarray, layout: RoadLayout) -> None:
    """The road surface (a ribbon at its elevation) and its lane boundaries, static."""
    vertices, triangles = _road_ribbon(road, layout.width_m)
    rec.log("world/road", rr.Mesh3D(
        vertex_positions=vertices.astype(np.float32), triangle_indices=triangles,
        vertex_normals=np.tile(np.array([0.0, 0.0, 1.0], dtype=np.float32),
                               (vertices.shape[0], 1)),
        albedo_factor=_ROAD_COLOR,
    ), static=True)
    left = _left_normals(road)
    lift = np.array([0.0, 0.0, _LANE_LINE_LIFT_M])
    offsets_m = (layout.lanes / 2 - np.arange(layout.lanes + 1)) * layout.lane_width_m
    strips = road[None] + offsets_m[:, None, None] * left[None] + lift  # left edge first
    rec.log("world/road/lanes", rr.LineStrips3D(
        strips.astype(np.float32), colors=[_LANE_LINE_COLOR], radii=[_LANE_LINE_RADIUS_M]),
        static=True)


# ----------------------------------------------------------------------------- string gains
def _number(v: Any) -> float:
    """A gain as a float: None (not excited) -> NaN, ``"inf"`` -> inf (JSON forms)."""
    if v is None:
        return float("nan")
    return float(v)


def string_gains(string_stability: Mapping[str, Any] | None) -> dict[str, np.ndarray] | None:
    """The bars of the string-gain charts from a string-stability result.

    Parameters
    ----------
    string_stability : mapping or None
        The result of `analysis.string_stability.string_stability_from_arrays` (or its
        JSON form in ``metrics.json``: NaN as None, inf as ``"inf"``).

    Returns
    -------
    dict or None
        ``position`` (the follower's position in the string, 1..n), ``l2_gain`` (per
        link) and ``amplification`` (follower over the lead), or None without pairs.
    """
    pairs = (string_stability or {}).get("pairs") or []
    if not pairs:
        return None
    gain = np.array([_number(p.get("l2_gain")) for p in pairs])
    follower = np.array([_number(p.get("follower_l2")) for p in pairs])
    lead = _number(pairs[0].get("predecessor_l2"))
    with np.errstate(divide="ignore", invalid="ignore"):
        amplification = follower / lead if lead > 0 else np.full(len(pairs), np.nan)
    return {"position": np.arange(1, len(pairs) + 1, dtype=float), "l2_gain": gain,
            "amplification": amplification}


def _send_gains(rec: rr.RecordingStream, gains: dict[str, np.ndarray]) -> None:
    for name, color in (("l2_gain", _GAIN_COLOR), ("amplification", _AMPLIFICATION_COLOR)):
        values = np.where(np.isfinite(gains[name]), gains[name], 0.0)
        rec.log(f"string/{name}", rr.BarChart(values, abscissa=gains["position"], color=color),
                static=True)


# ----------------------------------------------------------------------------- blueprint
#: The manoeuvres' text log (`_send_manoeuvres`).
MANOEUVRE_ENTITY = "events/manoeuvres"


def manoeuvre_text(ev: Mapping[str, Any]) -> str | None:
    """One line of the recording's manoeuvre log for a run event (None: not one)."""
    kind, vid = ev.get("kind", "manoeuvre"), ev.get("vehicle")
    name = ev.get("event")
    if kind == "join" and name == "manoeuvre_commanded":
        behind = ev.get("follower")
        return (f"{vid}: join commanded, from lane {ev.get('from_lane')} behind "
                f"{ev.get('ahead')}" + (f" ({behind} opens the gap)" if behind else ""))
    if name == "manoeuvre_gap_opened":
        return f"{vid}: gap open, asked to change to lane {ev.get('to_lane')}"
    if name == "manoeuvre_commanded":
        behind = ev.get("follower")
        return (f"{vid}: {kind} commanded, to lane {ev.get('to_lane')}"
                + (f" ({behind} will follow {ev.get('ahead')})" if behind else ""))
    if name == "manoeuvre_lane_changed":
        return f"{vid}: in lane {ev.get('to_lane')} (SUMO's lane change)"
    if name == "manoeuvre_leader_changed":
        return f"{ev.get('follower')}: follows {ev.get('leader')} ({vid} has left)"
    if name == "manoeuvre_ramp_merge":
        return (f"{ev.get('merging')}: merged from the on-ramp ahead of {vid} "
                f"(gap {float(ev.get('gap_m', float('nan'))):.1f} m)")
    if name == "manoeuvre_string_reformed":
        return (f"string re-formed in lane {ev.get('to_lane')} "
                "(every ego behind its predecessor)")
    return None


def _send_manoeuvres(rec: rr.RecordingStream, events: Sequence[Mapping[str, Any]]) -> bool:
    """The manoeuvres' events as `rerun.TextLog` lines at their times on the sim_time
    timeline only (one columnar send); whether there were any."""
    lines = [(float(ev["time_s"]), text) for ev in events
             if (text := manoeuvre_text(ev)) is not None]
    if lines:
        t_s, texts = zip(*lines, strict=True)
        rec.send_columns(MANOEUVRE_ENTITY,
                         indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(t_s))],
                         columns=rr.TextLog.columns(text=list(texts),
                                                    level=["INFO"] * len(texts)))
    return bool(lines)


def _blueprint(paths: Iterable[str], n_egos: int, lead: str | None, eye: _Eye | None,
               gains: bool, *, manoeuvres: bool = False) -> rrb.Blueprint:
    written = set(paths)

    def entities(role: str, *subs: str) -> list[str]:
        return [f"vehicles/{role}/{s}" for s in subs if f"vehicles/{role}/{s}" in written]

    few = [True] + [False] * (n_egos - 2) + [True] if n_egos > 2 else None

    def view(name: str, ents: list[str], *, string_only: bool, legend: bool = True
             ) -> rrb.TimeSeriesView | None:
        if not ents:
            return None
        overrides: dict[str, Any] = {}
        if string_only and few is not None:  # the first and the last ego only
            overrides = {f"/{e}": rr.SeriesLines(visible_series=few)
                         for e in ents if e.startswith("vehicles/ego/")}
        return rrb.TimeSeriesView(
            name=name, origin="/vehicles", contents=[f"+ /{e}" for e in ents],
            overrides=overrides or None,
            plot_legend=None if legend else rrb.PlotLegend(visible=False))

    def string_views(*, string_only: bool, legend: bool = True) -> list[rrb.TimeSeriesView]:
        suffix = "" if string_only else ", all egos"
        specs = [
            ("Speeds and desired speeds (m/s)", entities("lead", "speed", "desired_speed")
             + entities("ego", "speed", "desired_speed")),
            ("Gaps and desired gaps (m)", entities("ego", "gap", "desired_gap")),
            ("Control u", entities("ego", "control")),
            ("Traction force (N)", entities("ego", "force")),
            ("SMC surface s1 (m/s)", entities("ego", "smc/s1")),
            ("SMC surface s2 (N)", entities("ego", "smc/s2")),
        ]
        out = [view(name + suffix, ents, string_only=string_only, legend=legend)
               for name, ents in specs]
        return [v for v in out if v is not None]

    def grid(name: str, views: list[rrb.TimeSeriesView]) -> rrb.Grid | None:
        return rrb.Grid(*views, grid_columns=2, name=name) if views else None

    tabs = [grid("String: lead, first and last ego" if few is not None else "String",
                 string_views(string_only=True))]
    if few is not None:
        tabs.append(grid("All egos", string_views(string_only=False,
                                                  legend=n_egos <= _LEGEND_MAX_EGOS)))
    extra = [v for v in (
        view("Acceleration (m/s^2)", entities("lead", "accel") + entities("ego", "accel"),
             string_only=False, legend=n_egos <= _LEGEND_MAX_EGOS),
        view("State of charge", entities("ego", "soc"), string_only=False,
             legend=n_egos <= _LEGEND_MAX_EGOS),
        view("Grade (%)", entities("lead", "grade") + entities("ego", "grade"),
             string_only=False, legend=n_egos <= _LEGEND_MAX_EGOS),
    ) if v is not None]
    tabs.append(grid("Accel, SoC, grade", extra))
    series = rrb.Tabs(*[t for t in tabs if t is not None], active_tab=0)

    eye_controls = None
    if lead is not None:
        eye_controls = rrb.EyeControls3D(
            tracking_entity=f"/{lead}", eye_up=(0.0, 0.0, 1.0),
            **({} if eye is None else {"look_target": eye.look_target.tolist(),
                                       "position": eye.position.tolist()}))
    scene = rrb.Spatial3DView(name="Road and vehicles (follows the lead)", origin="/world",
                              eye_controls=eye_controls)
    right: list[Any] = [scene]
    if gains:
        right.append(rrb.Tabs(
            rrb.BarChartView(name="L2 speed gain per link (follower position)",
                             origin="/string", contents="+ /string/l2_gain"),
            rrb.BarChartView(name="Amplification from the lead (position)",
                             origin="/string", contents="+ /string/amplification"),
        ))
    if manoeuvres:
        right.append(rrb.TextLogView(name="Manoeuvres", origin=f"/{MANOEUVRE_ENTITY}"))
    return rrb.Blueprint(
        rrb.Horizontal(series, rrb.Vertical(*right, row_shares=[3, 2, 1][:len(right)]),
                       column_shares=[3, 2]),
        collapse_panels=False,
    )


def write_recording(
    path: str | os.PathLike[str],
    tidy: pd.DataFrame,
    road_xyz: np.ndarray | None,
    application_id: str = "hev-acc",
    recording_name: str | None = None,
    *,
    layout: RoadLayout | None = None,
    vehicle_lengths_m: Mapping[str, float] | None = None,
    string_stability: Mapping[str, Any] | None = None,
    events: Sequence[Mapping[str, Any]] = (),
    lane_changes: Sequence[Mapping[str, Any]] = (),
    start_lanes: Mapping[str, int] | None = None,
) -> Path:
    """Write a run to a ``.rrd`` file, atomically (the layout of the module docstring).

    Parameters
    ----------
    path : path-like
        Target file (``.rrd``). Written as a temporary file in the same directory, then
        renamed, so a reader never sees a half-written recording.
    tidy : pandas.DataFrame
        Columns ``time_s`` (s), ``vehicle``, ``role`` (``lead``/``ego``/``background``;
        one lead) and any of ``x_m, y_m, z_m`` (m, the front bumper), ``pos_m`` (m,
        SUMO's lane position: orients the boxes along the road), ``speed_mps,
        desired_speed_mps`` (m/s), ``gap_m, desired_gap_m`` (m), ``accel_mps2``
        (m/s**2), ``control_u``, ``traction_force_n`` (N), ``s1_mps`` (m/s), ``s2_n``
        (N), ``grade_pct`` (%), ``soc`` (-).
    road_xyz : numpy.ndarray, shape (k, 3), m, or None
        Road centre line with elevation, in the same frame as ``x_m, y_m, z_m``.
    application_id : str, optional
        Rerun application id (the viewer keys blueprints by it).
    recording_name : str, optional
        Name shown in the viewer; default: the file's stem.
    layout : RoadLayout, optional
        Lanes, lane width and the string's lane (default: one 3.5 m lane).
    vehicle_lengths_m : mapping of str to float, optional
        Length of the lead and each ego (m; default `SUMO_CAR_SIZE_M`).
    string_stability : mapping, optional
        A string-stability result (see `string_gains`): the string-gain bar charts.
    events : sequence of dict, optional
        The run's events (``metrics.json``'s ``events``): the manoeuvres' log.
    lane_changes, start_lanes : optional
        As in `write_recording_arrays` (mixed traffic).

    Returns
    -------
    pathlib.Path
        The path written.
    """
    _check_tidy(tidy)
    bg = tidy[tidy["role"] == "background"]
    return _write(path, _string_blocks_from_tidy(tidy, vehicle_lengths_m), bg, road_xyz,
                  application_id, recording_name, layout, string_stability, events,
                  lane_changes, start_lanes)


def write_recording_arrays(
    path: str | os.PathLike[str],
    blocks: Sequence[StringSignals],
    background: pd.DataFrame | None,
    road_xyz: np.ndarray | None,
    application_id: str = "hev-acc",
    recording_name: str | None = None,
    *,
    layout: RoadLayout | None = None,
    string_stability: Mapping[str, Any] | None = None,
    events: Sequence[Mapping[str, Any]] = (),
    lane_changes: Sequence[Mapping[str, Any]] = (),
    start_lanes: Mapping[str, int] | None = None,
) -> Path:
    """`write_recording` from wide arrays (what the co-simulation holds): no table.

    Parameters
    ----------
    blocks : sequence of StringSignals
        The lead and the egos, one block per role.
    background : pandas.DataFrame or None
        Tidy rows of the background vehicles (``time_s, vehicle, x_m, y_m, z_m,
        pos_m``), sampled at their own rate.
    path, road_xyz, application_id, recording_name, layout, string_stability :
        As in `write_recording`.
    events : sequence of dict, optional
        The run's manoeuvre events (``metrics.json``'s ``events``): ``events/manoeuvres``.
    lane_changes, start_lanes : optional
        Mixed traffic: SUMO's lane changes of the lead and the egos (``lane_changed``
        records, `scenarios.cosim.traffic.lane_records`) and the lanes they departed
        in: the 3-D scene draws each in its lane at each time (`lane_offsets_m`).
    """
    for blk in blocks:
        if blk.role not in ("lead", "ego"):
            raise ConfigError("blocks.role", blk.role, "must be lead or ego")
    bg = background if background is not None else pd.DataFrame(
        {"time_s": [], "vehicle": [], "speed_mps": []})
    return _write(path, list(blocks), bg, road_xyz, application_id, recording_name, layout,
                  string_stability, events, lane_changes, start_lanes)


def _scene_origin(road: np.ndarray | None, blocks: list[StringSignals]) -> np.ndarray:
    """Local origin of the 3-D scene (m): the road's first point, else the first finite
    position of the string, else 0; its elevation is 0 (altitudes stay as they are)."""
    if road is not None:
        return np.array([road[0, 0], road[0, 1], 0.0])
    for blk in blocks:
        if {"x_m", "y_m"} <= set(blk.signals):
            xy = np.stack([np.asarray(blk.signals["x_m"], float).ravel(),
                           np.asarray(blk.signals["y_m"], float).ravel()], axis=1)
            ok = np.isfinite(xy).all(axis=1)
            if ok.any():
                return np.array([*xy[np.argmax(ok)], 0.0])
    return np.zeros(3)


def _write(
    path: str | os.PathLike[str],
    blocks: list[StringSignals],
    bg: pd.DataFrame,
    road_xyz: np.ndarray | None,
    application_id: str,
    recording_name: str | None,
    layout: RoadLayout | None,
    string_stability: Mapping[str, Any] | None,
    events: Sequence[Mapping[str, Any]] = (),
    lane_changes: Sequence[Mapping[str, Any]] = (),
    start_lanes: Mapping[str, int] | None = None,
) -> Path:
    road = None
    if road_xyz is not None:
        road = np.asarray(road_xyz, dtype=float)
        if road.ndim != 2 or road.shape[1] != 3 or road.shape[0] < 2:
            raise ConfigError("road_xyz", road.shape, "must have shape (k >= 2, 3)")
    for blk in blocks:
        if blk.role == "lead" and len(blk.vehicles) != 1:
            raise ConfigError("lead", blk.vehicles[:5], "a run has one lead")
    layout = layout or RoadLayout()
    gains = string_gains(string_stability)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{uuid.uuid4().hex}.tmp")

    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    try:
        rec.save(tmp)
        rec.send_recording_name(recording_name or out.stem)
        origin = _scene_origin(road, blocks)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("world", rr.AnyValues(origin_x_m=origin[0], origin_y_m=origin[1]), static=True)
        local_road = None if road is None else road - origin
        frame = _road_frame(local_road)
        if local_road is not None:
            _send_road(rec, local_road, layout)
        paths: list[str] = []
        lead, eye = None, None
        # one scene rate for the whole string (the lead and the egos move together)
        stride = scene_stride(blocks[0].time_s, sum(len(b.vehicles) for b in blocks)) \
            if blocks else 1
        for blk in blocks:
            paths += _send_series(rec, blk)
            scene_path, blk_eye = _send_string_scene(rec, blk, frame, layout, origin, stride,
                                                     [*events, *lane_changes], start_lanes)
            if len(blk.vehicles) * blk.time_s.size >= _FLUSH_VALUES:
                rec.flush()
            if blk.role == "lead":
                lead, eye = scene_path, blk_eye
        _send_background(rec, bg, frame, origin)
        if gains is not None:
            _send_gains(rec, gains)
        noted = _send_manoeuvres(rec, events)
        n_egos = sum(len(b.vehicles) for b in blocks if b.role == "ego")
        rec.send_blueprint(_blueprint(paths, n_egos, lead, eye, gains is not None,
                                      manoeuvres=noted),
                           make_active=True, make_default=True)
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


def read_blueprint(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """The blueprint stored in a ``.rrd`` file, read with Rerun's own reader.

    Parameters
    ----------
    path : path-like
        A ``.rrd`` file.

    Returns
    -------
    dict
        ``{entity_path: {component: value}}`` of the (first) blueprint store: paths
        without the leading ``/`` (``view/<id>``, ``view/<id>/ViewContents``,
        ``view/<id>/EyeControls3D``, ``view/<id>/ViewContents/overrides/<entity>/
        visualizers/<id>``, ``container/<id>``, ``viewport``), components by their
        Rerun name (``ViewBlueprint:display_name``) with their latest value as a
        Python list.  Empty without a blueprint.
    """
    from rerun.chunk import RrdReader

    reader = RrdReader(Path(path))
    stores = reader.blueprints()
    out: dict[str, dict[str, Any]] = {}
    if not stores:
        return out
    for chunk in reader.stream(store=stores[0]).to_chunks():
        batch = chunk.to_record_batch()
        comps = out.setdefault(chunk.entity_path.lstrip("/"), {})
        for f in batch.schema:
            if (f.metadata or {}).get(b"rerun:kind") == b"data" and chunk.num_rows:
                comps[f.name] = batch.column(f.name).to_pylist()[-1]
    return out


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

"""PNG figures with matplotlib's Agg canvas.

Figures are built with `matplotlib.figure.Figure` directly (no pyplot), so nothing stays
registered in pyplot's global figure list and no display is needed. Each ``plot_*``
function saves the PNG and returns the figure so callers and tests can inspect the axes.

Figures of a run (`write_run_figures`: ``speed_gap.png``, ``time_space.png``,
``string_amplification.png``) are read at a glance for one ego or a thousand:

- they draw from wide arrays (`StringSeries`: one pivot of the tidy table, one column
  per vehicle), never from per-vehicle filters of the table;
- the lead, the first and the last ego are highlighted and named in a legend; with
  more than `LEGEND_MAX_EGOS` egos the others are thin lines of one collection,
  coloured by string index with a colour bar, without legend entries: at most
  `CROWD_LINES` of them (every k-th ego), over a grey band from the minimum to the
  maximum of all egos, so that no ego's excursion is hidden;
- the time axis is thinned for drawing only (the table and the metrics keep every
  sample): a line plot keeps the minimum and the maximum of each of at most
  `ENVELOPE_BUCKETS` time runs (`envelope`), so every peak and dip that shows at the
  figure's resolution (about one run per 1.7 pixels) is drawn; the
  time-space diagram keeps at most `TIME_SPACE_SAMPLES` positions per vehicle (smooth
  at that scale, 2 pixels apart) and colours each segment by the mean speed of the
  samples it spans.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.colors import BoundaryNorm, Colormap, ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.path import Path as MplPath
from matplotlib.ticker import MaxNLocator

from acc_ctrl.errors import ConfigError

if TYPE_CHECKING:  # pandas is imported where a tidy table is pivoted (`string_series`):
    import pandas as pd  # a run's figures, drawn from its arrays, never need it

__all__ = [
    "CROWD_LINES",
    "ENVELOPE_BUCKETS",
    "LEGEND_MAX_EGOS",
    "TIME_SPACE_SAMPLES",
    "StringSeries",
    "plot_gamma",
    "plot_speed_gap",
    "plot_string",
    "plot_string_amplification",
    "plot_time_space",
    "string_series",
    "write_run_figures",
]

_DPI = 100

#: Up to this many egos every vehicle is its own named line (a legend of <= 8 entries).
LEGEND_MAX_EGOS = 7
#: Beyond `LEGEND_MAX_EGOS`, at most this many egos are drawn as lines (every k-th).
CROWD_LINES = 100
#: Time runs of the min/max thinning of line plots (2 vertices each).
ENVELOPE_BUCKETS = 500
#: Positions per vehicle drawn in the time-space diagram.
TIME_SPACE_SAMPLES = 400

_LEAD_COLOR = "black"
#: Egos by string index: viridis without its palest yellow (visible on white).
_EGO_CMAP: Colormap = ListedColormap(colormaps["viridis"](np.linspace(0.0, 0.85, 256)),
                                     name="viridis_egos")
#: Speed in the time-space diagram: red is slow (the traffic engineer's convention), blue
#: fast; turbo reversed, without its near-black ends.
_SPEED_CMAP: Colormap = ListedColormap(colormaps["turbo"](np.linspace(0.95, 0.08, 256)),
                                       name="turbo_speed")


def _new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _fixed_figure(width_in: float, height_in: float, rows: int, *, colorbar: bool,
                  top_in: float = 0.35) -> tuple[Figure, list[Any], Any]:
    """A figure of ``rows`` axes sharing x, at fixed margins in inches.

    Run figures do without a layout engine: constrained layout would draw the figure
    twice (to measure it), which costs more than the data at hundreds of egos. The
    margins hold tick labels of up to six characters and the axis labels; the
    colour bar (``colorbar=True``) sits right of all rows. Returns the figure, the
    axes from top to bottom and the colour bar's axes (or None).
    """
    fig = Figure(figsize=(width_in, height_in), dpi=_DPI)
    FigureCanvasAgg(fig)
    left_in, bottom_in, gap_in = 0.85, 0.55, 0.2
    right_in = 1.2 if colorbar else 0.3
    w = (width_in - left_in - right_in) / width_in
    h_row = (height_in - top_in - bottom_in - gap_in * (rows - 1)) / rows
    axes: list[Any] = []
    for i in range(rows):
        y_in = bottom_in + (rows - 1 - i) * (h_row + gap_in)
        axes.append(fig.add_axes((left_in / width_in, y_in / height_in, w, h_row / height_in),
                                 sharex=axes[0] if axes else None))
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    cax = None
    if colorbar:
        cax = fig.add_axes(((width_in - right_in + 0.15) / width_in, bottom_in / height_in,
                            0.15 / width_in, (height_in - top_in - bottom_in) / height_in))
    return fig, axes, cax


def _save(fig: Figure, out_png: str | os.PathLike[str]) -> None:
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    # zlib level 1: with hundreds of lines the default level 6 costs 30-45 ms more per
    # figure (of ~250), for files only 5-20 % smaller.
    fig.savefig(out, format="png", dpi=_DPI, pil_kwargs={"compress_level": 1})


def _require(tidy: pd.DataFrame, cols: Sequence[str]) -> None:
    for c in cols:
        if c not in tidy.columns:
            raise ConfigError("tidy", c, "missing column")


# --- the string as wide arrays --------------------------------------------------------

@dataclass(frozen=True)
class StringSeries:
    """The lead and the egos of a run as wide arrays (row: sample, column: vehicle).

    Attributes
    ----------
    time_s : ndarray (T,), s
        Sample times, increasing.
    vehicles : tuple of str
        Column names: the lead (if the table has one), then the egos in string order.
    n_lead : int
        Number of lead columns (0 or 1) before the egos.
    speed_mps : ndarray (T, n), m/s
    pos_m, gap_m, desired_gap_m : ndarray (T, n) or None, m
        None when the table has no such column. NaN where a vehicle has no sample.
    """

    time_s: np.ndarray
    vehicles: tuple[str, ...]
    n_lead: int
    speed_mps: np.ndarray
    pos_m: np.ndarray | None = None
    gap_m: np.ndarray | None = None
    desired_gap_m: np.ndarray | None = None

    @property
    def egos(self) -> tuple[str, ...]:
        """The egos' ids in string order."""
        return self.vehicles[self.n_lead:]


def _natural_key(vehicle: str) -> list[Any]:
    # "ego10" after "ego9": digit runs compare as numbers.
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", vehicle)]


def string_series(tidy: pd.DataFrame) -> StringSeries:
    """The lead and ego rows of a tidy table as `StringSeries` (one pivot, numpy).

    Background rows are left out. Egos are ordered by the number in their id
    (``ego0, ego1, ..., ego10``), so the order does not depend on the table's.
    A table in the layout `scenarios` writes (string rows first, the vehicles in
    string order at every sample) is reshaped without a scatter.

    Parameters
    ----------
    tidy : pandas.DataFrame
        Columns ``time_s`` (s), ``vehicle``, ``role``, ``speed_mps`` (m/s); ``pos_m``,
        ``gap_m``, ``desired_gap_m`` (m) are taken where present.
    """
    import pandas as pd

    _require(tidy, ("time_s", "vehicle", "role", "speed_mps"))
    role = tidy["role"]
    rows = np.flatnonzero(role.isin(("lead", "ego")).to_numpy(dtype=bool))
    if not rows.size:
        raise ConfigError("tidy.role", sorted(map(str, role.unique())), "no lead or ego rows")
    # rows is sorted and unique: the string rows come first iff it is 0..m-1
    take: slice | np.ndarray = slice(0, rows.size) if (
        rows.size and rows[-1] == rows.size - 1) else rows
    is_lead = (role.iloc[take] == "lead").to_numpy(dtype=bool)
    veh_codes, veh_ids = pd.factorize(tidy["vehicle"].iloc[take])
    ids = [str(v) for v in veh_ids]
    lead_codes = np.unique(veh_codes[is_lead])
    leads = [ids[c] for c in lead_codes]
    if len(leads) > 1:
        raise ConfigError("tidy.role", leads, "more than one lead")
    egos = sorted((ids[c] for c in set(range(len(ids))) - set(lead_codes.tolist())),
                  key=_natural_key)
    order = leads + egos
    n = len(order)
    column = np.empty(n, dtype=np.intp)
    column[[ids.index(v) for v in order]] = np.arange(n)
    t_codes, t_vals = pd.factorize(tidy["time_s"].to_numpy(dtype=float)[take])
    sort = np.argsort(t_vals)
    rank = np.empty_like(sort)
    rank[sort] = np.arange(sort.size)
    flat = rank[t_codes] * n + column[veh_codes]
    regular = flat.size == sort.size * n and bool((flat == np.arange(flat.size)).all())

    def wide(name: str) -> np.ndarray | None:
        if name not in tidy.columns:
            return None
        values = tidy[name].to_numpy(dtype=float, na_value=np.nan)[take]
        if regular:
            return values.reshape(sort.size, n).copy()
        out = np.full(sort.size * n, np.nan)
        out[flat] = values
        return out.reshape(sort.size, n)

    speed = wide("speed_mps")
    assert speed is not None
    return StringSeries(time_s=np.asarray(t_vals, dtype=float)[sort], vehicles=tuple(order),
                        n_lead=len(leads), speed_mps=speed, pos_m=wide("pos_m"),
                        gap_m=wide("gap_m"), desired_gap_m=wide("desired_gap_m"))


def _as_series(data: pd.DataFrame | StringSeries) -> StringSeries:
    return data if isinstance(data, StringSeries) else string_series(data)


# --- thinning for drawing --------------------------------------------------------------

def envelope(time_s: np.ndarray, values: np.ndarray,
             buckets: int = ENVELOPE_BUCKETS) -> tuple[np.ndarray, np.ndarray]:
    """Min/max thinning of the columns of ``values`` for drawing.

    The samples are cut into at most ``buckets`` runs of equal length (the last may
    be shorter). Each run keeps its minimum and its maximum, drawn at the run's first
    and last sample time, the minimum first if the run ends at or above where it
    starts (a rising run), else the maximum first: every extreme keeps its value, and
    its time moves by less than one run (at most 1/``buckets`` of the record, about
    1.5 pixels in a run figure). NaN samples are skipped; a run of NaN only stays NaN
    (a break in the line). With at most ``2 buckets`` samples nothing is thinned.

    Parameters
    ----------
    time_s : ndarray (T,), s
    values : ndarray (T, n)
    buckets : int

    Returns
    -------
    time_s : ndarray (M,), s
    values : ndarray (M, n)
        ``M <= 2 buckets + 2``.
    """
    n_t, n = values.shape
    k = -(-n_t // max(buckets, 1))  # samples per run
    if k <= 2 or n == 0:  # two vertices per run would not thin anything
        return time_s, values

    def extremes(v: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # v (b, k, n) and t (b, k) -> times (2 b,) and values (2 b, n)
        lo, hi = np.fmin.reduce(v, axis=1), np.fmax.reduce(v, axis=1)  # NaN skipped
        rising = v[:, -1, :] >= v[:, 0, :]
        out = np.stack([np.where(rising, lo, hi), np.where(rising, hi, lo)], axis=1)
        return np.stack([t[:, 0], t[:, -1]], axis=1).reshape(-1), out.reshape(-1, n)

    m = (n_t // k) * k
    parts = [extremes(values[:m].reshape(-1, k, n), time_s[:m].reshape(-1, k))]
    if n_t > m:  # the shorter last run
        parts.append(extremes(values[m:][None], time_s[m:][None]))
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _segments(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(n, M, 2) vertices of n lines from (M,) times and (M, n) values."""
    return np.stack([np.broadcast_to(t, y.T.shape), y.T], axis=-1)


# --- speeds and gaps --------------------------------------------------------------------

def _finite_range(a: np.ndarray) -> tuple[float, float]:
    """Min and max of the finite values of ``a`` (inf, -inf when there is none)."""
    if not a.size:
        return np.inf, -np.inf
    flat = a.reshape(-1)
    lo, hi = float(np.fmin.reduce(flat)), float(np.fmax.reduce(flat))  # NaN skipped
    if not (np.isfinite(lo) and np.isfinite(hi)):  # rare: infinities, or all NaN
        ok = flat[np.isfinite(flat)]
        return (float(ok.min()), float(ok.max())) if ok.size else (np.inf, -np.inf)
    return lo, hi


def _limits(*arrays: np.ndarray, margin: float = 0.05) -> tuple[float, float] | None:
    """Range of the finite values of the arrays with a relative margin (None: none)."""
    ranges = [_finite_range(a) for a in arrays]
    lo, hi = min(r[0] for r in ranges), max(r[1] for r in ranges)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    pad = margin * (hi - lo) if hi > lo else max(1.0, 0.05 * abs(hi))
    return lo - pad, hi + pad


def _set_ylim(ax: Any, *arrays: np.ndarray) -> None:
    lim = _limits(*arrays)
    if lim is not None:
        ax.set_ylim(*lim)


def _crowd_indices(n_egos: int) -> np.ndarray:
    """Egos drawn as lines: every k-th, at most `CROWD_LINES`, the last one included."""
    step = max(1, -(-n_egos // CROWD_LINES))
    idx = np.arange(0, n_egos, step)
    return idx if idx[-1] == n_egos - 1 else np.append(idx, n_egos - 1)


def plot_speed_gap(data: pd.DataFrame | StringSeries,
                   out_png: str | os.PathLike[str]) -> Figure:
    """Speeds (top) and gaps (bottom) of the lead and the egos over time.

    Top: the speed of the lead (black) and of every ego. Bottom: each ego's gap to its
    radar leader against its desired gap; the lead's gap (to background traffic) is
    never drawn. Up to `LEGEND_MAX_EGOS` egos each ego is a named line, its desired
    gap dashed in the same colour. With more, the bottom panel shows the spacing
    error ``gap - desired gap`` (0: on target), and in both panels a grey band spans
    all egos, at most `CROWD_LINES` of them (every k-th) are thin lines coloured by
    string index (colour bar), the first and the last ego bold and named. Lines are
    thinned by `envelope` (extremes kept). Background vehicles are left out.

    Parameters
    ----------
    data : pandas.DataFrame or StringSeries
        A tidy table with ``time_s`` (s), ``vehicle``, ``role``, ``speed_mps`` (m/s),
        ``gap_m`` and ``desired_gap_m`` (m), or its `string_series`.
    out_png : path-like
        Output file.
    """
    s = _as_series(data)
    if s.gap_m is None or s.desired_gap_m is None:
        raise ConfigError("tidy", "gap_m" if s.gap_m is None else "desired_gap_m",
                          "missing column")
    n_egos = len(s.egos)
    many = n_egos > LEGEND_MAX_EGOS
    fig, (ax_v, ax_g), cax = _fixed_figure(10.0, 6.0, 2, colorbar=many)
    t_s = s.time_s
    ego = slice(s.n_lead, None)
    tv, v = envelope(t_s, s.speed_mps)
    if s.n_lead:
        ax_v.plot(tv, v[:, 0], color=_LEAD_COLOR, linewidth=1.8, label=s.vehicles[0],
                  zorder=3)
    if not many:
        tg, g = envelope(t_s, s.gap_m[:, ego])
        tdg, dg = envelope(t_s, s.desired_gap_m[:, ego])
        for j, name in enumerate(s.egos):
            color = f"C{j}"
            ax_v.plot(tv, v[:, s.n_lead + j], color=color, linewidth=1.2,
                      label=name)
            ax_g.plot(tg, g[:, j], color=color, linewidth=1.2, label=name)
            ax_g.plot(tdg, dg[:, j], color=color, linewidth=1.0, linestyle="--",
                      label=f"{name} desired")
        _set_ylim(ax_g, g, dg)
        ax_g.set_ylabel("gap (m)")
        if n_egos:  # few lines: "best" is cheap
            ax_g.legend(handles=[Line2D([], [], color="0.3", label="gap"),
                                 Line2D([], [], color="0.3", linestyle="--",
                                        label="desired gap")],
                        loc="best", fontsize="small")
        else:
            ax_g.text(0.5, 0.5, "no egos", transform=ax_g.transAxes, ha="center")
    else:
        norm = Normalize(0, n_egos - 1)
        shown = _crowd_indices(n_egos)
        te, e = envelope(t_s, s.gap_m[:, ego] - s.desired_gap_m[:, ego])
        for ax, tx, y in ((ax_v, tv, v[:, ego]), (ax_g, te, e)):
            _, lo = envelope(tx, np.fmin.reduce(y, axis=1)[:, None])
            _, hi = envelope(tx, np.fmax.reduce(y, axis=1)[:, None])
            band = ax.fill_between(tx, lo[:, 0], hi[:, 0], color="0.85", linewidth=0,
                                   label=f"range of all {n_egos} egos", zorder=1)
            band.set_in_layout(False)
            crowd = LineCollection(list(_segments(tx, y[:, shown])), cmap=_EGO_CMAP, norm=norm,
                                   linewidths=0.6, alpha=0.7, zorder=2)
            crowd.set_array(shown)
            ax.add_collection(crowd, autolim=False)
            for j in (0, n_egos - 1):
                ax.plot(tx, y[:, j], color=_EGO_CMAP(norm(j)), linewidth=1.8,
                        label=f"{s.egos[j]} ({'first' if j == 0 else 'last'})", zorder=3)
        _set_ylim(ax_g, e)
        ax_g.axhline(0.0, color="black", linewidth=0.8)
        ax_g.set_ylabel("gap − desired gap (m)")
        drawn = "every ego" if shown.size == n_egos else \
            f"1 in {int(shown[1] - shown[0])} egos"
        fig.colorbar(crowd, cax=cax,
                     label=f"ego string index (0 … {n_egos - 1}; lines: {drawn})")
    _set_ylim(ax_v, v)
    ax_v.set_ylabel("speed (m/s)")
    ax_g.set_xlabel("time (s)")
    if t_s.size > 1:
        ax_g.set_xlim(t_s[0], t_s[-1])
    handles, _ = ax_v.get_legend_handles_labels()
    if handles:  # at most 8 named entries, in one row above the panels
        ax_v.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncols=len(handles),
                    fontsize="small", frameon=False, borderaxespad=0.2)
    for ax in (ax_v, ax_g):
        ax.grid(True, alpha=0.3)
    _save(fig, out_png)
    return fig


# --- time-space diagram -----------------------------------------------------------------

def _speed_paths(x: np.ndarray, y: np.ndarray, level: np.ndarray,
                 n_levels: int) -> tuple[list[MplPath], np.ndarray]:
    """One compound path per speed level: the segments of every vehicle at that level.

    ``x, y`` are (M, n) vertices of n polylines; ``level[i, j]`` (M-1, n) is the level of
    the segment from vertex i to i+1 of line j (-1: not drawn). Consecutive segments of
    one level are one run of LINETOs, so a path has about one vertex per segment.
    Returns the paths and their levels.
    """
    m, n = x.shape
    by_line = np.full((n, m), -1, dtype=np.int16)  # line by line; the last vertex has none
    by_line[:, :-1] = level.T
    lev = by_line.reshape(-1)
    pts = np.stack([x.T.reshape(-1), y.T.reshape(-1)], axis=1)
    prev = np.concatenate([[-1], lev[:-1]])
    nxt = np.concatenate([lev[1:], [-1]])
    drawn = lev >= 0
    # Slot 2i: vertex i starting or continuing its segment; slot 2i+1: vertex i+1
    # ending a run (the next segment has another level, or there is none).
    keep = np.stack([drawn, drawn & (nxt != lev)], axis=1).reshape(-1)
    vertex = np.stack([np.arange(lev.size), np.arange(1, lev.size + 1)],
                      axis=1).reshape(-1)[keep]
    code = np.stack([np.where(prev == lev, MplPath.LINETO, MplPath.MOVETO),
                     np.full(lev.size, MplPath.LINETO)],
                    axis=1).astype(np.uint8).reshape(-1)[keep]
    key = np.repeat(lev, 2)[keep]
    order = np.argsort(key, kind="stable")  # by level, each level in drawing order
    vertex, code, key = vertex[order], code[order], key[order]
    bounds = np.searchsorted(key, np.arange(n_levels + 1))
    paths, levels = [], []
    for k in range(n_levels):
        a, b = bounds[k], bounds[k + 1]
        if b > a:
            paths.append(MplPath(pts[vertex[a:b]], code[a:b]))
            levels.append(k)
    return paths, np.asarray(levels, dtype=int)


def _speed_bounds(v_max_mps: float) -> np.ndarray:
    """Colour levels of the speed (m/s): round steps from 0 to at least ``v_max_mps``."""
    top = max(v_max_mps, 1.0)
    b = np.asarray(MaxNLocator(nbins=14, steps=[1, 2, 2.5, 5, 10]).tick_values(0.0, top),
                   dtype=float)
    b = b[b >= 0.0]
    if b[-1] < top:
        b = np.append(b, 2 * b[-1] - b[-2])
    return b


def plot_time_space(data: pd.DataFrame | StringSeries,
                    out_png: str | os.PathLike[str],
                    events: Sequence[Mapping[str, Any]] = ()) -> Figure:
    """Time-space diagram: each string vehicle's position along the road over time,
    coloured by its speed (red: slow), the picture in which stop-and-go waves are seen.

    The lead and every ego are drawn (background vehicles are not: their lane is not
    in the table). Positions are SUMO lane positions (``pos_m``). At most
    `TIME_SPACE_SAMPLES` positions per vehicle are drawn (the last sample always), each
    segment coloured by the mean speed of the samples from its start to its end (end
    excluded), in the discrete levels of the colour bar. Beyond 100 vehicles the lines
    are not antialiased (denser than the pixels, they make a field of colour). The
    figure is written for every run: a lead and one ego already show how the ego
    follows.

    Parameters
    ----------
    data : pandas.DataFrame or StringSeries
        A tidy table with ``time_s`` (s), ``vehicle``, ``role``, ``pos_m`` (m),
        ``speed_mps`` (m/s), or its `string_series`.
    out_png : path-like
        Output file.
    events : sequence of dict, optional
        The run's events (``metrics.json``'s ``events``): each manoeuvre
        (`scenarios.cosim.manoeuvres`) is marked where its vehicle was when it was
        commanded (a circle, labelled), when a join's gap was open (a square) and
        when SUMO changed its lane (a triangle); a string's lane change is labelled
        once, at its first request.
    """
    s = _as_series(data)
    if s.pos_m is None:
        raise ConfigError("tidy", "pos_m", "missing column")
    n_t, n = s.speed_mps.shape
    stride = max(1, -(-n_t // TIME_SPACE_SAMPLES))
    idx = np.arange(0, n_t, stride)
    if n_t and idx[-1] != n_t - 1:
        idx = np.append(idx, n_t - 1)
    t, pos, v = s.time_s[idx], s.pos_m[idx], s.speed_mps
    # Each segment: the mean speed of the samples from its start to its end, the end
    # excluded (it starts the next segment); a NaN sample leaves the segment undrawn.
    if idx.size > 1:
        seg_speed = np.add.reduceat(v[:idx[-1]], idx[:-1], axis=0) / np.diff(idx)[:, None]
    else:
        seg_speed = np.empty((0, n))
    v_max = _finite_range(v)[1]
    bounds = _speed_bounds(v_max if np.isfinite(v_max) else 1.0)
    n_levels = bounds.size - 1
    level = np.clip(np.searchsorted(bounds, seg_speed, side="right") - 1, 0, n_levels - 1)
    ok = np.isfinite(seg_speed) & np.isfinite(pos[1:]) & np.isfinite(pos[:-1])
    paths, levels = _speed_paths(np.broadcast_to(t[:, None], pos.shape), pos,
                                 np.where(ok, level, -1), n_levels)
    norm = BoundaryNorm(bounds, _SPEED_CMAP.N)
    centres = 0.5 * (bounds[levels] + bounds[levels + 1])
    fig, (ax,), cax = _fixed_figure(10.0, 6.0, 1, colorbar=True)
    # Over ~100 vehicles the lines are denser than the pixels and make a field of
    # colour: antialiasing would only cost time there.
    lines = PathCollection(paths, facecolors="none", edgecolors=_SPEED_CMAP(norm(centres)),
                           linewidths=float(np.clip(40.0 / max(n, 1), 0.4, 1.5)),
                           antialiaseds=n <= 100)
    ax.add_collection(lines, autolim=False)
    if t.size > 1:
        ax.set_xlim(t[0], t[-1])
    lim = _limits(s.pos_m, margin=0.02)
    if lim is not None:
        ax.set_ylim(*lim)
    fig.colorbar(ScalarMappable(norm=norm, cmap=_SPEED_CMAP), cax=cax, label="speed (m/s)")
    egos = f"{len(s.egos)} ego{'' if len(s.egos) == 1 else 's'}"
    who = f"lead and {egos}" if s.n_lead else egos
    ax.set_title(f"time–space diagram: {who}, coloured by speed", fontsize="medium")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position along the road (m)")
    ax.grid(True, alpha=0.3)
    _mark_manoeuvres(ax, s, events)
    _save(fig, out_png)
    return fig


#: Markers of a manoeuvre's events in the time-space diagram.
_MANOEUVRE_MARKS = {"manoeuvre_commanded": "o", "manoeuvre_gap_opened": "s",
                    "manoeuvre_lane_changed": "v", "manoeuvre_ramp_merge": "^"}


def _mark_manoeuvres(ax: Any, s: StringSeries, events: Sequence[Mapping[str, Any]]) -> None:
    """Each manoeuvre event at its vehicle's position then (`plot_time_space`)."""
    merges = [ev for ev in events if ev.get("event") == "manoeuvre_ramp_merge"
              and ev.get("vehicle") in s.vehicles]
    for ev in events:
        marker = _MANOEUVRE_MARKS.get(str(ev.get("event", "")))
        vid = ev.get("vehicle")
        if marker is None or vid not in s.vehicles or s.pos_m is None or s.time_s.size < 2:
            continue
        j = s.vehicles.index(vid)
        t_ev = float(ev["time_s"])
        pos = float(np.interp(t_ev, s.time_s, s.pos_m[:, j]))
        ax.plot([t_ev], [pos], marker=marker, markersize=11 if marker == "s" else 7,
                color="black",
                markerfacecolor="none" if marker in ("o", "s") else "black", linestyle="none",
                zorder=5)
        if ev.get("event") == "manoeuvre_ramp_merge":  # one label for all the merges
            if ev is merges[0]:
                ax.annotate(f"on-ramp: {len(merges)} car{'s' if len(merges) > 1 else ''} "
                            "merge ahead of egos (^)", (t_ev, pos), xytext=(-10, 14),
                            textcoords="offset points", fontsize="small", zorder=6)
            continue
        if ev.get("event") == "manoeuvre_commanded":
            to = ev.get("to_lane")
            kind = ev.get("kind", "")
            if kind == "lane_change":  # one label for the string, at its first request
                if ev.get("order", 0) != 0:
                    continue
                text = f"string to lane {to}, back to front (from {vid})"
            elif kind == "join":
                text = f"{vid} joins from lane {ev.get('from_lane')}"
            else:
                text = f"{vid} {kind}s" + ("" if to is None else f" to lane {to}")
            ax.axvline(t_ev, color="black", linewidth=0.6, linestyle=":", zorder=4)
            ax.annotate(text, (t_ev, pos), xytext=(6, 8), textcoords="offset points",
                        fontsize="small", zorder=6)


# --- string amplification ---------------------------------------------------------------

def _num(x: Any) -> float:
    """A metric value as a float: None (NaN in JSON) -> NaN, "inf" -> inf."""
    return float("nan") if x is None else float(x)


def plot_string_amplification(string_stability: Mapping[str, Any],
                              out_png: str | os.PathLike[str]) -> Figure:
    """How a speed disturbance grows or decays down the string, against position.

    From the per-pair norms of ``metrics["string_stability"]`` (nothing recomputed):
    per vehicle, its speed-error norm relative to the reference vehicle's, in L2 (energy)
    and L-infinity (peak amplitude); per link, the L2 gain ``||e_i|| / ||e_i-1||``
    (the string-stability criterion). The reference is the lead, or the first
    vehicle whose error is excited (above `analysis.string_stability.MIN_EXCITATION`)
    when the lead's is not, e.g. in a cut-in. The line 1 separates amplification from
    attenuation; the title gives the verdict. The y-axis is logarithmic when the values
    spread over more than a factor 20.

    Parameters
    ----------
    string_stability : mapping
        ``metrics["string_stability"]``: ``pairs`` (``predecessor``, ``follower``,
        ``predecessor_l2``, ``follower_l2``, ``predecessor_linf``, ``follower_linf``,
        ``l2_gain``), ``string_stable``, ``l2_gain_max``, ``tol``, ``criterion``.
    out_png : path-like
        Output file.
    """
    from analysis.string_stability import MIN_EXCITATION

    pairs = string_stability.get("pairs") if isinstance(string_stability, Mapping) else None
    if not pairs:
        raise ConfigError("string_stability.pairs", pairs, "needs at least one pair")
    names = [str(pairs[0]["predecessor"])] + [str(p["follower"]) for p in pairs]
    x = np.arange(len(names))
    fig, (ax,), _ = _fixed_figure(10.0, 4.5, 1, colorbar=False, top_in=0.6)
    few = len(names) <= 40
    shown = []
    for key, sub, what, color in (("l2", "₂", "energy", "C0"), ("linf", "∞", "peak", "C1")):
        e = np.array([_num(pairs[0][f"predecessor_{key}"])]
                     + [_num(p[f"follower_{key}"]) for p in pairs])
        excited = np.flatnonzero(e > MIN_EXCITATION)
        if not excited.size:
            continue
        ref = int(excited[0])
        rel = np.full(e.shape, np.nan)
        rel[ref:] = e[ref:] / e[ref]
        ax.plot(x, rel, color=color, marker="o" if few else None, markersize=4,
                linewidth=1.5, label=f"‖e_i‖{sub} / ‖e_{names[ref]}‖{sub} ({what})")
        shown.append(rel)
    gain = np.array([_num(p["l2_gain"]) for p in pairs])
    ax.plot(x[1:], gain, color="C2", marker="s" if few else None, markersize=4,
            linestyle="none" if few else "-", linewidth=0.8,
            label="‖e_i‖₂ / ‖e_i−1‖₂ (per link)")
    shown.append(gain)
    ax.axhline(1.0, color="black", linestyle="--", linewidth=1.0, label="1")
    values = np.concatenate([*shown, [1.0]])
    values = values[np.isfinite(values) & (values > 0)]
    if values.max() / values.min() > 20.0:
        ax.set_yscale("log")
        ax.set_ylim(values.min() / 1.5, values.max() * 1.5)
    else:
        lo, hi = _limits(values) or (0.0, 2.0)
        ax.set_ylim(lo, hi)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlim(-0.5, len(names) - 0.5)
    ax.set_xlabel(f"position in the string (0: {names[0]}, i: the i-th vehicle behind it)")
    ax.set_ylabel("speed-error amplification (1)")
    stable = string_stability.get("string_stable")
    crit = str(string_stability.get("criterion") or "l2")
    g_max = _num(string_stability.get(f"{crit}_gain_max") if crit != "both"
                 else string_stability.get("l2_gain_max"))
    tol = _num(string_stability.get("tol") or 0.0)
    title = {True: "string stable", False: "not string stable",
             None: "string stability not assessed (no excited pair)"}[stable]
    if stable is not None:
        title += f": max per-link {'l2' if crit == 'both' else crit} gain {g_max:.4g}" \
                 f" (limit 1 + {tol:g})"
    verdict = string_stability.get("verdict")
    if verdict is not None:  # the run's one verdict (analysis.string_stability.string_verdict)
        title = (f"verdict: {str(verdict).replace('_', ' ')} ({string_stability.get('method')} "
                 f"gain {_num(string_stability.get('gain_max')):.4g} +- {tol:.2g}); "
                 f"L2 per link over the window, means removed")
    ax.set_title(title, fontsize="medium", pad=22)
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncols=4, fontsize="small",
              frameon=False, borderaxespad=0.2)  # a row above the axes: never on the data
    ax.grid(True, which="both", alpha=0.3)
    _save(fig, out_png)
    return fig


# --- all figures of a run ---------------------------------------------------------------

def write_run_figures(tidy: pd.DataFrame | StringSeries, out_dir: str | os.PathLike[str],
                      string_stability: Mapping[str, Any] | None = None,
                      events: Sequence[Mapping[str, Any]] = ()) -> list[Path]:
    """The figures of a run directory; returns the files written.

    ``speed_gap.png`` (`plot_speed_gap`) always, ``time_space.png``
    (`plot_time_space`) when the table has ``pos_m``, ``string_amplification.png``
    (`plot_string_amplification`) when ``string_stability`` (the run's
    ``metrics["string_stability"]``) has pairs, i.e. for strings of two or more egos.
    A table is pivoted once for all of them; a `StringSeries` (a run's arrays) is
    drawn as it is.  ``events`` (the run's) mark the manoeuvres in ``time_space.png``.
    """
    d = Path(out_dir)
    s = _as_series(tidy)
    written = [d / "speed_gap.png"]
    plot_speed_gap(s, written[-1])
    if s.pos_m is not None:
        written.append(d / "time_space.png")
        plot_time_space(s, written[-1], events)
    if isinstance(string_stability, Mapping) and string_stability.get("pairs"):
        written.append(d / "string_amplification.png")
        plot_string_amplification(string_stability, written[-1])
    return written


# --- other figures ----------------------------------------------------------------------

def plot_string(
    tidy: pd.DataFrame, order: Sequence[str], out_png: str | os.PathLike[str]
) -> Figure:
    """Speed traces down the string, one axis per vehicle, lead at the top.

    Parameters
    ----------
    tidy : pandas.DataFrame
        Columns ``time_s`` (s), ``vehicle``, ``speed_mps`` (m/s).
    order : sequence of str
        Vehicle ids from the lead down.
    out_png : path-like
        Output file.
    """
    _require(tidy, ("time_s", "vehicle", "speed_mps"))
    order = list(order)
    if not order:
        raise ConfigError("order", order, "must not be empty")
    fig = _new_figure(10.0, max(2.0, 1.4 * len(order)))
    axes = np.atleast_1d(fig.subplots(len(order), 1, sharex=True, sharey=True))
    for ax, veh in zip(axes, order, strict=True):
        g = tidy[tidy["vehicle"] == veh].sort_values("time_s")
        if g.empty:
            raise ConfigError("order", veh, "vehicle not in tidy")
        ax.plot(g["time_s"], g["speed_mps"])
        ax.set_ylabel(f"{veh}\n(m/s)", fontsize="small")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    _save(fig, out_png)
    return fig


def plot_gamma(
    omega: np.ndarray, mag: np.ndarray, out_png: str | os.PathLike[str]
) -> Figure:
    """``|Gamma(j omega)|`` on log-log axes with the string-stability limit 1.

    Parameters
    ----------
    omega : array_like, rad/s
        Angular frequencies (positive).
    mag : array_like
        Magnitudes (dimensionless), same shape as ``omega``.
    out_png : path-like
        Output file.
    """
    w = np.asarray(omega, dtype=float)
    m = np.asarray(mag, dtype=float)
    if w.shape != m.shape or w.ndim != 1 or w.size == 0:
        raise ConfigError("mag", m.shape, f"must match omega's shape {w.shape}")
    fig = _new_figure(7.0, 4.5)
    ax = fig.subplots()
    ax.loglog(w, m, label="|Γ(jω)|")
    ax.axhline(1.0, color="k", linestyle="--", linewidth=1.0, label="1")
    ax.set_xlabel("ω (rad/s)")
    ax.set_ylabel("|Γ(jω)|")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best")
    _save(fig, out_png)
    return fig

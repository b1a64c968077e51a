"""PNG plots of a run with matplotlib's Agg canvas.

Figures are built with `matplotlib.figure.Figure` directly (no pyplot), so nothing stays
registered in pyplot's global figure list and no display is needed. Each function saves
the PNG and returns the figure so callers and tests can inspect the axes.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from acc_ctrl.errors import ConfigError

__all__ = ["plot_gamma", "plot_speed_gap", "plot_string"]

_DPI = 100


def _new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, out_png: str | os.PathLike[str]) -> None:
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png", dpi=_DPI)


def _require(tidy: pd.DataFrame, cols: Sequence[str]) -> None:
    for c in cols:
        if c not in tidy.columns:
            raise ConfigError("tidy", c, "missing column")


def plot_speed_gap(tidy: pd.DataFrame, out_png: str | os.PathLike[str]) -> Figure:
    """Speed (top) and gap (bottom) over time of the lead and every ego.

    Background vehicles are left out. One line per vehicle in each axis; vehicles
    without any finite gap (the lead) get no gap line.

    Parameters
    ----------
    tidy : pandas.DataFrame
        Columns ``time_s`` (s), ``vehicle``, ``role``, ``speed_mps`` (m/s), ``gap_m`` (m).
    out_png : path-like
        Output file.
    """
    _require(tidy, ("time_s", "vehicle", "role", "speed_mps"))
    fig = _new_figure(10.0, 6.0)
    ax_v, ax_g = fig.subplots(2, 1, sharex=True)
    shown = tidy[tidy["role"].isin(["lead", "ego"])]
    # lead first, then egos in order of appearance
    vehicles = list(shown.loc[shown["role"] == "lead", "vehicle"].unique()) + list(
        shown.loc[shown["role"] == "ego", "vehicle"].unique())
    for veh in vehicles:
        g = shown[shown["vehicle"] == veh].sort_values("time_s")
        ax_v.plot(g["time_s"], g["speed_mps"], label=str(veh))
        if "gap_m" in g.columns and np.isfinite(g["gap_m"].to_numpy(float)).any():
            ax_g.plot(g["time_s"], g["gap_m"], label=str(veh))
    ax_v.set_ylabel("speed (m/s)")
    ax_g.set_ylabel("gap (m)")
    ax_g.set_xlabel("time (s)")
    for ax in (ax_v, ax_g):
        ax.grid(True, alpha=0.3)
        if ax.lines:
            ax.legend(loc="best", fontsize="small")
    _save(fig, out_png)
    return fig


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

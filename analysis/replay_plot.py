"""The figure of a replay: measured and simulated speeds and spacings, overlaid.

Built on `matplotlib.figure.Figure` with the Agg canvas (no pyplot, no display), as
`analysis.plots`.  Top: every vehicle's speed, measured (solid) and simulated
(dashed), the lead black; bottom: the spacing in front of each follower, measured and
simulated; the largest disturbance's window is shaded in both panels.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

_DPI = 100


def plot_replay(time_s: np.ndarray, measured_speed_mps: np.ndarray,
                simulated_speed_mps: np.ndarray, measured_spacing_m: np.ndarray,
                simulated_spacing_m: np.ndarray, out_png: str | Path, *,
                labels: Sequence[str], window_s: tuple[float, float] | None = None,
                title: str = "") -> Figure:
    """Draw the overlay and save it as PNG; return the figure.

    ``labels``: one name per vehicle, lead first (``"1 lead"``, ``"2 (ego0)"``, ...);
    speeds ``(n_t, n)``, spacings ``(n_t, n - 1)``; ``window_s``: the shaded span.
    """
    fig = Figure(figsize=(11.0, 7.0), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax_v, ax_s = fig.subplots(2, 1, sharex=True)
    n = measured_speed_mps.shape[1]
    cmap = colormaps["viridis"]
    colours = ["black"] + [cmap(i / max(n - 2, 1) * 0.9) for i in range(n - 1)]
    for i in range(n):
        ax_v.plot(time_s, measured_speed_mps[:, i], color=colours[i], lw=1.3,
                  label=f"{labels[i]} measured")
        if i > 0:
            ax_v.plot(time_s, simulated_speed_mps[:, i], color=colours[i], lw=1.1, ls="--",
                      label=f"{labels[i]} simulated")
    for j in range(n - 1):
        ax_s.plot(time_s, measured_spacing_m[:, j], color=colours[j + 1], lw=1.3)
        ax_s.plot(time_s, simulated_spacing_m[:, j], color=colours[j + 1], lw=1.1, ls="--")
    if window_s is not None:
        for ax in (ax_v, ax_s):
            ax.axvspan(*window_s, color="0.85", zorder=0, label=None)
    ax_v.set_ylabel("speed (m/s)")
    ax_s.set_ylabel("spacing in front (m)")
    ax_s.set_xlabel("time (s)")
    ax_v.legend(fontsize=7, ncol=2, loc="best")
    ax_v.grid(alpha=0.3)
    ax_s.grid(alpha=0.3)
    if title:
        ax_v.set_title(title, fontsize=10)
    fig.savefig(Path(out_png), format="png", dpi=_DPI)
    return fig


def labels_of(n: int, type_ids: Sequence[int] | None = None) -> list[str]:
    """Vehicle names for the legend: data number, ego id and type id where known."""
    out = []
    for i in range(n):
        kind = f" type {type_ids[i]}" if type_ids else ""
        out.append(f"{i + 1} lead{kind}" if i == 0 else f"{i + 1} ego{i - 1}{kind}")
    return out

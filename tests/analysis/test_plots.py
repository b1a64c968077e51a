"""Plot smoke checks: PNG files of the expected size, axes hold the expected lines."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.plots import plot_gamma, plot_speed_gap, plot_string

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC
    return struct.unpack(">II", head[16:24])  # IHDR width, height


def _tidy() -> pd.DataFrame:
    t = np.arange(0.0, 30.0, 0.1)
    rows = []
    for k, (vid, role) in enumerate([("lead", "lead"), ("e1", "ego"), ("e2", "ego"),
                                     ("bg", "background")]):
        rows.append(pd.DataFrame({"time_s": t, "vehicle": vid, "role": role,
                                  "speed_mps": 20.0 + np.sin(t - k),
                                  "gap_m": np.nan if k == 0 else 30.0 + k}))
    return pd.concat(rows, ignore_index=True)


def test_plot_speed_gap(tmp_path) -> None:
    out = tmp_path / "speed_gap.png"
    fig = plot_speed_gap(_tidy(), out)
    assert out.stat().st_size > 5_000
    assert _png_size(out) == (1000, 600)
    ax_v, ax_g = fig.axes
    assert len(ax_v.lines) == 3  # lead + 2 egos, background omitted
    assert len(ax_g.lines) == 2  # the lead has no gap
    assert [ln.get_label() for ln in ax_v.lines] == ["lead", "e1", "e2"]


def test_plot_string(tmp_path) -> None:
    out = tmp_path / "string.png"
    fig = plot_string(_tidy(), ["lead", "e1", "e2"], out)
    w, h = _png_size(out)
    assert w == 1000 and 200 <= h <= 2000
    assert len(fig.axes) == 3 and all(len(ax.lines) == 1 for ax in fig.axes)


def test_plot_gamma(tmp_path) -> None:
    out = tmp_path / "sub" / "gamma.png"
    w = np.logspace(-2, 1, 200)
    fig = plot_gamma(w, 1 / np.sqrt(1 + w**2), out)
    assert _png_size(out) == (700, 450)
    (ax,) = fig.axes
    assert len(ax.lines) == 2  # |Gamma| and the limit 1
    assert ax.lines[1].get_ydata()[0] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        plot_gamma(w, w[:-1], out)

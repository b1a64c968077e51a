"""Measured platoons of the OpenACC database: reading and checking the two file layouts.

The JRC's OpenACC database (Makridis, Mattas, Anesiadou and Ciuffo 2021, *OpenACC.
An open database of car-following experiments to study the properties of commercial
ACC systems*, Transportation Research Part C 125, 103047) publishes platoons of
commercial ACC cars in two layouts, both read here (vehicle 1 is the lead, vehicle
``i + 1`` follows vehicle ``i``):

* **processed**: ``Time`` (s), ``X1..XN`` (m along the track), ``SpeedDoppler1..N``
  (m/s), ``Accel1..N`` (m/s^2), ``Spacing2..N`` (m, bumper to bumper, in front of
  vehicle i), as the C2ART-OPT repository rebuilt them from the positions;
* **raw**: ``Time`` (s), ``Speed1..N`` (m/s), ``IVS1..N-1`` (m, the inter-vehicle
  spacing between vehicle i and i + 1: in front of vehicle i + 1).

The vehicles' type ids and lengths come from the campaign's ``Labels.csv`` (the row
whose ``File`` is the data file's name, with or without a ``_raw`` or ``_excerpt``
suffix), found
next to the data file unless named; without one every car gets `DEFAULT_LENGTH_M`.

Checks, each one line naming the file, the row (1-based line number of the file)
and the column (`ConfigError`): a missing or repeated column of the layout (or a
file of neither layout), fewer than `MIN_ROWS` rows, a cell that is not a number,
an empty or NaN cell (with the stretch of rows it spans), ``Time`` not strictly
increasing, a speed outside [0, 70] m/s, a spacing <= 0, and a label row whose
vehicle count differs from the data file's.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acc_ctrl.errors import ConfigError
from acc_ctrl.params import VehicleParams

#: Length of a car (m) when no ``Labels.csv`` row names the file: the project's
#: default vehicle's (`acc_ctrl.params.VehicleParams.length_m`).
DEFAULT_LENGTH_M = float(VehicleParams().length_m)
#: Fewest data rows a replay can use.
MIN_ROWS = 10
MAX_SPEED_MPS = 70.0
LABELS_FILE = "Labels.csv"

_INDEXED = re.compile(r"^([A-Za-z]+?)(\d+)$")


@dataclass(frozen=True, eq=False)
class Platoon:
    """A measured platoon of ``n`` vehicles (vehicle 1 the lead), on the file's samples.

    Attributes
    ----------
    path : str
        The data file.
    layout : str
        ``processed`` or ``raw``.
    time_s : ndarray (n_t,)
        ``Time`` less its first value, s (the replay's time).
    time0_s : float
        The file's first ``Time``, s.
    speed_mps : ndarray (n_t, n)
        Speeds, m/s (column i: vehicle i + 1).
    spacing_m : ndarray (n_t, n - 1)
        Bumper-to-bumper spacing in front of each follower, m (column j: vehicle
        j + 2 behind vehicle j + 1).
    position_m : ndarray (n_t, n) or None
        Positions along the track (processed layout), m.
    lengths_m : ndarray (n,)
        Vehicle lengths, m.
    type_ids : tuple of int or None
        The campaign's vehicle type ids (``Labels.csv``), or None.
    labels : str
        Where the lengths come from: ``Labels.csv`` and its row, or ``default``.
    """

    path: str
    layout: str
    time_s: np.ndarray
    time0_s: float
    speed_mps: np.ndarray
    spacing_m: np.ndarray
    position_m: np.ndarray | None
    lengths_m: np.ndarray
    type_ids: tuple[int, ...] | None
    labels: str

    @property
    def n_vehicles(self) -> int:
        return int(self.speed_mps.shape[1])

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1])


def _columns(header: list[str]) -> dict[str, list[int]]:
    """Indexed columns of the header: ``{"Speed": [1, 2, 3], ...}`` (indices as found)."""
    out: dict[str, list[int]] = {}
    for name in header:
        m = _INDEXED.match(name)
        if m:
            out.setdefault(m.group(1), []).append(int(m.group(2)))
    return out


def _layout(p: Path, header: list[str]) -> tuple[str, int, list[str]]:
    """The layout of a header, its vehicle count and the columns it must have, in order."""
    where = f"{p} row 1"
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise ConfigError(where, dup[0], "column given more than once")
    if "Time" not in header:
        raise ConfigError(where, "Time", "missing column (an OpenACC platoon file has Time, "
                          "then X1..N, SpeedDoppler1..N, Accel1..N, Spacing2..N or "
                          "Speed1..N, IVS1..N-1)")
    idx = _columns(header)
    if "SpeedDoppler" in idx or "X" in idx or "Spacing" in idx:
        n = max(idx.get("SpeedDoppler", [0]) + idx.get("X", [0]) + idx.get("Accel", [0])
                + idx.get("Spacing", [0]))
        need = (["Time"] + [f"X{i}" for i in range(1, n + 1)]
                + [f"SpeedDoppler{i}" for i in range(1, n + 1)]
                + [f"Accel{i}" for i in range(1, n + 1)]
                + [f"Spacing{i}" for i in range(2, n + 1)])
        layout, what = "processed", "Time, X1..N, SpeedDoppler1..N, Accel1..N, Spacing2..N"
    elif "Speed" in idx or "IVS" in idx:
        n = max(idx.get("Speed", [0]) + [k + 1 for k in idx.get("IVS", [0])])
        need = (["Time"] + [f"Speed{i}" for i in range(1, n + 1)]
                + [f"IVS{i}" for i in range(1, n)])
        layout, what = "raw", "Time, Speed1..N, IVS1..N-1"
    else:
        raise ConfigError(where, ",".join(header[:4]) + ("..." if len(header) > 4 else ""),
                          "neither OpenACC layout (Time, X1..N, SpeedDoppler1..N, "
                          "Accel1..N, Spacing2..N or Time, Speed1..N, IVS1..N-1)")
    if n < 2:
        raise ConfigError(where, ",".join(header), "a platoon needs at least 2 vehicles")
    missing = [c for c in need if c not in header]
    if missing:
        raise ConfigError(where, missing[0],
                          f"missing column (the {layout} layout of {n} vehicles has {what})")
    return layout, n, need


def _nan_stretch(col: np.ndarray, start: int) -> int:
    """Index of the last row of the stretch of NaN beginning at ``start``."""
    end = start
    while end + 1 < col.size and math.isnan(col[end + 1]):
        end += 1
    return end


def read_platoon(path: str | Path, labels: str | Path | None = None) -> Platoon:
    """Read and check an OpenACC platoon file (either layout) and its labels.

    Parameters
    ----------
    path : str or Path
        The data file.
    labels : str or Path, optional
        The ``Labels.csv`` to read; default: the one next to the data file, if any.

    Raises
    ------
    ConfigError
        One line naming the file, its row and column for every check of the module
        docstring.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ConfigError("DATA", str(p), "no such file") from None
    except IsADirectoryError:
        raise ConfigError("DATA", str(p), "is a directory, not a platoon file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError("DATA", str(p), f"cannot read: {exc}") from None
    rows = [r for r in csv.reader(io.StringIO(text))]
    if not rows or not any(c.strip() for c in rows[0]):
        raise ConfigError(str(p), "", "empty file: no header line")
    header = [c.strip() for c in rows[0]]
    layout, n, need = _layout(p, header)
    data = [(i + 2, r) for i, r in enumerate(rows[1:]) if any(c.strip() for c in r)]
    if len(data) < MIN_ROWS:
        raise ConfigError(str(p), len(data), f"a replay needs at least {MIN_ROWS} data rows")
    cols = [header.index(c) for c in need]
    values = np.empty((len(data), len(need)))
    for r, (line, cells) in enumerate(data):
        for j, c in zip(cols, range(len(need)), strict=True):
            cell = cells[j].strip() if j < len(cells) else ""
            if cell == "":
                values[r, c] = math.nan
                continue
            try:
                values[r, c] = float(cell)
            except ValueError:
                raise ConfigError(f"{p} row {line}", cell,
                                  f"column {need[c]}: not a number") from None
            if math.isinf(values[r, c]):
                raise ConfigError(f"{p} row {line}", cell,
                                  f"column {need[c]}: must be finite")
    lines = [line for line, _ in data]
    bad = np.isnan(values)
    if bad.any():
        r, c = (int(x) for x in np.argwhere(bad)[0])
        end = _nan_stretch(values[:, c], r)
        span = f"rows {lines[r]}-{lines[end]}" if end > r else f"row {lines[r]}"
        raise ConfigError(f"{p} {span}", "NaN",
                          f"column {need[c]}: no value ({end - r + 1} row(s); the replay "
                          "needs every sample: cut the file or fill the stretch)")
    t = values[:, 0]
    dt = np.diff(t)
    if (dt <= 0).any():
        r = int(np.argmax(dt <= 0)) + 1
        raise ConfigError(f"{p} row {lines[r]}", f"{t[r]:g}",
                          f"column Time: must increase (previous row: {t[r - 1]:g})")
    speed_names = [f"SpeedDoppler{i}" if layout == "processed" else f"Speed{i}"
                   for i in range(1, n + 1)]
    gap_names = ([f"Spacing{i}" for i in range(2, n + 1)] if layout == "processed"
                 else [f"IVS{i}" for i in range(1, n)])
    speed = values[:, [need.index(c) for c in speed_names]]
    spacing = values[:, [need.index(c) for c in gap_names]]
    for name, arr, ok, reason in (
            (speed_names, speed, (speed >= 0) & (speed <= MAX_SPEED_MPS),
             f"must be in [0, {MAX_SPEED_MPS:g}] m/s"),
            (gap_names, spacing, spacing > 0, "must be > 0 m (a spacing; overlapping cars?)")):
        if not ok.all():
            r, c = (int(x) for x in np.argwhere(~ok)[0])
            raise ConfigError(f"{p} row {lines[r]}", f"{arr[r, c]:g}",
                              f"column {name[c]}: {reason}")
    position = None
    if layout == "processed":
        position = values[:, [need.index(f"X{i}") for i in range(1, n + 1)]]
    lengths, type_ids, source = _labels(p, n, labels)
    return Platoon(path=str(p), layout=layout, time_s=t - t[0], time0_s=float(t[0]),
                   speed_mps=speed, spacing_m=spacing, position_m=position,
                   lengths_m=lengths, type_ids=type_ids, labels=source)


def _labels(p: Path, n: int, labels: str | Path | None) -> tuple[np.ndarray, tuple[int, ...] | None,
                                                                str]:
    """Lengths, type ids and their source for the data file ``p`` of ``n`` vehicles."""
    lp = Path(labels) if labels is not None else p.parent / LABELS_FILE
    if not lp.is_file():
        if labels is not None:
            raise ConfigError("--labels", str(lp), "no such file")
        return np.full(n, DEFAULT_LENGTH_M), None, "default"
    try:
        rows = list(csv.reader(io.StringIO(lp.read_text(encoding="utf-8-sig"))))
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(lp), str(lp), f"cannot read: {exc}") from None
    if not rows:
        raise ConfigError(str(lp), "", "empty file: no header line")
    header = [c.strip() for c in rows[0]]
    if "File" not in header:
        raise ConfigError(f"{lp} row 1", "File", "missing column (Labels.csv has File, "
                          "type1..N, atf1..N, atb1..N, length1..N)")
    names = {p.stem, p.stem.removesuffix("_raw"), p.stem.removesuffix("_excerpt")}
    for line, cells in enumerate(rows[1:], start=2):
        cells = [c.strip() for c in cells]
        if not cells or cells[0] not in names:
            continue
        row = dict(zip(header, cells, strict=False))
        where = f"{lp} row {line}"
        given = _columns([h for h in header if row.get(h, "") != ""]).get("length", [])
        if len(given) != n:
            raise ConfigError(where, f"{len(given)} lengths",
                              f"the labels name {len(given)} vehicles, the data file "
                              f"{p.name} has {n}")
        lengths, types = [], []
        for i in range(1, n + 1):
            for key, out in ((f"length{i}", lengths), (f"type{i}", types)):
                cell = row.get(key, "")
                try:
                    x = float(cell)
                except ValueError:
                    if key.startswith("type") and cell == "":
                        continue
                    raise ConfigError(where, cell, f"column {key}: not a number") from None
                if key.startswith("length") and not (math.isfinite(x) and x > 0):
                    raise ConfigError(where, cell, f"column {key}: must be > 0 m")
                out.append(x)
        type_ids = tuple(int(x) for x in types) if len(types) == n else None
        return np.asarray(lengths), type_ids, f"{lp.name} row {line}"
    return np.full(n, DEFAULT_LENGTH_M), None, "default"


def check_duration(platoon: Platoon, duration_s: float | None) -> None:
    """``--duration``: None (the whole record) or in (0, the record's length]."""
    if duration_s is None:
        return
    if not duration_s > 0:
        raise ConfigError("--duration", duration_s, "must be > 0")
    if duration_s > platoon.duration_s + 1e-9:
        raise ConfigError("--duration", duration_s,
                          f"longer than the record ({platoon.duration_s:g} s)")


def on_grid(platoon: Platoon, time_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The measured speeds (n_t, n) and spacings (n_t, n - 1) interpolated linearly onto
    ``time_s`` (the replay's grid; within the record)."""
    t = platoon.time_s
    speed = np.column_stack([np.interp(time_s, t, platoon.speed_mps[:, i])
                             for i in range(platoon.n_vehicles)])
    spacing = np.column_stack([np.interp(time_s, t, platoon.spacing_m[:, j])
                               for j in range(platoon.n_vehicles - 1)])
    return speed, spacing

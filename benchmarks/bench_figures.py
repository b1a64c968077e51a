"""Time to draw a run's figures against the number of egos, the old speed plot beside them.

For each number of egos N a synthetic tidy table in the writer's layout (lead + N egos
sampled every 0.1 s, 50 background cars sampled every second) holds a stop-and-go
wave that travels down the string, 0.5 s per vehicle, growing 20 % from the first ego
to the last. Measured, as medians (min-max) of the repeats:

* ``pivot``: `analysis.plots.string_series`, the one pivot of the table all figures
  share;
* ``speed_gap``, ``time_space``, ``string_amplification``: each figure from the
  pivoted arrays, PNG written (the way `write_run_figures` draws them), with every
  warning turned into an error;
* ``all``: `write_run_figures` from the table (pivot and the three figures);
* ``old speed_gap``: ``plot_speed_gap`` of ``--baseline`` (a git revision, by default
  the last one before these figures), loaded from git into its own module, with the
  warnings it raises counted. It takes seconds at hundreds of egos, so it runs
  ``--baseline-repeats`` times, and not beyond ``--baseline-max-egos``.

The target is ``<= 0.3 s`` for each figure at 500 egos. These machines are shared and
noisy: the table also gives the CPU time of the process (``time.process_time``),
which waiting for a core does not inflate.

    python benchmarks/bench_figures.py [--egos 1 100 500 1000] [--repeats 5]
        [--duration 400] [--baseline REV] [--baseline-repeats 2]

Writes ``benchmarks/results/figures.json``.
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pandas as pd

from analysis.plots import (
    plot_speed_gap,
    plot_string_amplification,
    plot_time_space,
    string_series,
    write_run_figures,
)
from analysis.string_stability import string_stability_from_arrays

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
TARGET_S = 0.3
TARGET_EGOS = 500
#: The last revision whose analysis/plots.py has the one-line-per-vehicle speed plot.
DEFAULT_BASELINE = "e8b25ae"
DT_S = 0.1
N_BACKGROUND = 50
LENGTH_M = 5.0


def synthetic_table(n_egos: int, duration_s: float) -> pd.DataFrame:
    """Lead + ``n_egos`` egos and background cars in the writer's row layout."""
    t = np.round(np.arange(0.0, duration_s + DT_S / 2, DT_S), 6)
    n = n_egos + 1
    k = np.arange(n)
    lag_s = np.clip(t[:, None] - 0.5 * k, 0.0, None)
    growth = 1.0 + 0.2 * k / max(n_egos, 1)
    v = np.clip(12.0 + 8.0 * growth * np.sin(2 * np.pi * lag_s / 60.0), 0.0, None)
    desired = 2.0 + 1.0 * v
    start = -np.cumsum(np.r_[0.0, desired[0, 1:] + LENGTH_M])  # each ego at its desired gap
    pos = 12_000.0 + start + np.cumsum(v, axis=0) * DT_S
    gap = np.full_like(pos, 80.0)  # the lead's gap to background traffic
    gap[:, 1:] = pos[:, :-1] - pos[:, 1:] - LENGTH_M
    desired[:, 0] = np.nan
    ids = np.array(["lead"] + [f"ego{i}" for i in range(n_egos)], dtype=object)
    t_bg = t[::10]
    bg_ids = np.array([f"bg{i}" for i in range(N_BACKGROUND)], dtype=object)
    nan_bg = np.full(t_bg.size * N_BACKGROUND, np.nan)
    roles = np.concatenate([np.tile(np.r_[0, np.ones(n_egos, dtype=np.int8)], t.size),
                            np.full(nan_bg.size, 2)]).astype(np.int8)
    return pd.DataFrame({
        "step": np.concatenate([np.repeat(np.arange(t.size), n),
                                np.repeat(np.arange(0, t.size, 10), N_BACKGROUND)]),
        "time_s": np.concatenate([np.repeat(t, n), np.repeat(t_bg, N_BACKGROUND)]),
        "vehicle": pd.Series(np.concatenate([np.tile(ids, t.size),
                                             np.tile(bg_ids, t_bg.size)])).astype("string"),
        "role": pd.Categorical.from_codes(roles, categories=["lead", "ego", "background"]),
        "pos_m": np.concatenate([pos.ravel(), np.tile(np.linspace(0, 9000, N_BACKGROUND),
                                                      t_bg.size)]),
        "speed_mps": np.concatenate([v.ravel(), np.full(nan_bg.size, 28.0)]),
        "gap_m": np.concatenate([gap.ravel(), nan_bg]),
        "desired_gap_m": np.concatenate([desired.ravel(), nan_bg]),
    })


def baseline_module(rev: str) -> ModuleType:
    """``analysis/plots.py`` of git revision ``rev`` as a module of its own."""
    src = subprocess.run(["git", "show", f"{rev}:analysis/plots.py"], cwd=REPO, check=True,
                         capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp(prefix="bench-figures-")) / "plots_baseline.py"
    path.write_text(src, encoding="utf-8")
    spec = importlib.util.spec_from_file_location("plots_baseline", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def timed(fn: Callable[[], Any], repeats: int, *, strict: bool) -> dict[str, Any]:
    """Wall and CPU times of ``repeats`` calls; warnings raised (``strict``) or counted."""
    wall, cpu, warned = [], [], 0
    for _ in range(repeats):
        gc.collect()
        with warnings.catch_warnings(record=not strict) as caught:
            warnings.simplefilter("error" if strict else "always")
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        warned += len(caught or [])
    return {"median_s": statistics.median(wall), "min_s": min(wall), "max_s": max(wall),
            "cpu_median_s": statistics.median(cpu), "all_s": wall, "warnings": warned}


def bench(n_egos: int, args: argparse.Namespace, old: ModuleType | None,
          out_dir: Path) -> dict[str, Any]:
    df = synthetic_table(n_egos, args.duration)
    s = string_series(df)
    ss = string_stability_from_arrays(s.time_s, s.speed_mps, s.gap_m - s.desired_gap_m,
                                      s.vehicles) if n_egos >= 2 else None
    r = args.repeats
    row: dict[str, Any] = {"egos": n_egos, "samples": int(s.time_s.size), "rows": len(df)}
    row["pivot"] = timed(lambda: string_series(df), r, strict=True)
    row["speed_gap"] = timed(lambda: plot_speed_gap(s, out_dir / "speed_gap.png"), r,
                             strict=True)
    row["time_space"] = timed(lambda: plot_time_space(s, out_dir / "time_space.png"), r,
                              strict=True)
    if ss is not None:
        row["string_amplification"] = timed(
            lambda: plot_string_amplification(ss, out_dir / "amp.png"), r, strict=True)
    row["all"] = timed(lambda: write_run_figures(df, out_dir, ss), r, strict=True)
    if old is not None and n_egos <= args.baseline_max_egos:
        row["old_speed_gap"] = timed(lambda: old.plot_speed_gap(df, out_dir / "old.png"),
                                     args.baseline_repeats, strict=False)
    return row


def _cell(m: dict[str, Any] | None) -> str:
    if m is None:
        return "-"
    return (f"{m['median_s'] * 1e3:.0f} ({m['min_s'] * 1e3:.0f}-{m['max_s'] * 1e3:.0f}) "
            f"cpu {m['cpu_median_s'] * 1e3:.0f}")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--egos", type=int, nargs="+", default=[1, 100, 500, 1000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=400.0, help="simulated time, s")
    ap.add_argument("--baseline", default=DEFAULT_BASELINE,
                    help="git revision of the old plots ('none': skip)")
    ap.add_argument("--baseline-repeats", type=int, default=2)
    ap.add_argument("--baseline-max-egos", type=int, default=500)
    ap.add_argument("--out", type=Path, default=HERE / "results" / "figures.json")
    args = ap.parse_args(argv)

    old = None if args.baseline == "none" else baseline_module(args.baseline)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-figures-") as tmp:
        for n in args.egos:
            rows.append(bench(n, args, old, Path(tmp)))
            print(f"N = {n}: done", flush=True)
    names = ("pivot", "speed_gap", "time_space", "string_amplification", "all",
             "old_speed_gap")
    print(f"\nms, median (min-max) of {args.repeats} (old: {args.baseline_repeats}) and CPU "
          f"median; {args.duration:.0f} s at {DT_S} s; load {os.getloadavg()[0]:.1f}")
    print("| N | " + " | ".join(names) + " | old/new speed_gap |")
    print("|---:|" + "---|" * (len(names) + 1))
    for row in rows:
        ratio = (f"{row['old_speed_gap']['median_s'] / row['speed_gap']['median_s']:.0f}x"
                 if "old_speed_gap" in row else "-")
        print(f"| {row['egos']} | " + " | ".join(_cell(row.get(k)) for k in names)
              + f" | {ratio} |")
    at_target = [r for r in rows if r["egos"] == TARGET_EGOS]
    met = None
    if at_target:
        worst = max(at_target[0][k]["median_s"] for k in
                    ("speed_gap", "time_space", "string_amplification"))
        met = worst <= TARGET_S
        print(f"\nslowest figure at {TARGET_EGOS} egos: {worst * 1e3:.0f} ms "
              f"(target <= {TARGET_S * 1e3:.0f} ms): {'met' if met else 'NOT met'}")
    for row in rows:
        if "old_speed_gap" in row:
            print(f"old speed_gap at {row['egos']} egos: "
                  f"{row['old_speed_gap']['warnings']} warnings")
    result = {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "duration_s": args.duration,
              "dt_s": DT_S, "repeats": args.repeats, "baseline": args.baseline,
              "target_s": TARGET_S, "target_met": met, "python": sys.version.split()[0],
              "load_avg_1min": os.getloadavg()[0], "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"-> {args.out}")
    return result


if __name__ == "__main__":
    main()

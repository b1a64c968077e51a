"""Speed-up of a sweep on a local Dask cluster: 1 worker against 2, side by side.

The sweep is 8 equal runs (the bundled ``time_gap`` setting, PID at 1.5 s, seeds 0-7,
90 s simulated each), run end to end with `scenarios.experiments.sweep.run_sweep` (cluster
start-up included) into a fresh directory each time, for each worker count and each
worker isolation (a fresh child process per run, the default, or the run inside the
worker process), interleaved, ``--repeats`` times.

Run: ``python benchmarks/bench_sweep.py [--repeats 3] [--runs 8] [--duration 90]``.
Writes ``benchmarks/results/sweep.json`` (git-ignored).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

from scenarios.experiments.sweep import run_sweep

SWEEP = """\
base = "highway"

[overrides]
"simulation.duration_s" = {duration}
"ego.count" = 5
"ego.controller" = "pid"
"ego.time_gap_s" = 1.5
"lead.start_pos_m" = 500.0
"lead.profile.kind" = "brake"
"lead.profile.speed_mps" = 25.0
"lead.profile.start_s" = 20.0
"lead.profile.decel_mps2" = 2.0
"lead.profile.low_speed_mps" = 18.0
"lead.profile.hold_s" = 5.0
"background.count" = 4
"background.vehicles_per_hour" = 60.0

[grid]
"simulation.seed" = {seeds}
"""


def _stats(xs: list[float]) -> dict[str, Any]:
    return {"median_s": statistics.median(xs), "min_s": min(xs), "max_s": max(xs), "all_s": xs}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--duration", type=float, default=90.0, help="simulated time per run, s")
    ap.add_argument("--isolation", choices=["subprocess", "worker", "both"], default="both")
    ap.add_argument("--out", type=Path,
                    default=Path(__file__).resolve().parent / "results" / "sweep.json")
    args = ap.parse_args(argv)

    isolations = ["subprocess", "worker"] if args.isolation == "both" else [args.isolation]
    configs = [(iso, w) for iso in isolations for w in (1, 2)]
    elapsed: dict[str, list[float]] = {f"{iso}/{w}": [] for iso, w in configs}
    run_wall: dict[str, list[float]] = {f"{iso}/{w}": [] for iso, w in configs}
    peak_rss: dict[str, list[float]] = {f"{iso}/{w}": [] for iso, w in configs}
    load_before = os.getloadavg()
    with TemporaryDirectory(prefix="bench_sweep_") as tmp:
        sweep = Path(tmp) / "bench.toml"
        sweep.write_text(SWEEP.format(duration=args.duration, seeds=list(range(args.runs))))
        for rep in range(args.repeats):
            for iso, w in configs:  # interleaved, so drift of the machine hits all alike
                name = f"{iso}/{w}"
                out = Path(tmp) / f"out-{rep}-{iso}-{w}"
                t0 = time.perf_counter()
                df = run_sweep(sweep, out, workers=w, progress=False, isolation=iso)
                dt = time.perf_counter() - t0
                if not (df["status"] == "complete").all() or len(df) != args.runs:
                    print(df[["key", "status", "error"]], file=sys.stderr)
                    return 1
                elapsed[name].append(dt)
                run_wall[name].append(float(df["wall_time_s"].sum()))
                peak_rss[name].append(float(df["peak_rss_mib"].max()))
                print(f"repeat {rep + 1}/{args.repeats}  {name:<13} {dt:6.2f} s "
                      f"(sum of run wall times {run_wall[name][-1]:6.2f} s)", flush=True)

    result: dict[str, Any] = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform(),
                    "loadavg_1_5_15_before": load_before, "loadavg_1_5_15_after": os.getloadavg()},
        "runs": args.runs, "simulated_s_per_run": args.duration, "repeats": args.repeats,
        "elapsed": {k: _stats(v) for k, v in elapsed.items()},
        "sum_run_wall": {k: _stats(v) for k, v in run_wall.items()},
        "peak_rss_mib_of_a_run": {k: _stats(v) for k, v in peak_rss.items()},
        "speedup_2_vs_1": {},
    }
    print(f"\n{args.runs} runs x {args.duration:.0f} s simulated, {args.repeats} repeats "
          f"(median [min, max] of the sweep's elapsed time, cluster start included)")
    for iso in isolations:
        one, two = elapsed[f"{iso}/1"], elapsed[f"{iso}/2"]
        ratio = statistics.median(one) / statistics.median(two)
        result["speedup_2_vs_1"][iso] = {
            "median_ratio": ratio,
            "min_ratio": min(one) / max(two),
            "max_ratio": max(one) / min(two),
        }
        print(f"  {iso:<10}  1 worker {statistics.median(one):6.2f} s "
              f"[{min(one):.2f}, {max(one):.2f}]   2 workers {statistics.median(two):6.2f} s "
              f"[{min(two):.2f}, {max(two):.2f}]   speed-up {ratio:.2f}x")
        # A run takes as long on either cluster on an idle machine; much longer runs
        # with 2 workers mean that something else was using the cores.
        slow = (statistics.median(run_wall[f"{iso}/2"])
                / statistics.median(run_wall[f"{iso}/1"]))
        result["speedup_2_vs_1"][iso]["run_time_ratio_2_vs_1"] = slow
        print(f"  {'':<10}  a run takes {slow:.2f}x as long with 2 workers as with 1 "
              f"(~1.0 on an idle machine)")
    if len(isolations) == 2:
        per_run = (statistics.median(run_wall["subprocess/1"])
                   - statistics.median(run_wall["worker/1"])) / args.runs
        result["subprocess_overhead_s_per_run"] = per_run
        print(f"  a fresh child process costs {per_run:.2f} s per run "
              f"(median sum of run wall times, 1 worker, over {args.runs} runs)")
    for name, v in peak_rss.items():
        print(f"  peak resident memory of a run's process ({name}): "
              f"{statistics.median(v):.0f} MiB [{min(v):.0f}, {max(v):.0f}]")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"load average before {load_before[0]:.2f}, after {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} CPUs")
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

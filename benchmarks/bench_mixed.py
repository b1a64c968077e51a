"""The cost of an ego among traffic: a mixed-traffic run against a string of as many egos.

For each number of egos N two runs are timed side by side, interleaved and repeated,
each in a fresh process (libsumo is one simulation per process):

* **string**: `bench_cosim.py`'s scenario (the bundled highway, N SMC egos in one lane
  behind a SUMO lead at a 2.0 s time gap, 50 background cars), 100 s;
* **mixed**: the bundled ``mixed_traffic`` with ``traffic.vehicles = 2 N`` and
  ``traffic.penetration = 0.5`` (N SMC egos spread among N Krauss drivers at the 3-to-2
  lane drop), the drop moved to 15 km so that 2 N cars fit behind the lead for every N
  (the same stretch of road for every N), 100 s.  Each ego asks SUMO for its leader
  (``getLeader``, any car), its route position (``getDistance``) every step, and changes
  lanes under SUMO's model; egos near the dropped lane's end also read that lane's cars.

Both with the radar, recording and figures off.  The loop's time splits into SUMO's
steps (``timings_s.sumo_step_s``, which grow with the cars SUMO drives: the mixed run
has N more) and ours (the rest: sensor, radar, controllers, plant, recorder, actuator).
The figure of merit is ours per ego and step, mixed against string; also each loop
over its SUMO steps (the performance issue's targets compare the loop with bare SUMO:
loop <= 1.4x at 100 egos, <= 1.3x at 1000).

    python benchmarks/bench_mixed.py [--egos 10 100 300] [--repeats 3] [--duration 100]

Writes ``benchmarks/results/mixed.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: The mixed bench's lane drop, m along the bundled 20 km flat road.
MIXED_DROP_M = 15000.0


def scenario(cfg: dict) -> object:
    from scenarios.config.schema import apply_overrides, bundled_scenario_path, load_scenario

    n, dur = cfg["egos"], cfg["duration"]
    if cfg["kind"] == "string":
        sys.path.insert(0, str(HERE))
        from bench_cosim import bench_scenario

        sc = bench_scenario({"egos": n, "controller": "smc", "duration": dur}, HERE)
        return apply_overrides(sc, {"output.plots": False})
    sc = load_scenario(bundled_scenario_path("mixed_traffic"))
    return apply_overrides(sc, {
        "traffic.vehicles": 2 * n, "traffic.penetration": 0.5,
        "traffic.drop_start_m": MIXED_DROP_M, "simulation.duration_s": dur,
        "simulation.warmup_s": 0.0, "output.plots": False})


def one(cfg: dict) -> dict:
    """Run one configuration in this process and return its timings."""
    from scenarios.outputs.writer import run_to_dir

    with tempfile.TemporaryDirectory() as d:
        m = run_to_dir(scenario(cfg), Path(d) / "run", progress=False, recording=False)
    t = m["timings_s"]
    return {**cfg, "complete": m["complete"], "error": m["error"], "steps": m["steps"],
            "loop_s": t["loop_s"], "sumo_step_s": t["sumo_step_s"],
            "ours_s": t["loop_s"] - t["sumo_step_s"], "n_egos": m["n_egos"],
            "collisions": m["overall"]["collisions"]}


def run_child(cfg: dict) -> dict:
    out = subprocess.run([sys.executable, __file__, "--one", json.dumps(cfg)],
                         capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"benchmark child failed: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def med(xs: list[float]) -> tuple[float, float, float]:
    return statistics.median(xs), min(xs), max(xs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--egos", type=int, nargs="*", default=[10, 100, 300])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--one")
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(json.loads(args.one))))
        return
    results: dict[tuple[int, str], list[dict]] = {}
    for rep in range(args.repeats):
        for n in args.egos:
            for kind in ("string", "mixed"):
                r = run_child({"egos": n, "kind": kind, "duration": args.duration})
                if not r["complete"] or r["n_egos"] != n or r["collisions"]:
                    raise RuntimeError(f"bad run (incomplete, egos missing or collisions: "
                                       f"not one to time): {r}")
                results.setdefault((n, kind), []).append(r)
                print(f"rep {rep} {kind} {n}: loop {r['loop_s']:.2f} s, SUMO "
                      f"{r['sumo_step_s']:.2f} s", file=sys.stderr)
    rows = []
    print(f"{'N':>5} {'run':>7} {'loop s':>8} {'SUMO s':>8} {'ours s':>8} "
          f"{'ours/ego-step us':>17} {'loop/SUMO':>10} {'mixed/string ours per ego':>26}")
    for n in args.egos:
        s_runs, m_runs = results[(n, "string")], results[(n, "mixed")]
        ratio = med([m["ours_s"] / s["ours_s"] for m, s in zip(m_runs, s_runs, strict=True)])
        for kind, rs in (("string", s_runs), ("mixed", m_runs)):
            steps = rs[0]["steps"]
            loop, sumo, ours = (med([r[k] for r in rs]) for k in ("loop_s", "sumo_step_s",
                                                                  "ours_s"))
            over = med([r["loop_s"] / r["sumo_step_s"] for r in rs])
            row = {"egos": n, "run": kind, "loop_s_median": loop[0], "loop_s_min": loop[1],
                   "loop_s_max": loop[2], "sumo_step_s_median": sumo[0],
                   "ours_s_median": ours[0], "ours_per_ego_step_us": ours[0] / steps / n * 1e6,
                   "loop_over_sumo_median": over[0], "loop_over_sumo_min": over[1],
                   "loop_over_sumo_max": over[2],
                   "collisions": max(r["collisions"] for r in rs)}
            if kind == "mixed":
                row.update({"mixed_over_string_ours_median": ratio[0],
                            "mixed_over_string_ours_min": ratio[1],
                            "mixed_over_string_ours_max": ratio[2]})
            rows.append(row)
            extra = (f"{ratio[0]:>10.2f} ({ratio[1]:.2f}-{ratio[2]:.2f})"
                     if kind == "mixed" else "")
            print(f"{n:>5} {kind:>7} {loop[0]:>8.2f} {sumo[0]:>8.2f} {ours[0]:>8.2f} "
                  f"{row['ours_per_ego_step_us']:>17.2f} {over[0]:>10.2f} {extra}")
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    record = {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": os.uname().machine,
              "cpus": os.cpu_count(), "load_average": os.getloadavg(),
              "repeats": args.repeats, "duration_s": args.duration, "rows": rows}
    (out / "mixed.json").write_text(json.dumps(record, indent=2))
    print(f"wrote {out / 'mixed.json'}")


if __name__ == "__main__":
    main()

"""Co-simulation overhead against SUMO alone, measured side by side in one invocation.

For each number of egos N (plus 50 background vehicles on the bundled highway) the
same scenario runs with ``--controller sumo-acc`` (SUMO's C++ ACC does all the
car-following; we only read the same signals) and with ``pid`` and ``smc`` (our HEV
plant and controllers drive the egos). Every run is a fresh process (libsumo is one
simulation per process), the configurations are interleaved and repeated, and the
figures are medians with min and max: these machines are noisy.

The bench scenario fits the bundled 10 km road for every N (the co-simulation puts the
whole string in the lead's lane, so it cannot be split over lanes).  The defaults
(time gap 1.5 s at 20 m/s, ~40 m per ego) would make 500 egos a 20 km string, so the
same settings are used for every N (and every controller but for ``sumo-acc``'s time gap):

* lead: ``steps`` profile, 8 m/s, 10 m/s from 20 s, 7 m/s from 50 s (810 m in 100 s);
* egos: time gap 2.0 s for ``pid`` and ``smc`` (desired gap 18 m at 8 m/s: the string
  opens its gaps in its first seconds), 1.0 s for ``sumo-acc`` (below); standstill gap
  2.0 m; initial gap 12.5 m for every controller: SUMO's ACC refuses to insert a
  follower closer than about 12 m at 8 m/s (measured: 11.5 m fails, 12.0 m passes; at
  10 m/s it needs 14 m, which is why the lead is slower than 10 m/s).  With the 4.54 m
  car that is 17.0 m per ego (sumo-acc: +0.5 m insertion slack), 500 egos span 8.8 km;
* the lead starts at 8850 m for every N (same stretch of road, same grades for the
  lead) and ends at ~9660 m of the 9988 m road after 100 s;
* 50 background vehicles on the two other lanes, no inflow.

The time gap was 1.0 s for every controller until 2026-12-25: behind the radar (and
with the ISO 15622 envelope) a string of PID or SMC egos at 1.0 s is string unstable and
its tail collides (100 egos: 104 collisions with PID, 141 with SMC; 500 egos: 528 and
820), and those runs were timed.  At 2.0 s none of 1-500 egos collides.  SUMO's ACC
refuses to insert its egos 12.5 m apart at 1.5 s or 2.0 s (and a larger initial gap
would not fit 500 egos on the road), while its string is stable at 1.0 s (no collision
at 500 egos): so ``sumo-acc`` keeps 1.0 s.  The traffic SUMO steps is the same (the
same cars on the same stretch of road); only the egos' gaps differ.  A run with a
collision is not one to time: the benchmark stops on it, as on an incomplete run.

Memory (``--memory``): peak resident memory of one 500-ego, 600 s run *including
writing its outputs* (parquet, metrics, Rerun recording).  In 600 s the lead drives
4.3 km, beyond the 10 km road, so this run uses a longer synthetic road written into a
temporary directory: the bundled road's elevation profile against chainage, laid
straight and mirrored end to end (forward, backward, forward: 30 km, the same
grades), passed as ``road.csv``.  Peak RSS is ``getrusage(RUSAGE_SELF).ru_maxrss`` of
the child process.

Also: traci against libsumo, the cost of the Rerun recording.

    python benchmarks/bench_cosim.py [--egos 1 10 100 500] [--repeats 3] [--duration 100]
    python benchmarks/bench_cosim.py --memory            # only the 600 s memory run
    python benchmarks/bench_cosim.py --profile 500       # pyinstrument of one smc run

Writes ``benchmarks/results/cosim.json`` (``memory.json`` with ``--memory``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


# The bench scenario: the same for every N and every controller (see the docstring).
LEAD_START_M = 8850.0
BENCH_OVERRIDES: dict[str, object] = {
    "background.count": 50, "background.vehicles_per_hour": 0.0, "output.plots": False,
    "ego.time_gap_s": 2.0, "ego.standstill_gap_m": 2.0, "ego.initial_gap_m": 12.5,
    "lead.start_pos_m": LEAD_START_M,
    "lead.profile.kind": "steps", "lead.profile.speed_mps": 8.0,
    "lead.profile.times_s": [20.0, 50.0], "lead.profile.speeds_mps": [10.0, 7.0],
}
#: ``sumo-acc``'s time gap (see the docstring: it cannot insert its egos at 2 s).
SUMO_ACC_TIME_GAP_S = 1.0
LONG_ROAD_M = 30_000.0


def write_long_road(path: Path, length_m: float = LONG_ROAD_M) -> Path:
    """The bundled road's elevation against chainage, straight, mirrored end to end."""
    import numpy as np

    from sumo_nets.road import RoadProfile, bundled_road, write_road_csv

    b = bundled_road()
    d0 = np.asarray(b.dist_m) - float(b.dist_m[0])
    z0 = np.asarray(b.z_m)
    span = float(d0[-1])
    ds, zs = [d0], [z0]
    k = 1
    while ds[-1][-1] < length_m:
        # Mirror: drive the profile backwards (z continuous at the joint), then forwards.
        piece_d = d0[1:] + k * span
        piece_z = (z0[::-1] if k % 2 else z0)[1:]
        ds.append(piece_d)
        zs.append(piece_z)
        k += 1
    d = np.concatenate(ds)
    z = np.concatenate(zs)
    keep = d <= length_m
    d, z = d[keep], z[keep]
    road = RoadProfile.from_points(
        d, np.zeros_like(d), z, d, name=f"bundled_mirrored_{length_m:g}m"
    )
    return write_road_csv(road, path, comments=["bundled road elevation, mirrored end to end"])


def bench_scenario(cfg: dict, road_dir: Path) -> object:
    from scenarios.config.schema import apply_overrides, bundled_scenario_path, load_scenario

    sc = load_scenario(bundled_scenario_path("highway"))
    over = {
        **BENCH_OVERRIDES, "ego.count": cfg["egos"], "ego.controller": cfg["controller"],
        "simulation.duration_s": cfg["duration"],
    }
    if cfg["controller"] == "sumo-acc":  # SUMO's ACC inserts its egos 12.5 m apart at 1 s
        over["ego.time_gap_s"] = SUMO_ACC_TIME_GAP_S
    if cfg.get("long_road"):
        over["road.csv"] = str(write_long_road(road_dir / "long_road.csv"))
    return apply_overrides(sc, over)


def one(cfg: dict) -> dict:
    """Run one configuration in this process and return its timings."""
    from scenarios.outputs.writer import run_to_dir

    if cfg["recording"]:
        # rerun-sdk's import (~0.2-0.3 s) is not the recording's cost: a command-line run
        # writes its recording in an output worker that imported it during the loop
        import analysis.recording  # noqa: F401
    with tempfile.TemporaryDirectory() as d:
        sc = bench_scenario(cfg, Path(d))
        prof = None
        if cfg.get("profile"):
            from pyinstrument import Profiler

            prof = Profiler(interval=0.0005)
            prof.start()
        t0 = time.perf_counter()
        m = run_to_dir(
            sc, Path(d) / "run", progress=False, recording=cfg["recording"],
            use_traci=cfg.get("traci", False),
        )
        total = time.perf_counter() - t0
        if prof is not None:
            prof.stop()
            print(prof.output_text(unicode=False, color=False, show_all=False), file=sys.stderr)
        out_bytes = sum(f.stat().st_size for f in (Path(d) / "run").iterdir())
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {
        **cfg, "complete": m["complete"], "error": m["error"], "loop_s": m["loop_time_s"],
        "sumo_s": m["sumo_time_s"], "steps": m["steps"], "total_s": total,
        "recording_s": m.get("recording_time_s", 0.0), "peak_rss_mib": rss_mib,
        "collisions": m["overall"]["collisions"], "output_bytes": out_bytes,
    }


def run_child(cfg: dict) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, "--one", json.dumps(cfg)],
        capture_output=True, text=True, check=False,
    )
    if out.returncode != 0:
        raise RuntimeError(f"benchmark child failed: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def memory(repeats: int) -> None:
    """Peak RSS of a 500-ego, 600 s smc run with every output (recording included)."""
    cfg = {"egos": 500, "controller": "smc", "recording": True, "duration": 600.0,
           "long_road": True}
    rs = [run_child(cfg) for _ in range(repeats)]
    bad = [r for r in rs if not r["complete"] or r["collisions"]]
    if bad:
        raise RuntimeError(f"memory run incomplete or with collisions: {bad[0]}")
    peak = [r["peak_rss_mib"] for r in rs]
    m = med(peak)
    rec = {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "config": cfg, "road_m": LONG_ROAD_M,
           "peak_rss_mib_median": m[0], "peak_rss_mib_min": m[1], "peak_rss_mib_max": m[2],
           "target_mib": 1024.0, "runs": rs}
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    (out / "memory.json").write_text(json.dumps(rec, indent=2))
    print(f"500 egos, 600 s, outputs included: peak RSS {m[0]:.0f} MiB ({m[1]:.0f}-{m[2]:.0f}), "
          f"target 1024 MiB; wrote {out / 'memory.json'}")


def med(xs: list[float]) -> tuple[float, float, float]:
    return statistics.median(xs), min(xs), max(xs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--egos", type=int, nargs="*", default=[1, 10, 100, 500])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--traci-egos", type=int, nargs="*", default=[10, 100])
    ap.add_argument("--one")
    ap.add_argument("--memory", action="store_true", help="only the 500-ego, 600 s memory run")
    ap.add_argument("--profile", type=int, help="pyinstrument profile of one smc run with N egos")
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(json.loads(args.one))))
        return
    if args.profile:
        one({"egos": args.profile, "controller": "smc", "recording": False,
             "duration": args.duration, "profile": True})
        return
    if args.memory:
        memory(args.repeats)
        return
    configs = []
    for n in args.egos:
        for c in ("sumo-acc", "pid", "smc"):
            configs.append({"egos": n, "controller": c, "recording": False})
        configs.append({"egos": n, "controller": "smc", "recording": True})
    for n in [m for m in args.traci_egos if m in args.egos]:  # compared with libsumo runs
        for c in ("sumo-acc", "smc"):
            configs.append({"egos": n, "controller": c, "recording": False, "traci": True})
    results: dict[str, list[dict]] = {}
    for rep in range(args.repeats):
        for cfg in configs:
            cfg = {**cfg, "duration": args.duration}
            key = json.dumps({k: v for k, v in cfg.items() if k != "duration"}, sort_keys=True)
            r = run_child(cfg)
            if not r["complete"]:
                raise RuntimeError(f"run incomplete: {cfg}: {r['error']}")
            if r["collisions"]:
                raise RuntimeError(f"run with {r['collisions']} collisions: {cfg}: a run "
                                   "with collisions is not one to time")
            results.setdefault(key, []).append(r)
            print(f"rep {rep} {cfg}: loop {r['loop_s']:.3f} s", file=sys.stderr)

    def runs(**kw: object) -> list[dict]:
        kw.setdefault("traci", None)
        out = []
        for key, rs in results.items():
            cfg = json.loads(key)
            cfg.setdefault("traci", None)
            if all(cfg.get(k) == v for k, v in kw.items()):
                out = rs
        return out

    rows = []
    print(f"{'N':>5} {'controller':>10} {'api':>8} {'loop s':>8} {'per step us':>12} "
          f"{'per ego-step us':>16} {'ratio vs sumo-acc (min-max)':>30}")
    for n in args.egos:
        base = runs(egos=n, controller="sumo-acc", recording=False)
        for c in ("sumo-acc", "pid", "smc"):
            rs = runs(egos=n, controller=c, recording=False)
            ratio = [r["loop_s"] / b["loop_s"] for r, b in zip(rs, base, strict=False)]
            loop = med([r["loop_s"] for r in rs])
            steps = rs[0]["steps"]
            row = {
                "egos": n, "controller": c, "api": "libsumo", "loop_s_median": loop[0],
                "loop_s_min": loop[1], "loop_s_max": loop[2],
                "per_step_us": loop[0] / steps * 1e6, "per_ego_step_us": loop[0] / steps / n * 1e6,
                "ratio_median": med(ratio)[0], "ratio_min": med(ratio)[1],
                "ratio_max": med(ratio)[2],
                "peak_rss_mib": max(r["peak_rss_mib"] for r in rs),
            }
            rows.append(row)
            print(f"{n:>5} {c:>10} {'libsumo':>8} {loop[0]:>8.3f} {row['per_step_us']:>12.1f} "
                  f"{row['per_ego_step_us']:>16.2f} {row['ratio_median']:>10.3f} "
                  f"({row['ratio_min']:.3f}-{row['ratio_max']:.3f})")
        rec = runs(egos=n, controller="smc", recording=True)
        norec = runs(egos=n, controller="smc", recording=False)
        # Recording cost relative to the whole run without recording (loop + outputs).
        rc = [r["recording_s"] / nr["total_s"] for r, nr in zip(rec, norec, strict=False)]
        rows.append({"egos": n, "controller": "smc", "recording_overhead_median": med(rc)[0],
                     "recording_overhead_min": med(rc)[1], "recording_overhead_max": med(rc)[2]})
        print(f"{n:>5} {'smc':>10} recording adds {100 * med(rc)[0]:.2f} % "
              f"({100 * med(rc)[1]:.2f}-{100 * med(rc)[2]:.2f} %) of the run")
    for n in [m for m in args.traci_egos if m in args.egos]:  # compared with libsumo runs
        for c in ("sumo-acc", "smc"):
            t = runs(egos=n, controller=c, recording=False, traci=True)
            lib = runs(egos=n, controller=c, recording=False)
            ratio = [a["loop_s"] / b["loop_s"] for a, b in zip(t, lib, strict=False)]
            rows.append({"egos": n, "controller": c, "api": "traci",
                         "traci_over_libsumo_median": med(ratio)[0],
                         "min": med(ratio)[1], "max": med(ratio)[2]})
            print(f"{n:>5} {c:>10} {'traci':>8} traci/libsumo {med(ratio)[0]:.2f}x "
                  f"({med(ratio)[1]:.2f}-{med(ratio)[2]:.2f})")
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    record = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": os.uname().machine,
        "cpus": os.cpu_count(), "repeats": args.repeats, "duration_s": args.duration,
        "steps": int(round(args.duration / 0.1)) + 1,
        "rows": rows,
    }
    (out / "cosim.json").write_text(json.dumps(record, indent=2))
    print(f"wrote {out / 'cosim.json'}")


if __name__ == "__main__":
    main()

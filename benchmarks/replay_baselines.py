"""Uncalibrated baselines of ``hev-acc replay`` (not a timing).

Replays the bundled OpenACC excerpt and, where it is present, the full run 8 of
4 July 2019 (``../shared/data/openacc/ASta_040719_platoon8.csv``) with PID, SMC,
SUMO's ACC and IDM at their default parameters, in string mode (and with ``--link``,
each follower behind its measured leader), and prints per follower the speed and
spacing RMSEs and the largest disturbance's amplification, measured and simulated.

    python benchmarks/replay_baselines.py [--controllers pid smc sumo-acc idm] [--link]
        [--time-gap S] [--out FILE]

Writes ``benchmarks/results/replay_baselines.json`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXCERPT = ROOT / "scenarios" / "data" / "openacc" / "ASta_040719_platoon8_excerpt.csv"
FULL = ROOT.parent / "shared" / "data" / "openacc" / "ASta_040719_platoon8.csv"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", nargs="+", default=["pid", "smc", "sumo-acc", "idm"])
    ap.add_argument("--link", action="store_true", help="also the link mode")
    ap.add_argument("--data", nargs="+", type=Path, default=None)
    ap.add_argument("--time-gap", type=float, default=None,
                    help="the followers' time gap, s (default: the scenario default)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" /
                    "replay_baselines.json")
    args = ap.parse_args()
    from scenarios.replay.run import replay

    files = args.data or [f for f in (EXCERPT, FULL) if f.is_file()]
    rows = []
    for data in files:
        for mode in (["string", "link"] if args.link else ["string"]):
            for c in args.controllers:
                with tempfile.TemporaryDirectory() as tmp:
                    t0 = time.perf_counter()
                    rep = replay(data, Path(tmp) / "r", controller=c, link=mode == "link",
                                 recording=False, time_gap_s=args.time_gap)
                    wall = time.perf_counter() - t0
                d = rep["disturbance"]
                row = {"data": data.name, "mode": mode, "controller": c, "wall_s": wall,
                       "time_gap_s": args.time_gap,
                       "complete": rep["complete"], "collisions": rep["collisions"],
                       "followers": rep["followers"], "overall": rep["overall"],
                       "window_s": [d["start_s"], d["end_s"]],
                       "amplification": {k: d[k] for k in ("measured", "simulated")}}
                rows.append(row)
                print(f"{data.name} {mode} {c} ({wall:.1f} s, complete {rep['complete']}, "
                      f"collisions {rep['collisions']}): window {d['start_s']:.1f}-"
                      f"{d['end_s']:.1f} s")
                for f in rep["followers"]:
                    print(f"  v{f['vehicle']}: rmse speed {f['rmse_speed_mps']:.2f} m/s, "
                          f"spacing {f['rmse_spacing_m']:.2f} m, min spacing "
                          f"{f['min_spacing_simulated_m']:.2f} (measured "
                          f"{f['min_spacing_measured_m']:.2f}) m")
                for k in ("measured", "simulated"):
                    a = d[k]
                    print(f"  {k}: per link " + ", ".join(f"{x:.3f}" for x in a["per_link"])
                          + f"; overall {a['overall']:.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()

"""``hev-acc tune --out DIR`` as a whole process, this checkout beside another, interleaved.

    python benchmarks/bench_tune.py [--repeats 5] [--baseline OTHER/.venv/bin/hev-acc]

Per process: the wall time, the CPU time (user + system, with the output worker that
draws the figure where one is used: a CPU idle, or ``HEV_ACC_OUTPUT_WORKER=1``) and the
tuned gains (which must be the same for both: the seed is the default one).  Medians
over the repeats; the ratio is taken repeat by repeat.  Run it from a directory
outside both checkouts (an older checkout's output worker is found on the current
directory first).

The processes run with Python's bytecode cache on, as an installed package has it
(``PYTHONDONTWRITEBYTECODE`` is left out of their environment: with it every run
compiles the project's modules again, ~0.05 s).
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


def one(exe: str, out: Path) -> dict:
    t0 = time.perf_counter()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    proc = subprocess.Popen([exe, "tune", "--out", str(out), "-q"], env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{exe} tune failed")
    g = json.loads((out / "gains.json").read_text())
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime,
            "pso_s": g["elapsed_s"], "gains": [g["kp"], g["ki"], g["kd"]]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline", help="another hev-acc executable, timed in turn")
    args = ap.parse_args()
    exes = {"this": str(Path(sys.executable).with_name("hev-acc"))}
    if args.baseline:
        exes["baseline"] = args.baseline
    runs: dict[str, list[dict]] = {k: [] for k in exes}
    with tempfile.TemporaryDirectory(prefix="hev-acc-tune-") as tmp:
        for r in range(args.repeats):
            for k in (list(exes) if r % 2 == 0 else list(exes)[::-1]):
                runs[k].append(one(exes[k], Path(tmp) / f"{k}{r}"))
    for k, rs in runs.items():
        print(f"{k}: wall {statistics.median(x['wall_s'] for x in rs):.2f} s "
              f"({min(x['wall_s'] for x in rs):.2f}-{max(x['wall_s'] for x in rs):.2f}), "
              f"CPU {statistics.median(x['cpu_s'] for x in rs):.2f} s, "
              f"PSO {statistics.median(x['pso_s'] for x in rs):.2f} s, gains {rs[0]['gains']}")
    if "baseline" in runs:
        same = all(a["gains"] == b["gains"] for a, b in zip(runs["this"], runs["baseline"],
                                                             strict=True))
        ratio = statistics.median(a["wall_s"] / b["wall_s"]
                                  for a, b in zip(runs["this"], runs["baseline"], strict=True))
        print(f"this / baseline (median of per-repeat ratios): {ratio:.2f}; "
              f"same gains: {same}")


if __name__ == "__main__":
    main()

"""Run the whole benchmark suite, one benchmark after the other, and print a summary.

    python benchmarks/run_all.py [--quick]

Each benchmark runs as its own process and writes ``benchmarks/results/<name>.json``
(git-ignored); then ``plot_cost.py`` draws ``results/cost_per_step.png`` and
``results/summary.json`` collects the headline figures.  ``--quick`` uses fewer repeats.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"


def _run(args: list[str]) -> float:
    t0 = time.perf_counter()
    print(f"$ {' '.join(args)}", flush=True)
    subprocess.run([sys.executable, *args], check=True, cwd=HERE.parent)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    r = "1" if a.quick else "3"
    wall = {
        "limit": _run([str(HERE / "bench_limit.py"), "--repeats", "1" if a.quick else "3"]),
        "cosim": _run([str(HERE / "bench_cosim.py"), "--repeats", r]),
        "memory": _run(
            [str(HERE / "bench_cosim.py"), "--memory", "--repeats", "1" if a.quick else "2"]
        ),
        "pso": _run([str(HERE / "bench_pso.py"), "--repeats", "3" if a.quick else "5"]),
        "sweep": _run([str(HERE / "bench_sweep.py"), "--repeats", "1" if a.quick else "2"]),
        "recording": _run([str(HERE / "bench_recording.py")]),
        "figures": _run([str(HERE / "bench_figures.py"), "--repeats", "3" if a.quick else "5",
                         "--baseline-repeats", "1" if a.quick else "2"]),
    }
    _run([str(HERE / "plot_cost.py")])
    summary = {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "wall_s": wall}
    for name in ("limit", "cosim", "memory", "pso", "sweep", "figures"):
        f = RESULTS / f"{name}.json"
        if f.exists():
            summary[name] = json.loads(f.read_text())
    (RESULTS / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {RESULTS / 'summary.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

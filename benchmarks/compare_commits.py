"""This tree's co-simulation against another commit's, side by side in one invocation.

    python benchmarks/compare_commits.py BASE [--egos 100 500] [--controllers pid smc]
                                              [--repeats 5] [--duration 100]

``BASE`` is any git revision.  It is checked out into a temporary ``git worktree``;
then, for every repeat and configuration, the bench scenario of
`benchmarks/bench_cosim.py` runs once in each tree (each run a fresh process:
``bench_cosim.py --one`` of that tree, alternating which tree goes first), and the
ratio this / base of the loop time and of the whole ``run_to_dir`` is taken run by
run: of the loop, of the loop without SUMO's own steps (``own``: the co-simulation's
Python side, what a change of this project moves; SUMO's step time is the same code in
both trees and only adds its noise), and of the whole ``run_to_dir``.  Prints the
medians with min and max; nothing is written.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
TREE = HERE.parent


def _child(tree: Path, cfg: dict) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run(
        [sys.executable, str(tree / "benchmarks" / "bench_cosim.py"), "--one", json.dumps(cfg)],
        capture_output=True, text=True, check=False, cwd=tree, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"{tree}: benchmark child failed: {out.stderr[-2000:]}")
    rec = json.loads(out.stdout.strip().splitlines()[-1])
    if not rec["complete"]:
        raise RuntimeError(f"{tree}: run incomplete: {rec['error']}")
    return rec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("base", help="git revision to compare against")
    ap.add_argument("--egos", type=int, nargs="*", default=[100, 500])
    ap.add_argument("--controllers", nargs="*", default=["pid", "smc"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=100.0)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(TREE), "worktree", "add", "--detach", "-q", str(base),
                        args.base], check=True)
        try:
            ratios: dict[tuple[int, str], dict[str, list[float]]] = {}
            for rep in range(args.repeats):
                for n in args.egos:
                    for ctrl in args.controllers:
                        cfg = {"egos": n, "controller": ctrl, "recording": False,
                               "duration": args.duration}
                        order = [TREE, base] if rep % 2 else [base, TREE]
                        res = {str(t): _child(t, cfg) for t in order}
                        now, then = res[str(TREE)], res[str(base)]
                        r = ratios.setdefault((n, ctrl), {"loop": [], "own": [], "total": []})
                        r["loop"].append(now["loop_s"] / then["loop_s"])
                        r["own"].append((now["loop_s"] - now["sumo_s"])
                                        / (then["loop_s"] - then["sumo_s"]))
                        r["total"].append(now["total_s"] / then["total_s"])
                        print(f"rep {rep} N={n} {ctrl}: loop {now['loop_s']:.3f} s vs "
                              f"{then['loop_s']:.3f} s", file=sys.stderr)
        finally:
            subprocess.run(["git", "-C", str(TREE), "worktree", "remove", "--force", str(base)],
                           check=False)
    print(f"this tree / {args.base}, {args.repeats} runs each, {args.duration:g} s simulated "
          "(median, min-max; < 1 is faster)")
    print(f"{'N':>5} {'controller':>10} {'loop':>22} {'own (loop - SUMO)':>22} "
          f"{'run_to_dir':>22}")
    for (n, ctrl), r in ratios.items():
        cells = []
        for key in ("loop", "own", "total"):
            xs = r[key]
            cells.append(f"{statistics.median(xs):.3f} ({min(xs):.3f}-{max(xs):.3f})")
        print(f"{n:>5} {ctrl:>10} {cells[0]:>22} {cells[1]:>22} {cells[2]:>22}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

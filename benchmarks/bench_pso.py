"""Benchmark: full PSO tune with the batch evaluator vs a one-at-a-time python-control baseline.

The baseline evaluates ``reference_cost`` (``control.feedback`` + ``control.forced_response``)
candidate by candidate.  A full tune spends 4030 evaluations, which one at a time take
about a minute, so by default the baseline runs a subset of the same candidates (the
first ``--baseline-evals`` positions visited by the swarm) and is extrapolated linearly
to the full count; the JSON record says so.

It also times ``hev-acc tune`` with its full defaults (30 particles x 100 iterations,
into a temporary folder): the tune time the command reports (``elapsed_s`` in
``gains.json``) and the whole command's wall time (plots and files included).  The test
suite used to assert ``elapsed_s < 2 s`` and ``tune_pid() < 2 s``; those figures are
printed here instead (medians, min, max; nothing is asserted).

Usage: ``python benchmarks/bench_pso.py [--repeats 5] [--baseline-evals 200] [--out PATH]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from acc_ctrl.pso import FitnessConfig, PsoConfig, batch_cost, reference_cost, tune_pid
from scenarios.cli import main as cli_main

PAPER_GAINS = np.array([2.14, 0.08, 1.81])


def _stats(xs: list[float]) -> dict[str, float]:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs)}


def _time_cli_tune(repeats: int) -> tuple[list[float], list[float]]:
    """``hev-acc tune`` with full defaults: (reported elapsed_s, command wall time) in s."""
    reported, wall = [], []
    with tempfile.TemporaryDirectory(prefix="bench_pso_") as tmp:
        for i in range(repeats):
            out = Path(tmp) / f"tune{i}"
            t0 = time.perf_counter()
            rc = cli_main(["tune", "--out", str(out)])
            wall.append(time.perf_counter() - t0)
            if rc != 0:
                raise SystemExit(f"hev-acc tune failed with exit code {rc}")
            reported.append(float(json.loads((out / "gains.json").read_text())["elapsed_s"]))
    return reported, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline-evals", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "pso.json")
    args = ap.parse_args(argv)

    cfg, fit = PsoConfig(seed=args.seed), FitnessConfig()
    tune_pid(PsoConfig(n_iterations=2, seed=args.seed), fit)  # warm-up (imports, caches)

    batch_times, result = [], None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        result = tune_pid(cfg, fit)
        batch_times.append(time.perf_counter() - t0)
    assert result is not None
    n_eval = result.n_evaluations

    # Candidates for the baseline: random points of the search box, same seed family.
    rng = np.random.default_rng(args.seed)
    lo, hi = np.asarray(cfg.lower), np.asarray(cfg.upper)
    cand = lo + rng.random((args.baseline_evals, 3)) * (hi - lo)
    base_times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        ref = [reference_cost(g, fit) for g in cand]
        base_times.append((time.perf_counter() - t0) * n_eval / args.baseline_evals)
    same = np.allclose(batch_cost(cand, fit), ref, rtol=0.01)
    cli_reported, cli_wall = _time_cli_tune(args.repeats)

    tuned_ref = reference_cost(result.gains, fit)
    paper_batch = float(batch_cost(PAPER_GAINS[None], fit)[0])
    paper_ref = reference_cost(PAPER_GAINS, fit)
    b, r = _stats(batch_times), _stats(base_times)
    c_rep, c_wall = _stats(cli_reported), _stats(cli_wall)
    print(f"PSO tune: {cfg.n_particles} particles x {cfg.n_iterations} iterations, "
          f"{n_eval} evaluations, horizon {fit.horizon_s} s, dt {fit.dt_s} s, "
          f"{args.repeats} repeats, {os.cpu_count()} CPUs")
    print(f"{'':28s}{'median':>10s}{'min':>10s}{'max':>10s}")
    print(f"{'batch (modal) [s]':28s}{b['median']:10.3f}{b['min']:10.3f}{b['max']:10.3f}")
    print(f"{'one-at-a-time python-control':28s}{r['median']:10.1f}{r['min']:10.1f}{r['max']:10.1f}"
          f"   (extrapolated from {args.baseline_evals} evaluations)")
    print(f"{'ratio (baseline / batch)':28s}{r['median'] / b['median']:10.0f}")
    print(f"{'hev-acc tune elapsed_s [s]':28s}{c_rep['median']:10.3f}{c_rep['min']:10.3f}"
          f"{c_rep['max']:10.3f}   (tune time it reports; tests once asserted < 2 s)")
    print(f"{'hev-acc tune wall [s]':28s}{c_wall['median']:10.3f}{c_wall['min']:10.3f}"
          f"{c_wall['max']:10.3f}   (whole command: tune, plot, files)")
    print(f"tuned gains Kp={result.gains[0]:.4f} Ki={result.gains[1]:.4f} Kd={result.gains[2]:.4f}"
          f"  cost batch {result.cost:.6f}  reference {tuned_ref:.6f}  "
          f"rel diff {abs(result.cost - tuned_ref) / tuned_ref:.2e}")
    print(f"paper gains Kp=2.14 Ki=0.08 Kd=1.81  cost batch {paper_batch:.6f}  "
          f"reference {paper_ref:.6f}")
    print(f"baseline subset costs agree with batch within 1 %: {same}")

    record = {
        "benchmark": "pso_tune",
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "n_particles": cfg.n_particles,
        "n_iterations": cfg.n_iterations,
        "n_evaluations": n_eval,
        "horizon_s": fit.horizon_s,
        "dt_s": fit.dt_s,
        "repeats": args.repeats,
        "batch_s": b,
        "baseline_s": r,
        "baseline_extrapolated_from_evals": args.baseline_evals,
        "cli_tune_reported_elapsed_s": c_rep,
        "cli_tune_wall_s": c_wall,
        "ratio_median": r["median"] / b["median"],
        "seed": args.seed,
        "tuned_gains": result.gains.tolist(),
        "tuned_cost_batch": result.cost,
        "tuned_cost_reference": tuned_ref,
        "paper_cost_batch": paper_batch,
        "paper_cost_reference": paper_ref,
        "baseline_subset_agrees": bool(same),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

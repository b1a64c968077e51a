"""Cost of writing a run to Rerun: one send_columns per series vs one rr.log per step.

Run: ``python benchmarks/bench_recording.py [--steps N] [--series M] [--repeats R]``.
Writes ``benchmarks/results/bench_recording.json`` (git-ignored).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import uuid
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np
import rerun as rr


def _columns(path: Path, t_s: np.ndarray, data: np.ndarray) -> None:
    rec = rr.RecordingStream("bench", recording_id=uuid.uuid4())
    rec.save(path)
    for j in range(data.shape[1]):
        rec.send_columns(f"vehicles/ego/v{j}/speed",
                         indexes=[rr.TimeColumn("sim_time", duration=t_s)],
                         columns=rr.Scalars.columns(scalars=data[:, j]))
    rec.flush()
    rec.disconnect()


def _per_step(path: Path, t_s: np.ndarray, data: np.ndarray) -> None:
    rec = rr.RecordingStream("bench", recording_id=uuid.uuid4())
    rec.save(path)
    for i, t in enumerate(t_s):
        rec.set_time("sim_time", duration=float(t))
        for j in range(data.shape[1]):
            rec.log(f"vehicles/ego/v{j}/speed", rr.Scalars(data[i, j]))
    rec.flush()
    rec.disconnect()


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--series", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path,
                    default=Path(__file__).resolve().parent / "results" / "bench_recording.json")
    args = ap.parse_args(argv)

    t_s = np.arange(args.steps) * 0.1
    data = np.random.default_rng(0).normal(20.0, 1.0, (args.steps, args.series))
    timings: dict[str, list[float]] = {"send_columns": [], "per_step_log": []}
    with TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for name, fn in (("send_columns", _columns), ("per_step_log", _per_step)):
                t0 = time.perf_counter()
                fn(Path(tmp) / f"{name}_{r}.rrd", t_s, data)
                timings[name].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in timings.items()}
    result = {
        "steps": args.steps, "series": args.series, "repeats": args.repeats,
        "rows": args.steps * args.series,
        "median_s": med, "all_s": timings,
        "ratio_per_step_over_columns": med["per_step_log"] / med["send_columns"],
        "rerun_sdk": rr.__version__,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"{args.steps} steps x {args.series} series, median of {args.repeats}: "
          f"send_columns {med['send_columns'] * 1e3:.1f} ms, "
          f"per-step rr.log {med['per_step_log'] * 1e3:.1f} ms, "
          f"ratio {result['ratio_per_step_over_columns']:.0f}x -> {args.out}")
    return result


if __name__ == "__main__":
    main()

"""Cost of writing a run to Rerun.

Two measurements:

* ``python benchmarks/bench_recording.py [--steps N] [--series M] [--repeats R]``: one
  ``send_columns`` per series against one ``rr.log`` per step (the micro-benchmark);
  writes ``benchmarks/results/bench_recording.json``.
* ``python benchmarks/bench_recording.py --egos 1 100 500 [--samples 4000]``: the
  recording of a run as ``hev-acc run`` writes it (``scenarios.outputs.writer.
  _write_recording``) from a synthetic run of that many SMC egos (the ``platoon_sine``
  scenario's settings, positions on the bundled road, every signal finite, 50
  background cars sampled every 1 s); each configuration in a fresh process: wall time,
  CPU time of the process (all threads: Rerun writes the file in its own), file size
  and the peak resident memory the writing adds.  Writes
  ``benchmarks/results/bench_recording_run.json``.

Results are git-ignored.
"""

from __future__ import annotations

import argparse
import inspect
import json
import statistics
import subprocess
import sys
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


HERE = Path(__file__).resolve().parent
N_BACKGROUND = 50
BACKGROUND_EVERY_S = 1.0


def synthetic_run(n_egos: int, n_samples: int, dt_s: float = 0.1):  # -> RunData
    """A run's arrays as the co-simulation hands them to the writer (no SUMO)."""
    if str(HERE.parent) not in sys.path:
        sys.path.insert(0, str(HERE.parent))
    from analysis.signals import signal_names
    from scenarios.config.catalog import load
    from scenarios.cosim.recorder import BACKGROUND_COLUMNS, RunData
    from sumo_nets.road import bundled_road

    sc = load("platoon_sine", {"ego.count": n_egos, "ego.controller": "smc",
                               "simulation.duration_s": (n_samples - 1) * dt_s})
    road = bundled_road()
    t = np.arange(n_samples) * dt_s
    n = n_egos + 1
    j = np.arange(n)
    phase = 2 * np.pi * 0.08 * t[:, None] - 0.3 * j[None, :]
    speed = 25.0 + np.sin(phase)
    dist = (9000.0 - 30.0 * j[None, :] + 25.0 * t[:, None]) % road.length_m
    x, y, z = road.xyz_at(dist)
    sig = {name: np.cos(phase + k) for k, name in enumerate(signal_names())}
    sig.update(x_m=x, y_m=y, z_m=z, pos_m=road.dist_to_sumo_pos_m(dist), speed_mps=speed,
               gap_m=25.0 + np.cos(phase), desired_gap_m=np.full_like(speed, 26.0),
               soc=np.full_like(speed, 0.6))
    sig["gap_m"][:, 0] = np.inf  # the lead has no leader in range
    every = int(round(BACKGROUND_EVERY_S / dt_s))
    rows = np.arange(0, n_samples, every)
    k = np.arange(N_BACKGROUND)
    bd = (500.0 + 180.0 * k[None, :] + 28.0 * t[rows, None]) % road.length_m
    bx, by, bz = road.xyz_at(bd)
    bg = {c: None for c in BACKGROUND_COLUMNS}
    bg.update(step=np.repeat(rows, N_BACKGROUND), time_s=np.repeat(t[rows], N_BACKGROUND),
              vehicle=np.tile(np.array([f"bg{i}" for i in k], dtype=object), rows.size),
              x_m=bx.ravel(), y_m=by.ravel(), z_m=bz.ravel(),
              speed_mps=np.full(bd.size, 28.0), lane=np.tile(1 + k % 2, rows.size),
              pos_m=road.dist_to_sumo_pos_m(bd).ravel())
    return RunData(
        scenario=sc, time_s=t, steps=np.arange(n_samples),
        vehicle_ids=["lead", *[f"ego{i}" for i in range(n_egos)]], signals=sig,
        background={c: np.asarray(v) for c, v in bg.items()}, collisions=[],
        n_steps_done=n_samples, complete=True, error=None, wall_time_s=0.0, sumo_time_s=0.0,
        road_xyz=road.points_xyz_m(),
    )


def _rss_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def one_run_recording(n_egos: int, n_samples: int) -> dict:
    """Write one synthetic run's recording (this process): time, size, added peak RSS."""
    from scenarios.outputs import writer

    run = synthetic_run(n_egos, n_samples)
    kwargs = {}
    params = inspect.signature(writer._write_recording).parameters
    if "string_stability" in params:  # computed before the recording, as the run does
        kwargs["string_stability"] = writer._string_stability(run)
    import rerun  # noqa: F401 - the one-off import is not the recording's cost

    with TemporaryDirectory() as tmp:
        path = Path(tmp) / "recording.rrd"
        base = _rss_kib("VmRSS")
        Path("/proc/self/clear_refs").write_text("5")  # reset the peak (VmHWM) to now
        t0, c0 = time.perf_counter(), time.process_time()
        writer._write_recording(run, path, **kwargs)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        peak = _rss_kib("VmHWM")
        size = path.stat().st_size
    return {"egos": n_egos, "samples": n_samples, "wall_s": wall, "cpu_s": cpu,
            "size_mib": size / 2**20,
            "added_peak_rss_mib": max(peak - base, 0) / 1024}


def run_recordings(egos: list[int], n_samples: int, repeats: int, out: Path) -> dict:
    """Each configuration in a fresh process, interleaved and repeated."""
    rows: dict[int, list[dict]] = {n: [] for n in egos}
    for _ in range(repeats):
        for n in egos:
            proc = subprocess.run(
                [sys.executable, __file__, "--one", str(n), "--samples", str(n_samples)],
                capture_output=True, text=True, check=True)
            rows[n].append(json.loads(proc.stdout.strip().splitlines()[-1]))
    summary = []
    for n, rs in rows.items():
        wall = sorted(r["wall_s"] for r in rs)
        summary.append({
            "egos": n, "samples": n_samples, "repeats": repeats,
            "wall_s_median": statistics.median(wall), "wall_s_min": wall[0],
            "wall_s_max": wall[-1], "cpu_s_median": statistics.median(r["cpu_s"] for r in rs),
            "size_mib": rs[0]["size_mib"],
            "added_peak_rss_mib_median": statistics.median(r["added_peak_rss_mib"] for r in rs),
        })
        s = summary[-1]
        print(f"{n:>4} egos x {n_samples} samples: {s['wall_s_median']:.3f} s "
              f"({s['wall_s_min']:.3f}-{s['wall_s_max']:.3f}), CPU {s['cpu_s_median']:.3f} s, "
              f"{s['size_mib']:.1f} MiB, "
              f"+{s['added_peak_rss_mib_median']:.0f} MiB peak RSS")
    result = {"runs": summary, "rerun_sdk": rr.__version__}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    return result


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--series", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--egos", type=int, nargs="+", help="recordings of runs of N egos")
    ap.add_argument("--samples", type=int, default=4000, help="samples of those runs")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)  # one run, this process
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.one is not None:
        r = one_run_recording(args.one, args.samples)
        print(json.dumps(r))
        return r
    if args.egos:
        return run_recordings(args.egos, args.samples, args.repeats,
                              args.out or HERE / "results" / "bench_recording_run.json")
    args.out = args.out or HERE / "results" / "bench_recording.json"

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

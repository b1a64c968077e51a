"""Spread of the string-gain estimates of a run, against the analysis (not a timing).

The verdict of `analysis.string_stability.string_verdict` calls a gain ``marginal``
when ``|gain - 1|`` is within the estimator's spread (`analysis.string_stability.
gain_spread`, from `SPREAD_TABLE`).  This script measures that spread: 5-ego PID and
SMC strings (time gaps 1.0-3.0 s) behind the bundled ``platoon_sine`` lead (25 m/s, the
sine at 0.08 Hz, or the multisine of ``platoon_multisine``) on the bundled hilly road,
300 s each, SUMO seeds 0 and 1.  Each run is cut at several record lengths (a run
cut at T is the run of duration T: the co-simulation is causal and deterministic) and
every pair's gain, estimated exactly as a run's metrics do (`run_verdict`), is
compared with the analytic ``|Gamma(j w)|`` of the scenario (sampled form).

Per record length: the fitted window in s and the largest and the 95th percentile of
``|measured - analytic|`` over every pair, controller, time gap, seed (and
component), each divided by the verdict's amplitude scale of the spread at that pair
and component (``max(1, table amplitude / predecessor's amplitude)``: what the table's
entry is multiplied by); ``raw max`` is the largest undivided.  Also the sine's
amplitude (0.5, 1, 2 m/s) at 150 s: the road's grade is a disturbance of fixed size,
so its share of a gain falls with the amplitude.

Per sensor (``ego.sensor.kind``, ``--sensor ideal radar``; ``tracker``: the radar with
``estimator = "tracker"``, its spread read from the radar's entries): the analytic gain is that
of the run's sensor (`analytic_gamma`: the radar's cycle and latency are in Gamma), so
what the radar adds to the spread is its noise (range rate 0.12 m/s, seeded by the
scenario: the seeds now differ).  ``--gaps``, ``--seeds`` and ``--no-amplitudes``
shorten the grid; ``--jobs`` runs that many SUMO runs at once.

    python benchmarks/string_gain_spread.py [--quick] [--sensor ideal radar] [--jobs 2]

Writes ``benchmarks/results/string_gain_spread.json`` (or ``--out``) and prints a table.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scenarios import run  # noqa: E402
from scenarios.experiments.string_model import analytic_gamma, run_verdict  # noqa: E402

GAPS_S = (1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0)
ENDS_S = (90.0, 120.0, 150.0, 200.0, 300.0)
N_EGOS = 5


def _one(base: str, ctrl: str, h: float, seed: int, amplitude: float | None,
         sensor: str, ends_s: tuple[float, ...] = ENDS_S) -> list[dict]:
    ov = {"simulation.duration_s": max(ends_s), "ego.count": N_EGOS, "background.count": 4,
          "background.vehicles_per_hour": 60.0, "ego.controller": ctrl, "ego.time_gap_s": h,
          "simulation.seed": seed, "ego.sensor.kind": sensor}
    if sensor == "tracker":  # the radar with its object tracker (``estimator``)
        ov["ego.sensor.kind"], ov["ego.sensor.estimator"] = "radar", "tracker"
    if amplitude is not None:
        ov["lead.profile.amplitude_mps"] = amplitude
    res = run(base, overrides=ov)
    order = ["lead"] + [f"ego{i}" for i in range(N_EGOS)]
    ts = res.timeseries
    wide = ts[ts["vehicle"].isin(order)].pivot_table(
        index="time_s", columns="vehicle", values="speed_mps")[order].sort_index()
    t, v = wide.index.to_numpy(float), wide.to_numpy(float)
    model = analytic_gamma(res.scenario)
    assert model is not None
    rows = []
    for end in ends_s:
        n = int(np.searchsorted(t, end + 1e-9))
        ss = run_verdict(res.scenario, t[:n], v[:n], None, order)
        measured = np.array(ss["pair_gains"], dtype=float)  # (pairs, components)
        analytic = np.array(ss["analytic"]["gain_at_excitation"])
        # each error against the verdict's own scale of the spread at that pair and
        # component (`pair_spreads / spread_base`: the amplitude scaling): the table's
        # entry is the largest error so normalised
        scale = np.array(ss["pair_spreads"], dtype=float) / ss["spread_base"]
        err = (measured - analytic[None, :]).ravel()
        raw = err.copy()
        err = err / scale.ravel()
        l2 = np.array([p["l2_gain"] for p in ss["pairs"]], dtype=float)
        rows.append({"base": base, "sensor": sensor, "controller": ctrl, "time_gap_s": h,
                     "seed": seed,
                     "amplitude_mps": amplitude, "end_s": end,
                     "window_s": ss["window_s"][1] - ss["window_s"][0],
                     "errors": err.tolist(), "raw_errors": raw.tolist(),
                     "l2_errors": (l2 - analytic.max()).tolist() if analytic.size == 1 else []})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="seed 0 only, three time gaps")
    ap.add_argument("--sensor", nargs="+", default=["ideal", "radar"],
                    choices=["ideal", "radar", "tracker"],
                    help="ego.sensor.kind values (tracker: the radar with its object tracker)")
    ap.add_argument("--gaps", nargs="+", type=float, default=None, help="time gaps, s")
    ap.add_argument("--seeds", nargs="+", type=int, default=None, help="SUMO seeds")
    ap.add_argument("--no-amplitudes", action="store_true",
                    help="leave out the 0.5 and 2 m/s sines")
    ap.add_argument("--ends", nargs="+", type=float, default=None,
                    help="record lengths, s (the runs last the longest)")
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (processes)")
    ap.add_argument("--out", type=Path, default=None, help="JSON file to write")
    args = ap.parse_args(argv)
    gaps = tuple(args.gaps) if args.gaps else (1.0, 1.5, 2.0) if args.quick else GAPS_S
    seeds = tuple(args.seeds) if args.seeds else (0,) if args.quick else (0, 1)
    amps_sine = (None,) if args.no_amplitudes else (None, 0.5, 2.0)
    ends = tuple(args.ends) if args.ends else ENDS_S
    jobs = []
    for sensor in args.sensor:
        for base, amps in (("platoon_sine", amps_sine), ("platoon_multisine", (None,))):
            for amp in amps:
                for ctrl in ("pid", "smc"):
                    for h in gaps:
                        for seed in seeds if amp is None else seeds[:1]:
                            jobs.append((base, ctrl, h, seed, amp, sensor, ends))
    rows: list[dict] = []
    if args.jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(args.jobs) as ex:
            for part in ex.map(_one, *zip(*jobs, strict=True)):
                rows.extend(part)
    else:
        for job in jobs:
            rows.extend(_one(*job))
    table = []
    for sensor, base, ctrl, amp, end in itertools.product(
            args.sensor, ("platoon_sine", "platoon_multisine"), ("pid", "smc"),
            (None, 0.5, 2.0), ends):
        sel = [r for r in rows if r["base"] == base and r["end_s"] == end
               and r["amplitude_mps"] == amp and r["controller"] == ctrl
               and r["sensor"] == sensor]
        if not sel:
            continue
        e = np.abs(np.concatenate([r["errors"] for r in sel]))
        l2 = np.abs(np.concatenate([r["l2_errors"] for r in sel])) if sel[0][
            "l2_errors"] else np.array([np.nan])
        same_seed = len({r["seed"] for r in sel}) > 1 and all(
            np.allclose(a["errors"], b["errors"]) for a in sel for b in sel
            if a["seed"] != b["seed"] and (a["controller"], a["time_gap_s"])
            == (b["controller"], b["time_gap_s"]))
        table.append({"base": base, "sensor": sensor, "controller": ctrl,
                      "amplitude_mps": amp, "end_s": end,
                      "window_s": sel[0]["window_s"], "n": int(e.size),
                      "max_abs_error": float(e.max()),
                      "raw_max_abs_error": float(np.nanmax(np.abs(np.concatenate(
                          [r["raw_errors"] for r in sel])))),
                      "p95_abs_error": float(np.percentile(e, 95)),
                      "mean_error": float(np.mean(np.concatenate(
                          [r["errors"] for r in sel]))),
                      "l2_max_abs_error": float(np.nanmax(l2)),
                      "seeds_identical": bool(same_seed)})
    out = args.out or ROOT / "benchmarks" / "results" / "string_gain_spread.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"table": table, "rows": rows}, indent=1))
    print(f"{'lead':<18}{'sensor':>7}{'ctrl':>5}{'A m/s':>6}{'end s':>7}{'window s':>9}"
          f"{'n':>5}{'max|e|':>8}"
          f"{'p95|e|':>8}{'mean e':>8}{'L2 max|e|':>10}  seeds identical")
    for r in table:
        amp = "1" if r["amplitude_mps"] is None else f"{r['amplitude_mps']:g}"
        print(f"{r['base']:<18}{r['sensor']:>7}{r['controller']:>5}{amp:>6}{r['end_s']:>7.0f}{r['window_s']:>9.1f}{r['n']:>5}"
              f"{r['max_abs_error']:>8.4f}{r['p95_abs_error']:>8.4f}{r['mean_error']:>+8.4f}"
              f"{r['l2_max_abs_error']:>10.4f}{r['raw_max_abs_error']:>8.4f}"
              f"  {r['seeds_identical']}")
    print(f"written: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

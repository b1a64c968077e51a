"""Calibrated replays of the OpenACC platoons: in sample and out of sample (not a timing).

Calibrates every follower of run 8 of 4 July 2019 (``hev-acc calibrate``: PSO on the
spacing RMSE behind the measured leader) for each model, then replays in string mode
with the calibration (``hev-acc replay --calibration``, each car's parameters by its
type id):

* run 8 itself (in sample: the errors a calibrated string carries down the platoon);
* the run of 5 July 2019 (out of sample: the same five cars in the order 1, 5, 3, 2,
  4 the next day).

Prints per follower the spacing and speed RMSEs and the largest disturbance's overall
amplification, simulated against measured, and whether the targets of the validation
hold (spacing RMSE <= 3 m for every follower, overall amplification within 10 %).

    python benchmarks/replay_calibrated.py [--models pid smc sumo-acc idm]
        [--particles 20] [--iterations 30] [--out FILE]

Needs the full files in ``../shared/data/openacc/``; writes
``benchmarks/results/replay_calibrated.json`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "openacc"
RUN8 = SHARED / "ASta_040719_platoon8.csv"
JULY5 = SHARED / "ASta_050719_platoon1_raw.csv"
#: The validation's targets (issue 14): every follower's spacing RMSE, m, and the
#: overall amplification's relative error.
MAX_SPACING_RMSE_M = 3.0
MAX_AMPLIFICATION_ERROR = 0.10


def _row(rep: dict, label: str) -> dict:
    d = rep["disturbance"]
    meas, sim = d["measured"]["overall"], d["simulated"]["overall"]
    rmse = [f["rmse_spacing_m"] for f in rep["followers"]]
    return {
        "replay": label, "complete": rep["complete"], "collisions": rep["collisions"],
        "types": [f["type_id"] for f in rep["followers"]],
        "rmse_spacing_m": rmse, "rmse_speed_mps": [f["rmse_speed_mps"] for f in rep["followers"]],
        "window_s": [d["start_s"], d["end_s"]], "drop_mps": d["drop_mps"],
        "amplification_measured": meas, "amplification_simulated": sim,
        "amplification_error": sim / meas - 1.0,
        "per_link_measured": d["measured"]["per_link"],
        "per_link_simulated": d["simulated"]["per_link"],
        "spacing_target_met": max(rmse) <= MAX_SPACING_RMSE_M,
        "amplification_target_met": abs(sim / meas - 1.0) <= MAX_AMPLIFICATION_ERROR,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["pid", "smc", "sumo-acc", "idm"])
    ap.add_argument("--particles", type=int, default=20)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" /
                    "replay_calibrated.json")
    ap.add_argument("--keep", type=Path, default=None,
                    help="keep each model's calibration and replays in KEEP/MODEL/ "
                         "(a new directory) instead of a temporary one")
    args = ap.parse_args()
    if not (RUN8.is_file() and JULY5.is_file()):
        raise SystemExit(f"needs {RUN8} and {JULY5}")
    from scenarios.replay.calibrate import calibrate
    from scenarios.replay.run import replay

    results = []
    for model in args.models:
        with contextlib.ExitStack() as stack:
            if args.keep is None:
                tmp = stack.enter_context(tempfile.TemporaryDirectory())
            else:
                tmp = args.keep / model
                tmp.mkdir(parents=True)
            t0 = time.perf_counter()
            cal = calibrate(RUN8, model, Path(tmp) / "cal", particles=args.particles,
                            iterations=args.iterations)
            t_cal = time.perf_counter() - t0
            cal_file = Path(tmp) / "cal" / "calibration.json"
            rows = [_row(replay(RUN8, Path(tmp) / "in", calibration=cal_file,
                                recording=False), "run 8, string (in sample)"),
                    _row(replay(JULY5, Path(tmp) / "out", calibration=cal_file,
                                recording=False), "5 July, string (out of sample)")]
        results.append({"model": model, "calibration_s": t_cal,
                        "followers": [{k: f[k] for k in ("vehicle", "type_id", "params",
                                                         "rmse_spacing_m",
                                                         "rmse_spacing_numpy_m",
                                                         "string_stability")}
                                      for f in cal["followers"]],
                        "replays": rows})
        print(f"{model}: calibrated in {t_cal:.0f} s")
        for f in cal["followers"]:
            ss = f["string_stability"] or {}
            print(f"  type {f['type_id']}: link RMSE {f['rmse_spacing_m']:.2f} m (numpy "
                  f"{f['rmse_spacing_numpy_m']:.2f}); peak |Gamma| "
                  f"{ss.get('peak_gain') or float('nan'):.3f} at "
                  f"{ss.get('freq_hz') or float('nan'):.3f} Hz; "
                  + ", ".join(f"{k} {v:.3f}" for k, v in f["params"].items()))
        for r in rows:
            print(f"  {r['replay']}: types {r['types']}, spacing RMSE "
                  + " / ".join(f"{x:.2f}" for x in r["rmse_spacing_m"])
                  + f" m; amplification {r['amplification_simulated']:.3f} vs measured "
                  f"{r['amplification_measured']:.3f} ({100 * r['amplification_error']:+.1f} %)"
                  f"; targets: spacing {r['spacing_target_met']}, amplification "
                  f"{r['amplification_target_met']}; collisions {r['collisions']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()

"""ISO 15622 compliance of every bundled scenario, behind each sensor.

Runs each bundled scenario as bundled (figures and recording off, which change no
number) behind the default radar and behind the ideal sensor, two at a time in
separate processes (libsumo is one simulation per process), and prints one markdown
table per sensor of the worst ego's realised motion: the ``iso15622`` block of
``metrics.json`` (maxima against the limits, the smallest steady time gap, the
steady control-reversal rate, the clauses failed), the smallest gap and the
collisions.  ``--before FILE`` prints each cell as ``before -> **now**`` from the JSON
of an earlier run of this script (e.g. from another checkout).

    python benchmarks/iso_compliance.py [--out results/iso_compliance.json]
                                        [--before OLD.json] [--set KEY=JSON ...]
"""

from __future__ import annotations

import argparse
import json
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
SENSORS = ("radar", "ideal")
COLUMNS = (("max accel m/s^2", "max_accel_mps2"), ("max decel / limit", "max_decel_ratio"),
           ("max 1 s jerk / limit", "max_jerk_ratio"), ("min gap m", "min_gap_m"),
           ("min steady time gap s", "min_steady_time_gap_s"),
           ("control reversals /s (steady)", "control_reversals_per_s_steady"))


def one(job: tuple[str, str, dict]) -> dict:
    name, sensor, extra = job
    from scenarios import run

    res = run(name, overrides={"ego.sensor.kind": sensor, "output.plots": False, **extra},
              recording=False)
    m = res.metrics
    o = m["overall"]
    iso = o["iso15622"]
    row = {"scenario": name, "sensor": sensor, "complete": m["complete"],
           "collisions": o["collisions"], "min_gap_m": o.get("min_gap_m"),
           "compliant": iso.get("compliant"),
           "failed": [k for k, v in iso["pass"].items() if v is False]}
    row.update({key: iso.get(key) for _, key in COLUMNS if key != "min_gap_m"})
    return row


def _cell(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.2f}"


def _iso(r: dict) -> str:
    return "yes" if r["compliant"] else "no (" + ", ".join(r["failed"]) + ")"


def table(rows: list[dict], sensor: str, before: dict | None) -> str:
    head = ["scenario", *(c for c, _ in COLUMNS), "collisions", "ISO 15622"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r["sensor"] != sensor:
            continue
        b = (before or {}).get((r["scenario"], sensor))
        now = [_cell(r[k]) for _, k in COLUMNS] + [str(r["collisions"]), _iso(r)]
        if b is not None:
            old = [_cell(b[k]) for _, k in COLUMNS] + [str(b["collisions"]), _iso(b)]
            cells = [f"{o} -> **{n}**" for o, n in zip(old, now, strict=True)]
        else:
            cells = now
        lines.append(f"| `{r['scenario']}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    from scenarios.config.schema import bundled_scenario_path

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE / "results" / "iso_compliance.json")
    ap.add_argument("--before", type=Path)
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=JSON")
    args = ap.parse_args()
    extra = {k: json.loads(v) for k, v in (a.split("=", 1) for a in args.set)}
    names = sorted(p.stem for p in bundled_scenario_path("highway").parent.glob("*.toml"))
    jobs = [(n, s, extra) for s in SENSORS for n in names]
    with ProcessPoolExecutor(2) as ex:
        rows = list(ex.map(one, jobs))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    before = None
    if args.before:
        before = {(r["scenario"], r["sensor"]): r
                  for r in json.loads(args.before.read_text(encoding="utf-8"))}
    for sensor in SENSORS:
        print(f"\n{sensor}\n\n{table(rows, sensor, before)}")


if __name__ == "__main__":
    main()

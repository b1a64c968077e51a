"""Fingerprints of what every bundled scenario computes: a guard for refactoring.

For each bundled scenario (``scenarios/*.toml``) at its own seed this runs the whole
``run`` path (co-simulation, tidy table, metrics) into a temporary directory and
hashes

* every column of ``timeseries.parquet`` (its values as float64 rounded to
  `SIGNIFICANT` digits, NaN made canonical, booleans as 0/1; text columns as their
  strings), and
* every top-level entry of ``metrics.json`` except the wall-clock timings (numbers
  rounded the same way).

Rounding to 12 significant digits makes the record blind to the last bits of a float
(a time grid written as ``0.3`` instead of ``0.30000000000000004``), not to anything a
model change would do.

    python benchmarks/behaviour_hashes.py --write    # record benchmarks/behaviour_hashes.json
    python benchmarks/behaviour_hashes.py            # recompute and compare (exit 1 on a change)
    python benchmarks/behaviour_hashes.py cut_in     # only some scenarios

A per-column and per-entry record (not one hash per file) says *what* changed.
Columns or entries added later are reported but are not a difference; where a later
change renames a column or adds units to its name, `RENAMED` maps the recorded
name to the new one.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
RECORD = HERE / "behaviour_hashes.json"

#: metrics.json entries that are not results: wall-clock times, and the provenance
#: (versions, platform, the command line that made the file).
TIMINGS = ("wall_time_s", "sumo_time_s", "loop_time_s", "recording_time_s", "timings_s",
           "provenance")

#: Significant digits kept of every number before hashing.
SIGNIFICANT = 12

#: Recorded column name -> its name in today's timeseries.parquet.
RENAMED: dict[str, str] = {"s1": "s1_mps", "s2": "s2_n"}  # units in the names


def _column_hash(values: Any) -> str:
    import pandas as pd

    s = pd.Series(values)
    h = hashlib.sha256()
    if pd.api.types.is_numeric_dtype(s) or pd.api.types.is_bool_dtype(s):
        arr = s.astype("float64").to_numpy(dtype=np.float64, na_value=np.nan)
        text = np.char.mod(f"%.{SIGNIFICANT - 1}e", arr)  # NaN and inf as text: canonical
        h.update("\x1f".join(text.tolist()).encode())
    else:
        h.update("\x1f".join("" if v is None or v is pd.NA else str(v)
                             for v in s.astype(object).tolist()).encode())
    return h.hexdigest()[:20]


def _rounded(value: Any) -> Any:
    if isinstance(value, float):
        return float(f"{value:.{SIGNIFICANT - 1}e}")
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    return value


def _json_hash(value: Any) -> str:
    text = json.dumps(_rounded(value), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def fingerprint(name: str) -> dict[str, Any]:
    """The fingerprint of one bundled scenario (its full duration, its seed)."""
    import pandas as pd

    from scenarios.config.schema import bundled_scenario_path, load_scenario
    from scenarios.outputs.writer import run_to_dir

    sc = load_scenario(bundled_scenario_path(name))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        run_to_dir(sc, out, progress=False, recording=False)
        df = pd.read_parquet(out / "timeseries.parquet")
        metrics = json.loads((out / "metrics.json").read_text())
    return {
        "rows": len(df),
        "timeseries": {c: _column_hash(df[c]) for c in df.columns},
        "metrics": {k: _json_hash(v) for k, v in metrics.items() if k not in TIMINGS},
    }


def bundled_names() -> list[str]:
    root = HERE.parent / "scenarios"
    return sorted(p.stem for p in root.glob("*.toml"))


def compare(name: str, old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """Differences of ``new`` against the recorded ``old`` (empty: identical)."""
    diffs = []
    if old["rows"] != new["rows"]:
        diffs.append(f"{name}: rows {old['rows']} -> {new['rows']}")
    for col, h in old["timeseries"].items():
        now = new["timeseries"].get(RENAMED.get(col, col))
        if now is None:
            diffs.append(f"{name}: column {col} missing")
        elif now != h:
            diffs.append(f"{name}: column {col} changed")
    for key, h in old["metrics"].items():
        if key in TIMINGS:
            continue
        now = new["metrics"].get(key)
        if now is None:
            diffs.append(f"{name}: metrics.{key} missing")
        elif now != h:
            diffs.append(f"{name}: metrics.{key} changed")
    return diffs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="bundled scenarios (default: all)")
    ap.add_argument("--write", action="store_true", help="record instead of comparing")
    args = ap.parse_args(argv)
    names = args.names or bundled_names()
    record = json.loads(RECORD.read_text()) if RECORD.is_file() else {}
    diffs: list[str] = []
    for name in names:
        fp = fingerprint(name)
        if args.write:
            record[name] = fp
            print(f"{name}: {fp['rows']} rows recorded")
            continue
        if name not in record:
            diffs.append(f"{name}: not recorded")
            continue
        d = compare(name, record[name], fp)
        added = sorted(set(fp["timeseries"]) - {RENAMED.get(c, c) for c in record[name]
                                                ["timeseries"]})
        extra = f" (new columns: {', '.join(added)})" if added else ""
        print(f"{name}: {'identical' if not d else f'{len(d)} differences'}{extra}")
        diffs += d
    if args.write:
        RECORD.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        return 0
    for line in diffs:
        print(line)
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())

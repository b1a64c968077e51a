"""Cost per step against N: SUMO's ACC (sumo-acc) and each controller, from cosim.json.

    python benchmarks/plot_cost.py    # writes benchmarks/results/cost_per_step.png
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> int:
    rec = json.loads((RESULTS / "cosim.json").read_text())
    rows = [r for r in rec["rows"] if r.get("api") == "libsumo" and "per_step_us" in r]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for ctrl, style in (("sumo-acc", "k-o"), ("pid", "C0-s"), ("smc", "C1-^")):
        rs = sorted((r for r in rows if r["controller"] == ctrl), key=lambda r: r["egos"])
        if not rs:
            continue
        n = [r["egos"] for r in rs]
        steps = rec.get("steps", 1001)
        y = [r["per_step_us"] / 1000.0 for r in rs]
        lo = [r["loop_s_min"] / steps * 1e3 for r in rs]
        hi = [r["loop_s_max"] / steps * 1e3 for r in rs]
        label = "SUMO's ACC drives (sumo-acc)" if ctrl == "sumo-acc" else f"{ctrl} (our plant)"
        ax.plot(n, y, style, label=label)
        ax.fill_between(n, lo, hi, color=style[:2] if ctrl != "sumo-acc" else "k", alpha=0.15)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("egos N (+50 background vehicles)")
    ax.set_ylabel("loop wall time per step (ms)")
    ax.set_title(f"Co-simulation cost per step, median (band: min-max)\n{rec['date']}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out = RESULTS / "cost_per_step.png"
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

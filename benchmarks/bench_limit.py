"""The whole ``hev-acc run`` beside bare SUMO running the same traffic, side by side.

The limit a user can compare against is SUMO alone: for each number of egos N this
benchmark first writes a ``--controller sumo-acc`` run (SUMO's own ACC drives the egos)
and then, interleaved and repeated in one invocation, times three processes:

* **bare SUMO**: ``sumo -c run.sumocfg`` of that run directory (the same network,
  routes, step length, seed and options; SUMO's ACC drives the egos, no Python);
* ``hev-acc run --controller sumo-acc`` (the same traffic driven from our loop);
* ``hev-acc run --controller pid`` (our HEV plant and PID drive the egos).

Both ``hev-acc`` runs write their default outputs (table, metrics, recording, figures).
Per process: the wall time, the peak RSS of the child (``os.wait4``), and for the
``hev-acc`` runs the stages of ``metrics.json``'s ``timings_s``; "start-up and imports"
is the process's wall time minus the run's own ``run_s`` (the interpreter, the imports of
the command line, the exit), and "other" the part of ``run_s`` outside the named stages,
so that the stages add up to the process.  Ratios are taken repeat by repeat, then their median;
the loop ratio is the ``pid`` loop's wall time over bare SUMO's whole process.  These
machines change speed between processes (by up to 40 % from one run to the next), so
the table also gives the ``pid`` loop over the SUMO steps inside it: one process at one
moment, immune to that (bare SUMO's whole process is its steps and ~0.06 s of start).

Scenario: the bundled ``highway`` (the paper's speed profile for the lead, 30
background cars) with N PID egos, 400 s at 0.1 s, on the bundled road's elevation laid
straight and mirrored end to end: 30 km, and 60 km from N = 500 on (SUMO's ACC needs a
little more room per ego at insertion than the plant; 1000 egos span 40 km).

    python benchmarks/bench_limit.py [--egos 1 10 100 500 1000] [--repeats 3]
                                     [--baseline OTHER/.venv/bin/hev-acc]

``--baseline`` adds a fourth process, another installation's ``hev-acc run --controller
pid`` (e.g. the main branch's checkout), timed in the same rotation: a before/after
comparison from one invocation.  A run's output stage (``outputs_s``) may use output
workers (`scenarios.outputs.worker`), whose parts overlap; the table gives the stage
and its parts.

Writes ``benchmarks/results/limit.json`` and ``limit.png`` (stages per N against bare
SUMO).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_cosim import write_long_road  # noqa: E402

DURATION_S = 400.0
#: Stages of ``timings_s`` that follow each other in the run's process, in order (name
#: in the table: keys); "outputs" is the whole output stage, from the run's finish to the
#: last file (``outputs_s``).
STAGES = {
    "network and routes": ("setup_s",),
    "libsumo import": ("sumo_import_s",),
    "SUMO start and insertion": ("sumo_start_s", "insertion_s"),
    "loop": ("loop_s",),
    "finish (powertrain, 3-D)": ("finish_s",),
    "outputs": ("outputs_s",),
}
#: Parts of the output stage, in the run's process or in its output workers (which
#: work beside each other: these overlap and do not add up to "outputs").  Older runs
#: (no workers) timed the table as ``tidy_s``.
OUTPUT_PARTS = {
    "string stability": ("string_stability_s",),
    "send to workers": ("worker_send_s",),
    "metrics": ("metrics_s", "tidy_s"),
    "wait for workers": ("worker_wait_s",),
    "parquet (worker)": ("parquet_s",),
    "recording (worker)": ("recording_s",),
    "figures (worker)": ("figures_s",),
}


def hev_acc() -> str:
    return str(Path(sys.executable).with_name("hev-acc"))


#: ``hev-acc`` of another installation to time beside this one (``--baseline``).
BASELINE: list[str] = []


def sumo_binary() -> str:
    import sumo

    return str(Path(sumo.SUMO_HOME) / "bin" / "sumo")


#: CPU time (user + system, s) of the last `timed` process and of the processes it
#: waited for (its output workers).
LAST_CPU_S: list[float] = [0.0]


def timed(cmd: list[str], cwd: Path | None = None) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MiB) of one child process; raise if it fails.

    Its CPU time (with its reaped children's) is left in `LAST_CPU_S`."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    LAST_CPU_S[0] = usage.ru_utime + usage.ru_stime
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: exit {proc.returncode}: {err[-1500:]}")
    return wall, usage.ru_maxrss / 1024.0


def bench_scenario(work: Path) -> Path:
    """The bundled ``highway`` with the unlimited ACC law (``[ego.iso15622] enabled =
    false``).  At the scenario's 1.5 s the PID string is string unstable behind the
    radar (boundary 1.67 s): down a string of 100 the unlimited law brakes at up to
    7.5 m/s^2, which the envelope does not allow, so with it on the tail collides (64
    collision steps; none at 2.0 s), and a run with collisions is not one to time."""
    from scenarios.config.schema import bundled_scenario_path

    path = work / "highway_unlimited.toml"
    if not path.exists():
        text = bundled_scenario_path("highway").read_text(encoding="utf-8")
        path.write_text(text + "\n[ego.iso15622]\nenabled = false\n", encoding="utf-8")
    return path


def run_args(n: int, road: Path, controller: str, out: Path,
             exe: str | None = None) -> list[str]:
    scenario = str(bench_scenario(road.parent))
    return [exe or hev_acc(), "run", scenario, "--vehicles", str(n), "--duration", str(DURATION_S),
            "--road", str(road), "--controller", controller, "--out", str(out),
            "--no-progress", "-q"]


def one_n(n: int, repeats: int, work: Path) -> dict:
    road = work / f"road_{n}.csv"
    write_long_road(road, 60_000.0 if n >= 500 else 30_000.0)
    prep = work / f"prep_{n}"
    timed(run_args(n, road, "sumo-acc", prep) + ["--no-recording"])
    bare_cmd = [sumo_binary(), "-c", "run.sumocfg", "--no-step-log", "true",
                "--no-warnings", "true"]
    rows: list[dict] = []
    for r in range(repeats):
        kinds = ["bare", "sumo-acc", "pid"] + (["pid-baseline"] if BASELINE else [])
        kinds = kinds[r % len(kinds):] + kinds[:r % len(kinds)]  # rotate the order
        rec: dict = {"repeat": r}
        for kind in kinds:
            if kind == "bare":
                wall, rss = timed(bare_cmd, cwd=prep)
                rec["bare"] = {"wall_s": wall, "peak_rss_mib": rss, "cpu_s": LAST_CPU_S[0]}
                continue
            out = work / f"run_{n}_{kind}_{r}"
            controller = "pid" if kind == "pid-baseline" else kind
            wall, rss = timed(run_args(n, road, controller, out,
                                       BASELINE[0] if kind == "pid-baseline" else None))
            m = json.loads((out / "metrics.json").read_text())
            if not m["complete"] or m["overall"]["collisions"]:
                raise RuntimeError(f"{kind} N={n}: complete={m['complete']}, "
                                   f"collisions={m['overall']['collisions']}: {m['error']}")
            t = m["timings_s"]
            rec[kind] = {"wall_s": wall, "peak_rss_mib": rss, "cpu_s": LAST_CPU_S[0],
                         "timings_s": t,
                         "startup_and_imports_s": wall - t["run_s"]}
        rows.append(rec)
    return {"egos": n, "road_m": 60_000.0 if n >= 500 else 30_000.0, "repeats": rows}


def median(xs: list[float]) -> float:
    return float(statistics.median(xs))


def summarise(res: dict) -> dict:
    reps = res["repeats"]
    s = {"egos": res["egos"]}
    s["bare_s"] = median([r["bare"]["wall_s"] for r in reps])
    for kind in ("sumo-acc", "pid"):
        s[f"{kind}_s"] = median([r[kind]["wall_s"] for r in reps])
        s[f"{kind}_loop_s"] = median([r[kind]["timings_s"]["loop_s"] for r in reps])
        s[f"{kind}_rss_mib"] = median([r[kind]["peak_rss_mib"] for r in reps])
    s["bare_rss_mib"] = median([r["bare"]["peak_rss_mib"] for r in reps])
    for kind in ("bare", "sumo-acc", "pid", "pid-baseline"):
        if kind in reps[0] and "cpu_s" in reps[0][kind]:
            s[f"{kind}_cpu_s"] = median([r[kind]["cpu_s"] for r in reps])
    s["pid_over_bare"] = median([r["pid"]["wall_s"] / r["bare"]["wall_s"] for r in reps])
    s["pid_loop_over_bare"] = median([r["pid"]["timings_s"]["loop_s"] / r["bare"]["wall_s"]
                                      for r in reps])
    s["pid_over_sumo_acc"] = median([r["pid"]["wall_s"] / r["sumo-acc"]["wall_s"]
                                     for r in reps])
    # The loop over the SUMO steps inside it: one process at one moment, so immune to
    # the machine's speed changing between the processes (bare SUMO's whole process is
    # its steps and ~0.06 s of start).
    s["pid_loop_over_own_sumo"] = median([r["pid"]["timings_s"]["loop_s"]
                                          / r["pid"]["timings_s"]["sumo_step_s"] for r in reps])
    s["sumo_acc_over_bare"] = median([r["sumo-acc"]["wall_s"] / r["bare"]["wall_s"]
                                      for r in reps])
    for kind in ("pid",) + (("pid-baseline",) if "pid-baseline" in reps[0] else ()):
        key = kind.replace("-", "_")
        s[f"{key}_stages_s"], s[f"{key}_output_parts_s"] = stages_of([r[kind] for r in reps])
        s[f"{key}_output_stage_s"] = s[f"{key}_stages_s"]["outputs"]
        s[f"{key}_sumo_step_s"] = median([r[kind]["timings_s"]["sumo_step_s"] for r in reps])
    if "pid-baseline" in reps[0]:
        s["pid-baseline_s"] = median([r["pid-baseline"]["wall_s"] for r in reps])
        s["pid-baseline_rss_mib"] = median([r["pid-baseline"]["peak_rss_mib"] for r in reps])
        s["pid_baseline_over_bare"] = median([r["pid-baseline"]["wall_s"] / r["bare"]["wall_s"]
                                              for r in reps])
        s["pid_over_pid_baseline"] = median([r["pid"]["wall_s"] / r["pid-baseline"]["wall_s"]
                                             for r in reps])
    return s


def _outputs_s(t: dict) -> float:
    """The output stage of a run: ``outputs_s``, or (runs before it was timed) the sum
    of the output stages, which then followed each other."""
    if "outputs_s" in t:
        return t["outputs_s"]
    return sum(t.get(k, 0.0) for k in ("string_stability_s", "recording_s", "tidy_s",
                                       "metrics_s", "parquet_s", "figures_s"))


def stages_of(runs: list[dict]) -> tuple[dict, dict]:
    """Medians over ``runs`` of the sequential stages (they add up to the process) and
    of the parts of the output stage."""
    def seq(t: dict) -> dict:
        d = {name: (_outputs_s(t) if name == "outputs" else sum(t.get(k, 0.0) for k in keys))
             for name, keys in STAGES.items()}
        d["other"] = t["run_s"] - sum(d.values())  # SUMO's close, files, lazy imports
        return d

    per = [{"start-up and imports": r["startup_and_imports_s"], **seq(r["timings_s"])}
           for r in runs]
    stages = {name: median([p[name] for p in per]) for name in per[0]}
    parts = {name: median([sum(r["timings_s"].get(k, 0.0) for k in keys) for r in runs])
             for name, keys in OUTPUT_PARTS.items()}
    return stages, parts


def table(summaries: list[dict]) -> str:
    base = "pid-baseline_s" in summaries[0]
    lines = [
        "| N egos | bare SUMO | hev-acc sumo-acc | hev-acc pid | pid / bare | pid loop / bare "
        "| pid loop / its SUMO steps | pid / sumo-acc | outputs per 100 egos | peak RSS pid "
        "| CPU bare / pid |"
        + (" baseline pid | baseline / bare | pid / baseline | CPU baseline |" if base else ""),
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
        + ("---:|---:|---:|---:|" if base else ""),
    ]
    for s in summaries:
        per100 = s["pid_output_stage_s"] * 100.0 / max(s["egos"], 1)
        lines.append(
            f"| {s['egos']} | {s['bare_s']:.2f} s | {s['sumo-acc_s']:.2f} s | {s['pid_s']:.2f} s "
            f"| {s['pid_over_bare']:.2f} | {s['pid_loop_over_bare']:.2f} "
            f"| {s.get('pid_loop_over_own_sumo', float('nan')):.2f} "
            f"| {s['pid_over_sumo_acc']:.2f} | {per100:.2f} s | {s['pid_rss_mib']:.0f} MiB "
            f"| {s.get('bare_cpu_s', 0.0):.2f} / {s.get('pid_cpu_s', 0.0):.2f} s |"
            + (f" {s['pid-baseline_s']:.2f} s | {s['pid_baseline_over_bare']:.2f} "
               f"| {s['pid_over_pid_baseline']:.2f} | {s.get('pid-baseline_cpu_s', 0.0):.2f} s |"
               if base else ""))
    for key, what in (("pid", "pid"), ("pid_baseline", "baseline pid")):
        if f"{key}_stages_s" not in summaries[0]:
            continue
        st, parts = summaries[0][f"{key}_stages_s"], summaries[0][f"{key}_output_parts_s"]
        lines += ["", f"Stages of the {what} run (s; they add up to the process):", "",
                  "| N egos | " + " | ".join(st) + " | of the loop: SUMO's steps |",
                  "|---:|" + "---:|" * (len(st) + 1)]
        for s in summaries:
            lines.append(f"| {s['egos']} | " + " | ".join(
                f"{v:.2f}" for v in s[f"{key}_stages_s"].values())
                + f" | {s[f'{key}_sumo_step_s']:.2f} |")
        lines += ["", f"Parts of the {what} run's output stage (s; the workers' parts "
                  "overlap each other and the run's own):", "",
                  "| N egos | " + " | ".join(parts) + " |", "|---:|" + "---:|" * len(parts)]
        for s in summaries:
            lines.append(f"| {s['egos']} | " + " | ".join(
                f"{v:.2f}" for v in s[f"{key}_output_parts_s"].values()) + " |")
    return "\n".join(lines)


def plot(summaries: list[dict], path: Path) -> None:
    """Each N's stages in units of bare SUMO's whole process (linear: segments compare).

    A bar is as high as the whole run's median ratio to bare SUMO taken repeat by repeat
    (the number above it); its segments split it as the stages' medians split the run."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 4.8), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    x = list(range(len(summaries)))
    bottom = [0.0] * len(summaries)
    # each N's stages, scaled so that they add up to its repeat-by-repeat ratio
    scale = [s["pid_over_bare"] / sum(s["pid_stages_s"].values()) for s in summaries]
    for name in summaries[0]["pid_stages_s"]:
        vals = [s["pid_stages_s"][name] * k for s, k in zip(summaries, scale, strict=True)]
        ax.bar(x, vals, width=0.6, bottom=bottom, label=name)
        bottom = [b + v for b, v in zip(bottom, vals, strict=True)]
    for i, s in enumerate(summaries):
        ax.annotate(f"{s['pid_over_bare']:.2f}x ({s['bare_s']:.1f} s bare)", (i, bottom[i]),
                    ha="center", va="bottom", fontsize="small")
    ax.axhline(1.0, color="k", lw=1.2, label="bare SUMO, whole process")
    ax.axhline(2.0, color="k", lw=1.0, ls="--", label="target, whole run (2x)")
    ax.set_xticks(x, [str(s["egos"]) for s in summaries])
    ax.set_xlabel("PID egos (400 s at 0.1 s, 30 background cars)")
    ax.set_ylabel("wall time / bare SUMO's (1)")
    ax.set_title("hev-acc run --controller pid, stage by stage, against bare SUMO of the "
                 "same traffic")
    ax.legend(fontsize="small", ncols=2, loc="upper right")
    fig.savefig(path)


def replot(path: Path) -> None:
    """Table and plot again from a written ``limit.json``."""
    rec = json.loads(path.read_text())
    summaries = [summarise(res) for res in rec["runs"]]  # from the runs: newer columns too
    plot(summaries, path.with_suffix(".png"))
    print(table(summaries))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--egos", type=int, nargs="+", default=[1, 10, 100, 500, 1000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--replot", action="store_true",
                    help="table and plot from benchmarks/results/limit.json, no runs")
    ap.add_argument("--baseline", metavar="HEV_ACC",
                    help="also time this hev-acc executable (another checkout's) with pid, "
                    "interleaved with the others: before/after in one invocation")
    args = ap.parse_args()
    if args.baseline:
        BASELINE.append(args.baseline)
    if args.replot:
        replot(HERE / "results" / "limit.json")
        return
    results, summaries = [], []
    with tempfile.TemporaryDirectory(prefix="hev-acc-bench-") as tmp:
        for n in args.egos:
            res = one_n(n, args.repeats, Path(tmp))
            results.append(res)
            summaries.append(summarise(res))
            print(f"N={n}: done", file=sys.stderr)
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    (out / "limit.json").write_text(json.dumps(
        {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "duration_s": DURATION_S,
         "summaries": summaries, "runs": results}, indent=2))
    plot(summaries, out / "limit.png")
    print(table(summaries))
    print(f"\nwrote {out / 'limit.json'} and {out / 'limit.png'}")


if __name__ == "__main__":
    main()

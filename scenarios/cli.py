"""The ``hev-acc`` command line.

Sub-commands: ``run`` (a scenario in SUMO), ``paper`` (the paper's experiments, no
SUMO), ``tune`` (PSO tuning of the PID), ``net`` (road CSV to a SUMO network),
``view`` (open a run's recording in Rerun), ``string-stability`` and ``sweep``.

Bad input ends with one line ``hev-acc: error: field: value: reason`` on stderr and
exit status 2, never a traceback.  A SUMO failure or an incomplete run exits 1.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from acc_ctrl.errors import ConfigError

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1


def _add_scenario_overrides(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", choices=["pid", "smc", "sumo-acc", "sumo-cacc", "idm", "krauss"])
    p.add_argument("--vehicles", type=int, metavar="N", help="egos in the string behind the lead")
    p.add_argument("--time-gap", type=float, metavar="S", help="ACC time gap, s")
    p.add_argument("--road", type=Path, metavar="CSV", help="road file (Table 1 or metres layout)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time, s")
    p.add_argument("--seed", type=int, metavar="N")
    p.add_argument("--cooperative", action="store_true",
                   help="V2V feed-forward of the predecessor's acceleration")
    p.add_argument("--frequency", type=float, metavar="HZ",
                   help="lead sinusoid frequency (sine profiles)")


def _add_overwrite(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true",
                   help="replace a previous output of this command in --out (never a "
                        "directory holding files hev-acc did not write)")


def scenario_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The dotted scenario fields that command-line flags set."""
    o: dict[str, Any] = {}
    if getattr(args, "controller", None):
        o["ego.controller"] = args.controller
    if getattr(args, "vehicles", None) is not None:
        o["ego.count"] = args.vehicles
    if getattr(args, "time_gap", None) is not None:
        o["ego.time_gap_s"] = args.time_gap
    if getattr(args, "road", None) is not None:
        o["road.csv"] = str(Path(args.road).resolve())
    if getattr(args, "duration", None) is not None:
        o["simulation.duration_s"] = args.duration
    if getattr(args, "seed", None) is not None:
        o["simulation.seed"] = args.seed
    if getattr(args, "cooperative", False):
        o["ego.cooperative"] = True
    if getattr(args, "frequency", None) is not None:
        o["lead.profile.frequency_hz"] = args.frequency
    return o


def load_with_overrides(path: Path | None, args: argparse.Namespace) -> Any:
    """Load a scenario file (default: the bundled ``highway``) and apply the flags."""
    from scenarios.config.schema import apply_overrides, bundled_scenario_path, load_scenario

    sc = load_scenario(path if path is not None else bundled_scenario_path("highway"))
    return apply_overrides(sc, scenario_overrides(args))


def _cmd_run(args: argparse.Namespace) -> int:
    from scenarios.outputs.writer import run_to_dir

    sc = load_with_overrides(args.scenario, args)
    metrics = run_to_dir(
        sc, args.out, gui=args.gui, use_traci=args.traci, progress=not args.no_progress,
        recording=False if args.no_recording else None, overwrite=args.overwrite,
        protect=[args.scenario] if args.scenario is not None else [],
    )
    print(summary_table(metrics))
    print(f"outputs: {args.out}")
    if not metrics.get("complete", False):
        print(f"hev-acc: run incomplete: {metrics.get('error')}", file=sys.stderr)
        return EXIT_FAILED
    return 0


def summary_table(metrics: dict[str, Any]) -> str:
    """A short fixed-width table of the per-ego metrics (the first 10 egos and overall)."""
    cols = [
        ("min_gap_m", "min gap m", "{:.1f}"),
        ("min_time_to_collision_s", "min TTC s", "{:.1f}"),
        ("rms_gap_error_m", "rms gap err m", "{:.2f}"),
        ("rms_speed_error_mps", "rms v err m/s", "{:.2f}"),
        ("overshoot_pct", "overshoot %", "{:.1f}"),
        ("max_abs_jerk_mps3", "max |jerk|", "{:.1f}"),
        ("collisions", "collisions", "{:d}"),
        ("fuel_l_per_100km", "L/100km", "{:.2f}"),
    ]
    head = f"{'vehicle':<10}" + "".join(f"{c[1]:>15}" for c in cols)
    lines = [f"{metrics.get('scenario')} / {metrics.get('controller')}: "
             f"{metrics.get('simulated_s', 0):.1f} s simulated in "
             f"{metrics.get('wall_time_s', 0):.1f} s",
             head, "-" * len(head)]

    def fmt(v: Any, f: str) -> str:
        if v is None:
            return f"{'-':>15}"
        if isinstance(v, str):
            return f"{v:>15}"
        try:
            return f"{f.format(v):>15}"
        except (ValueError, TypeError):
            return f"{v!s:>15}"

    per = metrics.get("per_ego", {})
    for vid in list(per)[:10]:
        lines.append(f"{vid:<10}" + "".join(fmt(per[vid].get(k), f) for k, _, f in cols))
    if len(per) > 10:
        lines.append(f"... {len(per) - 10} more egos")
    ov = dict(metrics.get("overall", {}))
    ov.setdefault("fuel_l_per_100km", ov.get("mean_fuel_l_per_100km"))
    lines.append(f"{'overall':<10}" + "".join(fmt(ov.get(k), f) for k, _, f in cols))
    ss = metrics.get("string_stability")
    if isinstance(ss, dict) and "string_stable" in ss:
        lines.append(
            f"string stability: l2 gain max {fmt(ss.get('l2_gain_max'), '{:.3f}').strip()}, "
            f"linf gain max {fmt(ss.get('linf_gain_max'), '{:.3f}').strip()}, "
            f"stable={ss.get('string_stable')}"
        )
    return "\n".join(lines)


def _cmd_net(args: argparse.Namespace) -> int:
    from scenarios.cosim.roads import write_network_file

    out = write_network_file(args.csv, args.out, lanes=args.lanes,
                             speed_limit_mps=args.speed_limit, overwrite=args.overwrite)
    print(f"network: {out}")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from analysis.recording import view_main

    viewer = view_main(args.dir)
    print(f"Rerun viewer started (pid {viewer.pid}) on {args.dir / 'recording.rrd'}")
    return int(viewer.wait())


def _cmd_paper(args: argparse.Namespace) -> int:
    from scenarios.experiments.paper import run_paper

    result = run_paper(args.out, seed=args.seed, quick=args.quick, overwrite=args.overwrite)
    print(result["table_markdown"])
    print(f"outputs: {args.out}")
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    from scenarios.experiments.paper import run_tune

    res = run_tune(args.out, seed=args.seed, particles=args.particles, iterations=args.iterations,
                   overwrite=args.overwrite)
    print(f"Kp={res['kp']:.4f} Ki={res['ki']:.4f} Kd={res['kd']:.4f} cost={res['cost']:.4f} "
          f"({res['elapsed_s']:.2f} s)")
    print(f"outputs: {args.out}")
    return 0


def _cmd_string_stability(args: argparse.Namespace) -> int:
    from scenarios.experiments.string_study import string_stability_main

    return int(string_stability_main(args))


def _cmd_sweep(args: argparse.Namespace) -> int:
    from scenarios.experiments.sweep import sweep_main

    return int(sweep_main(args))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hev-acc", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="run a scenario in SUMO (default: the bundled highway)")
    p.add_argument("scenario", nargs="?", type=Path,
                   help="scenario TOML (default: scenarios/highway.toml)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    _add_overwrite(p)
    _add_scenario_overrides(p)
    p.add_argument("--gui", action="store_true", help="run in sumo-gui over traci")
    p.add_argument("--traci", action="store_true", help="use traci (socket) instead of libsumo")
    p.add_argument("--no-recording", action="store_true", help="skip the Rerun recording")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("paper", help="reproduce the paper's experiments (no SUMO)")
    p.add_argument("--out", type=Path, required=True)
    _add_overwrite(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="fewer PSO iterations (for tests)")
    p.set_defaults(func=_cmd_paper)

    p = sub.add_parser("tune", help="tune the PID with hybrid chaotic PSO (paper settings)")
    p.add_argument("--out", type=Path, required=True)
    _add_overwrite(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--particles", type=int, default=30)
    p.add_argument("--iterations", type=int, default=100)
    p.set_defaults(func=_cmd_tune)

    p = sub.add_parser("net", help="build a SUMO network from a road CSV")
    p.add_argument("csv", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--overwrite", action="store_true",
                   help="replace a network file that hev-acc net wrote before")
    p.add_argument("--lanes", type=int, default=3)
    p.add_argument("--speed-limit", type=float, default=33.33, metavar="MPS")
    p.set_defaults(func=_cmd_net)

    p = sub.add_parser("view", help="open DIR/recording.rrd in the Rerun viewer")
    p.add_argument("dir", type=Path)
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("string-stability", help="string stability: analysis and SUMO runs")
    p.add_argument("scenario", nargs="?", type=Path,
                   help="platoon scenario (default: platoon_sine)")
    p.add_argument("--out", type=Path, required=True)
    _add_overwrite(p)
    _add_scenario_overrides(p)
    p.add_argument("--time-gaps", type=float, nargs="*", metavar="S",
                   help="time gaps to check in SUMO")
    p.add_argument("--no-sumo", action="store_true", help="frequency-domain analysis only")
    p.set_defaults(func=_cmd_string_stability)

    p = sub.add_parser("sweep", help="run a parameter sweep on a Dask cluster")
    p.add_argument("sweep", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask scheduler")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_sweep)
    return ap


class Terminated(BaseException):
    """SIGTERM or SIGHUP arrived: unwinds like KeyboardInterrupt (files cleaned, SUMO closed)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _terminate(signum: int, _frame: Any) -> None:
    raise Terminated(signum)


@contextlib.contextmanager
def _terminate_like_interrupt() -> Iterator[None]:
    """SIGTERM and SIGHUP raise `Terminated` in the main thread while the command runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    wanted = [s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s]
    old = {s: signal.signal(s, _terminate) for s in wanted}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def _os_error_line(exc: OSError) -> str:
    from scenarios.outputs.files import os_reason

    where = exc.filename if exc.filename is not None else None
    reason = os_reason(exc)
    return f"{where}: {reason}" if where is not None else reason


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``hev-acc``; returns the exit status.

    0 success; 1 a run or a tool failed (SUMO, netconvert, a write during the run);
    2 bad input (a scenario, a flag, an output path); 128 + N when signal N (SIGINT,
    SIGTERM, SIGHUP) ended it.  Every failure is one line on stderr.
    """
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        with _terminate_like_interrupt():
            return int(args.func(args))
    except ConfigError as exc:
        from scenarios.config.errors import error_list

        for err in error_list(exc):  # one line per error (a scenario file: every error)
            print(f"hev-acc: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("hev-acc: interrupted (SIGINT)", file=sys.stderr)
        return 128 + signal.SIGINT
    except Terminated as exc:
        print(f"hev-acc: terminated ({signal.Signals(exc.signum).name})", file=sys.stderr)
        return 128 + exc.signum
    except OSError as exc:  # a write failed during the run: disk full, I/O error
        print(f"hev-acc: failed: {_os_error_line(exc)}", file=sys.stderr)
        return EXIT_FAILED
    except Exception as exc:  # SUMO / netconvert / numerical failures: one line
        name = type(exc).__name__
        if name in ("SumoError", "NetBuildError", "NumericalError"):
            print(f"hev-acc: failed: {' '.join(str(exc).split())}", file=sys.stderr)
            return EXIT_FAILED
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

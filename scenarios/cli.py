"""The ``hev-acc`` command line: parses flags, calls the typed functions, prints.

Nothing else imports this module.  Each command turns its flags into arguments of a
typed function (`scenarios.config.load`, `scenarios.outputs.writer.run_scenario`,
`scenarios.experiments.string_study.string_stability_study`,
`scenarios.experiments.sweep.run_sweep`, ...) and prints what it returns.

Bad input (a flag, a scenario or road file, an output path) ends with one line per
error ``hev-acc: error: field: value: reason`` on stderr and exit status 2, never a
traceback.  A SUMO failure or an incomplete run exits 1.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import signal
import sys
import textwrap
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from acc_ctrl.errors import ConfigError

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1
PROG = "hev-acc"

DESCRIPTION = """\
hev-acc: adaptive cruise control of hybrid electric vehicles in Eclipse SUMO traffic.

Runs scenarios in which SUMO drives a lead car and background traffic on a road built
from (x, y, z) data while a HEV plant under a PID or sliding mode controller (or one of
SUMO's own ACC, CACC, IDM, Krauss models) drives a string of ego cars behind it; the
paper's experiments without SUMO; string-stability analysis confirmed in SUMO; and
parameter sweeps on Dask.  Outputs: Parquet tables, JSON metrics, plots, Rerun
recordings."""

EPILOG = """\
examples:
  hev-acc run --out runs/highway             the bundled highway scenario
  hev-acc run cut_in --out runs/cut_in       a bundled scenario by name (hev-acc list)
  hev-acc run my.toml --controller pid --time-gap 1.2 --dry-run
  hev-acc sweep time_gap --out runs/sweep    the bundled time-gap sweep

exit status: 0 success, 1 a run or a tool failed, 2 bad input, 128+N signal N.
environment: HEV_ACC_VERBOSITY (-1..2, set by -q / -v for child processes),
HEV_ACC_CACHE (where built SUMO networks are cached)."""


# ----------------------------------------------------------------------------- parsing
class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the description's paragraphs; adds ``(default: X)`` where there is one."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("%(default)" not in text and "default:" not in text and action.option_strings
                and default is not None and default is not False
                and default is not argparse.SUPPRESS
                and not isinstance(action, argparse._CountAction)):  # noqa: SLF001
            text += " (default: %(default)s)"
        return text


class _TopFormatter(_Formatter):
    """The top-level help: room for the longest command name on its help's line."""

    def __init__(self, prog: str) -> None:
        super().__init__(prog, max_help_position=30)
        self._action_max_length = 22  # argparse leaves the commands' indent out


class _Parser(argparse.ArgumentParser):
    """An `ArgumentParser` whose errors are one line: ``hev-acc: error: ...``, exit 2."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _Formatter)
        kwargs.setdefault("allow_abbrev", False)  # --dur is not --duration: no guessing
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{PROG}: error: {' '.join(message.split())}\n")


def _verbosity_flags(p: argparse.ArgumentParser, default: Any) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("-v", "--verbose", action="count", default=default,
                   help="say more: -v shows SUMO's own warnings")
    g.add_argument("-q", "--quiet", action="store_true", default=default,
                   help="errors only: no progress bar, no summary")


def _add_scenario_overrides(p: argparse.ArgumentParser) -> None:
    from typing import get_args

    from scenarios.config.controllers import CONTROLLERS
    from scenarios.config.schema import SensorKind

    g = p.add_argument_group("scenario overrides (default: the scenario file's values)")
    g.add_argument("--controller", choices=list(CONTROLLERS), metavar="KIND",
                   help="who drives the egos: " + ", ".join(CONTROLLERS) + " (ego.controller)")
    g.add_argument("--vehicles", type=int, metavar="N",
                   help="egos in the string behind the lead (ego.count)")
    g.add_argument("--time-gap", type=float, metavar="S",
                   help="time gap of the spacing policy, s (ego.time_gap_s)")
    g.add_argument("--road", type=Path, metavar="CSV",
                   help="road file, Table 1 or metres layout (road.csv)")
    g.add_argument("--duration", type=float, metavar="S",
                   help="simulated time, s (simulation.duration_s)")
    g.add_argument("--seed", type=int, metavar="N",
                   help="seed of SUMO and of every random draw (simulation.seed)")
    g.add_argument("--sensor", choices=list(get_args(SensorKind)), metavar="KIND",
                   help="what the egos know of their leader: radar (a modelled automotive "
                        "radar: noise, latency, field of view) or ideal (SUMO's true "
                        "values) (ego.sensor.kind)")
    g.add_argument("--cooperative", action="store_true",
                   help="V2V feed-forward of the predecessor's acceleration (ego.cooperative)")
    g.add_argument("--frequency", type=float, metavar="HZ",
                   help="the lead's sine frequency, Hz, sine profiles only "
                        "(lead.profile.frequency_hz)")


def _add_overwrite(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true",
                   help="replace a previous output of this command in --out (never a "
                        "directory holding files hev-acc did not write)")


def _add_dry_run(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--dry-run", action="store_true",
                   help=f"check the input and print the resolved {what} as TOML; "
                        "run nothing, write nothing")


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
    if getattr(args, "sensor", None):
        o["ego.sensor.kind"] = args.sensor
    if getattr(args, "cooperative", False):
        o["ego.cooperative"] = True
    if getattr(args, "frequency", None) is not None:
        o["lead.profile.frequency_hz"] = args.frequency
    return o


def version_text() -> str:
    """``hev-acc X (SUMO Y, Rerun Z, Python W)``, from the installed packages' metadata."""
    from importlib.metadata import PackageNotFoundError, version

    def ver(dist: str) -> str:
        try:
            return version(dist)
        except PackageNotFoundError:
            return "not installed"

    py = ".".join(map(str, sys.version_info[:3]))
    return (f"{PROG} {ver('hev-acc')} (SUMO {ver('eclipse-sumo')}, libsumo {ver('libsumo')}, "
            f"Rerun {ver('rerun-sdk')}, Python {py})")


class _VersionAction(argparse._VersionAction):  # noqa: SLF001 - argparse's own printing
    """``--version`` with `version_text` looked up only when asked for (reading the
    packages' metadata costs every other command ~50 ms)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        self.version = version_text()
        super().__call__(parser, namespace, values, option_string)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``hev-acc`` and its commands."""
    ap = _Parser(prog=PROG, description=DESCRIPTION, epilog=EPILOG,
                 formatter_class=_TopFormatter)
    ap.add_argument("--version", action=_VersionAction,
                    help="print the hev-acc, SUMO and Rerun versions")
    _verbosity_flags(ap, default=None)
    sub = ap.add_subparsers(title="commands", dest="command", metavar="COMMAND",
                            parser_class=_Parser)

    def command(name: str, help_: str, description: str | None = None) -> _Parser:
        text = textwrap.fill(description or help_[0].upper() + help_[1:] + ".", 79)
        p = sub.add_parser(name, help=help_, description=text,
                           formatter_class=_Formatter, allow_abbrev=False)
        _verbosity_flags(p, default=argparse.SUPPRESS)
        return p

    p = command("run", "run a scenario in SUMO and write its outputs",
                "Run a scenario in SUMO (default: the bundled highway) and write its "
                "outputs to --out: timeseries.parquet, metrics.json, scenario.toml (the "
                "values used), recording.rrd, the figures (speed_gap.png, time_space.png, "
                "string_amplification.png for strings), and the run's SUMO files "
                "(routes.rou.xml, network.net.xml, run.sumocfg; SUMO's own outputs with "
                "--sumo-output).")
    p.add_argument("scenario", nargs="?", metavar="SCENARIO",
                   help="scenario file, or the name of a bundled one (hev-acc list) "
                        "(default: highway)")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory (required)")
    _add_overwrite(p)
    _add_dry_run(p, "scenario")
    _add_scenario_overrides(p)
    p.add_argument("--gui", action="store_true",
                   help="run in sumo-gui over traci, its view tracking the first ego, zoomed "
                        "on the string (needs a display: xvfb-run -a gives one)")
    p.add_argument("--gui-delay", type=float, metavar="MS",
                   help="sumo-gui's --delay, ms per simulated s (1000: real time); "
                        "needs --gui")
    p.add_argument("--traci", action="store_true", help="use traci (socket) instead of libsumo")
    p.add_argument("--sumo-output", metavar="LIST",
                   help="SUMO's own outputs to write into --out, comma-separated: "
                        + ", ".join(_sumo_output_names()) + " (fcd.xml, ...; output.sumo)")
    p.add_argument("--no-recording", action="store_true", help="skip the Rerun recording")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_run)

    p = command("replay", "replay a measured OpenACC platoon in SUMO against the data",
                "Replay a measured platoon of the OpenACC database (the processed layout "
                "Time, X1..N, SpeedDoppler1..N, Accel1..N, Spacing2..N or the raw layout "
                "Time, Speed1..N, IVS1..N-1): SUMO's lead drives vehicle 1's measured "
                "speed on a straight flat road, followers 2..N start at their measured "
                "speeds and spacings with their lengths (Labels.csv) under --controller. "
                "Writes validation.json (per follower speed and spacing RMSE, smallest "
                "spacings; the largest disturbance's speed amplification, measured and "
                "simulated), replay_overlay.png and the run's usual outputs in run/ "
                "(link_vK/ with --link).")
    p.add_argument("data", type=Path, metavar="DATA.csv", help="an OpenACC platoon file")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    _add_overwrite(p)
    from scenarios.config.controllers import CONTROLLERS

    p.add_argument("--controller", choices=list(CONTROLLERS), default=None, metavar="KIND",
                   help="the followers' model: " + ", ".join(CONTROLLERS)
                        + " (default: the calibration's, else smc)")
    p.add_argument("--calibration", type=Path, metavar="CAL.json",
                   help="calibrated parameters (hev-acc calibrate): each follower gets "
                        "those of the car of its type id (Labels.csv), else of its position")
    p.add_argument("--link", action="store_true",
                   help="each follower follows its measured leader (one run per follower) "
                        "instead of its simulated predecessor")
    p.add_argument("--labels", type=Path, metavar="CSV",
                   help="the campaign's Labels.csv (default: the one next to DATA.csv; "
                        "without one every car is 4.54 m)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="replay the record's first S s (default: all of it)")
    p.add_argument("--time-gap", type=float, metavar="S",
                   help="the followers' time gap, s (default: the scenario default, 1.5)")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="seed of SUMO and of the radar's noise")
    p.add_argument("--no-recording", action="store_true", help="skip the Rerun recording")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_replay)

    p = command("calibrate", "fit each follower of a measured OpenACC platoon",
                "Fit each follower's parameters (data vehicles 2..N) so that it follows "
                "its measured leader as the measured car did: hybrid chaotic PSO on the "
                "spacing RMSE, the candidates simulated in numpy (all followers at once), "
                "the result checked in SUMO (a link-mode replay in check/). Writes "
                "calibration.json (per follower: parameters, spacing and speed RMSE in "
                "SUMO and in numpy, the analytic string-stability verdict) for "
                "hev-acc replay --calibration.")
    p.add_argument("data", type=Path, metavar="DATA.csv", help="an OpenACC platoon file")
    p.add_argument("--model", choices=list(CONTROLLERS), required=True, metavar="KIND",
                   help="the model to fit: " + ", ".join(CONTROLLERS))
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    _add_overwrite(p)
    p.add_argument("--labels", type=Path, metavar="CSV",
                   help="the campaign's Labels.csv (default: the one next to DATA.csv)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="fit on the record's first S s (default: all of it)")
    p.add_argument("--particles", type=int, default=20, metavar="N",
                   help="particles per follower's swarm")
    p.add_argument("--iterations", type=int, default=30, metavar="N",
                   help="swarm iterations")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="seed of the swarm, of SUMO and of the radar's noise")
    p.add_argument("--no-check", action="store_true",
                   help="skip the check in SUMO (numpy RMSE only)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_calibrate)

    p = command("paper", "reproduce the paper's experiments (no SUMO)",
                "Reproduce the paper's experiments without SUMO (Eq. 18, Figs. 6-9) and "
                "the paper-vs-hev-acc table.")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    _add_overwrite(p)
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the PSO")
    p.add_argument("--quick", action="store_true", help="fewer PSO iterations (for tests)")
    p.set_defaults(func=_cmd_paper)

    p = command("tune", "tune the PID by hybrid chaotic PSO (paper settings)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    _add_overwrite(p)
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the swarm")
    p.add_argument("--particles", type=int, default=30, metavar="N", help="swarm size")
    p.add_argument("--iterations", type=int, default=100, metavar="N", help="PSO iterations")
    p.set_defaults(func=_cmd_tune)

    p = command("net", "build a SUMO network from a road CSV")
    p.add_argument("csv", type=Path, metavar="CSV", help="road file (Table 1 or metres layout)")
    p.add_argument("--out", type=Path, required=True, metavar="NET",
                   help="network file to write (.net.xml)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a network file that hev-acc net wrote before")
    p.add_argument("--lanes", type=int, default=3, metavar="N", help="lanes of the road")
    p.add_argument("--speed-limit", type=float, default=33.33, metavar="MPS",
                   help="speed limit, m/s")
    p.set_defaults(func=_cmd_net)

    p = command("view", "open a run's recording in the Rerun viewer",
                "Open DIR/recording.rrd in the Rerun viewer and wait for it to close; "
                "with --web, serve Rerun's web viewer of it and print its URL, until "
                "Ctrl-C or SIGTERM. Its servers listen on 127.0.0.1 only, unless --bind "
                "says otherwise. Without a display (Linux: no DISPLAY or WAYLAND_DISPLAY), "
                "use --web. -v shows rerun's own log.")
    p.add_argument("dir", type=Path, metavar="DIR", help="output directory of hev-acc run")
    p.add_argument("--web", action="store_true",
                   help="serve the recording in Rerun's web viewer and print the URL to open "
                        "in a browser (the page on port P, the recording on P+1; from "
                        "another machine: ssh -L both ports, or --bind)")
    p.add_argument("--port", type=int, metavar="P",
                   help="with --web: the page's port, the recording's gRPC server on P+1, 0 "
                        "picks free ports (default: 9090); without: the native viewer's "
                        "server port (default: 9876)")
    p.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                   help="IP address the servers listen on; 0.0.0.0 or :: shows the "
                        "recording to every machine that reaches this one")
    p.set_defaults(func=_cmd_view)

    p = command("string-stability", "string stability: analysis and SUMO runs",
                "Is the string stable at a time gap? |Gamma(jw)| of the linearised "
                "follower, the minimum string-stable time gap, and SUMO runs that "
                "confirm it.")
    p.add_argument("scenario", nargs="?", metavar="SCENARIO",
                   help="platoon scenario file or bundled name (default: platoon_sine)")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory (required)")
    _add_overwrite(p)
    _add_dry_run(p, "scenario")
    _add_scenario_overrides(p)
    p.add_argument("--time-gaps", type=float, nargs="+", metavar="S",
                   help="time gaps to study, s (default: the scenario's ego.time_gap_s)")
    p.add_argument("--no-sumo", action="store_true", help="frequency-domain analysis only")
    p.set_defaults(func=_cmd_string_stability)

    p = command("sweep", "run a parameter sweep on a Dask cluster",
                "Run a grid of scenario runs on dask.distributed; a rerun into the same "
                "--out resumes it.")
    p.add_argument("sweep", metavar="SWEEP", help="sweep file, or the name of a bundled one")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory (required)")
    _add_dry_run(p, "sweep and its runs")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="worker processes of the local cluster")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="use a running Dask scheduler (tcp://host:8786) instead")
    p.add_argument("--isolation", choices=["subprocess", "worker"],
                   help="each run in a fresh child process, or in the worker itself "
                        "(default: the sweep file's, else subprocess)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)

    p = command("list", "list the bundled scenarios and sweeps")
    p.set_defaults(func=_cmd_list)

    p = command("schema", "print the JSON Schema of scenario files (for editors)")
    p.set_defaults(func=_cmd_schema)
    return ap


def _subparsers(ap: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in ap._actions:  # noqa: SLF001
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            return dict(action.choices)
    return {}


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _unknown_options(p: argparse.ArgumentParser, tokens: Sequence[str]) -> list[str]:
    """Option-like tokens that ``p`` does not know, with a "did you mean" each."""
    from scenarios.config.errors import did_you_mean

    known = p._option_string_actions  # noqa: SLF001
    out = []
    for t in tokens:
        if t == "--":
            break
        if not t.startswith("-") or t == "-" or _is_number(t):
            continue
        opt = t.split("=", 1)[0] if t.startswith("--") else t[:2]
        if opt in known:
            continue
        longs = {o.lstrip("-"): o for o in known if o.startswith("--")}
        word = opt.lstrip("-")
        starts = [o for o in longs if o.startswith(word)] if len(word) >= 2 else []
        # an unambiguous prefix, else the closest (the dashes are not a likeness)
        close = starts[0] if len(starts) == 1 else did_you_mean(word, longs)
        out.append(opt + (f" (did you mean {longs[close]}?)" if close else ""))
    return out


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """Parse ``argv``; a bad flag is one line on stderr and `SystemExit` 2.

    Unknown options are reported first (with a "did you mean"), before argparse's
    own complaints such as a missing required option.
    """
    from scenarios.config.errors import did_you_mean

    ap = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    subs = _subparsers(ap)
    i = 0
    while i < len(argv) and argv[i].startswith("-") and argv[i] != "--":
        i += 1
    unknown = _unknown_options(ap, argv[:i])
    if i < len(argv):
        name = argv[i]
        if name not in subs:
            close = did_you_mean(name, subs)
            ap.error(f"unknown command {name!r}" + (f" (did you mean {close}?)" if close else "")
                     + "; the commands: " + ", ".join(subs))
        unknown += _unknown_options(subs[name], argv[i + 1:])
    if unknown:
        ap.error(f"unrecognized argument{'s' if len(unknown) > 1 else ''} " + ", ".join(unknown))
    if i == len(argv) and not {"-h", "--help", "--version"} & set(argv):
        ap.error("no command given; the commands: " + ", ".join(subs) + " (hev-acc --help)")
    args = ap.parse_args(argv)
    needs_out = args.command in ("run", "string-stability", "sweep")
    if needs_out and args.out is None and not getattr(args, "dry_run", False):
        subs[args.command].error("the following arguments are required: --out")
    return args


def _verbosity(args: argparse.Namespace) -> int:
    from scenarios.config import settings

    if getattr(args, "quiet", None):
        return settings.QUIET
    return int(getattr(args, "verbose", None) or 0)


# ----------------------------------------------------------------------------- output
def _say(*lines: str) -> None:
    """Print summary lines on stdout, unless ``-q``."""
    from scenarios.config import settings

    if not settings.quiet():
        for line in lines:
            print(line)


def _warn(line: str) -> None:
    print(f"{PROG}: {line}", file=sys.stderr)


def _toml(d: dict[str, Any], header: Sequence[str] = ()) -> str:
    import tomli_w

    body = tomli_w.dumps({k: v for k, v in d.items() if k != "base_dir"})
    return "".join(f"# {h}\n" for h in header) + body


# ----------------------------------------------------------------------------- commands
def _sumo_output_names() -> tuple[str, ...]:
    from typing import get_args

    from scenarios.config.schema import SumoOutput

    return get_args(SumoOutput)


def sumo_outputs(text: str) -> list[str]:
    """``--sumo-output``'s comma-separated list; `ConfigError` naming the flag for an
    unknown or repeated name (with a "did you mean")."""
    from scenarios.config.errors import did_you_mean

    known = _sumo_output_names()
    names = [n.strip() for n in text.split(",")]
    unknown = list(dict.fromkeys(n for n in names if n not in known))
    if unknown:
        shown = []
        for n in unknown:
            close = did_you_mean(n, known) if n else None
            shown.append(repr(n) + (f" (did you mean {close}?)" if close else ""))
        raise ConfigError("--sumo-output", text, f"not a SUMO output: {', '.join(shown)}; "
                          "choose from " + ", ".join(known))
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError("--sumo-output", text, f"{', '.join(twice)} given more than once")
    return names


def _cmd_run(args: argparse.Namespace) -> int:
    from acc_ctrl.errors import check_nonnegative
    from scenarios.config import catalog, settings
    from scenarios.config.resolve import resolved

    if args.gui_delay is not None:
        if not args.gui:
            raise ConfigError("--gui-delay", args.gui_delay, "needs --gui")
        check_nonnegative("--gui-delay", args.gui_delay)
    overrides = scenario_overrides(args)
    if args.sumo_output is not None:
        overrides["output.sumo"] = sumo_outputs(args.sumo_output)
    path = catalog.scenario_path(args.scenario)
    sc = catalog.load(path, overrides)
    if args.dry_run:
        from scenarios.cosim.setup import check_fits_road

        check_fits_road(sc)  # what a run checks before SUMO starts
        print(_toml(resolved(sc).to_dict(),
                    [f"hev-acc run --dry-run: {path}, resolved; nothing was run"]),
              end="")
        return 0
    from scenarios.outputs.writer import run_scenario

    metrics = run_scenario(
        sc, args.out, gui=args.gui, gui_delay_ms=args.gui_delay, use_traci=args.traci,
        progress=settings.show_progress() and not args.no_progress,
        recording=False if args.no_recording else None, overwrite=args.overwrite,
        protect=[path] if args.scenario is not None else [], command_line=args.command_line,
        keep_shared=True,  # only the metrics are kept: no copy of the buffers
    ).metrics
    _say(summary_table(metrics), f"outputs: {args.out}")
    if not metrics.get("complete", False):
        _warn(f"run incomplete: {metrics.get('error')}")
        return EXIT_FAILED
    return 0


def iso15622_line(iso: dict[str, Any], n_egos: int) -> str:
    """One line of ISO 15622 compliance (worst ego) for the summary table."""
    from analysis.iso15622 import REVERSAL_SWING_U  # numpy only

    def f(v: Any, spec: str) -> str:
        return "-" if v is None else spec.format(v)

    failed = [c for c, ok in iso.get("pass", {}).items() if not ok]
    verdict = "compliant" if iso["compliant"] else "NOT compliant (" + ", ".join(failed) + ")"
    return (f"ISO 15622: {verdict}; {iso.get('egos_compliant', 0)}/{n_egos} egos; max accel "
            f"{f(iso.get('max_accel_mps2'), '{:.2f}')} m/s^2, decel "
            f"{f(iso.get('max_decel_ratio'), '{:.2f}')} x limit, 1 s jerk "
            f"{f(iso.get('max_jerk_1s_mps3'), '{:.2f}')} m/s^3 "
            f"({f(iso.get('max_jerk_ratio'), '{:.2f}')} x limit), min steady time gap "
            f"{f(iso.get('min_steady_time_gap_s'), '{:.2f}')} s, control reversals "
            f"{f(iso.get('control_reversals_per_s_steady'), '{:.2f}')} /s (steady; swings > "
            f"{REVERSAL_SWING_U:g}: "
            f"{f(iso.get('control_swing_reversals_per_s_steady'), '{:.2f}')} /s)")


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
        ("iso15622_compliant", "ISO 15622", "{}"),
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

    def with_iso(m: dict[str, Any]) -> dict[str, Any]:
        iso = m.get("iso15622")
        ok = iso.get("compliant") if isinstance(iso, dict) else None
        return {**m, "iso15622_compliant": None if ok is None else ("yes" if ok else "no")}

    per = {vid: with_iso(m) for vid, m in metrics.get("per_ego", {}).items()}
    for vid in list(per)[:10]:
        lines.append(f"{vid:<10}" + "".join(fmt(per[vid].get(k), f) for k, _, f in cols))
    if len(per) > 10:
        lines.append(f"... {len(per) - 10} more egos")
    ov = with_iso(dict(metrics.get("overall", {})))
    ov.setdefault("fuel_l_per_100km", ov.get("mean_fuel_l_per_100km"))
    lines.append(f"{'overall':<10}" + "".join(fmt(ov.get(k), f) for k, _, f in cols))
    iso = ov.get("iso15622")
    if isinstance(iso, dict) and iso.get("compliant") is not None:
        lines.append(iso15622_line(iso, len(per)))
    ss = metrics.get("string_stability")
    if isinstance(ss, dict) and "string_stable" in ss:
        line = (
            f"string stability: l2 gain max {fmt(ss.get('l2_gain_max'), '{:.3f}').strip()}, "
            f"linf gain max {fmt(ss.get('linf_gain_max'), '{:.3f}').strip()}, "
            f"stable={ss.get('string_stable')}"
        )
        if "verdict" in ss:  # the one criterion (analysis.string_stability.string_verdict)
            line += (f"; verdict {ss['verdict']} ({ss.get('method')} gain "
                     f"{fmt(ss.get('gain_max'), '{:.3f}').strip()} +- "
                     f"{fmt(ss.get('spread'), '{:.3f}').strip()}")
            ana = ss.get("analytic") or {}
            if isinstance(ana.get("gain_max"), (int, float)):
                line += f", analytic {ana['gain_max']:.3f}"
            line += ")"
        lines.append(line)
    return "\n".join(lines)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from scenarios.config import settings
    from scenarios.replay.calibrate import calibrate

    cal = calibrate(args.data, args.model, args.out, labels=args.labels,
                    duration_s=args.duration, particles=args.particles,
                    iterations=args.iterations, seed=args.seed, check=not args.no_check,
                    overwrite=args.overwrite,
                    progress=settings.show_progress() and not args.no_progress,
                    command_line=args.command_line)

    def f(v: Any, spec: str) -> str:
        return "-" if v is None else spec.format(v)

    names = list(cal["followers"][0]["params"])
    lines = [f"{'vehicle':>7} {'type':>4} {'rmse_s m':>8} {'numpy m':>8} {'rmse_v':>7} "
             f"{'|G|max':>7} " + " ".join(f"{n:>16}" for n in names)]
    for fl in cal["followers"]:
        ss = fl["string_stability"] or {}
        lines.append(
            f"{fl['vehicle']:>7} {f(fl['type_id'], '{}'):>4} "
            f"{f(fl['rmse_spacing_m'], '{:.2f}'):>8} "
            f"{fl['rmse_spacing_numpy_m']:>8.2f} {f(fl['rmse_speed_mps'], '{:.3f}'):>7} "
            f"{f(ss.get('peak_gain'), '{:.3f}'):>7} "
            + " ".join(f"{fl['params'][n]:>16.3f}" for n in names))
    _say("\n".join(lines), f"outputs: {args.out}")
    check = cal.get("check")
    if check is not None and not check["complete"]:
        _warn("the check in SUMO is incomplete: " + "; ".join(check["errors"]))
        return EXIT_FAILED
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from scenarios.config import settings
    from scenarios.replay.run import replay

    rep = replay(args.data, args.out, controller=args.controller, link=args.link,
                 duration_s=args.duration, labels=args.labels, time_gap_s=args.time_gap,
                 seed=args.seed, calibration=args.calibration, overwrite=args.overwrite,
                 recording=not args.no_recording,
                 progress=settings.show_progress() and not args.no_progress,
                 command_line=args.command_line)
    if not rep["complete"]:
        _warn("replay incomplete: " + "; ".join(rep["errors"]))
        return EXIT_FAILED
    d = rep["disturbance"]
    lines = [f"{'vehicle':>7} {'type':>4} {'rmse_v m/s':>10} {'rmse_s m':>8} "
             f"{'min_s sim':>9} {'min_s meas':>10}"]
    for f in rep["followers"]:
        lines.append(f"{f['vehicle']:>7} {f['type_id'] if f['type_id'] is not None else '-':>4} "
                     f"{f['rmse_speed_mps']:>10.3f} {f['rmse_spacing_m']:>8.2f} "
                     f"{f['min_spacing_simulated_m']:>9.2f} {f['min_spacing_measured_m']:>10.2f}")
    lines.append(f"largest disturbance {d['start_s']:.1f}-{d['end_s']:.1f} s: overall "
                 f"amplification measured {d['measured']['overall']:.3f}, simulated "
                 f"{d['simulated']['overall']:.3f}")
    _say(*lines, f"outputs: {args.out}")
    return 0


def _cmd_net(args: argparse.Namespace) -> int:
    from scenarios.outputs.network import write_network_file

    out = write_network_file(args.csv, args.out, lanes=args.lanes,
                             speed_limit_mps=args.speed_limit, overwrite=args.overwrite)
    _say(f"network: {out}")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    """The viewer until it closes or a signal stops it (then exit 128 + N, rerun stopped)."""
    from analysis.viewer import ViewerError, view_main
    from scenarios.config import settings

    def ready(line: str) -> None:  # the URL is what --web is for: printed even with -q
        if args.web or not settings.quiet():
            print(line, flush=True)

    def log(line: str) -> None:  # -v: rerun's own log
        print(line, file=sys.stderr, flush=True)

    try:
        return view_main(args.dir, web=args.web, port=args.port, bind=args.bind,
                         log=log if settings.verbosity() >= settings.VERBOSE else None,
                         on_ready=ready)
    except ViewerError as exc:
        _warn(f"failed: {exc}")
        return EXIT_FAILED


def _cmd_paper(args: argparse.Namespace) -> int:
    from scenarios.experiments.paper import run_paper

    result = run_paper(args.out, seed=args.seed, quick=args.quick, overwrite=args.overwrite)
    _say(result["table_markdown"], f"outputs: {args.out}")
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    from scenarios.experiments.tune import run_tune

    res = run_tune(args.out, seed=args.seed, particles=args.particles, iterations=args.iterations,
                   overwrite=args.overwrite, figure_worker=args.figure_worker)
    _say(f"Kp={res['kp']:.4f} Ki={res['ki']:.4f} Kd={res['kd']:.4f} cost={res['cost']:.4f} "
         f"({res['elapsed_s']:.2f} s)", f"outputs: {args.out}")
    return 0


def _cmd_string_stability(args: argparse.Namespace) -> int:
    from scenarios.config import catalog
    from scenarios.config.resolve import resolved
    from scenarios.experiments import string_study as ss

    path = catalog.scenario_path(args.scenario, default="platoon_sine")
    sc = catalog.load(path, scenario_overrides(args))
    try:
        gaps = ss.check_time_gaps(args.time_gaps, sc)
    except ConfigError as exc:
        raise ConfigError("--time-gaps", exc.value, exc.reason) from None
    gaps = ss.check_study(sc, gaps, sumo=not args.no_sumo)
    if args.dry_run:
        runs = "SUMO runs at each" if not args.no_sumo else "no SUMO runs"
        print(_toml(resolved(sc).to_dict(), [
            f"hev-acc string-stability --dry-run: {path}, resolved; nothing was run",
            f"time gaps: {', '.join(f'{h:g}' for h in gaps)} s; {runs}"]), end="")
        return 0
    report = ss.string_stability_study(
        sc, args.out, time_gaps_s=gaps, sumo=not args.no_sumo, overwrite=args.overwrite,
        protect=[path] if args.scenario is not None else [])
    _say(ss.format_report(report), f"outputs: {args.out}")
    if not report["complete"]:
        _warn("a SUMO run ended early (see string_stability.json)")
        return EXIT_FAILED
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from scenarios.config import catalog, settings
    from scenarios.experiments import sweep

    path = catalog.sweep_path(args.sweep)
    if args.dry_run:
        return _sweep_dry_run(path)
    df = sweep.run_sweep(path, args.out, workers=args.workers, scheduler=args.scheduler,
                         progress=settings.show_progress() and not args.no_progress,
                         isolation=args.isolation)
    counts = sweep.status_counts(df)
    _say(f"sweep: {len(df)} runs: " + ", ".join(f"{n} {s}" for s, n in counts.items()))
    for _, row in df[df["status"] == "failed"].iterrows():
        lines = str(row["error"]).splitlines() or [""]
        print(f"  failed {row['key']}: {lines[0]}")
        for more in lines[1:]:
            print(f"    {more}")
    _say(f"outputs: {Path(args.out) / 'summary.parquet'}")
    return 0 if counts["complete"] == len(df) else EXIT_FAILED


def _sweep_dry_run(path: Path) -> int:
    from scenarios.experiments import sweep

    spec = sweep.load_sweep(path)
    runs = sweep.expand_runs(spec)
    d = spec.to_dict()
    d["runs"] = [{"key": r.key, "params": r.params, **({"error": r.error} if r.error else {})}
                 for r in runs]
    bad = [r for r in runs if r.error]
    print(_toml(d, [f"hev-acc sweep --dry-run: {path}, resolved; {len(runs)} runs "
                    f"({len(bad)} refused by the scenario schema); nothing was run"]), end="")
    for r in bad:
        _warn(f"warning: run {r.key} would fail: {' / '.join(str(r.error).splitlines())}")
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from scenarios.config import catalog

    for title, entries in (("scenarios (hev-acc run NAME)", catalog.bundled_scenarios()),
                           ("sweeps (hev-acc sweep NAME)", catalog.bundled_sweeps())):
        print(f"bundled {title}:")
        width = max((len(e.name) for e in entries), default=0)
        for e in entries:
            print(f"  {e.name:<{width}}  {e.description}".rstrip())
    return 0


def _cmd_schema(args: argparse.Namespace) -> int:
    import json

    from scenarios.config.jsonschema import scenario_json_schema

    print(json.dumps(scenario_json_schema(), indent=2))
    return 0


# ----------------------------------------------------------------------------- main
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


def _prestarted_worker(argv: Sequence[str]) -> Any:
    """``hev-acc tune``: the output worker of its figure, started before the flags are
    parsed, so that its matplotlib import (the command's longest part, ~0.5 s) begins
    as early as it can; None for other commands, or where no CPU is idle (`scenarios.
    outputs.worker.idle_cpu`).  `main` closes it, whatever happens."""
    if list(argv[:1]) != ["tune"]:
        return None
    from analysis.convergence_plot import PRELOAD
    from scenarios.outputs.worker import OutputWorker, idle_cpu

    return OutputWorker(PRELOAD) if idle_cpu() else None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``hev-acc``; returns the exit status.

    0 success; 1 a run or a tool failed (SUMO, netconvert, a write during the run);
    2 bad input (a scenario, a flag, an output path); 128 + N when signal N (SIGINT,
    SIGTERM, SIGHUP) ended it.  Every failure is one line on stderr (bad input: one
    line per error).
    """
    from scenarios.process_settings import apply as apply_process_settings

    apply_process_settings()
    words = list(sys.argv[1:] if argv is None else argv)
    worker = _prestarted_worker(words)
    try:
        return _main(words, worker)
    finally:
        if worker is not None:
            worker.close()


def _main(words: list[str], worker: Any) -> int:
    from scenarios.config import settings
    from scenarios.config.errors import error_list

    try:
        args = parse_args(words)
    except SystemExit as exc:  # --help, --version, or a bad flag (already printed)
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    args.command_line = shlex.join([PROG, *words])
    args.figure_worker = worker
    try:
        with settings.verbosity_set(_verbosity(args)), _terminate_like_interrupt():
            return int(args.func(args))
    except ConfigError as exc:
        for err in error_list(exc):
            print(f"{PROG}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted (SIGINT)", file=sys.stderr)
        return 128 + signal.SIGINT
    except Terminated as exc:
        print(f"{PROG}: terminated ({signal.Signals(exc.signum).name})", file=sys.stderr)
        return 128 + exc.signum
    except BrokenPipeError:  # the reader went away (``hev-acc schema | head``): say nothing
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except OSError as exc:  # a write failed during the run: disk full, I/O error
        print(f"{PROG}: failed: {_os_error_line(exc)}", file=sys.stderr)
        return EXIT_FAILED
    except Exception as exc:  # SUMO / netconvert / numerical failures: one line
        name = type(exc).__name__
        if name in ("SumoError", "NetBuildError", "NumericalError", "OutputWorkerError"):
            print(f"{PROG}: failed: {' '.join(str(exc).split())}", file=sys.stderr)
            return EXIT_FAILED
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

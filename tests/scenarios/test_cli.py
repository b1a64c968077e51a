"""The command line as users of SUMO tools and Python CLIs expect it.

``--version``, a top-level help that says what the tool does, help text with units and
defaults for every option, one-line errors with "did you mean" for bad flags (reported
before missing required ones), bundled scenarios by name and ``hev-acc list``,
``-q`` / ``-v``, ``--dry-run``, ``hev-acc schema``; a real run whose stderr is empty;
and the layering: the command line only parses flags, nothing imports it.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import io
import json
import os
import re
import subprocess
import sys
import tomllib
import types
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from scenarios import cli
from scenarios.config import settings
from scenarios.config.catalog import bundled_scenarios, bundled_sweeps
from scenarios.config.controllers import CONTROLLERS
from scenarios.config.schema import bundled_scenario_path, load_scenario, scenario_from_dict

REPO = Path(__file__).resolve().parents[2]
COMMANDS = ("run", "replay", "calibrate", "paper", "tune", "net", "view", "string-stability",
            "sweep", "list", "schema")


def call(*argv: str) -> tuple[int, str, str]:
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = cli.main(list(argv))
    return code, so.getvalue(), se.getvalue()


def subprocess_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("LIBSUMO_AS_TRACI", settings.ENV_VAR)}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


# ----------------------------------------------------------------------------- layering
def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names}
    return names


@pytest.mark.parametrize("folder", ["config", "experiments", "cosim", "outputs"])
def test_nothing_imports_the_command_line(folder: str) -> None:
    """No cycle: the layers below never import `scenarios.cli` (nor take a Namespace)."""
    for path in sorted((REPO / "scenarios" / folder).glob("*.py")):
        names = _imports(path)
        assert not {n for n in names if n.startswith("scenarios.cli")}, path
        if folder in ("config", "experiments"):
            assert "argparse" not in names, f"{path} should take typed arguments"


def test_the_study_and_the_sweep_are_typed_functions() -> None:
    import inspect

    from scenarios.experiments import string_study, sweep

    sig = inspect.signature(string_study.string_stability_study)
    assert list(sig.parameters)[:2] == ["sc", "out"]
    assert {"time_gaps_s", "sumo", "overwrite"} <= set(sig.parameters)
    assert not hasattr(string_study, "string_stability_main")
    assert not hasattr(sweep, "sweep_main")
    assert not hasattr(string_study, "ACTIVE_REGIMES")  # the registry's regimes instead


def test_string_stability_study_without_sumo(tmp_path: Path) -> None:
    from scenarios.config import load
    from scenarios.experiments.string_study import format_report, string_stability_study

    sc = load("platoon_sine", {"ego.count": 3})
    report = string_stability_study(sc, tmp_path / "out", time_gaps_s=[1.0, 2.0], sumo=False)
    assert report["complete"] and report["sumo"] == {}
    assert set(report["analysis"]["time_gaps"]) == {"1.000", "2.000"}
    assert {p.name for p in (tmp_path / "out").iterdir()} >= {"gamma.png",
                                                              "string_stability.json"}
    assert "string stability of platoon_sine / smc" in format_report(report)


def test_study_uses_the_registry_for_regimes_and_sampling() -> None:
    """`gamma_curve` honours ``sampled`` for every kind (a continuous CACC is an error),
    the regimes are the registry's, and each curve's label names its controller."""
    import numpy as np

    from acc_ctrl.errors import ConfigError
    from scenarios.config import load
    from scenarios.experiments import string_study as ss

    w = np.array([0.3, 1.0, 3.0])
    acc = load("platoon_sine", {"ego.controller": "sumo-acc"})
    assert not np.allclose(ss.gamma_curve(acc, 1.0, w, sampled=True),
                           ss.gamma_curve(acc, 1.0, w, sampled=False))
    cacc = load("platoon_sine", {"ego.controller": "sumo-cacc"})
    ss.gamma_curve(cacc, 1.0, w, sampled=True)
    with pytest.raises(ConfigError, match="per-step law"):
        ss.gamma_curve(cacc, 1.0, w, sampled=False)
    for name in ("sumo-acc", "sumo-cacc"):
        sc = load("platoon_sine", {"ego.controller": name})
        assert tuple(ss.analytic_report(sc, [1.5])["regimes"]) == CONTROLLERS[name].regimes
    assert ss._label("pid", 1.5, None) != ss._label("smc", 1.5, None)
    assert "sumo-acc" in ss._label("sumo-acc", 1.0, "gap_closing")
    with pytest.raises(ConfigError, match="no string-stability model"):
        ss.gamma_curve(load("highway", {"ego.controller": "idm"}), 1.0, w)


# ----------------------------------------------------------------------------- help
def test_version() -> None:
    from importlib.metadata import version

    code, out, err = call("--version")
    assert code == 0 and err == ""
    assert out.startswith("hev-acc ")
    assert f"SUMO {version('eclipse-sumo')}" in out and f"Rerun {version('rerun-sdk')}" in out


def test_top_level_help_says_what_the_tool_does_one_line_per_command() -> None:
    code, out, _ = call("--help")
    assert code == 0
    assert "adaptive cruise control of hybrid electric vehicles" in out
    assert "The ``hev-acc`` command line" not in out
    for name in COMMANDS:
        line = next(ln for ln in out.splitlines() if ln.strip().split(" ")[0] == name)
        assert len(line.split(None, 1)) == 2, f"{name}: no help on its line: {line!r}"


def _all_parsers() -> dict[str, argparse.ArgumentParser]:
    ap = cli.build_parser()
    return {"hev-acc": ap, **{f"hev-acc {k}": v for k, v in cli._subparsers(ap).items()}}


@pytest.mark.parametrize("prog", list(_all_parsers()))
def test_every_option_has_help_units_and_its_default(prog: str) -> None:
    p = _all_parsers()[prog]
    text = p.format_help()
    for action in p._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        name = action.option_strings[-1] if action.option_strings else action.dest
        assert action.help, f"{prog} {name}: no help"
        if action.type is float:  # a physical quantity: its unit is in the help
            assert re.search(r"(^|[ (,])(s|m/s|Hz)([ ,)]|$)", action.help), (name, action.help)
        default = action.default
        if action.option_strings and default not in (None, False, argparse.SUPPRESS) \
                and not isinstance(action, argparse._CountAction):
            assert f"(default: {default})" in " ".join(text.split()), (prog, name)


def test_run_help_has_the_defaults_of_the_scenario_flags() -> None:
    _, out, _ = call("tune", "--help")
    assert "(default: 30)" in out and "(default: 100)" in out and "(default: 0)" in out
    _, out, _ = call("run", "--help")
    assert "(default: highway)" in out and "simulated time, s" in out


# ----------------------------------------------------------------------------- bad flags
@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["run", "--controler", "pid"],
         "unrecognized argument --controler (did you mean --controller?)"),
        (["run", "--bogus"], "unrecognized argument --bogus"),  # not "--out is required"
        (["paper", "--bogus"], "unrecognized argument --bogus"),
        (["run", "--time_gap=1.2", "--out", "x"],
         "unrecognized argument --time_gap (did you mean --time-gap?)"),
        (["run", "--dur", "5", "--out", "x"],  # no abbreviations: --dur is not --duration
         "unrecognized argument --dur (did you mean --duration?)"),
        (["string-stability", "--timegaps", "1"],
         "unrecognized argument --timegaps (did you mean --time-gaps?)"),
        (["sweep", "time_gap", "--worker", "2"],
         "unrecognized argument --worker (did you mean --workers?)"),
        (["run", "--bogus", "--frequncy", "1"],
         "unrecognized arguments --bogus, --frequncy (did you mean --frequency?)"),
        (["rnu"], "unknown command 'rnu' (did you mean run?); the commands: "
                  + ", ".join(COMMANDS)),
        (["run", "--vehicles", "many", "--out", "x"],
         "argument --vehicles: invalid int value: 'many'"),
        (["run"], "the following arguments are required: --out"),
    ],
)
def test_a_bad_flag_is_one_line_naming_it(argv: list[str], line: str) -> None:
    code, out, err = call(*argv)
    assert (code, out, err) == (2, "", f"hev-acc: error: {line}\n")


def test_a_bad_flag_in_a_real_process() -> None:
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "run", "--controler", "pid"],
                          capture_output=True, text=True, env=subprocess_env(), cwd=REPO)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == (
        "hev-acc: error: unrecognized argument --controler (did you mean --controller?)\n")


# ----------------------------------------------------------------------------- catalog
def test_bundled_scenario_by_name_and_a_file_wins(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    code, out, err = call("run", "cut_in", "--dry-run")
    assert code == 0, err
    assert tomllib.loads(out)["name"] == "cut_in"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cut_in").write_text('name = "mine"\n')
    code, out, _ = call("run", "cut_in", "--dry-run")
    assert code == 0 and tomllib.loads(out)["name"] == "mine"
    code, out, err = call("run", "cut-in", "--dry-run")
    assert code == 2 and out == ""
    assert err.startswith("hev-acc: error: scenario: 'cut-in': no such file, nor a bundled "
                          "scenario (did you mean cut_in?)")
    code, out, _ = call("string-stability", "platoon_step", "--dry-run", "--no-sumo")
    assert code == 0 and "name = \"platoon_step\"" in out


def test_list_names_every_bundled_scenario_and_sweep() -> None:
    code, out, err = call("list")
    assert code == 0 and err == ""
    lines = out.splitlines()
    for e in bundled_scenarios() + bundled_sweeps():
        assert e.description
        assert any(ln.split() and ln.split()[0] == e.name and e.description in ln
                   for ln in lines), e.name
    assert {e.name for e in bundled_sweeps()} == {"penetration", "time_gap"}
    assert {e.name for e in bundled_scenarios()} == {
        p.stem for p in (REPO / "scenarios").glob("*.toml")}


def test_schema_prints_the_json_schema() -> None:
    from scenarios.config.jsonschema import scenario_json_schema

    code, out, err = call("schema")
    assert code == 0 and err == ""
    assert json.loads(out) == json.loads(json.dumps(scenario_json_schema()))


# ----------------------------------------------------------------------------- dry run
def test_dry_run_prints_the_resolved_scenario_and_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    code, out, err = call("run", "--dry-run", "--out", "never", "--time-gap", "2.0",
                          "--vehicles", "3", "--sensor", "ideal")
    assert code == 0 and err == ""
    assert list(tmp_path.iterdir()) == []
    d = tomllib.loads(out)
    assert d["ego"]["time_gap_s"] == 2.0 and d["ego"]["count"] == 3
    assert d["ego"]["sensor"]["kind"] == "ideal"  # the default is the radar
    assert d["ego"]["initial_gap_m"] == pytest.approx(5.0 + 2.0 * 20.0)  # follows the flag
    assert d["lead"]["start_pos_m"] == 300.0 and d["lead"]["initial_speed_mps"] == 20.0
    assert "-1.0" not in out
    highway = load_scenario(bundled_scenario_path("highway"))
    from scenarios.config.resolve import resolved

    assert scenario_from_dict(d) == resolved(scenario_from_dict(
        highway.to_dict() | {"ego": d["ego"]}))


def test_dry_run_checks_the_input(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[ego]\ncontroler = 'pid'\ntime_gap_s = 0.0\n")
    code, out, err = call("run", str(bad), "--dry-run")
    assert (code, out) == (2, "")
    assert err.splitlines() == [
        "hev-acc: error: ego.controler: 'pid': unknown field (did you mean ego.controller?)",
        "hev-acc: error: ego.time_gap_s: 0.0: must be in [0.001, 10.0]",
    ]
    road = tmp_path / "road.csv"
    road.write_text("x_m,y_m,z_m\n0,0,0\n")
    code, _, err = call("run", "--road", str(road), "--dry-run")
    assert code == 2 and "at least 2 data rows" in err and len(err.splitlines()) == 1
    code, _, err = call("string-stability", "--dry-run", "--time-gaps", "0")
    assert code == 2 and err == "hev-acc: error: --time-gaps: 0.0: must be in [0.001, 10] s\n"
    code, _, err = call("string-stability", "--dry-run", "--controller", "idm")
    assert code == 2 and "no string-stability model" in err


def test_sweep_and_study_dry_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, out, err = call("sweep", "time_gap", "--dry-run")
    assert code == 0 and err == ""
    d = tomllib.loads(out)
    assert len(d["runs"]) == 8 and d["overrides"]["ego.count"] == 5
    assert {r["params"]["ego.controller"] for r in d["runs"]} == {"pid", "smc"}
    code, out, err = call("string-stability", "--dry-run", "--time-gaps", "1", "2")
    assert code == 0 and err == ""
    assert "# time gaps: 1, 2 s" in out and tomllib.loads(out)["name"] == "platoon_sine"
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- -q / -v
def test_verbosity_reaches_the_run_and_is_restored(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """-v / -q set `scenarios.config.settings` (and HEV_ACC_VERBOSITY for child
    processes) while the command runs; -q also turns the progress bar off."""
    import scenarios.outputs.writer as writer

    seen: list[tuple[Any, ...]] = []

    def fake_run_scenario(sc: Any, out: Any, **kw: Any) -> Any:
        from scenarios.cosim.sumo_io import sumo_command

        cmd = sumo_command(Path("run.sumocfg"))
        warnings_on = cmd[cmd.index("--no-warnings") + 1] == "false"
        assert warnings_on == settings.sumo_warnings()  # what SUMO is told
        seen.append((settings.verbosity(), warnings_on, kw["progress"],
                     os.environ.get(settings.ENV_VAR)))
        metrics = {"complete": True, "scenario": sc.name, "controller": sc.ego.controller}
        return types.SimpleNamespace(metrics=metrics)

    monkeypatch.setattr(writer, "run_scenario", fake_run_scenario)
    monkeypatch.delenv(settings.ENV_VAR, raising=False)
    before = settings.verbosity()
    for argv, want in ((["run"], (0, False, True, "0")),
                       (["-v", "run"], (1, True, True, "1")),
                       (["run", "-v"], (1, True, True, "1")),
                       (["run", "-vv"], (2, True, True, "2")),
                       (["-q", "run"], (-1, False, False, "-1"))):
        code, out, err = call(*argv, "--out", str(tmp_path / "o"))
        assert code == 0, err
        assert seen.pop() == want, argv
        assert (out == "") == (want[0] < 0), (argv, out)
    assert settings.verbosity() == before and settings.ENV_VAR not in os.environ
    code, _, err = call("-q", "-v", "run")
    assert code == 2 and "not allowed with" in err


def test_quiet_run_prints_nothing(tmp_path: Path) -> None:
    code, out, err = call("-q", "run", "--out", str(tmp_path / "o"), "--duration", "3",
                          "--no-recording")
    assert (code, out, err) == (0, "", "")
    assert (tmp_path / "o" / "metrics.json").is_file()


# ----------------------------------------------------------------------------- real runs
def test_a_real_run_prints_no_warning(tmp_path: Path) -> None:
    """No libsumo/pyarrow mismatch warning, nothing else: stderr is empty."""
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios.cli", "run", "--out", str(tmp_path / "run"),
         "--duration", "3", "--no-progress", "--no-recording"],
        capture_output=True, text=True, env=subprocess_env(), cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert "outputs:" in proc.stdout


def test_the_written_scenario_reloads_to_the_same_run(tmp_path: Path) -> None:
    """scenario.toml holds the values used (no -1.0) and runs the same again."""
    code, _, err = call("run", "platoon_step", "--out", str(tmp_path / "a"), "--duration", "4",
                        "--vehicles", "2", "--no-recording", "--no-progress")
    assert code == 0, err
    written = (tmp_path / "a" / "scenario.toml").read_text()
    assert "-1.0" not in written
    d = tomllib.loads(written)
    assert {"start_pos_m", "initial_speed_mps"} <= set(d["lead"])
    assert "initial_gap_m" in d["ego"]
    code, _, err = call("run", str(tmp_path / "a" / "scenario.toml"), "--out",
                        str(tmp_path / "b"), "--no-recording", "--no-progress")
    assert code == 0, err
    a = pd.read_parquet(tmp_path / "a" / "timeseries.parquet")
    b = pd.read_parquet(tmp_path / "b" / "timeseries.parquet")
    pd.testing.assert_frame_equal(a, b)
    assert (tmp_path / "b" / "scenario.toml").read_text() == written  # a fixed point


def test_a_closed_pipe_ends_quietly() -> None:
    """``hev-acc schema | head``: the reader goes away; no error line, exit 128 + SIGPIPE."""
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "scenarios.cli", "schema"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait() == 128 + signal.SIGPIPE
    assert err == ""

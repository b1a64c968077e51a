"""Parameter sweeps over scenario fields, run on a ``dask.distributed`` cluster.

A sweep file is TOML::

    base = "highway"            # a bundled scenario, or a path relative to this file
    description = "..."         # optional
    timeout_s = 600.0           # optional wall-clock limit of one run, s
    isolation = "subprocess"    # optional: "subprocess" (default) or "worker"

    [overrides]                 # dotted scenario fields set for every run
    "simulation.duration_s" = 60.0

    [grid]                      # dotted scenario fields -> lists; the runs are
    "ego.controller" = ["pid", "smc"]      # the cartesian product of the lists
    "ego.time_gap_s" = [0.8, 1.2, 1.6]

Sweeps turn the scenario's Rerun recording off (``output.recording = false``) unless
``[overrides]`` turns it back on.  The file is checked like a scenario (unknown keys,
empty or non-list grid values raise `ConfigError` naming the key); a grid combination
that the scenario schema rejects is not an error of the sweep but a failed run.

Outputs (all in ``DIR``):

``runs/<key>/``          one run's outputs (`scenarios.outputs.writer.run_to_dir`), where
                         ``<key>`` is a short sha256 of the resolved scenario.
``runs/<key>/result.json``  the run's status and flat metrics, written atomically when
                         the run ends; a rerun of the sweep skips runs that have one
                         (except runs whose process crashed or timed out).
``summary.parquet``      one row per run: grid parameters, key, status, error,
                         wall time, flat metrics (with `iso15622.*`: ISO 15622
                         compliance of the worst ego); rewritten (atomically) after
                         batches of finished runs, at most every 2 s, and rebuilt
                         from the result files alone at the end.
``sweep.toml``           the sweep as resolved (base path, overrides, grid).
``gain_vs_time_gap.png`` the string-stability verdict's gain (with its spread) and the
                         analytic gain at the excitation against time gap, per controller.
``stability_boundary.png``  each run's verdict (amplified, marginal, not amplified,
                         string stable) over time gap and controller or string length.
``throughput_vs_penetration.png``  mixed traffic (a grid over ``traffic.penetration``):
                         the throughput at the detector and the speed variance against
                         the penetration rate (`plot_penetration`); the summary has the
                         ``traffic.*`` measures of each run (``metrics.json``'s
                         ``traffic`` block).
``penetration.csv``      mixed traffic: per penetration rate the medians of its runs'
                         traffic measures, their collisions and ISO 15622 compliance
                         (`write_penetration_table`).

Each run's string-stability columns (``string_stability.verdict``, ``.method``,
``.gain_max``, ``.spread``, ``.analytic_gain``, ``.analytic_peak``,
``.agrees_with_analysis``, ``.string_stable``) are metrics.json's: the one criterion of
`analysis.string_stability.string_verdict`.

Worker isolation: libsumo runs one simulation per process, and a SUMO crash takes its
process with it.  Each task therefore runs its scenario in a fresh child process
(``python -m scenarios.experiments.sweep --child``) from a single-threaded Dask worker: the child
starts with clean SUMO state, and a segfault, an out-of-memory kill or a hang (with
``timeout_s``) costs that run only, which is retried once and then recorded as failed.
The child dies with its worker (``PR_SET_PDEATHSIG`` on Linux) so that a killed
worker leaves no orphan writing into the run directory.  Two runs in a row in one
process do work (the runner closes libsumo), and ``isolation="worker"`` runs them so:
it saves the child's start-up (imports and first-run set-up, about 1.5 s a run on
the 2-core development machine, ``benchmarks/bench_sweep.py``), worth it for many
runs of a few seconds; a crash then costs the worker, which the nanny restarts and
the task is retried once (local cluster), and a hang cannot be timed out.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from acc_ctrl.errors import ConfigError, one_line
from scenarios.outputs.files import atomic_write, atomic_write_text, prepare_sweep_dir
from scenarios.outputs.jsonable import from_json_number, jsonable
from scenarios.outputs.provenance import canonical_hash, scenario_hash
from scenarios.process_settings import BLAS_ENV_VAR

#: Longest error text a sweep keeps per run (characters).
ERROR_LIMIT = 500
Isolation = Literal["subprocess", "worker"]
Status = Literal["complete", "incomplete", "failed"]

SWEEP_KEYS: tuple[str, ...] = (
    "base", "description", "timeout_s", "isolation", "overrides", "grid",
)
#: Overrides applied before the sweep's own (which may undo them).
SWEEP_DEFAULT_OVERRIDES: dict[str, Any] = {"output.recording": False}
#: Failure kinds that a rerun tries again (the run itself may well be fine).
RETRIED_FAILURES: tuple[str, ...] = ("crash", "timeout")
#: Attempts of one run whose process crashes or times out.
MAX_ATTEMPTS = 2
#: The ``overall.iso15622`` values kept in a sweep's summary (columns ``iso15622.<name>``,
#: plus ``iso15622.pass.<clause>``).
ISO15622_COLUMNS: tuple[str, ...] = (
    "compliant", "max_accel_mps2", "max_decel_ratio", "max_jerk_1s_mps3", "max_jerk_ratio",
    "min_steady_time_gap_s", "control_reversals_per_s_steady")
#: metrics.json ``string_stability`` keys copied into the summary (``string_stability.<key>``):
#: the verdict of `analysis.string_stability.string_verdict` and what decided it, the
#: analytic gain at the excitation (``analytic_gain``) and peak (``analytic_peak``).
STRING_STABILITY_COLUMNS: tuple[str, ...] = (
    "l2_gain_max", "linf_gain_max", "string_stable", "verdict", "method", "gain_max",
    "spread", "agrees_with_analysis",
)
RESULT_FILE = "result.json"
#: Least time between two rewrites of summary.parquet while a sweep runs, s.
SUMMARY_EVERY_S = 2.0
# One libsumo simulation per process: serialises "worker" isolation on workers that
# have several threads (an external cluster).
_LIBSUMO_LOCK = threading.Lock()


# --------------------------------------------------------------------------- sweep file
@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file.

    Attributes
    ----------
    path : Path
        The sweep file.
    base_path : Path
        The base scenario file.
    description : str
        Free text.
    timeout_s : float or None
        Wall-clock limit of one run attempt, s (None: no limit).
    isolation : {"subprocess", "worker"}
        Where a run executes (see the module docstring).
    overrides : tuple of (str, Any)
        Dotted fields set for every run.
    grid : tuple of (str, tuple)
        Dotted fields and their values, in file order.
    """

    path: Path
    base_path: Path
    description: str
    timeout_s: float | None
    isolation: Isolation
    overrides: tuple[tuple[str, Any], ...]
    grid: tuple[tuple[str, tuple[Any, ...]], ...]

    @property
    def grid_keys(self) -> list[str]:
        """The dotted fields of the grid, in file order."""
        return [k for k, _ in self.grid]

    def to_dict(self) -> dict[str, Any]:
        """TOML-shaped dict of the resolved sweep (base as an absolute path)."""
        d: dict[str, Any] = {"base": str(self.base_path), "description": self.description}
        if self.timeout_s is not None:
            d["timeout_s"] = self.timeout_s
        d["isolation"] = self.isolation
        d["overrides"] = dict(self.overrides)
        d["grid"] = {k: list(v) for k, v in self.grid}
        return d


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and check a sweep file.

    Parameters
    ----------
    path : str or Path
        The sweep TOML.

    Returns
    -------
    SweepSpec

    Raises
    ------
    ConfigError
        For a missing file, invalid TOML, an unknown top-level key, a missing or
        unknown base scenario, a grid value that is not a non-empty list, or a
        non-table ``[overrides]`` / ``[grid]``.  Whether the dotted fields exist is
        checked per run (an unknown field fails every run that uses it).
    """
    from scenarios.config.errors import did_you_mean
    from scenarios.config.schema import bundled_scenario_path, read_toml

    path = Path(path)
    data = read_toml(path, "sweep")
    for key, value in data.items():
        if key not in SWEEP_KEYS:
            close = did_you_mean(key, SWEEP_KEYS)
            hint = f"did you mean {close}? " if close else ""
            raise ConfigError(key, value, f"unknown key ({hint}have " + ", ".join(SWEEP_KEYS) + ")")
    if "base" not in data:
        raise ConfigError("base", None, "missing (a bundled scenario name or a scenario path)")
    base = data["base"]
    if not isinstance(base, str) or not base:
        raise ConfigError("base", base, "must be a scenario name or path")
    local = (path.resolve().parent / base)
    if local.is_file():
        base_path = local.resolve()
    elif local.with_suffix(".toml").is_file() and not base.endswith(".toml"):
        base_path = local.with_suffix(".toml").resolve()
    else:
        try:
            base_path = bundled_scenario_path(base)
        except ConfigError as exc:
            raise ConfigError("base", base, f"no such file, and {exc.reason}") from None
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError("description", description, "must be a string")
    timeout = data.get("timeout_s")
    if timeout is not None:
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not (
            math.isfinite(timeout) and timeout > 0
        ):
            raise ConfigError("timeout_s", timeout, "must be a number > 0")
        timeout = float(timeout)
    isolation = data.get("isolation", "subprocess")
    if isolation not in ("subprocess", "worker"):
        raise ConfigError("isolation", isolation, "must be subprocess or worker")
    overrides = data.get("overrides", {})
    if not isinstance(overrides, dict):
        raise ConfigError("overrides", overrides, "must be a table of dotted fields")
    _check_dotted("overrides", overrides)
    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise ConfigError("grid", grid, "must be a table of dotted fields -> lists")
    _check_dotted("grid", grid)
    for key, values in grid.items():
        if not isinstance(values, list):
            raise ConfigError(f"grid.{key}", values, "must be a list of values")
        if not values:
            raise ConfigError(f"grid.{key}", values, "must not be empty")
        if key in overrides:
            raise ConfigError(f"grid.{key}", values, "also set in [overrides]")
    return SweepSpec(
        path=path.resolve(),
        base_path=base_path,
        description=description,
        timeout_s=timeout,
        isolation=isolation,
        overrides=tuple(overrides.items()),
        grid=tuple((k, tuple(v)) for k, v in grid.items()),
    )


def _check_dotted(section: str, table: dict[str, Any]) -> None:
    # A nested table ([grid.ego] time_gap_s = ...) would silently change the meaning
    # of the key, so fields must be quoted dotted keys.
    for key, value in table.items():
        if isinstance(value, dict):
            raise ConfigError(
                f"{section}.{key}", value, 'use quoted dotted keys ("ego.time_gap_s" = ...)'
            )


# --------------------------------------------------------------------------- run list
@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep.

    Attributes
    ----------
    key : str
        Short sha256 of the resolved scenario (`run_key`).
    params : dict
        The run's grid values (resolved by the schema where it accepted them).
    scenario : dict or None
        `Scenario.to_dict()` of the resolved scenario; None for a bad combination.
    error : str or None
        Why the schema rejected the combination.
    """

    key: str
    params: dict[str, Any]
    scenario: dict[str, Any] | None
    error: str | None


def run_key(scenario: dict[str, Any]) -> str:
    """Key of a resolved scenario: its hash (`scenarios.outputs.provenance.scenario_hash`,
    which metrics.json records too), so a run directory names what is simulated."""
    return scenario_hash(scenario)


def _dotted_get(d: dict[str, Any], dotted: str) -> Any:
    node: Any = d
    for k in dotted.split("."):
        if not isinstance(node, dict) or k not in node:
            return None
        node = node[k]
    return node


def expand_runs(spec: SweepSpec) -> list[RunSpec]:
    """The sweep's runs: the cartesian product of the grid, in file order.

    Combinations that resolve to the same scenario (repeated grid values) are run once.

    Raises
    ------
    ConfigError
        If the base scenario or ``[overrides]`` is invalid (every run would fail).
    """
    from scenarios.config.errors import ConfigErrors, error_list
    from scenarios.config.resolve import resolved
    from scenarios.config.schema import apply_overrides, load_scenario

    base = load_scenario(spec.base_path)
    try:
        base = apply_overrides(base, {**SWEEP_DEFAULT_OVERRIDES, **dict(spec.overrides)})
    except ConfigError as exc:
        raise ConfigErrors(error_list(exc)).prefixed("overrides") from None
    base_dict = resolved(base).to_dict()
    keys = spec.grid_keys
    runs: list[RunSpec] = []
    seen: set[str] = set()
    for combo in itertools.product(*(v for _, v in spec.grid)):
        params = dict(zip(keys, combo, strict=True))
        try:
            sc = apply_overrides(base, params)
        except ConfigError as exc:
            key = "x" + canonical_hash({"base": run_key(base_dict), "params": params})[1:]
            run = RunSpec(key=key, params=params, scenario=None, error=str(exc))
        else:
            d = resolved(sc).to_dict()
            values = {k: _dotted_get(d, k) for k in keys}
            run = RunSpec(key=run_key(d), params=values, scenario=d, error=None)
        if run.key not in seen:
            seen.add(run.key)
            runs.append(run)
    return runs


# --------------------------------------------------------------------------- one run
def _flat_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    flat: dict[str, Any] = {"simulated_s": from_json_number(metrics.get("simulated_s"))}
    for k, v in (metrics.get("overall") or {}).items():
        if v is None or isinstance(v, (bool, int, float, str)):
            flat[f"overall.{k}"] = from_json_number(v) if not isinstance(v, bool) else v
    iso = (metrics.get("overall") or {}).get("iso15622")
    if isinstance(iso, dict):  # ISO 15622 compliance, worst ego
        for k in ISO15622_COLUMNS:
            v = iso.get(k)
            flat[f"iso15622.{k}"] = v if isinstance(v, bool) or v is None else from_json_number(v)
        for c, ok in (iso.get("pass") or {}).items():
            flat[f"iso15622.pass.{c}"] = ok
    traffic = metrics.get("traffic")
    if isinstance(traffic, dict):  # mixed traffic: its scalar measures
        for k, v in traffic.items():
            if v is None or isinstance(v, bool):
                flat[f"traffic.{k}"] = v
            elif isinstance(v, (int, float)):
                flat[f"traffic.{k}"] = from_json_number(v)
    ss = metrics.get("string_stability")
    if isinstance(ss, dict):
        for k in STRING_STABILITY_COLUMNS:
            v = ss.get(k)
            if not (isinstance(v, bool) or v is None):
                v = from_json_number(v)
            flat[f"string_stability.{k}"] = v
        analytic = ss.get("analytic") if isinstance(ss.get("analytic"), dict) else {}
        for k, col in (("gain_max", "analytic_gain"), ("peak", "analytic_peak")):
            flat[f"string_stability.{col}"] = from_json_number(analytic.get(k))
    return flat


def _run_here(job: dict[str, Any]) -> dict[str, Any]:
    """Run ``job`` in this process; the outcome as a JSON-able dict (never raises)."""
    from scenarios.config.schema import scenario_from_dict
    from scenarios.outputs.writer import run_to_dir

    try:
        sc = scenario_from_dict(job["scenario"], base_dir=job["scenario"].get("base_dir", "."))
        # the run directory is the sweep's own: a previous attempt's output is replaced
        metrics = run_to_dir(sc, Path(job["run_dir"]), progress=False, overwrite=True)
    except ConfigError as exc:  # e.g. the string does not fit on the road: a bad combination
        return {"ok": False, "failure": "config", "error": str(exc)}
    except Exception as exc:  # noqa: BLE001 - recorded as the run's error
        return {"ok": False, "failure": "error",
                "error": f"{type(exc).__name__}: {one_line(exc, ERROR_LIMIT)}"}
    return {
        "ok": True,
        "complete": bool(metrics.get("complete")),
        "error": metrics.get("error"),
        "metrics": _flat_metrics(metrics),
        "peak_rss_mib": _peak_rss_mib(),
    }


def _peak_rss_mib() -> float:
    """Peak resident memory of this process so far, MiB (the run's, in a child)."""
    import resource

    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return float(kib) / 1024.0


def _child_command() -> list[str]:
    return [sys.executable, "-m", "scenarios.experiments.sweep", "--child"]


def _run_in_child(
    job: dict[str, Any], outcome_file: Path, timeout_s: float | None, command: Sequence[str]
) -> dict[str, Any]:
    """Run ``job`` in a fresh process; a crash or timeout becomes a failure outcome."""
    outcome_file.unlink(missing_ok=True)
    env = dict(os.environ)
    # the child imports scenarios.experiments.sweep from the same tree as this worker
    tree = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (tree, env.get("PYTHONPATH")) if p)
    # one OpenBLAS thread (`scenarios.process_settings`): the child imports numpy first
    env.setdefault(BLAS_ENV_VAR, "1")
    try:
        proc = subprocess.run(
            [*command, str(outcome_file)],
            input=json.dumps(job),
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
    except subprocess.TimeoutExpired:
        outcome_file.unlink(missing_ok=True)
        return {"ok": False, "failure": "timeout", "error": f"run exceeded timeout_s = {timeout_s}"}
    try:
        outcome = json.loads(outcome_file.read_text())
        outcome_file.unlink(missing_ok=True)
        if proc.returncode == 0:
            return outcome
    except (OSError, ValueError):
        pass
    if proc.returncode < 0:
        how = f"killed by {signal.Signals(-proc.returncode).name}"
    else:
        how = f"exit status {proc.returncode}"
    tail = [ln for ln in proc.stderr.splitlines() if ln.strip()][-1:]
    detail = f": {one_line(tail[0], ERROR_LIMIT)}" if tail else ""
    return {"ok": False, "failure": "crash", "error": f"run process {how}{detail}"}


def execute_run(
    job: dict[str, Any],
    isolation: Isolation = "subprocess",
    timeout_s: float | None = None,
    command: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Run one job (a Dask task), write its ``result.json`` and return that record.

    Parameters
    ----------
    job : dict
        ``key``, ``params``, ``scenario`` (a `Scenario.to_dict()`) and ``run_dir``.
    isolation : {"subprocess", "worker"}
        Run in a fresh child process (default), or in this process.
    timeout_s : float, optional
        Wall-clock limit of one attempt in a child process, s.
    command : sequence of str, optional
        The child's command line before the outcome path (default
        ``python -m scenarios.experiments.sweep --child``); the job is sent on its stdin.

    Returns
    -------
    dict
        The result record (see `result_record`).
    """
    run_dir = Path(job["run_dir"])
    # A failed attempt of an earlier sweep left its result.json (the sweep's own file):
    # remove it so that the run directory is empty or a previous run again.
    (run_dir / RESULT_FILE).unlink(missing_ok=True)
    cmd = list(command) if command is not None else _child_command()
    outcome: dict[str, Any] = {}
    t0 = time.perf_counter()
    attempts = 0
    for attempts in range(1, MAX_ATTEMPTS + 1):  # noqa: B007 - the count is recorded
        t0 = time.perf_counter()
        if isolation == "worker":
            with _LIBSUMO_LOCK:
                outcome = _run_here(job)
        else:
            outcome_file = run_dir.parent / f".{run_dir.name}.outcome-{os.getpid()}.json"
            outcome = _run_in_child(job, outcome_file, timeout_s, cmd)
        if outcome.get("failure") not in RETRIED_FAILURES:
            break
    record = result_record(job, outcome, time.perf_counter() - t0, attempts)
    write_result(run_dir, record)
    return record


def result_record(
    job: dict[str, Any], outcome: dict[str, Any], wall_time_s: float, attempts: int
) -> dict[str, Any]:
    """The ``result.json`` record of a run.

    Keys: ``key``, ``params``, ``status`` (complete / incomplete / failed), ``error``,
    ``failure`` (None, or ``config``, ``error``, ``crash``, ``timeout``),
    ``wall_time_s`` (s, of the last attempt, child start-up included), ``peak_rss_mib``
    (peak resident memory of the process that ran it: the child, or the worker), ``attempts``,
    ``host``, ``pid``, ``finished_at`` (Unix time, s), ``metrics`` (flat).
    """
    if outcome.get("ok"):
        status: Status = "complete" if outcome.get("complete") else "incomplete"
        failure = None
    else:
        status, failure = "failed", outcome.get("failure", "error")
    return {
        "key": job["key"],
        "params": job["params"],
        "status": status,
        "error": outcome.get("error"),
        "failure": failure,
        "wall_time_s": float(wall_time_s),
        "peak_rss_mib": outcome.get("peak_rss_mib"),
        "attempts": int(attempts),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "finished_at": time.time(),
        "metrics": outcome.get("metrics", {}),
    }


def write_result(run_dir: Path, record: dict[str, Any]) -> None:
    """Write ``run_dir/result.json`` atomically (temporary file, then rename)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / RESULT_FILE, json.dumps(jsonable(record), indent=1, default=str))


def read_result(run_dir: Path) -> dict[str, Any] | None:
    """The run's result record, or None if there is none (or it is unreadable)."""
    try:
        rec = json.loads((run_dir / RESULT_FILE).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("status") not in ("complete", "incomplete", "failed"):
        return None
    rec["metrics"] = {k: from_json_number(v) for k, v in (rec.get("metrics") or {}).items()}
    return rec


def is_finished(record: dict[str, Any] | None) -> bool:
    """True if a rerun skips this run (it has a result that a retry would not change)."""
    if record is None:
        return False
    return not (record["status"] == "failed" and record.get("failure") in RETRIED_FAILURES)


def _child_main(outcome_file: str) -> int:
    """Entry of a run's child process: job JSON on stdin, outcome JSON to a file."""
    from scenarios.process_settings import apply as apply_process_settings

    _die_with_parent()
    apply_process_settings()
    job = json.loads(sys.stdin.read())
    outcome = _run_here(job)
    atomic_write_text(Path(outcome_file), json.dumps(jsonable(outcome)))
    return 0


def _die_with_parent() -> None:
    # Linux: SIGKILL this process when the worker that started it dies.
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL)
    except (OSError, AttributeError):  # pragma: no cover - best effort
        pass


# --------------------------------------------------------------------------- summary
def summary_frame(
    runs: Sequence[RunSpec], records: dict[str, dict[str, Any]], grid_keys: Sequence[str]
) -> Any:
    """One row per run that has a result, in run order (a pandas DataFrame)."""
    import pandas as pd

    rows = []
    for run in runs:
        rec = records.get(run.key)
        if rec is None:
            continue
        row: dict[str, Any] = {k: run.params.get(k) for k in grid_keys}
        row.update(
            key=run.key, status=rec["status"], error=rec.get("error"),
            failure=rec.get("failure"), attempts=rec.get("attempts"),
            wall_time_s=rec.get("wall_time_s"), peak_rss_mib=rec.get("peak_rss_mib"),
        )
        row.update(rec.get("metrics") or {})
        rows.append(row)
    base_cols = [*grid_keys, "key", "status", "error", "failure", "attempts", "wall_time_s",
                 "peak_rss_mib"]
    df = pd.DataFrame(rows)
    for c in base_cols:
        if c not in df.columns:
            df[c] = pd.Series(dtype=object)
    rest = sorted(c for c in df.columns if c not in base_cols)
    df = df[base_cols + rest]
    for c in ("key", "status", "error", "failure"):
        df[c] = df[c].astype("string")
    return df


def write_summary(df: Any, out_dir: Path) -> Path:
    """Write ``summary.parquet`` atomically; columns pyarrow cannot type become JSON text."""
    import pyarrow as pa

    df = df.copy()
    for c in df.columns:
        if df[c].dtype == object:
            try:
                pa.array(df[c].tolist())
            except (pa.ArrowInvalid, pa.ArrowTypeError):
                df[c] = df[c].map(lambda v: None if v is None else json.dumps(v))
    return atomic_write(out_dir / "summary.parquet", lambda tmp: df.to_parquet(tmp, index=False))


# --------------------------------------------------------------------------- plots
def _finite_gain(df: Any) -> Any:
    import numpy as np

    col = "string_stability.gain_max"
    if col not in df.columns:
        return df.iloc[0:0]
    g = df[col].astype(float)
    return df[np.isfinite(g.to_numpy())]


def plot_gain_vs_time_gap(df: Any, out_png: Path) -> bool:
    """The verdict's gain (``string_stability.gain_max``) over ``ego.time_gap_s``.

    One colour per controller: every run is a marker with the estimator's spread as an
    error bar, the line joins the median over the other grid parameters, the dotted
    line is the analytic gain at the excitation (``string_stability.analytic_gain``).
    The dashed line is gain 1.  Returns False (and writes nothing) if no run has a
    finite gain.
    """
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    d = _finite_gain(df[df["status"] == "complete"])
    if d.empty:
        return False
    fig = Figure(figsize=(7.0, 4.5), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for i, (ctrl, g) in enumerate(sorted(d.groupby("ego.controller"), key=lambda t: str(t[0]))):
        color = f"C{i}"
        tg = g["ego.time_gap_s"].astype(float)
        gain = g["string_stability.gain_max"].astype(float)
        spread = (g["string_stability.spread"].astype(float)
                  if "string_stability.spread" in g.columns else None)
        ax.errorbar(tg, gain, yerr=spread, fmt="o", color=color, alpha=0.4, ms=5, capsize=3)
        med = gain.groupby(tg).median().sort_index()
        ax.plot(med.index, med.to_numpy(), "-", color=color, lw=1.8, label=str(ctrl))
        if "string_stability.analytic_gain" in g.columns:
            ana = g["string_stability.analytic_gain"].astype(float).groupby(tg).median()
            if np.isfinite(ana.to_numpy()).any():
                ana = ana.sort_index()
                ax.plot(ana.index, ana.to_numpy(), ":", color=color, lw=1.5,
                        label=f"{ctrl}, analytic at the excitation")
    ax.axhline(1.0, color="k", ls="--", lw=1.0, label="gain 1")
    ax.set_xlabel("time gap, s")
    methods = sorted(str(m) for m in d.get("string_stability.method", []).dropna().unique()) \
        if "string_stability.method" in d.columns else []
    ax.set_ylabel("max pair gain along the string" + (f" ({', '.join(methods)})"
                                                       if methods else ""))
    ax.set_title("String gain vs time gap (error bar: the estimator's spread)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.savefig(out_png, format="png", dpi=100)
    return True


#: How the boundary plot draws each verdict: (rank, marker, colour, label); the cell of
#: several runs takes the highest rank (the worst verdict).
_VERDICT_STYLE: dict[str, tuple[int, str, str, str]] = {
    "string_stable": (0, "o", "tab:green", "string stable"),
    "not_amplified_at_f0": (1, "o", "tab:blue", "not amplified at f0"),
    "not_amplified_in_band": (1, "o", "tab:blue", "not amplified in band"),
    "not_amplified": (1, "o", "tab:blue", "not amplified"),
    "marginal": (2, "^", "tab:orange", "marginal (within the spread)"),
    "amplified": (3, "x", "tab:red", "amplified"),
}


def _verdicts(d: Any) -> Any:
    """Each run's verdict; from ``string_stable`` for summaries written before verdicts."""
    if "string_stability.verdict" in d.columns:
        return d["string_stability.verdict"].astype(object)
    return d["string_stability.string_stable"].map(
        lambda v: None if v is None or v != v else ("string_stable" if v else "amplified"))


def plot_stability_boundary(df: Any, out_png: str | Path) -> bool:
    """The verdict of every run over time gap and string length or controller.

    The y axis is ``ego.count`` (one panel per controller) when the grid has two or
    more string lengths, else the controller.  Markers: `_VERDICT_STYLE` (amplified x,
    marginal triangle, not amplified / string stable o); where runs of one cell differ
    (other grid parameters), the worst verdict is drawn.  The shaded vertical tick
    marks, per row, the smallest time gap above which no tested gap is amplified or
    marginal.  Runs not complete, or without a verdict (``not_assessed``), are left
    out.  Returns False if there is not enough grid (fewer than two time gaps, or
    neither controller nor string length).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if "ego.time_gap_s" not in df.columns or not (
            {"string_stability.verdict", "string_stability.string_stable"} & set(df.columns)):
        return False
    d = df[df["status"] == "complete"].copy()
    d["verdict"] = _verdicts(d)
    d = d[d["verdict"].isin(list(_VERDICT_STYLE))]
    if d["ego.time_gap_s"].nunique() < 2:
        return False
    by_count = "ego.count" in d.columns and d["ego.count"].nunique() >= 2
    if not by_count and "ego.controller" not in d.columns:
        return False
    d["rank"] = d["verdict"].map(lambda v: _VERDICT_STYLE[v][0])
    if "ego.controller" not in d.columns:
        d["ego.controller"] = "-"
    panels = sorted(d["ego.controller"].astype(str).unique()) if by_count else ["all"]
    fig = Figure(figsize=(4.0 + 3.0 * len(panels), 4.0), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    shown: set[str] = set()
    for ax, panel in zip(axes, panels, strict=True):
        p = d if panel == "all" else d[d["ego.controller"].astype(str) == panel]
        ycol = "ego.count" if by_count else "ego.controller"
        worst = p.loc[p.groupby([ycol, "ego.time_gap_s"])["rank"].idxmax()]
        cells = worst[[ycol, "ego.time_gap_s", "verdict", "rank"]].reset_index(drop=True)
        rows = sorted(cells[ycol].unique(), key=lambda v: (str(type(v)), v))
        ypos = {v: i for i, v in enumerate(rows)}
        for verdict, (_, marker, color, label) in _VERDICT_STYLE.items():
            c = cells[cells["verdict"] == verdict]
            if c.empty:
                continue
            ax.scatter(c["ego.time_gap_s"].astype(float), c[ycol].map(ypos), marker=marker,
                       c=color, s=60, label=None if label in shown else label)
            shown.add(label)
        for v in rows:
            r = cells[cells[ycol] == v].sort_values("ego.time_gap_s")
            bad = r["rank"].to_numpy() >= 2
            gaps = r["ego.time_gap_s"].astype(float).to_numpy()
            if not bad.any():
                bound = gaps[0]
            elif not bad[-1]:
                last_bad = int(max(i for i, b in enumerate(bad) if b))
                bound = 0.5 * (gaps[last_bad] + gaps[last_bad + 1])
            else:
                continue
            label = "boundary of the tested gaps (at the excitation)"
            ax.plot([bound, bound], [ypos[v] - 0.3, ypos[v] + 0.3], color="0.4", lw=3, alpha=0.5,
                    label=None if label in shown else label)
            shown.add(label)
        ax.set_yticks(range(len(rows)), [str(v) for v in rows])
        ax.set_ylim(-0.6, len(rows) - 0.4)
        ax.set_xlabel("time gap, s")
        ax.set_ylabel("egos in the string" if by_count else "controller")
        ax.set_title("string-stability verdicts" if panel == "all" else f"{panel}")
        ax.grid(True, axis="x", alpha=0.3)
    fig.legend(loc="outside lower center", ncols=3, fontsize="small", frameon=False)
    fig.savefig(out_png, format="png", dpi=100)
    return True


def plot_penetration(df: Any, out_png: Path) -> bool:
    """Mixed traffic: the throughput at the detector and the speed variance against the
    penetration rate (``traffic.penetration``, in %), one marker per run (other grid
    parameters, e.g. seeds), the line through the medians.  False (nothing written)
    without a complete run that has the measures."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    need = {"traffic.penetration", "traffic.throughput_veh_per_h", "traffic.speed_var_m2ps2"}
    if not need <= set(df.columns):
        return False
    d = df[df["status"] == "complete"]
    if d.empty:
        return False
    pen = d["traffic.penetration"].astype(float) * 100.0
    fig = Figure(figsize=(9.0, 4.0), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    for ax, col, label in ((axes[0], "traffic.throughput_veh_per_h",
                            "throughput at the detector, veh/h"),
                           (axes[1], "traffic.speed_var_m2ps2", "speed variance, m²/s²")):
        y = d[col].astype(float)
        ax.plot(pen, y, "o", color="C0", alpha=0.5, ms=5)
        med = y.groupby(pen).median().sort_index()
        ax.plot(med.index, med.to_numpy(), "-", color="C0", lw=1.8, label="median")
        ax.set_xlabel("penetration of HEV-ACC vehicles, %")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_title("throughput downstream of the lane drop")
    axes[1].set_title("speed variance, from 1 km before the drop")
    axes[0].legend()
    fig.savefig(out_png, format="png", dpi=100)
    return True


#: Mixed traffic: the measures of ``penetration.csv`` (``traffic.<name>``), medians over
#: the runs of each penetration rate (seeds and any other grid parameter).
PENETRATION_COLUMNS: tuple[str, ...] = (
    "throughput_veh_per_h", "mean_speed_mps", "speed_var_m2ps2", "stop_and_go_waves",
    "hev_fuel_l_per_vehicle_km", "ego_lane_changes", "lane_changes")


def write_penetration_table(df: Any, out_dir: Path) -> Path | None:
    """Mixed traffic: ``penetration.csv``, a row per penetration rate (in %): the
    complete runs, the medians of `PENETRATION_COLUMNS`, the collisions summed over the
    runs and the share of runs whose egos all comply with ISO 15622 (empty without
    egos).  None (nothing written) without a grid over ``traffic.penetration``."""
    import pandas as pd

    if "traffic.penetration" not in df.columns:
        return None
    d = df[df["status"] == "complete"]
    cols = [c for c in PENETRATION_COLUMNS if f"traffic.{c}" in d.columns]
    if d.empty or not cols:
        return None
    g = d.groupby(d["traffic.penetration"].astype(float) * 100.0)
    table = pd.DataFrame({"runs": g.size()})
    for c in cols:
        table[f"{c}_median"] = g[f"traffic.{c}"].median()
    if "traffic.collisions" in d.columns:
        table["collisions_total"] = g["traffic.collisions"].sum()
    if "traffic.iso15622_compliant" in d.columns:
        table["iso15622_compliant_share"] = g["traffic.iso15622_compliant"].agg(
            lambda s: s.dropna().astype(bool).mean() if s.notna().any() else None)
    table.index.name = "penetration_pct"
    return atomic_write_text(out_dir / "penetration.csv", table.to_csv(float_format="%.6g"))


def write_plots(df: Any, out_dir: Path) -> list[Path]:
    """The sweep's plots that its grid allows; returns the files written."""
    written = []
    cols = set(df.columns)
    if "traffic.penetration" in cols:
        p = out_dir / "throughput_vs_penetration.png"
        if plot_penetration(df, p):
            written.append(p)
    if {"ego.time_gap_s", "ego.controller"} <= cols:
        p = out_dir / "gain_vs_time_gap.png"
        if plot_gain_vs_time_gap(df, p):
            written.append(p)
    p = out_dir / "stability_boundary.png"
    if plot_stability_boundary(df, p):
        written.append(p)
    return written


# --------------------------------------------------------------------------- driver
@contextlib.contextmanager
def _dask_client(workers: int, scheduler: str | None) -> Iterator[Any]:
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler) as client:
            yield client
        return
    # processes=True, one thread each: libsumo holds one simulation per process, and
    # in "worker" isolation two runs must never overlap in one worker.
    # A task whose worker dies (a crash in "worker" isolation) is retried once.
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 1}),
        LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def run_sweep(
    sweep_path: str | Path,
    out_dir: str | Path,
    workers: int = 2,
    scheduler: str | None = None,
    progress: bool = True,
    *,
    isolation: Isolation | None = None,
) -> Any:
    """Run a sweep (skipping runs already finished in ``out_dir``) and summarise it.

    Parameters
    ----------
    sweep_path : str or Path
        The sweep TOML.
    out_dir : str or Path
        Output directory (created); on a cluster it must be on a file system that
        every worker sees under the same path.
    workers : int, optional
        Worker processes of the local cluster (ignored with ``scheduler``).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``) to use instead of a
        local cluster.
    progress : bool, optional
        Show a progress bar over finished runs.
    isolation : {"subprocess", "worker"}, optional
        Each run in a fresh child process of its worker, or in the worker process
        itself (less start-up time, weaker isolation); default: the sweep file's
        ``isolation`` (itself ``"subprocess"`` by default).

    Returns
    -------
    pandas.DataFrame
        The summary, one row per run (also in ``out_dir/summary.parquet``).

    Raises
    ------
    ConfigError
        For a bad sweep file, base scenario, ``[overrides]``, or ``workers < 1``.
    """
    spec = load_sweep(sweep_path)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError("workers", workers, "must be an integer >= 1")
    isolation = spec.isolation if isolation is None else isolation
    if isolation not in ("subprocess", "worker"):
        raise ConfigError("isolation", isolation, "must be subprocess or worker")
    runs = expand_runs(spec)
    out = prepare_sweep_dir(Path(out_dir), protect=[spec.path])
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    _write_sweep_toml(spec, out)

    records: dict[str, dict[str, Any]] = {}
    for run in runs:
        rec = read_result(runs_dir / run.key)
        if is_finished(rec):
            records[run.key] = rec  # type: ignore[assignment]
    skipped = len(records)
    todo = [r for r in runs if r.key not in records]
    for run in (r for r in todo if r.error is not None):
        job = {"key": run.key, "params": run.params}
        rec = result_record(job, {"ok": False, "failure": "config", "error": run.error}, 0.0, 0)
        write_result(runs_dir / run.key, rec)
        records[run.key] = rec
    pending = [r for r in todo if r.error is None]
    grid_keys = spec.grid_keys
    if progress and skipped:
        print(f"sweep: {skipped} of {len(runs)} runs already finished, skipped", file=sys.stderr)
    write_summary(summary_frame(runs, records, grid_keys), out)

    if pending:
        _execute(pending, runs, records, runs_dir, out, grid_keys, spec, workers, scheduler,
                 progress, isolation)

    # the final summary is rebuilt from the result files alone
    final = {r.key: rec for r in runs if (rec := read_result(runs_dir / r.key)) is not None}
    df = summary_frame(runs, final, grid_keys)
    write_summary(df, out)
    _remove_stale(runs_dir, [r.key for r in runs if is_finished(final.get(r.key))])
    write_plots(df, out)
    write_penetration_table(df, out)
    return df


def _execute(
    pending: list[RunSpec], runs: list[RunSpec], records: dict[str, dict[str, Any]],
    runs_dir: Path, out: Path, grid_keys: list[str], spec: SweepSpec, workers: int,
    scheduler: str | None, progress: bool, isolation: Isolation,
) -> None:
    import dask
    from distributed import as_completed
    from tqdm import tqdm

    allowed_failures = int(dask.config.get("distributed.scheduler.allowed-failures"))
    if scheduler is None:
        allowed_failures = 1
    last_summary = time.monotonic()
    with _dask_client(workers, scheduler) as client:
        futures = {}
        token = uuid.uuid4().hex[:8]
        for run in pending:
            job = {"key": run.key, "params": run.params, "scenario": run.scenario,
                   "run_dir": str(runs_dir / run.key)}
            fut = client.submit(execute_run, job, isolation, spec.timeout_s,
                                key=f"hev-acc-run-{run.key}-{token}", pure=False)
            futures[fut] = (run, job)
        bar = tqdm(total=len(runs), initial=len(runs) - len(pending), unit="run",
                   desc="sweep", disable=not progress, dynamic_ncols=True)
        try:
            for batch in as_completed(futures).batches():
                for fut in batch:
                    run, job = futures[fut]
                    try:
                        rec = fut.result()
                    except Exception as exc:  # noqa: BLE001 - the worker died (KilledWorker)
                        outcome = {"ok": False, "failure": "crash",
                                   "error": f"{type(exc).__name__}: "
                                            f"{one_line(exc, ERROR_LIMIT)}"}
                        rec = result_record(job, outcome, 0.0, allowed_failures + 1)
                        write_result(runs_dir / run.key, rec)
                    records[run.key] = rec
                    bar.update(1)
                if time.monotonic() - last_summary >= SUMMARY_EVERY_S:
                    write_summary(summary_frame(runs, records, grid_keys), out)
                    last_summary = time.monotonic()
        except BaseException:
            client.cancel(list(futures))
            raise
        finally:
            bar.close()


def _write_sweep_toml(spec: SweepSpec, out: Path) -> None:
    import tomli_w

    atomic_write_text(out / "sweep.toml", tomli_w.dumps(spec.to_dict()))


def _remove_stale(runs_dir: Path, keys: Sequence[str]) -> None:
    # temporary files and directories (".<key>.tmp-...", ".<key>.outcome-...") of
    # attempts that were killed before they could clean up; only of finished runs
    finished = set(keys)
    for p in runs_dir.iterdir():
        if p.name.startswith(".") and p.name[1:].split(".")[0] in finished:
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)


def status_counts(df: Any) -> dict[str, int]:
    """Runs of a sweep summary per status (complete, incomplete, failed)."""
    counts = df["status"].value_counts().to_dict() if len(df) else {}
    return {s: int(counts.get(s, 0)) for s in ("complete", "incomplete", "failed")}


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        sys.exit(_child_main(sys.argv[2]))
    sys.exit("usage: hev-acc sweep SWEEP.toml --out DIR (this module's own entry is internal)")

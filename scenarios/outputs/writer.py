"""A run's results, in memory (`Result`) and as files in a directory.

Files of a run directory:

``scenario.toml``          the scenario as run: every value used, reloadable.
``timeseries.parquet``     tidy table, one row per vehicle and sample (``step``,
                           ``time_s``, ``vehicle``, ``role``, then the signals of
                           `analysis.signals`; flags as booleans; every field carries
                           its unit and description in the Parquet schema).
``metrics.json``           per ego and overall metrics, run status, energy, collisions,
                           and where the numbers come from (versions, platform,
                           command line, scenario hash, seed).
``recording.rrd``          the Rerun recording (unless disabled).
``speed_gap.png``          speeds of the lead and the egos, each ego's gap against its
                           desired gap (unless plots are disabled, as the next two).
``time_space.png``         time-space diagram of the string, coloured by speed.
``string_amplification.png`` speed-error amplification along the string (two or more
                           egos).
``routes.rou.xml``         the SUMO route file the run used.
``network.net.xml``        a copy of the SUMO network the run used.
``run.sumocfg``            the SUMO configuration the run started from (the two files
                           above by relative path, every simulation option):
                           ``sumo -c run.sumocfg`` reopens the traffic in SUMO's tools,
                           driven by SUMO's own models (`scenarios.cosim.setup`).
``fcd.xml`` ...            SUMO's own outputs asked for by ``output.sumo`` (``fcd``,
                           ``emission``, ``tripinfo``, ``summary``), written by SUMO
                           during the run.
``.hev-acc-output.json``   the marker listing these files (`scenarios.outputs.files`).

Everything is staged in a temporary sibling directory renamed to ``DIR`` at the end,
so an interrupted run never leaves a directory that looks complete.  A run that SUMO
ends early (an error mid-step) still writes what it recorded, with ``"complete":
false`` and the error in ``metrics.json``.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from acc_ctrl.errors import ConfigError
from analysis.signals import (
    BACKGROUND_SIGNALS,
    INDEX_COLUMNS,
    ROLES,
    STRING_SIGNALS,
    is_flag,
    signal_names,
)
from scenarios.config.resolve import ego_law, resolved
from scenarios.config.schema import Scenario
from scenarios.cosim.clock import StageClock
from scenarios.cosim.loop import RunData, run_cosim
from scenarios.cosim.recorder import LoopEnd
from scenarios.cosim.sumo_io import CONFIG_FILE, NETWORK_FILE, ROUTE_FILE
from scenarios.outputs.array_outputs import (
    mixed_traffic_lanes,
    outputs_job,
    string_verdict,
    timeseries_table,
    verdict_job,
    write_worker_outputs,
)
from scenarios.outputs.files import StagedOutput
from scenarios.outputs.jsonable import jsonable
from scenarios.outputs.worker import OutputWorker, forced_workers
from scenarios.outputs.worker import enabled as worker_enabled

if TYPE_CHECKING:  # pandas is imported where a table is made (not by a CLI run)
    import pandas as pd

#: Simulated times are written rounded to this many decimals (SUMO counts whole
#: milliseconds), so that ``time_s == 0.3`` finds its rows.
TIME_DECIMALS = 9
#: At most this many collision events are listed in metrics.json (all are counted).
MAX_LISTED_COLLISIONS = 1000
#: What the output workers import while the run goes on: the one that writes the
#: Parquet table (and the recording, with rerun-sdk), the one that draws the figures.
FILES_PRELOAD: tuple[str, ...] = ("pyarrow.parquet", "scenarios.outputs.array_outputs")
RECORDING_PRELOAD: tuple[str, ...] = ("analysis.recording",)
#: The string-stability verdict (strings of two or more egos): python-control, scipy.
STUDY_PRELOAD: tuple[str, ...] = ("scenarios.experiments.string_model",)
FIGURES_PRELOAD: tuple[str, ...] = ("analysis.plots", *FILES_PRELOAD)
#: Above this many string values per signal (samples x vehicles) the figures' worker
#: writes the Parquet table, the other one the recording alone.  Measured (2026-12-16,
#: 400 s at 0.1 s): at 100 egos the recording and the table take ~0.2 s each and the
#: figures ~0.4 s; at 1000 egos the recording ~2.9 s, the table ~1.5-2.7 s, the
#: figures ~1.6 s.
PARQUET_WITH_FIGURES_VALUES = 1_500_000


def tidy_frame(run: RunData, *, consume: bool = False) -> pd.DataFrame:
    """The run as a tidy table: ``step, time_s, vehicle, role``, then the signals.

    Built column by column into arrays of the final length (string rows, then the
    background rows), so the table costs one copy of the signals.  ``consume=True``
    drops each signal from ``run.signals`` once copied (the caller no longer needs
    them), so the buffers are freed while the table is built.  Flags (``gap_mode``,
    ``saturated``) are nullable booleans (NA where nothing decides: the lead, the
    background, a run's last row); a gap without a leader in radar range is NaN.
    (A run writes its table from the arrays, `array_outputs.timeseries_table`, which
    reads back as this frame.)
    """
    import pandas as pd
    n_t = run.time_s.size
    n = len(run.vehicle_ids)
    n_s = n_t * n
    b = run.background if run.background and len(run.background.get("time_s", [])) else None
    n_b = len(b["time_s"]) if b is not None else 0

    def column(string_part: np.ndarray, bg_part: Any = None) -> np.ndarray:
        out = np.empty(n_s + n_b, dtype=np.float64)
        out[:n_s] = string_part.reshape(-1)
        out[n_s:] = np.nan if bg_part is None else np.asarray(bg_part, dtype=np.float64)
        return out

    vehicle = np.empty(n_s + n_b, dtype=object)
    vehicle[:n_s] = np.tile(np.array(run.vehicle_ids, dtype=object), n_t)
    codes = np.empty(n_s + n_b, dtype=np.int8)
    codes[:n_s] = np.tile(np.array([0] + [1] * (n - 1), dtype=np.int8), n_t)
    step = np.empty(n_s + n_b, dtype=np.int64)
    step[:n_s] = np.repeat(run.steps, n)
    if b is not None:
        vehicle[n_s:] = np.asarray(b["vehicle"], dtype=object)
        codes[n_s:] = 2
        step[n_s:] = np.asarray(b["step"], dtype=np.int64)
    time_s = column(np.repeat(run.time_s, n), b["time_s"] if b is not None else None)
    frame: dict[str, Any] = {
        "step": step,
        "time_s": np.round(time_s, TIME_DECIMALS),
        "vehicle": pd.Series(vehicle, copy=False).astype("string"),
        "role": pd.Categorical.from_codes(codes, categories=list(ROLES)),
    }
    del vehicle
    for c in signal_names():
        bg_part = b[c] if (b is not None and c in BACKGROUND_SIGNALS) else None
        values = column(run.signals[c], bg_part)
        if is_flag(c):  # a nullable boolean: the values, and NA where NaN
            frame[c] = pd.arrays.BooleanArray(values > 0.5, np.isnan(values))
        else:
            frame[c] = values
        if consume:
            del run.signals[c]
    # No leader within radar range: no gap measurement (NaN, not inf).
    gap = frame["gap_m"]
    gap[np.isinf(gap)] = np.nan
    return pd.DataFrame(frame, copy=False)


def write_timeseries(df: pd.DataFrame, path: Path) -> Path:
    """``df`` as Parquet, every known field with its ``unit`` and ``description``.

    The schema also carries ``hev-acc:units`` (JSON, column -> unit) for readers that
    keep only the file's metadata (``pandas.read_parquet`` keeps neither).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    known = {s.name: s for s in (*INDEX_COLUMNS, *STRING_SIGNALS)}
    fields = []
    for f in table.schema:
        s = known.get(f.name)
        meta = {b"unit": s.unit.encode(), b"description": s.description.encode()} if s else {}
        fields.append(f.with_metadata(meta) if meta else f)
    units = {name: s.unit for name, s in known.items() if name in table.column_names}
    schema_meta = {**(table.schema.metadata or {}), b"hev-acc:units": json.dumps(units).encode()}
    table = pa.Table.from_arrays(table.columns, schema=pa.schema(fields, metadata=schema_meta))
    pq.write_table(table, path)
    return path


def scenario_toml(sc: Scenario) -> str:
    """The scenario as run, as TOML: every value used, automatic ones filled in
    (reloads to the same run; ``base_dir`` left out)."""
    import tomli_w

    d = resolved(sc).to_dict()
    d.pop("base_dir", None)
    return tomli_w.dumps(_drop_none(d))


def _drop_none(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    return d


# ----------------------------------------------------------------------------- metrics
def run_metrics_of(run: RunData, df: pd.DataFrame | None, *,
                   string_stability: dict[str, Any] | None,
                   command_line: str | None = None) -> dict[str, Any]:
    """metrics.json of a run (see `analysis.run_metrics`) with its status and provenance.

    ``df``: the run's tidy table; None computes the same numbers from the run's arrays
    (`analysis.run_metrics.run_metrics_arrays`; its signals must still be there)."""
    from analysis.run_metrics import run_metrics, run_metrics_arrays
    from scenarios.config.profiles import sample_profile
    from scenarios.outputs.provenance import provenance

    sc = run.scenario
    prof = sample_profile(sc.lead.profile, run.time_s, sc.base_dir) if run.time_s.size else None
    steps = prof.step_windows() if prof is not None else []
    # ISO 15622's check of the setting: the string's shortest time gap (each ego's own
    # with ``[ego.per_ego]``).
    h_set = float(np.min(ego_law(sc)["time_gap_s"])) if sc.ego.count else sc.ego.time_gap_s
    if df is None:  # the table's times: rounded as written
        metrics = run_metrics_arrays(np.round(run.time_s, TIME_DECIMALS), run.signals,
                                     run.vehicle_ids, steps, run.collisions,
                                     run.energy or None, time_gap_setting_s=h_set)
    else:
        metrics = run_metrics(df, run.ego_ids, steps, run.collisions, run.energy or None,
                              time_gap_setting_s=h_set)
    status = {
        "scenario": sc.name,
        "controller": sc.ego.controller,
        "n_egos": sc.ego.count,
        "complete": run.complete,
        "error": run.error,
        "simulated_s": round(float(run.time_s[-1]), TIME_DECIMALS) if run.time_s.size else 0.0,
        "wall_time_s": run.wall_time_s,
        "sumo_time_s": run.sumo_time_s,
        "loop_time_s": run.loop_time_s,
        "steps": int(run.n_steps_done),
        "max_speed_mismatch_mps": run.speed_mismatch_mps,
        "max_position_mismatch_m": run.position_mismatch_m,
        "collision_events": run.collisions[:MAX_LISTED_COLLISIONS],
        "events": run.events,
    }
    metrics = {**status, **metrics}
    if run.ego_parameters:  # the (possibly heterogeneous) plant parameters of each ego
        metrics["ego_parameters"] = run.ego_parameters
    if string_stability is not None:
        metrics["string_stability"] = string_stability
    if run.traffic is not None:
        metrics["traffic"] = traffic_block(run, metrics)
    if sc.manoeuvre and "gap_m" in run.signals:  # `analysis.manoeuvres`
        from analysis.manoeuvres import manoeuvre_events

        metrics["manoeuvres"] = manoeuvre_events(
            np.round(run.time_s, TIME_DECIMALS), run.signals, run.vehicle_ids, run.events,
            h_set)
    if sc.road.on_ramp.enabled and "gap_m" in run.signals:  # `analysis.ramp`: the merges
        from analysis.ramp import merge_events

        metrics["manoeuvres"] = metrics.get("manoeuvres", []) + merge_events(
            np.round(run.time_s, TIME_DECIMALS), run.signals, run.vehicle_ids, run.events,
            h_set)
    metrics["provenance"] = provenance(resolved(sc).to_dict(), sc.simulation.seed,
                                       command_line)
    return metrics


def traffic_block(run: RunData, metrics: dict[str, Any]) -> dict[str, Any]:
    """Mixed traffic: ``metrics.json``'s ``traffic`` block (`analysis.traffic`), from
    every vehicle's samples at the background cadence (the string's rows at the same
    steps), SUMO's detector counts and lane changes, the egos' energy and ISO blocks."""
    from analysis.traffic import traffic_metrics

    sc = run.scenario
    t = sc.traffic
    dt = sc.simulation.step_length_s
    every = max(1, int(round(sc.output.background_every_s / dt)))
    rows = np.flatnonzero(run.steps % every == 0)
    n = len(run.vehicle_ids)
    bg = run.background
    bg_n = len(bg.get("time_s", []))

    def both(string_part: np.ndarray, name: str) -> np.ndarray:
        extra = np.asarray(bg[name], dtype=float) if bg_n else np.zeros(0)
        return np.concatenate([string_part.reshape(-1), extra])

    string_t = np.repeat(np.round(run.time_s[rows], TIME_DECIMALS), n)
    vehicle = np.concatenate([np.tile(np.array(run.vehicle_ids, dtype=object), rows.size),
                              np.asarray(bg.get("vehicle", []), dtype=object)])
    raw = run.traffic or {}
    return traffic_metrics(
        time_s=both(string_t, "time_s"), pos_m=both(run.signals["pos_m"][rows], "pos_m"),
        speed_mps=both(run.signals["speed_mps"][rows], "speed_mps"), vehicle=vehicle,
        ego_ids=run.ego_ids, detectors=raw.get("detectors", {}),
        lane_changes=raw.get("lane_changes", []), collisions=run.collisions,
        drop_start_m=float(raw.get("lane_end_m", t.drop_start_m)),
        detector_m=t.drop_start_m + t.detector_offset_m,
        window_s=(sc.simulation.warmup_s, sc.simulation.duration_s),
        wave_low_mps=t.wave_low_mps, wave_high_mps=t.wave_high_mps, population=t.vehicles,
        energy=run.energy or None, iso_overall=metrics.get("overall", {}).get("iso15622"))


def has_string(sc: Scenario) -> bool:
    """Whether a run has a string whose stability is judged: two or more egos, no
    mixed traffic (the egos there are spread among other cars), no manoeuvre and no
    on-ramp (the string changes during the run: a leave's gap closing, or an ego's
    behind a merging car, is no response to the lead)."""
    return (sc.ego.count >= 2 and not sc.traffic.enabled and not sc.manoeuvre
            and not sc.road.on_ramp.enabled)


def _string_stability(run: RunData) -> dict[str, Any] | None:
    """Time-domain string stability of a string of two or more egos, from its arrays
    (before the tidy table takes them); its wall time goes into ``run.timings_s``."""
    with StageClock(run.timings_s).stage("string_stability_s"):
        return _string_stability_of(run)


def _string_stability_of(run: RunData) -> dict[str, Any] | None:
    if not has_string(run.scenario):
        return None
    return string_verdict(**verdict_job(run))["string_stability"]


def _road_layout(sc: Scenario) -> Any:  # -> analysis.recording.RoadLayout
    """The road's lanes and the string's lane, as the recording's 3-D view draws them."""
    from analysis.recording import RoadLayout

    return RoadLayout(sc.road.lanes, sc.road.lane_width_m, sc.lead.lane)


# ----------------------------------------------------------------------------- results
class Result:
    """One run of a scenario, in memory.

    Attributes
    ----------
    scenario : Scenario
        The scenario as run.
    timeseries : pandas.DataFrame
        The tidy table of ``timeseries.parquet`` (built when first read, from the Arrow
        table the run wrote, if it was given one).
    metrics : dict
        The content of ``metrics.json`` (numbers as Python floats, infinities included).
    routes_xml : str
        The SUMO route file of the run.
    road_xyz : ndarray (k, 3) or None
        The road's centre line (m), for a recording written later.
    lengths_m : dict or None
        Length of the lead and of each ego (m), for a recording written later.
    saved_to : Path or None
        The directory the run's files are in, if they were written.
    sumocfg_xml, network_xml : str
        The run's ``run.sumocfg`` and ``network.net.xml`` (`save` writes them).
        SUMO's own outputs (``output.sumo``) are not kept in memory: only a run
        with a directory has them.

    Examples
    --------
    >>> from scenarios import run                                    # doctest: +SKIP
    >>> res = run("cut_in", overrides={"simulation.duration_s": 60})  # doctest: +SKIP
    >>> res.metrics["overall"]["min_gap_m"]                           # doctest: +SKIP
    """

    def __init__(self, scenario: Scenario, timeseries: Any, metrics: dict[str, Any],
                 routes_xml: str, road_xyz: np.ndarray | None = None,
                 lengths_m: dict[str, float] | None = None, saved_to: Path | None = None,
                 sumocfg_xml: str = "", network_xml: str = "",
                 lanes: dict[str, Any] | None = None) -> None:
        # ``timeseries``: a DataFrame, or a function that makes it (called once, when
        # the attribute is first read: a command-line run never makes it); ``lanes``:
        # mixed traffic's departure lanes and lane changes of the lead and the egos,
        # for the recording's 3-D scene
        self.scenario = scenario
        self._timeseries = timeseries
        self.metrics = metrics
        self.routes_xml = routes_xml
        self.road_xyz = road_xyz
        self.lengths_m = lengths_m
        self.saved_to = saved_to
        self.sumocfg_xml = sumocfg_xml
        self.network_xml = network_xml
        self.lanes = lanes or {}

    @property
    def timeseries(self) -> pd.DataFrame:
        import pandas as pd

        if not isinstance(self._timeseries, pd.DataFrame):
            self._timeseries = self._timeseries()
        return self._timeseries

    def __repr__(self) -> str:
        return (f"Result(scenario={self.scenario.name!r}, complete={self.complete}, "
                f"saved_to={self.saved_to!r})")

    @property
    def complete(self) -> bool:
        """The run reached its end without a SUMO or numerical fault."""
        return bool(self.metrics.get("complete"))

    def save(self, out: str | Path, *, overwrite: bool = False,
             recording: bool | None = None, plots: bool | None = None) -> Path:
        """Write the run's files into ``out`` (the rules of `StagedOutput`).

        ``recording``/``plots`` default to the scenario's ``[output]`` settings.
        SUMO's own outputs (``output.sumo``) are not written: they exist only in the
        directory of a run made with one.
        """
        sc = self.scenario
        rec = sc.output.recording if recording is None else recording
        with StagedOutput(Path(out), "run", overwrite=overwrite, field="out") as stage:
            d = stage.path
            for name, text in ((ROUTE_FILE, self.routes_xml), (CONFIG_FILE, self.sumocfg_xml),
                               (NETWORK_FILE, self.network_xml)):
                if text:
                    (d / name).write_text(text, encoding="utf-8")
            if rec:
                from analysis.recording import write_recording

                write_recording(d / "recording.rrd", self.timeseries, self.road_xyz,
                                recording_name=sc.name, layout=_road_layout(sc),
                                vehicle_lengths_m=self.lengths_m,
                                string_stability=self.metrics.get("string_stability"),
                                events=self.metrics.get("events") or (), **self.lanes)
            _write_files(d, sc, self.timeseries, self.metrics,
                         plots=sc.output.plots if plots is None else plots)
            self.saved_to = stage.commit()
        return self.saved_to


def _lengths_by_id(run: RunData) -> dict[str, float] | None:
    if run.lengths_m is None:
        return None
    return {v: float(x) for v, x in zip(run.vehicle_ids, run.lengths_m, strict=True)}


def _fastsim_energy(run: RunData) -> dict[str, np.ndarray]:
    """``energy.model = "fastsim"``: the egos' fuel figures from FASTSim on their realised
    speed and grade (`analysis.cycle_energy.fastsim_ego_energy`)."""
    from analysis.cycle_energy import fastsim_ego_energy

    sig = run.signals
    return fastsim_ego_energy(run.time_s, sig["speed_mps"][:, 1:], sig["grade_pct"][:, 1:],
                              run.energy, vehicle_resource=run.scenario.energy.fastsim_vehicle)


def _metrics(run: RunData, command_line: str | None,
             ss: dict[str, Any] | None) -> dict[str, Any]:
    """The metrics of a run, from its arrays; ``ss``: its string stability
    (`_string_stability`).  With ``energy.model = "fastsim"`` the egos' fuel figures are
    FASTSim's first.  Their wall times go into ``run.timings_s``, which the metrics carry
    as ``timings_s``."""
    clock = StageClock(run.timings_s)
    if run.energy and run.scenario.energy.model == "fastsim":
        with clock.stage("fastsim_s"):
            run.energy = _fastsim_energy(run)
    with clock.stage("metrics_s"):
        metrics = run_metrics_of(run, None, string_stability=ss, command_line=command_line)
    metrics["timings_s"] = run.timings_s
    return metrics


def _lazy_table(run: RunData) -> Any:
    """The run's tidy table, made when `Result.timeseries` is first read."""
    return lambda: timeseries_table(run).to_pandas()


def _write_files(d: Path, sc: Scenario, df: pd.DataFrame, metrics: dict[str, Any], *,
                 plots: bool) -> None:
    """The files of a saved `Result` (besides the SUMO files and the recording)."""
    (d / "scenario.toml").write_text(scenario_toml(sc), encoding="utf-8")
    write_timeseries(df, d / "timeseries.parquet")
    if plots:
        from analysis.plots import write_run_figures

        write_run_figures(df, d, metrics.get("string_stability"), metrics.get("events") or ())
    (d / "metrics.json").write_text(json.dumps(jsonable(metrics), indent=2))


def run_scenario(
    sc: Scenario,
    out: str | Path | None = None,
    *,
    overwrite: bool = False,
    protect: Sequence[Path] = (),
    gui: bool = False,
    gui_delay_ms: float | None = None,
    use_traci: bool = False,
    progress: bool = True,
    recording: bool | None = None,
    command_line: str | None = None,
    output_worker: bool | None = None,
    keep_shared: bool = False,
) -> Result:
    """Run ``sc`` in SUMO; write its files into ``out`` if given; return the `Result`.

    With ``out`` the outputs are staged and moved into place at the end
    (`StagedOutput`): an existing ``out`` must be empty or a previous run (replaced
    only with ``overwrite``); ``protect`` names inputs (the scenario file) whose
    directory is never a target.  SUMO writes its own outputs (``output.sumo``)
    into the staged directory during the run.  Without ``out`` nothing is written
    (SUMO's files live in a temporary directory), and ``output.sumo`` is refused.
    Raises `ConfigError` (before anything is written) for bad input,
    `OutputPathError` (a `ConfigError`) for a refused path.

    ``output_worker``: the recording and the figures are written by a second process
    (`scenarios.outputs.worker`, started with the run so that its imports overlap the
    loop) while this one writes the Parquet table and the metrics; None: where it pays
    (two or more CPUs), False: in this process.  The files are the same.  With workers
    the run's buffers are shared memory (`scenarios.cosim.shared_buffers`, two file
    descriptors while they live); the returned `Result` holds private copies of them
    (a list of results kept in a notebook then holds no descriptor), unless
    ``keep_shared`` (a caller that drops the result at once: the command line).
    """
    def cosim(work_dir: Path, on_loop_end: Any = None, shared: bool = False) -> RunData:
        return run_cosim(sc, work_dir, gui=gui, gui_delay_ms=gui_delay_ms,
                         use_traci=use_traci, progress=progress, on_loop_end=on_loop_end,
                         shared_buffers=shared)

    if out is None:
        if sc.output.sumo:
            raise ConfigError("output.sumo", list(sc.output.sumo),
                              "SUMO's own outputs are written into a run directory only "
                              "(give out=..., or --out)")
        with tempfile.TemporaryDirectory(prefix="hev-acc-") as tmp:
            run = cosim(Path(tmp))
            metrics = _metrics(run, command_line, _string_stability(run))
            return _result(sc, _lazy_table(run), metrics, run, Path(tmp))
    rec = bool(sc.output.recording if recording is None else recording)
    plots = bool(sc.output.plots)
    with StagedOutput(Path(out), "run", overwrite=overwrite, protect=protect) as stage, \
            _output_workers(recording=rec, plots=plots, verdict=has_string(sc),
                            allowed=output_worker) as workers:
        d = stage.path
        t0 = time.perf_counter()
        sent: dict[str, float] = {}  # the figures' job, sent when the loop ended
        # With workers, the recorder's buffers are shared memory the workers map: the
        # jobs send where the arrays are, not their bytes.
        run = cosim(d, (lambda view: _figures_to_worker(view, d, workers["figures"], sent))
                    if "figures" in workers else None, shared=bool(workers))
        t_out = time.perf_counter()
        clock = StageClock(run.timings_s)
        side: dict[str, float] = {}
        if sent:
            clock.add("figures_send_s", sent["figures_send_s"])
        # While the workers read the buffers (mapped, not copied), this process only
        # reads them: written to, they would raise here rather than change a file there.
        with _read_only(run.signals) if workers else contextlib.nullcontext():
            if workers:  # the figures, the recording, the table and the verdict there
                ss = _outputs_to_workers(run, d, workers, clock, recording=rec,
                                         figures_sent=bool(sent))
            else:
                ss = _string_stability(run)
                side = write_worker_outputs(**outputs_job(run, d, ss, recording=rec,
                                                          plots=plots, parquet=True))
            (d / "scenario.toml").write_text(scenario_toml(sc), encoding="utf-8")
            metrics = _metrics(run, command_line, ss)
            if workers:
                with clock.stage("worker_wait_s"):
                    for w in workers.values():
                        while w.pending:
                            for name, seconds in w.result().items():
                                side[name] = side.get(name, 0.0) + seconds
        for name in ("parquet_s", "recording_s", "figures_s"):
            if name in side:  # in a worker: beside the stages above, not after them
                clock.add(name, side[name])
        if "recording_s" in side:
            metrics["recording_time_s"] = side["recording_s"]
        clock.add("outputs_s", time.perf_counter() - t_out)
        clock.add("run_s", time.perf_counter() - t0)
        (d / "metrics.json").write_text(json.dumps(jsonable(metrics), indent=2))
        saved = stage.commit()
    if workers and not keep_shared:  # the data out of the shared region: it closes
        run.signals = {name: np.array(a) for name, a in run.signals.items()}
    return _result(sc, _lazy_table(run), metrics, run, saved, saved_to=saved)


@contextlib.contextmanager
def _read_only(arrays: dict[str, np.ndarray]) -> Iterator[None]:
    """The arrays read-only for the block, then as they were."""
    was = {name: a.flags.writeable for name, a in arrays.items()}
    for a in arrays.values():
        a.flags.writeable = False
    try:
        yield
    finally:
        for name, a in arrays.items():
            if was[name]:
                a.flags.writeable = True


def _figures_to_worker(view: LoopEnd, d: Path, worker: OutputWorker,
                       sent: dict[str, float]) -> None:
    """The run's figures (but the verdict's, `write_string_figure`) to the figures'
    worker as soon as the loop has ended (`run_cosim`'s ``on_loop_end``): they read
    only what the loop recorded, so they are drawn while this process finishes the run
    (the powertrain, the 3-D positions: ~0.2 s at 100 egos over 400 s)."""
    t0 = time.perf_counter()
    worker.submit("run_outputs", **outputs_job(view, d, None, plots=True))
    sent["figures_send_s"] = time.perf_counter() - t0


def _outputs_to_workers(run: RunData, d: Path, workers: dict[str, OutputWorker],
                        clock: StageClock, *, recording: bool,
                        figures_sent: bool = False) -> dict[str, Any] | None:
    """Send a run's output jobs to its workers (`_output_workers`); returns the run's
    string-stability verdict (`_string_stability`; None for fewer than two egos).
    ``figures_sent``: the figures' job went when the loop ended (`_figures_to_worker`);
    the figures' worker then takes the table alone, where it takes it.

    The verdict's worker computes the verdict (it imported the study, with
    python-control and scipy, ~0.6 s, while the loop ran) while the figures' worker
    starts on the figures that do not show it; then the files' worker writes the table
    (or not: see below) and the recording, and the figures' worker draws
    ``string_amplification.png``.  If the verdict's worker is still importing when the
    loop ends (a busy machine starves its niced imports), it is closed and this process
    computes the verdict itself (the same numbers), unless ``HEV_ACC_OUTPUT_WORKER=1``
    asks for the workers whatever the load.  The answers are read by the caller
    (`OutputWorker.pending`)."""
    # The table goes with the figures when the recording is large: the figures hardly
    # grow with the string, the table and the recording do.
    big = recording and run.time_s.size * len(run.vehicle_ids) > PARQUET_WITH_FIGURES_VALUES
    table_with_figures = "figures" in workers and big
    verdict = has_string(run.scenario)
    in_worker = "verdict" in workers and (workers["verdict"].preloaded()
                                          or forced_workers())
    if "verdict" in workers and not in_worker:
        workers["verdict"].close()  # still importing: its CPU goes to the others now
    with clock.stage("worker_send_s"):
        if in_worker:
            workers["verdict"].submit("string_verdict", **verdict_job(run))
        if "figures" in workers and not figures_sent:
            workers["figures"].submit("run_outputs", **outputs_job(
                run, d, None, plots=True, parquet=table_with_figures))
        elif table_with_figures:
            workers["figures"].submit("run_outputs", **outputs_job(run, d, None, parquet=True))
    ss = None
    if verdict and not in_worker:
        ss = _string_stability(run)
    elif verdict:
        with clock.stage("string_stability_wait_s"):
            got = workers["verdict"].result()
        clock.add("string_stability_s", got["string_stability_s"])
        ss = got["string_stability"]
    with clock.stage("worker_send_s"):
        workers["files"].submit("run_outputs", **outputs_job(
            run, d, ss, recording=recording, parquet=not table_with_figures))
        if "figures" in workers and ss is not None:
            workers["figures"].submit("string_figure", out_dir=str(d), string_stability=ss)
    return ss


@contextlib.contextmanager
def _output_workers(*, recording: bool, plots: bool, verdict: bool,
                    allowed: bool | None) -> Iterator[dict[str, OutputWorker]]:
    """The run's output workers (`scenarios.outputs.worker`), importing what their jobs
    need while the run goes on: ``files`` (the Parquet table, the recording),
    ``figures`` (matplotlib) and, with ``verdict``, ``verdict`` (the string-stability
    study: python-control, scipy); none when not allowed (``allowed=False``) or where
    they do not pay (one CPU)."""
    if allowed is False or not worker_enabled():
        yield {}
        return
    with contextlib.ExitStack() as stack:
        workers = {}
        if plots:
            workers["figures"] = stack.enter_context(OutputWorker(FIGURES_PRELOAD))
        workers["files"] = stack.enter_context(OutputWorker(
            FILES_PRELOAD + (RECORDING_PRELOAD if recording else ())))
        if verdict:
            workers["verdict"] = stack.enter_context(OutputWorker(STUDY_PRELOAD))
        try:
            yield workers
        finally:  # every child told first, then each reaped: their exits overlap
            for w in workers.values():
                w.end_input()


def _result(sc: Scenario, df: Any, metrics: dict[str, Any], run: RunData, d: Path,
            saved_to: Path | None = None) -> Result:
    """The `Result` of a run whose SUMO files (route file, ``run.sumocfg``, network copy)
    are in ``d``."""
    routes, config, network = ((d / name).read_text(encoding="utf-8")
                               for name in (ROUTE_FILE, CONFIG_FILE, NETWORK_FILE))
    return Result(sc, df, metrics, routes, run.road_xyz, _lengths_by_id(run), saved_to=saved_to,
                  sumocfg_xml=config, network_xml=network, lanes=mixed_traffic_lanes(run))


def run_to_dir(
    sc: Scenario,
    out_dir: Path,
    *,
    gui: bool = False,
    use_traci: bool = False,
    progress: bool = True,
    recording: bool | None = None,
    overwrite: bool = False,
    protect: Sequence[Path] = (),
) -> dict[str, Any]:
    """`run_scenario` into ``out_dir``; return the metrics dict."""
    # A sweep's runs already fill the cores (one per worker): no output worker.
    return run_scenario(sc, out_dir, overwrite=overwrite, protect=protect, gui=gui,
                        use_traci=use_traci, progress=progress, recording=recording,
                        output_worker=False).metrics

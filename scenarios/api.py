"""The Python API: what a notebook needs, in one call each.

>>> from scenarios import run
>>> res = run("cut_in", overrides={"simulation.duration_s": 60, "ego.count": 2})  # doctest: +SKIP
>>> res.timeseries.query("vehicle == 'ego0'")[["time_s", "gap_m"]].head()  # doctest: +SKIP
>>> res.metrics["overall"]["min_gap_m"]                                     # doctest: +SKIP
>>> res.save("runs/cut_in")                                                 # doctest: +SKIP
>>> report = string_stability("platoon_sine", time_gaps_s=[1.0, 2.0])      # doctest: +SKIP
>>> summary = sweep("time_gap", workers=2)                                  # doctest: +SKIP

Nothing is written unless ``out`` is given (or `Result.save` is called); the rules
for output directories are those of the command line (`scenarios.outputs.files`).
Runs may follow each other in one process (libsumo is closed after each).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from scenarios.config.schema import Scenario
from scenarios.outputs.writer import Result

__all__ = ["Result", "load", "run", "string_stability", "sweep"]


def load(scenario: str | Path | Scenario | None = None,
         overrides: Mapping[str, Any] | None = None) -> Scenario:
    """A validated scenario: a bundled name (``"cut_in"``), a TOML path, or a `Scenario`,
    with dotted ``overrides`` applied (``{"ego.count": 5}``).  None: ``highway``.

    A path that exists wins over a bundled name.

    Examples
    --------
    >>> sc = load("cut_in", {"ego.controller": "pid"})
    >>> sc.ego.controller, sc.cut_in.enabled
    ('pid', True)
    """
    from scenarios.config import catalog
    from scenarios.config.schema import apply_overrides

    if isinstance(scenario, Scenario):
        return apply_overrides(scenario, dict(overrides)) if overrides else scenario
    return catalog.load(scenario, dict(overrides) if overrides else None)


def run(scenario: str | Path | Scenario | None = None, overrides: Mapping[str, Any] | None = None,
        out: str | Path | None = None, *, overwrite: bool = False, progress: bool = False,
        recording: bool | None = None) -> Result:
    """Run a scenario in SUMO and return its `Result`.

    Parameters
    ----------
    scenario : str, Path, Scenario or None
        A bundled scenario's name, a scenario file, or a `Scenario` (see `load`).
    overrides : mapping, optional
        Dotted fields set on the scenario (``{"ego.controller": "pid"}``), checked like
        a scenario file.
    out : str or Path, optional
        Write the run's files there too (as ``hev-acc run --out``).
    overwrite : bool
        Replace a previous run in ``out``.
    progress : bool
        Show a progress bar.
    recording : bool, optional
        Write the Rerun recording into ``out`` (default: the scenario's setting).

    Returns
    -------
    Result
        ``.timeseries`` (pandas DataFrame, the Parquet table), ``.metrics`` (dict, as
        metrics.json), ``.scenario``, ``.save(dir)``.

    Examples
    --------
    >>> res = run("cut_in", {"simulation.duration_s": 60})            # doctest: +SKIP
    >>> res.metrics["overall"]["collisions"]                           # doctest: +SKIP
    0
    >>> res.timeseries.groupby("vehicle")["gap_m"].min()               # doctest: +SKIP
    """
    from scenarios.outputs.writer import run_scenario

    sc = load(scenario, overrides)
    return run_scenario(sc, out, overwrite=overwrite, progress=progress, recording=recording,
                        command_line="python: scenarios.run")


def string_stability(scenario: str | Path | Scenario | None = "platoon_sine",
                     overrides: Mapping[str, Any] | None = None, *,
                     time_gaps_s: list[float] | None = None, sumo: bool = True,
                     out: str | Path | None = None, overwrite: bool = False) -> dict[str, Any]:
    """The string-stability study (``hev-acc string-stability``) as a report dict.

    The analytic ``|Gamma(jw)|`` at each time gap (default: the scenario's) and, with
    ``sumo``, a SUMO run at each; files only with ``out``.  See
    `scenarios.experiments.string_study.string_stability_study`.

    Examples
    --------
    >>> rep = string_stability("platoon_sine", {"ego.controller": "pid"},
    ...                        time_gaps_s=[1.2, 2.0], sumo=False)
    >>> rep["analysis"]["time_gaps"]["2.000"]["stable"]
    True
    """
    from scenarios.experiments.string_study import string_stability_study

    sc = load(scenario, overrides)
    return string_stability_study(sc, out, time_gaps_s=time_gaps_s, sumo=sumo,
                                  overwrite=overwrite)


def sweep(sweep_file: str | Path = "time_gap", out: str | Path | None = None, *,
          workers: int = 2, scheduler: str | None = None, progress: bool = False,
          isolation: str | None = None) -> Any:
    """A sweep (``hev-acc sweep``) on Dask; returns the summary (a pandas DataFrame).

    ``sweep_file``: a sweep TOML or a bundled sweep's name.  Without ``out`` the runs
    go to a temporary directory, removed afterwards (only on a local cluster: the
    workers of a remote ``scheduler`` must see ``out``).

    Examples
    --------
    >>> df = sweep("time_gap", workers=2)                              # doctest: +SKIP
    >>> df.groupby("ego.controller")["string_stability.l2_gain_max"].max()  # doctest: +SKIP
    """
    from acc_ctrl.errors import ConfigError
    from scenarios.config import catalog
    from scenarios.experiments.sweep import run_sweep

    path = catalog.sweep_path(sweep_file)
    if out is not None:
        return run_sweep(path, out, workers=workers, scheduler=scheduler, progress=progress,
                         isolation=isolation)  # type: ignore[arg-type]
    if scheduler is not None:
        raise ConfigError("out", None, "a sweep on a scheduler needs an out directory that "
                          "every worker sees")
    import tempfile

    with tempfile.TemporaryDirectory(prefix="hev-acc-sweep-") as tmp:
        return run_sweep(path, Path(tmp) / "sweep", workers=workers, progress=progress,
                         isolation=isolation)  # type: ignore[arg-type]

"""The Python API: what a notebook needs, in one call each.

>>> from scenarios import run
>>> res = run("cut_in", overrides={"simulation.duration_s": 60, "ego.count": 2})  # doctest: +SKIP
>>> res.timeseries.query("vehicle == 'ego0'")[["time_s", "gap_m"]].head()  # doctest: +SKIP
>>> res.metrics["overall"]["min_gap_m"]                                     # doctest: +SKIP
>>> res.save("runs/cut_in")                                                 # doctest: +SKIP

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

__all__ = ["Result", "load", "run"]


def load(scenario: str | Path | Scenario | None = None,
         overrides: Mapping[str, Any] | None = None) -> Scenario:
    """A validated scenario: a bundled name (``"cut_in"``), a TOML path, or a `Scenario`,
    with dotted ``overrides`` applied (``{"ego.count": 5}``).  None: ``highway``.

    A path that exists wins over a bundled name.
    """
    from scenarios.config.schema import apply_overrides, bundled_scenario_path, load_scenario

    if isinstance(scenario, Scenario):
        sc = scenario
    elif scenario is None:
        sc = load_scenario(bundled_scenario_path("highway"))
    elif Path(scenario).is_file():
        sc = load_scenario(Path(scenario))
    else:
        sc = load_scenario(bundled_scenario_path(str(scenario)))
    return apply_overrides(sc, dict(overrides)) if overrides else sc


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
    """
    from scenarios.outputs.writer import run_scenario

    sc = load(scenario, overrides)
    return run_scenario(sc, out, overwrite=overwrite, progress=progress, recording=recording,
                        command_line="python: scenarios.run")

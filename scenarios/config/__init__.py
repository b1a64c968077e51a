"""Scenario configuration: the file format, loading by name or path, left-out values.

``load(scenario, overrides)`` is what the commands call: a path or a bundled name
(`scenarios.config.catalog`), validated (`scenarios.config.schema`), with dotted
overrides applied.  `scenarios.config.resolve` gives the values a scenario leaves to
the tool; `scenarios.config.settings` holds the process-wide verbosity.
"""

from scenarios.config.catalog import bundled_scenarios, bundled_sweeps, load, scenario_path
from scenarios.config.errors import ConfigErrors, error_list
from scenarios.config.schema import (
    Scenario,
    apply_overrides,
    bundled_scenario_path,
    load_scenario,
    scenario_from_dict,
    vehicle_params,
)

__all__ = [
    "ConfigErrors", "Scenario", "apply_overrides", "bundled_scenario_path", "bundled_scenarios",
    "bundled_sweeps", "error_list", "load", "load_scenario", "scenario_from_dict",
    "scenario_path", "vehicle_params",
]

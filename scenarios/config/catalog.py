"""The bundled scenarios and sweeps, and loading a scenario by name or path.

A scenario is named on the command line by a path or by the name of a bundled one
(``cut_in`` for ``scenarios/cut_in.toml``); a file that exists wins over a name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from acc_ctrl.errors import ConfigError
from scenarios.config.errors import did_you_mean

#: Where the bundled scenarios (``*.toml``) and sweeps (``sweeps/*.toml``) are.
CATALOG_DIR = Path(__file__).resolve().parents[1]
SWEEPS_DIR = CATALOG_DIR / "sweeps"
DEFAULT_SCENARIO = "highway"

__all__ = ["CATALOG_DIR", "DEFAULT_SCENARIO", "Entry", "bundled_scenarios", "bundled_sweeps",
           "load", "scenario_path", "sweep_path"]


@dataclass(frozen=True)
class Entry:
    """A bundled scenario or sweep: its name, its ``description`` and its file."""

    name: str
    description: str
    path: Path


def _entries(folder: Path) -> list[Entry]:
    import tomllib

    out = []
    for p in sorted(folder.glob("*.toml")):
        try:
            desc = tomllib.loads(p.read_text(encoding="utf-8")).get("description", "")
        except (OSError, ValueError):
            desc = ""
        out.append(Entry(p.stem, str(desc) if isinstance(desc, str) else "", p))
    return out


def bundled_scenarios() -> list[Entry]:
    """The bundled scenarios, by name."""
    return _entries(CATALOG_DIR)


def bundled_sweeps() -> list[Entry]:
    """The bundled sweeps, by name."""
    return _entries(SWEEPS_DIR)


def _resolve(given: str | Path, entries: list[Entry], what: str) -> Path:
    p = Path(given).expanduser()
    if p.is_file():
        return p
    text = str(given)
    name = text.removesuffix(".toml")
    is_name = "/" not in text and "\\" not in text and not text.startswith(".")
    if is_name:
        for e in entries:
            if e.name == name:
                return e.path
    names = [e.name for e in entries]
    close = did_you_mean(name, names) if is_name else None
    hint = f" (did you mean {close}?)" if close else ""
    raise ConfigError(what, text, f"no such file, nor a bundled {what}{hint}; "
                      f"bundled: {', '.join(names)} (hev-acc list)")


def scenario_path(scenario: str | Path | None, default: str = DEFAULT_SCENARIO) -> Path:
    """The file of ``scenario``: a path that exists, else a bundled scenario's name.

    None: the bundled ``default``.  `ConfigError` (field ``scenario``) otherwise.
    """
    return _resolve(default if scenario is None else scenario, bundled_scenarios(), "scenario")


def sweep_path(sweep: str | Path) -> Path:
    """The file of ``sweep``: a path that exists, else a bundled sweep's name."""
    return _resolve(sweep, bundled_sweeps(), "sweep")


def load(scenario: str | Path | None, overrides: dict[str, Any] | None = None, *,
         default: str = DEFAULT_SCENARIO) -> Any:
    """Load a scenario by path or bundled name (None: ``default``) and apply ``overrides``.

    ``overrides`` are dotted fields (``{"ego.time_gap_s": 1.2}``), checked like the
    file (`scenarios.config.schema.apply_overrides`).  Returns the `Scenario` as given
    (not resolved).
    """
    from scenarios.config.schema import apply_overrides, load_scenario

    sc = load_scenario(scenario_path(scenario, default))
    return apply_overrides(sc, overrides) if overrides else sc

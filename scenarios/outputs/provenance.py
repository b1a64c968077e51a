"""Where a result comes from: versions, platform, command line, scenario hash, seed."""

from __future__ import annotations

import functools
import hashlib
import json
import platform
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

#: Distributions whose versions every metrics.json records (name -> distribution).
_VERSIONED = {"hev_acc": "hev-acc", "sumo": "eclipse-sumo", "libsumo": "libsumo",
              "rerun": "rerun-sdk", "numpy": "numpy", "pandas": "pandas",
              "python_control": "control"}


@functools.cache
def versions() -> dict[str, str | None]:
    """Installed versions of hev-acc and what it builds on (None: not installed)."""
    out: dict[str, str | None] = {}
    for key, dist in _VERSIONED.items():
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = None
    out["python"] = platform.python_version()
    return out


def scenario_hash(scenario: dict[str, Any]) -> str:
    """16 hex digits of the sha256 of a resolved scenario's canonical JSON.

    ``base_dir`` (where the scenario file lies) is left out and a relative
    ``road.csv`` is made absolute, so the hash names what is simulated, not where the
    files are.  Sweeps key their runs by it.
    """
    d = json.loads(json.dumps(scenario, default=str))
    base_dir = d.pop("base_dir", ".")
    csv = d.get("road", {}).get("csv", "bundled")
    if csv != "bundled" and not Path(csv).is_absolute():
        d["road"]["csv"] = str((Path(base_dir) / csv).resolve())
    return canonical_hash(d)


def canonical_hash(obj: Any) -> str:
    """16 hex digits of the sha256 of ``obj``'s canonical JSON (sorted keys; values JSON
    cannot hold, such as TOML dates, as their text)."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def provenance(scenario: dict[str, Any], seed: int, command_line: str | None) -> dict[str, Any]:
    """The provenance block of metrics.json."""
    return {
        "versions": dict(versions()),
        "platform": platform.platform(),
        "command_line": command_line if command_line is not None else _python_call(),
        "scenario_hash": scenario_hash(scenario),
        "seed": int(seed),
    }


def _python_call() -> str:
    return "python: " + " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv else "python"

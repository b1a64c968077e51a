"""The scenario format as a JSON Schema (draft 2020-12), for editors: ``hev-acc schema``.

Built from the dataclasses of `scenarios.config.schema`: every field with its type,
default, description (the ``Attributes`` section of its class's docstring; the unit
is in the text and in the field's name), enum values, the bounds kept in the fields'
metadata, and which ``[lead.profile]`` fields each kind reads.  ``[ego.vehicle]`` is
described from `acc_ctrl.params.VehicleParams`.  Checks that need several fields
(``plant_substep_s`` divides ``step_length_s``, the lead's lane exists, ...) and those
against the road file are only in the tool: a file that passes the schema may still
be refused, never the other way round.
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from typing import Any, Literal, get_args, get_origin

from scenarios.config import schema as S

SCHEMA_ID = "https://hev-acc.invalid/scenario.schema.json"

__all__ = ["UNITS", "field_docs", "scenario_json_schema", "unit_of"]


def field_docs(cls: type) -> dict[str, str]:
    """Descriptions of a class's fields from the numpydoc ``Attributes`` (or
    ``Parameters``) section of its docstring: ``name : type`` then indented text."""
    doc = typing.cast(str, cls.__doc__ or "")
    lines = doc.expandtabs().splitlines()
    out: dict[str, str] = {}
    in_section = False
    name: str | None = None
    for i, line in enumerate(lines):
        stripped = line.strip()
        nxt = lines[i + 1].strip() if i + 1 < len(lines) else ""
        if stripped in ("Attributes", "Parameters") and set(nxt) == {"-"}:
            in_section, name = True, None
            continue
        if not in_section or set(stripped) == {"-"}:
            continue
        if stripped and set(nxt) == {"-"}:  # the next section starts
            break
        m = re.match(r"^    ([A-Za-z_][\w, ]*) : .+$", line)
        if m:
            names = [n.strip() for n in m.group(1).split(",")]
            name = names[0]
            for n in names:
                out[n] = ""
            current = names
            continue
        if name is not None and stripped:
            for n in current:
                out[n] = (out[n] + " " + stripped).strip()
    return out


#: Unit of a field from the suffix of its name (longest suffix first).
UNITS: tuple[tuple[str, str], ...] = (
    ("_n_per_s", "N/s"), ("_ns2pm2", "N s^2/m^2"), ("_per_s", "1/s"), ("_mps2", "m/s^2"),
    ("_mps", "m/s"), ("_hz", "Hz"), ("_kg", "kg"), ("_s", "s"), ("_m", "m"), ("_n", "N"),
    ("_w", "W"), ("_j", "J"),
)


def unit_of(name: str) -> str | None:
    """The unit a field's name ends in (``time_gap_s`` -> ``s``), or None."""
    for suffix, unit in UNITS:
        if name.endswith(suffix):
            return unit
    return None


def _type_schema(tp: Any) -> dict[str, Any]:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        (inner,) = [a for a in get_args(tp) if a is not type(None)]
        return _type_schema(inner)
    if origin is Literal:
        return {"type": "string", "enum": list(get_args(tp))}
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        return {"type": "integer"}
    if tp is float:
        return {"type": "number"}
    if tp is str:
        return {"type": "string"}
    if tp is S.VTypeAttributes:
        return {"type": "object", "description": "SUMO vType attributes (numbers)",
                "additionalProperties": {"type": "number"}}
    if origin is tuple:
        inner = get_args(tp)[0]
        if dataclasses.is_dataclass(inner):  # a list of tables ([[manoeuvre]])
            return {"type": "array", "items": _section(inner)}  # type: ignore[arg-type]
        return {"type": "array", "items": _type_schema(inner)}
    raise TypeError(f"no JSON Schema for {tp!r}")


def _bounds_schema(bounds: tuple[str, float, float | None] | None) -> dict[str, Any]:
    if bounds is None:
        return {}
    kind, lo, hi = bounds
    out: dict[str, Any] = {"exclusiveMinimum" if kind == "gt" else "minimum": lo}
    if hi is not None:
        out["maximum"] = hi
    return out


def _section(cls: type) -> dict[str, Any]:
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    props: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name == "base_dir":
            continue
        tp = hints[f.name]
        if tp is S.VehicleOverrides:
            prop = _vehicle_schema()
        elif dataclasses.is_dataclass(tp):
            prop = _section(tp)  # type: ignore[arg-type]
        else:
            prop = _type_schema(tp)
            bounds = _bounds_schema(f.metadata.get("bounds"))
            bounds.update(f.metadata.get("schema", {}))
            if prop.get("type") == "array":
                prop["items"].update(bounds)
            else:
                prop.update(bounds)
            unit = unit_of(f.name)
            if unit:
                prop["unit"] = unit
            if f.default is not dataclasses.MISSING and f.default is not None:
                default = f.default
                prop["default"] = list(default) if isinstance(default, tuple) else default
        text = docs.get(f.name, "")
        if text:
            prop = {"description": text, **prop}
        props[f.name] = prop
    out: dict[str, Any] = {"type": "object"}
    summary = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
    if summary:
        out["description"] = summary
    out["properties"] = props
    out["additionalProperties"] = False
    if cls is S.ProfileConfig:
        out["allOf"] = _profile_kinds()
    return out


def _profile_kinds() -> list[dict[str, Any]]:
    rules = []
    for kind, fields in S.PROFILE_FIELDS.items():
        cond: dict[str, Any] = {"properties": {"kind": {"const": kind}}}
        if kind != S.ProfileConfig.kind:  # a missing kind is the default one
            cond["required"] = ["kind"]
        rules.append({"if": cond, "then": {"propertyNames": {"enum": ["kind", *fields]}}})
    return rules


def _vehicle_schema() -> dict[str, Any]:
    from acc_ctrl.params import VehicleParams

    docs = field_docs(VehicleParams)
    props: dict[str, Any] = {}
    for f in dataclasses.fields(VehicleParams):
        prop: dict[str, Any] = {"type": "number", "default": f.default}
        if unit_of(f.name):
            prop["unit"] = unit_of(f.name)
        check = f.metadata.get("check")
        if check is not None:
            lo, hi, lo_open = check
            if lo != float("-inf"):
                prop["exclusiveMinimum" if lo_open else "minimum"] = lo
            if hi is not None:
                prop["maximum"] = hi
        if docs.get(f.name):
            prop = {"description": docs[f.name], **prop}
        props[f.name] = prop
    return {"type": "object", "description": "Overrides of the egos' vehicle parameters "
            "(acc_ctrl.params.VehicleParams; default: the paper's vehicle).",
            "properties": props, "additionalProperties": False}


def scenario_json_schema() -> dict[str, Any]:
    """The JSON Schema of a scenario file (a TOML file read as JSON data)."""
    body = _section(S.Scenario)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "hev-acc scenario",
        "description": "A scenario of hev-acc (TOML). Every key is optional; the defaults "
                       "are the bundled highway scenario. Units are in the names "
                       "(_s seconds, _m metres, _mps m/s, _mps2 m/s^2, _hz Hz, _kg kg, "
                       "_n newtons, _per_s 1/s).",
        **{k: v for k, v in body.items() if k != "description"},
    }

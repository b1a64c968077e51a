"""Bad input, fuzzed: every invalid scenario or road file ends the same way.

``hev-acc run`` on bad input exits with status 2 and prints exactly one line per error,
``hev-acc: error: field: value: reason``, naming the dotted field (or the road file's
``row N``) and the value's ``repr``; no traceback, nothing on stdout, and no output
directory that looks complete: neither ``--out`` nor a ``.<name>.tmp-*`` sibling is
left behind.  A file with one defect gives exactly one line (no follow-up errors); a
file with several defects gives exactly one line for each, all at once.

Inputs are generated with hypothesis: a valid scenario (the bundled ``highway``, with
a few ``[ego.vehicle]`` entries so that section has fields too) is mutated at a random
path, or a valid road CSV (both layouts) gets one defect.  Mutations that happen to
be valid are discarded with ``assume`` *before* the CLI runs, so SUMO never starts:
all of these fail in validation, most of them before the temporary output directory
exists, some (road files, road-length checks) after it.
"""

from __future__ import annotations

import contextlib
import decimal
import io
import math
import re
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import scenarios.outputs.writer
from acc_ctrl.errors import ConfigError
from scenarios import cli
from scenarios.config.schema import (
    apply_overrides,
    bundled_scenario_path,
    load_scenario,
    scenario_from_dict,
)
from sumo_nets.road import RoadProfile, read_road_csv, write_road_csv

FUZZ = settings(max_examples=50, deadline=None)
FEW = settings(max_examples=20, deadline=None)
RUN_FLAGS = ("--no-progress", "--no-recording")
SHORT = ("--duration", "5")
ERROR_PREFIX = "hev-acc: error: "
# A bare TOML key: shown as is in field names (others are quoted, repr-style).
BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


# ----------------------------------------------------------------------- the CLI
@dataclass(frozen=True)
class Outcome:
    """What one ``hev-acc run`` did."""

    code: int
    stdout: str
    stderr: str
    out: Path

    @property
    def lines(self) -> list[str]:
        """The error lines without their prefix (every line of stderr must have it)."""
        lines = self.stderr.splitlines()
        assert lines, "expected an error on stderr, got nothing"
        for line in lines:
            assert line.startswith(ERROR_PREFIX), line
        return [line[len(ERROR_PREFIX):] for line in lines]

    @property
    def line(self) -> str:
        """The error line without its prefix (after checking there is exactly one)."""
        lines = self.lines
        assert len(lines) == 1, f"expected one line on stderr, got {self.stderr!r}"
        return lines[0]


def run_cli(workdir: Path, *args: str) -> Outcome:
    """``hev-acc run ARGS --out WORKDIR/out`` in-process, stdout and stderr captured."""
    out_dir = workdir / "out"
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = cli.main(["run", *args, "--out", str(out_dir), *RUN_FLAGS])
    return Outcome(code, so.getvalue(), se.getvalue(), out_dir)


def assert_nothing_left(res: Outcome) -> None:
    assert "Traceback" not in res.stderr, res.stderr
    assert res.code == cli.EXIT_BAD_INPUT, (res.code, res.stderr)
    assert res.stdout == "", res.stdout
    assert not res.out.exists(), "a failed run left its --out directory"
    left = sorted(res.out.parent.glob(f".{res.out.name}.tmp-*"))
    assert not left, f"a failed run left its temporary directory: {left}"


def assert_rejected(
    res: Outcome, field: str | None = None, value: str | None = None, reason: str | None = None
) -> str:
    """Exit 2, one ``hev-acc: error:`` line, no output left; return the line."""
    assert "Traceback" not in res.stderr, res.stderr
    line = res.line
    assert_nothing_left(res)
    if field is not None and value is not None:
        assert line.startswith(f"{field}: {value}: "), line
    elif field is not None:
        assert line.startswith(f"{field}: "), line
    if reason is not None:
        assert reason in line, line
    return line


@contextlib.contextmanager
def workdir() -> Iterator[Path]:
    """A fresh directory per hypothesis example (pytest's tmp_path is per test)."""
    with tempfile.TemporaryDirectory(prefix="hev-acc-bad-") as d:
        yield Path(d).resolve()


# ------------------------------------------------------------- scenario strategies
def _base_scenario() -> dict[str, Any]:
    # Resolved: the automatic values (lead start and speed, initial gap) are fields too.
    from scenarios.config.resolve import resolved

    d = resolved(load_scenario(bundled_scenario_path("highway"))).to_dict()
    d.pop("base_dir")
    d["ego"]["vehicle"] = {
        "mass_kg": 1500.0, "actuator_lag_s": 1.0, "actuator_delay_s": 0.2, "length_m": 4.54,
    }
    return d


BASE = _base_scenario()
VEHICLE = ("ego", "vehicle")


def _walk(d: dict[str, Any], path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    for k, v in d.items():
        yield (*path, k), v
        if isinstance(v, dict):
            yield from _walk(v, (*path, k))


LEAVES = [(p, v) for p, v in _walk(BASE) if not isinstance(v, dict)]
FLOAT_LEAVES = [(p, v) for p, v in LEAVES if isinstance(v, float)]
INT_LEAVES = [(p, v) for p, v in LEAVES if isinstance(v, int) and not isinstance(v, bool)]
SECTIONS = [()] + [p for p, v in _walk(BASE) if isinstance(v, dict)]


def dotted(path: tuple[str, ...]) -> str:
    return ".".join(path)


def with_value(path: tuple[str, ...], value: Any) -> dict[str, Any]:
    """A deep copy of BASE with ``path`` set to ``value``."""
    d = _deep_copy(BASE)
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return d


def _deep_copy(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deep_copy(v) for v in d]
    return d


def with_profile(d: dict[str, Any], **profile: Any) -> dict[str, Any]:
    """``d`` with a new ``[lead.profile]`` (the old one's fields may not apply to its kind)
    and an automatic initial lead speed (the new profile's)."""
    d["lead"]["profile"] = profile
    d["lead"].pop("initial_speed_mps", None)
    return d


def write_scenario(d: dict[str, Any], where: Path, name: str = "bad.toml") -> Path:
    p = where / name
    p.write_bytes(tomli_w.dumps(d).encode("utf-8"))
    return p


def assume_invalid(path: Path) -> None:
    """Discard the example if the file (with ``--duration 5``) is valid: SUMO would start."""
    try:
        apply_overrides(load_scenario(path), {"simulation.duration_s": 5.0})
    except ConfigError:
        return
    assume(False)


finite = st.floats(allow_nan=False, allow_infinity=False)
scalars = st.one_of(st.integers(), finite, st.text(max_size=8), st.booleans())
tables = st.dictionaries(st.text(min_size=1, max_size=4), scalars, max_size=2)


@st.composite
def wrong_type(draw: st.DrawFn, original: Any) -> tuple[Any, str]:
    """A value of the wrong type for a field holding ``original``; and the suffix the
    error names (``""`` for the field itself, ``"[0]"`` for a list's first entry)."""
    if isinstance(original, bool):
        return draw(st.one_of(st.integers(), finite, st.text(max_size=8), tables)), ""
    if isinstance(original, int):
        # float for int (3.0 too), string, bool, table
        return draw(st.one_of(finite, st.text(max_size=8), st.booleans(), tables)), ""
    if isinstance(original, float):
        return draw(st.one_of(st.text(max_size=8), st.booleans(), tables)), ""
    if isinstance(original, str):
        return draw(st.one_of(st.integers(), finite, st.booleans(), tables)), ""
    assert isinstance(original, list)  # lists of numbers
    if draw(st.booleans()):
        return draw(st.one_of(st.text(max_size=8), finite, st.booleans(), tables)), ""
    return [draw(st.one_of(st.text(max_size=8), st.booleans(), tables))], "[0]"


def shown(path: tuple[str, ...], value: Any) -> str:
    """The value as the message shows it: ``[ego.vehicle]`` numbers are read as floats."""
    in_vehicle = len(path) == 3 and path[:2] == VEHICLE
    if in_vehicle and isinstance(value, int) and not isinstance(value, bool):
        return repr(float(value))
    return repr(value)


# ----------------------------------------------------------- scenario properties
def test_base_scenario_is_valid() -> None:
    """The mutations start from a valid scenario, so each one is the only defect."""
    sc = scenario_from_dict(BASE)
    assert sc.ego.vehicle.values


@FUZZ
@given(data=st.data())
def test_wrong_type_anywhere_is_rejected(data: st.DataObject) -> None:
    path, original = data.draw(st.sampled_from(LEAVES + [(p, {}) for p in SECTIONS if p]))
    if isinstance(original, dict):  # a whole section replaced by a scalar
        value, suffix = data.draw(scalars), ""
    else:
        value, suffix = data.draw(wrong_type(original))
    with workdir() as wd:
        p = write_scenario(with_value(path, value), wd)
        assume_invalid(p)
        shown_value = shown(path, value[0] if suffix else value)
        assert_rejected(run_cli(wd, str(p), *SHORT), dotted(path) + suffix, shown_value)


@FUZZ
@given(
    section=st.sampled_from(SECTIONS),
    key=st.text(min_size=1, max_size=10),
    value=st.one_of(st.integers(), finite, st.booleans(), st.text(max_size=6)),
)
def test_unknown_key_at_any_level_is_rejected(
    section: tuple[str, ...], key: str, value: Any
) -> None:
    node = BASE
    for k in section:
        node = node[k]
    assume(key not in node and not (section == () and key == "base_dir"))
    assume(key not in section_fields(section))  # a real field the base leaves out
    d = with_value((*section, key), value) if section else {**_deep_copy(BASE), key: value}
    with workdir() as wd:
        p = write_scenario(d, wd)
        assume_invalid(p)
        res = run_cli(wd, str(p), *SHORT)
        if BARE_KEY.fullmatch(key):
            line = assert_rejected(res, dotted((*section, key)), shown(section + (key,), value))
            is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if section != VEHICLE or is_number:  # [ego.vehicle] checks the type first
                assert "unknown field" in line, line
        else:  # quoted in the message, so it stays one line
            quoted = (dotted(section) + "." if section else "") + repr(key)
            assert_rejected(res, quoted, shown(section + (key,), value))


def section_fields(section: tuple[str, ...]) -> set[str]:
    """The field names of a section of the schema (``[ego.vehicle]``: VehicleParams')."""
    import dataclasses
    import typing

    from acc_ctrl.params import VehicleParams
    from scenarios.config.schema import Scenario, VehicleOverrides

    cls: Any = Scenario
    for k in section:
        cls = typing.get_type_hints(cls)[k]
    if cls is VehicleOverrides:
        cls = VehicleParams
    return {f.name for f in dataclasses.fields(cls)}


@FUZZ
@given(data=st.data(), n=st.integers(2, 5))
def test_every_error_of_a_file_at_once(data: st.DataObject, n: int) -> None:
    """Several wrong types in one file: exactly one line for each, none for anything else."""
    leaves = data.draw(st.lists(st.sampled_from(LEAVES), min_size=n, max_size=n,
                                unique_by=lambda leaf: leaf[0]))
    d = _deep_copy(BASE)
    expected = set()
    for path, original in leaves:
        value, suffix = data.draw(wrong_type(original))
        node = d
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
        expected.add(f"{dotted(path) + suffix}: {shown(path, value[0] if suffix else value)}: ")
    with workdir() as wd:
        res = run_cli(wd, str(write_scenario(d, wd)), *SHORT)
        assert_nothing_left(res)
        lines = res.lines
        assert len(lines) == len(leaves), lines
        heads = {next((e for e in expected if line.startswith(e)), line) for line in lines}
        assert heads == expected, lines


def test_every_kind_of_error_at_once(tmp_path: Path) -> None:
    """Unknown fields with a suggestion, a wrong type, out of range, a field the profile's
    kind does not read, an unknown vehicle field: one line each, in one go."""
    p = tmp_path / "many.toml"
    p.write_text(
        "[simulation]\nstep_s = 0.1\n"
        "[ego]\ncontroler = 'pid'\ncount = 2.5\ntime_gap_s = -1.0\n"
        "[ego.vehicle]\nmass = 1500.0\n"
        "[lead.profile]\nkind = 'paper'\namplitude_mps = 2.0\n"
    )
    res = run_cli(tmp_path, str(p), *SHORT)
    assert_nothing_left(res)
    assert sorted(res.lines) == sorted([
        "simulation.step_s: 0.1: unknown field (did you mean simulation.step_length_s?)",
        "ego.controler: 'pid': unknown field (did you mean ego.controller?)",
        "ego.count: 2.5: must be an integer",
        "ego.time_gap_s: -1.0: must be in [0.001, 10.0]",
        "ego.vehicle.mass: 1500.0: unknown field (did you mean ego.vehicle.mass_kg?)",
        "lead.profile.amplitude_mps: 2.0: does not apply to kind 'paper' "
        "(it reads scale, filter_time_s)",
    ])


@FUZZ
@given(
    leaf=st.sampled_from(FLOAT_LEAVES + [(p, v) for p, v in LEAVES if isinstance(v, list)]),
    bad=st.sampled_from([math.nan, math.inf, -math.inf]),
)
def test_nan_and_inf_are_rejected_for_every_number(
    leaf: tuple[tuple[str, ...], Any], bad: float
) -> None:
    path, original = leaf
    value: Any = [bad] if isinstance(original, list) else bad
    field = dotted(path) + ("[0]" if isinstance(original, list) else "")
    with workdir() as wd:
        p = write_scenario(with_value(path, value), wd)
        assert_rejected(run_cli(wd, str(p), *SHORT), field, repr(bad), "must be finite")


@FUZZ
@given(
    leaf=st.sampled_from(FLOAT_LEAVES + INT_LEAVES),
    magnitude=st.sampled_from([0.0, 1e-300, 1e-3, 1.0, 1e3, 1e300]),
    negative=st.booleans(),
)
def test_out_of_range_numbers_name_their_section(
    leaf: tuple[tuple[str, ...], Any], magnitude: float, negative: bool
) -> None:
    """Extreme values: rejected by name, or (cross-field checks) by a sibling field."""
    path, original = leaf
    value: Any = -magnitude if negative else magnitude
    if isinstance(original, int):
        value = int(value) if abs(value) < 1e18 else (-1 if negative else 1) * 10**30
    scenario = with_value(path, value)
    if path == ("simulation", "step_length_s"):
        # the resolved radar cycle and latency are whole steps of the base's 0.1 s; left
        # out they follow the step (another step makes them errors of their own)
        for name in ("update_period_s", "latency_s"):
            scenario["ego"]["sensor"].pop(name, None)
    with workdir() as wd:
        p = write_scenario(scenario, wd)
        assume_invalid(p)
        line = assert_rejected(run_cli(wd, str(p), *SHORT))
        field, _, rest = line.partition(": ")
        if field == dotted(path):
            assert rest.startswith(shown(path, value) + ": "), line
        else:  # e.g. step_length_s vs plant_substep_s, delay_min_s vs delay_max_s
            assert field.rpartition(".")[0] == dotted(path[:-1]), line


@FEW
@given(st.one_of(st.text(max_size=60), st.binary(max_size=40).map(lambda b: b"\xff" + b)))
def test_garbage_scenario_file_is_rejected(content: str | bytes) -> None:
    with workdir() as wd:
        p = wd / "garbage.toml"
        if isinstance(content, str):
            p.write_text(content, encoding="utf-8")
        else:
            p.write_bytes(content)
        assume_invalid(p)
        assert_rejected(run_cli(wd, str(p), *SHORT))


def test_huge_integers_are_rejected(tmp_path: Path) -> None:
    """Beyond the float range, and beyond what int() parses from text (tomllib's ValueError)."""
    p = tmp_path / "big.toml"
    p.write_text(f"[ego.vehicle]\nmass_kg = {10**400}\n")
    assert_rejected(run_cli(tmp_path, str(p), *SHORT), "ego.vehicle.mass_kg", repr(10**400))
    p.write_text(f"[ego]\ntime_gap_s = {10**400}\n")
    assert_rejected(run_cli(tmp_path, str(p), *SHORT), "ego.time_gap_s", repr(10**400))
    p.write_text("[ego]\ncount = 1" + "0" * 5000 + "\n")
    assert_rejected(run_cli(tmp_path, str(p), *SHORT), "scenario", repr(str(p)), "invalid TOML")


@pytest.mark.parametrize(
    ("simulation", "key", "reason"),
    [
        ({"step_length_s": 1e-300, "plant_substep_s": 1e-300}, "step_length_s", "resolution"),
        ({"plant_substep_s": 1e-5}, "plant_substep_s", "sub-steps"),
        ({"duration_s": 1e300}, "duration_s", "steps"),
        ({"seed": 2**40}, "seed", "--seed"),
    ],
    ids=["tiny-step", "substeps", "duration", "seed"],
)
def test_values_sumo_or_memory_cannot_take(
    tmp_path: Path, simulation: dict[str, Any], key: str, reason: str
) -> None:
    """Valid-looking numbers that used to crash (arrays of 1e301 steps), hang (1e4 plant
    sub-steps per step) or fail in SUMO (exit 1)."""
    p = write_scenario({"simulation": simulation}, tmp_path)
    assert_rejected(run_cli(tmp_path, str(p)), f"simulation.{key}", repr(simulation[key]), reason)


# -------------------------------------------------------------- physics properties
nonpositive = st.floats(max_value=0.0, allow_nan=False)  # -inf included


@FUZZ
@given(mass=nonpositive, lag=nonpositive)
def test_nonpositive_mass_and_lag(mass: float, lag: float) -> None:
    with workdir() as wd:
        for key, v in (("mass_kg", mass), ("actuator_lag_s", lag)):
            p = write_scenario(with_value((*VEHICLE, key), v), wd)
            reason = "must be finite" if math.isinf(v) else "must be > 0"
            assert_rejected(run_cli(wd, str(p), *SHORT), f"ego.vehicle.{key}", repr(v), reason)


@FUZZ
@given(gap=nonpositive, as_flag=st.booleans())
def test_nonpositive_time_gap(gap: float, as_flag: bool) -> None:
    """In the file or as ``--time-gap`` (checked like the file)."""
    with workdir() as wd:
        if as_flag:
            res = run_cli(wd, f"--time-gap={gap!r}", *SHORT)
        else:
            p = write_scenario(with_value(("ego", "time_gap_s"), gap), wd)
            res = run_cli(wd, str(p), *SHORT)
        assert_rejected(res, "ego.time_gap_s", repr(gap), "must be")


@FEW
@given(
    limit=st.sampled_from([15.0, 33.33]),
    excess=st.floats(min_value=1e-3, max_value=1.0),
    kind=st.sampled_from(["constant", "brake"]),
)
def test_lead_faster_than_the_road_allows(limit: float, excess: float, kind: str) -> None:
    """``speed_mps`` above 1.3 x the limit: rejected by `check_against_road`, before SUMO."""
    speed = min(1.3 * limit + excess * (70.0 - 1.3 * limit), 70.0)
    d = with_profile(with_value(("road", "speed_limit_mps"), limit), kind=kind, speed_mps=speed)
    with workdir() as wd:
        p = write_scenario(d, wd)
        scenario_from_dict(d)  # valid as a file: the road check catches it
        assert_rejected(
            run_cli(wd, str(p), *SHORT), "lead.profile", repr(round(speed, 2)),
            "faster than the road allows",
        )


def _flat_road_csv(where: Path, length_m: float, name: str = "road.csv") -> Path:
    return write_road_csv(RoadProfile.constant_grade(length_m, 1.0), where / name)


@FEW
@given(
    length_m=st.sampled_from([500.0, 800.0]),
    speed=st.floats(min_value=5.0, max_value=30.0),
    extra_s=st.floats(min_value=2.0, max_value=1000.0),
)
def test_duration_that_drives_the_lead_off_the_road(
    length_m: float, speed: float, extra_s: float
) -> None:
    """The lead starts at 300 m (one ego behind it) and must stay 20 m short of the end."""
    with workdir() as wd:
        _flat_road_csv(wd, length_m)
        d = with_profile(with_value(("road", "csv"), "road.csv"),
                         kind="constant", speed_mps=speed, filter_time_s=0.0)
        p = write_scenario(d, wd)
        duration = round((length_m - 20.0 - 300.0) / speed + extra_s, 3)
        res = run_cli(wd, str(p), "--duration", repr(duration))
        assert_rejected(res, "simulation.duration_s", repr(duration), "leave the")


def test_failure_after_the_temporary_directory_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The road reads fine but is too short for the lead: raised inside the run.

    The temporary directory did exist (seen from inside `run_cosim`); afterwards neither
    it nor ``--out`` exists, and an ``--out`` left by an earlier run is untouched.
    """
    seen: list[bool] = []
    real = scenarios.outputs.writer.run_cosim

    def spy(sc: Any, work_dir: Path, **kw: Any) -> Any:
        seen.append(work_dir.is_dir() and work_dir.name.startswith(".out.tmp-"))
        return real(sc, work_dir, **kw)

    monkeypatch.setattr(scenarios.outputs.writer, "run_cosim", spy)
    road = _flat_road_csv(tmp_path, 200.0)
    assert_rejected(run_cli(tmp_path, "--road", str(road), *SHORT),
                    "lead.start_pos_m", "300.0", "beyond the 200 m road")
    assert seen == [True]

    earlier = tmp_path / "out"
    earlier.mkdir()
    (earlier / "metrics.json").write_text("{}")
    res = run_cli(tmp_path, "--road", str(road), *SHORT)
    assert res.code == cli.EXIT_BAD_INPUT and len(res.stderr.splitlines()) == 1
    assert (earlier / "metrics.json").read_text() == "{}"
    assert not list(tmp_path.glob(".out.tmp-*"))


# ------------------------------------------------------------------ missing files
def test_missing_scenario_file(tmp_path: Path) -> None:
    for missing in (tmp_path / "nope.toml", tmp_path):  # absent, or a directory
        res = run_cli(tmp_path, str(missing), *SHORT)
        assert_rejected(res, "scenario", repr(str(missing)), "no such file")


def test_missing_road_file(tmp_path: Path) -> None:
    p = write_scenario(with_value(("road", "csv"), "roads/nope.csv"), tmp_path)
    res = run_cli(tmp_path, str(p), *SHORT)
    assert_rejected(res, "road.csv", repr("roads/nope.csv"), "no such file")
    missing = tmp_path.resolve() / "gone.csv"  # --road is resolved to an absolute path
    res = run_cli(tmp_path, "--road", str(missing), *SHORT)
    assert_rejected(res, "road.csv", repr(str(missing)), "no such file")


# ---------------------------------------------------------------- road CSV fuzzing
@dataclass
class CsvDoc:
    """A road file as lines, with the file line number of every data row."""

    lines: list[str]
    header_line: int
    row_lines: list[int]
    columns: list[str]
    scale: int  # metres per file unit

    def text(self) -> str:
        return "".join(line + "\n" for line in self.lines)

    def row(self, i: int) -> list[str]:
        return self.lines[self.row_lines[i] - 1].split(",")

    def set_row(self, i: int, cells: list[str]) -> None:
        self.lines[self.row_lines[i] - 1] = ",".join(cells)


LAYOUTS = ("metres+dist", "metres", "table1")


@st.composite
def valid_csv(draw: st.DrawFn) -> CsvDoc:
    layout = draw(st.sampled_from(LAYOUTS))
    road = RoadProfile.constant_grade(
        draw(st.sampled_from([300.0, 1000.0])), draw(st.floats(-8.0, 8.0)),
        heading_rad=draw(st.floats(-math.pi, math.pi)), step_m=draw(st.sampled_from([50.0, 100.0])),
    )
    if layout == "metres+dist":
        with tempfile.TemporaryDirectory() as d:
            body = write_road_csv(road, Path(d) / "r.csv").read_text().splitlines()
        scale = 1
    elif layout == "metres":
        body = ["x_m,y_m,z_m"] + [
            f"{x:.4f},{y:.4f},{z:.4f}" for x, y, z in zip(road.x_m, road.y_m, road.z_m, strict=True)
        ]
        scale = 1
    else:
        body = [",".join(("location", "dist_km", "east_km", "north_km", "alt_km"))] + [
            f"p{i},{s / 1e3:.7f},{x / 1e3:.7f},{y / 1e3:.7f},{z / 1e3:.7f}"
            for i, (s, x, y, z) in enumerate(
                zip(road.dist_m, road.x_m, road.y_m, road.z_m, strict=True)
            )
        ]
        scale = 1000
    # Comments and blank lines before and between rows: row numbers are file lines.
    lines: list[str] = draw(st.lists(st.sampled_from(["# a comment", ""]), max_size=2))
    header_line = len(lines) + 1
    lines.append(body[0])
    row_lines = []
    for row in body[1:]:
        lines.extend(draw(st.lists(st.sampled_from(["# between", ""]), max_size=1)))
        lines.append(row)
        row_lines.append(len(lines))
    return CsvDoc(lines, header_line, row_lines, body[0].split(","), scale)


# Non-finite as a decimal, or finite but beyond the float (and decimal context) range.
NON_FINITE = ("nan", "NaN", "inf", "-Infinity", "snan", "1e1000000", "-1e999999999")
NUMERIC = {"x_m", "y_m", "z_m", "dist_m", "dist_km", "east_km", "north_km", "alt_km"}
DEFECTS = (
    "non-finite", "non-numeric", "repeated", "decreasing", "few", "grade", "missing column",
    "short row", "empty",
)
not_a_number = st.text(
    # No separators, quotes, comment marks, spaces or line breaks: one cell, as written.
    alphabet=st.characters(
        blacklist_categories=["Cs", "Cc", "Zs", "Zl", "Zp"], blacklist_characters=',"#'
    ),
    max_size=6,
).filter(lambda t: not _is_decimal(t))


def _is_decimal(text: str) -> bool:
    try:
        decimal.Decimal(text.strip())
    except decimal.InvalidOperation:
        return False
    return True


@st.composite
def bad_csv(draw: st.DrawFn) -> tuple[CsvDoc, str, str, str | None, str]:
    """A road file with one defect: (doc, defect, field suffix, value repr or None, reason)."""
    doc = draw(valid_csv())
    defect = draw(st.sampled_from(DEFECTS))
    n = len(doc.row_lines)
    num_cols = [j for j, c in enumerate(doc.columns) if c in NUMERIC]
    dist_col = next((j for j, c in enumerate(doc.columns) if c.startswith("dist_")), None)
    z_col = next(j for j, c in enumerate(doc.columns) if c in ("z_m", "alt_km"))
    if defect == "decreasing" and dist_col is None:
        defect = "repeated"  # no distance column: chainage is computed, always increasing
    i = draw(st.integers(1 if defect in ("repeated", "decreasing", "grade") else 0, n - 1))
    row = doc.row(i)
    where = f"row {doc.row_lines[i]}"
    if defect in ("non-finite", "non-numeric"):
        j = draw(st.sampled_from(num_cols))
        if defect == "non-finite":
            text = draw(st.sampled_from(NON_FINITE))
        else:
            text = draw(not_a_number)
        row[j] = text
        doc.set_row(i, row)
        reason = f"column {doc.columns[j]}"
        return doc, defect, where, repr(text.strip()), reason
    if defect == "repeated":
        prev = doc.row(i - 1)
        if dist_col is not None:
            prev_d = decimal.Decimal(prev[dist_col])
            prev[dist_col] = str(prev_d + (decimal.Decimal(row[dist_col]) - prev_d) / 2)
        doc.set_row(i, prev)  # same x, y as the row before
        return doc, defect, where, None, "repeats the previous point"
    if defect == "decreasing":
        assert dist_col is not None
        back = draw(st.sampled_from(["0", "1", "50"]))
        prev_d = decimal.Decimal(doc.row(i - 1)[dist_col])
        row[dist_col] = str(prev_d - decimal.Decimal(back) / doc.scale)
        doc.set_row(i, row)
        return doc, defect, where, None, "must increase"
    if defect == "grade":
        # (Horizontal) step to the previous row; z raised so the grade exceeds 30 %.
        prev = doc.row(i - 1)
        dist_m = read_road_csv_text(doc).dist_m
        step_m = float(dist_m[i] - dist_m[i - 1])
        grade = draw(st.floats(31.0, 500.0)) * draw(st.sampled_from([1, -1]))
        z = float(decimal.Decimal(prev[z_col])) + grade / 100.0 * step_m / doc.scale
        row[z_col] = f"{z:.9f}"
        doc.set_row(i, row)
        return doc, defect, where, None, "grade (%)"
    if defect == "few":
        keep = draw(st.integers(0, 1))
        drop = set(doc.row_lines[keep:])
        doc.lines = [ln for k, ln in enumerate(doc.lines, start=1) if k not in drop]
        return doc, defect, "", repr(keep), "at least 2 data rows"
    if defect == "missing column":
        required = [j for j, c in enumerate(doc.columns) if c in NUMERIC and c != "dist_m"]
        j = draw(st.sampled_from(required))
        for k in [doc.header_line, *doc.row_lines]:
            cells = doc.lines[k - 1].split(",")
            del cells[j]
            doc.lines[k - 1] = ",".join(cells)
        header = ",".join(c for k, c in enumerate(doc.columns) if k != j)
        reason = f"missing column(s) {doc.columns[j]}"
        return doc, defect, f"row {doc.header_line}", repr(header), reason
    if defect == "short row":
        j = draw(st.sampled_from([j for j in num_cols if j > 0]))  # keep a cell: not a blank line
        cut = row[:j]
        doc.set_row(i, cut)
        return doc, defect, where, repr(",".join(cut)), "too few cells"
    assert defect == "empty"
    doc.lines = draw(st.lists(st.sampled_from(["# only comments", "", "   "]), max_size=3))
    return doc, defect, "", repr(""), "empty road file"


def read_road_csv_text(doc: CsvDoc) -> RoadProfile:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "r.csv"
        p.write_text(doc.text())
        return read_road_csv(p)


@FUZZ
@given(case=bad_csv(), via_scenario=st.booleans())
def test_bad_road_csv_is_rejected_naming_the_row(
    case: tuple[CsvDoc, str, str, str | None, str], via_scenario: bool
) -> None:
    """``--road CSV`` or ``road.csv = "road.csv"`` (relative to the scenario file)."""
    doc, _defect, where, value, reason = case
    with workdir() as wd:
        csv_path = wd / "road.csv"
        csv_path.write_text(doc.text(), encoding="utf-8")
        with pytest.raises(ConfigError):  # never a valid road: SUMO must not start
            read_road_csv(csv_path)
        if via_scenario:
            args: tuple[str, ...] = (str(write_scenario({"road": {"csv": "road.csv"}}, wd)),)
        else:
            args = ("--road", str(csv_path))
        field = f"{csv_path} {where}" if where else str(csv_path)
        assert_rejected(run_cli(wd, *args, *SHORT), field, value, reason)


# ------------------------------------------------------------------ mixed traffic
def _bundled(name: str) -> dict[str, Any]:
    """A bundled scenario as a dict, its road file (if any) by absolute path, so that
    the dict can be written anywhere."""
    import tomllib

    path = bundled_scenario_path(name)
    d = tomllib.loads(path.read_text())
    if "csv" in d.get("road", {}):
        d["road"]["csv"] = str((path.parent / d["road"]["csv"]).resolve())
    return d


def _mixed_traffic() -> dict[str, Any]:
    return _bundled("mixed_traffic")


def test_mixed_traffic_base_is_valid() -> None:
    sc = scenario_from_dict(_mixed_traffic())
    assert sc.traffic.enabled and sc.ego.count == 120  # 30 % of 400


@pytest.mark.parametrize(("path", "value", "field", "reason"), [
    (("traffic", "penetration"), 1.5, "traffic.penetration", None),
    (("traffic", "vehicles"), 0, "traffic.vehicles", None),
    (("traffic", "enabled"), "yes", "traffic.enabled", None),
    (("traffic", "human_model"), "wiedemann", "traffic.human_model", None),
    (("traffic", "human_sigma"), -0.1, "traffic.human_sigma", None),
    (("traffic", "wave_high_mps"), 4.0, "traffic.wave_high_mps", "hysteresis"),
    (("traffic", "lanes_after_drop"), 3, "traffic.lanes_after_drop", "below road.lanes"),
    (("traffic", "detector_period_s"), 0.0, "traffic.detector_period_s", None),
    (("road", "lanes"), 1, "road.lanes", "needs >= 2"),
    (("lead", "lane"), 2, "lead.lane", "lane drop"),
    (("ego", "controller"), "sumo-acc", "ego.controller", "pid or smc"),
    (("ego", "count"), 5, "ego.count", "leave it out"),
    (("ego", "initial_gaps_m"), [40.0] * 120, "ego.initial_gaps_m", "not with traffic.enabled"),
    (("road", "reserved_lane"), True, "road.reserved_lane", "not with traffic.enabled"),
    (("ego", "per_ego", "time_gap_s"), [1.2] * 120, "ego.per_ego.time_gap_s",
     "not with traffic.enabled"),
    # found when the run is set up (the population, the network, the road's end)
    (("traffic", "demand_vehicles_per_hour"), 20000.0, "traffic.demand_vehicles_per_hour",
     "too dense"),
    (("traffic", "vehicles"), 1000, "traffic.vehicles", "behind the lead"),
    (("traffic", "drop_start_m"), 19700.0, "traffic.drop_start_m", "inside"),
    (("simulation", "duration_s"), 380.0, "simulation.duration_s", "front ego"),
])
def test_bad_mixed_traffic_gives_one_line(tmp_path: Path, path: tuple[str, ...], value: Any,
                                          field: str, reason: str | None) -> None:
    d = _mixed_traffic()
    node = d
    for k in path[:-1]:
        node = node.setdefault(k, {})
    node[path[-1]] = value
    res = run_cli(tmp_path, str(write_scenario(d, tmp_path)))
    assert_rejected(res, field, repr(value), reason)


# ------------------------------------------------------------------ manoeuvres
def _platoon_leave() -> dict[str, Any]:
    return _bundled("platoon_leave")


def test_platoon_leave_base_is_valid() -> None:
    sc = scenario_from_dict(_platoon_leave())
    assert [(m.kind, m.ego_index) for m in sc.manoeuvre] == [("leave", 1)]


@pytest.mark.parametrize(("change", "field", "value", "reason"), [
    ({"manoeuvre": [{"kind": "overtake"}]}, "manoeuvre[0].kind", "'overtake'",
     "must be one of leave, lane_change, join"),
    ({"manoeuvre": [{"from_lane": 1}]}, "manoeuvre[0].from_lane", "1",
     "not for kind leave (only join)"),
    ({"manoeuvre": [{"to_lane": 2}]}, "manoeuvre[0].to_lane", "2", "road has 2 lanes"),
    ({"manoeuvre": [{"to_lane": 0}]}, "manoeuvre[0].to_lane", "0",
     "must be next to the lead's lane (lead.lane = 0)"),
    ({"manoeuvre": [{"to_lane": -1}]}, "manoeuvre[0].to_lane", "-1", "must be >= 0"),
    ({"manoeuvre": [{"to_lane": 1.0}]}, "manoeuvre[0].to_lane", "1.0", "integer"),
    ({"manoeuvre": [{"ego_index": 4}]}, "manoeuvre[0].ego_index", "4", "only 4 egos"),
    ({"manoeuvre": [{"ego_index": -1}]}, "manoeuvre[0].ego_index", "-1", "must be >= 0"),
    ({"manoeuvre": [{"ego_index": 1.5}]}, "manoeuvre[0].ego_index", "1.5", "integer"),
    ({"manoeuvre": [{"time_s": 70.0}]}, "manoeuvre[0].time_s", "70.0", "run's end"),
    ({"manoeuvre": [{"time_s": 5.0}], "simulation": {"duration_s": 70.0, "warmup_s": 10.0}},
     "manoeuvre[0].time_s", "5.0", "warm-up"),
    ({"manoeuvre": [{"time_s": float("nan")}]}, "manoeuvre[0].time_s", "nan", "finite"),
    ({"manoeuvre": [{"ego_index": 2}, {"ego_index": 2, "time_s": 30.0}]},
     "manoeuvre[1].ego_index", "2", "already leaves in manoeuvre[0]"),
    ({"manoeuvre": [{"egoindex": 1}]}, "manoeuvre[0].egoindex", "1",
     "did you mean manoeuvre[0].ego_index?"),
    ({"manoeuvre": [3]}, "manoeuvre[0]", "3", "must be a table"),
    ({"manoeuvre": {"kind": "leave"}}, "manoeuvre", "{'kind': 'leave'}", "must be a list"),
    ({"road": {"lanes": 1}}, "manoeuvre[0].kind", "'leave'", "needs road.lanes >= 2"),
    ({"ego": {"count": 4, "controller": "sumo-acc"}}, "ego.controller", "'sumo-acc'",
     "needs the HEV plant"),
])
def test_bad_manoeuvres_give_one_line(tmp_path: Path, change: dict[str, Any], field: str,
                                      value: str, reason: str) -> None:
    d = _platoon_leave()
    for section, v in change.items():
        d[section] = v if section == "manoeuvre" else {**d.get(section, {}), **v}
    res = run_cli(tmp_path, str(write_scenario(d, tmp_path)))
    assert_rejected(res, field, value, reason)


def _platoon_lane_change() -> dict[str, Any]:
    return _bundled("platoon_lane_change")


def test_platoon_lane_change_base_is_valid() -> None:
    sc = scenario_from_dict(_platoon_lane_change())
    assert [(m.kind, m.ego_index, m.to_lane) for m in sc.manoeuvre] == [("lane_change", None, 1)]


@pytest.mark.parametrize(("change", "field", "value", "reason"), [
    ({"manoeuvre": [{"ego_index": 1}]}, "manoeuvre[0].ego_index", "1",
     "not for kind lane_change (the whole string changes lane)"),
    ({"manoeuvre": [{}, {"kind": "leave", "ego_index": 1, "time_s": 30.0}]},
     "manoeuvre[0].kind", "'lane_change'", "a lane_change is a scenario's only manoeuvre"),
    ({"manoeuvre": [{"to_lane": 3}], "road": {"lanes": 3}, "lead": {"lane": 1}},
     "manoeuvre[0].to_lane", "3", "road has 3 lanes"),
    ({"manoeuvre": [{"to_lane": 1}], "road": {"lanes": 3}, "lead": {"lane": 1}},
     "manoeuvre[0].to_lane", "1", "must be next to the lead's lane (lead.lane = 1)"),
    ({"manoeuvre": [{"to_lane": "left"}]}, "manoeuvre[0].to_lane", "'left'", "integer"),
    ({"manoeuvre": [{"time_s": 75.0}]}, "manoeuvre[0].time_s", "75.0", "run's end"),
    ({"road": {"lanes": 1}}, "manoeuvre[0].kind", "'lane_change'", "needs road.lanes >= 2"),
    ({"ego": {"count": 4, "controller": "idm"}}, "ego.controller", "'idm'",
     "needs the HEV plant"),
])
def test_bad_lane_changes_give_one_line(tmp_path: Path, change: dict[str, Any], field: str,
                                        value: str, reason: str) -> None:
    d = _platoon_lane_change()
    for section, v in change.items():
        if section == "manoeuvre":  # each table changes the bundled one
            d[section] = [{**d["manoeuvre"][0], **t} for t in v]
        else:
            d[section] = {**d.get(section, {}), **v}
    res = run_cli(tmp_path, str(write_scenario(d, tmp_path)))
    assert_rejected(res, field, value, reason)


def test_no_manoeuvres_in_mixed_traffic(tmp_path: Path) -> None:
    d = _mixed_traffic()
    d["manoeuvre"] = [{"kind": "leave", "ego_index": 0, "time_s": 10.0}]
    res = run_cli(tmp_path, str(write_scenario(d, tmp_path)))
    assert_rejected(res, "manoeuvre", "['leave']", "not with traffic.enabled")


def _platoon_join() -> dict[str, Any]:
    return _bundled("platoon_join")


def test_platoon_join_base_is_valid() -> None:
    sc = scenario_from_dict(_platoon_join())
    assert [(m.kind, m.ego_index, m.from_lane) for m in sc.manoeuvre] == [("join", 2, None)]


@pytest.mark.parametrize(("change", "field", "value", "reason"), [
    ({"manoeuvre": [{"ego_index": 4}]}, "manoeuvre[0].ego_index", "4", "only 4 egos"),
    ({"road": {"lanes": 1}}, "manoeuvre[0].kind", "'join'", "needs road.lanes >= 2"),
    ({"manoeuvre": [{}, {"kind": "lane_change", "time_s": 40.0}]}, "manoeuvre[0].kind",
     "'join'", "a join is a scenario's only manoeuvre (here: ['join', 'lane_change'])"),
    ({"manoeuvre": [{}, {"kind": "leave", "ego_index": 0, "time_s": 40.0}]},
     "manoeuvre[0].kind", "'join'", "a join is a scenario's only manoeuvre"),
    ({"manoeuvre": [{"to_lane": 1}]}, "manoeuvre[0].to_lane", "1",
     "not for kind join (the joiner changes to the lead's lane; its own lane is from_lane)"),
    ({"manoeuvre": [{"from_lane": 2}]}, "manoeuvre[0].from_lane", "2", "road has 2 lanes"),
    ({"manoeuvre": [{"from_lane": 0}]}, "manoeuvre[0].from_lane", "0",
     "must be next to the lead's lane (lead.lane = 0)"),
    ({"manoeuvre": [{"from_lane": "left"}]}, "manoeuvre[0].from_lane", "'left'", "integer"),
    ({"manoeuvre": [{"time_s": 70.0}]}, "manoeuvre[0].time_s", "70.0", "run's end"),
    ({"ego": {"initial_gaps_m": [40.0, 40.0, 40.0, 40.0]}}, "ego.initial_gaps_m",
     "[40.0, 40.0, 40.0, 40.0]", "not with a join"),
    ({"ego": {"count": 4, "controller": "krauss"}}, "ego.controller", "'krauss'",
     "needs the HEV plant"),
])
def test_bad_joins_give_one_line(tmp_path: Path, change: dict[str, Any], field: str,
                                 value: str, reason: str) -> None:
    d = _platoon_join()
    for section, v in change.items():
        if section == "manoeuvre":  # the first table changes the bundled one
            d[section] = [{**d["manoeuvre"][0], **v[0]}, *v[1:]]
        else:
            d[section] = {**d.get(section, {}), **v}
    res = run_cli(tmp_path, str(write_scenario(d, tmp_path)))
    assert_rejected(res, field, value, reason)

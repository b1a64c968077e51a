"""Files and directories the tool writes: atomic, marked, and never a user's.

Every command that writes a directory (``run``, ``paper``, ``tune``,
``string-stability``) stages it: the files go into a hidden sibling
``.NAME.tmp-<pid>-<n>`` (which carries a staging marker from its first moment) and the
sibling is renamed to ``NAME`` when everything is written.  The finished directory
holds a marker file, `MARKER`, listing every file the tool wrote there; that is how a
previous output is recognised.

The rules (`check_output_dir`):

* ``NAME`` must not exist, be an empty directory, or be a previous hev-acc output of
  the same kind; replacing a previous output needs ``overwrite=True``, and is refused
  if it holds any file the tool did not write (the marker's list) -- those are the
  user's.
* Never a target, not even with ``overwrite``: the working directory, the home
  directory, ``/``, any ancestor of the working directory, and any directory holding
  (at any depth) a protected path the caller names (the scenario file).
* An existing file, or a path below a file, is a bad path (exit status 2).

A run killed with SIGKILL leaves its staging sibling behind: it never looks like a
run (hidden name, no `MARKER`), and the next run into the same ``NAME`` removes it
(only if it carries the staging marker and its process is gone).

Single-file outputs (``net``) follow the same rule with the marker inside the file
(`FILE_MARKER`, an XML comment).  Sweeps write in place and resume (`prepare_sweep_dir`).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from acc_ctrl.errors import ConfigError
from scenarios.cosim.sumo_io import signals_deferred

#: Marker file of a finished output directory (JSON: tool, kind, version, files).
MARKER = ".hev-acc-output.json"
#: Marker file of a staging directory (JSON: pid, host); removed on commit.
STAGING_MARKER = ".hev-acc-staging.json"
#: First line after the XML declaration of a file written by ``hev-acc net``.
FILE_MARKER = "<!-- written by hev-acc net -->"


class OutputPathError(ConfigError):
    """An output path the tool must not (or cannot) write: exit status 2."""


def _version() -> str:
    from scenarios.outputs.provenance import versions

    return versions()["hev_acc"] or "unknown"


# ----------------------------------------------------------------------------- files
def atomic_write(path: Path, write: Callable[[Path], Any]) -> Path:
    """Call ``write(tmp)`` on a hidden sibling of ``path``, then rename it to ``path``.

    A reader never sees a half-written file; on any failure the sibling is removed.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{time.monotonic_ns()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return path


def atomic_write_text(path: Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


# ----------------------------------------------------------------------------- rules
def _refused_targets(protect: Sequence[Path]) -> list[tuple[Path, str]]:
    """Paths that no output may be or hold, with how to name them."""
    out: list[tuple[Path, str]] = [(Path("/"), "the root directory"),
                                   (Path.cwd().resolve(), "the working directory")]
    with contextlib.suppress(RuntimeError, KeyError):
        out.append((Path.home().resolve(), "the home directory"))
    return out + [(Path(p).resolve(), f"{Path(p).name}, an input of this command")
                  for p in protect]


def read_marker(directory: Path) -> dict[str, Any] | None:
    """The marker of a previous hev-acc output in ``directory``, or None."""
    try:
        data = json.loads((Path(directory) / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("tool") != "hev-acc":
        return None
    return data


def _foreign_files(directory: Path, owned: set[str]) -> list[str]:
    """Files (relative paths) under ``directory`` that are not in ``owned``."""
    foreign = []
    for root, dirs, files in os.walk(directory):
        dirs.sort()
        for name in sorted(files):
            rel = (Path(root) / name).relative_to(directory).as_posix()
            if rel != MARKER and rel not in owned:
                foreign.append(rel)
    return foreign


def _show(names: list[str]) -> str:
    more = f" and {len(names) - 3} more" if len(names) > 3 else ""
    return ", ".join(names[:3]) + more


def _check_path(out: Path, protect: Sequence[Path], field: str) -> Path:
    """Resolve ``out``; refuse protected targets and paths below a file."""
    shown = str(out)
    try:
        target = Path(out).expanduser().resolve()
    except (OSError, RuntimeError) as exc:
        raise OutputPathError(field, shown, f"cannot resolve: {os_reason(exc)}") from None
    refused = _refused_targets(protect)
    for p, what in refused:
        if target == p:
            raise OutputPathError(field, shown, f"refused as an output directory: {what}")
    for p, what in refused:
        if target in p.parents:
            raise OutputPathError(field, shown, f"refused as an output directory: it holds {what}")
    for parent in reversed(target.parents):
        if parent.exists() and not parent.is_dir():
            raise OutputPathError(field, shown, f"{parent} is not a directory")
    return target


def _state(target: Path, shown: str, field: str) -> tuple[str, dict[str, Any] | None]:
    """``absent``, ``empty``, ``foreign`` (not ours) or ``output`` (with its marker)."""
    if not target.exists():
        return "absent", None
    if not target.is_dir():
        raise OutputPathError(field, shown, "exists and is not a directory")
    try:
        empty = next(target.iterdir(), None) is None
    except OSError as exc:
        raise OutputPathError(field, shown, os_reason(exc)) from None
    if empty:
        return "empty", None
    marker = read_marker(target)
    return ("foreign", None) if marker is None else ("output", marker)


def check_output_dir(
    out: Path, kind: str, *, overwrite: bool = False, protect: Sequence[Path] = (),
    field: str = "--out",
) -> Path:
    """Check that ``out`` may receive a ``kind`` output; return its resolved path.

    Raises
    ------
    OutputPathError
        With a one-line reason (see the module docstring); nothing is touched.
    """
    shown = str(out)
    target = _check_path(out, protect, field)
    state, marker = _state(target, shown, field)
    if state in ("absent", "empty"):
        return target
    if state == "foreign" or marker is None:
        raise OutputPathError(
            field, shown, "exists and is not an hev-acc output (choose a new directory)")
    if marker.get("kind") != kind:
        raise OutputPathError(
            field, shown, f"holds an hev-acc {marker.get('kind')} output, not a {kind} output")
    if not overwrite:
        raise OutputPathError(
            field, shown, f"holds a previous {kind} output (pass --overwrite to replace it)")
    foreign = _foreign_files(target, set(marker.get("files", [])))
    if foreign:
        raise OutputPathError(
            field, shown, f"holds files hev-acc did not write ({_show(foreign)}); "
            "move them or choose another directory")
    return target


def os_reason(exc: BaseException) -> str:
    """The reason of an OS error in words (``permission denied``), no traceback."""
    if isinstance(exc, OSError) and exc.errno is not None:
        return os.strerror(exc.errno).lower()
    return " ".join(str(exc).split()) or type(exc).__name__


# ----------------------------------------------------------------------------- staging
def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_leftovers(target: Path) -> list[Path]:
    """Remove staging siblings of ``target`` left by killed runs; return what was removed.

    Only hidden siblings ``.NAME.tmp-*`` / ``.NAME.old-*`` that carry the staging marker
    (or the output marker) of a process that no longer runs on this host are removed.
    """
    removed: list[Path] = []
    parent, name = target.parent, target.name
    if not parent.is_dir():
        return removed
    for p in parent.iterdir():
        if not (p.name.startswith(f".{name}.tmp-") or p.name.startswith(f".{name}.old-")):
            continue
        if not p.is_dir() or p.is_symlink():
            continue
        try:
            info = json.loads((p / STAGING_MARKER).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            info = None
        if info is None:
            if read_marker(p) is None:
                continue  # not ours
            info = {"pid": _pid_of(p.name), "host": socket.gethostname()}
        if info.get("host") != socket.gethostname() or _pid_alive(int(info.get("pid", 0))):
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


def _pid_of(name: str) -> int:
    try:
        return int(name.rsplit("-", 2)[-2])
    except (ValueError, IndexError):
        return 0


class StagedOutput:
    """A staged output directory: write into `path`, then `commit` (or `discard`).

    Parameters
    ----------
    out : Path
        The directory to produce (checked with `check_output_dir`).
    kind : str
        ``run``, ``paper``, ``tune``, ``string-stability``: recorded in the marker, and
        a previous output of another kind is never replaced.
    overwrite : bool
        Replace a previous output of this kind.
    protect : sequence of Path
        Inputs that must survive (the scenario file): a directory holding one is refused.

    Use as a context manager: the staging directory is removed unless committed.
    """

    def __init__(self, out: Path, kind: str, *, overwrite: bool = False,
                 protect: Sequence[Path] = (), field: str = "--out") -> None:
        self.kind = kind
        self.overwrite = overwrite
        self._protect = tuple(protect)
        self._field = field
        self.target = check_output_dir(out, kind, overwrite=overwrite, protect=protect,
                                       field=field)
        self._created: list[Path] = []
        try:
            clean_leftovers(self.target)
            for parent in reversed(self.target.parents):
                if not parent.exists():
                    parent.mkdir()
                    self._created.append(parent)
            self.path = self.target.parent / (
                f".{self.target.name}.tmp-{os.getpid()}-{time.monotonic_ns()}")
            self.path.mkdir()
            (self.path / STAGING_MARKER).write_text(
                json.dumps({"pid": os.getpid(), "host": socket.gethostname()}), encoding="utf-8")
        except OSError as exc:
            self._remove_created()
            raise OutputPathError(field, str(out), os_reason(exc)) from None
        self.committed = False

    def __enter__(self) -> StagedOutput:
        return self

    def __exit__(self, *exc: object) -> None:
        if not self.committed:
            self.discard()

    def commit(self) -> Path:
        """Mark the staged directory as an hev-acc output and move it into place."""
        files = sorted(
            (Path(r) / f).relative_to(self.path).as_posix()
            for r, _d, fs in os.walk(self.path) for f in fs if f != STAGING_MARKER)
        marker = {"tool": "hev-acc", "kind": self.kind, "version": _version(),
                  "created_unix_s": time.time(), "files": files}
        (self.path / MARKER).write_text(json.dumps(marker, indent=1), encoding="utf-8")
        with signals_deferred():
            # The target may have changed while the run went on: check it again.
            check_output_dir(self.target, self.kind, overwrite=self.overwrite,
                             protect=self._protect, field=self._field)
            (self.path / STAGING_MARKER).unlink()
            old = None
            if self.target.exists() and any(self.target.iterdir()):
                old = self.target.parent / (
                    f".{self.target.name}.old-{os.getpid()}-{time.monotonic_ns()}")
                os.rename(self.target, old)
            elif self.target.exists():
                self.target.rmdir()  # an empty directory
            os.rename(self.path, self.target)
            self.committed = True
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        return self.target

    def discard(self) -> None:
        """Remove the staging directory (and the parents this object created)."""
        shutil.rmtree(self.path, ignore_errors=True)
        self._remove_created()

    def _remove_created(self) -> None:
        for parent in reversed(self._created):
            with contextlib.suppress(OSError):
                parent.rmdir()  # only if still empty
        self._created = []


# ----------------------------------------------------------------------------- one file
def check_output_file(out: Path, *, overwrite: bool = False, field: str = "--out") -> Path:
    """The rules of `check_output_dir` for a single file written by ``hev-acc net``."""
    shown = str(out)
    target = Path(out).expanduser().resolve()
    for parent in reversed(target.parents):
        if parent.exists() and not parent.is_dir():
            raise OutputPathError(field, shown, f"{parent} is not a directory")
    if not target.parent.is_dir():
        raise OutputPathError(field, shown, f"directory {target.parent} does not exist")
    if target.is_dir():
        raise OutputPathError(field, shown, "is a directory")
    if not target.exists():
        return target
    if not has_file_marker(target):
        raise OutputPathError(field, shown, "exists and was not written by hev-acc net")
    if not overwrite:
        raise OutputPathError(field, shown, "exists (pass --overwrite to replace it)")
    return target


def has_file_marker(path: Path) -> bool:
    """True if ``path`` starts with the ``hev-acc net`` marker (within its first lines)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            head = [fh.readline() for _ in range(3)]
    except OSError:
        return False
    return any(line.strip() == FILE_MARKER for line in head)


# ----------------------------------------------------------------------------- sweeps
def prepare_sweep_dir(out: Path, *, protect: Sequence[Path] = (), field: str = "--out") -> Path:
    """Create (or reopen, to resume) a sweep directory; return its resolved path.

    A new or empty directory becomes a sweep directory (marker written); a previous
    sweep is resumed; anything else is refused like `check_output_dir`.
    """
    shown = str(out)
    target = _check_path(out, protect, field)
    state, marker = _state(target, shown, field)
    if state == "foreign":
        raise OutputPathError(
            field, shown, "exists and is not an hev-acc output (choose a new directory)")
    if state == "output":
        assert marker is not None
        if marker.get("kind") != "sweep":
            raise OutputPathError(
                field, shown, f"holds an hev-acc {marker.get('kind')} output, not a sweep")
        return target  # a previous sweep: resume it
    try:
        target.mkdir(parents=True, exist_ok=True)
        marker = {"tool": "hev-acc", "kind": "sweep", "version": _version(),
                  "created_unix_s": time.time(), "files": []}
        atomic_write_text(target / MARKER, json.dumps(marker, indent=1))
    except OSError as exc:
        raise OutputPathError(field, shown, os_reason(exc)) from None
    return target

"""A second process for outputs that need heavy imports: the run's second core.

`OutputWorker` starts a child Python (``python -m scenarios.outputs.worker``) that
imports what its jobs need (matplotlib, rerun-sdk: together ~0.8 s) while the parent
goes on (a run's co-simulation loop, the PSO of ``tune``), then waits for jobs on its
stdin.  The imports run in a thread of low priority (`PRELOAD_NICENESS`), so that on a
busy machine they take no CPU from the parent; the jobs run at the normal priority.
A job is a name from `JOBS` and its arguments (numpy arrays and plain values,
pickled; views of a run's recorder buffers, which live in shared memory
(`scenarios.cosim.shared_buffers`), go as where they are and the child maps the same
pages; other arrays of a megabyte or more are written once into a shared file in
``/dev/shm``, which the child maps and unlinks); the child reads it while its imports
run (the pipe holds `PIPE_BYTES`, so that a parent's send does not wait for a busy
child), unpickles it after them, runs it and answers on its stdout with the job's
result or its error.  The parent meanwhile writes its own outputs (the metrics), then waits for the
answer: on a machine with two cores the figures, the table and the recording cost the
run the part of them that outlasts the parent's own work.

Guarantees (tested in ``tests/scenarios/test_output_worker.py``):

* the child writes only where the job says (a run's staging directory), and the parent
  waits for its answer before it commits that directory: nothing is half-written;
* an error in the child (an exception, the child dying) is raised in the parent:
  `OSError` as itself (``hev-acc`` reports it in one line, exit 1), anything else as
  `OutputWorkerError` (also one line, exit 1), with the child's traceback in
  ``details``;
* the child never outlives the parent: `OutputWorker.close` (also on Ctrl-C, SIGTERM:
  the parent unwinds through it) kills and reaps it; the child ignores SIGINT (a
  terminal's Ctrl-C reaches the whole process group: the parent decides), asks the
  kernel for SIGKILL when its parent dies (``PR_SET_PDEATHSIG``, Linux) and ends when
  its stdin closes;
* nothing the child prints reaches the terminal unless it fails (its stderr goes to a
  temporary file, shown in the error).
* no shared file outlives the job: the child unlinks it once mapped, the parent on
  `OutputWorker.close` if the child died first.

`enabled` says whether a worker pays: at least two CPUs available to this process, and
``HEV_ACC_OUTPUT_WORKER`` not ``0`` (``0`` runs every output in the process itself,
the same files).
"""

from __future__ import annotations

import contextlib
import importlib
import mmap
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

__all__ = ["JOBS", "OutputWorker", "OutputWorkerError", "enabled", "forced_workers",
           "idle_cpu"]

#: The child's first byte on its stdout: its imports are done.
_PRELOADED = b"R"
#: A job's length in bytes, before its pickle on the child's stdin.
_LENGTH = struct.Struct("<Q")
#: Environment variable: ``0`` disables the worker (outputs written in the process).
ENV_VAR = "HEV_ACC_OUTPUT_WORKER"
_PACKAGE_ROOT = Path(__file__).resolve().parents[2]


class OutputWorkerError(RuntimeError):
    """A job failed in the output worker (or the worker died); ``details``: its traceback."""

    def __init__(self, message: str, details: str = "") -> None:
        super().__init__(message)
        self.details = details


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def enabled() -> bool:
    """Whether outputs go to a worker process: two or more CPUs, not disabled."""
    if os.environ.get(ENV_VAR, "1").strip() == "0":
        return False
    return _cpus() >= 2


def forced_workers() -> bool:
    """``HEV_ACC_OUTPUT_WORKER=1``: workers wherever they can run (`enabled`), whatever
    the load (unset: where they pay, `idle_cpu` and `OutputWorker.preloaded`)."""
    return enabled() and os.environ.get(ENV_VAR, "").strip() == "1"


def idle_cpu() -> bool:
    """Whether a worker would find a CPU idle: `enabled`, and the one-minute load average
    leaves one free (below the CPUs less a half), or ``HEV_ACC_OUTPUT_WORKER=1`` says to
    use one anyway.  For a short command (``tune``, ~1 s) whose parent waits for the
    worker: on a busy machine the worker's imports only compete with the parent's own
    work, and the command is faster in one process (measured: 1.59 s against 1.74 s
    at load 5 on 2 cores)."""
    if not enabled():
        return False
    if forced_workers():
        return True
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):
        return True
    return load < _cpus() - 0.5


# ----------------------------------------------------------------------------- jobs
def _run_outputs(**kwargs: Any) -> dict[str, float]:
    from scenarios.outputs.array_outputs import write_worker_outputs

    return write_worker_outputs(**kwargs)


def _string_verdict(**kwargs: Any) -> dict[str, Any]:
    from scenarios.outputs.array_outputs import string_verdict

    return string_verdict(**kwargs)


def _string_figure(**kwargs: Any) -> dict[str, float]:
    from scenarios.outputs.array_outputs import write_string_figure

    return write_string_figure(**kwargs)


def _tune_figure(**kwargs: Any) -> dict[str, float]:
    from analysis.convergence_plot import draw_convergence

    t0 = time.perf_counter()
    draw_convergence(**kwargs)
    return {"figure_s": time.perf_counter() - t0}


def _echo(**kwargs: Any) -> Any:  # the tests' job: the arguments back, or a failure
    if kwargs.get("fail"):
        raise ValueError(kwargs["fail"])
    if kwargs.get("sleep_s"):
        time.sleep(kwargs["sleep_s"])
    if kwargs.get("write"):
        Path(kwargs["write"]).write_text("written by the worker", encoding="utf-8")
    return kwargs


#: Job name -> function run in the child (keyword arguments, returns a picklable value).
JOBS: dict[str, Callable[..., Any]] = {
    "run_outputs": _run_outputs,
    "string_verdict": _string_verdict,
    "string_figure": _string_figure,
    "tune_figure": _tune_figure,
    "echo": _echo,
}


# ----------------------------------------------------------------------------- parent
class OutputWorker:
    """A child process that imports ``preload`` now and runs jobs later (see module).

    ``niceness``: of the child's importing thread (`PRELOAD_NICENESS` by default: the
    imports take no CPU from the parent's own work; 0: the process's own priority).
    Use as a context manager (or call `close`): leaving it kills a child still running.
    """

    def __init__(self, preload: Sequence[str] = (), *,
                 niceness: int | None = None) -> None:
        self._stderr = tempfile.TemporaryFile()
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(_PACKAGE_ROOT), *filter(None, [env.get("PYTHONPATH")])])
        self._pending = 0
        self._preloaded = False  # the child's first byte read (`preloaded`)
        self._shared: list[str] = []  # files of arrays sent (the child unlinks them)
        self._proc: subprocess.Popen[bytes] | None = subprocess.Popen(
            # -P: not the current directory first on sys.path (a run started in another
            # checkout of hev-acc would run that checkout's worker)
            [sys.executable, "-P", "-m", "scenarios.outputs.worker", str(os.getpid()),
             str(PRELOAD_NICENESS if niceness is None else int(niceness)), *preload],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr, env=env,
            close_fds=True)
        _widen_pipe(self._proc.stdin)

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def pending(self) -> int:
        """Jobs sent whose answer `result` has not read yet."""
        return self._pending

    def submit(self, job: str, **kwargs: Any) -> None:
        """Send one job (a name of `JOBS`); its answer comes with `result`."""
        if job not in JOBS:
            raise KeyError(job)
        proc = self._alive()
        assert proc.stdin is not None
        # Length-prefixed, so that the child can read a job before it may unpickle it
        # (`_serve`); large arrays go through a shared file (`_share`).
        kind, data = _share((job, kwargs), self._shared)
        try:
            proc.stdin.write(kind + _LENGTH.pack(len(data)))
            proc.stdin.write(data)
            proc.stdin.flush()
        except BrokenPipeError:
            raise self._died() from None
        self._pending += 1

    def preloaded(self, timeout_s: float = 0.0) -> bool:
        """Whether the child's imports are done (waiting at most ``timeout_s``)."""
        if self._preloaded:
            return True
        proc = self._alive()
        assert proc.stdout is not None
        if not select.select([proc.stdout], [], [], timeout_s)[0]:
            return False
        self._read_preloaded(proc)
        return True

    def _read_preloaded(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        if proc.stdout.read(1) != _PRELOADED:
            raise self._died()
        self._preloaded = True

    def result(self) -> Any:
        """The answer to the oldest job not yet answered; raises the job's error."""
        proc = self._alive()
        assert proc.stdout is not None
        try:
            if not self._preloaded:
                self._read_preloaded(proc)
            reply = pickle.load(proc.stdout)
        except (EOFError, pickle.UnpicklingError):
            raise self._died() from None
        self._pending -= 1
        if reply[0] == "ok":
            return reply[1]
        _, kind, message, errno, filename, details = reply
        if kind == "OSError" or errno is not None:
            exc = OSError(errno, message, filename) if errno is not None else OSError(message)
            raise exc
        raise OutputWorkerError(f"output worker: {kind}: {message}", details)

    def end_input(self) -> None:
        """Tell the child that no job will come (it ends once its jobs are answered),
        without waiting: `close` then only reaps it.  Closing several workers, ending
        every input first lets their exits overlap (~0.03 s each at a run's end)."""
        proc = self._proc
        if proc is not None and proc.stdin is not None:
            with contextlib.suppress(OSError):
                proc.stdin.close()

    def close(self) -> None:
        """End the child (kill it if a job still runs) and reap it."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        with contextlib.suppress(OSError):
            if proc.stdin is not None:
                proc.stdin.close()
        if self._pending:
            with contextlib.suppress(OSError):
                proc.kill()
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        finally:
            if proc.stdout is not None:
                proc.stdout.close()
            self._stderr.close()
            for path in self._shared:  # gone unless the child died before mapping it
                with contextlib.suppress(OSError):
                    os.unlink(path)
            self._shared.clear()

    def __enter__(self) -> OutputWorker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _alive(self) -> subprocess.Popen[bytes]:
        if self._proc is None:
            raise OutputWorkerError("output worker: already closed")
        return self._proc

    def _died(self) -> OutputWorkerError:
        proc = self._alive()
        code = proc.wait()
        self._stderr.seek(0)
        err = self._stderr.read().decode(errors="replace")
        last = err.strip().splitlines()[-1] if err.strip() else f"exit status {code}"
        return OutputWorkerError(f"output worker ended without an answer: {last}", err)


# ----------------------------------------------------------------------------- transfer
#: Bytes the pipe to a child holds (Linux, up to ``/proc/sys/fs/pipe-max-size``): a job
#: is its pickle on that pipe, and the child reads it only once its previous job is
#: done, so a job larger than the pipe (the default 64 KiB; a run's background ids, its
#: string-stability verdict: ~70-110 KiB) kept the parent waiting for that job.
#: Measured at 500 egos over 400 s: the figures' worker busy with the figures and the
#: table, the verdict's figure job held the run 1.5 s before its metrics.
PIPE_BYTES = 1 << 20


def _widen_pipe(pipe: Any) -> None:
    """Make ``pipe`` hold `PIPE_BYTES` where the system allows it (else leave it)."""
    import fcntl

    setsize = getattr(fcntl, "F_SETPIPE_SZ", None)
    if pipe is None or setsize is None:
        return
    with contextlib.suppress(OSError):
        fcntl.fcntl(pipe.fileno(), setsize, PIPE_BYTES)


#: Jobs whose arrays hold at least this many bytes send them through a shared file.
SHARED_MIN_BYTES = 1 << 20
#: Alignment of each array in the shared file (bytes).
_ALIGN = 64


def _shared_dir() -> str:
    """Where shared files go: ``/dev/shm`` (memory) where there is one, else the
    temporary directory."""
    shm = "/dev/shm"  # noqa: S108 - a private file (mkstemp), unlinked once mapped
    return shm if os.path.isdir(shm) and os.access(shm, os.W_OK) else tempfile.gettempdir()


def _share(obj: Any, shared: list[str]) -> tuple[bytes, bytes]:
    """``(kind, bytes)`` of a job: ``b"I"`` and its pickle, or, when its arrays are
    large, ``b"S"`` and a pickle of where the arrays are and the job's pickle without
    them (pickle protocol 5's out-of-band buffers).  An array that is a view of a shared
    region of this process (a run's recorder buffers, `scenarios.cosim.shared_buffers`)
    is sent as its region and offset: the child maps the same pages, nothing is copied.
    The other arrays are written once into a shared file (in `_shared_dir`, listed in
    ``shared``), which the child maps instead of reading and unpickling a copy of every
    array (~0.1 s per 64 MB on each side); if that file cannot be written (a full
    ``/dev/shm``), they go inline."""
    from scenarios.cosim.shared_buffers import locate

    buffers: list[pickle.PickleBuffer] = []
    data = pickle.dumps(obj, protocol=5, buffer_callback=buffers.append)
    views = [b.raw() for b in buffers]
    where = [locate(v) for v in views]
    copied = sum(v.nbytes for v, w in zip(views, where, strict=True) if w is None)
    if copied < SHARED_MIN_BYTES:
        if all(w is None for w in where):
            return b"I", pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
        if copied:  # the few other arrays in the pickle itself, the region views out of it
            in_region = iter([w is not None for w in where])
            data = pickle.dumps(obj, protocol=5, buffer_callback=lambda b: not next(in_region))
            views = [v for v, w in zip(views, where, strict=True) if w is not None]
            where = [w for w in where if w is not None]
            copied = 0
    path = None
    if copied:
        try:
            fd, path = tempfile.mkstemp(prefix=".hev-acc-job-", dir=_shared_dir())
        except OSError:
            return b"I", pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    spans: list[tuple[Any, int, int]] = []  # (region key or None: the file, offset, bytes)
    try:
        with os.fdopen(fd, "wb") if path else contextlib.nullcontext() as fh:
            for v, w in zip(views, where, strict=True):
                if w is not None:
                    spans.append((w[0], w[1], v.nbytes))
                    continue
                assert fh is not None  # a copied array: there is a file
                offset = -(-fh.tell() // _ALIGN) * _ALIGN
                fh.seek(offset)
                fh.write(v)
                spans.append((None, offset, v.nbytes))
    except OSError:  # only the file is written
        if path:
            with contextlib.suppress(OSError):
                os.unlink(path)
        return b"I", pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    if path:
        shared.append(path)
    return b"S", pickle.dumps((path, spans, data), protocol=pickle.HIGHEST_PROTOCOL)


def _unshare(kind: bytes, data: bytes) -> Any:
    """The job `_share` sent: its arrays are copy-on-write maps of the parent's shared
    regions or of the shared file, which is unlinked at once (it lives on as long as
    they do)."""
    if kind == b"I":
        return pickle.loads(data)
    path, spans, payload = pickle.loads(data)
    file_view = memoryview(b"")
    if path is not None:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            mem = mmap.mmap(fh.fileno(), size, access=mmap.ACCESS_COPY) if size else b""
        os.unlink(path)
        file_view = memoryview(mem)
    from scenarios.cosim.shared_buffers import open_region

    parts = [file_view[a:a + n] if key is None
             else memoryview(open_region(tuple(key)))[a:a + n] for key, a, n in spans]
    return pickle.loads(payload, buffers=parts)


# ----------------------------------------------------------------------------- child
def _die_with_parent(parent: int) -> None:
    """SIGKILL to this process when its parent dies (Linux), or end now if it is gone."""
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def _serve(inp: BinaryIO, out: BinaryIO, ready: Callable[[], None] = lambda: None) -> int:
    """Answer jobs until stdin closes.

    A job's bytes are read as they come, its unpickling waits for ``ready()`` (the
    preload's end): unpickling imports modules (numpy's), which must not happen in two
    threads at once (a partially initialised module)."""
    while True:
        head = inp.read(1 + _LENGTH.size)
        if len(head) < 1 + _LENGTH.size:
            return 0
        (size,) = _LENGTH.unpack(head[1:])
        data = inp.read(size)
        if len(data) < size:  # the parent is gone
            return 0
        ready()  # a failed import ends the child (the parent: "ended without an answer")
        job, kwargs = _unshare(head[:1], data)
        del data
        try:
            reply: tuple[Any, ...] = ("ok", JOBS[job](**kwargs))
        except BaseException as exc:  # noqa: BLE001 - every failure goes to the parent
            reply = ("error", "OSError" if isinstance(exc, OSError) else type(exc).__name__,
                     exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc),
                     getattr(exc, "errno", None) if isinstance(exc, OSError) else None,
                     getattr(exc, "filename", None) if isinstance(exc, OSError) else None,
                     traceback.format_exc())
        pickle.dump(reply, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()


def main(argv: Sequence[str]) -> int:
    """The child: ``PARENT_PID NICENESS [MODULE ...]`` (modules imported before any job,
    in a thread of that niceness)."""
    from scenarios.process_settings import apply as apply_process_settings

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(int(argv[0]))
    apply_process_settings()
    out = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # a stray print goes to stderr
    # The first job is read while the imports run: the parent's send of a run's arrays
    # never waits for them (on a busy machine niced imports may take seconds).
    ready = _preload(argv[2:], int(argv[1]), out)
    return _serve(sys.stdin.buffer, out, ready)


#: Niceness of the thread that imports the preloaded modules (Linux: per thread).
PRELOAD_NICENESS = 10


def _preload(modules: Sequence[str], niceness: int = PRELOAD_NICENESS,
             out: BinaryIO | None = None) -> Callable[[], None]:
    """Start importing ``modules`` in a thread of niceness ``niceness`` (by default low
    priority: the imports use only CPU that the run's loop leaves idle); returns the
    function that waits for the imports to end (and raises their error).

    The jobs run in the main thread at the normal priority.  A job that arrives before
    the imports are done (a busy machine starves a niced thread) gives the importing
    thread the normal priority back where the system allows it (raising a priority
    needs ``CAP_SYS_NICE`` or an ``RLIMIT_NICE``, e.g. as root); elsewhere it waits."""
    failed: list[BaseException] = []
    tid: list[int] = []

    def work() -> None:
        tid.append(threading.get_native_id())
        with contextlib.suppress(OSError, AttributeError):
            if niceness:
                os.setpriority(os.PRIO_PROCESS, tid[0], niceness)
        try:
            for module in modules:
                importlib.import_module(module)
        except BaseException as exc:  # noqa: BLE001 - raised again in the main thread
            failed.append(exc)
        if out is not None:  # the first byte the parent reads (`OutputWorker.preloaded`);
            with contextlib.suppress(OSError):  # no answer is written before it
                out.write(_PRELOADED)
                out.flush()

    t = threading.Thread(target=work, name="preload", daemon=True)
    t.start()

    def ready() -> None:
        if t.is_alive() and niceness and tid:
            with contextlib.suppress(OSError, AttributeError):
                os.setpriority(os.PRIO_PROCESS, tid[0], 0)
        t.join()
        if failed:
            raise failed[0]

    return ready

if __name__ == "__main__":
    # Every job has answered (and closed its files) before stdin closes: the child ends
    # without the interpreter's teardown of matplotlib, rerun-sdk and pyarrow (~0.2 s,
    # which the parent would wait for when it reaps the child).
    code = main(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)

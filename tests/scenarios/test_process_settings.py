"""The process settings (`scenarios.process_settings`).  The allocator's, applied in
hev-acc's processes,
they keep freed blocks for reuse: arrays of a few megabytes made again after others were
dropped fault no pages in, where glibc's defaults (the heap's top trimmed once more
than twice the largest block is free) fault most of them in again."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = """
import resource, sys
import numpy as np
if sys.argv[1] == "1":
    from scenarios.process_settings import keep_freed_memory
    assert keep_freed_memory()
def work():  # four signals of a 100-ego run at once (3.2 MB each), then dropped
    arrays = [np.ones((4000, 100)) for _ in range(4)]
    del arrays
work()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    work()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(apply: bool) -> int:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("MALLOC_") and k != "HEV_ACC_KEEP_FREED_MEMORY"}
    out = subprocess.run([sys.executable, "-c", PROBE, "1" if apply else "0"], env=env,
                         check=True, capture_output=True, text=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_blocks_are_reused_without_page_faults() -> None:
    plain, kept = _faults(False), _faults(True)
    assert plain > 20 * 2000  # the heap's top trimmed each time: ~3000 pages again
    assert kept < 50


def test_it_can_be_switched_off(monkeypatch: pytest.MonkeyPatch) -> None:
    from scenarios.process_settings import keep_freed_memory

    monkeypatch.setenv("HEV_ACC_KEEP_FREED_MEMORY", "0")
    assert keep_freed_memory() is False


def test_the_command_line_runs_one_blas_thread_unless_told_otherwise() -> None:
    # `hev-acc` sets OPENBLAS_NUM_THREADS=1 before numpy loads (where it is not set), so
    # OpenBLAS starts no threads of its own; a user's own setting is kept.
    probe = (
        "import contextlib, io, os\n"
        "from scenarios.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    main(['--version'])\n"
        "import numpy as np\n"
        "a = np.ones((400, 400)); a @ a\n"
        "print(os.environ['OPENBLAS_NUM_THREADS'], len(os.listdir('/proc/self/task')))\n")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", probe], env=env, check=True,
                         capture_output=True, text=True).stdout.split()
    assert out == ["1", "1"]  # one OS thread: no BLAS threads
    env["OPENBLAS_NUM_THREADS"] = "2"
    out = subprocess.run([sys.executable, "-c", probe], env=env, check=True,
                         capture_output=True, text=True).stdout.split()
    assert out[0] == "2" and int(out[1]) >= 2  # the user's setting, and its threads

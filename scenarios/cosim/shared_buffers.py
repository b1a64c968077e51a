"""Signal buffers that another process can map: a run's recorder in shared memory.

A run with output workers (`scenarios.outputs.worker`) keeps its signal buffers in one
`SharedRegion`: an anonymous shared-memory file (Linux ``memfd_create``) mapped into
this process, the arrays views of it.  When a job sends such views to a worker, it
sends where they are (`locate`: the region's key, the offset, the length) instead of
their bytes, and the worker maps the same pages (`open_region`: this process's
``/proc/<pid>/fd/<fd>``, copy-on-write, so the worker's writes stay its own).  Before
this, a run's hand-over wrote every array into a shared file first: ~1.0 s at 500 egos
over 400 s, ~2.3 s at 1000 (and as much memory again in ``/dev/shm``).

The region lives as long as its arrays: its file descriptor is closed when the last
view is gone (`weakref.finalize` on the map).  Nothing outlives the process, whatever
ends it (an anonymous file has no name).  Where ``memfd_create`` or ``/proc`` is
missing, `available` is False and the recorder allocates plain arrays (the jobs then
copy, as before).

This module imports only the standard library and numpy; the worker's side
(`open_region`) only the standard library.
"""

from __future__ import annotations

import mmap
import os
import threading
import weakref
from typing import Any

#: Alignment of each array in a region (bytes).
ALIGN = 64
#: A region's key: the owning process, its descriptor, the file's inode and size.
Key = tuple[int, int, int, int]

_LOCK = threading.Lock()
#: Live regions of this process: key -> (base address, size); a region leaves with its
#: map (`_release`).
_LIVE: dict[Key, tuple[int, int]] = {}
#: Regions of another process mapped here (the worker's side), by key.
_OPENED: dict[Key, mmap.mmap] = {}


def available() -> bool:
    """Whether regions can be made here (Linux: ``os.memfd_create`` and ``/proc``)."""
    return hasattr(os, "memfd_create") and os.path.isdir(f"/proc/{os.getpid()}/fd")


def _aligned(nbytes: int) -> int:
    """``nbytes`` rounded up to `ALIGN`: where the next array starts."""
    return -(-nbytes // ALIGN) * ALIGN


def _address(buf: Any) -> int:
    import numpy as np

    return int(np.frombuffer(buf, dtype=np.uint8).ctypes.data) if len(buf) else 0


def _release(key: Key, fd: int) -> None:
    with _LOCK:
        _LIVE.pop(key, None)
    try:
        os.close(fd)
    except OSError:  # pragma: no cover - already closed
        pass


class SharedRegion:
    """``nbytes`` of shared memory; `array` carves arrays out of it, in order."""

    def __init__(self, nbytes: int) -> None:
        size = max(int(nbytes), 1)
        fd = os.memfd_create("hev-acc-buffers", os.MFD_CLOEXEC)
        try:
            os.ftruncate(fd, size)
            self._map = mmap.mmap(fd, size)
            ino = os.fstat(fd).st_ino
        except BaseException:
            os.close(fd)
            raise
        self.key: Key = (os.getpid(), fd, ino, size)
        self.size = size
        self._used = 0
        base = _address(self._map)
        with _LOCK:
            _LIVE[self.key] = (base, size)
        weakref.finalize(self._map, _release, self.key, fd)

    def array(self, shape: tuple[int, ...], dtype: Any, fill: Any = None) -> Any:
        """The next array of ``shape`` and ``dtype`` in the region (``fill``: its value)."""
        import numpy as np

        dt = np.dtype(dtype)
        count = int(np.prod(shape, dtype=np.int64))
        offset = _aligned(self._used)
        end = offset + count * dt.itemsize
        if end > self.size:
            raise ValueError(f"shared region of {self.size} bytes: no room for {shape}")
        self._used = end
        arr = np.frombuffer(self._map, dtype=dt, count=count, offset=offset).reshape(shape)
        if fill is not None:
            arr.fill(fill)
        return arr

    @staticmethod
    def nbytes_for(shapes: list[tuple[int, ...]], itemsize: int) -> int:
        """Bytes a region needs for arrays of ``shapes`` (aligned as `array` lays them)."""
        total = 0
        for shape in shapes:
            n = 1
            for s in shape:
                n *= int(s)
            total = _aligned(total) + n * itemsize
        return total


def locate(buf: memoryview) -> tuple[Key, int] | None:
    """Where the bytes of ``buf`` lie in a live region of this process: its key and the
    offset; None if they are not (all) in one."""
    n = buf.nbytes
    if not n or not _LIVE:
        return None
    addr = _address(buf)
    with _LOCK:
        items = list(_LIVE.items())
    for key, (base, size) in items:
        if base <= addr and addr + n <= base + size:
            return key, addr - base
    return None


def open_region(key: Key) -> mmap.mmap:
    """The region ``key`` of another (the parent) process, mapped copy-on-write here
    (once per key); `OSError` if it is gone or is another file than the one named."""
    got = _OPENED.get(key)
    if got is not None:
        return got
    pid, fd, ino, size = key
    with open(f"/proc/{pid}/fd/{fd}", "rb") as fh:
        if os.fstat(fh.fileno()).st_ino != ino:
            raise OSError(f"shared region {key}: the descriptor names another file")
        mem = mmap.mmap(fh.fileno(), size, access=mmap.ACCESS_COPY)
    _OPENED[key] = mem
    return mem

"""Shared signal buffers (`scenarios.cosim.shared_buffers`): a run's recorder in shared
memory, mapped by the output workers instead of copied to them.

No SUMO here: the regions themselves, the jobs that send views of them
(`scenarios.outputs.worker._share`), a child that maps them and the recorder that
keeps its buffers in one.  That a run with workers writes the same files as one
without is `test_output_worker.test_workers_write_the_same_files_as_the_process`.
"""

from __future__ import annotations

import gc
import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from scenarios.cosim import shared_buffers as sb
from scenarios.cosim.recorder import Recorder
from scenarios.outputs import worker
from scenarios.outputs.worker import OutputWorker

pytestmark = pytest.mark.skipif(not sb.available(), reason="no memfd_create or /proc here")


def _region_arrays(shapes: list[tuple[int, ...]], seed: int = 0) -> list[np.ndarray]:
    region = sb.SharedRegion(sb.SharedRegion.nbytes_for(shapes, 8))
    rng = np.random.default_rng(seed)
    arrays = [region.array(s, np.float64, np.nan) for s in shapes]
    for a in arrays:
        a[...] = rng.normal(size=a.shape)
    return arrays


def test_region_arrays_are_aligned_apart_and_filled() -> None:
    shapes = [(7, 3), (1, 1), (40, 5)]
    region = sb.SharedRegion(sb.SharedRegion.nbytes_for(shapes, 8))
    arrays = [region.array(s, np.float64, np.nan) for s in shapes]
    starts = [a.ctypes.data for a in arrays]
    assert all(s % sb.ALIGN == 0 for s in starts)
    for a, b in zip(arrays, arrays[1:], strict=False):  # in order, not overlapping
        assert a.ctypes.data + a.nbytes <= b.ctypes.data
    assert all(np.isnan(a).all() for a in arrays)
    with pytest.raises(ValueError, match="no room"):
        region.array((1,), np.float64)


def test_locate_gives_the_offset_of_a_view_and_nothing_for_other_memory() -> None:
    a, b = _region_arrays([(100, 4), (50, 4)])
    base = sb.locate(memoryview(a).cast("B"))
    assert base is not None
    key, off_a = base
    got = sb.locate(memoryview(b[10:20]).cast("B"))
    assert got is not None and got[0] == key
    assert got[1] == off_a + (b.ctypes.data - a.ctypes.data) + 10 * 4 * 8
    assert sb.locate(memoryview(np.ones((100, 4))).cast("B")) is None


def test_a_region_closes_its_descriptor_with_its_last_array() -> None:
    a, b = _region_arrays([(10, 2), (10, 2)])
    key, _ = sb.locate(memoryview(a).cast("B"))
    fd = key[1]
    assert os.fstat(fd).st_ino == key[2]
    view = b[3:5]
    del a, b
    gc.collect()
    assert os.fstat(fd).st_ino == key[2]  # a view keeps the region
    del view
    gc.collect()
    assert key not in sb._LIVE
    with pytest.raises(OSError):
        os.fstat(fd)


def test_a_job_of_region_views_sends_where_they_are_not_their_bytes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    shm = tmp_path / "shm"
    shm.mkdir()
    monkeypatch.setattr(worker, "_shared_dir", lambda: str(shm))
    a, b = _region_arrays([(4001, 101), (4001, 101)], seed=1)
    a[5, 6] = np.nan
    signals = {"a": a[:4000], "b": b[1:]}  # row slices, as a run's buffers are sent
    shared: list[str] = []
    kind, data = worker._share(("echo", {"signals": signals}), shared)
    assert kind == b"S" and shared == []  # no file: nothing was copied
    assert len(data) < 10_000  # not the 6.5 MB of the arrays
    with OutputWorker() as w:
        small = np.arange(12.0)  # a plain array beside them: in the job's pickle
        w.submit("echo", signals=signals, small=small, name="x")
        back = w.result()
    for k, v in signals.items():
        np.testing.assert_array_equal(back["signals"][k], v)  # every bit, NaN included
    np.testing.assert_array_equal(back["small"], small)
    assert back["name"] == "x"
    assert list(shm.iterdir()) == []


def test_region_views_and_a_large_plain_array_in_one_job(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    shm = tmp_path / "shm"
    shm.mkdir()
    monkeypatch.setattr(worker, "_shared_dir", lambda: str(shm))
    (a,) = _region_arrays([(3000, 50)], seed=2)
    plain = np.random.default_rng(3).normal(size=(2000, 100))  # 1.6 MB: the shared file
    with OutputWorker() as w:
        w.submit("echo", a=a, plain=plain, a_again=a[7:9])
        assert len(list(shm.iterdir())) <= 1
        back = w.result()
    np.testing.assert_array_equal(back["a"], a)
    np.testing.assert_array_equal(back["a_again"], a[7:9])
    np.testing.assert_array_equal(back["plain"], plain)
    assert list(shm.iterdir()) == []


def test_the_childs_writes_stay_its_own() -> None:
    (a,) = _region_arrays([(64, 8)], seed=4)
    before = a.copy()
    key, off = sb.locate(memoryview(a).cast("B"))
    # What the child does (`_unshare`), here in this process: a copy-on-write map.
    mem = sb.open_region(key)
    mapped = np.frombuffer(mem, dtype=np.float64, count=a.size, offset=off).reshape(a.shape)
    np.testing.assert_array_equal(mapped, a)
    mapped[0, 0] = 123.0
    np.testing.assert_array_equal(a, before)
    sb._OPENED.pop(key)


def test_open_region_refuses_another_file_under_the_same_descriptor() -> None:
    (a,) = _region_arrays([(8, 8)])
    key, _ = sb.locate(memoryview(a).cast("B"))
    with pytest.raises(OSError, match="another file"):
        sb.open_region((key[0], key[1], key[2] + 1, key[3]))


def test_the_recorder_keeps_shared_buffers_only_when_asked() -> None:
    time_s = np.arange(0.0, 10.05, 0.1)
    shared = Recorder(time_s, 4, first_step=3, background_every=10, shared=True)
    plain = Recorder(time_s, 4, first_step=3, background_every=10)
    assert set(shared.buffers) == set(plain.buffers)
    for name, buf in shared.buffers.items():
        assert buf.shape == plain.buffers[name].shape == (time_s.size - 3, 4)
        assert np.isnan(buf).all()
        assert sb.locate(memoryview(buf).cast("B")) is not None
        assert sb.locate(memoryview(plain.buffers[name]).cast("B")) is None
    key = sb.locate(memoryview(shared.buffers["speed_mps"]).cast("B"))[0]
    assert {sb.locate(memoryview(b).cast("B"))[0] for b in shared.buffers.values()} == {key}
    pickle.dumps(shared.buffers)  # plain arrays to pickle (a Result's data)

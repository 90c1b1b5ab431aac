"""The DAgger data set on disk: records come back as written, and reading them does not grow RAM."""

from pathlib import Path

import numpy as np
import pytest

from bulletform.cli.dataset_memory import memory_mb
from bulletform.learning.dataset import TeamDataset


def _records(rng, count, n):
    return [
        (rng.random((n, 100, 100)) < 0.1, rng.random((n, n)) < 0.5, rng.standard_normal((n, 2)))
        for _ in range(count)
    ]


def test_records_read_back_as_written_in_any_order_and_after_more_appends(tmp_path, rng):
    d = TeamDataset(tmp_path / "d", 4, np.zeros(4, bool))
    recs = _records(rng, 6, 4)
    for r in recs[:4]:
        d.append(*r)
    idx = np.array([3, 0, 3, 1])  # unsorted, repeated
    maps, gso, act = d.get(idx)
    for r in recs[4:]:  # appended after a read: the next read must see them
        d.append(*r)
    maps2, _, act2 = d.get(np.array([5, 4, 2]))
    for row, i in enumerate(idx):
        assert np.array_equal(maps[row], recs[i][0]) and np.array_equal(gso[row], recs[i][1])
        assert np.array_equal(act[row], recs[i][2].astype(np.float32))
    for row, i in enumerate([5, 4, 2]):
        assert np.array_equal(maps2[row], recs[i][0])
        assert np.array_equal(act2[row], recs[i][2].astype(np.float32))
    assert maps.dtype == np.uint8 and maps.shape == (4, 4, 100, 100)
    assert gso.shape == (4, 4, 4) and act.shape == (4, 4, 2)
    with pytest.raises(IndexError, match=r"\[0, 6\)"):
        d.get(np.array([6]))
    with pytest.raises(IndexError):
        d.get(np.array([-1]))
    d.close()
    again = TeamDataset(tmp_path / "d", 4, np.zeros(4, bool), readonly=True)
    assert again.count == 6 and np.array_equal(again.get(np.array([2]))[0][0], recs[2][0])
    again.close()


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="needs Linux /proc")
def test_reading_every_record_does_not_map_the_data_set_into_memory(tmp_path):
    """48 MB of records read twice over: a memory map would leave them all in the resident set."""
    n, count = 5, 8000  # 6,254 bytes a record
    d = TeamDataset(tmp_path / "d", n, np.zeros(n, bool))
    maps = np.random.default_rng(0).random((n, 100, 100)) < 0.5
    for _ in range(count):
        d.append(maps, np.ones((n, n)), np.zeros((n, 2)))
    d.flush()
    assert d.size_bytes() > 45e6
    before = memory_mb()["file_mb"]
    for _ in range(2):
        for start in range(0, count, 4):
            d.get(np.arange(start, start + 4))
    grown_mb = memory_mb()["file_mb"] - before
    d.close()
    assert grown_mb < 8, f"file-backed resident memory grew by {grown_mb:.1f} MB"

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


def test_mixed_sizes_read_back_in_the_order_appended_and_truncate_together(tmp_path, rng):
    from bulletform.learning.dataset import MixedTeamDataset

    sizes = [4, 7, 4, 4, 7, 9, 7]
    recs = [_records(rng, 1, n)[0] for n in sizes]
    d = MixedTeamDataset(tmp_path / "d", [9, 4, 7])
    for r in recs:
        d.append(*r)
    assert d.count == 7 and d.team_size(np.arange(7)).tolist() == sizes
    idx = np.array([6, 0, 5, 3, 0])  # unsorted, repeated, mixed sizes
    for (maps, gso, act), i in zip(d.get_teams(idx), idx, strict=True):
        assert maps.shape == (sizes[i], 100, 100)
        assert np.array_equal(maps, recs[i][0]) and np.array_equal(gso, recs[i][1])
        assert np.array_equal(act, recs[i][2].astype(np.float32))
    with pytest.raises(ValueError, match="a team of 5"):
        d.append(*_records(rng, 1, 5)[0])
    with pytest.raises(IndexError, match=r"\[0, 7\)"):
        d.get_teams(np.array([7]))
    d.truncate(4)  # keeps 4, 7, 4, 4: every size cut at the same moment
    assert d.count == 4 and [p.count for p in d.parts.values()] == [3, 1, 0]
    d.append(*recs[5])  # a 9 after the cut is record 4
    d.close()
    again = MixedTeamDataset(tmp_path / "d", [4, 7, 9])
    assert again.team_size(np.arange(5)).tolist() == [4, 7, 4, 4, 9]
    by_size = again.records_of()  # against the order written above, by hand
    assert {n: r.tolist() for n, r in by_size.items()} == {4: [0, 2, 3], 7: [1], 9: [4]}
    (m9, _, _), (m7, _, _) = again.get_teams(np.array([4, 1]))
    assert np.array_equal(m9, recs[5][0]) and np.array_equal(m7, recs[1][0])
    again.close()
    with pytest.raises(ValueError, match="another shape"):
        MixedTeamDataset(tmp_path / "d", [4, 7])

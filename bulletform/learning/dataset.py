"""The aggregated DAgger data set D on disk: whole-team snapshots ``(o(t), S(t), u*(t))``.

Each record holds the team's N occupancy maps bit-packed (N * 1250 bytes for 100x100), the GSO
bit-packed and the expert actions as float32. Records are appended to flat files; only a
record count in the training checkpoint makes them part of the data set, so a run killed
mid-episode loses at most that episode and ``truncate()`` on resume drops the partial tail.
RAM use does not grow with the data set: ``get`` reads the records it needs with ``os.pread``,
so they pass through the page cache (which the kernel reclaims) and never join the process's
resident set, as the pages of an ``np.memmap`` would (``make bench``'s ``dataset`` section).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from bulletform.occupancy import MAP_SIZE


def _check_count(root: Path, have: int, want: int) -> None:
    """``ValueError`` when a checkpoint expects more records than the data set holds."""
    if want > have:
        raise ValueError(f"{root}: data set has {have} records, checkpoint expects {want}")


class TeamDataset:
    """``readonly=True`` opens an existing data set (another run's) for reading only."""

    def __init__(
        self, root: str | Path, num_robots: int, landmark_mask: np.ndarray, readonly: bool = False
    ):
        self.root = Path(root)
        if readonly and not (self.root / "meta.json").is_file():
            raise FileNotFoundError(f"{self.root}: no data set here (no meta.json)")
        self.root.mkdir(parents=True, exist_ok=True)
        self.n = num_robots
        self.landmark_mask = np.asarray(landmark_mask, dtype=bool)
        self.map_bytes = num_robots * MAP_SIZE * MAP_SIZE // 8
        self.gso_bytes = (num_robots * num_robots + 7) // 8
        self.act_floats = num_robots * 2
        meta = {
            "num_robots": num_robots,
            "map_size": MAP_SIZE,
            "landmark_mask": self.landmark_mask.tolist(),
        }
        meta_path = self.root / "meta.json"
        if meta_path.exists():
            old = json.loads(meta_path.read_text())
            if old != meta:
                raise ValueError(f"{self.root}: data set of another shape ({old}), expected {meta}")
        else:
            meta_path.write_text(json.dumps(meta))
        self.readonly = readonly
        self._files = (
            {}
            if readonly
            else {k: open(self.root / f"{k}.bin", "ab") for k in ("maps", "gso", "actions")}
        )
        self.count = os.path.getsize(self.root / "maps.bin") // self.map_bytes
        self._readers: dict[str, int] | None = None
        self._dirty = False

    def append(self, maps: np.ndarray, gso: np.ndarray, actions: np.ndarray) -> None:
        if self.readonly:
            raise PermissionError(f"{self.root}: data set opened read-only")
        self._files["maps"].write(np.packbits(maps.astype(bool)).tobytes())
        self._files["gso"].write(np.packbits(gso > 0.5).tobytes())
        self._files["actions"].write(np.asarray(actions, dtype=np.float32).tobytes())
        self.count += 1
        self._dirty = True

    def flush(self) -> int:
        """Make every appended record durable; returns the record count."""
        for f in self._files.values():
            f.flush()
            os.fsync(f.fileno())
        return self.count

    def truncate(self, count: int) -> None:
        """Drop records beyond ``count`` (a partial episode of an interrupted run)."""
        _check_count(self.root, self.count, count)
        self.flush()
        for k, size in (
            ("maps", self.map_bytes),
            ("gso", self.gso_bytes),
            ("actions", self.act_floats * 4),
        ):
            self._files[k].close()
            os.truncate(self.root / f"{k}.bin", count * size)
            self._files[k] = open(self.root / f"{k}.bin", "ab")
        self.count = count

    def _read(self, name: str, size: int, idx: np.ndarray) -> np.ndarray:
        """Bytes ``(len(idx), size)`` of records ``idx`` of ``<name>.bin``, one ``pread`` each."""
        if self._readers is None:
            self._readers = {
                k: os.open(self.root / f"{k}.bin", os.O_RDONLY) for k in ("maps", "gso", "actions")
            }
        fd = self._readers[name]
        out = np.empty((len(idx), size), np.uint8)
        for row, i in enumerate(idx):
            out[row] = np.frombuffer(os.pread(fd, size, int(i) * size), np.uint8)
        return out

    def get(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Records ``idx`` → maps ``uint8 (B, N, 100, 100)``, gso ``(B, N, N)``, actions ``(B, N, 2)``."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        if len(idx) and (idx.min() < 0 or idx.max() >= self.count):
            raise IndexError(f"{self.root}: record indices must lie in [0, {self.count})")
        if self._dirty:  # appended records still in Python's write buffers
            for f in self._files.values():
                f.flush()
            self._dirty = False
        maps = self._read("maps", self.map_bytes, idx)
        gso = self._read("gso", self.gso_bytes, idx)
        act = self._read("actions", self.act_floats * 4, idx).view(np.float32)
        m = np.unpackbits(maps, axis=1).reshape(len(idx), self.n, MAP_SIZE, MAP_SIZE)
        s = np.unpackbits(gso, axis=1)[:, : self.n * self.n].reshape(len(idx), self.n, self.n)
        return m, s.astype(np.float32), act.reshape(len(idx), self.n, 2)

    def get_teams(self, idx: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Records ``idx`` as a list of ``(maps (N, 100, 100), gso (N, N), actions (N, 2))``."""
        return list(zip(*self.get(idx), strict=True))

    def size_bytes(self) -> int:
        return self.count * (self.map_bytes + self.gso_bytes + self.act_floats * 4)

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        for fd in (self._readers or {}).values():
            os.close(fd)
        self._readers = None


class MixedTeamDataset:
    """D for a run whose episodes have different team sizes (``TrainConfig.team_sizes``): one
    :class:`TeamDataset` per size in ``n<N>/`` and ``sizes.bin``, the team size of every record
    in the order appended (one byte each), so a record's index is its place in the whole run and
    ``truncate`` cuts every size at the same moment. Triangulation only (no landmarks)."""

    def __init__(self, root: str | Path, team_sizes: tuple[int, ...] | list[int]):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.sizes = sorted(set(int(n) for n in team_sizes))
        meta = {"team_sizes": self.sizes, "map_size": MAP_SIZE}
        meta_path = self.root / "meta.json"
        if meta_path.exists():
            old = json.loads(meta_path.read_text())
            if old != meta:
                raise ValueError(f"{self.root}: data set of another shape ({old}), expected {meta}")
        else:
            meta_path.write_text(json.dumps(meta))
        self.parts = {
            n: TeamDataset(self.root / f"n{n}", n, np.zeros(n, dtype=bool)) for n in self.sizes
        }
        self._order_path = self.root / "sizes.bin"
        self.order: list[int] = (
            np.fromfile(self._order_path, np.uint8).tolist() if self._order_path.exists() else []
        )
        self._order_file = open(self._order_path, "ab")
        self._local = self._local_indices()

    def _local_indices(self) -> list[int]:
        """Each record's index within its size's :class:`TeamDataset`."""
        seen = dict.fromkeys(self.sizes, 0)
        local = []
        for n in self.order:
            local.append(seen[n])
            seen[n] += 1
        return local

    def records_of(self) -> dict[int, np.ndarray]:
        """Per team size, the indices of its records in the whole run, ascending."""
        order = np.asarray(self.order, dtype=np.int64)
        return {n: np.flatnonzero(order == n) for n in self.sizes}

    @property
    def count(self) -> int:
        return len(self.order)

    def append(self, maps: np.ndarray, gso: np.ndarray, actions: np.ndarray) -> None:
        n = int(np.shape(maps)[0])
        if n not in self.parts:
            raise ValueError(f"{self.root}: a team of {n}, not one of {self.sizes}")
        part = self.parts[n]
        self._local.append(part.count)
        part.append(maps, gso, actions)
        self._order_file.write(bytes([n]))
        self.order.append(n)

    def flush(self) -> int:
        for part in self.parts.values():
            part.flush()
        self._order_file.flush()
        os.fsync(self._order_file.fileno())
        return self.count

    def truncate(self, count: int) -> None:
        """Drop records beyond ``count`` (each size's tail and the order file's)."""
        _check_count(self.root, self.count, count)
        self.flush()
        self.order = self.order[:count]
        for n, part in self.parts.items():
            kept = sum(1 for m in self.order if m == n)
            if part.count < kept:
                raise ValueError(f"{part.root}: {part.count} records, sizes.bin expects {kept}")
            part.truncate(kept)
        self._order_file.close()
        os.truncate(self._order_path, count)
        self._order_file = open(self._order_path, "ab")
        self._local = self._local[:count]

    def team_size(self, idx: np.ndarray) -> np.ndarray:
        """The team size of each record ``idx`` (a lookup per index, not a copy of the order)."""
        return np.array([self.order[i] for i in np.asarray(idx).reshape(-1)], dtype=np.int64)

    def get_teams(self, idx: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Records ``idx``, in the order given, as ``(maps, gso, actions)`` of their own size."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        if len(idx) and (idx.min() < 0 or idx.max() >= self.count):
            raise IndexError(f"{self.root}: record indices must lie in [0, {self.count})")
        out: list = [None] * len(idx)
        sizes = self.team_size(idx)
        local = np.array([self._local[i] for i in idx], dtype=np.int64)
        for n in np.unique(sizes):
            rows = np.flatnonzero(sizes == n)
            for row, team in zip(rows, self.parts[int(n)].get_teams(local[rows]), strict=True):
                out[row] = team
        return out

    def size_bytes(self) -> int:
        return sum(part.size_bytes() for part in self.parts.values()) + self.count

    # what the trainer asks of D (:class:`AggregateDataset`); a mixed run has no earlier data
    prior_count = 0

    def describe(self) -> list[dict]:
        return []

    def close(self) -> None:
        for part in self.parts.values():
            part.close()
        self._order_file.close()


def describe_priors(priors: list[tuple[TeamDataset, int]]) -> list[dict]:
    """``[{"path", "records"}]`` of earlier data sets, as a run's ``prior_data.json`` holds them."""
    return [{"path": str(d.root), "records": n} for d, n in priors]


class AggregateDataset:
    """D as the union of read-only earlier data sets (each cut at a fixed record count) and the
    run's own :class:`TeamDataset`, which comes last; ``get`` takes indices into the union."""

    def __init__(self, priors: list[tuple[TeamDataset, int]], own: TeamDataset):
        for d, n in priors:
            if n > d.count:
                raise ValueError(f"{d.root}: has {d.count} records, the run expects {n}")
        self.priors = priors
        self.own = own
        self.offsets = np.cumsum([0] + [n for _, n in priors])

    def describe(self) -> list[dict]:
        return describe_priors(self.priors)

    @property
    def prior_count(self) -> int:
        return int(self.offsets[-1])

    @property
    def count(self) -> int:
        return self.prior_count + self.own.count

    def get(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Records ``idx`` of the union, in the order given."""
        idx = np.asarray(idx)
        part = np.searchsorted(self.offsets, idx, side="right") - 1
        out: list[np.ndarray] = []
        sources = [d for d, _ in self.priors] + [self.own]
        for k in np.unique(part):
            sel = np.flatnonzero(part == k)
            got = sources[k].get(idx[sel] - self.offsets[k])
            if not out:
                out = [np.empty((len(idx), *g.shape[1:]), g.dtype) for g in got]
            for o, g in zip(out, got, strict=True):
                o[sel] = g
        maps, gso, actions = out
        return maps, gso, actions

    def get_teams(self, idx: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Records ``idx`` of the union as a list of ``(maps, gso, actions)``."""
        return list(zip(*self.get(idx), strict=True))

    def close(self) -> None:
        for d, _ in self.priors:
            d.close()

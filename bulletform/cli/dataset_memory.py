"""Does RAM stay flat while the DAgger data set grows? ``python -m bulletform.cli.dataset_memory``.

Grows a :class:`~bulletform.learning.dataset.TeamDataset` of 5-robot snapshots in stages up to
``--records`` (default 800,000: 200 episodes of 200 s sampled every 0.05 s, the most
``train/paper.toml`` can collect), and after each stage draws ``--batches`` mini-batches of 4
snapshots (16 robot samples, as training does) uniformly from all of it. It prints, as JSON, the
process's peak and current resident memory (anonymous and file-backed, ``/proc/self/status``)
after each stage, then the file-backed memory that as many mini-batch reads of the final data
set's maps leave through an ``np.memmap`` (how the data set read before commit 52d7953, 2026-12-18). Run in its own process by ``make bench``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from bulletform.learning.dataset import TeamDataset

NUM_ROBOTS = 5
TEAMS_PER_BATCH = 4  # ceil(16 robot samples / 5 robots)


def memory_mb() -> dict:
    """Peak (``VmHWM``) and current resident memory of this process, split as the kernel reports, MB."""
    keys = {"VmHWM": "peak_rss_mb", "VmRSS": "rss_mb", "RssAnon": "anon_mb", "RssFile": "file_mb"}
    out = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in keys:
            out[keys[key]] = int(value.split()[0]) / 1024
    return out


def measure(root: Path, records: int, stages: int, batches: int, seed: int = 0) -> dict:
    """Grow a data set under ``root`` in ``stages`` equal steps to ``records``, reading as training does."""
    rng = np.random.default_rng(seed)
    d = TeamDataset(root, NUM_ROBOTS, np.zeros(NUM_ROBOTS, bool))
    maps = rng.random((NUM_ROBOTS, 100, 100)) < 0.02  # content does not change the sizes
    gso, act = np.ones((NUM_ROBOTS, NUM_ROBOTS)), np.zeros((NUM_ROBOTS, 2))
    rows = [{"records": 0, **memory_mb()}]
    for k in range(1, stages + 1):
        while d.count < records * k // stages:
            d.append(maps, gso, act)
        d.flush()
        t = time.perf_counter()
        for _ in range(batches):
            d.get(np.sort(rng.integers(0, d.count, TEAMS_PER_BATCH)))
        read_us = 1e6 * (time.perf_counter() - t) / batches
        rows.append(
            {
                "records": d.count,
                "disk_mb": d.size_bytes() / 2**20,
                "read_us_per_batch": read_us,
                **memory_mb(),
            }
        )
    d.close()
    before = memory_mb()["file_mb"]
    size = d.map_bytes
    mm = np.memmap(root / "maps.bin", np.uint8, "r", shape=(d.count, size))
    for _ in range(batches * stages):
        np.array(mm[np.sort(rng.integers(0, d.count, TEAMS_PER_BATCH))])
    memmap_file_mb = memory_mb()["file_mb"] - before
    del mm
    return {
        "records": records,
        "batches_per_stage": batches,
        "stages": rows,
        "memmap_same_reads_file_mb": memmap_file_mb,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bulletform.cli.dataset_memory", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--records", type=int, default=800_000, help="final data-set size, snapshots")
    ap.add_argument("--stages", type=int, default=4, help="growth steps, each followed by reads")
    ap.add_argument("--batches", type=int, default=20_000, help="mini-batches read per stage")
    ap.add_argument(
        "--dir", default=None, help="where the temporary data set goes (default: TMPDIR)"
    )
    args = ap.parse_args(argv)
    if args.records < args.stages or args.stages < 1 or args.batches < 1:
        ap.error("need --records >= --stages >= 1 and --batches >= 1")
    with tempfile.TemporaryDirectory(dir=args.dir, prefix="bulletform-dataset-") as tmp:
        print(json.dumps(measure(Path(tmp), args.records, args.stages, args.batches)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

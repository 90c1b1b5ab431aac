"""Smoke trainer runs shared by the tests: ``train/smoke.toml`` for a few episodes with
``--set``-style overrides, and the check that two run folders hold the same run."""

from __future__ import annotations

import torch

from bulletform.learning.config import load_config
from bulletform.learning.dagger import DaggerTrainer

SMOKE = "train/smoke.toml"


def train_smoke(
    run_dir, episodes: int, sets=(), resume: bool = False, stop_after: int | None = None
) -> list[dict]:
    """Train ``episodes`` episodes of the smoke config with ``sets`` into ``run_dir`` (stopping
    after episode ``stop_after`` if given); its history."""
    cfg = load_config(SMOKE, [f"episodes={episodes}", *sets])
    t = DaggerTrainer(cfg, run_dir, resume=resume)
    try:
        t.train(stop_after=stop_after)
        return t.history
    finally:
        t.close()


def assert_same_run(a, b) -> None:
    """Run folders ``a`` and ``b`` end at the same episode with equal weights and data-set bytes."""
    ca = torch.load(a / "checkpoint.pt", weights_only=True)
    cb = torch.load(b / "checkpoint.pt", weights_only=True)
    assert ca["episode"] == cb["episode"]
    assert ca["dataset_count"] == cb["dataset_count"]
    for k in ca["policy"]:
        assert torch.equal(ca["policy"][k], cb["policy"][k]), k
    for name in ("maps.bin", "gso.bin", "actions.bin"):
        assert (a / "dataset" / name).read_bytes() == (b / "dataset" / name).read_bytes(), name

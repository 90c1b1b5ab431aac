"""``collect_ahead``: each round is collected in a child process during the previous round's
updates, driven by the weights from before those updates; resumes stay exact."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from smoke_training import SMOKE, assert_same_run, train_smoke

from bulletform.learning.collect import Collector, collect_episode
from bulletform.learning.config import load_config
from bulletform.learning.workers import ProcessCollector
from bulletform.policy.model import FormationPolicy

pytestmark = pytest.mark.slow  # trainer runs with a child process

FP32 = ["bf16=false", "threads=1"]  # the learner drives via FastPolicy, as in test_workers.py


def _train(run_dir, episodes, sets=(), resume=False, stop_after=None):
    return train_smoke(run_dir, episodes, [*FP32, *sets], resume, stop_after)


def _policy(run_dir) -> dict:
    return torch.load(run_dir / "checkpoint.pt", weights_only=True)["policy"]


def test_each_round_is_driven_by_the_weights_before_the_previous_rounds_updates(tmp_path):
    hist = _train(tmp_path / "ahead", 3, ["collect_ahead=true"])
    assert [h["episode"] for h in hist] == [1, 2, 3]
    assert all(h["collect_s"] > 0 and "wait_s" in h for h in hist)
    # episodes 1 and 2 are both driven by the initial weights: they are the episodes of a run
    # whose weights never change (no updates), byte for byte
    _train(tmp_path / "frozen", 2, ["updates_per_episode=0"])
    ahead, frozen = (tmp_path / d / "dataset" for d in ("ahead", "frozen"))
    for name in ("maps.bin", "gso.bin", "actions.bin"):
        want = (frozen / name).read_bytes()
        assert (ahead / name).read_bytes()[: len(want)] == want, name
    # episode 3 is driven by the weights after episode 1's updates: an ordinary run stopped
    # after episode 1 has them, and collecting episode 3 with them here gives the same records
    _train(tmp_path / "one", 1)
    cfg = load_config(SMOKE, ["episodes=3", *FP32, "collect_ahead=true"])
    model = FormationPolicy()
    model.load_state_dict(_policy(tmp_path / "one"))
    here = Collector(cfg)
    try:
        snaps, stats, _ = collect_episode(here, model, 3)
    finally:
        here.close()
    assert stats["learner_share"] > 0  # the learner drives part of it, so the weights matter
    tail = np.asarray(snaps.actions, dtype=np.float32).tobytes()
    assert (ahead / "actions.bin").read_bytes()[-len(tail) :] == tail
    assert len((ahead / "actions.bin").read_bytes()) == len(
        (frozen / "actions.bin").read_bytes()
    ) + len(tail)
    maps = b"".join(np.packbits(m.astype(bool)).tobytes() for m in snaps.maps)
    assert (ahead / "maps.bin").read_bytes()[-len(maps) :] == maps
    # an ordinary run drives episode 2 by the weights after episode 1: its data differ
    _train(tmp_path / "plain", 3)
    assert (tmp_path / "plain/dataset/actions.bin").read_bytes() != (
        ahead / "actions.bin"
    ).read_bytes()


def test_a_resumed_run_equals_an_unbroken_one(tmp_path):
    _train(tmp_path / "whole", 4, ["collect_ahead=true"])
    _train(tmp_path / "broken", 2, ["collect_ahead=true"])  # stops with round 3 in flight
    _train(tmp_path / "broken", 4, ["collect_ahead=true"], resume=True)
    assert_same_run(tmp_path / "whole", tmp_path / "broken")
    # stopped by stop_after, the config unchanged: no round is submitted past it
    _train(tmp_path / "branch", 4, ["collect_ahead=true"], stop_after=2)
    assert torch.load(tmp_path / "branch/checkpoint.pt", weights_only=True)["episode"] == 2
    _train(tmp_path / "branch", 4, ["collect_ahead=true"], resume=True)
    assert_same_run(tmp_path / "whole", tmp_path / "branch")
    with pytest.raises(ValueError, match="collect_ahead"):  # it may not change on resume
        _train(tmp_path / "broken", 5, ["collect_ahead=false"], resume=True)


def test_collect_ahead_with_workers_is_refused():
    with pytest.raises(ValueError, match="collect_ahead=True.*workers = 0"):
        load_config(SMOKE, ["collect_ahead=true", "workers=1"])


def test_a_failing_or_dead_collection_process_is_a_clear_error():
    cfg = load_config(SMOKE, FP32)
    pool = ProcessCollector(cfg)
    try:
        pool.submit([1], {"not.a.weight": torch.zeros(1)})
        with pytest.raises(
            RuntimeError, match=r"(?s)episodes \[1\]: collection failed.*not\.a\.weight"
        ):
            pool.result()
        pool.proc.kill()
        pool.proc.join()
        with pytest.raises(RuntimeError, match=r"episodes \[2\]: the collection process died"):
            pool.submit([2], FormationPolicy().state_dict())
            pool.result()
    finally:
        pool.close()

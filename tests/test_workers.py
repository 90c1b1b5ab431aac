"""DAgger rounds and Ray collection workers: the data set and weights do not depend on K."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from smoke_training import SMOKE, assert_same_run, train_smoke

from bulletform.learning.config import load_config
from bulletform.learning.dagger import DaggerTrainer

# training on Ray workers (the module shares one Ray instance)
pytestmark = [pytest.mark.slow, pytest.mark.ray]

ROUND = [
    "episodes_per_round=2",
    "bf16=false",
    "threads=1",
]  # fp32: the learner drives via FastPolicy


def _train(run_dir, episodes, sets=(), resume=False):
    return train_smoke(run_dir, episodes, [*ROUND, *sets], resume)


def test_an_unreachable_ray_address_is_a_clear_error(tmp_path):
    pytest.importorskip("ray")
    cfg = load_config(SMOKE, [*ROUND, "workers=1", "ray_address=127.0.0.1:9"])
    t = DaggerTrainer(cfg, tmp_path / "r")
    try:
        with pytest.raises(RuntimeError, match="ray_address='127.0.0.1:9'"):
            t.train()
    finally:
        t.close()
    # nothing was written to the data set, and no checkpoint claims an episode
    assert t.data.count == 0
    assert not (tmp_path / "r" / "checkpoint.pt").exists()


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_rounds_use_one_set_of_weights_and_learner_drives(tmp_path):
    """With R = 2 both episodes of a round are collected with the round's first weights: the
    data of episodes 1-2 do not depend on the updates after episode 1 (with R = 1 they do)."""
    hist = _train(tmp_path / "r", 4)
    assert [h["episode"] for h in hist] == [1, 2, 3, 4]
    assert any(h["learner_share"] > 0 for h in hist)  # beta < 1 from episode 2 on
    assert hist[0]["collect_s"] == hist[1]["collect_s"]  # one measurement for the round
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path / "r"))
    events.Reload()
    tags = events.Tags()["scalars"]
    for tag in ("charts/updates_per_s", "charts/collect_snapshots_per_s", "charts/workers"):
        assert [s.step for s in events.Scalars(tag)] == [1, 2, 3, 4], tag
    assert {s.value for s in events.Scalars("charts/workers")} == {0.0}
    assert "losses/mse" in tags
    _train(tmp_path / "no-updates", 2, ["updates_per_episode=0"])
    a, b = (tmp_path / d / "dataset" / "actions.bin" for d in ("r", "no-updates"))
    assert b.read_bytes() == a.read_bytes()[: len(b.read_bytes())]
    _train(tmp_path / "r1", 2, ["episodes_per_round=1"])
    _train(tmp_path / "r1-no-updates", 2, ["episodes_per_round=1", "updates_per_episode=0"])
    a, b = (tmp_path / d / "dataset" / "actions.bin" for d in ("r1", "r1-no-updates"))
    assert a.read_bytes() != b.read_bytes()


def test_one_and_two_workers_give_the_in_process_run(tmp_path, local_ray):
    _train(tmp_path / "k0", 4)
    _train(tmp_path / "k1", 4, ["workers=1"])
    _train(tmp_path / "k2", 4, ["workers=2"])
    assert_same_run(tmp_path / "k0", tmp_path / "k1")
    assert_same_run(tmp_path / "k0", tmp_path / "k2")
    # a run interrupted after its first round resumes with another K and ends the same
    _train(tmp_path / "mixed", 2, ["workers=2"])
    _train(tmp_path / "mixed", 4, ["workers=0"], resume=True)
    assert_same_run(tmp_path / "k0", tmp_path / "mixed")


def test_mixed_team_sizes_and_impairments_on_two_workers_give_the_in_process_run(
    tmp_path, local_ray
):
    sets = ["team_sizes=[4, 6]", 'impairments={"packet_loss": [0.0, 0.3], "map_latency_steps": 1}']
    _train(tmp_path / "k0", 4, sets)
    _train(tmp_path / "k2", 4, [*sets, "workers=2"])
    ca, cb = (torch.load(tmp_path / d / "checkpoint.pt", weights_only=True) for d in ("k0", "k2"))
    assert all(torch.equal(ca["policy"][k], cb["policy"][k]) for k in ca["policy"])
    for rel in ("sizes.bin", "n4/maps.bin", "n6/maps.bin", "n6/actions.bin"):
        a, b = (tmp_path / d / "dataset" / rel for d in ("k0", "k2"))
        assert a.read_bytes() == b.read_bytes(), rel


def test_a_dead_worker_is_replaced_and_its_episode_rerun(tmp_path, local_ray):
    from bulletform.learning.collect import Collector, collect_episode
    from bulletform.learning.workers import RayCollectors
    from bulletform.policy.model import FormationPolicy

    cfg = load_config(SMOKE, ROUND)
    torch.manual_seed(0)
    model = FormationPolicy()
    pool = RayCollectors(cfg, 2)
    try:
        local_ray.kill(pool.actors[0])  # dies before its first episode
        got = pool.run_round([1, 2, 3], model)
    finally:
        pool.close()
    here = Collector(cfg)
    try:
        for e, (arrays, stats, state) in zip([1, 2, 3], got, strict=True):
            snaps, want, want_state = collect_episode(here, model, e)
            assert np.array_equal(arrays["maps"], np.array(snaps.maps))
            assert np.array_equal(arrays["actions"], np.array(snaps.actions))
            assert stats["samples"] == want["samples"] and state == want_state
    finally:
        here.close()


@pytest.mark.parametrize(
    "bad, match",
    [
        ("workers=-1", "workers=-1"),
        ("workers=1.5", "workers"),
        ("episodes_per_round=0", "episodes_per_round=0"),
    ],
)
def test_bad_worker_settings_are_named(bad, match):
    with pytest.raises(ValueError, match=match):
        load_config(SMOKE, [bad])


def test_ray_address_without_workers_is_refused():
    with pytest.raises(ValueError, match="ray_address"):
        load_config(SMOKE, ["ray_address=auto"])

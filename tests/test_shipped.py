"""The policies shipped inside the package load safely, are for their task, and act on the env."""

import json

import numpy as np
import pytest

import bulletform
from bulletform.evaluation.rollout import make_env
from bulletform.policy.checkpoint import SHIPPED, WEIGHTS_DIR


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policy_loads_and_acts(name):
    policy = bulletform.load_policy(name)
    assert policy.task == SHIPPED[name]
    summary = json.loads((WEIGHTS_DIR / f"{name}.train.json").read_text())
    members = summary.get("members", [summary])  # an ensemble has one summary per network
    assert len(members) == len(policy.models)
    for member in members:
        assert member["config"]["task"] == SHIPPED[name] and member["episodes_done"] >= 1
        # the environment it was trained in (e.g. the circle policy's beacon landmark)
        trained_body = member["config"].get("landmark_body", "robot")
        assert policy.env_kwargs.get("landmark_body", "robot") == trained_body
        # and the maps it was trained on (the line policy's compass mark)
        trained_frame = member["config"].get("map_frame", "body")
        assert policy.env_kwargs.get("map_frame", "body") == trained_frame
    env = make_env(policy.task, None, lidar={"azimuth_resolution_deg": 2.0}, **policy.env_kwargs)
    try:
        obs, _ = env.reset(seed=0)
        a = policy.act(obs)
        assert a.shape == (env.num_robots, 2) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
        np.testing.assert_allclose(policy.act(obs, decentralized=True), a, atol=1e-4)
    finally:
        env.close()


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policy_with_its_registered_env_acts_or_refuses_loudly(name):
    """``gym.make(ENV_IDS[task])`` + ``load_policy(task)``: the policy acts where the default env
    makes the maps it was trained on (triangulation), and refuses, naming the setting and the
    fix, where it does not (line: compass maps; circle: beacon landmarks); ``policy.make_env()``
    makes the env it was trained in, with overrides."""
    import gymnasium as gym

    policy = bulletform.load_policy(name)
    env = gym.make(bulletform.ENV_IDS[SHIPPED[name]])
    try:
        obs, _ = env.reset(seed=0)
        if policy.env_kwargs.get("map_frame", "body") == "body" and (
            policy.env_kwargs.get("landmark_body", "robot") == "robot"
        ):
            assert policy.act(obs).shape == (env.unwrapped.num_robots, 2)
        else:
            with pytest.raises(ValueError, match=r"policy\.make_env\(\)") as err:
                policy.act(obs)
            assert ("map_frame" in str(err.value)) == ("map_frame" in policy.env_kwargs)
    finally:
        env.close()
    env = policy.make_env(lidar={"azimuth_resolution_deg": 2.0})
    try:
        obs, _ = env.reset(seed=0)
        assert env.unwrapped.map_frame == policy.env_kwargs.get("map_frame", "body")
        assert env.unwrapped.landmark_body == policy.env_kwargs.get("landmark_body", "robot")
        assert obs["occupancy"].settings["task"] == SHIPPED[name]
        assert policy.act(obs).shape == (env.unwrapped.num_robots, 2)
    finally:
        env.close()


def test_a_policy_refuses_another_tasks_maps_and_unknown_names_list_the_shipped():
    policy = bulletform.load_policy("triangulation")
    env = make_env("line", None, lidar={"azimuth_resolution_deg": 2.0})
    try:
        obs, _ = env.reset(seed=0)
        with pytest.raises(ValueError, match="task='line'"):
            policy.act(obs)
        # maps that carry no settings (a copy, a recorded file) are not checked
        assert policy.act({k: np.array(v) for k, v in obs.items()}).shape == (7, 2)
    finally:
        env.close()
    with pytest.raises(FileNotFoundError, match="triangulation, triangulation-paper, line, circle"):
        bulletform.load_policy("hexagon")


def test_former_names_load_what_they_map_to_and_warn():
    from bulletform.policy.checkpoint import policy_fingerprint

    with pytest.warns(FutureWarning, match="'triangulation-scale' is a former name.*d9d0780"):
        scale = policy_fingerprint("triangulation-scale")
    assert scale == policy_fingerprint("triangulation")  # the default, named
    with pytest.warns(FutureWarning, match="'triangulation-robust'.*retired.*de1e47b"):
        assert bulletform.load_policy("triangulation-robust").task == "triangulation"


RECIPES = {  # shipped name -> the recipe of its last trainer run
    "triangulation": "train/triangulation.toml",
    "triangulation-paper": "train/quick-triangulation-mean.toml",
    "line": "train/quick-line-blind.toml",
    "circle": "train/quick-circle-beacon.toml",
}


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_network_was_trained_by_its_recipe_as_resolved(name):
    """The config recorded in ``<name>.train.json`` equals the committed recipe with its
    ``extends`` chain resolved (keys added to TrainConfig after the run count as their
    defaults, as ``--resume`` reads them; the machine's keys, torch threads and workers, may
    differ)."""
    from pathlib import Path

    from bulletform.learning.config import TrainConfig, load_config

    root = Path(__file__).resolve().parents[1]
    summary = json.loads((WEIGHTS_DIR / f"{name}.train.json").read_text())
    recorded = summary.get("config") or summary["members"][0]["config"]
    resolved = load_config(root / RECIPES[name]).to_dict()
    machine = {"threads", "workers", "ray_address"}
    recorded = {
        k: v for k, v in {**TrainConfig().to_dict(), **recorded}.items() if k not in machine
    }
    assert recorded == {k: v for k, v in resolved.items() if k not in machine}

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
    assert policy.task == name
    summary = json.loads((WEIGHTS_DIR / f"{name}.train.json").read_text())
    members = summary.get("members", [summary])  # an ensemble has one summary per network
    assert len(members) == len(policy.models)
    for member in members:
        assert member["config"]["task"] == name and member["episodes_done"] >= 1
        # the environment it was trained in (e.g. the circle policy's beacon landmark)
        trained_body = member["config"].get("landmark_body", "robot")
        assert policy.env_kwargs.get("landmark_body", "robot") == trained_body
        # and the maps it was trained on (the line policy's compass mark)
        trained_frame = member["config"].get("map_frame", "body")
        assert policy.env_kwargs.get("map_frame", "body") == trained_frame
    env = make_env(name, None, lidar={"azimuth_resolution_deg": 2.0}, **policy.env_kwargs)
    try:
        obs, _ = env.reset(seed=0)
        a = policy.act(obs)
        assert a.shape == (env.num_robots, 2) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
        np.testing.assert_allclose(policy.act(obs, decentralized=True), a, atol=1e-4)
    finally:
        env.close()

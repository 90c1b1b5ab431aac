"""A policy on recorded scans: rebuild each robot's map from a bag's point clouds with the env's
binning, take the Gabriel graph of the ``/tf`` poses, and act; the offline half of sim-to-real
(docs/recording.md, "The policy on recorded scans")."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bulletform.constants import MAX_WHEEL_SPEED_MPS
from bulletform.graph import graph_shift_operator
from bulletform.ros.read import POINTS_TOPIC, BagScans, read_bag
from bulletform.sim.lidar import Scan


@dataclass
class Replay:
    """What a policy would have sent at each of a bag's ``T`` steps, beside what was recorded."""

    times_s: np.ndarray  # (T,) s
    actions: np.ndarray  # (T, N, 2) the policy's normalised wheel speeds, clipped to [-1, 1]
    recorded: np.ndarray  # (T, N, 2) the bag's commands, normalised the same way; NaN if none
    policy: str

    def save(self, path: str | Path) -> None:
        np.savez_compressed(
            path,
            times_s=self.times_s,
            actions=self.actions,
            recorded=self.recorded,
            policy=self.policy,
        )

    def summary(self) -> list[str]:
        """Per robot: the median and largest |action − recorded| over the steps that have both."""
        diff = np.abs(self.actions - self.recorded).max(axis=-1)  # (T, N)
        lines = [f"{len(self.times_s)} steps, {self.actions.shape[1]} robots, policy {self.policy}"]
        for i in range(diff.shape[1]):
            d = diff[:, i][np.isfinite(diff[:, i])]
            lines.append(
                f"  robot {i}: no recorded command"
                if not len(d)
                else f"  robot {i}: |action - recorded| median {np.median(d):.2e}, max {d.max():.2e}"
                f" over {len(d)} steps"
            )
        return lines


def maps_of(points: list[np.ndarray]) -> np.ndarray:
    """``uint8 (N, 100, 100)``: each robot's map from its body-frame returns, binned as the env
    bins them (:meth:`bulletform.sim.lidar.Scan.maps`)."""
    owner = np.repeat(np.arange(len(points)), [len(p) for p in points])
    xyz = np.concatenate(points) if points else np.zeros((0, 3))
    return Scan(points=xyz, owner=owner, num_robots=len(points)).maps()


def replay(
    bag: str | Path,
    policy,
    points_topic: str = POINTS_TOPIC,
    max_wheel_speed: float = MAX_WHEEL_SPEED_MPS,
) -> Replay:
    """Run ``policy`` (a :class:`~bulletform.policy.runtime.Policy`, a shipped name or a path)
    on every step of ``bag`` (:func:`bulletform.ros.read.read_bag`). Recorded commands are
    divided by ``max_wheel_speed`` (m/s at action 1) to compare with the policy's actions."""
    from bulletform.envs.observation import OccupancyMaps
    from bulletform.policy.checkpoint import load_policy

    name = str(policy) if isinstance(policy, (str, Path)) else "a Policy object"
    pol = load_policy(policy, fast=True) if isinstance(policy, (str, Path)) else policy
    settings = pol.expected_maps()
    if settings["map_frame"] != "body":
        raise ValueError(
            f"replay rebuilds egocentric maps; this policy was trained on map_frame="
            f"{settings['map_frame']!r} maps"
        )
    scans: BagScans = read_bag(bag, points_topic)
    if hasattr(pol, "reset"):
        pol.reset()
    n = scans.positions.shape[1]
    actions = np.zeros((len(scans.times_s), n, 2), np.float32)
    for k in range(len(scans.times_s)):
        gso = graph_shift_operator(scans.positions[k])
        obs = {"occupancy": OccupancyMaps(maps_of(scans.points[k]), settings), "gso": gso}
        actions[k] = np.clip(pol.act(obs), -1.0, 1.0)  # what the env would send
    return Replay(scans.times_s, actions, scans.recorded_mps / max_wheel_speed, name)

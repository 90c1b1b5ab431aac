"""DAgger collection on Ray workers: each worker owns a :class:`~bulletform.learning.collect.Collector`
(its own pybullet world) and runs the episodes of a round with that round's weights.

The learner sends the weights once per round, hands episodes to idle workers and stores the
results by episode index, so the data set it builds is the same for any number of workers. A
worker that dies is replaced and its episode rerun (``MAX_RETRIES`` times) before anything is
written to the data set.
"""

from __future__ import annotations

import socket
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from bulletform.learning.collect import Collector, collect_episode
from bulletform.learning.config import TrainConfig
from bulletform.policy.model import FormationPolicy, PolicyConfig

MAX_RETRIES = 2  # reruns of one episode whose worker died, before the round fails


class CollectWorker:
    """What runs in one Ray actor (one CPU, one torch thread)."""

    def __init__(self, config: dict):
        torch.set_num_threads(1)
        self.cfg = TrainConfig(**config)
        self.collector = Collector(self.cfg)
        self.model = FormationPolicy(
            PolicyConfig(hops=self.cfg.gnn_hops, aggregation=self.cfg.gnn_aggregation)
        )

    def ready(self) -> bool:
        """Returns once the worker's world and network exist (Ray builds actors lazily)."""
        return True

    def run(self, episode: int, state_dict: dict) -> tuple[dict, dict, Mapping[str, Any]]:
        self.model.load_state_dict(state_dict)
        snaps, stats, rng_state = collect_episode(self.collector, self.model, episode)
        stats["last_obs"] = {"occupancy": stats["last_obs"]["occupancy"]}
        arrays = {
            "maps": np.array(snaps.maps, dtype=np.uint8),
            "gso": np.array(snaps.gso),
            "actions": np.array(snaps.actions, dtype=np.float32),
        }
        return arrays, stats, rng_state


def _ray():
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError(
            "workers > 0 collects on Ray workers and needs Ray: pip install 'bulletform[ray]'"
        ) from exc
    return ray


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """``RuntimeError`` unless ``host:port`` (or ``ray://host:port``) accepts a TCP connection:
    ``ray.init`` itself can wait for minutes on an address where no cluster answers."""
    if address == "auto" or ":" not in address:
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except (OSError, ValueError) as exc:
        raise RuntimeError(
            f"could not reach the Ray cluster at ray_address={address!r}: {exc}"
        ) from exc


class RayCollectors:
    """``workers`` Ray actors; ``address`` an existing cluster's (empty: a local Ray)."""

    def __init__(self, config: TrainConfig, workers: int, address: str = ""):
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1 here, got {workers!r}")
        ray = self.ray = _ray()
        self.started = not ray.is_initialized()
        if self.started:
            if address:
                _check_reachable(address)
            try:
                if address:
                    ray.init(address=address, log_to_driver=False)
                else:
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            except Exception as exc:  # noqa: BLE001  (Ray raises several kinds here)
                where = f"the Ray cluster at ray_address={address!r}" if address else "a local Ray"
                raise RuntimeError(f"could not start or reach {where}: {exc}") from exc
        self.config = config.to_dict()
        self.remote = ray.remote(num_cpus=1)(CollectWorker)
        self.actors = [self.remote.remote(self.config) for _ in range(workers)]
        try:  # wait for every worker's world: a broken install fails here, not mid-round
            ray.get([a.ready.remote() for a in self.actors])
        except Exception as exc:  # noqa: BLE001
            self.close()
            raise RuntimeError(f"a collection worker could not start: {exc}") from exc

    def run_round(self, episodes: list[int], model: FormationPolicy) -> list[tuple]:
        """Each episode of ``episodes`` with ``model``'s current weights: ``(arrays, stats,
        rng_state)`` per episode, in the order of ``episodes``."""
        ray = self.ray
        weights = ray.put({k: v.detach().clone() for k, v in model.state_dict().items()})
        todo = list(episodes)[::-1]
        results: dict[int, tuple] = {}
        tries = dict.fromkeys(episodes, 0)
        running: dict = {}  # object ref -> (actor index, episode)
        idle = list(range(len(self.actors)))
        while todo or running:
            while todo and idle:
                a, e = idle.pop(), todo.pop()
                running[self.actors[a].run.remote(e, weights)] = (a, e)
            ready, _ = ray.wait(list(running), num_returns=1)
            a, e = running.pop(ready[0])
            try:
                results[e] = ray.get(ready[0])
            except ray.exceptions.RayActorError as exc:
                tries[e] += 1
                if tries[e] > MAX_RETRIES:
                    raise RuntimeError(
                        f"episode {e}: its worker died {tries[e]} times; nothing of this round "
                        "was written (resume reruns it)"
                    ) from exc
                self.actors[a] = self.remote.remote(self.config)  # a fresh worker
                todo.append(e)
            idle.append(a)
        return [results[e] for e in episodes]

    def close(self) -> None:
        for actor in self.actors:
            self.ray.kill(actor)
        self.actors = []
        if self.started and self.ray.is_initialized():
            self.ray.shutdown()

"""DAgger collection outside the learner's process: on Ray workers, each owning a
:class:`~bulletform.learning.collect.Collector` (its own pybullet world) and running the episodes
of a round with that round's weights, or in one child process that collects the next round
while the learner updates (``collect_ahead``, :class:`ProcessCollector`).

The learner sends the weights once per round, hands episodes to idle workers and stores the
results by episode index, so the data set it builds is the same for any number of workers. A
worker that dies is replaced and its episode rerun (``MAX_RETRIES`` times) before anything is
written to the data set.
"""

from __future__ import annotations

import multiprocessing
import signal
import socket
import time
import traceback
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


def _serve(conn, config: dict) -> None:
    """The child process of :class:`ProcessCollector`: rounds ``(episodes, weights)`` in, each
    episode's ``(arrays, stats, rng_state)`` out (``stats["collect_s"]``: its wall time), until
    ``None`` or the parent's end of the pipe closes. Ctrl-C is the trainer's to handle."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    worker = CollectWorker(config)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        episodes, weights = message
        try:
            out = []
            for e in episodes:
                t0 = time.time()
                arrays, stats, state = worker.run(e, weights)
                stats["collect_s"] = time.time() - t0
                out.append((arrays, stats, state))
            conn.send(("ok", out))
        except Exception:  # noqa: BLE001  (sent to the trainer, which raises it)
            conn.send(("error", traceback.format_exc()))


class ProcessCollector:
    """One :class:`CollectWorker` in a child process (``multiprocessing``'s spawn, no Ray), so
    that a round's episodes are collected while the learner does its updates: :meth:`submit`
    a round with the weights to drive it, later :meth:`result` waits for it."""

    def __init__(self, config: TrainConfig):
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_serve, args=(child, config.to_dict()), daemon=True, name="bulletform-collect"
        )
        self.proc.start()
        child.close()
        self.pending: list[int] | None = None  # the episodes being collected

    def submit(self, episodes: list[int], weights: Mapping[str, torch.Tensor]) -> None:
        """Start collecting ``episodes`` with ``weights`` (a state dict, copied)."""
        if self.pending is not None:
            raise RuntimeError(f"episodes {self.pending} are still being collected")
        try:
            self.conn.send((list(episodes), {k: v.detach().clone() for k, v in weights.items()}))
        except OSError as exc:  # a broken pipe: the child is gone
            raise self._died(list(episodes)) from exc
        self.pending = list(episodes)

    def result(self) -> list[tuple]:
        """The submitted round's ``(arrays, stats, rng_state)`` per episode, in order."""
        if self.pending is None:
            raise RuntimeError("no round was submitted")
        episodes, self.pending = self.pending, None
        try:
            status, payload = self.conn.recv()
        except (EOFError, OSError) as exc:
            raise self._died(episodes) from exc
        if status != "ok":
            raise RuntimeError(f"episodes {episodes}: collection failed in its process:\n{payload}")
        return payload

    def _died(self, episodes: list[int]) -> RuntimeError:
        self.proc.join(timeout=1)
        return RuntimeError(
            f"episodes {episodes}: the collection process died (exit code {self.proc.exitcode});"
            " nothing of this round was written (resume reruns it)"
        )

    def close(self) -> None:
        """Stop the child (one still collecting is terminated: its round is dropped)."""
        if self.proc.is_alive():
            try:
                self.conn.send(None)
            except OSError:
                pass
            self.proc.join(timeout=0 if self.pending is not None else 5)
            if self.proc.is_alive():
                self.proc.terminate()
                self.proc.join()
        self.conn.close()
        self.pending = None

"""DAgger's data collection (paper Algorithm 1, lines 6-14): one episode of the β-mixed policy.

:class:`Collector` owns a pybullet world and runs episodes with given weights, handing each
snapshot ``(o(t), S(t), u*(t))`` to a sink. The trainer runs one in its own process
(``workers = 0``) or one per Ray worker (:mod:`bulletform.learning.workers`); everything random
in episode ``e`` comes from ``(seed, e)``, so an episode's data do not depend on where it ran.
"""

from __future__ import annotations

import warnings
from collections import deque
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from bulletform.envs.factory import make_env
from bulletform.lattice import lattice_patch
from bulletform.learning.config import TrainConfig
from bulletform.occupancy import blind_robots, landmarks_in_view
from bulletform.policy.fast import FastPolicy
from bulletform.policy.model import FormationPolicy, gso_to_edge_index
from bulletform.policy.runtime import Policy
from bulletform.tasks import task_class

if TYPE_CHECKING:
    from bulletform.envs.base import FormationEnvBase

HIDDEN_START_TRIES = 1000  # random starts drawn at most for one hidden-landmark or blind start
START_PREVIEW_MARGIN_M = 0.02  # m: far above how far a robot moves settling on its wheels (< 1 mm)


def episode_seed(seed: int, episode: int) -> int:
    """The env seed (and torch seed) of DAgger episode ``episode`` of a run seeded ``seed``."""
    return (seed * 1_000_003 + episode) % (2**31)


def env_kwargs_of(config: TrainConfig) -> dict:
    """The env keywords a run trains with (and its policy file records); the teacher is that
    of the run's last stage."""
    config = config.at(config.episodes)
    kwargs = {"landmark_body": config.landmark_body}
    if config.map_frame != "body":  # written only when set, so earlier policies' kwargs agree
        kwargs["map_frame"] = config.map_frame
    if config.expert != "paper":  # likewise; the collector passes "paper" itself
        kwargs["expert"] = config.expert
    return kwargs


SHARE_LEVELS = (0.01, 0.02, 0.05)  # E_g/d* levels whose snapshot counts an episode reports


def snapshot_shares(errors: list[float]) -> dict[str, int]:
    """How many of an episode's snapshots were taken below each E_g/d* level of ``SHARE_LEVELS``
    (keys "1%", "2%", "5%")."""
    e = np.asarray(errors, dtype=float)
    return {f"{round(100 * lv)}%": int((e < lv).sum()) for lv in SHARE_LEVELS}


Sink = Callable[[np.ndarray, np.ndarray, np.ndarray], None]
EARLY_STOP_WINDOW_S = 20.0  # an episode stops once E_g/d*'s mean over this trailing window is low


class TrailingMean:
    """The mean of the values added in the last ``window_s`` seconds (``add`` returns it)."""

    def __init__(self, window_s: float):
        self.window_s = window_s
        self._items: deque[tuple[float, float]] = deque()
        self._sum = 0.0

    def add(self, t: float, value: float) -> float:
        self._items.append((t, value))
        self._sum += value
        while self._items[0][0] < t - self.window_s - 1e-9:
            self._sum -= self._items.popleft()[1]
        return self.mean

    @property
    def mean(self) -> float:
        return self._sum / len(self._items)


class Collector:
    """The training env of ``config`` and the episodes run in it; with ``team_sizes``, one env
    (pybullet world) per team size, made when an episode first needs it."""

    def __init__(self, config: TrainConfig):
        self.cfg = config
        self.env_kwargs = env_kwargs_of(config)
        self._envs: dict[tuple[int | None, str], FormationEnvBase] = {}
        self.env = self.env_of(config.num_robots)  # the run's primary size (evaluation)
        self.n = self.env.num_robots
        self.mobile = ~self.env.landmark_mask

    def env_of(self, num_robots: int, expert: str | None = None):
        """The training env with ``num_robots`` robots (triangulation; line and circle: their
        one) and the teacher ``expert`` (default: the run's first)."""
        cfg = self.cfg
        task = task_class(cfg.task)
        size = num_robots if task.team_size is None else None
        expert = expert or cfg.expert
        if (size, expert) not in self._envs:
            teacher = {"expert": expert} if len(task.teachers) > 1 else {}
            self._envs[size, expert] = make_env(
                cfg.task,
                size,
                lidar={"noise_std_m": cfg.lidar_noise_std_m},
                **{**self.env_kwargs, **teacher},
            )
        return self._envs[size, expert]

    def _landmark_hidden(self, positions, headings, margin: float = 0.0) -> bool:
        """Some landmark lies in no mobile robot's map square (its expert label is unobservable);
        with ``margin`` (m): in none ``margin`` inside it (true whenever it is without margin)."""
        landmarks = ~self.mobile  # line and circle: their one team; triangulation: none
        if not landmarks.any():
            return False
        return not all(landmarks_in_view(positions, headings, landmarks, margin))

    def _some_robot_blind(self, positions, headings, margin: float = 0.0) -> bool:
        """Some mobile robot's map square holds no other robot (its map shows nothing); with
        ``margin`` (m): none ``margin`` inside it (true whenever it is without margin)."""
        landmarks = np.zeros(len(positions), bool) if not (~self.mobile).any() else ~self.mobile
        return len(blind_robots(positions, headings, landmarks, margin)) > 0

    def start(self, episode: int) -> tuple[dict, dict]:
        """Reset the environment for ``episode``: the random start of its seed, or, for a share
        ``hidden_start_share`` (``blind_start_share``) of the episodes (one coin of its own per
        episode, so resume sees the same starts), the first start in a fixed sequence of seeds
        derived from the episode's that hides some landmark from every mobile robot's map (that
        leaves some mobile robot's map without any other robot). A share ``lattice_start_share``
        (a coin of its own) starts on an exact triangular lattice patch instead. The teacher's
        lowered gain is the stage's ``teacher_low_gain``. Where none of ``HIDDEN_START_TRIES``
        draws is such a start, the episode's own start is taken, with a ``RuntimeWarning``."""
        cfg = self.cfg.at(episode)  # the settings of the episode's stage
        seed = episode_seed(cfg.seed, episode)
        env = self.env_of(cfg.episode_num_robots(episode), cfg.expert)
        if hasattr(env.expert, "gain"):  # the labels' K_c once nearly formed (not the line's)
            env.expert.gain.low = cfg.teacher_low_gain
        faults = {"impairments": cfg.episode_impairments(episode)} if cfg.impairments else {}
        if np.random.default_rng([cfg.seed, episode, 2]).random() < cfg.lattice_start_share:
            lattice = lattice_patch(env.num_robots, env.d_star)
            return env.reset(seed=seed, options={**faults, "positions": lattice})
        options = faults or None
        obs, info = env.reset(seed=seed, options=options)
        coin = np.random.default_rng([cfg.seed, episode, 1]).random()
        if coin < cfg.hidden_start_share:
            wanted, what = self._landmark_hidden, "a hidden landmark"
        elif coin < cfg.hidden_start_share + cfg.blind_start_share:
            wanted, what = self._some_robot_blind, "a blind robot"
        else:
            return obs, info
        for k in range(HIDDEN_START_TRIES):
            if k:
                draw = (seed + k * 7_919_111) % (2**31)
                # the drawn poses move by under a millimetre as the robots settle: a start that
                # has no chance with a margin is skipped before its world is built and sensed
                positions, headings = env.start_of(draw)
                if not wanted(positions, headings, START_PREVIEW_MARGIN_M):
                    continue
                obs, info = env.reset(seed=draw, options=options)
            if wanted(info["positions"], info["headings"]):
                return obs, info
        # a team that never draws one (20 robots packed into the start square leave nobody's
        # map empty) trains on its own start rather than stopping the run
        warnings.warn(
            f"episode {episode}: no start with {what} in {HIDDEN_START_TRIES} draws for "
            f"{env.num_robots} robots; the episode's own start is used",
            RuntimeWarning,
            stacklevel=2,
        )
        return env.reset(seed=seed, options=options)

    def _learner_actions(self, model, obs, fast, info: dict | None = None) -> np.ndarray:
        """The learner's actions: ``fast`` (a :class:`FastPolicy` of the current weights, equal
        to eval-mode eager within 1e-4, or under impaired messages a fast
        :class:`~bulletform.policy.runtime.Policy` acting on those it holds) if given, else
        the eager model (bf16 runs)."""
        if "message_age" in obs:  # a runtime Policy: each robot acts on the messages it holds
            return fast.act(obs)
        if fast is not None:
            return fast.act(obs["occupancy"], obs["gso"])
        model.eval()
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.cfg.bf16):
            out = model(model.maps_tensor(obs["occupancy"]), gso_to_edge_index(obs["gso"]))
        return out.float().numpy()

    def run(
        self, episode: int, rng: np.random.Generator, model: FormationPolicy, sink: Sink
    ) -> dict:
        """Episode ``episode`` with the learner ``model`` (its weights are not changed), the
        β coin flips drawn from ``rng``; each kept snapshot goes to ``sink(maps, gso, expert)``.
        Returns the episode's statistics (``last_obs``: the final observation)."""
        cfg = self.cfg.at(episode)  # the settings of the episode's stage
        beta = cfg.beta(episode)
        env = self.env_of(cfg.episode_num_robots(episode), cfg.expert)
        n = env.num_robots
        mobile = ~env.landmark_mask
        obs, info = self.start(episode)
        steps = int(round(cfg.max_episode_s / env.dt))
        stride = max(1, int(round(cfg.sample_every_s / env.dt)))
        window = TrailingMean(EARLY_STOP_WINDOW_S)
        samples = 0
        sample_errors = []  # E_g/d* of each kept snapshot (the data set's share near convergence)
        learner_share = []
        skipped = 0
        t = 0.0
        # the weights are fixed for the episode
        fast: FastPolicy | Policy | None = None if cfg.bf16 else FastPolicy(model)
        if "message_age" in obs:  # impaired links: the policy keeps features for old messages
            held = Policy(model, fast=True)
            held.reset(env.impairments.message_max_age_steps)
            fast = held
        for k in range(steps):
            expert = info["expert_action"]
            if k % stride == 0:
                if cfg.skip_unobservable and self._landmark_hidden(
                    info["positions"], info["headings"]
                ):
                    skipped += 1
                else:
                    sink(obs["occupancy"], obs["gso"], expert)
                    samples += 1
                    sample_errors.append(info["formation_error"])
            follow_expert = rng.random(n) < beta
            # a policy on impaired links runs every step: its kept features must not skip one
            if not follow_expert.all() or isinstance(fast, Policy):
                action = np.where(
                    follow_expert[:, None], expert, self._learner_actions(model, obs, fast, info)
                )
            else:
                action = expert
            learner_share.append(1.0 - follow_expert[mobile].mean())
            obs, _, _, _, info = env.step(action)
            t = info["time"]
            if window.add(t, info["formation_error"]) < cfg.early_stop_error:
                break
        return {
            "beta": beta,
            "num_robots": n,
            "impairments": env.impairments.changed(),
            "length_s": t,
            "formation_error": window.mean,
            "samples": samples,
            "samples_below": snapshot_shares(sample_errors),
            "skipped": skipped,
            "learner_share": float(np.mean(learner_share)),
            "last_obs": obs,
        }

    def close(self) -> None:
        for env in self._envs.values():
            env.close()


class Snapshots:
    """A sink that keeps an episode's snapshots in memory, for a worker to send back."""

    def __init__(self):
        self.maps, self.gso, self.actions = [], [], []

    def __call__(self, maps: np.ndarray, gso: np.ndarray, actions: np.ndarray) -> None:
        self.maps.append(np.asarray(maps, dtype=np.uint8).copy())
        self.gso.append(np.asarray(gso).copy())
        self.actions.append(np.asarray(actions, dtype=np.float32).copy())

    def __len__(self) -> int:
        return len(self.maps)


def collect_episode(
    collector: Collector, model: FormationPolicy, episode: int
) -> tuple[Snapshots, dict, Mapping[str, Any]]:
    """Episode ``episode`` into memory: its snapshots, its statistics and the state of its
    generator ``default_rng([seed, episode])`` after the β coin flips (the episode's updates
    draw their mini-batches from it next)."""
    cfg = collector.cfg
    rng = np.random.default_rng([cfg.seed, episode])
    torch.manual_seed(episode_seed(cfg.seed, episode))
    sink = Snapshots()
    stats = collector.run(episode, rng, model, sink)
    return sink, stats, rng.bit_generator.state

"""The parts of an episode that the env base coordinates besides the world: the sensor's settings,
the team (who is present: removals and joins), the motors (wheel faults and stops), the maps' path
from scan to observation (false returns, frame, latency) and the message links (their ages go into
the observation). :func:`episode_layers` builds them from the episode's
:class:`~bulletform.impairments.Impairments`; a part whose impairments are off is the identity, so
the env base holds no impairment branch."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from gymnasium import spaces

from bulletform.graph import gabriel_edges
from bulletform.impairments import (
    Channel,
    Impairments,
    ImpairmentState,
    join_position,
    present,
    stopped,
)
from bulletform.occupancy import MAP_SIZE, add_compass, to_world_frame
from bulletform.sim.lidar import Lidar, LidarConfig

PARK_M = np.array([1.0e4, 1.0e4])  # where a robot out of the team waits, far beyond any LIDAR


def sensor_config(config: LidarConfig, imp: Impairments) -> LidarConfig:
    """The LIDAR configuration with the sensing faults of ``imp`` (range noise σ, dropout, dead
    rings); ``ValueError`` when dead rings are given twice."""
    if imp.lidar_noise_std_m is not None:
        config = replace(config, noise_std_m=imp.lidar_noise_std_m)
    if imp.ray_dropout is not None:
        config = replace(config, dropout=imp.ray_dropout)
    if imp.dead_rings:
        if config.dead_rings:
            raise ValueError("dead_rings given both in lidar and in impairments")
        config = replace(config, dead_rings=imp.dead_rings)
    return config


def observation_space(num_robots: int, imp: Impairments, points_width: int = 0) -> spaces.Dict:
    """``occupancy`` and ``gso``; with impaired communication also ``message_age`` (``int64 (N,
    N)``, -1 = none held, else 0..``message_max_age_steps``); with ``points_width`` R > 0 also
    ``points`` (``float32 (N, R, 4)``, each robot's returns: x, y, z in m, ring) and
    ``point_count`` (``int32 (N,)``)."""
    n = num_robots
    entries: dict[str, spaces.Space] = {
        "occupancy": spaces.Box(0, 1, (n, MAP_SIZE, MAP_SIZE), np.uint8),
        "gso": spaces.Box(0.0, 1.0, (n, n), np.float32),
    }
    if points_width:
        entries["points"] = spaces.Box(-np.inf, np.inf, (n, points_width, 4), np.float32)
        entries["point_count"] = spaces.Box(0, points_width, (n,), np.int32)
    if imp.communication:
        entries["message_age"] = spaces.Box(-1, imp.message_max_age_steps, (n, n), np.int64)
    return spaces.Dict(entries)


class Team:
    """Who is in the team at each step (``impairments.removals`` and ``joins``): robots out of it
    wait parked far away; a joining robot appears d* beyond the team (drawn from ``rng``)."""

    def __init__(self, imp: Impairments, num_robots: int, d_star: float, rng):
        self.imp, self.num_robots, self.d_star, self.rng = imp, num_robots, d_star, rng
        self.events = bool(imp.removals or imp.joins)
        self.present = present(imp, num_robots, 0.0)
        self.all_present = bool(self.present.all())

    def start(self, world) -> None:
        """Park the robots that join later."""
        for k in np.flatnonzero(~self.present):
            world.place(int(k), *PARK_M + np.array([3.0 * k, 0.0]), 0.0)

    def update(self, world, time_s: float) -> None:
        """Removals and joins due by ``time_s``: out of the world, or into the team."""
        if not self.events:
            return
        now = present(self.imp, self.num_robots, time_s)
        for k in np.flatnonzero(self.present & ~now):
            world.place(int(k), *PARK_M + np.array([3.0 * k, 0.0]), 0.0)
        for k in np.flatnonzero(~self.present & now):
            pos, _ = world.poses()
            xy, heading = join_position(pos, self.present, self.d_star, self.rng)
            world.place(int(k), float(xy[0]), float(xy[1]), heading)
            self.present[k] = True
        self.present = now
        self.all_present = bool(now.all())

    def labels(self, task, expert, pos, head, landmark_mask):
        """The team's Gabriel ``edges (E, 2)``, E_g/d* and expert action ``(N, 2)``, over the
        robots present (an absent robot's rows are zero)."""
        if self.all_present:
            edges = gabriel_edges(pos)
            error = task.formation_error(pos, gabriel=edges)
            return edges, error, expert(pos, head, landmark_mask, error, gabriel=edges)
        idx = np.flatnonzero(self.present)
        local = gabriel_edges(pos[idx])
        error = task.formation_error(pos[idx], gabriel=local)
        action = np.zeros((self.num_robots, 2), np.float32)
        action[idx] = expert(pos[idx], head[idx], landmark_mask[idx], error, gabriel=local)
        return idx[local], error, action

    def info(self, time_s: float) -> dict:
        """``stopped`` (with stops) and ``present`` (with removals or joins) for ``info``."""
        out = {}
        if self.imp.stops:
            out["stopped"] = stopped(self.imp, self.num_robots, time_s)
        if self.events:
            out["present"] = self.present.copy()
        return out


@dataclass
class Layers:
    """One episode's parts (see the module docstring)."""

    team: Team
    faults: ImpairmentState | None  # wheel biases, noise stream, map delay line
    channel: Channel | None  # message links when communication is impaired
    map_stages: tuple  # functions (maps, headings) -> maps, in order

    def wheels(self, wheel_mps: np.ndarray, time_s: float) -> np.ndarray:
        """The wheel speeds (m/s) the motors realise for commands ``wheel_mps``: bias, noise and
        stops, robots out of the team at 0; the commands themselves without faults."""
        if self.faults is None:
            return wheel_mps
        out = self.faults.wheels(wheel_mps, time_s)
        out[~self.team.present] = 0.0
        return out

    def maps(self, maps: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """A scan's maps as the robots receive them."""
        for stage in self.map_stages:
            maps = stage(maps, headings)
        return maps

    def observe(self, step: int, edges: np.ndarray) -> dict:
        """The observation's entries beyond the maps and the GSO: ``message_age`` when links are
        impaired (:meth:`Channel.step`)."""
        return {} if self.channel is None else {"message_age": self.channel.step(step, edges)}


def episode_layers(
    imp: Impairments,
    seed_seq,
    num_robots: int,
    d_star: float,
    lidar: Lidar,
    map_frame: str,
) -> Layers:
    """This episode's parts. Faults and links draw from streams spawned from ``seed_seq`` (only
    when ``imp`` is active), so the env's other draws stay as without impairments."""
    faults = channel = None
    if imp.active:
        faults_seq, links_seq = seed_seq.spawn(2)
        faults = ImpairmentState(imp, np.random.default_rng(faults_seq), num_robots)
        if imp.communication:
            channel = Channel(imp, np.random.default_rng(links_seq), num_robots)
    team = Team(imp, num_robots, d_star, None if faults is None else faults.rng)
    stages = []
    if faults is not None and imp.spurious_rate > 0:
        stages.append(
            lambda maps, _h: maps | lidar.false_returns(faults.rng, num_robots, imp.spurious_rate)
        )
    if map_frame == "world":
        stages.append(lambda maps, h: to_world_frame(maps, h))
    elif map_frame == "compass":
        stages.append(lambda maps, h: add_compass(maps, h))
    if faults is not None and imp.map_latency_steps:  # turned by the heading it was taken at
        stages.append(lambda maps, _h: faults.delayed(maps))
    return Layers(team, faults, channel, tuple(stages))

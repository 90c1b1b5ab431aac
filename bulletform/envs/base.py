"""Base environment: pybullet world, LIDAR observation, Gabriel-graph GSO, expert labels, info.

Subclasses pick the :class:`~bulletform.tasks.Task` (target edges, landmarks, expert).
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from bulletform.constants import (
    DT_S,
    FOOTPRINT_RADIUS_M,
    MAX_WHEEL_SPEED_MPS,
    MIN_START_SEPARATION_M,
    START_DENSITY_ROBOTS,
    START_RADIUS_M,
)
from bulletform.graph import gabriel_edges
from bulletform.impairments import (
    Channel,
    Impairments,
    ImpairmentState,
    join_position,
    present,
    spurious_maps,
    stopped,
)
from bulletform.occupancy import MAP_FRAMES, MAP_SIZE, add_compass, to_world_frame
from bulletform.sim.lidar import Lidar, LidarConfig
from bulletform.sim.world import PHYSICS_HZ, SOLVER_ITERATIONS, World
from bulletform.tasks import Task


def start_radius_for(num_robots: int, radius: float = START_RADIUS_M) -> float:
    """Radius (m) of the random-start disc: ``radius`` (the paper's 5 m) up to
    ``START_DENSITY_ROBOTS`` (20) robots, above that ``radius * sqrt(N / 20)``, which keeps the
    density of 20 robots in 5 m."""
    return radius * float(np.sqrt(max(num_robots, START_DENSITY_ROBOTS) / START_DENSITY_ROBOTS))


def max_packable(radius: float, min_sep: float) -> int:
    """An upper bound on how many points at least ``min_sep`` m apart fit in a disc of ``radius`` m:
    their disjoint discs of radius ``min_sep / 2`` lie in the disc of radius ``radius + min_sep / 2``."""
    return int(((2 * radius + min_sep) / min_sep) ** 2)


def sample_start(
    rng: np.random.Generator,
    num: int,
    radius: float,
    min_sep: float,
    fixed: np.ndarray | None = None,
    max_tries: int = 100_000,
) -> np.ndarray:
    """``num`` positions uniform in a disc of ``radius`` m, pairwise (and from ``fixed``) at least ``min_sep`` m apart.

    Rejection sampling, one candidate ``(r, angle)`` draw at a time; a team beyond the packing
    bound (:func:`max_packable`), or one not placed within ``max_tries`` candidates, raises
    ``ValueError`` naming N, the radius and the spacing.
    """
    fixed = np.zeros((0, 2)) if fixed is None else np.asarray(fixed, dtype=float).reshape(-1, 2)
    total = num + len(fixed)

    def cannot(why: str) -> ValueError:
        return ValueError(
            f"cannot place N = {total} robots ({num} random) {min_sep} m apart in a disc of "
            f"radius {radius} m: {why}; increase start_radius"
        )

    if total > max_packable(radius, min_sep):
        raise cannot(f"at most {max_packable(radius, min_sep)} fit")
    placed = np.empty((total, 2))
    placed[: len(fixed)] = fixed
    count = len(fixed)
    min_sep2 = min_sep * min_sep
    tries = 0
    while count < total:
        tries += 1
        if tries > max_tries:
            raise cannot(f"no placement found in {max_tries} tries")
        r = radius * np.sqrt(rng.random())
        a = 2 * np.pi * rng.random()
        q = np.array([r * np.cos(a), r * np.sin(a)])
        d2 = np.sum((placed[:count] - q) ** 2, axis=1)
        if count == 0 or d2.min() >= min_sep2:
            placed[count] = q
            count += 1
    return placed[len(fixed) :].copy()


class EdgeList:
    """``info["edges"]``: the Gabriel edges ``(E, 2)`` int (each once, ``i < j``) as an object
    that reads like that array (indexing, ``len``, iteration, ``np.asarray``, ``.shape``,
    ``.astype`` ...; ``==`` compares the whole list) but is not an ``np.ndarray``: Gymnasium's vector envs stack every ndarray
    entry of ``info`` into one array, which fails when E differs between envs, and keep any other
    object as it is (an object array of these). ``.array`` is the plain array."""

    __slots__ = ("array",)

    def __init__(self, edges: np.ndarray):
        self.array = np.asarray(edges)

    def __array__(self, dtype=None, copy=None):
        a = self.array if dtype is None else self.array.astype(dtype)
        return a.copy() if copy else a

    def __getitem__(self, key):
        return self.array[key]

    def __len__(self) -> int:
        return len(self.array)

    def __iter__(self):
        return iter(self.array)

    def __eq__(self, other) -> bool:  # one bool (the same edges), as Gymnasium's checker expects
        return bool(np.array_equal(self.array, np.asarray(other)))

    __hash__ = None

    def __getattr__(self, name):  # shape, dtype, astype, tolist, T, copy ...
        if name == "array":
            raise AttributeError(name)
        return getattr(self.array, name)

    def __getstate__(self):
        return self.array

    def __setstate__(self, state):
        self.array = state

    def __repr__(self) -> str:
        return f"EdgeList({self.array.tolist()})"


class OccupancyMaps(np.ndarray):
    """``obs["occupancy"]``: the ``uint8 (N, 100, 100)`` maps, carrying ``settings``: the env
    keywords that shaped them (``task``, ``map_frame``, ``landmark_body``), so that a policy
    trained on other maps refuses them (:meth:`~bulletform.policy.checkpoint.Policy.act`)
    instead of acting on them silently. Slices and views keep ``settings``; copies made by
    ``np.array`` or ``np.asarray(..., dtype)`` and stacks (a vector env's batch) are plain
    arrays without them."""

    def __new__(cls, maps: np.ndarray, settings: dict):
        obj = np.asarray(maps).view(cls)
        obj.settings = settings
        return obj

    def __array_finalize__(self, obj):
        self.settings = getattr(obj, "settings", None)

    def __reduce__(self):  # pickled (an async vector env's pipe) as the plain array
        return np.asarray(self).__reduce__()


PARK_M = np.array([1.0e4, 1.0e4])  # where a robot out of the team waits, far beyond any LIDAR


class FormationEnvBase(gym.Env):
    """Common machinery; see :class:`~bulletform.envs.formation.FormationEnv` for the user's manual."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: Task,
        *,
        dt: float = DT_S,
        max_wheel_speed: float = MAX_WHEEL_SPEED_MPS,
        lidar: LidarConfig | dict | None = None,
        render_mode: str | None = None,
        observe: bool = True,
        start_radius: float | None = None,
        physics_hz: float = PHYSICS_HZ,
        render_size: int = 480,
        landmark_body: str = "robot",
        solver_iterations: int = SOLVER_ITERATIONS,
        map_frame: str = "body",
        impairments: Impairments | dict | None = None,
    ):
        if map_frame not in MAP_FRAMES:
            raise ValueError(f"map_frame must be one of {MAP_FRAMES}, got {map_frame!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if start_radius is None:
            start_radius = start_radius_for(task.num_mobile)
        if not (dt > 0 and max_wheel_speed > 0 and start_radius > 0):
            raise ValueError("dt, max_wheel_speed and start_radius must be positive")
        self.task = task
        self.num_robots = n = task.num_robots
        self.d_star = task.d_star
        self.dt = dt  # seconds between control steps
        self.max_wheel_speed = max_wheel_speed  # m/s at action 1.0
        self.observe = observe  # False: skip the LIDAR (maps are all zero), e.g. for expert runs
        self.start_radius = float(start_radius)  # m, radius of the random-start disc
        self.render_mode = render_mode
        self.render_size = render_size  # pixels of the square rgb_array image
        self._lidar_config = LidarConfig.from_any(lidar)  # before impairments change it
        self.lidar = None
        self._default_impairments = self._set_impairments(impairments, task.num_robots)
        self._present = np.ones(task.num_robots, bool)  # robots in the team now
        self._faults: ImpairmentState | None = None  # this episode's, when impairments are on
        self._channel: Channel | None = None  # this episode's message links, when impaired
        self.landmark_mask = task.landmark_mask
        self.expert = task.make_expert(max_wheel_speed)
        self.landmark_body = landmark_body  # "robot" (paper) or "beacon" (LIDAR-distinct drum)
        # "body" (paper: egocentric maps), "world" (axes turned by a compass) or "compass"
        # (egocentric, with a mark on the map's border towards world +x)
        self.map_frame = map_frame
        self.world = World(dt, physics_hz, landmark_body, solver_iterations)
        self.observation_space = spaces.Dict(
            {
                "occupancy": spaces.Box(0, 1, (n, MAP_SIZE, MAP_SIZE), np.uint8),
                "gso": spaces.Box(0.0, 1.0, (n, n), np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (n, 2), np.float32)
        self._zero_maps = np.zeros((n, MAP_SIZE, MAP_SIZE), dtype=np.uint8)
        # what shaped the maps, carried by every observation (OccupancyMaps)
        self._map_settings = {
            "task": task.name,
            "map_frame": map_frame,
            "landmark_body": landmark_body,
        }
        self._steps = 0
        self._state = None

    # ---- validation ---------------------------------------------------------------------
    def _check_start(self, options: dict) -> tuple[np.ndarray | None, np.ndarray | None]:
        unknown = set(options) - {"positions", "headings"}
        if unknown:
            raise ValueError(f"unknown reset option(s): {sorted(unknown)}")
        n = self.num_robots
        pos = head = None
        if "positions" in options:
            pos = np.asarray(options["positions"], dtype=float)
            if pos.shape != (n, 2):
                raise ValueError(f"options['positions'] must have shape ({n}, 2), got {pos.shape}")
            if not np.all(np.isfinite(pos)):
                raise ValueError("options['positions'] contains NaN or inf")
            d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
            np.fill_diagonal(d, np.inf)
            if np.min(d) < 2 * FOOTPRINT_RADIUS_M:
                i, j = np.unravel_index(np.argmin(d), d.shape)
                raise ValueError(
                    f"options['positions']: robots {i} and {j} overlap "
                    f"({d[i, j]:.3f} m apart, need >= {2 * FOOTPRINT_RADIUS_M:.3f} m)"
                )
        if "headings" in options:
            head = np.asarray(options["headings"], dtype=float)
            if head.shape != (n,):
                raise ValueError(f"options['headings'] must have shape ({n},), got {head.shape}")
            if not np.all(np.isfinite(head)):
                raise ValueError("options['headings'] contains NaN or inf")
        return pos, head

    def _check_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float32)
        if a.shape != (self.num_robots, 2):
            raise ValueError(f"action must have shape ({self.num_robots}, 2), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action contains NaN or inf")
        a = np.clip(a, -1.0, 1.0)
        a[self.landmark_mask] = 0.0
        return a

    def _set_impairments(self, impairments, num_robots: int) -> Impairments:
        """Check ``impairments``, make them the current ones and give the LIDAR their σ, dropout
        and dead rings (a new :class:`Lidar` only when its configuration changes)."""
        imp = Impairments.from_any(impairments, num_robots)
        if (imp.removals or imp.joins) and self.task.name != "triangulation":
            raise ValueError("impairments.removals/joins: the triangulation task only")
        config = self._lidar_config
        if imp.lidar_noise_std_m is not None:
            config = replace(config, noise_std_m=imp.lidar_noise_std_m)
        if imp.ray_dropout is not None:
            config = replace(config, dropout=imp.ray_dropout)
        if imp.dead_rings:
            if config.dead_rings:
                raise ValueError("dead_rings given both in lidar and in impairments")
            config = replace(config, dead_rings=imp.dead_rings)
        if self.lidar is None or self.lidar.config != config:
            self.lidar = Lidar(config)
        self.impairments = imp
        return imp

    # ---- gym API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        # this episode's impairments: the option's, else the constructor's
        self._set_impairments(
            options.pop("impairments", self._default_impairments), self.num_robots
        )
        pos, head = self._check_start(options)
        if pos is None:
            mobile = sample_start(
                self.np_random,
                self.task.num_mobile,
                self.start_radius,
                MIN_START_SEPARATION_M,
                fixed=self.task.landmarks,
            )
            pos = np.concatenate([mobile, self.task.landmarks])
        if head is None:
            head = self.np_random.uniform(0.0, 2 * np.pi, self.num_robots)
        if self.world.client is None:
            raise RuntimeError("environment is closed")
        self.world.build(pos, head, self.landmark_mask)
        self.expert.reset()
        self._steps = 0
        self._faults = self._channel = None
        if self.impairments.active:  # streams of their own: the env's other draws stay as without
            faults, links = self.np_random.bit_generator.seed_seq.spawn(2)
            imp, n = self.impairments, self.num_robots
            self._faults = ImpairmentState(imp, np.random.default_rng(faults), n)
            self._channel = (
                Channel(imp, np.random.default_rng(links), n) if imp.communication else None
            )
        self._present = present(self.impairments, self.num_robots, 0.0)
        for k in np.flatnonzero(~self._present):  # joins later: parked far away until then
            self.world.place(int(k), *PARK_M + np.array([3.0 * k, 0.0]), 0.0)
        return self._observe()

    def _robot_events(self) -> None:
        """Removals and joins due by now (``impairments``): out of the world, or into the team."""
        now = present(self.impairments, self.num_robots, self._steps * self.dt)
        for k in np.flatnonzero(self._present & ~now):
            self.world.place(int(k), *PARK_M + np.array([3.0 * k, 0.0]), 0.0)
        for k in np.flatnonzero(~self._present & now):
            pos, _ = self.world.poses()
            xy, heading = join_position(pos, self._present, self.d_star, self._faults.rng)
            self.world.place(int(k), float(xy[0]), float(xy[1]), heading)
            self._present[k] = True
        self._present = now

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = self._check_action(action)
        if self._faults is not None and (self.impairments.removals or self.impairments.joins):
            self._robot_events()
        wheels = a * self.max_wheel_speed
        if self._faults is not None:
            wheels = self._faults.wheels(wheels, self._steps * self.dt)
            wheels[~self._present] = 0.0
        self.world.set_wheel_speeds(wheels)
        if self.observe:  # started by the last observation unless the generator moved since
            self.lidar.prefetch_draws(self.np_random, self.num_robots)
        self.world.step()
        self._steps += 1
        obs, info = self._observe()
        return obs, -info["formation_error"], False, False, info

    def _observe(self):
        pos, head = self.world.poses()
        if self._present.all():
            edges = gabriel_edges(pos)
            error = self.task.formation_error(pos, gabriel=edges)
            expert = self.expert(pos, head, self.landmark_mask, error, gabriel=edges)
        else:  # robots removed or yet to join: the team is the robots present
            idx = np.flatnonzero(self._present)
            local = gabriel_edges(pos[idx])
            edges = idx[local]
            error = self.task.formation_error(pos[idx], gabriel=local)
            expert = np.zeros((self.num_robots, 2), np.float32)
            expert[idx] = self.expert(
                pos[idx], head[idx], self.landmark_mask[idx], error, gabriel=local
            )
        gso = np.zeros((self.num_robots, self.num_robots), dtype=np.float32)
        gso[edges[:, 0], edges[:, 1]] = 1.0
        gso[edges[:, 1], edges[:, 0]] = 1.0
        if self.observe:
            maps = self.lidar.occupancy_maps(
                self.world.client,
                pos,
                head,
                self.np_random,
                self.world.ground,
                self.world.body_boxes(),
            )
            # the next scan's random draws overlap the policy and the physics (same numbers)
            self.lidar.prefetch_draws(self.np_random, self.num_robots)
            if self._faults is not None and self.impairments.spurious_rate > 0:
                maps = self._with_spurious_returns(maps)
            if self.map_frame == "world":
                maps = to_world_frame(maps, head)
            elif self.map_frame == "compass":
                maps = add_compass(maps, head)
            if self._faults is not None and self.impairments.map_latency_steps:
                maps = self._faults.delayed(maps)  # turned by the heading it was taken at
        else:
            maps = self._zero_maps.copy()
        self._state = (pos, head, edges)
        info = {
            "positions": pos,
            "headings": head,
            "expert_action": expert,
            "formation_error": error,
            "time": self._steps * self.dt,
            "landmark_mask": self.landmark_mask.copy(),
            "edges": EdgeList(edges),  # (E, 2), see EdgeList
            "num_edges": len(edges),
        }
        if self.impairments.stops:
            info["stopped"] = stopped(self.impairments, self.num_robots, info["time"])
        if self.impairments.removals or self.impairments.joins:
            info["present"] = self._present.copy()
        if self._channel is not None:
            info["message_age"] = self._channel.step(self._steps, edges)
        return {"occupancy": OccupancyMaps(maps, self._map_settings), "gso": gso}, info

    def _with_spurious_returns(self, maps: np.ndarray) -> np.ndarray:
        """``maps`` with the cells of this scan's false returns (``impairments.spurious_rate``)."""
        lid = self.lidar
        return maps | spurious_maps(
            self._faults.rng,
            self.num_robots,
            self.impairments.spurious_rate,
            lid._dir_body,
            lid._start,
            lid._end,
            lid.config.height_m,
            lid.config.ground_filter_m,
        )

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from bulletform.sim.render import top_down_image

        pos, _, edges = self._state
        return top_down_image(self.world.client, pos, edges, self.render_size)

    def close(self):
        self.world.close()

"""Base environment: it coordinates the pybullet world, the LIDAR, the episode's layers
(:mod:`~bulletform.envs.layers`: team, motors, the maps' path, message links) and the task
(:class:`~bulletform.tasks.Task`: target edges, landmarks, expert) into Gymnasium's API.

Subclasses pick the task.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.utils.seeding import np_random

from bulletform.constants import DT_S, FOOTPRINT_RADIUS_M, MAX_WHEEL_SPEED_MPS
from bulletform.envs.layers import Layers, episode_layers, observation_space, sensor_config
from bulletform.envs.observation import EdgeList, OccupancyMaps
from bulletform.envs.starts import draw_start, start_radius_for
from bulletform.impairments import Impairments
from bulletform.occupancy import MAP_FRAMES, MAP_SIZE
from bulletform.rewards import REWARDS, robot_rewards
from bulletform.sim.lidar import Lidar, LidarConfig
from bulletform.sim.world import PHYSICS_HZ, SOLVER_ITERATIONS, World
from bulletform.tasks import Task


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
        observe: bool | str = True,
        start_radius: float | None = None,
        physics_hz: float = PHYSICS_HZ,
        render_size: int = 480,
        landmark_body: str = "robot",
        solver_iterations: int = SOLVER_ITERATIONS,
        map_frame: str = "body",
        impairments: Impairments | dict | None = None,
        reward: str = "team",
    ):
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
        if observe not in (True, False, "both"):
            raise ValueError(f"observe must be True, False or 'both', got {observe!r}")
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
        # False: skip the LIDAR (maps are all zero), e.g. for expert runs; "both": maps and returns
        self.observe = observe
        self.reward = reward  # "team": -formation_error; "robot": also info["robot_reward"] (N,)
        self.start_radius = float(start_radius)  # m, radius of the random-start disc
        self.render_mode = render_mode
        self.render_size = render_size  # pixels of the square rgb_array image
        self._lidar_config = LidarConfig.from_any(lidar)  # before impairments change it
        self.lidar: Lidar = None  # type: ignore[assignment]  # _set_impairments makes it
        self._default_impairments = self._set_impairments(impairments, task.num_robots)
        self._layers: Layers | None = None  # this episode's (reset builds them)
        self.landmark_mask = task.landmark_mask
        self.expert = task.make_expert(max_wheel_speed)
        self.landmark_body = landmark_body  # "robot" (paper) or "beacon" (LIDAR-distinct drum)
        # "body" (paper: egocentric maps), "world" (axes turned by a compass) or "compass"
        # (egocentric, with a mark on the map's border towards world +x)
        self.map_frame = map_frame
        self.world = World(dt, physics_hz, landmark_body, solver_iterations)
        self.observation_space = observation_space(n, self._default_impairments, self._width())
        self.action_space = gym.spaces.Box(-1.0, 1.0, (n, 2), np.float32)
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
        """Check ``impairments``, make them the current ones and give the LIDAR their sensing
        faults (a new :class:`Lidar` only when its configuration changes)."""
        imp = Impairments.from_any(impairments, num_robots)
        if (imp.removals or imp.joins) and self.task.team_size is not None:
            raise ValueError("impairments.removals/joins: the triangulation task only")
        config = sensor_config(self._lidar_config, imp)
        if self.lidar is None or self.lidar.config != config:
            self.lidar = Lidar(config)
        self.impairments = imp
        return imp

    # ---- gym API ------------------------------------------------------------------------
    def start_of(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """The positions (m) and headings (rad) that ``reset(seed=seed)`` without a start in its
        options places the team at, drawn by the same generator, without building the world."""
        return draw_start(np_random(seed)[0], self.task, self.start_radius)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        # this episode's impairments: the option's, else the constructor's
        self._set_impairments(
            options.pop("impairments", self._default_impairments), self.num_robots
        )
        pos, head = draw_start(
            self.np_random, self.task, self.start_radius, *self._check_start(options)
        )
        if self.world.client is None:
            raise RuntimeError("environment is closed")
        self.world.build(pos, head, self.landmark_mask)
        self.expert.reset()
        self._steps = 0
        self._layers = episode_layers(
            self.impairments,
            self.np_random.bit_generator.seed_seq,
            self.num_robots,
            self.d_star,
            self.lidar,
            self.map_frame,
        )
        self._layers.team.start(self.world)
        self.observation_space = observation_space(self.num_robots, self.impairments, self._width())
        return self._observe()

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = self._check_action(action)
        now = self._steps * self.dt
        self._layers.team.update(self.world, now)
        self.world.set_wheel_speeds(self._layers.wheels(a * self.max_wheel_speed, now))
        if self.observe:  # started by the last observation unless the generator moved since
            self.lidar.prefetch_draws(self.np_random, self.num_robots)
        self.world.step()
        self._steps += 1
        obs, info = self._observe()
        return obs, -info["formation_error"], False, False, info

    def _observe(self):
        pos, head = self.world.poses()
        layers = self._layers
        edges, error, expert = layers.team.labels(
            self.task, self.expert, pos, head, self.landmark_mask
        )
        gso = np.zeros((self.num_robots, self.num_robots), dtype=np.float32)
        gso[edges[:, 0], edges[:, 1]] = 1.0
        gso[edges[:, 1], edges[:, 0]] = 1.0
        points = None
        if self.observe == "both":  # every culled ray cast: the maps are the same
            scan = self.lidar.scan(self.world, self.np_random, (pos, head))
            maps, points = scan.maps(), scan.padded(self._width())
        elif self.observe:
            maps = self.lidar.maps(self.world, self.np_random, (pos, head))
        if self.observe:
            # the next scan's random draws overlap the policy and the physics (same numbers)
            self.lidar.prefetch_draws(self.np_random, self.num_robots)
            maps = layers.maps(maps, head)
        else:
            maps = self._zero_maps.copy()
        self._state = (pos, head, edges)
        time_s = self._steps * self.dt
        info = {
            "positions": pos,
            "headings": head,
            "expert_action": expert,
            "formation_error": error,
            "time": time_s,
            "landmark_mask": self.landmark_mask.copy(),
            "edges": EdgeList(edges),  # (E, 2), see EdgeList
            "num_edges": len(edges),
            **layers.team.info(time_s),
        }
        if self.reward == "robot":
            present = layers.team.present
            info["robot_reward"] = robot_rewards(self.task, pos, edges, self.landmark_mask, present)
        obs = {"occupancy": OccupancyMaps(maps, self._map_settings), "gso": gso}
        if points is not None:
            obs["points"], obs["point_count"] = points
        obs.update(layers.observe(self._steps, edges))
        return obs, info

    def _width(self) -> int:
        """R of ``obs["points"]``: a scan's rays (0 unless ``observe = "both"``)."""
        return self.lidar.rays_per_scan if self.observe == "both" else 0

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from bulletform.sim.render import top_down_image

        pos, _, edges = self._state
        return top_down_image(self.world.client, pos, edges, self.render_size)

    def close(self):
        self.world.close()

"""Record every episode of a formation env as a rosbag2 folder, for Foxglove, RViz or
``ros2 bag play`` (docs/recording.md)."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from bulletform.constants import WHEEL_SEPARATION_M
from bulletform.ros import messages as m
from bulletform.ros.bag import BagWriter, typestore
from bulletform.tasks import edge_error


class RecordRosbag(gym.Wrapper):
    """Write episode k of ``env`` to ``folder/episode_k`` (``episode_0000``, ...), one rosbag2
    folder each, stamped with simulated time; every ``every``-th state is recorded.

    ``env`` must observe ``"both"`` (maps and LIDAR returns). ``folder`` must not exist unless
    ``overwrite``. A state's messages are written when its command is known (at the next
    ``step``; the episode's last state at the next ``reset`` or ``close``) and each step is
    flushed, so a killed process leaves bags that open with every step so far.

    Topics (``i`` = robot index): ``/tf``, ``/robot_i/points`` (``PointCloud2`` in
    ``robot_i/velodyne``), ``/robot_i/map`` (``OccupancyGrid`` in ``robot_i/base_link``),
    ``/robot_i/cmd_wheels`` (m/s), ``/robot_i/cmd_vel`` (``Twist``), ``/gabriel``,
    ``/formation_error``, and ``/robot_i/messages`` when the env's observation has message ages.
    """

    def __init__(self, env: gym.Env, folder: str | Path, every: int = 1, overwrite: bool = False):
        super().__init__(env)
        self.base: Any = env.unwrapped  # the formation env: team, task, time step
        if getattr(self.base, "observe", None) != "both":
            raise ValueError(
                "RecordRosbag records each robot's LIDAR returns: make the env with observe='both'"
            )
        if not (isinstance(every, int) and every >= 1):
            raise ValueError(f"every must be a positive integer, got {every!r}")
        self.folder = Path(folder)
        if self.folder.exists() and not overwrite:
            raise FileExistsError(f"{self.folder} exists (pass overwrite=True to replace it)")
        self.every = every
        self._overwrite = overwrite
        self._store = typestore()
        self.bags: list[Path] = []  # the folders written so far, one per episode
        self._bag: BagWriter | None = None
        self._pending: tuple[dict, dict] | None = None  # the state waiting for its command
        self._made_folder = False

    # ---- gym API ------------------------------------------------------------------------
    def reset(self, **kwargs):
        self._finish()
        obs, info = self.env.reset(**kwargs)
        if not self._made_folder:
            if self.folder.exists():  # overwrite was asked for
                shutil.rmtree(self.folder)
            self.folder.mkdir(parents=True)
            self._made_folder = True
        self._bag = self._open(self.folder / f"episode_{len(self.bags):04d}", obs)
        self.bags.append(self._bag.folder)
        self._pending = (obs, info)
        return obs, info

    def step(self, action):
        if self._bag is None:
            raise RuntimeError("call reset() before step()")
        base = self.base
        obs, reward, terminated, truncated, info = self.env.step(action)  # checks the action
        wheels = np.clip(np.asarray(action, np.float64), -1.0, 1.0) * base.max_wheel_speed
        wheels[base.landmark_mask] = 0.0
        self._write_state(*self._pending, wheels)
        self._pending = (obs, info)
        return obs, reward, terminated, truncated, info

    def close(self):
        self._finish()
        super().close()

    # ---- recording ------------------------------------------------------------------------
    def _open(self, folder: Path, obs: dict) -> BagWriter:
        bag = BagWriter(folder, overwrite=self._overwrite, store=self._store)
        n = self.base.num_robots
        bag.add_topic("/tf", "tf2_msgs/msg/TFMessage")
        for i in range(n):
            bag.add_topic(f"/robot_{i}/points", "sensor_msgs/msg/PointCloud2")
            bag.add_topic(f"/robot_{i}/map", "nav_msgs/msg/OccupancyGrid")
            bag.add_topic(f"/robot_{i}/cmd_wheels", "std_msgs/msg/Float64MultiArray")
            bag.add_topic(f"/robot_{i}/cmd_vel", "geometry_msgs/msg/Twist")
            if "message_age" in obs:
                bag.add_topic(f"/robot_{i}/messages", "std_msgs/msg/Float64MultiArray")
        bag.add_topic("/gabriel", "visualization_msgs/msg/MarkerArray")
        bag.add_topic("/formation_error", "std_msgs/msg/Float64")
        bag.flush()
        return bag

    def _write_state(self, obs: dict, info: dict, wheels: np.ndarray | None) -> None:
        base = self.base
        step = int(round(info["time"] / base.dt))
        if step % self.every:
            return
        T, bag = self._store.types, self._bag
        assert bag is not None
        t = int(round(info["time"] * 1e9))
        pos, head = info["positions"], info["headings"]
        bag.write("/tf", t, m.tf_message(T, t, pos, head))
        maps = np.asarray(obs["occupancy"])
        for i in range(base.num_robots):
            count = int(obs["point_count"][i])
            cloud = m.point_cloud(T, t, m.frame(i, "velodyne"), obs["points"][i, :count])
            bag.write(f"/robot_{i}/points", t, cloud)
            bag.write(
                f"/robot_{i}/map", t, m.occupancy_grid(T, t, m.frame(i, "base_link"), maps[i])
            )
            if wheels is not None:
                bag.write(f"/robot_{i}/cmd_wheels", t, m.wheel_speeds(T, wheels[i]))
                bag.write(f"/robot_{i}/cmd_vel", t, m.twist(T, wheels[i], WHEEL_SEPARATION_M))
            if "message_age" in obs:
                age = np.asarray(obs["message_age"][i], np.float64)
                bag.write(
                    f"/robot_{i}/messages",
                    t,
                    m.message_ages(T, np.where(age >= 0, age * base.dt, -1.0)),
                )
        edges = np.asarray(info["edges"])
        bag.write(
            "/gabriel",
            t,
            m.gabriel_markers(T, t, pos, edges, self._edge_errors(pos, edges), base.d_star),
        )
        bag.write("/formation_error", t, m.float64(T, info["formation_error"]))
        bag.flush()

    def _edge_errors(self, pos: np.ndarray, edges: np.ndarray) -> np.ndarray:
        """Each Gabriel edge's error (m) if it is one of the task's target edges, else NaN."""
        targets, lengths = self.base.task.target_edges(pos, edges)
        length_of = dict(zip(map(frozenset, np.asarray(targets).tolist()), lengths, strict=True))
        target = [length_of.get(frozenset(e), np.nan) for e in edges.tolist()]
        return edge_error(pos, edges, np.asarray(target, float))

    def _finish(self) -> None:
        """Write the episode's last state (it has no command) and close its bag."""
        if self._bag is None:
            return
        if self._pending is not None:
            self._write_state(*self._pending, None)
        self._bag.close()
        self._bag, self._pending = None, None

"""Read a rosbag2 (or ROS 1) bag's scans and poses into arrays, for a policy to act on offline.

Any bag ``rosbags`` opens: message types come from the bag's own definitions. Robot ``i`` is the
one whose cloud topic is ``points_topic.format(i=i)`` (``/robot_0/points``, ...) and whose pose
is the ``/tf`` transform ``world`` → ``robot_i/base_link``; the cloud's own frame is placed on the
base by ``/tf`` or ``/tf_static`` (a fixed mount). The clock is robot 0's clouds: at each, every
robot's latest cloud and pose at or before it. Points are kept as the env's LIDAR keeps them
(above the ground filter, beyond the own footprint, within range), in the body frame.
"""

from __future__ import annotations

import re
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from bulletform.constants import WHEEL_SEPARATION_M

POINTS_TOPIC = "/robot_{i}/points"
BASE_FRAME = "robot_{i}/base_link"
WORLD_FRAME = "world"
# what the env's LIDAR keeps (LidarConfig's defaults): returns at least this high (m) ...
GROUND_FILTER_M = 0.05
MIN_RANGE_M = 0.30  # ... this far (horizontally) from the sensor's axis ...
MAX_RANGE_M = 10.0  # ... and no farther than this from it
_NUMPY_OF = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


@dataclass
class BagScans:
    """``T`` steps of ``N`` robots read from a bag."""

    times_s: np.ndarray  # (T,) s since the bag's first cloud of robot 0
    positions: np.ndarray  # (T, N, 2) m, world frame
    headings: np.ndarray  # (T, N) rad
    points: list[list[np.ndarray]]  # [t][i]: (M, 3) m, robot i's returns in its body frame
    recorded_mps: np.ndarray  # (T, N, 2) the recorded [left, right] wheel commands, NaN if none


def cloud_xyz(msg) -> np.ndarray:
    """``(M, 3)`` float64 x, y, z of a ``sensor_msgs/PointCloud2``, whatever its field order,
    padding and extra fields (each located by name and byte offset)."""
    fields = {f.name: f for f in msg.fields}
    missing = [k for k in "xyz" if k not in fields]
    if missing:
        raise ValueError(f"a PointCloud2 without field(s) {missing} (it has {sorted(fields)})")
    order = ">" if msg.is_bigendian else "<"
    dtype = np.dtype(
        {
            "names": list("xyz"),
            "formats": [order + _NUMPY_OF[fields[k].datatype] for k in "xyz"],
            "offsets": [fields[k].offset for k in "xyz"],
            "itemsize": msg.point_step,
        }
    )
    n = msg.width * msg.height
    raw = np.frombuffer(bytes(msg.data), dtype, count=n)
    xyz = np.stack([raw[k].astype(np.float64) for k in "xyz"], axis=1)
    return xyz[np.all(np.isfinite(xyz), axis=1)]


def _rotation(q) -> np.ndarray:
    """3 × 3 rotation of a quaternion message (x, y, z, w)."""
    return Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()


def body_points(xyz_sensor: np.ndarray, rotation: np.ndarray, mount: np.ndarray) -> np.ndarray:
    """A cloud in the body frame, ``R p + t`` for the mount ``(R, t)``, filtered as the env's
    LIDAR filters its returns."""
    p = xyz_sensor @ rotation.T + mount
    horizontal = np.hypot(p[:, 0] - mount[0], p[:, 1] - mount[1])
    keep = (p[:, 2] >= GROUND_FILTER_M) & (horizontal >= MIN_RANGE_M)
    keep &= np.linalg.norm(p - mount, axis=1) <= MAX_RANGE_M
    return p[keep]


class _Poses:
    """Each (parent, child) transform over time: (log times ns, translations, rotations)."""

    def __init__(self):
        self.times: dict[tuple[str, str], list[int]] = {}
        self.values: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = {}

    def add(self, t: int, tf) -> None:
        for x in tf.transforms:
            key = (x.header.frame_id.lstrip("/"), x.child_frame_id.lstrip("/"))
            tr = x.transform.translation
            self.times.setdefault(key, []).append(t)
            self.values.setdefault(key, []).append(
                (np.array([tr.x, tr.y, tr.z]), _rotation(x.transform.rotation))
            )

    def at(self, key: tuple[str, str], t: int):
        """The latest transform at or before ``t`` (the first one if none is that old)."""
        k = max(bisect_right(self.times[key], t) - 1, 0)
        return self.values[key][k]


def _indexed(template: str) -> str:
    """A regular expression for ``template`` (e.g. ``/robot_{i}/points``), ``{i}`` a captured index."""
    return re.escape(template).replace(r"\{i\}", r"(\d+)")


def _robots(topics: dict, points_topic: str) -> list[int]:
    pattern = _indexed(points_topic)
    found = sorted(int(m.group(1)) for t in topics if (m := re.fullmatch(pattern, t)))
    if not found:
        raise ValueError(
            f"no point cloud topic {points_topic.format(i=0)} (or another robot's) in the bag; "
            f"its topics: {sorted(topics)}"
        )
    for i in range(max(found) + 1):
        if i not in found:
            raise ValueError(f"{points_topic.format(i=i)} is missing (the bag has robots {found})")
    for i in found:
        if topics[points_topic.format(i=i)] != "sensor_msgs/msg/PointCloud2":
            raise ValueError(f"{points_topic.format(i=i)} is not a sensor_msgs/msg/PointCloud2")
    return found


def read_bag(
    path: str | Path,
    points_topic: str = POINTS_TOPIC,
    base_frame: str = BASE_FRAME,
    world_frame: str = WORLD_FRAME,
) -> BagScans:
    """The bag's steps (see the module docstring); ``ValueError`` naming the topic or frame
    that is missing, or a robot count that differs between the clouds and ``/tf``."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no bag at {path}")
    with AnyReader([path]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        if "/tf" not in topics:
            raise ValueError(f"{path}: no /tf topic: replay needs each robot's pose in /tf")
        robots = _robots(topics, points_topic)
        poses, clouds, wheels = _read_messages(reader, robots, points_topic)
    bases = {i: base_frame.format(i=i) for i in robots}
    posed = {c for (p, c) in poses.times if p == world_frame}
    for i in robots:
        if bases[i] not in posed:
            raise ValueError(
                f"/tf has no {world_frame} -> {bases[i]} transform, but the bag has "
                f"{points_topic.format(i=i)}: the clouds and /tf name different robots"
            )
    extra = sorted(c for c in posed if re.fullmatch(_indexed(base_frame), c))
    if len(extra) != len(robots):
        raise ValueError(
            f"/tf poses {len(extra)} robots ({', '.join(extra)}), but the bag has point clouds "
            f"of {len(robots)} ({points_topic.format(i=0)} ...)"
        )
    return _steps(robots, clouds, poses, wheels, bases, world_frame)


def _read_messages(reader, robots: list[int], points_topic: str):
    """One pass over the bag: the transforms, each robot's clouds (log times, (frame, xyz)) and
    its recorded wheel commands by log time (``cmd_wheels``, else ``cmd_vel`` turned into
    wheel speeds)."""
    poses = _Poses()
    clouds: dict[int, tuple[list[int], list[tuple[str, np.ndarray]]]] = {
        i: ([], []) for i in robots
    }
    cloud_topic = {points_topic.format(i=i): i for i in robots}
    wheels: dict[int, dict[int, np.ndarray]] = {i: {} for i in robots}
    for conn, t, raw in reader.messages():
        topic = conn.topic
        command = re.fullmatch(r"/robot_(\d+)/cmd_(wheels|vel)", topic)
        if topic not in ("/tf", "/tf_static") and topic not in cloud_topic and not command:
            continue
        msg: Any = reader.deserialize(raw, conn.msgtype)
        if topic in ("/tf", "/tf_static"):
            poses.add(t, msg)
        elif topic in cloud_topic:
            clouds[cloud_topic[topic]][0].append(t)
            clouds[cloud_topic[topic]][1].append((msg.header.frame_id.lstrip("/"), cloud_xyz(msg)))
        elif command and int(command.group(1)) in wheels:
            i = int(command.group(1))
            if command.group(2) == "wheels":
                wheels[i][t] = np.asarray(msg.data[:2], float)
            elif t not in wheels[i]:
                half = msg.angular.z * WHEEL_SEPARATION_M / 2
                wheels[i][t] = np.array([msg.linear.x - half, msg.linear.x + half])
    return poses, clouds, wheels


def _mount(poses: _Poses, base: str, frame: str, t: int):
    if frame in ("", base):
        return np.eye(3), np.zeros(3)
    if (base, frame) not in poses.times:
        raise ValueError(
            f"/tf and /tf_static have no {base} -> {frame} transform (the cloud's frame)"
        )
    translation, rotation = poses.at((base, frame), t)
    return rotation, translation


def _steps(robots, clouds, poses, wheels, bases, world) -> BagScans:
    clock = clouds[0][0]
    times, positions, headings, points, recorded = [], [], [], [], []
    for t in clock:
        latest = [bisect_right(clouds[i][0], t) - 1 for i in robots]
        if min(latest) < 0:  # a robot has no cloud yet
            continue
        pos, head, pts, rec = [], [], [], []
        for i, k in zip(robots, latest, strict=True):
            translation, rotation = poses.at((world, bases[i]), t)
            pos.append(translation[:2])
            head.append(np.arctan2(rotation[1, 0], rotation[0, 0]))
            frame, xyz = clouds[i][1][k]
            pts.append(body_points(xyz, *_mount(poses, bases[i], frame, t)))
            rec.append(wheels[i].get(t, np.full(2, np.nan)))
        times.append(t)
        positions.append(pos)
        headings.append(head)
        points.append(pts)
        recorded.append(rec)
    t0 = times[0] if times else 0
    return BagScans(
        times_s=(np.array(times, dtype=np.int64) - t0) / 1e9,
        positions=np.array(positions, float).reshape(len(times), len(robots), 2),
        headings=np.array(headings, float).reshape(len(times), len(robots)),
        points=points,
        recorded_mps=np.array(recorded, float).reshape(len(times), len(robots), 2),
    )

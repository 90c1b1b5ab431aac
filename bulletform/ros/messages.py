"""ROS 2 messages of one step, built from the env's arrays (SI units, ROS's conventions).

Each builder takes the type store's classes (:func:`bulletform.ros.bag.typestore`) and numpy
arrays; nothing here touches the simulator. Frames: ``world``, ``robot_i/base_link`` (the
body: x forward, y left, z up from the ground), ``robot_i/velodyne`` (the LIDAR's optical
centre, ``LIDAR_HEIGHT_M`` above ``base_link``).
"""

from __future__ import annotations

import numpy as np

from bulletform.constants import LIDAR_HEIGHT_M
from bulletform.occupancy import MAP_SIZE, RESOLUTION_M

# A VLP-16 driver's cloud (ROS 2 velodyne_pointcloud, XYZIRT): x, y, z, intensity float32,
# ring uint16, time float32 (s since the sweep's start; 0 here: the emulated sweep is instant)
FLOAT32, UINT16 = 7, 4  # sensor_msgs/PointField datatypes
POINT_FIELDS = (  # name, byte offset, PointField datatype
    ("x", 0, FLOAT32),
    ("y", 4, FLOAT32),
    ("z", 8, FLOAT32),
    ("intensity", 12, FLOAT32),
    ("ring", 16, UINT16),
    ("time", 18, FLOAT32),
)
POINT_DTYPE = np.dtype(
    {
        "names": [f[0] for f in POINT_FIELDS],
        "formats": ["<u2" if f[2] == UINT16 else "<f4" for f in POINT_FIELDS],
        "offsets": [f[1] for f in POINT_FIELDS],
        "itemsize": 22,
    }
)
ERROR_RED = 0.10  # an edge's error (fraction of d*) drawn fully red; 0 is green


def frame(i: int, link: str) -> str:
    """``robot_3/base_link`` and the like."""
    return f"robot_{i}/{link}"


def stamp(T, time_ns: int):
    return T["builtin_interfaces/msg/Time"](sec=int(time_ns // 10**9), nanosec=int(time_ns % 10**9))


def header(T, time_ns: int, frame_id: str):
    return T["std_msgs/msg/Header"](stamp=stamp(T, time_ns), frame_id=frame_id)


def _quaternion(T, yaw: float):
    return T["geometry_msgs/msg/Quaternion"](
        x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))
    )


def _transform(T, time_ns, parent, child, xyz, yaw):
    return T["geometry_msgs/msg/TransformStamped"](
        header=header(T, time_ns, parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](
                x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])
            ),
            rotation=_quaternion(T, yaw),
        ),
    )


def tf_message(T, time_ns: int, positions: np.ndarray, headings: np.ndarray):
    """``tf2_msgs/TFMessage``: ``world`` → ``robot_i/base_link`` (pose on the ground) and
    ``robot_i/base_link`` → ``robot_i/velodyne`` (the mount) for every robot."""
    out = []
    for i, (p, h) in enumerate(zip(positions, headings, strict=True)):
        out.append(_transform(T, time_ns, "world", frame(i, "base_link"), (p[0], p[1], 0.0), h))
        out.append(
            _transform(
                T, time_ns, frame(i, "base_link"), frame(i, "velodyne"), (0, 0, LIDAR_HEIGHT_M), 0.0
            )
        )
    return T["tf2_msgs/msg/TFMessage"](transforms=out)


def point_cloud(T, time_ns: int, frame_id: str, points: np.ndarray):
    """``sensor_msgs/PointCloud2`` of ``points (M, 4)``: x, y, z (m, sensor frame) and ring,
    in :data:`POINT_DTYPE`'s layout (intensity 0)."""
    cloud = np.zeros(len(points), POINT_DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = points[:, 0], points[:, 1], points[:, 2]
    cloud["ring"] = points[:, 3]
    PointField = T["sensor_msgs/msg/PointField"]
    fields = [
        PointField(name=name, offset=offset, datatype=kind, count=1)
        for name, offset, kind in POINT_FIELDS
    ]
    return T["sensor_msgs/msg/PointCloud2"](
        header=header(T, time_ns, frame_id),
        height=1,
        width=len(points),
        fields=fields,
        is_bigendian=False,
        point_step=POINT_DTYPE.itemsize,
        row_step=POINT_DTYPE.itemsize * len(points),
        data=np.frombuffer(cloud.tobytes(), np.uint8),
        is_dense=True,
    )


def occupancy_grid(T, time_ns: int, frame_id: str, occupancy: np.ndarray):
    """``nav_msgs/OccupancyGrid`` of one map ``(100, 100)``, cell ``[i, j]`` at body ``x`` index
    i, ``y`` index j (:mod:`bulletform.occupancy`): ROS's rows run along y, so the data is the
    map transposed, 100 where occupied and 0 elsewhere, origin at the map's (-5 m, -5 m) corner."""
    data = np.where(np.asarray(occupancy).T > 0, 100, 0).astype(np.int8).ravel()
    half = MAP_SIZE * RESOLUTION_M / 2
    info = T["nav_msgs/msg/MapMetaData"](
        map_load_time=stamp(T, time_ns),
        resolution=RESOLUTION_M,
        width=MAP_SIZE,
        height=MAP_SIZE,
        origin=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=-half, y=-half, z=0.0),
            orientation=_quaternion(T, 0.0),
        ),
    )
    return T["nav_msgs/msg/OccupancyGrid"](
        header=header(T, time_ns, frame_id), info=info, data=data
    )


def wheel_speeds(T, left_right_mps: np.ndarray):
    """``std_msgs/Float64MultiArray`` [left, right] wheel speeds, m/s."""
    Dim = T["std_msgs/msg/MultiArrayDimension"]
    layout = T["std_msgs/msg/MultiArrayLayout"](
        dim=[Dim(label="left_right_mps", size=2, stride=2)], data_offset=0
    )
    return T["std_msgs/msg/Float64MultiArray"](
        layout=layout, data=np.asarray(left_right_mps, np.float64)
    )


def twist(T, left_right_mps: np.ndarray, wheel_separation_m: float):
    """``geometry_msgs/Twist`` of the same command: v = (v_l + v_r) / 2 m/s, ω = (v_r − v_l) / l rad/s."""
    vl, vr = (float(v) for v in left_right_mps)
    V = T["geometry_msgs/msg/Vector3"]
    return T["geometry_msgs/msg/Twist"](
        linear=V(x=(vl + vr) / 2, y=0.0, z=0.0),
        angular=V(x=0.0, y=0.0, z=(vr - vl) / wheel_separation_m),
    )


def float64(T, value: float):
    return T["std_msgs/msg/Float64"](data=float(value))


def message_ages(T, ages_s: np.ndarray):
    """``std_msgs/Float64MultiArray``: age (s) of the newest message robot i holds from each
    robot j, -1 where it holds none (not a neighbour, or nothing arrived yet)."""
    Dim = T["std_msgs/msg/MultiArrayDimension"]
    n = len(ages_s)
    layout = T["std_msgs/msg/MultiArrayLayout"](
        dim=[Dim(label="sender_age_s", size=n, stride=n)], data_offset=0
    )
    return T["std_msgs/msg/Float64MultiArray"](layout=layout, data=np.asarray(ages_s, np.float64))


def edge_colour(error_fraction: float) -> tuple[float, float, float]:
    """Green at 0, red at :data:`ERROR_RED` of d* and beyond (r, g, b in 0..1)."""
    t = float(np.clip(error_fraction / ERROR_RED, 0.0, 1.0))
    return t, 1.0 - t, 0.0


def gabriel_markers(T, time_ns: int, positions, edges, errors, d_star: float):
    """``visualization_msgs/MarkerArray``: one ``LINE_LIST`` in ``world`` through the Gabriel
    edges ``(E, 2)``, each coloured by its error ``errors (E,)`` m (NaN: not a target edge, grey)."""
    Point = T["geometry_msgs/msg/Point"]
    Colour = T["std_msgs/msg/ColorRGBA"]
    points, colours = [], []
    for (i, j), e in zip(np.asarray(edges, int), errors, strict=True):
        r, g, b = (0.6, 0.6, 0.6) if np.isnan(e) else edge_colour(e / d_star)
        for k in (i, j):
            points.append(Point(x=float(positions[k][0]), y=float(positions[k][1]), z=0.3))
            colours.append(Colour(r=r, g=g, b=b, a=1.0))
    marker = T["visualization_msgs/msg/Marker"](
        header=header(T, time_ns, "world"),
        ns="gabriel",
        id=0,
        type=5,  # LINE_LIST
        action=0,
        pose=T["geometry_msgs/msg/Pose"](
            position=Point(x=0.0, y=0.0, z=0.0), orientation=_quaternion(T, 0.0)
        ),
        scale=T["geometry_msgs/msg/Vector3"](x=0.03, y=0.0, z=0.0),
        color=Colour(r=1.0, g=1.0, b=1.0, a=1.0),
        lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
        frame_locked=False,
        points=points,
        colors=colours,
        texture_resource="",
        texture=T["sensor_msgs/msg/CompressedImage"](
            header=header(T, time_ns, ""), format="", data=np.zeros(0, np.uint8)
        ),
        uv_coordinates=[],
        text="",
        mesh_resource="",
        mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False,
    )
    return T["visualization_msgs/msg/MarkerArray"](markers=[marker])

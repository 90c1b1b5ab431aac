"""bulletform.replay: a policy on recorded scans acts as it did live; bags in a real VLP-16
driver's layout, written by rosbags' own writer, are read; bad bags are refused by name."""

import gymnasium as gym
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import bulletform
from bulletform.cli import replay as replay_cli
from bulletform.ros.read import read_bag
from bulletform.wrappers import RecordRosbag

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """12 steps of the shipped policy driving 5 robots, recorded; the live actions and maps."""
    policy = bulletform.load_policy("triangulation", fast=True)
    folder = tmp_path_factory.mktemp("live") / "bags"
    env = RecordRosbag(
        gym.make("bulletform/Formation-v0", num_robots=5, observe="both", **policy.env_kwargs),
        folder,
    )
    obs, _ = env.reset(seed=4)
    actions, maps = [], [np.asarray(obs["occupancy"]).copy()]
    for _ in range(12):
        a = policy.act(obs)
        actions.append(np.clip(a, -1, 1))
        obs, *_ = env.step(a)
        maps.append(np.asarray(obs["occupancy"]).copy())
    env.close()
    return env.bags[0], np.array(actions), np.array(maps)


def test_replayed_actions_are_the_live_ones(live):
    bag, actions, _ = live
    rep = bulletform.replay(bag, "triangulation")
    assert rep.actions.shape == (13, 5, 2)
    np.testing.assert_allclose(rep.actions[:12], actions, atol=1e-5)
    # the recorded commands are the same actions (m/s back to [-1, 1])
    np.testing.assert_allclose(rep.recorded[:12], actions, atol=1e-6)
    assert np.isnan(rep.recorded[12]).all()  # the last state has no command
    assert "robot 4" in "\n".join(rep.summary())


def test_rebuilt_maps_are_the_envs(live):
    from bulletform.evaluation.replay import maps_of

    bag, _, maps = live
    scans = read_bag(bag)
    for k in range(len(maps)):
        np.testing.assert_array_equal(maps_of(scans.points[k]), maps[k])


def _cloud(stamp_ns, frame, xyz, ring):
    """A PointCloud2 as the ROS 1 velodyne driver lays it out: x, y, z at 0, 4, 8, intensity at
    16, ring at 20, time at 24, 32 bytes a point (PCL's padding)."""
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring", "time"],
            "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
            "offsets": [0, 4, 8, 16, 20, 24],
            "itemsize": 32,
        }
    )
    a = np.zeros(len(xyz), dt)
    a["x"], a["y"], a["z"], a["ring"], a["intensity"] = *np.asarray(xyz, np.float32).T, ring, 7.0
    F = T["sensor_msgs/msg/PointField"]
    fields = [  # listed out of offset order, as some drivers do
        F(name="ring", offset=20, datatype=4, count=1),
        F(name="intensity", offset=16, datatype=7, count=1),
        F(name="time", offset=24, datatype=7, count=1),
        F(name="x", offset=0, datatype=7, count=1),
        F(name="z", offset=8, datatype=7, count=1),
        F(name="y", offset=4, datatype=7, count=1),
    ]
    stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return T["sensor_msgs/msg/PointCloud2"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame),
        height=1,
        width=len(a),
        fields=fields,
        is_bigendian=False,
        point_step=32,
        row_step=32 * len(a),
        data=np.frombuffer(a.tobytes(), np.uint8),
        is_dense=True,
    )


def _tf(stamp_ns, parent, child, xyz, yaw):
    stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    V, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    x = T["geometry_msgs/msg/TransformStamped"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=V(x=xyz[0], y=xyz[1], z=xyz[2]),
            rotation=Q(x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))),
        ),
    )
    return T["tf2_msgs/msg/TFMessage"](transforms=[x])


def write_bag(path, robots=2, posed=None, tf=True, points="/robot_{i}/velodyne_points"):
    """Two robots 2 m apart facing each other, each sensor seeing: a point on the other robot,
    a ground return and a return off its own chassis; poses in /tf 10 ms before each cloud."""
    posed = robots if posed is None else posed
    poses = [((0.0, 0.0), 0.0), ((2.0, 0.0), np.pi), ((0.0, 2.0), 0.0)]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_tf = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=STORE) if tf else None
        c_st = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=STORE)
        c_pts = [
            w.add_connection(points.format(i=i), "sensor_msgs/msg/PointCloud2", typestore=STORE)
            for i in range(robots)
        ]
        for i in range(posed):
            mount = _tf(0, f"robot_{i}/base_link", f"robot_{i}/velodyne", (0.0, 0.0, 0.275), 0.0)
            w.write(c_st, 0, STORE.serialize_cdr(mount, "tf2_msgs/msg/TFMessage"))
        for k in range(3):
            t = 10**9 + k * 50_000_000
            for i in range(posed):
                if c_tf is not None:
                    (x, y), h = poses[i]
                    msg = _tf(t - 10_000_000, "world", f"robot_{i}/base_link", (x, y, 0.0), h)
                    w.write(
                        c_tf, t - 10_000_000, STORE.serialize_cdr(msg, "tf2_msgs/msg/TFMessage")
                    )
            for i in range(robots):
                # sensor frame: the other robot's side at 1.8 m, ground at 3 m, own chassis at 0.1 m
                xyz = [(1.83, 0.05, 0.0), (3.0, 0.0, -0.274), (0.1, 0.0, -0.1)]
                cloud = _cloud(t, f"robot_{i}/velodyne", xyz, [8, 0, 3])
                w.write(c_pts[i], t, STORE.serialize_cdr(cloud, "sensor_msgs/msg/PointCloud2"))


def test_a_bag_in_a_real_drivers_layout_is_read(tmp_path):
    write_bag(tmp_path / "real")
    scans = read_bag(tmp_path / "real", points_topic="/robot_{i}/velodyne_points")
    assert len(scans.times_s) == 3
    np.testing.assert_allclose(scans.times_s, [0.0, 0.05, 0.1])
    np.testing.assert_allclose(scans.positions[1], [[0, 0], [2, 0]])
    np.testing.assert_allclose(scans.headings[1], [0, np.pi])
    for i in range(2):  # ground and own-chassis returns dropped; the mount lifts z by 0.275 m
        np.testing.assert_allclose(scans.points[2][i], [[1.83, 0.05, 0.275]], atol=1e-6)
    from bulletform.evaluation.replay import maps_of

    maps = maps_of(scans.points[0])
    assert maps.sum() == 2 and maps[0, 68, 50] == 1  # x 1.83 m -> cell 50 + 18, y 0.05 -> 50
    rep = bulletform.replay(
        tmp_path / "real", "triangulation", points_topic="/robot_{i}/velodyne_points"
    )
    assert rep.actions.shape == (3, 2, 2) and np.isnan(rep.recorded).all()


def test_bad_bags_are_refused_by_topic(tmp_path):
    write_bag(tmp_path / "no-tf", tf=False, points="/robot_{i}/points")
    with pytest.raises(ValueError, match="/tf"):
        read_bag(tmp_path / "no-tf")
    write_bag(tmp_path / "ok", points="/robot_{i}/points")
    with pytest.raises(ValueError, match="/robot_0/velodyne_points"):
        read_bag(tmp_path / "ok", points_topic="/robot_{i}/velodyne_points")
    write_bag(tmp_path / "three-posed", robots=2, posed=3, points="/robot_{i}/points")
    with pytest.raises(ValueError, match="3 robots.*clouds of 2"):
        read_bag(tmp_path / "three-posed")
    write_bag(tmp_path / "unposed", robots=3, posed=2, points="/robot_{i}/points")
    with pytest.raises(ValueError, match="robot_2/base_link.*/robot_2/points"):
        read_bag(tmp_path / "unposed")
    with pytest.raises(FileNotFoundError):
        read_bag(tmp_path / "nothing-here")


def test_the_command_line_writes_the_actions(live, tmp_path, capsys):
    bag, actions, _ = live
    out = tmp_path / "a.npz"
    assert replay_cli.main([str(bag), "--policy", "triangulation", "--out", str(out)]) == 0
    with np.load(out) as z:
        np.testing.assert_allclose(z["actions"][:12], actions, atol=1e-5)
    assert "robot 0" in capsys.readouterr().out
    write_bag(tmp_path / "no-tf", tf=False, points="/robot_{i}/points")
    assert replay_cli.main([str(tmp_path / "no-tf"), "--policy", "triangulation"]) == 2
    assert "/tf" in capsys.readouterr().err

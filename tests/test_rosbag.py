"""RecordRosbag (docs/recording.md): bags read back with rosbags and with mcap, against the env.

Every check compares a message with the env's own observation or info of the same step,
decoded by hand (quaternion to yaw, ROS's row-major grid to the map's [x, y] cells,
the VLP-16 point layout by its byte offsets).
"""

import errno
import os
import signal
import struct
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

import bulletform  # noqa: F401  (registers the envs)
from bulletform.constants import LIDAR_HEIGHT_M, WHEEL_SEPARATION_M
from bulletform.ros.mcap_file import MAGIC, McapFile
from bulletform.wrappers import RecordRosbag

STORE = get_typestore(Stores.ROS2_JAZZY)
N, STEPS = 5, 8


def record(folder, steps=STEPS, every=1, **env_kwargs):
    """Run the expert for ``steps`` steps under RecordRosbag; return the bag and each state's
    (obs, info) and the actions sent."""
    env = RecordRosbag(
        gym.make("bulletform/Formation-v0", num_robots=N, observe="both", **env_kwargs),
        folder,
        every=every,
    )
    obs, info = env.reset(seed=11)
    states, actions = [(obs, info)], []
    rng = np.random.default_rng(0)
    for _ in range(steps):
        a = info["expert_action"] + rng.normal(0, 0.5, (N, 2))  # some beyond ±1: clipped
        obs, _, _, _, info = env.step(a)
        states.append((obs, info))
        actions.append(a)
    env.close()
    return env.bags[0], states, actions


def read(bag):
    """``{topic: [(t_ns, msg), ...]}`` and ``{topic: type}`` by rosbags."""
    out, types = {}, {}
    with Reader(bag) as r:
        for c in r.connections:
            types[c.topic] = c.msgtype
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, STORE.deserialize_cdr(raw, c.msgtype)))
    return out, types


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    bag, states, actions = record(tmp_path_factory.mktemp("rec") / "bags")
    return bag, states, actions, *read(bag)


def test_topics_types_and_counts(recorded):
    bag, states, actions, msgs, types = recorded
    assert bag.name == "episode_0000" and (bag / "metadata.yaml").exists()
    expect = {"/tf": "tf2_msgs/msg/TFMessage", "/gabriel": "visualization_msgs/msg/MarkerArray"}
    expect["/formation_error"] = "std_msgs/msg/Float64"
    for i in range(N):
        expect[f"/robot_{i}/points"] = "sensor_msgs/msg/PointCloud2"
        expect[f"/robot_{i}/map"] = "nav_msgs/msg/OccupancyGrid"
        expect[f"/robot_{i}/cmd_wheels"] = "std_msgs/msg/Float64MultiArray"
        expect[f"/robot_{i}/cmd_vel"] = "geometry_msgs/msg/Twist"
    assert types == expect  # no /messages without impaired links
    for topic in expect:  # every state; the last has no command
        want = STEPS if "cmd" in topic else STEPS + 1
        assert len(msgs[topic]) == want, topic
    times = [t for t, _ in msgs["/tf"]]
    assert times == [round(k * 0.05 * 1e9) for k in range(STEPS + 1)]


def test_points_are_the_envs_returns_in_a_vlp16_layout(recorded):
    _, states, _, msgs, _ = recorded
    for k in (0, 5):
        obs = states[k][0]
        for i in (0, 3):
            cloud = msgs[f"/robot_{i}/points"][k][1]
            assert cloud.header.frame_id == f"robot_{i}/velodyne" and cloud.point_step == 22
            offsets = {f.name: (f.offset, f.datatype) for f in cloud.fields}
            assert offsets["x"] == (0, 7) and offsets["ring"] == (16, 4)
            raw = bytes(cloud.data)
            count = int(obs["point_count"][i])
            assert cloud.width == count > 0 and len(raw) == 22 * count
            xyz = np.array([struct.unpack_from("<fff", raw, 22 * p) for p in range(count)])
            ring = np.array([struct.unpack_from("<H", raw, 22 * p + 16)[0] for p in range(count)])
            np.testing.assert_array_equal(xyz, obs["points"][i, :count, :3])
            np.testing.assert_array_equal(ring, obs["points"][i, :count, 3])


def test_tf_poses_are_the_info_poses(recorded):
    _, states, _, msgs, _ = recorded
    for (_, tf), (_, info) in zip(msgs["/tf"], states, strict=True):
        by_child = {x.child_frame_id: x for x in tf.transforms}
        for i in range(N):
            base = by_child[f"robot_{i}/base_link"]
            assert base.header.frame_id == "world"
            q = base.transform.rotation
            yaw = 2 * np.arctan2(q.z, q.w)
            np.testing.assert_allclose(
                [base.transform.translation.x, base.transform.translation.y],
                info["positions"][i],
                atol=1e-6,
            )
            assert abs(np.angle(np.exp(1j * (yaw - info["headings"][i])))) < 1e-6
            mount = by_child[f"robot_{i}/velodyne"].transform.translation
            assert (mount.x, mount.y, mount.z) == (0.0, 0.0, LIDAR_HEIGHT_M)


def test_occupancy_grid_is_the_map(recorded):
    _, states, _, msgs, _ = recorded
    obs = states[4][0]
    for i in range(N):
        grid = msgs[f"/robot_{i}/map"][4][1]
        assert (grid.info.width, grid.info.height) == (100, 100)
        assert grid.info.resolution == pytest.approx(0.1)  # float32 in ROS
        assert (grid.info.origin.position.x, grid.info.origin.position.y) == (-5.0, -5.0)
        # ROS: data[row * width + col], col along x, row along y; the map's cell [x, y]
        cells = np.asarray(grid.data).reshape(100, 100).T
        np.testing.assert_array_equal(cells == 100, np.asarray(obs["occupancy"][i]) > 0)
        assert set(np.unique(cells)) <= {0, 100}


def test_commands_are_the_clipped_wheel_speeds(recorded):
    _, _, actions, msgs, _ = recorded
    for k in (0, 3):
        for i in range(N):
            want = np.clip(actions[k][i], -1, 1) * 1.2  # m/s at action 1
            np.testing.assert_allclose(msgs[f"/robot_{i}/cmd_wheels"][k][1].data, want)
            tw = msgs[f"/robot_{i}/cmd_vel"][k][1]
            assert tw.linear.x == pytest.approx((want[0] + want[1]) / 2)
            assert tw.angular.z == pytest.approx((want[1] - want[0]) / WHEEL_SEPARATION_M)


def test_gabriel_markers_and_error(recorded):
    _, states, _, msgs, _ = recorded
    info = states[2][1]
    assert msgs["/formation_error"][2][1].data == pytest.approx(info["formation_error"])
    marker = msgs["/gabriel"][2][1].markers[0]
    edges = np.asarray(info["edges"])
    assert marker.type == 5 and len(marker.points) == 2 * len(edges)
    for k, (i, j) in enumerate(edges):
        a, b = marker.points[2 * k], marker.points[2 * k + 1]
        np.testing.assert_allclose(
            [a.x, a.y, b.x, b.y], [*info["positions"][i], *info["positions"][j]]
        )
        err = abs(np.linalg.norm(info["positions"][i] - info["positions"][j]) - 2.0) / 2.0
        c = marker.colors[2 * k]
        assert c.r == pytest.approx(min(err / 0.1, 1.0), abs=1e-6) and c.b == 0


def test_mcap_reads_the_same_file(recorded):
    """A second reader, the mcap library on the raw file: the same channels and messages."""
    bag, _, _, msgs, _ = recorded
    files = list(bag.glob("*.mcap"))
    assert len(files) == 1
    with open(files[0], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == sum(len(v) for v in msgs.values())
        got = {}
        for schema, channel, message in reader.iter_messages():
            got.setdefault(channel.topic, []).append(message.log_time)
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
    assert {t: len(v) for t, v in got.items()} == {t: len(v) for t, v in msgs.items()}
    assert got["/tf"] == [t for t, _ in msgs["/tf"]]


def test_every_keeps_every_kth_state(tmp_path):
    bag, _, _ = record(tmp_path / "b", steps=6, every=3)
    msgs, _ = read(bag)
    assert [t for t, _ in msgs["/tf"]] == [0, 150_000_000, 300_000_000]
    assert len(msgs["/robot_0/cmd_wheels"]) == 2  # the state at 0.3 s is the last: no command


def test_impaired_links_give_message_ages(tmp_path):
    bag, states, _ = record(tmp_path / "b", steps=4, impairments={"packet_loss": 0.5})
    msgs, types = read(bag)
    assert types["/robot_1/messages"] == "std_msgs/msg/Float64MultiArray"
    age = np.asarray(states[3][0]["message_age"][1])
    want = np.where(age >= 0, age * 0.05, -1.0)
    np.testing.assert_allclose(msgs["/robot_1/messages"][3][1].data, want)


def test_an_existing_folder_is_refused_unless_overwrite(tmp_path):
    (tmp_path / "b").mkdir()
    env = gym.make("bulletform/Formation-v0", num_robots=N, observe="both")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        RecordRosbag(env, tmp_path / "b")
    (tmp_path / "b" / "old").write_text("x")
    rec = RecordRosbag(env, tmp_path / "b", overwrite=True)
    rec.reset(seed=0)
    rec.close()
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["episode_0000"]


def test_an_env_without_returns_is_refused(tmp_path):
    env = gym.make("bulletform/Formation-v0", num_robots=N)
    with pytest.raises(ValueError, match="observe='both'"):
        RecordRosbag(env, tmp_path / "b")
    with pytest.raises(ValueError, match="every"):
        RecordRosbag(gym.make("bulletform/Formation-v0", observe="both"), tmp_path / "c", every=0)


def test_a_full_disk_is_not_swallowed(tmp_path, monkeypatch):
    import bulletform.ros.mcap_file as mf

    f = McapFile(tmp_path / "x.mcap")
    f.add_channel("/a", 0, "cdr", {})
    f.write(1, 0, b"abc")

    def full(*_):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(mf.os, "pwrite", full)
    with pytest.raises(OSError, match="No space"):
        f.flush()


def test_mcap_file_by_hand(tmp_path):
    """The byte layout of MCAP's spec, checked on a file of two messages."""
    f = McapFile(tmp_path / "x.mcap")
    sid = f.add_schema("std_msgs/msg/Float64", "ros2msg", "float64 data\n")
    cid = f.add_channel("/x", sid, "cdr", {"k": "v"})
    f.write(cid, 5, b"\x00\x01\x00\x00" + struct.pack("<d", 1.5))
    f.flush()
    raw = (tmp_path / "x.mcap").read_bytes()
    assert raw[:8] == MAGIC and raw[-8:] == MAGIC
    # the footer: opcode 2, length 20, summary start 0 (readers scan)
    assert raw[-37:-8] == b"\x02" + struct.pack("<Q", 20) + bytes(20)
    with pytest.raises(ValueError, match="time order"):
        f.write(cid, 4, b"")
    f.write(cid, 9, b"\x00\x01\x00\x00" + struct.pack("<d", 2.5))
    f.close()
    with open(tmp_path / "x.mcap", "rb") as fh:
        reader = make_reader(fh)
        stats = reader.get_summary().statistics
        assert (stats.message_count, stats.message_start_time, stats.message_end_time) == (2, 5, 9)
        assert [m.log_time for _, _, m in reader.iter_messages()] == [5, 9]


KILLED = textwrap.dedent(
    """
    import sys, gymnasium as gym, bulletform
    from bulletform.wrappers import RecordRosbag
    env = RecordRosbag(gym.make("bulletform/Formation-v0", num_robots=5, observe="both"), sys.argv[1])
    obs, info = env.reset(seed=2)
    for k in range(100000):
        obs, *_, info = env.step(info["expert_action"])
        print(k + 1, flush=True)
    """
)


@pytest.mark.slow
def test_a_killed_recording_leaves_a_bag_that_opens(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED, str(tmp_path / "b")],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    for line in proc.stdout:
        if int(line) >= 12:
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    bag = tmp_path / "b" / "episode_0000"
    msgs, _ = read(bag)
    # step k's state is written when step k+1 is sent: at least 12 states with commands
    assert len(msgs["/robot_0/cmd_wheels"]) >= 12
    assert len(msgs["/tf"]) == len(msgs["/robot_0/cmd_wheels"]) == len(msgs["/formation_error"])
    with open(next(bag.glob("*.mcap")), "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == sum(len(v) for v in msgs.values())


def test_a_trial_with_rosbag_runs_as_without(tmp_path):
    """evaluate --rosbag's path: the env observes "both" under the wrapper; the trial is the same."""
    from bulletform.evaluation.rollout import run_trial
    from bulletform.policy.checkpoint import load_policy

    policy = load_policy("triangulation", fast=True)
    plain = run_trial("triangulation", policy, 5, 1500, 1.0)
    bagged = run_trial("triangulation", policy, 5, 1500, 1.0, rosbag=str(tmp_path / "b"))
    assert bagged["final_positions"] == plain["final_positions"]
    assert bagged["final_error"] == plain["final_error"]
    msgs, _ = read(tmp_path / "b" / "episode_0000")
    assert len(msgs["/tf"]) == 21 and len(msgs["/robot_4/cmd_vel"]) == 20


def test_the_foxglove_layout_names_recorded_topics(recorded):
    """docs/foxglove-layout.json: every topic its panels show is one a recording holds."""
    import json
    import re
    from pathlib import Path

    layout = json.loads((Path(__file__).parents[1] / "docs" / "foxglove-layout.json").read_text())
    _, _, _, _, types = recorded
    named = set(layout["configById"]["3D!bulletform"]["topics"])
    for panel in layout["configById"].values():
        for path in panel.get("paths", []):
            named.add(re.match(r"(/[^.]+)\.", path["value"]).group(1))
    assert named and named <= set(types), named - set(types)


def test_the_recording_manuals_snippet_runs(tmp_path, monkeypatch):
    """docs/recording.md's Python example, as written, in a scratch folder."""
    import re
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "recording.md").read_text()
    code = re.findall(r"```python\n(.*?)```", text, flags=re.S)[0]
    monkeypatch.chdir(tmp_path)
    exec(compile(code.replace("range(200)", "range(5)"), "recording.md", "exec"), {})
    msgs, _ = read(tmp_path / "bags" / "run1" / "episode_0000")
    assert len(msgs["/tf"]) == 6


def test_a_bad_action_gets_the_envs_error_and_writes_nothing(tmp_path):
    env = RecordRosbag(
        gym.make("bulletform/Formation-v0", num_robots=N, observe="both"), tmp_path / "b"
    )
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((N + 1, 2)))
    env.close()
    msgs, _ = read(tmp_path / "b" / "episode_0000")
    assert len(msgs["/tf"]) == 1 and "/robot_0/cmd_wheels" not in msgs

"""The URDF robot: loads cleanly, has the documented parameters, and moves like paper eqs. (1)-(2)."""

import numpy as np
import pybullet as p
import pytest

from bulletform.constants import WHEEL_RADIUS_M, WHEEL_SEPARATION_M
from bulletform.kinematics import integrate
from bulletform.sim.world import URDF_DIR, World


@pytest.mark.parametrize("urdf", sorted(URDF_DIR.glob("*.urdf")), ids=lambda x: x.name)
def test_every_urdf_loads_and_steps_without_warnings(urdf, capfd):
    c = p.connect(p.DIRECT)
    try:
        capfd.readouterr()
        body = p.loadURDF(str(urdf), [0, 0, 0.1], physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        for _ in range(50):
            p.stepSimulation(physicsClientId=c)
        out = capfd.readouterr()
        text = (out.out + out.err).lower()
        assert "warning" not in text and "error" not in text, text
        # the beacon is the P3-DX plus a mast and a drum: its first four joints are the robot's
        names = [
            p.getJointInfo(body, j, physicsClientId=c)[1].decode()
            for j in range(p.getNumJoints(body, physicsClientId=c))
        ]
        robot = ["left_wheel_joint", "right_wheel_joint", "caster_joint", "velodyne_joint"]
        extra = {"p3dx.urdf": [], "beacon.urdf": ["mast_joint", "drum_joint"]}[urdf.name]
        assert names == robot + extra
    finally:
        p.disconnect(c)


def test_parameters_read_back_through_pybullet():
    c = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(URDF_DIR / "p3dx.urdf"), physicsClientId=c)
        joints = {p.getJointInfo(body, j, physicsClientId=c)[1].decode(): j for j in range(4)}
        left = p.getJointInfo(body, joints["left_wheel_joint"], physicsClientId=c)
        right = p.getJointInfo(body, joints["right_wheel_joint"], physicsClientId=c)
        assert left[2] == p.JOINT_REVOLUTE and right[2] == p.JOINT_REVOLUTE
        separation = left[14][1] - right[14][1]  # parentFramePos y
        assert separation == pytest.approx(WHEEL_SEPARATION_M, abs=1e-6)
        visual = {v[1]: v for v in p.getVisualShapeData(body, physicsClientId=c)}
        assert visual[joints["left_wheel_joint"]][3][1] == pytest.approx(WHEEL_RADIUS_M, abs=1e-6)
        assert p.getDynamicsInfo(body, -1, physicsClientId=c)[0] == pytest.approx(9.0)
    finally:
        p.disconnect(c)


@pytest.mark.parametrize(
    "wheels",
    [(0.8, 0.8), (-0.5, 0.5), (0.4, 0.9), (1.2, 0.6)],
    ids=["straight", "turn-in-place", "arc-left", "arc-right"],
)
def test_motion_follows_kinematic_model(wheels):
    """After a 0.25 s spin-up (the wheels slip while acceleration is friction-limited, about mu*g),
    2 s of constant wheel speeds follow eq. (1) within 12 cm and 12 degrees.
    Measured (120 Hz, 20 solver iterations, centre of mass 5 cm behind the axle, caster friction
    0.02, 0.2 s settling): straight 2.4 cm / 0.1 deg, in place 1.5 cm / 2.7 deg, arcs 4.0-9.0 cm /
    0.2-9.9 deg; with 0.1-0.5 s of settling up to 9.5 cm and 10.3 deg (arc left): the spin-up slip
    is sensitive to the start (the tyres scrub in turns; see urdf/README.md). A known gap, not a
    target; the former robot and physics (centre of mass on the axle, 240 Hz, 50 iterations)
    measured 0.5 cm / 10.9 deg in place and 14.3 cm / 10.8 deg on the right arc."""
    world = World(dt=0.05)
    try:
        world.build(np.array([[0.5, -1.0]]), np.array([0.3]), np.array([False]))
        world.set_wheel_speeds(np.array([wheels]))
        for _ in range(5):
            world.step()
        pos, yaw = world.poses()
        start = np.array([pos[0, 0], pos[0, 1], yaw[0]])
        for _ in range(40):
            world.step()
        pos, yaw = world.poses()
        model = integrate(start, np.array(wheels), 2.0, dt=1e-3)
        assert np.linalg.norm(pos[0] - model[:2]) < 0.12
        assert abs(np.angle(np.exp(1j * (yaw[0] - model[2])))) < np.radians(12)
    finally:
        world.close()
        world.close()  # idempotent


def test_robots_at_rest_stay_put():
    """Three robots with zero wheel speeds for 10 s neither turn nor slide: less than 0.2 deg and
    1 mm. Measured 0.03 deg / 0.12 mm; with a frictionless caster (before commit a9d10bd)
    they turned by 2.1-5.0 deg at 20 solver iterations, 0.5-1.3 deg at 50 (120 Hz), see
    urdf/README.md, "Physics settings"."""
    world = World()
    try:
        world.build(
            np.array([[0.5, -1.0], [3, 3], [-3, 2]]), np.array([0.3, -0.3, 2.0]), np.zeros(3, bool)
        )
        p0, y0 = world.poses()
        for _ in range(200):
            world.step()
        p1, y1 = world.poses()
    finally:
        world.close()
    assert np.degrees(np.abs(np.angle(np.exp(1j * (y1 - y0))))).max() < 0.2
    assert np.linalg.norm(p1 - p0, axis=1).max() < 1e-3


def test_centre_of_mass_behind_the_axle_keeps_the_robot_level():
    """Under the expert (5 robots, 10 s from seed 0) the robots stay level: fewer than 1 % of
    robot-steps pitched beyond 5 deg (measured 0.1 %, median 0.24 deg). The former URDF, centre of
    mass on the axle, tipped onto its nose: 48 % beyond 5 deg, median 3.9 deg, up to 16 deg."""
    from bulletform.envs import FormationEnv

    env = FormationEnv(num_robots=5, observe=False)
    try:
        _, info = env.reset(seed=0)
        pitch = []
        for _ in range(200):
            _, _, _, _, info = env.step(info["expert_action"])
            for body in env.world.robots:
                _, q = p.getBasePositionAndOrientation(body, physicsClientId=env.world.client)
                pitch.append(p.getEulerFromQuaternion(q)[1])
    finally:
        env.close()
    assert np.mean(np.degrees(np.abs(pitch)) > 5.0) < 0.01

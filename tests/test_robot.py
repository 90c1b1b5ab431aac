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
    2 s of constant wheel speeds follow eq. (1) within 16 cm and 12 degrees.
    Measured: straight 0.9 cm / 0.0 deg, in place 0.5 cm / 10.9 deg, arcs 2.8-14.3 cm / 3.3-10.8 deg
    (the tyres scrub in turns; see urdf/README.md). A known gap, not a target."""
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
        assert np.linalg.norm(pos[0] - model[:2]) < 0.16
        assert abs(np.angle(np.exp(1j * (yaw[0] - model[2])))) < np.radians(12)
    finally:
        world.close()
        world.close()  # idempotent

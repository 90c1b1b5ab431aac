"""A pybullet DIRECT world: ground plane plus N P3-DX robots with velocity-driven wheels.

One client per World; every call passes ``physicsClientId``. Physics runs at ``physics_hz``
(default 120 Hz) with ``round(physics_hz * dt)`` substeps per control period and
``solver_iterations`` (default 20) constraint-solver iterations per substep. Landmarks (fixed
robots) are P3-DXs too, or with ``landmark_body="beacon"`` P3-DXs carrying a drum that LIDAR
tells apart.
"""

from __future__ import annotations

import hashlib
from functools import cache
from pathlib import Path

import numpy as np
import pybullet as p

from bulletform.constants import WHEEL_RADIUS_M
from bulletform.sim.link_shapes import P3DX_INNER, P3DX_OUTER, in_com_frame

URDF_DIR = Path(__file__).resolve().parent.parent / "data" / "urdf"
ROBOT_URDF = URDF_DIR / "p3dx.urdf"
BODY_URDFS = {"robot": ROBOT_URDF, "beacon": URDF_DIR / "beacon.urdf"}
LEFT_WHEEL, RIGHT_WHEEL = 0, 1  # joint indices in p3dx.urdf
WHEEL_MAX_TORQUE_NM = (
    40.0  # motor torque limit; strong enough to track commands within a substep or two
)
# Physics defaults since commit a9d10bd (2026-12-17) (urdf/README.md, "Physics settings"): with the
# centre of mass behind the axle these follow eq. (1) more closely than the former 240 Hz / 50
# iterations did with the tipping robot, at about a third of the cost
PHYSICS_HZ = 120.0
SOLVER_ITERATIONS = 20
SETTLE_S = 0.2  # s of standing still after placing the robots (the caster comes to rest)


@cache
def physics_signature(
    physics_hz: float = PHYSICS_HZ, solver_iterations: int = SOLVER_ITERATIONS
) -> str:
    """What a simulated trajectory depends on besides its seed and controller: the physics
    settings and the robot and beacon URDFs (first 12 hex digits of their SHA-256)."""
    urdfs = hashlib.sha256(b"".join(BODY_URDFS[k].read_bytes() for k in sorted(BODY_URDFS)))
    return f"{physics_hz:g} Hz, {solver_iterations} iterations, urdf {urdfs.hexdigest()[:12]}"


def robot_link_bounds(
    margin_m: float = 0.002, body: str = "robot"
) -> tuple[np.ndarray, np.ndarray]:
    """Boxes ``lo, hi (K, 3)`` m around each of the K collision shapes of a ``body`` (a key of
    ``BODY_URDFS``), in its base (COM) frame.

    Measured once per process from the link AABBs (which include Bullet's collision margins) of a
    robot at rest pose in a scratch client, widened by ``margin_m`` (wheels spin: their 32-gon
    outline moves by < 0.5 mm; ``tests/test_lidar.py`` checks that every robot return of full
    scans of moving teams lies inside its link's box).
    """
    return _link_bounds(str(BODY_URDFS[body]), margin_m)


@cache
def _link_bounds(urdf: str, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`robot_link_bounds` of the URDF file ``urdf``, measured once per file."""
    c = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(
            urdf,
            [0, 0, WHEEL_RADIUS_M],
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=c,
        )
        base = np.array(p.getBasePositionAndOrientation(body, physicsClientId=c)[0])
        boxes = [
            p.getAABB(body, link, physicsClientId=c)
            for link in range(-1, p.getNumJoints(body, physicsClientId=c))
        ]
    finally:
        p.disconnect(physicsClientId=c)
    lo = np.array([b[0] for b in boxes]) - base - margin_m
    hi = np.array([b[1] for b in boxes]) - base + margin_m
    return lo, hi


def drive_wheels(client: int, body: int, left_rad_s: float, right_rad_s: float) -> None:
    """Command one P3-DX's wheel joints to ``left_rad_s``, ``right_rad_s`` rad/s (velocity
    control, at most ``WHEEL_MAX_TORQUE_NM`` each)."""
    p.setJointMotorControlArray(
        body,
        [LEFT_WHEEL, RIGHT_WHEEL],
        p.VELOCITY_CONTROL,
        targetVelocities=[left_rad_s, right_rad_s],
        forces=[WHEEL_MAX_TORQUE_NM] * 2,
        physicsClientId=client,
    )


class World:
    """Owns one pybullet client. ``build()`` (re)creates the scene; ``close()`` is idempotent."""

    def __init__(
        self,
        dt: float = 0.05,
        physics_hz: float = PHYSICS_HZ,
        landmark_body: str = "robot",
        solver_iterations: int = SOLVER_ITERATIONS,
    ):
        if landmark_body not in BODY_URDFS:
            raise ValueError(
                f"landmark_body must be one of {sorted(BODY_URDFS)}, got {landmark_body!r}"
            )
        self.landmark_body = landmark_body  # what fixed robots look like: "robot" or "beacon"
        if not (physics_hz > 0 and int(solver_iterations) == solver_iterations >= 1):
            raise ValueError(
                "physics_hz must be positive and solver_iterations a positive integer, got "
                f"{physics_hz!r} and {solver_iterations!r}"
            )
        self.dt = dt
        self.substeps = max(1, int(round(physics_hz * dt)))
        self.physics_dt = dt / self.substeps
        self.solver_iterations = int(solver_iterations)
        self.client = p.connect(p.DIRECT)
        self.robots: list[int] = []
        self.kinds: list[str] = []  # per robot: "robot" or "beacon" (a key of BODY_URDFS)
        self._boxes_for, self._boxes = None, None  # culling boxes of the shapes in self.kinds
        self.ground = -1
        self.settle_substeps = max(1, int(round(SETTLE_S / self.physics_dt)))

    def build(self, positions: np.ndarray, headings: np.ndarray, fixed: np.ndarray) -> None:
        """Reset the simulation and place one robot per row of ``positions (N, 2)`` m, ``headings (N,)`` rad.

        Robots with ``fixed[i]`` have a fixed base (landmarks never move) and are ``landmark_body``.
        """
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.physics_dt,
            numSubSteps=0,
            numSolverIterations=self.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        self.ground = p.createMultiBody(0, plane, physicsClientId=c)
        p.changeDynamics(self.ground, -1, lateralFriction=1.0, physicsClientId=c)
        self.robots = []
        self.kinds = [self.landmark_body if f else "robot" for f in fixed]
        for (x, y), th, fix, kind in zip(positions, headings, fixed, self.kinds, strict=True):
            body = p.loadURDF(
                str(BODY_URDFS[kind]),
                [float(x), float(y), WHEEL_RADIUS_M],
                p.getQuaternionFromEuler([0, 0, float(th)]),
                useFixedBase=bool(fix),
                flags=p.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=c,
            )
            for wheel in (LEFT_WHEEL, RIGHT_WHEEL):
                p.changeDynamics(body, wheel, lateralFriction=1.0, physicsClientId=c)
            self.robots.append(body)
        # getBasePositionAndOrientation reports the centre of mass; keep its offset (3,) m in the
        # axle frame, per robot (robot and beacon URDFs may place it differently)
        self.com_offsets = np.array(
            [p.getDynamicsInfo(b, -1, physicsClientId=c)[3] for b in self.robots]
        ).reshape(-1, 3)
        self.set_wheel_speeds(np.zeros((len(self.robots), 2)))
        for _ in range(self.settle_substeps):  # let the robots come to rest on wheels and caster
            p.stepSimulation(physicsClientId=c)

    def set_wheel_speeds(self, wheel_mps: np.ndarray) -> None:
        """Command wheel rim speeds ``(N, 2)`` ``[u_L, u_R]`` in m/s."""
        omega = np.asarray(wheel_mps, dtype=float) / WHEEL_RADIUS_M
        for body, (wl, wr) in zip(self.robots, omega, strict=True):
            drive_wheels(self.client, body, wl, wr)

    def place(self, k: int, x: float, y: float, heading: float) -> None:
        """Move robot ``k`` to axle centre ``(x, y)`` m, heading rad, at rest (a robot joining
        the team, or one taken out of it)."""
        c, s = np.cos(heading), np.sin(heading)
        ox, oy, oz = self.com_offsets[k]
        com = [x + c * ox - s * oy, y + s * ox + c * oy, WHEEL_RADIUS_M + oz]
        q = p.getQuaternionFromEuler([0, 0, float(heading)])
        body = self.robots[k]
        p.resetBasePositionAndOrientation(body, com, q, physicsClientId=self.client)
        p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        for joint in range(p.getNumJoints(body, physicsClientId=self.client)):
            p.resetJointState(body, joint, 0.0, 0.0, physicsClientId=self.client)

    def step(self) -> None:
        """Advance one control period."""
        for _ in range(self.substeps):
            p.stepSimulation(physicsClientId=self.client)

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Axle-centre positions ``(N, 2)`` m and headings ``(N,)`` rad (yaw, wrapped to (-pi, pi])."""
        pos = np.empty((len(self.robots), 2))
        yaw = np.empty(len(self.robots))
        for k, body in enumerate(self.robots):
            xyz, q = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
            pos[k] = xyz[:2]
            # yaw of a quaternion (x, y, z, w)
            yaw[k] = np.arctan2(2 * (q[3] * q[2] + q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
        c, s = np.cos(yaw), np.sin(yaw)
        ox, oy = self.com_offsets[:, 0], self.com_offsets[:, 1]
        pos[:, 0] -= c * ox - s * oy
        pos[:, 1] -= s * ox + c * oy
        return pos, yaw

    def body_boxes(self):
        """Oriented bounding boxes of all robots (:class:`~bulletform.sim.lidar.BodyBoxes`), for culling."""
        from bulletform.sim.lidar import BodyBoxes

        n = len(self.robots)
        centres = np.empty((n, 3))
        rot = np.empty((n, 3, 3))
        for k, body in enumerate(self.robots):
            xyz, q = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
            centres[k] = xyz
            rot[k] = np.reshape(p.getMatrixFromQuaternion(q), (3, 3))
        lo, hi, part_lo, part_hi, inner, outer = self._shape_boxes()
        return BodyBoxes(centres, rot, lo, hi, part_lo, part_hi, inner, outer)

    def _shape_boxes(self):
        """``lo, hi, part_lo, part_hi, inner, outer`` of the robots' shapes: boxes shared when all
        robots have one shape, else per robot (shorter part lists padded by repeating a part); the
        P3-DX links' inner and outer shapes (first in every body) in the bases' centre-of-mass
        frame, which must then be one for all bodies. Fixed by ``build()``."""
        key = tuple(self.kinds)
        if self._boxes_for != key:
            offsets = {tuple(o) for o in self.com_offsets}
            if len(offsets) > 1:
                raise ValueError(
                    "the LIDAR's link shapes need every body's base centre of mass at the same"
                    f" place in its link frame; these URDFs put it at {sorted(offsets)} m"
                )
            kinds = sorted(set(key))
            if len(kinds) <= 1:
                part_lo, part_hi = robot_link_bounds(body=kinds[0] if kinds else "robot")
                self._boxes = (part_lo.min(axis=0), part_hi.max(axis=0), part_lo, part_hi)
            else:
                bounds = {k: robot_link_bounds(body=k) for k in kinds}
                parts = max(len(lo) for lo, _ in bounds.values())
                pad = lambda a: np.concatenate([a, np.repeat(a[:1], parts - len(a), axis=0)])  # noqa: E731
                part_lo = np.stack([pad(bounds[k][0]) for k in key])
                part_hi = np.stack([pad(bounds[k][1]) for k in key])
                self._boxes = (part_lo.min(axis=1), part_hi.max(axis=1), part_lo, part_hi)
            parts = part_lo.shape[-2]
            com = offsets.pop() if offsets else (0.0, 0.0, 0.0)
            shapes = (
                in_com_frame((s + (None,) * parts)[:parts], com) for s in (P3DX_INNER, P3DX_OUTER)
            )
            self._boxes = (*self._boxes, *shapes)
            self._boxes_for = key
        return self._boxes

    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:
                pass
        self.client = None

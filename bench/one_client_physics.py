"""Does one pybullet client step K worlds' physics faster than K clients? (issue 57, the native
vector env). K worlds of N P3-DXs driving at 0.2 m/s on the same random starts, stepped one
control period (``World.substeps`` physics steps) at a time: as K ``World`` clients in turn, and
as one client holding all K·N robots on one ground plane, each world's robots in a collision
group of their own (``setCollisionFilterGroupMask``: they collide with their world and the
ground only, so the worlds can overlap at the origin and keep their arithmetic). Prints the
median milliseconds per vector step of each, interleaved rounds.

    python bench/one_client_physics.py --worlds 16 --num-robots 5
"""

import argparse
import time

import numpy as np
import pybullet as p

from bulletform.machine import cpu_isa, cpu_model
from bulletform.sim.world import (
    LEFT_WHEEL,
    PHYSICS_HZ,
    RIGHT_WHEEL,
    ROBOT_URDF,
    SOLVER_ITERATIONS,
    WHEEL_RADIUS_M,
    World,
    drive_wheels,
)

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--worlds", type=int, default=16, help="K worlds (at most 30; default 16)")
ap.add_argument("--num-robots", type=int, default=5, help="robots per world (default 5)")
ap.add_argument("--rounds", type=int, default=30, help="timed rounds (default 30)")
args = ap.parse_args()
if not 1 <= args.worlds <= 30:
    raise SystemExit("--worlds must be 1..30 (one collision-group bit per world, bit 0 the ground)")

K, N = args.worlds, args.num_robots
rng = np.random.default_rng(0)
starts = [(rng.uniform(-3, 3, (N, 2)), rng.uniform(-np.pi, np.pi, N)) for _ in range(K)]
speed = 0.2 / WHEEL_RADIUS_M  # rad/s of both wheels

worlds = [World() for _ in range(K)]
for w, (pos, head) in zip(worlds, starts, strict=True):
    w.build(pos, head, np.zeros(N, bool))
    w.set_wheel_speeds(np.full((N, 2), 0.2))

one = p.connect(p.DIRECT)
substeps = worlds[0].substeps
p.setGravity(0, 0, -9.81, physicsClientId=one)
p.setPhysicsEngineParameter(
    fixedTimeStep=1 / PHYSICS_HZ,
    numSubSteps=0,
    numSolverIterations=SOLVER_ITERATIONS,
    deterministicOverlappingPairs=1,
    physicsClientId=one,
)
plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=one)
ground = p.createMultiBody(0, plane, physicsClientId=one)
p.changeDynamics(ground, -1, lateralFriction=1.0, physicsClientId=one)
for k, (pos, head) in enumerate(starts):
    group = 1 << (k + 1)
    for (x, y), th in zip(pos, head, strict=True):
        body = p.loadURDF(
            str(ROBOT_URDF),
            [float(x), float(y), WHEEL_RADIUS_M],
            p.getQuaternionFromEuler([0, 0, float(th)]),
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=one,
        )
        for link in range(-1, p.getNumJoints(body, physicsClientId=one)):
            p.setCollisionFilterGroupMask(body, link, group, group | 1, physicsClientId=one)
        for wheel in (LEFT_WHEEL, RIGHT_WHEEL):
            p.changeDynamics(body, wheel, lateralFriction=1.0, physicsClientId=one)
        drive_wheels(one, body, speed, speed)
for _ in range(worlds[0].settle_substeps):
    p.stepSimulation(physicsClientId=one)


def separate():
    for w in worlds:
        w.step()


def shared():
    for _ in range(substeps):
        p.stepSimulation(physicsClientId=one)


times = {"K clients": [], "one client": []}
for _ in range(args.rounds):
    for name, fn in (("K clients", separate), ("one client", shared)):
        t = time.perf_counter()
        fn()
        times[name].append(time.perf_counter() - t)
print(f"{cpu_model()} ({cpu_isa()}), K = {K} worlds of N = {N}, {substeps} physics steps a period")
for name, ts in times.items():
    ms = 1e3 * float(np.median(ts))
    print(f"{name:>10}: {ms:.2f} ms per vector step ({ms / K:.3f} ms a world)")
# both drive: their robots' speeds after the rounds (m/s), as a check that neither is idle
shared_v = [
    p.getBaseVelocity(b, physicsClientId=one)[0] for b in range(ground + 1, ground + 1 + K * N)
]
own_v = [p.getBaseVelocity(b, physicsClientId=w.client)[0] for w in worlds for b in w.robots]
for name, v in (("K clients", own_v), ("one client", shared_v)):
    print(f"{name:>10}: median robot speed {np.median(np.linalg.norm(v, axis=1)):.3f} m/s")

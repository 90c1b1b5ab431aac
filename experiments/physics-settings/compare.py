"""Physics settings compared (urdf/README.md, "Physics settings"): one markdown row per setting.

    python experiments/physics-settings/compare.py 240/50 120/20 ...

Each row: the four drives of ``tests/test_robot.py`` (error after 2 s against eq. (1), cm /
degrees; straight, in place, arc left, arc right), the creep of three robots standing 10 s with
zero wheel speeds (largest |heading change| in degrees, |position change| in mm), and the median
time of ``World.step`` in the expert's 9-robot loop (200 steps from seeds 0, 1, 2; ms per 0.05 s
step, this machine's load included). The solver iterations are set through pybullet directly, so
the script also runs on checkouts whose ``World`` has no ``solver_iterations`` keyword; point
``PYTHONPATH`` at a checkout to measure its URDFs.
"""

import sys
import time

import numpy as np

from bulletform.envs import FormationEnv
from bulletform.kinematics import integrate
from bulletform.sim import world as W

DRIVES = [(0.8, 0.8), (-0.5, 0.5), (0.4, 0.9), (1.2, 0.6)]


REAL_SET = W.p.setPhysicsEngineParameter


def with_iterations(iterations: int) -> None:
    """Make every World's setPhysicsEngineParameter call also set the solver iterations."""

    def patched(*args, **kwargs):
        if "fixedTimeStep" in kwargs:
            kwargs["numSolverIterations"] = iterations
        return REAL_SET(*args, **kwargs)

    W.p.setPhysicsEngineParameter = patched


def drives(hz: float) -> list[tuple[float, float]]:
    out = []
    for wheels in DRIVES:
        world = W.World(dt=0.05, physics_hz=hz)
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
        finally:
            world.close()
        model = integrate(start, np.array(wheels), 2.0, dt=1e-3)
        heading = abs(np.angle(np.exp(1j * (yaw[0] - model[2]))))
        out.append((100 * np.linalg.norm(pos[0] - model[:2]), np.degrees(heading)))
    return out


def creep(hz: float) -> tuple[float, float]:
    world = W.World(dt=0.05, physics_hz=hz)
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
    turn = np.degrees(np.abs(np.angle(np.exp(1j * (y1 - y0)))))
    return float(turn.max()), float(1e3 * np.linalg.norm(p1 - p0, axis=1).max())


def physics_ms(hz: float) -> float:
    spent = []
    for seed in range(3):
        env = FormationEnv(num_robots=9, observe=False, physics_hz=hz)
        try:
            _, info = env.reset(seed=seed)
            step, total = env.world.step, [0.0]

            def timed():
                t = time.perf_counter()
                step()
                total[0] += time.perf_counter() - t

            env.world.step = timed
            for _ in range(200):
                _, _, _, _, info = env.step(info["expert_action"])
            spent.append(1e3 * total[0] / 200)
        finally:
            env.close()
    return float(np.median(spent))


def main(settings: list[str]) -> None:
    print(
        "| Hz | iterations | straight | in place | arc left | arc right | creep 10 s, deg / mm | physics ms / step |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for s in settings:
        hz, iterations = float(s.split("/")[0]), int(s.split("/")[1])
        with_iterations(iterations)
        d = " | ".join(f"{a:.1f} / {b:.1f}" for a, b in drives(hz))
        turn, shift = creep(hz)
        print(
            f"| {hz:g} | {iterations} | {d} | {turn:.2f} / {shift:.2f} | {physics_ms(hz):.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:])

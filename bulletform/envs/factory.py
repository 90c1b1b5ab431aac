"""``make_env``: a task's environment class by task name (no Gymnasium wrappers)."""

from __future__ import annotations

from bulletform.envs.circle import CircleFormationEnv
from bulletform.envs.formation import FormationEnv
from bulletform.envs.line import LineFormationEnv


def make_env(task: str, num_robots: int | None = None, observe: bool = True, **kwargs):
    """Construct the task's environment class directly (no wrappers; truncation is the caller's)."""
    if task == "triangulation":
        return FormationEnv(
            num_robots=5 if num_robots is None else num_robots, observe=observe, **kwargs
        )
    if num_robots is not None and task == "line" and num_robots != 7:
        raise ValueError("the line task has a fixed team of 5 mobile + 2 landmark robots")
    if num_robots is not None and task == "circle" and num_robots != 7:
        raise ValueError("the circle task has a fixed team of 6 mobile + 1 landmark robots")
    if task == "line":
        return LineFormationEnv(observe=observe, **kwargs)
    if task == "circle":
        return CircleFormationEnv(observe=observe, **kwargs)
    raise ValueError(f"unknown task {task!r}; choose triangulation, line or circle")

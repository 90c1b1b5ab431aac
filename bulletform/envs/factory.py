"""``make_env``: a task's environment class by task name (no Gymnasium wrappers)."""

from __future__ import annotations

from bulletform.envs.circle import CircleFormationEnv
from bulletform.envs.formation import FormationEnv
from bulletform.envs.line import LineFormationEnv
from bulletform.tasks import task_class, team_size_of

ENV_CLASSES = {
    "triangulation": FormationEnv,
    "line": LineFormationEnv,
    "circle": CircleFormationEnv,
}


def make_env(task: str, num_robots: int | None = None, observe: bool | str = True, **kwargs):
    """Construct the task's environment class directly (no wrappers; truncation is the caller's).
    ``num_robots``: the team of a task of any size (default 5); a fixed team refuses another."""
    task_class(task)  # an unknown task is refused, naming the tasks
    team_size_of(task, num_robots)
    if task_class(task).team_size is None:
        kwargs["num_robots"] = 5 if num_robots is None else num_robots
    return ENV_CLASSES[task](observe=observe, **kwargs)

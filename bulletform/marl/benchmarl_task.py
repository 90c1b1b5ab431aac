"""The formation tasks as a BenchMARL task (the ``marl`` extra), so that BenchMARL's algorithms
(IPPO, MAPPO, ...) and models run on them::

    from benchmarl.algorithms import IppoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import CnnConfig
    from bulletform.marl.benchmarl_task import BulletformTask

    task = BulletformTask.TRIANGULATION.get_task(config={"num_robots": 5, "max_steps": 400})
    Experiment(task=task, algorithm_config=IppoConfig.get_from_yaml(),
               model_config=CnnConfig.get_from_yaml(), critic_model_config=CnnConfig.get_from_yaml(),
               seed=0, config=ExperimentConfig.get_from_yaml()).run()

The env is :func:`~bulletform.marl.torchrl_env.make_torchrl_env` (group ``robots``) with each
robot's map given a channel axis, ``(100, 100, 1)``, as BenchMARL's CNN takes images; the GSO
row goes in beside it as a vector. ``config``: ``num_robots``, ``max_steps`` (default 1200) and
any env keyword (``reward="robot"`` gives each robot its own reward).
"""

from __future__ import annotations

from benchmarl.environments.common import Task, TaskClass
from torchrl.envs import UnsqueezeTransform

from bulletform.marl.torchrl_env import GROUP, make_torchrl_env


class FormationTaskClass(TaskClass):
    """BenchMARL's view of one formation task (``name`` ``TRIANGULATION``, ``LINE``, ``CIRCLE``)."""

    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        """One world (batch ``[]``): BenchMARL stacks ``num_envs`` of them itself."""
        config = dict(self.config)

        def make():
            env = make_torchrl_env(self.name.lower(), **config)
            if seed is not None:
                env.set_seed(seed)
            return env.to(device)

        return make

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def max_steps(self, env) -> int:
        return int(self.config.get("max_steps", 1200))

    def has_render(self, env) -> bool:
        return False

    def group_map(self, env) -> dict[str, list[str]]:
        agents = env.full_action_spec[GROUP, "action"].shape[-2]
        return {GROUP: [f"robot_{i}" for i in range(agents)]}

    def _only(self, env, key: str):
        spec = env.observation_spec.clone()
        for k in list(spec[GROUP].keys()):
            if k != key:
                del spec[GROUP][k]
        return spec

    def observation_spec(self, env):
        return self._only(env, "observation")

    def info_spec(self, env):
        return self._only(env, "info")

    def state_spec(self, env):
        return None

    def action_mask_spec(self, env):
        return None

    def action_spec(self, env):
        return env.full_action_spec

    def get_env_transforms(self, env) -> list:
        occupancy = (GROUP, "observation", "occupancy")
        return [UnsqueezeTransform(dim=-1, in_keys=[occupancy], out_keys=[occupancy])]

    @staticmethod
    def env_name() -> str:
        return "bulletform"


class BulletformTask(Task):
    """The formation tasks; ``get_task(config={...})`` (there are no YAML files)."""

    TRIANGULATION = None
    LINE = None
    CIRCLE = None

    @staticmethod
    def associated_class():
        return FormationTaskClass

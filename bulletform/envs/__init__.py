"""Gymnasium environments: one base class owning the pybullet lifecycle, one module per task."""

from bulletform.envs.base import FormationEnvBase
from bulletform.envs.circle import CircleFormationEnv
from bulletform.envs.formation import FormationEnv
from bulletform.envs.line import LineFormationEnv

__all__ = ["FormationEnvBase", "FormationEnv", "LineFormationEnv", "CircleFormationEnv"]

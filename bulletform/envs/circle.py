"""``bulletform/CircleFormation-v0``: 6 mobile robots in a regular hexagon around a landmark."""

from __future__ import annotations

from bulletform.constants import D_STAR_M
from bulletform.envs.base import FormationEnvBase
from bulletform.tasks import Circle


class CircleFormationEnv(FormationEnvBase):
    """Circle formation (paper section 4.6, eq. 9 with K_l = 10, K_c = 1).

    Robots 0..5 are mobile, robot 6 is a stationary landmark at the origin. Target: a regular
    hexagon of radius ``d_star`` (2 m) around it; ``formation_error`` is the mean over the six
    radial distances (target d*) and the six consecutive chords by angle (target d*), over d*.
    Spaces, start, info and arguments as in :class:`~bulletform.envs.formation.FormationEnv`.
    With the paper's ``landmark_body="robot"`` the landmark looks like any other robot to LIDAR,
    so a learned policy cannot tell which neighbour to circle; the shipped circle policy was
    trained with ``landmark_body="beacon"`` (docs/experiments.md, "Circle").
    """

    def __init__(self, d_star: float = D_STAR_M, num_mobile: int = 6, **common):
        super().__init__(Circle(num_mobile, d_star), **common)

"""``bulletform/LineFormation-v0``: 5 mobile robots equally spaced between two landmarks 14 m apart."""

from __future__ import annotations

from bulletform.constants import D_STAR_M
from bulletform.envs.base import FormationEnvBase
from bulletform.tasks import Line


class LineFormationEnv(FormationEnvBase):
    """Line formation (paper section 4.6).

    Robots 0..4 are mobile; robots 5 and 6 are stationary landmarks at (-7, 0) and (7, 0) m
    (fixed bases; their actions are ignored; ``info["landmark_mask"]`` flags them). Target:
    mobile robots equally spaced on the segment, i.e. consecutive robots along the line
    14/6 = 2.33 m apart; ``formation_error`` is the mean deviation of those six distances
    divided by 2.33 m. The expert is :class:`~bulletform.experts.LineExpert` (chain Laplacian).
    Spaces, start, info and arguments as in :class:`~bulletform.envs.formation.FormationEnv`
    (no ``num_robots``: the team is fixed at 5 + 2; ``length`` sets the landmark distance).
    """

    def __init__(
        self, d_star: float = D_STAR_M, num_mobile: int = 5, length: float = 14.0, **common
    ):
        super().__init__(Line(num_mobile, d_star, length), **common)

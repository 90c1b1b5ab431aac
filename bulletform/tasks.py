"""The three formation tasks: landmarks, target edge sets, formation error and expert (paper 4.3, 4.6).

``formation_error(positions)`` is ``E_g / d_ref``: the mean over the task's target edges of
``| |p_i - p_j| - target_ij |`` divided by the task's reference length ``d_ref``.
"""

from __future__ import annotations

import numpy as np

from bulletform.constants import D_STAR_M, TRIANGULATION_EXPERTS
from bulletform.experts import (
    CircleExpert,
    LatticeExpert,
    LineExpert,
    TriangulationExpert,
    check_team,
    line_chain,
)
from bulletform.graph import gabriel_edges


def edge_error(positions: np.ndarray, edges: np.ndarray, targets: np.ndarray | float) -> np.ndarray:
    """``E_ij = | |p_i - p_j| - target |`` for each edge ``(E, 2)``; metres."""
    p = np.asarray(positions, dtype=float)
    d = np.linalg.norm(p[edges[:, 0]] - p[edges[:, 1]], axis=1)
    return np.abs(d - targets)


class Task:
    """Base: ``num_mobile`` mobile robots plus fixed ``landmarks (L, 2)``; landmarks come last."""

    name = "task"
    team_size: int | None = None
    """the fixed team (mobile robots and landmarks) of a task with landmarks; None = any N ≥ 2"""
    teachers: tuple[str, ...] = ("paper",)
    """the experts a run may imitate (``expert`` keyword of env and trainer)"""
    modular_baseline: bool = False
    """whether :mod:`bulletform.modular` (eq. (7) on detected neighbours) forms this task"""

    def __init__(self, num_mobile: int, d_star: float = D_STAR_M):
        self.num_mobile = num_mobile
        self.d_star = d_star
        self.landmarks = np.zeros((0, 2))

    @property
    def num_robots(self) -> int:
        return self.num_mobile + len(self.landmarks)

    @property
    def landmark_mask(self) -> np.ndarray:
        return np.arange(self.num_robots) >= self.num_mobile

    @property
    def reference_length(self) -> float:
        return self.d_star

    def target_edges(
        self, positions: np.ndarray, gabriel: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Target edges ``(E, 2)`` and lengths ``(E,)`` m; ``gabriel`` reuses already computed Gabriel edges."""
        raise NotImplementedError

    def formation_error(self, positions: np.ndarray, gabriel: np.ndarray | None = None) -> float:
        p = check_team(positions)
        edges, targets = self.target_edges(p, gabriel)
        return float(np.mean(edge_error(p, edges, targets)) / self.reference_length)

    def robot_errors(self, positions: np.ndarray, gabriel: np.ndarray | None = None) -> np.ndarray:
        """``(N,)``: each robot's share of the formation error, the mean of ``E_ij`` over the
        target edges it is an end of, divided by the reference length (0 for a robot on none)."""
        p = check_team(positions)
        edges, targets = self.target_edges(p, gabriel)
        err = edge_error(p, edges, targets) / self.reference_length
        n = len(p)
        total = np.bincount(edges.ravel(), np.repeat(err, 2), minlength=n) if len(edges) else 0.0
        count = np.bincount(edges.ravel(), minlength=n) if len(edges) else np.zeros(n)
        return np.where(count > 0, total / np.maximum(count, 1), 0.0)

    def make_expert(self, max_wheel_speed: float):
        raise NotImplementedError


SWITCH_ABOVE = 9
"""the "switched" teacher is eq. (7) for teams of up to this many mobile robots (the paper's range,
where the paper's teacher and policy work) and the lattice expert above (eq. (7) stalls there)"""


class Triangulation(Task):
    """Every Gabriel-graph edge at ``d_star``; ``expert`` "lattice" (:class:`LatticeExpert`),
    "paper" (eq. (7), :class:`TriangulationExpert`) or "switched" (eq. (7) up to
    :data:`SWITCH_ABOVE` mobile robots, the lattice expert above)."""

    name = "triangulation"
    teachers = TRIANGULATION_EXPERTS
    modular_baseline = True

    def __init__(self, num_mobile: int, d_star: float = D_STAR_M, expert: str = "paper"):
        if expert not in TRIANGULATION_EXPERTS:
            raise ValueError(f"expert must be one of {TRIANGULATION_EXPERTS}, got {expert!r}")
        super().__init__(num_mobile, d_star)
        self.expert = expert

    def target_edges(self, positions, gabriel=None):
        e = gabriel_edges(positions) if gabriel is None else gabriel
        return e, np.full(len(e), self.d_star)

    def make_expert(self, max_wheel_speed):
        if self.expert == "lattice" or (
            self.expert == "switched" and self.num_mobile > SWITCH_ABOVE
        ):
            return LatticeExpert(self.d_star, max_wheel_speed)
        return TriangulationExpert(self.d_star, max_wheel_speed)


class Line(Task):
    """Mobile robots equally spaced between two landmarks ``length`` m apart (paper: 5 robots, 14 m).

    Target edges: consecutive robots along the line (landmarks at the ends), each at
    ``length / (num_mobile + 1)``; that spacing is the reference length.
    """

    name = "line"
    team_size = 7

    def __init__(self, num_mobile: int = 5, d_star: float = D_STAR_M, length: float = 14.0):
        super().__init__(num_mobile, d_star)
        self.length = length
        self.landmarks = np.array([[-length / 2, 0.0], [length / 2, 0.0]])

    @property
    def reference_length(self):
        return self.length / (self.num_mobile + 1)

    def target_edges(self, positions, gabriel=None):
        chain = line_chain(positions, self.landmark_mask)
        e = np.stack([chain[:-1], chain[1:]], axis=1)
        return e, np.full(len(e), self.reference_length)

    def make_expert(self, max_wheel_speed):
        return LineExpert(max_wheel_speed=max_wheel_speed)


class Circle(Task):
    """Regular ``num_mobile``-gon of radius ``d_star`` around one landmark at the origin (paper eq. 9).

    Target edges: each mobile robot to the centre (radius d*) and consecutive robots by angle
    around the centre (chord ``2 d* sin(pi/M)``, = d* for M = 6).
    """

    name = "circle"
    team_size = 7

    def __init__(self, num_mobile: int = 6, d_star: float = D_STAR_M):
        super().__init__(num_mobile, d_star)
        self.landmarks = np.zeros((1, 2))

    def target_edges(self, positions, gabriel=None):
        p = np.asarray(positions, dtype=float)
        centre_idx = self.num_mobile
        mobile = np.arange(self.num_mobile)
        rel = p[mobile] - p[centre_idx]
        order = mobile[np.argsort(np.arctan2(rel[:, 1], rel[:, 0]), kind="stable")]
        radial = np.stack([mobile, np.full(self.num_mobile, centre_idx)], axis=1)
        ring = np.stack([order, np.roll(order, -1)], axis=1)
        chord = 2 * self.d_star * np.sin(np.pi / self.num_mobile)
        targets = np.concatenate([np.full(len(radial), self.d_star), np.full(len(ring), chord)])
        return np.concatenate([radial, ring]), targets

    def make_expert(self, max_wheel_speed):
        return CircleExpert(self.d_star, max_wheel_speed=max_wheel_speed)


TASKS: dict[str, type[Task]] = {"triangulation": Triangulation, "line": Line, "circle": Circle}


def task_class(name: str) -> type[Task]:
    """The :class:`Task` subclass of a task name; ``ValueError`` listing the tasks otherwise."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose {', '.join(TASKS)}")
    return TASKS[name]


def team_size_of(name: str, num_robots: int | None) -> int | None:
    """The team an env of task ``name`` has: its fixed team, or ``num_robots`` for a task of any
    size (None: the env's default). ``ValueError`` if ``num_robots`` asks a fixed team for
    another size."""
    fixed = task_class(name).team_size
    if fixed is not None and num_robots is not None and num_robots != fixed:
        raise ValueError(f"the {name} task has a fixed team of {fixed} robots, not {num_robots}")
    return num_robots if fixed is None else fixed

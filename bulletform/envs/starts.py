"""Random starts: the disc a team starts in and rejection sampling of positions in it (pure numpy)."""

from __future__ import annotations

import numpy as np

from bulletform.constants import MIN_START_SEPARATION_M, START_DENSITY_ROBOTS, START_RADIUS_M


def start_radius_for(num_robots: int, radius: float = START_RADIUS_M) -> float:
    """Radius (m) of the random-start disc: ``radius`` (the paper's 5 m) up to
    ``START_DENSITY_ROBOTS`` (20) robots, above that ``radius * sqrt(N / 20)``, which keeps the
    density of 20 robots in 5 m."""
    return radius * float(np.sqrt(max(num_robots, START_DENSITY_ROBOTS) / START_DENSITY_ROBOTS))


def max_packable(radius: float, min_sep: float) -> int:
    """An upper bound on how many points at least ``min_sep`` m apart fit in a disc of ``radius`` m:
    their disjoint discs of radius ``min_sep / 2`` lie in the disc of radius ``radius + min_sep / 2``."""
    return int(((2 * radius + min_sep) / min_sep) ** 2)


def sample_start(
    rng: np.random.Generator,
    num: int,
    radius: float,
    min_sep: float,
    fixed: np.ndarray | None = None,
    max_tries: int = 100_000,
) -> np.ndarray:
    """``num`` positions uniform in a disc of ``radius`` m, pairwise (and from ``fixed``) at least ``min_sep`` m apart.

    Rejection sampling, one candidate ``(r, angle)`` draw at a time; a team beyond the packing
    bound (:func:`max_packable`), or one not placed within ``max_tries`` candidates, raises
    ``ValueError`` naming N, the radius and the spacing.
    """
    fixed = np.zeros((0, 2)) if fixed is None else np.asarray(fixed, dtype=float).reshape(-1, 2)
    total = num + len(fixed)

    def cannot(why: str) -> ValueError:
        return ValueError(
            f"cannot place N = {total} robots ({num} random) {min_sep} m apart in a disc of "
            f"radius {radius} m: {why}; increase start_radius"
        )

    if total > max_packable(radius, min_sep):
        raise cannot(f"at most {max_packable(radius, min_sep)} fit")
    placed = np.empty((total, 2))
    placed[: len(fixed)] = fixed
    count = len(fixed)
    min_sep2 = min_sep * min_sep
    tries = 0
    while count < total:
        tries += 1
        if tries > max_tries:
            raise cannot(f"no placement found in {max_tries} tries")
        r = radius * np.sqrt(rng.random())
        a = 2 * np.pi * rng.random()
        q = np.array([r * np.cos(a), r * np.sin(a)])
        d2 = np.sum((placed[:count] - q) ** 2, axis=1)
        if count == 0 or d2.min() >= min_sep2:
            placed[count] = q
            count += 1
    return placed[len(fixed) :].copy()


def draw_start(rng: np.random.Generator, task, radius: float, pos=None, head=None):
    """A start of ``task`` (a :class:`~bulletform.tasks.Task`): positions ``(N, 2)`` m (its mobile
    robots by :func:`sample_start` in a disc of ``radius`` m, then its landmarks) and headings
    ``(N,)`` rad, uniform; ``pos`` / ``head`` given are kept. Positions are drawn first."""
    if pos is None:
        fixed = task.landmarks
        mobile = sample_start(rng, task.num_mobile, radius, MIN_START_SEPARATION_M, fixed=fixed)
        pos = np.concatenate([mobile, fixed])
    if head is None:
        head = rng.uniform(0.0, 2 * np.pi, task.num_robots)
    return pos, head

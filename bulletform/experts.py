"""Expert controllers (paper section 3.3.1 and 4.6, and the lattice teacher for large teams). Pure numpy; they use true global positions.

Each expert maps ``positions (N, 2)`` m and ``headings (N,)`` rad to normalised wheel speeds
``(N, 2)`` in [-1, 1]: a single-integrator law gives v_i (m/s), the look-ahead transform of
eq. (8) turns it into wheel speeds, which are saturated at ``max_wheel_speed`` keeping their ratio.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bulletform.constants import D_STAR_M, MAX_WHEEL_SPEED_MPS, WHEEL_SEPARATION_M
from bulletform.graph import gabriel_edges
from bulletform.kinematics import lookahead_transform, saturate_wheel_speeds
from bulletform.lattice import fit_patch, lattice_patch


def check_team(positions: np.ndarray, headings: np.ndarray | None = None) -> np.ndarray:
    """Validate a team's positions ``(N, 2)``: N >= 2, finite, no two robots at the same point."""
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"positions must have shape (N, 2), got {p.shape}")
    if len(p) < 2:
        raise ValueError(f"a team needs at least 2 robots, got {len(p)}")
    if not np.all(np.isfinite(p)):
        raise ValueError("positions contain NaN or inf")
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    if np.min(d) < 1e-9:
        raise ValueError("two robots are at the same position")
    if headings is not None:
        h = np.asarray(headings, dtype=float)
        if h.shape != (len(p),) or not np.all(np.isfinite(h)):
            raise ValueError(f"headings must be finite with shape ({len(p)},), got {h.shape}")
    return p


def distance_gradient_law(
    positions: np.ndarray, edges: np.ndarray, d_star: float, gain: float
) -> np.ndarray:
    """Paper eq. (7): ``v_i = -K_c sum_j (|p_i-p_j| - d*)/|p_i-p_j| (p_i - p_j)`` over ``edges (E, 2)``; m/s."""
    p = np.asarray(positions, dtype=float)
    v = np.zeros_like(p)
    if len(edges) == 0:
        return v
    i, j = edges[:, 0], edges[:, 1]
    diff = p[i] - p[j]
    dist = np.linalg.norm(diff, axis=1)
    w = ((dist - d_star) / dist)[:, None] * diff
    np.add.at(v, i, -gain * w)
    np.add.at(v, j, gain * w)
    return v


def to_wheel_action(
    velocity: np.ndarray,
    headings: np.ndarray,
    max_wheel_speed: float = MAX_WHEEL_SPEED_MPS,
    l: float = WHEEL_SEPARATION_M,
) -> np.ndarray:
    """Eq. (8) with c = l/2, saturation keeping the wheel-speed ratio, normalised to [-1, 1]; float32 (N, 2)."""
    u = saturate_wheel_speeds(lookahead_transform(velocity, headings, l), max_wheel_speed)
    return (u / max_wheel_speed).astype(np.float32)


@dataclass
class GainSchedule:
    """Adaptive gain of paper section 4.3: ``high`` until the error first drops below ``threshold``, then ``low``.

    The switch latches for the rest of the episode (call ``reset()`` between episodes).
    """

    high: float = 1.0
    low: float = 0.5
    threshold: float = 0.05  # of E_g / d*
    lowered: bool = False

    def __call__(self, formation_error: float) -> float:
        if formation_error < self.threshold:
            self.lowered = True
        return self.low if self.lowered else self.high

    def reset(self) -> None:
        self.lowered = False


class TriangulationExpert:
    """Gradient law of eq. (7) over the Gabriel graph with the adaptive gain K_c (1 → 0.5)."""

    def __init__(
        self,
        d_star: float = D_STAR_M,
        max_wheel_speed: float = MAX_WHEEL_SPEED_MPS,
        gain: GainSchedule | None = None,
    ):
        self.d_star = d_star
        self.max_wheel_speed = max_wheel_speed
        self.gain = gain or GainSchedule()

    def reset(self) -> None:
        self.gain.reset()

    def _team_edges_gain(self, positions, error, gabriel):
        """Checked positions, Gabriel edges (``gabriel`` reused) and K_c for E_g/d* ``error``
        (computed here when None)."""
        p = check_team(positions)
        edges = gabriel_edges(p) if gabriel is None else gabriel
        if error is None:
            d = np.linalg.norm(p[edges[:, 0]] - p[edges[:, 1]], axis=1)
            error = float(np.mean(np.abs(d - self.d_star))) / self.d_star
        return p, edges, self.gain(error)

    def velocity(
        self, positions: np.ndarray, error: float | None = None, gabriel=None
    ) -> np.ndarray:
        """Eq. (7) velocities (N, 2) m/s; ``error`` is E_g/d* (computed here when None); ``gabriel`` reuses edges."""
        p, edges, k = self._team_edges_gain(positions, error, gabriel)
        return distance_gradient_law(p, edges, self.d_star, k)

    def __call__(
        self, positions, headings, landmark_mask=None, error: float | None = None, gabriel=None
    ) -> np.ndarray:
        check_team(positions, headings)
        return to_wheel_action(
            self.velocity(positions, error, gabriel), headings, self.max_wheel_speed
        )


class LatticeExpert(TriangulationExpert):
    """Triangulation teacher that does not stall: eq. (7) over the Gabriel graph plus, for each
    robot, ``K_c lattice_gain (t_i - p_i)`` towards its site ``t_i`` of a triangular-lattice patch
    of spacing d* fitted to the team (:func:`~bulletform.lattice.fit_patch`); same adaptive gain.

    Why: eq. (7) has stable equilibria that are not triangulations, a robot with five or seven
    Gabriel neighbours whose spokes and ring edges pull against each other (``docs/experiments.md``,
    "Why eq. (7) stalls"); on a lattice patch every Gabriel edge is at d*, and the fitted patch
    is where both terms vanish. The patch's angle is kept from one call to the next (the fit
    starts from it), so the sites move smoothly; ``reset()`` forgets it.
    """

    def __init__(
        self,
        d_star: float = D_STAR_M,
        max_wheel_speed: float = MAX_WHEEL_SPEED_MPS,
        gain: GainSchedule | None = None,
        lattice_gain: float = 1.0,
    ):
        if not lattice_gain > 0:
            raise ValueError(f"lattice_gain must be positive, got {lattice_gain!r}")
        super().__init__(d_star, max_wheel_speed, gain)
        self.lattice_gain = lattice_gain
        self._theta: float | None = None
        self._patch = np.zeros((0, 2))

    def reset(self) -> None:
        super().reset()
        self._theta = None

    def targets(self, positions: np.ndarray) -> np.ndarray:
        """Each robot's lattice site ``(N, 2)`` m, fitted to ``positions``; updates the kept angle."""
        return self._fit(check_team(positions))

    def _fit(self, p: np.ndarray) -> np.ndarray:
        if len(self._patch) != len(p):
            self._patch = lattice_patch(len(p), self.d_star)
            self._theta = None
        sites, self._theta = fit_patch(p, self._patch, self._theta)
        return sites

    def velocity(
        self, positions: np.ndarray, error: float | None = None, gabriel=None
    ) -> np.ndarray:
        """Velocities (N, 2) m/s; ``error`` is E_g/d* (computed here when None); ``gabriel`` reuses edges."""
        p, edges, k = self._team_edges_gain(positions, error, gabriel)
        pull = self.lattice_gain * k * (self._fit(p) - p)
        return distance_gradient_law(p, edges, self.d_star, k) + pull


class CircleExpert:
    """Paper eq. (9): eq. (7) among the mobile robots plus ``K_l`` attraction to radius d* around the landmark.

    Mobile robots are the rows where ``landmark_mask`` is False; the (single) landmark is the centre.
    The gains are scaled by ``gain`` (1 → 0.5 once the circle error drops below 5 %).
    """

    def __init__(
        self,
        d_star: float = D_STAR_M,
        k_c: float = 1.0,
        k_l: float = 10.0,
        max_wheel_speed: float = MAX_WHEEL_SPEED_MPS,
        gain: GainSchedule | None = None,
    ):
        self.d_star, self.k_c, self.k_l = d_star, k_c, k_l
        self.max_wheel_speed = max_wheel_speed
        self.gain = gain or GainSchedule()

    def reset(self) -> None:
        self.gain.reset()

    def velocity(self, positions, landmark_mask, error: float, gabriel=None) -> np.ndarray:
        p = check_team(positions)
        mask = np.asarray(landmark_mask, dtype=bool)
        centre = p[mask][0]
        mobile = np.flatnonzero(~mask)
        scale = self.gain(error)
        edges = gabriel_edges(p) if gabriel is None else gabriel
        edges = edges[
            ~mask[edges[:, 0]] & ~mask[edges[:, 1]]
        ]  # the landmark enters via the K_l term
        v = distance_gradient_law(p, edges, self.d_star, self.k_c * scale)
        diff = p[mobile] - centre
        dist = np.linalg.norm(diff, axis=1, keepdims=True)
        v[mobile] += -self.k_l * scale * (dist - self.d_star) / dist * diff
        v[mask] = 0.0
        return v

    def __call__(
        self, positions, headings, landmark_mask, error: float, gabriel=None
    ) -> np.ndarray:
        check_team(positions, headings)
        act = to_wheel_action(
            self.velocity(positions, landmark_mask, error, gabriel), headings, self.max_wheel_speed
        )
        act[np.asarray(landmark_mask, dtype=bool)] = 0.0
        return act


def line_chain(positions: np.ndarray, landmark_mask: np.ndarray) -> np.ndarray:
    """Robot indices ordered along the line: first landmark, mobile robots by projection, last landmark."""
    p = np.asarray(positions, dtype=float)
    mask = np.asarray(landmark_mask, dtype=bool)
    a, b = np.flatnonzero(mask)[:2]
    axis = (p[b] - p[a]) / np.linalg.norm(p[b] - p[a])
    mobile = np.flatnonzero(~mask)
    order = mobile[np.argsort((p[mobile] - p[a]) @ axis, kind="stable")]
    return np.concatenate([[a], order, [b]])


class LineExpert:
    """Chain-Laplacian law for the line task: ``v_k = K (p_{k-1} + p_{k+1} - 2 p_k)`` along :func:`line_chain`.

    Why not eq. (7): the paper says it reused eqs. (7)-(8), but a distance-gradient law over the
    Gabriel graph drives robots towards a 2 m triangular lattice, not a line (see the README). The
    chain Laplacian with the two landmarks as fixed ends is the gradient of the convex energy
    ``1/2 sum_k |p_{k+1} - p_k|^2``, whose unique minimiser is equal spacing on the segment, so
    it converges from any start (for a fixed order; the order by projection is kept at the optimum).
    """

    def __init__(self, gain: float = 1.0, max_wheel_speed: float = MAX_WHEEL_SPEED_MPS):
        self.k = gain
        self.max_wheel_speed = max_wheel_speed

    def reset(self) -> None:
        pass

    def velocity(self, positions, landmark_mask) -> np.ndarray:
        p = check_team(positions)
        chain = line_chain(p, landmark_mask)
        v = np.zeros_like(p)
        inner = chain[1:-1]
        v[inner] = self.k * (p[chain[:-2]] + p[chain[2:]] - 2 * p[inner])
        return v

    def __call__(
        self, positions, headings, landmark_mask, error: float = 0.0, gabriel=None
    ) -> np.ndarray:
        check_team(positions, headings)
        act = to_wheel_action(
            self.velocity(positions, landmark_mask), headings, self.max_wheel_speed
        )
        act[np.asarray(landmark_mask, dtype=bool)] = 0.0
        return act

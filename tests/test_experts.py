"""Experts solve their tasks in the pybullet simulator; task errors and bad input, by hand."""

import numpy as np
import pytest

from bulletform.evaluation.rollout import run_trial
from bulletform.experts import TriangulationExpert, distance_gradient_law
from bulletform.tasks import Circle, Line, Triangulation


def test_gradient_law_by_hand():
    p = np.array([[0.0, 0.0], [3.0, 0.0]])  # 1 m too far apart: attract with weight (3-2)/3
    v = distance_gradient_law(p, np.array([[0, 1]]), 2.0, 1.0)
    np.testing.assert_allclose(v, [[1.0, 0.0], [-1.0, 0.0]])


def test_expert_zero_at_equilateral_triangle():
    p = np.array([[0, 0], [2, 0], [1, np.sqrt(3)]])
    act = TriangulationExpert()(p, np.zeros(3))
    np.testing.assert_allclose(act, 0.0, atol=1e-12)


def test_expert_rejects_bad_input():
    e = TriangulationExpert()
    with pytest.raises(ValueError):
        e(np.zeros((1, 2)), np.zeros(1))
    with pytest.raises(ValueError):
        e(np.array([[0.0, 0.0], [0.0, 0.0]]), np.zeros(2))
    with pytest.raises(ValueError):
        e(np.array([[0.0, np.nan], [1.0, 0.0]]), np.zeros(2))


def test_task_errors_by_hand():
    tri = np.array([[0, 0], [2, 0], [1, np.sqrt(3)]])
    assert Triangulation(3).formation_error(tri) == pytest.approx(0.0, abs=1e-12)
    assert Triangulation(3).formation_error(tri * 1.5) == pytest.approx(0.5)
    line = Line()
    perfect = np.array([[-7 + 14 / 6 * k, 0.0] for k in range(1, 6)] + [[-7, 0], [7, 0]])
    assert line.formation_error(perfect) == pytest.approx(0.0, abs=1e-12)
    circle = Circle()
    hexagon = np.array(
        [[2 * np.cos(a), 2 * np.sin(a)] for a in np.arange(6) * np.pi / 3] + [[0, 0]]
    )
    assert circle.formation_error(hexagon) == pytest.approx(0.0, abs=1e-12)
    assert circle.formation_error(np.vstack([hexagon[:6] * 1.5, [[0, 0]]])) == pytest.approx(0.5)


@pytest.mark.slow
@pytest.mark.parametrize(
    "task,seed", [("triangulation", 0), ("triangulation", 1), ("line", 0), ("circle", 0)]
)
def test_expert_solves_task_within_40_s(task, seed):
    out = run_trial(
        task, "expert", 5 if task == "triangulation" else None, seed=seed, duration_s=40.0
    )
    assert out["success_10"], out
    assert out["final_error"] < 0.05, out

import numpy as np
import pytest

from bulletform.graph import (
    edges_from_gso,
    gabriel_edges,
    gabriel_edges_bruteforce,
    gabriel_edges_delaunay,
    graph_shift_operator,
)

# the default (dense below DENSE_MAX_N robots, Delaunay above) and the Delaunay path on its own
BOTH = pytest.mark.parametrize("gabriel", [gabriel_edges, gabriel_edges_delaunay])


def as_set(e):
    return {tuple(x) for x in np.asarray(e).tolist()}


@BOTH
@pytest.mark.parametrize("n", [2, 3, 4, 5, 9, 20, 24, 25, 60])
def test_matches_bruteforce_on_random_sets(n, gabriel, rng):
    for _ in range(10):
        p = rng.uniform(-5, 5, size=(n, 2))
        e = gabriel(p)
        assert as_set(e) == as_set(gabriel_edges_bruteforce(p))
        assert e.dtype == np.int64 and np.array_equal(e, e[np.lexsort((e[:, 1], e[:, 0]))])


@BOTH
def test_matches_bruteforce_on_integer_grid_with_ties(gabriel):
    # lattice points: many co-circular quadruples (ties on the circle)
    p = np.array([(x, y) for x in range(4) for y in range(3)], dtype=float) + 0.0
    assert as_set(gabriel(p)) == as_set(gabriel_edges_bruteforce(p))


@BOTH
def test_square_has_no_diagonal_with_closed_disc_convention(gabriel):
    p = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert as_set(gabriel(p)) == {(0, 1), (1, 2), (2, 3), (0, 3)}
    # pushing corners 0 and 2 outward empties the circle of diagonal 1-3 (and puts 1, 3 inside 0-2's)
    q = p.copy()
    q[0] = [-0.1, -0.1]
    q[2] = [1.1, 1.1]
    assert (1, 3) in as_set(gabriel(q)) and (0, 2) not in as_set(gabriel(q))


@BOTH
def test_collinear_points_chain(gabriel):
    p = np.array([[0, 0], [3, 3], [1, 1], [2, 2]], dtype=float)
    assert as_set(gabriel(p)) == {(0, 2), (2, 3), (1, 3)}
    assert as_set(gabriel_edges_bruteforce(p)) == {(0, 2), (2, 3), (1, 3)}


def test_equilateral_triangle_and_two_points():
    tri = np.array([[0, 0], [2, 0], [1, np.sqrt(3)]])
    assert as_set(gabriel_edges(tri)) == {(0, 1), (1, 2), (0, 2)}
    assert as_set(gabriel_edges(np.array([[0.0, 0.0], [5.0, 1.0]]))) == {(0, 1)}


def test_blocked_edge_figure_1():
    # paper Fig. 1(a): k inside the circle with diameter i-j removes edge i-j
    p = np.array([[0, 0], [2, 0], [1, 0.5]])
    assert (0, 1) not in as_set(gabriel_edges(p))


def test_gso_properties(rng):
    p = rng.uniform(-5, 5, size=(12, 2))
    s = graph_shift_operator(p)
    assert s.dtype == np.float32
    assert np.array_equal(s, s.T) and np.all(np.diag(s) == 0) and set(np.unique(s)) <= {0.0, 1.0}
    assert as_set(edges_from_gso(s)) == as_set(gabriel_edges(p))


@BOTH
def test_bad_input(gabriel):
    with pytest.raises(ValueError):
        gabriel(np.zeros((3, 3)))
    with pytest.raises(ValueError):
        gabriel(np.array([[0.0, 0.0], [np.nan, 1.0]]))
    with pytest.raises(ValueError, match="same position"):
        gabriel(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="same position"):  # apart in the input, not in x order
        gabriel(np.array([[1.0, 2.0], [0.0, 3.0], [1.0, 0.0], [-1.0, 5.0], [1.0, 2.0]]))
    # shared x or shared y alone is no duplicate
    assert len(gabriel(np.array([[1.0, 2.0], [1.0, 0.0], [0.0, 2.0], [1.0, -1.0]]))) > 0
    assert gabriel(np.zeros((1, 2))).shape == (0, 2)


def test_thousand_robots_connected(rng):
    p = rng.uniform(-50, 50, size=(1000, 2))
    e = gabriel_edges(p)
    # the Gabriel graph contains the Euclidean MST, so it is connected
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(1000, 1000))
    assert connected_components(a, directed=False)[0] == 1

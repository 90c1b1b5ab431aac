"""The lattice teacher: patch geometry by hand and brute force, eq. (7)'s pentagon stall derived by
hand, and the teacher leaving it; kinematic runs without a simulator."""

import itertools

import numpy as np
import pytest

from bulletform.envs.starts import sample_start, start_radius_for
from bulletform.experts import LatticeExpert, TriangulationExpert, distance_gradient_law
from bulletform.graph import gabriel_edges, gabriel_edges_bruteforce
from bulletform.kinematics import unicycle_step
from bulletform.lattice import assign, best_rotation, fit_patch, lattice_patch, rotation
from bulletform.tasks import Triangulation

D = 2.0


def pentagon_stall(d_star=D):
    """A robot with five Gabriel neighbours on a regular pentagon of radius r, where eq. (7)
    balances: on a ring robot the spoke pushes out with (d* - r) and the two ring edges (chord
    c = 2 r sin 36°) pull in with (c - d*) sin 36° each, so r - d* = -2 sin 36° (c - d*), i.e.
    r = d* (1 + 2 sin 36°) / (1 + 4 sin² 36°) ≈ 0.913 d*; the centre balances by symmetry."""
    s = np.sin(np.pi / 5)
    r = d_star * (1 + 2 * s) / (1 + 4 * s * s)
    a = 2 * np.pi * np.arange(5) / 5
    return np.vstack([[0.0, 0.0], r * np.column_stack([np.cos(a), np.sin(a)])]), r


@pytest.mark.parametrize("n", [*range(2, 25), 30, 37, 50, 61, 80])
def test_every_patch_is_a_triangulation(n):
    patch = lattice_patch(n, D)
    assert patch.shape == (n, 2)
    np.testing.assert_allclose(patch.mean(axis=0), 0.0, atol=1e-12)
    if n >= 3:
        # brute force (every triple) up to 37 sites; beyond, the fast graph it is tested against
        e = gabriel_edges_bruteforce(patch) if n <= 37 else gabriel_edges(patch)
        d = np.linalg.norm(patch[e[:, 0]] - patch[e[:, 1]], axis=1)
        np.testing.assert_allclose(d, D, atol=1e-9)  # every Gabriel edge at d*: E_g = 0
    gaps = np.linalg.norm(patch[:, None] - patch[None], axis=-1) + np.eye(n) * 1e9
    np.testing.assert_allclose(gaps.min(axis=1), D, atol=1e-9)  # lattice sites, d* apart


def test_patch_is_compact():
    # 7 sites: a hexagon around one site; 19: two full rings (radius 2 d* from the centre site)
    p7 = lattice_patch(7, 1.0)
    np.testing.assert_allclose(np.sort(np.linalg.norm(p7, axis=1)), [0] + [1] * 6, atol=1e-12)
    p19 = lattice_patch(19, 1.0)
    assert np.linalg.norm(p19, axis=1).max() == pytest.approx(2.0)


def test_patch_rejects_empty():
    with pytest.raises(ValueError, match="n >= 1"):
        lattice_patch(0, D)


def test_assign_matches_brute_force():
    rng = np.random.default_rng(3)
    p, t = rng.normal(size=(6, 2)), rng.normal(size=(6, 2))
    best = min(itertools.permutations(range(6)), key=lambda s: np.sum((p - t[list(s)]) ** 2))
    np.testing.assert_array_equal(assign(p, t), best)


def test_best_rotation_recovers_a_turn():
    rng = np.random.default_rng(4)
    sites = rng.normal(size=(9, 2))
    sites -= sites.mean(axis=0)
    assert best_rotation(sites @ rotation(0.7).T, sites) == pytest.approx(0.7)


def test_fit_recovers_a_moved_shuffled_patch():
    patch = lattice_patch(12, D)
    perm = np.random.default_rng(5).permutation(12)
    team = (patch @ rotation(1.1).T + [3.0, -2.0])[perm]
    targets, theta = fit_patch(team, patch)
    np.testing.assert_allclose(targets, team, atol=1e-9)
    # the lattice has six-fold symmetry: the angle is found up to a multiple of 60°
    assert np.mod(theta - 1.1 + 1e-9, np.pi / 3) == pytest.approx(0.0, abs=1e-6)


def test_pentagon_is_a_stall_of_eq7():
    p, r = pentagon_stall()
    assert r == pytest.approx(1.8267, abs=1e-4)
    edges = gabriel_edges(p)
    assert len(edges) == 10  # five spokes and five ring edges
    np.testing.assert_allclose(distance_gradient_law(p, edges, D, 1.0), 0.0, atol=1e-12)
    assert Triangulation(6).formation_error(p) > 0.08  # (|r - d*| + |c - d*|) / 2 / d*
    # a stable one: eq. (7) comes back from 5 cm pushes (single integrator, 200 s)
    q = p + np.random.default_rng(0).normal(0, 0.05, p.shape)
    for _ in range(4000):
        q = q + 0.05 * distance_gradient_law(q, gabriel_edges(q), D, 1.0)
    assert Triangulation(6).formation_error(q) > 0.08


def test_lattice_teacher_leaves_the_stall():
    p, _ = pentagon_stall()
    expert, task = LatticeExpert(), Triangulation(6)
    assert np.abs(expert.velocity(p)).max() > 0.1
    q = p.copy()
    for _ in range(1200):  # 60 s of a single integrator
        q = q + 0.05 * expert.velocity(q, task.formation_error(q))
    assert task.formation_error(q) < 1e-6


def test_lattice_teacher_is_still_on_a_patch():
    patch = lattice_patch(10, D) @ rotation(0.3).T + [1.0, 2.0]
    np.testing.assert_allclose(LatticeExpert()(patch, np.zeros(10)), 0.0, atol=1e-9)


def test_lattice_teacher_rejects_bad_input():
    with pytest.raises(ValueError):
        LatticeExpert(lattice_gain=0.0)
    with pytest.raises(ValueError):
        LatticeExpert()(np.zeros((1, 2)), np.zeros(1))
    with pytest.raises(ValueError):
        LatticeExpert()(np.array([[0.0, np.nan], [1.0, 0.0]]), np.zeros(2))


def drive(expert, n, seed, duration_s=120.0, dt=0.05, vmax=1.2):
    """Final 5 s mean of E_g/d* of ``expert`` driving unicycles (eq. (1)) from the env's start."""
    rng = np.random.default_rng(seed)
    p = sample_start(rng, n, start_radius_for(n), 0.65)
    s = np.column_stack([p, rng.uniform(0, 2 * np.pi, n)])
    task, errs = Triangulation(n), []
    expert.reset()
    for _ in range(int(duration_s / dt)):
        e = gabriel_edges(s[:, :2])
        err = task.formation_error(s[:, :2], e)
        errs.append(err)
        u = expert(s[:, :2], s[:, 2], None, err, gabriel=e) * vmax
        for _ in range(4):
            s = unicycle_step(s, u, dt / 4)
    return float(np.mean(errs[-int(5 / dt) :]))


@pytest.mark.slow
@pytest.mark.parametrize("n, seed", [(12, 1000), (20, 1000)])
def test_lattice_teacher_triangulates_where_eq7_stalls(n, seed):
    assert drive(TriangulationExpert(), n, seed) > 0.04  # eq. (7) stalls from this start
    assert drive(LatticeExpert(), n, seed) < 0.01


@pytest.mark.slow
def test_lattice_teacher_at_50():
    assert drive(LatticeExpert(), 50, 1001) < 0.01


@pytest.mark.parametrize(
    "n, teacher",
    [(4, TriangulationExpert), (9, TriangulationExpert), (10, LatticeExpert), (20, LatticeExpert)],
)
def test_switched_teacher_is_eq7_up_to_9_and_lattice_above(n, teacher):
    rng = np.random.default_rng(n)
    p = sample_start(rng, n, start_radius_for(n), 0.65)
    h = rng.uniform(0, 2 * np.pi, n)
    task = Triangulation(n, expert="switched")
    err = task.formation_error(p)
    got = task.make_expert(1.2)(p, h, None, err)
    np.testing.assert_allclose(got, teacher(D, 1.2)(p, h, None, err), atol=1e-12)


def test_switched_teacher_keeps_eq7s_pentagon_stall_at_6():
    p, _ = pentagon_stall()  # an equilibrium of eq. (7), by hand above; the lattice pull leaves it
    expert = Triangulation(6, expert="switched").make_expert(1.2)
    np.testing.assert_allclose(expert.velocity(p), 0.0, atol=1e-9)

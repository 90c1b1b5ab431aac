import numpy as np

from bulletform.kinematics import (
    forward_deadband,
    integrate,
    lookahead_point,
    lookahead_transform,
    saturate_wheel_speeds,
    unicycle_step,
)

L = 0.331


def test_straight_and_turn_by_hand():
    s = unicycle_step(np.array([0.0, 0.0, np.pi / 2]), np.array([1.0, 1.0]), 0.1, L)
    np.testing.assert_allclose(s, [0.0, 0.1, np.pi / 2], atol=1e-12)
    s = unicycle_step(np.array([1.0, 2.0, 0.0]), np.array([-0.5, 0.5]), 0.2, L)
    np.testing.assert_allclose(s, [1.0, 2.0, 0.2 * 1.0 / L], atol=1e-12)


def test_arc_radius_matches_geometry():
    # u_L, u_R → radius R = (l/2)(u_R + u_L)/(u_R - u_L); after a quarter turn the robot is at (R, R)
    ul, ur = 0.4, 0.6
    radius = L / 2 * (ur + ul) / (ur - ul)
    omega = (ur - ul) / L
    end = integrate(np.zeros(3), np.array([ul, ur]), (np.pi / 2) / omega, dt=1e-4, l=L)
    np.testing.assert_allclose(end[:2], [radius, radius], atol=2e-3)


def test_lookahead_point_moves_with_commanded_velocity(rng):
    """Eq. (8) round trip: the point c = l/2 ahead moves with the commanded single-integrator v."""
    for _ in range(20):
        state = np.array([*rng.normal(size=2), rng.uniform(-np.pi, np.pi)])
        v = rng.normal(size=2)
        u = lookahead_transform(v[None], np.array([state[2]]), L)[0]
        dt = 1e-6
        moved = (
            lookahead_point(unicycle_step(state, u, dt, L), L / 2) - lookahead_point(state, L / 2)
        ) / dt
        np.testing.assert_allclose(moved, v, atol=1e-4)


def test_lookahead_matches_paper_matrix(rng):
    for _ in range(10):
        th = rng.uniform(-np.pi, np.pi)
        v = rng.normal(size=2)
        s, c = np.sin(th), np.cos(th)
        m = np.array([[s + c, s - c], [-s + c, s + c]])  # eq. (8) with l/(2c) = 1
        np.testing.assert_allclose(
            lookahead_transform(v[None], np.array([th]), L)[0], m @ v, atol=1e-12
        )


def test_saturation_keeps_ratio():
    u = saturate_wheel_speeds(np.array([[2.4, -1.2], [0.3, 0.6]]), 1.2)
    np.testing.assert_allclose(u, [[1.2, -0.6], [0.3, 0.6]])


def test_forward_deadband_zeroes_only_small_forward_commands():
    a = np.array(
        [
            [0.03, 0.05],  # forward 0.04 < 0.05, turn 0.01: turns on the spot
            [0.10, 0.12],  # forward 0.11: unchanged
            [-0.02, -0.04],  # forward -0.03: |f| < 0.05, turn -0.01
            [-0.5, 0.5],  # pure turn: stays a pure turn
        ],
        dtype=np.float32,
    )
    out = forward_deadband(a, 0.05)
    np.testing.assert_allclose(out[0], [-0.01, 0.01], atol=1e-7)
    np.testing.assert_array_equal(out[1], a[1])
    np.testing.assert_allclose(out[2], [0.01, -0.01], atol=1e-7)
    np.testing.assert_array_equal(out[3], a[3])
    at = np.array([[0.25, 0.25]], dtype=np.float32)  # forward exactly at the threshold: kept
    np.testing.assert_array_equal(forward_deadband(at, 0.25), at)
    # the turn rate (u_R - u_L) / l of every robot is what it was
    np.testing.assert_allclose(out[:, 1] - out[:, 0], a[:, 1] - a[:, 0], atol=1e-7)
    # threshold 0 is the identity; the input is never modified
    np.testing.assert_array_equal(forward_deadband(a, 0.0), a)
    assert a[0, 0] == np.float32(0.03)

import numpy as np
import pytest

from bulletform import metrics as m


def test_trailing_mean_by_hand():
    t = np.arange(0, 50, 10.0)  # 0, 10, 20, 30, 40
    e = np.array([1.0, 0.5, 0.3, 0.0, 0.3])
    # window [t-20, t]: t=0 → {1}; t=10 → {1,.5}; t=20 → {1,.5,.3}; t=30 → {.5,.3,0}; t=40 → {.3,0,.3}
    np.testing.assert_allclose(m.trailing_mean(t, e), [1.0, 0.75, 0.6, 0.8 / 3, 0.2])


def test_convergence_and_settling_by_hand():
    t = np.arange(0, 61, 1.0)
    e = np.where(t < 10, 1.0, 0.0)  # error 1 for t < 10 s, then exactly 0
    # W(t) = (#samples with t' < 10 in window) / (#samples in window); samples 0..9 have error 1.
    # for t >= 20 the window [t-20, t] holds 21 samples, of which 30 - t (samples t-20 .. 9) have error 1:
    # W = (30 - t)/21.  < 0.05 ⇔ 30 - t < 1.05 ⇔ t >= 29;  < 0.10 ⇔ 30 - t < 2.1 ⇔ t >= 28
    assert m.convergence_time(t, e, 0.05) == 29.0
    assert m.convergence_time(t, e, 0.10) == 28.0
    assert m.settling_time(t, e, 0.05) == 10.0
    assert m.group_formation_error(t, e) == 0.0
    s = m.summarize(t, e)
    assert s["success_5"] and s["success_10"] and s["t_settle_10"] == 10.0


def test_not_converged_when_error_rises_at_end():
    t = np.arange(0, 61, 1.0)
    e = np.full_like(t, 0.01)
    e[-1] = 5.0  # last window mean = (20 * 0.01 + 5) / 21 ≈ 0.248
    assert m.convergence_time(t, e, 0.10) is None
    assert m.settling_time(t, e, 0.10) is None
    s = m.summarize(t, e)
    assert not s["success_10"] and s["group_error"] == pytest.approx((20 * 0.01 + 5) / 21)


def test_converged_from_start():
    t = np.arange(0, 5, 0.5)
    e = np.full_like(t, 0.01)
    assert m.convergence_time(t, e, 0.05) == 0.0 and m.settling_time(t, e, 0.05) == 0.0


def test_bad_series():
    with pytest.raises(ValueError):
        m.trailing_mean([0, 1], [0.1])
    with pytest.raises(ValueError):
        m.trailing_mean([0, 0], [0.1, 0.2])
    with pytest.raises(ValueError):
        m.trailing_mean([0, 1], [0.1, np.nan])


def _hexagon_around(centre, radius=2.0, phase=0.3):
    a = phase + np.arange(6) * np.pi / 3
    return np.asarray(centre) + radius * np.column_stack([np.cos(a), np.sin(a)])


def test_ring_centre_finds_the_landmark_at_the_centre_of_a_hexagon():
    # mobile robots 0..5 on a 2 m hexagon around the landmark (last row) at the origin
    pos = np.vstack([_hexagon_around([0.0, 0.0]), [[0.0, 0.0]]])
    assert m.ring_centre(pos, 2.0) == 6


def test_ring_centre_names_the_mobile_robot_a_wrong_ring_formed_around():
    # the failure seen in learned circle runs: robot 2 sits 2 m from the landmark with five mobiles
    # and the landmark on the hexagon around it (the landmark at the origin is one of its vertices)
    c = 2.0 * np.array([np.cos(1.8), np.sin(1.8)])
    ring = _hexagon_around(c, phase=np.arctan2(-c[1], -c[0]))  # vertex 0 lands on the origin
    assert np.allclose(ring[0], 0.0, atol=1e-12)
    pos = np.vstack([ring[1:3], [c], ring[3:], [ring[0]]])  # robot 2 is the centre, landmark last
    assert m.ring_centre(pos, 2.0) == 2


def test_ring_centre_rejects_bad_shapes():
    with pytest.raises(ValueError, match="shape"):
        m.ring_centre(np.zeros((1, 2)), 2.0)
    with pytest.raises(ValueError, match="shape"):
        m.ring_centre(np.zeros((4, 3)), 2.0)

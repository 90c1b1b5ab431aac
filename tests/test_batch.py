"""Mixed-size mini-batches: one disconnected graph whose GNN never mixes teams."""

import numpy as np
import pytest
import torch

from bulletform.learning.batch import draw_one_size, draw_records, mirror_team, team_batch
from bulletform.policy.model import FormationPolicy, PolicyConfig, gso_to_edge_index


def _team(rng, n):
    gso = np.zeros((n, n), np.float32)
    for i in range(n - 1):  # a path graph: every robot has a neighbour
        gso[i, i + 1] = gso[i + 1, i] = 1.0
    maps = (rng.random((n, 100, 100)) < 0.01).astype(np.uint8)
    return maps, gso, rng.uniform(-1, 1, (n, 2)).astype(np.float32)


def test_edges_are_shifted_by_the_robots_of_the_teams_before():
    a = np.zeros((2, 100, 100), np.uint8), np.array([[0, 1], [1, 0]], np.float32), np.zeros((2, 2))
    g = np.zeros((3, 3), np.float32)
    g[0, 2] = g[2, 0] = 1
    b = np.zeros((3, 100, 100), np.uint8), g, np.ones((3, 2))
    batch = team_batch([a, b], [np.array([True, True]), np.array([True, False, True])])
    edges = sorted(map(tuple, batch.edge_index.T.tolist()))
    assert edges == [(0, 1), (1, 0), (2, 4), (4, 2)]  # team b's robots are 2, 3, 4
    assert batch.maps.shape == (5, 1, 100, 100) and batch.target.shape == (5, 2)
    assert batch.mobile.tolist() == [True, True, True, False, True]
    with pytest.raises(ValueError, match="a team of 3 robots with a mobile mask of 2"):
        team_batch([b], [np.array([True, True])])


@pytest.mark.parametrize("aggregation", ["add", "mean"])
def test_a_mixed_batch_acts_as_each_team_alone(rng, aggregation):
    """Eval mode (no batch statistics): the stacked teams' actions equal each team's own forward."""
    torch.manual_seed(0)
    model = FormationPolicy(PolicyConfig(aggregation=aggregation)).eval()
    teams = [_team(rng, n) for n in (4, 9, 5)]
    batch = team_batch(teams, [np.ones(len(t[0]), bool) for t in teams])
    with torch.no_grad():
        stacked = model(batch.maps, batch.edge_index)
        alone = [
            model(torch.from_numpy(t[0][:, None].astype(np.float32)), gso_to_edge_index(t[1]))
            for t in teams
        ]
    torch.testing.assert_close(stacked, torch.cat(alone), rtol=1e-5, atol=1e-6)


def test_mirror_team_reverses_the_columns_and_swaps_the_wheels():
    maps = np.zeros((2, 100, 100), np.uint8)
    maps[1, 40, 10] = 1
    act = np.array([[0.1, 0.2], [0.3, 0.4]], np.float32)
    m, g, a = mirror_team((maps, np.eye(2), act))
    assert m[1, 40, 89] == 1 and m.sum() == 1 and a.tolist() == act[:, ::-1].tolist()


def test_draw_records_stops_at_the_first_record_that_fills_the_batch():
    sizes = np.array([4, 12, 5, 9, 4, 4, 20])
    rng = np.random.default_rng(3)
    for _ in range(50):
        before = rng.bit_generator.state
        idx = draw_records(rng, len(sizes), lambda i: sizes[i], lambda n: n, 16)
        replay = np.random.default_rng()
        replay.bit_generator.state = before
        drawn = [int(replay.integers(0, len(sizes))) for _ in range(len(idx))]
        assert sorted(drawn) == idx.tolist()  # the same draws, sorted
        assert sizes[drawn].sum() >= 16 and sizes[drawn[:-1]].sum() < 16


def test_one_size_batches_give_every_listed_size_its_share_whatever_its_records():
    # size 5 has 1000 records, size 20 three, size 9 none yet: 5 and 20 alternate evenly
    records_of = {5: np.arange(1000), 20: np.array([1000, 1003, 1007]), 9: np.array([], int)}
    rng = np.random.default_rng(0)
    drawn = {5: 0, 20: 0}
    for _ in range(4000):
        idx = draw_one_size(rng, (5, 9, 20), records_of, 16)
        size = 5 if idx.max() < 1000 else 20
        assert np.isin(idx, records_of[size]).all()  # one size per batch
        assert len(idx) == {5: 4, 20: 1}[size]  # ceil(16 / size) snapshots
        assert np.array_equal(idx, np.sort(idx))
        drawn[size] += 1
    assert 1850 < drawn[5] < 2150  # binomial(4000, 1/2): SD 32
    # a repeated entry weighs its size: (5, 5, 20) gives 5 two batches in three
    fives = sum(draw_one_size(rng, (5, 5, 20), records_of, 16).max() < 1000 for _ in range(3000))
    assert 1900 < fives < 2100
    with pytest.raises(ValueError, match="no records"):
        draw_one_size(rng, (9,), records_of, 16)

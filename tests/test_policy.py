import numpy as np
import pytest
import torch

from bulletform.policy import AggregationGNN, FormationPolicy, OccupancyEncoder
from bulletform.policy.checkpoint import load_policy, save_policy
from bulletform.policy.model import gso_to_edge_index


def random_team(rng, n):
    occ = (rng.random((n, 100, 100)) < 0.01).astype(np.uint8)
    upper = np.triu(rng.random((n, n)) < 0.4, 1)
    gso = (upper | upper.T).astype(np.float32)
    return occ, gso


def test_gnn_matches_dense_formula_on_hand_built_graph():
    torch.manual_seed(0)
    layer = AggregationGNN(3, 2, k=1)
    x = torch.randn(4, 3)
    s = torch.tensor([[0, 1, 1, 0], [1, 0, 0, 0], [1, 0, 0, 1], [0, 0, 1, 0]], dtype=torch.float32)
    edge_index = gso_to_edge_index(s)
    h, b = layer.lin.weight.T, layer.lin.bias  # h: (2F, G)
    expected = torch.relu(torch.cat([x, s @ x], 1) @ h + b)
    torch.testing.assert_close(layer(x, edge_index), expected)
    # node 1's only neighbour is node 0: check one entry fully by hand
    z1 = torch.cat([x[1], x[0]])
    torch.testing.assert_close(layer(x, edge_index)[1], torch.relu(z1 @ h + b))
    assert repr(layer) == "AggregationGNN(3, 2, k=1, aggr='add')"


def test_mean_aggregation_is_the_row_normalised_adjacency():
    torch.manual_seed(2)
    layer = AggregationGNN(3, 2, k=2, aggr="mean")
    x = torch.randn(5, 3)
    # node 4 has no neighbours: its mean is taken as zero
    s = torch.tensor(
        [[0, 1, 1, 1, 0], [1, 0, 0, 0, 0], [1, 0, 0, 1, 0], [1, 0, 1, 0, 0], [0, 0, 0, 0, 0]],
        dtype=torch.float32,
    )
    deg = s.sum(1, keepdim=True).clamp(min=1)
    p = s / deg
    h, b = layer.lin.weight.T, layer.lin.bias
    expected = torch.relu(torch.cat([x, p @ x, p @ p @ x], 1) @ h + b)
    torch.testing.assert_close(layer(x, gso_to_edge_index(s)), expected)
    # node 0 by hand: mean of nodes 1, 2, 3
    m1 = (x[1] + x[2] + x[3]) / 3
    m2 = (x[0] + (x[0] + x[3]) / 2 + (x[0] + x[2]) / 2) / 3
    torch.testing.assert_close(
        layer(x, gso_to_edge_index(s))[0], torch.relu(torch.cat([x[0], m1, m2]) @ h + b)
    )
    # a robot with twice the neighbours, all alike, gets the same input (the sum doubles it)
    star = torch.zeros(7, 7)
    star[0, 1:] = star[1:, 0] = 1
    xs = torch.cat([torch.randn(1, 3), torch.ones(6, 3)])
    small = torch.zeros(4, 4)
    small[0, 1:] = small[1:, 0] = 1
    torch.testing.assert_close(
        layer(xs, gso_to_edge_index(star))[0], layer(xs[:4], gso_to_edge_index(small))[0]
    )
    with pytest.raises(ValueError, match="aggr"):
        AggregationGNN(3, 2, aggr="max")


def test_two_hops_dense():
    torch.manual_seed(1)
    layer = AggregationGNN(2, 3, k=2, bias=False)
    x = torch.randn(5, 2)
    s = torch.zeros(5, 5)
    for i, j in [(0, 1), (1, 2), (2, 3), (3, 4)]:
        s[i, j] = s[j, i] = 1
    expected = torch.relu(torch.cat([x, s @ x, s @ s @ x], 1) @ layer.lin.weight.T)
    torch.testing.assert_close(layer(x, gso_to_edge_index(s)), expected)


def test_cnn_block_shapes_follow_table_1():
    enc = OccupancyEncoder()
    x = torch.zeros(2, 1, 100, 100)
    shapes = []
    for block in enc.blocks:
        x = block(x)
        shapes.append(tuple(x.shape[1:]))
    assert shapes == [(32, 50, 50), (32, 50, 50), (64, 25, 25), (128, 12, 12), (128, 12, 12)]
    assert x.flatten(1).shape[1] == 18432
    assert enc.compress(x).shape == (2, 128)


def test_permutation_equivariance(rng):
    torch.manual_seed(0)
    model = FormationPolicy().eval()
    occ, gso = random_team(rng, 6)
    perm = rng.permutation(6)
    a = model.act_batched(occ, gso)
    b = model.act_batched(occ[perm], gso[np.ix_(perm, perm)])
    np.testing.assert_allclose(b, a[perm], atol=1e-5)


@pytest.mark.parametrize("aggregation", ["add", "mean"])
@pytest.mark.parametrize("n", [1, 2, 5, 9])
def test_decentralized_equals_batched(n, aggregation, rng):
    from bulletform.policy.model import PolicyConfig

    torch.manual_seed(n)
    model = FormationPolicy(PolicyConfig(aggregation=aggregation)).eval()
    occ, gso = random_team(rng, n)
    gso[0, :] = gso[:, 0] = 0  # robot 0 isolated
    np.testing.assert_allclose(
        model.act_decentralized(occ, gso), model.act_batched(occ, gso), atol=1e-5
    )


def test_batched_graphs_equal_single_graphs(rng):
    torch.manual_seed(0)
    model = FormationPolicy().eval()
    (o1, s1), (o2, s2) = random_team(rng, 3), random_team(rng, 4)
    x = model.maps_tensor(np.concatenate([o1, o2]))
    ei = torch.cat([gso_to_edge_index(s1), gso_to_edge_index(s2, 3)], 1)
    with torch.no_grad():
        both = model(x, ei).numpy()
    np.testing.assert_allclose(both[:3], model.act_batched(o1, s1), atol=1e-5)
    np.testing.assert_allclose(both[3:], model.act_batched(o2, s2), atol=1e-5)


def test_checkpoint_round_trip_and_refusals(tmp_path, rng):
    torch.manual_seed(0)
    model = FormationPolicy().eval()
    path = tmp_path / "p.pt"
    save_policy(path, model, {"task": "triangulation"})
    occ, gso = random_team(rng, 4)
    pol = load_policy(path)
    np.testing.assert_array_equal(
        pol.act({"occupancy": occ, "gso": gso}), model.act_batched(occ, gso)
    )
    assert pol.task == "triangulation"

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    evil = tmp_path / "evil.pt"
    torch.save({"format": "bulletform-policy", "x": Evil()}, evil)
    with pytest.raises(ValueError, match="refused"):
        load_policy(evil)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError):
        load_policy(garbage)
    data = torch.load(path, weights_only=True)
    data["config"]["hidden"] = 64
    other = tmp_path / "other.pt"
    torch.save(data, other)
    with pytest.raises(ValueError, match="mismatch"):
        load_policy(other)
    with pytest.raises(FileNotFoundError, match="shipped names"):
        load_policy(tmp_path / "missing.pt")
    # a mean-aggregation network keeps its aggregation through a file and the fast path
    from bulletform.policy.fast import FastPolicy
    from bulletform.policy.model import PolicyConfig

    mean = FormationPolicy(PolicyConfig(aggregation="mean")).eval()
    save_policy(tmp_path / "mean.pt", mean, {"task": "triangulation"})
    back = load_policy(tmp_path / "mean.pt")
    assert back.model.config.aggregation == "mean" and back.model.gnn.aggr == "mean"
    occ, gso = random_team(rng, 6)
    np.testing.assert_allclose(
        FastPolicy(mean).act(occ, gso), mean.act_batched(occ, gso), atol=1e-4
    )
    summed = FormationPolicy(PolicyConfig(aggregation="add")).eval()
    summed.load_state_dict(mean.state_dict())
    gso[0, :] = gso[:, 0] = 0
    gso[0, 1:4] = gso[1:4, 0] = 1  # robot 0 has three neighbours: mean and sum differ there
    assert np.abs(summed.act_batched(occ, gso)[0] - mean.act_batched(occ, gso)[0]).max() > 1e-6


def test_fast_path_equals_eager_within_1e4(rng):
    from bulletform.policy.fast import FastPolicy

    torch.manual_seed(3)
    model = FormationPolicy()
    model.train()
    with torch.no_grad():  # non-trivial batch-norm statistics
        for _ in range(3):
            model(torch.rand(8, 1, 100, 100).lt(0.05).float(), torch.zeros(2, 0, dtype=torch.long))
    model.eval()
    fast = FastPolicy(model)
    for n in (1, 5, 9):
        occ, gso = random_team(rng, n)
        np.testing.assert_allclose(fast.act(occ, gso), model.act_batched(occ, gso), atol=1e-4)


def test_pool_before_relu_is_bit_identical(rng):
    """The fast path's max-pool → ReLU order equals the paper's ReLU → max-pool to the last bit."""
    from bulletform.policy.fast import fused_copy

    torch.manual_seed(4)
    model = FormationPolicy().eval()
    with torch.no_grad():  # biases of both signs, so that ReLU clips part of every block
        for block in model.encoder.blocks:
            block[1].bias.normal_(0.0, 0.5)
    swapped, plain = fused_copy(model), fused_copy(model, pool_first=False)
    assert [type(layer).__name__ for layer in swapped.encoder.blocks[0]] == [
        "Conv2d",
        "Identity",
        "MaxPool2d",
        "ReLU",
    ]
    maps = torch.rand(6, 1, 100, 100).lt(0.05).float()
    with torch.inference_mode():
        hs, hp = maps, maps
        for bs, bp in zip(swapped.encoder.blocks, plain.encoder.blocks, strict=True):
            hs, hp = bs(hs), bp(hp)
            assert (hp == 0).float().mean() > 0.05  # ReLU did clip
            assert torch.equal(hs, hp)
    for n in (1, 9):
        occ, gso = random_team(rng, n)
        x, e = FormationPolicy.maps_tensor(occ), gso_to_edge_index(gso)
        with torch.inference_mode():
            assert torch.equal(swapped(x, e), plain(x, e))


@pytest.mark.slow
def test_ensemble_acts_with_the_mean_of_its_members(tmp_path, rng):
    from bulletform.policy.checkpoint import read_checkpoint, save_ensemble

    paths = []
    for seed in (1, 2):
        torch.manual_seed(seed)
        paths.append(tmp_path / f"m{seed}.pt")
        save_policy(paths[-1], FormationPolicy(), {"task": "line", "seed": seed})
    save_ensemble(tmp_path / "ens.pt", [read_checkpoint(p) for p in paths], {"task": "line"})
    members = [load_policy(p) for p in paths]
    for fast in (False, True):
        ens = load_policy(tmp_path / "ens.pt", fast=fast)
        assert ens.is_ensemble and len(ens.models) == 2 and ens.task == "line"
        for n in (1, 5, 9):
            occ, gso = random_team(rng, n)
            obs = {"occupancy": occ, "gso": gso}
            a0, a1 = (m.model.act_batched(occ, gso).astype(np.float64) for m in members)
            assert np.abs(a0 - a1).max() > 1e-3  # two different networks
            a = ens.act(obs)
            assert a.dtype == np.float32 and a.shape == (n, 2)
            np.testing.assert_allclose(a, (a0 + a1) / 2, atol=1e-4 if fast else 1e-6)
            np.testing.assert_allclose(ens.act(obs, decentralized=True), (a0 + a1) / 2, atol=1e-5)
    assert not members[0].is_ensemble
    with pytest.raises(ValueError, match="at least 2"):
        save_ensemble(tmp_path / "one.pt", [read_checkpoint(paths[0])])
    data = torch.load(tmp_path / "ens.pt", weights_only=True)
    data["members"][1]["config"]["hidden"] = 64
    torch.save(data, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="member 1: architecture mismatch"):
        load_policy(tmp_path / "bad.pt")


def test_forward_deadband_is_applied_after_the_network(tmp_path, rng, creeping_policy):
    path = tmp_path / "creep.pt"
    save_policy(path, creeping_policy(0.03), {"task": "triangulation"})
    occ, gso = random_team(rng, 5)
    obs = {"occupancy": occ, "gso": gso}
    for fast in (False, True):
        raw = load_policy(path, fast=fast)  # off by default: the network's own output
        assert raw.forward_deadband == 0.0
        np.testing.assert_allclose(raw.act(obs), np.full((5, 2), 0.03), atol=1e-6)
        banded = load_policy(path, fast=fast, forward_deadband=0.05)
        np.testing.assert_array_equal(banded.act(obs), np.zeros((5, 2), np.float32))
        below = load_policy(path, fast=fast, forward_deadband=0.02)  # 0.03 is above it: kept
        np.testing.assert_array_equal(below.act(obs), raw.act(obs))
    for bad in (-0.1, 1.0, "0.1", True):
        with pytest.raises(ValueError, match="forward_deadband"):
            load_policy(path, forward_deadband=bad)

"""SparseBlocks / SparseTrainingForward against the plain blocks and against float64 arithmetic.

The plain fp32 path is itself only approximately the exact (float64) result: its conv-weight
gradients of blocks 2-3 are off by up to ~3e-4 of their largest entry on these maps, because
batch-norm's backward pass makes them sums of large terms that cancel. The tolerance stated in
``sparse_blocks.py`` and here: every gradient within ``GRAD_TOL`` of its tensor's largest entry
of the plain path, and within ``GRAD_TOL`` of the float64 result.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from bulletform.policy.model import FormationPolicy, PolicyConfig, gso_to_edge_index
from bulletform.policy.sparse_blocks import SparseBlocks, SparseTrainingForward

GRAD_TOL = 1e-3  # of the largest |gradient| of each parameter tensor


def _maps(b: int, seed: int, share: float = 0.004) -> torch.Tensor:
    """Sparse 0/1 maps: short arcs of occupied cells (what a LIDAR sees of a robot), a few
    scattered cells, and cells on every border and corner (where the zero padding takes part)."""
    rng = np.random.default_rng(seed)
    maps = np.zeros((b, 100, 100), np.float32)
    for k in range(b):
        for _ in range(4):
            y, x = rng.integers(3, 97, 2)
            t = np.linspace(0, rng.uniform(0.5, 2.5), 8)
            maps[k, (y + 3 * np.sin(t)).astype(int), (x + 3 * np.cos(t)).astype(int)] = 1
        maps[k][rng.random((100, 100)) < share / 4] = 1
    maps[0, 0, :3] = maps[1, 99, 50] = maps[2, 40, 0] = maps[3, 70, 99] = 1
    maps[0, 99, 99] = maps[1, 0, 0] = 1
    return torch.from_numpy(maps).unsqueeze(1)


def _team_batch(b: int, seed: int):
    """A mini-batch of ``b // 5`` five-robot teams: maps, a ring graph per team, targets."""
    rng = np.random.default_rng(seed)
    ring = np.roll(np.eye(5), 1, 1) + np.roll(np.eye(5), -1, 1)
    edge_index = torch.cat([gso_to_edge_index(ring, 5 * t) for t in range(b // 5)], dim=1)
    target = torch.from_numpy(rng.uniform(-1, 1, (b, 2)).astype(np.float32))
    return _maps(b, seed), edge_index, target


def _grads(forward, model, x, edge_index, target):
    model.zero_grad(set_to_none=True)
    loss = F.mse_loss(forward(x, edge_index), target)
    loss.backward()
    return loss.item(), {n: p.grad.clone() for n, p in model.named_parameters()}


@pytest.mark.parametrize("aggregation", ["add", "mean"])
def test_gradients_equal_the_plain_path_and_float64(aggregation):
    torch.manual_seed(3)
    plain = FormationPolicy(PolicyConfig(aggregation=aggregation)).train()
    fast_model = copy.deepcopy(plain)
    exact = copy.deepcopy(plain).double()
    fast = SparseTrainingForward(fast_model)
    x, ei, target = _team_batch(10, seed=1)
    loss_p, g_plain = _grads(plain, plain, x, ei, target)
    loss_f, g_fast = _grads(fast, fast_model, x, ei, target)
    loss_e, g_exact = _grads(exact, exact, x.double(), ei, target.double())
    assert fast.prefix.sparse_calls == 1  # the sparse path ran
    assert loss_f == pytest.approx(loss_e, rel=1e-5)
    assert loss_f == pytest.approx(loss_p, rel=1e-5)
    for name, gp in g_plain.items():
        scale = gp.abs().max().item()
        assert scale > 0, name
        assert (g_fast[name] - gp).abs().max().item() <= GRAD_TOL * scale, name
        assert (g_fast[name].double() - g_exact[name]).abs().max().item() <= GRAD_TOL * scale, name
    # batch-norm running statistics, updated once by both
    for bp, bf in zip(plain.encoder.blocks, fast_model.encoder.blocks, strict=True):
        torch.testing.assert_close(bf[1].running_mean, bp[1].running_mean, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(bf[1].running_var, bp[1].running_var, rtol=1e-4, atol=1e-5)
        assert bf[1].num_batches_tracked.item() == bp[1].num_batches_tracked.item() == 1


def test_block_outputs_by_hand_on_empty_and_single_cell_maps():
    """An all-empty batch: every output is the plain blocks' empty-map output; one occupied cell
    in one map: the other maps still equal each other (they see the same background), and the
    outputs equal the plain blocks' (batch statistics are shared by the whole batch)."""
    torch.manual_seed(0)
    model = FormationPolicy().train()
    sparse = SparseBlocks(copy.deepcopy(model.encoder.blocks))
    plain = torch.nn.Sequential(*list(model.encoder.blocks)[:3])
    empty = torch.zeros(3, 1, 100, 100)
    got, want = sparse(empty), plain(empty)
    assert got.shape == want.shape == (3, 64, 25, 25)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    one = empty.clone()
    one[1, 0, 37, 62] = 1.0
    got, want = sparse(one), plain(one)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-4)
    assert torch.equal(got[0], got[2])
    assert not torch.equal(got[0], got[1])
    assert sparse.sparse_calls == 2


def test_non_binary_values_and_eval_mode():
    """The algebra holds for any values (the compass mark, noise); in eval mode the running
    statistics are used and nothing is updated."""
    torch.manual_seed(1)
    model = FormationPolicy().train()
    sparse = SparseBlocks(copy.deepcopy(model.encoder.blocks))
    plain = torch.nn.Sequential(*list(model.encoder.blocks)[:3])
    x = _maps(5, seed=2) * 0.5
    x[0, 0, 10, 10] = -2.0
    torch.testing.assert_close(sparse(x), plain(x), rtol=1e-4, atol=1e-4)
    model.eval()
    for block in sparse.blocks:
        block.eval()
    before = [b[1].running_mean.clone() for b in sparse.blocks]
    with torch.no_grad():
        torch.testing.assert_close(sparse(x), plain(x), rtol=1e-4, atol=1e-4)
    for b, m in zip(sparse.blocks, before, strict=True):
        assert torch.equal(b[1].running_mean, m)


def test_full_maps_run_the_plain_blocks():
    torch.manual_seed(2)
    model = FormationPolicy().train()
    sparse = SparseBlocks(copy.deepcopy(model.encoder.blocks))
    plain = torch.nn.Sequential(*list(model.encoder.blocks)[:3])
    x = (torch.rand(2, 1, 100, 100) < 0.3).float()
    torch.testing.assert_close(sparse(x), plain(x))
    assert sparse.sparse_calls == 0


def test_refuses_other_architectures():
    model = FormationPolicy()
    with pytest.raises(ValueError, match="SparseBlocks wraps"):
        SparseBlocks(model.encoder.blocks[1:])


@pytest.mark.slow
def test_rmsprop_updates_stay_within_float_tolerance():
    """Ten RMSprop steps (lr 1e-4) on the same mini-batches: the fast weights stay as close to the
    plain fp32 ones as the plain fp32 ones are to a float64 run of the same steps. RMSprop's
    first steps move every entry by about +-10 lr whatever its gradient's size, so an entry whose
    gradient is zero up to rounding moves in a direction rounding sets: after 50 steps the plain
    fp32 weights are ~1e-2 (max) from float64 (``make bench`` reports both gaps). That makes the
    weights a blunt check (one dropped gradient entry hides in it); the gradient test above is
    the sharp one."""
    torch.manual_seed(4)
    plain = FormationPolicy(PolicyConfig(aggregation="mean")).train()
    fast_model, exact = copy.deepcopy(plain), copy.deepcopy(plain).double()
    fast = SparseTrainingForward(fast_model)
    start = [p.detach().clone() for p in plain.parameters()]
    optims = [torch.optim.RMSprop(m.parameters(), lr=1e-4) for m in (plain, fast_model, exact)]
    for k in range(10):
        x, ei, target = _team_batch(5, seed=100 + k)
        for fwd, opt in ((plain, optims[0]), (fast, optims[1])):
            opt.zero_grad()
            F.mse_loss(fwd(x, ei), target).backward()
            opt.step()
        optims[2].zero_grad()
        F.mse_loss(exact(x.double(), ei), target.double()).backward()
        optims[2].step()

    def gap(a, b):
        return max(
            (p.double() - q.double()).abs().max().item()
            for p, q in zip(a.parameters(), b.parameters(), strict=True)
        )

    moved = max((p - q).abs().max().item() for p, q in zip(plain.parameters(), start, strict=True))
    plain_exact = gap(plain, exact)
    assert gap(fast_model, plain) <= max(2 * plain_exact, 1e-4)
    assert gap(fast_model, exact) <= max(2 * plain_exact, 1e-4)
    assert moved > 5e-3  # ten steps of about 1e-3 each: the weights did move

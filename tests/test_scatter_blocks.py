"""The scattered CNN blocks (bulletform.policy.scatter_blocks) against the plain blocks they wrap."""

import numpy as np
import pytest
import torch

from bulletform.policy import FormationPolicy
from bulletform.policy import scatter_blocks as sb
from bulletform.policy.binary_map import BinaryMapBlock
from bulletform.policy.fast import FastPolicy, fused_copy
from bulletform.policy.scatter_blocks import ScatterBlocks, tileable
from tests.test_binary_map import as_input, disc_maps


@pytest.fixture(scope="module")
def blocks():
    torch.manual_seed(7)
    model = FormationPolicy().eval()
    with torch.no_grad():  # biases of both signs, so that every ReLU clips part of its block
        for block in model.encoder.blocks:
            block[1].bias.normal_(0.0, 0.5)
    fused = fused_copy(model).to(memory_format=torch.channels_last)
    fused.encoder.blocks[0] = BinaryMapBlock(fused.encoder.blocks[0])
    return fused.encoder.blocks


def assert_close(got, want):
    """Another summation order of the same float32 products: within a few ulps of the values."""
    assert got.shape == want.shape
    scale = max(want.abs().max().item(), 1.0)
    assert (got - want).abs().max().item() <= 2e-6 * scale


def test_which_blocks_are_scattered(blocks):
    """Blocks 2 (conv) and 3 (conv + pool 2) of Table 1; not block 4 (stride 2, no padding), not
    block 5 (pool 3), not the first (the lookup), and nothing with its batch-norm unfolded."""
    assert ScatterBlocks(blocks).scattered == [1, 2]
    assert [tileable(b) for b in blocks] == [False, True, True, False, False]
    unfused = FormationPolicy().eval().encoder.blocks
    assert not any(tileable(b) for b in unfused) and ScatterBlocks(unfused).scattered == []


@pytest.mark.parametrize("b", [1, 2, 5, 9, 20])
def test_scatter_equals_the_plain_blocks(blocks, rng, b):
    scatter = ScatterBlocks(blocks)
    cases = [disc_maps(rng, b), np.zeros((b, 100, 100), np.float32)]
    cases += [(rng.random((b, 100, 100)) < d).astype(np.float32) for d in (0.002, 0.01)]
    border = np.zeros((b, 100, 100), np.float32)
    border[:, [0, -1], ::7] = 1.0  # cells on the map's edge, where the padding takes part
    border[:, ::5, [0, -1]] = 1.0
    cases.append(border)
    with torch.inference_mode():
        for maps in cases:
            x = as_input(maps)
            assert_close(scatter(x), scatter.plain(x))
    assert scatter.scatter_calls == len(cases)  # every case took the scatter path


def test_an_empty_map_gives_the_background_exactly(blocks):
    scatter = ScatterBlocks(blocks)
    x = as_input(np.zeros((3, 100, 100), np.float32))
    with torch.inference_mode():
        assert torch.equal(scatter(x), scatter.plain(x))


def test_taps_land_where_a_brute_force_convolution_puts_them(rng):
    """The kernels alone: a random sparse difference on a random background, convolved by
    scattering, against ``F.conv2d`` of background + difference at every cell; outside the
    dilated cells the convolution is the background's."""
    b, h, w, c_in, c_out = 3, 11, 9, 4, 5
    conv = torch.nn.Conv2d(c_in, c_out, 3, padding=1)
    bg = torch.randn(1, c_in, h, w)
    delta = torch.zeros(b, c_in, h, w)
    at = rng.random((b, h, w)) < 0.1
    at[0, 0, 0] = at[1, h - 1, w - 1] = True  # corners: taps fall off the map
    delta.permute(0, 2, 3, 1)[torch.from_numpy(at)] = torch.randn(int(at.sum()), c_in)
    with torch.no_grad():
        want = conv(bg + delta).permute(0, 2, 3, 1).numpy()
        bg_pre = conv(bg)[0].permute(1, 2, 0).contiguous().numpy()
        taps = ScatterBlocks._tap_matrix(conv).numpy()
    x = (bg + delta).permute(0, 2, 3, 1).contiguous().numpy()
    cells, rows = sb._differing(x, bg[0].permute(1, 2, 0).contiguous().numpy())
    assert sorted(map(tuple, cells.tolist())) == sorted(map(tuple, np.argwhere(at).tolist()))
    index, busy = sb._dilated(cells, b, h, w)
    near = np.zeros((b, h, w), bool)  # brute force: within one cell (3x3) of a differing cell
    for r, i, j in np.argwhere(at):
        near[r, max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2] = True
    assert sorted(map(tuple, busy.tolist())) == sorted(map(tuple, np.argwhere(near).tolist()))
    assert ((index >= 0) == near).all()
    acc = sb._background_rows(busy, bg_pre)
    sb._scatter_taps(rows @ taps, cells, index, acc, h, w)
    np.testing.assert_allclose(acc, want[busy[:, 0], busy[:, 1], busy[:, 2]], atol=1e-5)
    # away from the differing cells the convolution is the background's (up to the rounding of
    # a batch of 3 against a batch of 1)
    far = np.argwhere(~near)
    np.testing.assert_allclose(
        want[far[:, 0], far[:, 1], far[:, 2]], np.broadcast_to(bg_pre, want.shape)[~near], atol=1e-6
    )


def test_pooling_takes_the_computed_cells_and_the_background_elsewhere(rng):
    b, h, w, c = 2, 6, 8, 3
    bg_pre = rng.standard_normal((h, w, c)).astype(np.float32)
    full = np.broadcast_to(bg_pre, (b, h, w, c)).copy()
    cells = np.array([[0, 1, 1], [1, 5, 7], [1, 2, 4]])
    index, busy = sb._dilated(cells, b, h, w)
    acc = rng.standard_normal((len(busy), c)).astype(np.float32)
    full[busy[:, 0], busy[:, 1], busy[:, 2]] = acc
    pooled = np.maximum(full.reshape(b, h // 2, 2, w // 2, 2, c).max(axis=(2, 4)), 0.0)
    out_cells, values = sb._pool_relu(acc, index, busy, bg_pre)
    windows = {(r, i // 2, j // 2) for r, i, j in busy.tolist()}
    assert sorted(map(tuple, out_cells.tolist())) == sorted(windows)
    assert np.array_equal(values, pooled[out_cells[:, 0], out_cells[:, 1], out_cells[:, 2]])


def test_inputs_it_cannot_scatter_run_the_plain_blocks(blocks, rng, monkeypatch):
    scatter = ScatterBlocks(blocks)
    odd = as_input(disc_maps(rng, 2, 98, 98))  # block 3 would pool a 49 x 49 map
    with torch.inference_mode():
        assert torch.equal(scatter(odd), scatter.plain(odd))
    x = as_input(disc_maps(rng, 2))
    with torch.no_grad():
        want = scatter.plain(x)
    got = scatter(x.clone().requires_grad_(True))  # autograd on: the plain blocks, with a graph
    assert got.requires_grad and torch.equal(got.detach(), want)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        scatter(x)
    assert scatter.scatter_calls == 0
    monkeypatch.setattr(sb, "MAX_DIFFERING_SHARE", 0.0)  # every input counts as too full
    with torch.inference_mode():
        assert torch.equal(scatter(x), scatter.plain(x))
    assert scatter.scatter_calls == 0


def test_fast_policy_scatters_and_acts_as_the_plain_blocks():
    """Whole policy, shipped triangulation weights, maps of a real converging team."""
    from bulletform.envs import FormationEnv
    from bulletform.policy.checkpoint import load_policy

    policy = load_policy("triangulation", fast=True)
    fast = policy._fast[0]
    assert isinstance(fast.model.encoder.blocks, ScatterBlocks)
    plain = FastPolicy(policy.model)
    plain.model.encoder.blocks = plain.model.encoder.blocks.blocks
    env = FormationEnv(num_robots=7)
    obs, _ = env.reset(seed=12)
    try:
        for _ in range(8):
            a = fast.act(obs["occupancy"], obs["gso"])
            want = plain.act(obs["occupancy"], obs["gso"])
            np.testing.assert_allclose(a, want, atol=1e-5)
            np.testing.assert_allclose(
                a, policy.model.act_batched(obs["occupancy"], obs["gso"]), atol=1e-4
            )
            obs, *_ = env.step(a)
    finally:
        env.close()
    assert fast.model.encoder.blocks.scatter_calls > 0
    assert not isinstance(FastPolicy(policy.model, bf16=True).model.encoder.blocks, ScatterBlocks)

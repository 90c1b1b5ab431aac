"""The lookup first block (bulletform.policy.binary_map) against the convolution it replaces."""

import numpy as np
import pytest
import torch

from bulletform.policy import FormationPolicy
from bulletform.policy.binary_map import MAX_OCCUPIED_SHARE, BinaryMapBlock
from bulletform.policy.fast import FastPolicy, fused_copy

CL = torch.channels_last


@pytest.fixture(scope="module")
def fused():
    torch.manual_seed(5)
    model = FormationPolicy().eval()
    with torch.no_grad():  # biases of both signs, so that ReLU clips part of the first block
        model.encoder.blocks[0][1].bias.normal_(0.0, 0.5)
    return fused_copy(model).to(memory_format=CL)


def disc_maps(rng, b, h=100, w=100, robots=4):
    """0/1 maps with a few robot-like rings of occupied cells (as LIDAR returns mark them)."""
    maps = np.zeros((b, h, w), dtype=np.float32)
    for m in maps:
        for _ in range(robots):
            cy, cx, r = rng.uniform(-3, h + 3), rng.uniform(-3, w + 3), rng.uniform(1.0, 3.0)
            t = rng.uniform(0, 2 * np.pi, 60)
            y, x = (
                np.round(cy + r * np.sin(t)).astype(int),
                np.round(cx + r * np.cos(t)).astype(int),
            )
            ok = (y >= 0) & (y < h) & (x >= 0) & (x < w)
            m[y[ok], x[ok]] = 1.0
    return maps


def as_input(maps):
    return (
        torch.from_numpy(np.ascontiguousarray(maps, dtype=np.float32))
        .unsqueeze(1)
        .contiguous(memory_format=CL)
    )


def test_pattern_table_is_bias_plus_the_occupied_weights(fused):
    """Entry k of the table is the bias plus the kernel weights at the set bits of k (by hand)."""
    conv = fused.encoder.blocks[0][0]
    table = BinaryMapBlock(fused.encoder.blocks[0]).table(3, 100, 100)
    w, bias = conv.weight.detach()[:, 0].numpy(), conv.bias.detach().numpy()  # (C, 3, 3), (C,)
    for k in range(512):
        expected = bias.astype(np.float64).copy()
        for bit in range(9):
            if k >> bit & 1:
                expected += w[:, bit // 3, bit % 3]
        np.testing.assert_allclose(table[k], expected, rtol=0, atol=1e-5)


@pytest.mark.parametrize("b", [1, 2, 5, 9, 20])
def test_lookup_equals_the_convolution_to_the_last_bit(fused, rng, b):
    block = fused.encoder.blocks[0]
    lookup = BinaryMapBlock(block)
    cases = [disc_maps(rng, b), np.zeros((b, 100, 100), np.float32)]
    cases += [(rng.random((b, 100, 100)) < d).astype(np.float32) for d in (0.002, 0.02, 0.045)]
    full = np.zeros((b, 100, 100), np.float32)
    full[:, [0, -1], :] = 1.0  # the border rows, where the padding takes part
    full[:, :, [0, -1]] = 1.0
    cases.append(full)
    with torch.inference_mode():
        for maps in cases:
            x = as_input(maps)
            want, got = block(x), lookup(x)
            assert got.shape == want.shape and got.stride() == want.stride()
            assert torch.equal(got, want)
            # and the next block, which sees the memory layout too, agrees as well
            assert torch.equal(fused.encoder.blocks[1](got), fused.encoder.blocks[1](want))


def test_lookup_on_odd_map_sizes(fused, rng):
    block = fused.encoder.blocks[0]
    lookup = BinaryMapBlock(block)
    for h, w in [(99, 101), (101, 99), (75, 77)]:
        x = as_input(disc_maps(rng, 3, h, w, robots=8))
        with torch.inference_mode():
            assert torch.equal(lookup(x), block(x))


def test_inputs_it_does_not_handle_go_through_the_convolution(fused, rng):
    block = fused.encoder.blocks[0]
    lookup = BinaryMapBlock(block)
    grey = (rng.random((4, 100, 100)) < 0.01) * 0.5  # not 0/1
    dense = rng.random((4, 100, 100)) < 2 * MAX_OCCUPIED_SHARE
    small = rng.random((2, 40, 40)) < 0.02  # too small to hold the 512 patterns
    with torch.inference_mode():
        for maps in (grey, dense, small):
            x = as_input(maps)
            assert torch.equal(lookup(x), block(x))
    x = as_input(disc_maps(rng, 2))
    with torch.no_grad():
        want = block(x)
    got = lookup(x.clone().requires_grad_(True))  # autograd on: the convolution, with a graph
    assert got.requires_grad and torch.equal(got.detach(), want)


def test_first_use_check_rejects_a_table_one_ulp_off(fused):
    lookup = BinaryMapBlock(fused.encoder.blocks[0])
    table = lookup.table(4, 100, 100)
    assert table is not None and lookup._reproduces(table, 4, 100, 100)
    off = table.copy()
    lone = 0b000010000  # the pattern of a lone occupied cell
    off[lone] = np.nextafter(off[lone], np.float32(np.inf))
    assert not lookup._reproduces(off, 4, 100, 100)


def test_wrapping_anything_else_is_refused(fused):
    with pytest.raises(ValueError, match="BinaryMapBlock wraps"):
        BinaryMapBlock(fused.encoder.blocks[1])  # 32 input channels, no pool
    unfused = FormationPolicy().eval().encoder.blocks[0]  # batch-norm still there, ReLU first
    assert not BinaryMapBlock.fits(unfused) and BinaryMapBlock.fits(fused.encoder.blocks[0])
    bf16 = FastPolicy(FormationPolicy().eval(), bf16=True)
    assert not isinstance(bf16.model.encoder.blocks[0], BinaryMapBlock)


def test_fast_policy_with_lookup_acts_as_without(rng):
    """Whole policy, shipped triangulation weights, maps of a real converging team."""
    from bulletform.policy.checkpoint import load_policy

    policy = load_policy("triangulation", fast=True)
    fast = policy._fast[0]
    assert isinstance(fast.model.encoder.blocks[0], BinaryMapBlock)
    plain = FastPolicy(policy.model)  # the same scattered blocks, after the convolution
    plain.model.encoder.blocks.blocks[0] = plain.model.encoder.blocks[0].block
    assert_acts_alike(fast, plain, num_robots=6, seed=11)


def assert_acts_alike(fast, plain, num_robots, seed, steps=8):
    """``fast`` drives a team for ``steps`` steps; ``plain`` must give its actions bit for bit."""
    from bulletform.envs import FormationEnv

    env = FormationEnv(num_robots=num_robots)
    obs, _ = env.reset(seed=seed)
    try:
        for _ in range(steps):
            a = fast.act(obs["occupancy"], obs["gso"])
            assert np.array_equal(a, plain.act(obs["occupancy"], obs["gso"]))
            obs, *_ = env.step(a)
    finally:
        env.close()

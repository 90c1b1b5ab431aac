"""The tiled CNN blocks (bulletform.policy.tiled) against the plain blocks they wrap."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from bulletform.policy import FormationPolicy
from bulletform.policy import tiled as tiled_module
from bulletform.policy.binary_map import BinaryMapBlock
from bulletform.policy.fast import FastPolicy, fused_copy
from bulletform.policy.tiled import TiledBlocks, tile_origins, tileable
from tests.test_binary_map import as_input, assert_acts_alike, disc_maps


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


@pytest.fixture(scope="module")
def crops_round_alike(blocks):
    """Whether this CPU's kernels convolve a padding-free crop as they do the whole padded map
    (else the first-use check must send every shape to the plain blocks): checked directly."""
    torch.manual_seed(0)
    with torch.inference_mode():
        for k in (1, 2):
            conv = blocks[k][0]
            x = torch.randn(3, conv.in_channels, 50, 50).contiguous(
                memory_format=torch.channels_last
            )
            whole = F.conv2d(x, conv.weight, conv.bias, padding=1)
            padded = F.pad(x, (1, 1, 1, 1))
            crops = torch.stack([padded[1, :, 9:15, 20:26], padded[2, :, 0:6, 44:50]])
            part = F.conv2d(
                crops.contiguous(memory_format=torch.channels_last), conv.weight, conv.bias
            )
            if not (
                torch.equal(part[0], whole[1, :, 9:13, 20:24])
                and torch.equal(part[1], whole[2, :, 0:4, 44:48])
            ):
                return False
    return True


def test_tile_origins_cover_every_cell_and_stay_inside():
    assert tile_origins(50, 8).tolist() == [0, 8, 16, 24, 32, 40, 42]
    assert tile_origins(25, 4).tolist() == [0, 4, 8, 12, 16, 20, 21]
    assert tile_origins(8, 8).tolist() == [0]
    for size, tile in [(50, 4), (49, 6), (12, 4), (7, 2)]:
        covered = np.zeros(size, bool)
        for y in tile_origins(size, tile).tolist():
            assert 0 <= y <= size - tile
            covered[y : y + tile] = True
        assert covered.all()


def test_which_blocks_are_tiled(blocks):
    """Blocks 2 (conv) and 3 (conv + pool 2) of Table 1; not block 4 (stride 2, no padding), not
    block 5 (pool 3), not the first (the lookup), and nothing with its batch-norm unfolded."""
    assert TiledBlocks(blocks).tiled == [1, 2]
    assert [tileable(b) for b in blocks] == [False, True, True, False, False]
    unfused = FormationPolicy().eval().encoder.blocks
    assert not any(tileable(b) for b in unfused) and TiledBlocks(unfused).tiled == []
    with pytest.raises(ValueError, match="even"):
        TiledBlocks(blocks, tile=5)


@pytest.mark.parametrize("b", [1, 2, 5, 9, 20])
def test_tiles_equal_the_plain_blocks_to_the_last_bit(blocks, rng, b, crops_round_alike):
    tiled = TiledBlocks(blocks)
    cases = [disc_maps(rng, b), np.zeros((b, 100, 100), np.float32)]
    cases += [(rng.random((b, 100, 100)) < d).astype(np.float32) for d in (0.002, 0.02, 0.1)]
    border = np.zeros((b, 100, 100), np.float32)
    border[:, [0, -1], ::7] = 1.0  # cells on the map's edge, where the padding takes part
    border[:, ::5, [0, -1]] = 1.0
    cases.append(border)
    with torch.inference_mode():
        for maps in cases:
            x = as_input(maps)
            got, want = tiled(x), tiled.plain(x)
            assert got.shape == want.shape and torch.equal(got, want)
            # and it was the tiles that gave it, wherever the kernels allow
            assert tiled._exact[tuple(x.shape)] == crops_round_alike


@pytest.mark.parametrize("tile", [2, 4, 6, 8, 16])
def test_any_tile_size_gives_the_same_output(blocks, rng, tile, monkeypatch):
    monkeypatch.setattr(tiled_module, "MAX_BUSY_SHARE", 1.0)  # large tiles are mostly busy
    x = as_input(disc_maps(rng, 3, robots=6))
    tiled = TiledBlocks(blocks, tile=tile)
    with torch.inference_mode():
        assert torch.equal(tiled(x), tiled.plain(x))
    assert tiled.tiles_run > 0


def test_convolves_exactly_the_tiles_whose_receptive_field_changed(blocks):
    """One occupied cell in the middle of map 1 of 3: the cells that differ from the empty
    map's input, found here by brute force, decide which tiles run (in both tiled blocks)."""
    maps = np.zeros((3, 100, 100), np.float32)
    maps[1, 47, 61] = 1.0
    x, empty = as_input(maps), as_input(np.zeros_like(maps))
    tiled = TiledBlocks(blocks, tile=4)
    expected = 0
    with torch.inference_mode():
        h, h0 = x, empty
        for k, block in enumerate(blocks):
            if k in tiled.tiled:
                differs = (h != h0).any(dim=1).numpy()  # (B, H, W)
                assert differs[[0, 2]].sum() == 0 and differs[1].sum() > 0
                size = differs.shape[1]
                for r in range(3):
                    for y in tile_origins(size, 4).tolist():
                        for x0 in tile_origins(size, 4).tolist():
                            lo_y, lo_x = max(y - 1, 0), max(x0 - 1, 0)
                            expected += differs[r, lo_y : y + 5, lo_x : x0 + 5].any()
            h, h0 = block(h), block(h0)
        got = tiled(x)
    assert torch.equal(got, tiled.plain(x))
    assert 0 < tiled.tiles_run == expected


def test_shapes_it_cannot_tile_and_other_inputs_run_the_plain_blocks(blocks, rng):
    tiled = TiledBlocks(blocks)
    odd = as_input(disc_maps(rng, 2, 98, 98))  # block 3 would pool a 49 x 49 map
    with torch.inference_mode():
        assert torch.equal(tiled(odd), tiled.plain(odd))
    assert tiled.tiles_run == 0
    x = as_input(disc_maps(rng, 2))
    with torch.no_grad():
        want = tiled.plain(x)
    got = tiled(x.clone().requires_grad_(True))  # autograd on: the plain blocks, with a graph
    assert got.requires_grad and torch.equal(got.detach(), want)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        tiled(x)
    assert tiled.tiles_run == 0


def test_first_use_check_falls_back_when_a_tile_is_missed(blocks, rng, monkeypatch):
    """A kernel that rounded a crop differently would show as a wrong tile; drop one to see
    that the first input of a shape catches it and that shape then runs the plain blocks."""
    real = tiled_module._busy_tiles
    monkeypatch.setattr(tiled_module, "_busy_tiles", lambda *a: real(*a)[1:])
    tiled = TiledBlocks(blocks)
    x = as_input(disc_maps(rng, 2))
    with torch.inference_mode():
        assert torch.equal(tiled(x), tiled.plain(x))
        assert tiled._exact[tuple(x.shape)] is False
        run = tiled.tiles_run
        assert torch.equal(tiled(x), tiled.plain(x))
    assert tiled.tiles_run == run


def test_fast_policy_tiles_and_acts_as_the_plain_blocks():
    """Whole policy, shipped triangulation weights, maps of a real converging team."""
    from bulletform.policy.checkpoint import load_policy

    policy = load_policy("triangulation", fast=True)
    fast = policy._fast[0]
    assert isinstance(fast.model.encoder.blocks, TiledBlocks)
    plain = FastPolicy(policy.model)
    plain.model.encoder.blocks = plain.model.encoder.blocks.blocks
    assert_acts_alike(fast, plain, num_robots=7, seed=12)
    assert fast.model.encoder.blocks.tiles_run > 0
    assert not isinstance(FastPolicy(policy.model, bf16=True).model.encoder.blocks, TiledBlocks)


def test_maps_full_of_scattered_cells_convolve_whole(blocks, rng, monkeypatch):
    """Uniformly scattered cells make most tiles busy, where crops cost more than the map: the
    block convolves whole (same output), unless the share limit is lifted."""
    x = as_input((rng.random((4, 100, 100)) < 0.02).astype(np.float32))
    tiled = TiledBlocks(blocks)
    with torch.inference_mode():
        assert torch.equal(tiled(x), tiled.plain(x))
        assert tiled.tiles_run == 0
        monkeypatch.setattr(tiled_module, "MAX_BUSY_SHARE", 1.0)
        assert torch.equal(tiled(x), tiled.plain(x))
    assert tiled.tiles_run > 0

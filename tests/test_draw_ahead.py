"""Draws made ahead (bulletform.sim.draw_ahead) give the numbers and generator state of direct draws."""

import multiprocessing

import numpy as np

from bulletform.sim.draw_ahead import DrawAhead


def draw(rng, n, scale=1.0):
    return scale * rng.standard_normal((n, 7)), rng.random((n, 3)) < 0.5


def test_a_started_draw_is_the_direct_draw_and_moves_the_generator_as_it_would():
    ahead = DrawAhead(draw)
    rng, twin = np.random.default_rng(7), np.random.default_rng(7)
    for n in (3, 3, 5):
        ahead.start(rng, n)
        got, want = ahead(rng, n), draw(twin, n)
        assert all(np.array_equal(g, w) for g, w in zip(got, want, strict=True))
        assert rng.bit_generator.state == twin.bit_generator.state
    assert ahead.hits == 3


def test_starting_the_same_draw_again_keeps_the_one_started():
    """The env starts the next scan's draws after each observation and again before the
    physics step: the second start of the same draw must not draw twice."""
    calls = []

    def counted(rng, n):
        calls.append(n)
        return draw(rng, n)

    ahead = DrawAhead(counted)
    rng, twin = np.random.default_rng(11), np.random.default_rng(11)
    ahead.start(rng, 4)
    ahead.start(rng, 4)
    assert np.array_equal(ahead(rng, 4)[0], draw(twin, 4)[0]) and calls == [4]
    ahead.start(rng, 4)
    rng.random(), twin.random()  # the generator moved: a new start replaces the stale one
    ahead.start(rng, 4)
    assert np.array_equal(ahead(rng, 4)[0], draw(twin, 4)[0]) and calls == [4, 4, 4]
    assert ahead.hits == 2 and rng.bit_generator.state == twin.bit_generator.state


def test_a_stale_start_is_dropped():
    """If the generator moved, or the arguments changed, since the start, the call draws afresh."""
    ahead = DrawAhead(draw)
    rng, twin = np.random.default_rng(8), np.random.default_rng(8)
    ahead.start(rng, 4)
    rng.random(), twin.random()  # someone else draws in between
    assert np.array_equal(ahead(rng, 4)[0], draw(twin, 4)[0])
    ahead.start(rng, 4)
    assert np.array_equal(ahead(rng, 6)[0], draw(twin, 6)[0])  # another team size
    ahead.start(rng, 4, 1.0)
    assert np.array_equal(ahead(rng, 4, 0.5)[0], draw(twin, 4, 0.5)[0])  # another argument
    assert ahead.hits == 0 and rng.bit_generator.state == twin.bit_generator.state


def test_a_forked_child_draws_afresh_and_the_parent_keeps_its_start():
    """The worker thread does not survive a fork (evaluation forks its workers)."""
    ahead = DrawAhead(draw)
    rng, twin = np.random.default_rng(10), np.random.default_rng(10)
    want = draw(twin, 3)[0]
    ahead.start(rng, 3)
    ctx = multiprocessing.get_context("fork")
    queue = ctx.SimpleQueue()
    child = ctx.Process(target=lambda: queue.put((ahead(rng, 3)[0], ahead.hits)))
    child.start()
    got, child_hits = queue.get()
    child.join(30)
    assert child.exitcode == 0 and child_hits == 0 and np.array_equal(got, want)
    assert np.array_equal(ahead(rng, 3)[0], want) and ahead.hits == 1


def test_other_bit_generators_draw_directly():
    ahead = DrawAhead(draw)
    rng, twin = np.random.Generator(np.random.MT19937(9)), np.random.Generator(np.random.MT19937(9))
    ahead.start(rng, 2)
    assert np.array_equal(ahead(rng, 2)[0], draw(twin, 2)[0]) and ahead.hits == 0


def test_env_maps_and_stream_are_the_same_with_and_without_drawing_ahead():
    from bulletform.envs import FormationEnv

    def run(ahead: bool):
        env = FormationEnv(num_robots=5)
        if not ahead:
            env.lidar.prefetch_draws = lambda rng, n: None
        obs, info = env.reset(seed=21)
        maps = [obs["occupancy"]]
        for k in range(12):
            if k == 6:  # someone draws between an observation and the next step
                env.np_random.random()
            obs, _, _, _, info = env.step(info["expert_action"])
            maps.append(obs["occupancy"])
        out = np.array(maps), env.np_random.bit_generator.state, env.lidar._ahead.hits
        env.close()
        return out

    (a, sa, hits), (b, sb, none) = run(True), run(False)
    assert hits == 12 and none == 0
    assert np.array_equal(a, b) and sa == sb and a.sum() > 0

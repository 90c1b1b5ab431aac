"""Random draws made ahead of time in a worker thread, with the same numbers and generator state.

:class:`DrawAhead` runs ``draw(rng, *args)`` on a copy of ``rng`` while the caller does other
work (numpy releases the GIL while it fills arrays); the next call with the same arguments and a
generator in the copied state takes the result and moves the generator on as the draws would
have. Anything else is drawn afresh.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

_workers: dict[int, ThreadPoolExecutor] = {}  # one worker thread per process (forks get their own)
_workers_lock = threading.Lock()


def _worker() -> ThreadPoolExecutor:
    pid = os.getpid()
    with _workers_lock:
        if pid not in _workers:
            _workers[pid] = ThreadPoolExecutor(max_workers=1, thread_name_prefix="draw-ahead")
        return _workers[pid]


class DrawAhead:
    """``ahead(rng, *args)`` returns ``draw(rng, *args)``; ``ahead.start(rng, *args)`` begins
    that call early. ``draw`` must depend on nothing but its arguments.

    Exact by construction: a started draw is used only if, when it is asked for, ``rng`` is in
    the state it was started from and ``args`` are equal (same process), so the numbers are the
    ones a direct call would draw; ``rng`` is then set to the state the draw left its copy in.
    Only PCG64 generators (numpy's and Gymnasium's default) are drawn ahead; others draw directly.
    """

    def __init__(self, draw):
        self.draw = draw
        self._pending: tuple | None = None  # (pid, args, state before, copy, future)
        self.hits = 0  # draws served from a started draw (for tests and profiling)

    def start(self, rng: np.random.Generator, *args) -> None:
        """Begin ``draw(rng, *args)`` in the worker thread; nothing new if the draw already
        started is the same one (same process, arguments and generator state)."""
        if self._started(self._pending, rng, args):
            return
        self._pending = None
        if type(rng.bit_generator) is not np.random.PCG64:
            return
        state = rng.bit_generator.state
        copy = np.random.Generator(np.random.PCG64())
        copy.bit_generator.state = state
        future: Future = _worker().submit(self.draw, copy, *args)
        self._pending = (os.getpid(), args, state, copy, future)

    @staticmethod
    def _started(pending: tuple | None, rng: np.random.Generator, args: tuple) -> bool:
        """Whether ``pending`` is this very draw: same process, arguments and generator state."""
        if pending is None:
            return False
        pid, started_args, state, _, _ = pending
        return pid == os.getpid() and started_args == args and rng.bit_generator.state == state

    def __call__(self, rng: np.random.Generator, *args):
        pending, self._pending = self._pending, None
        if pending is not None and self._started(pending, rng, args):
            _, _, _, copy, future = pending
            result = future.result()
            rng.bit_generator.state = copy.bit_generator.state
            self.hits += 1
            return result
        return self.draw(rng, *args)

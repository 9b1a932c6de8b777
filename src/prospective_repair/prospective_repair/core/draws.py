"""A random stream drawn ahead in blocks, for compiled steps, that stays one stream.

Compiled code cannot unbox a ``numpy.random.Generator`` cheaply (about 7 us a call, more than a
whole step), so the learner's per-step choices read uniform numbers from a block drawn ahead:
``Generator.random(n)`` gives the same numbers as ``n`` calls of ``random()``. Whoever else needs
the generator (a new Q table, the tree's seed, a checkpoint, the flat kernel) asks
``DrawBlock.generator()``, which first puts it where single draws would have left it: its state at
the block's start, then the numbers used drawn again (any bit generator; at most a block, a few
microseconds, and only at the rare points where something else draws). So every consumer sees
the same stream as if each number had been drawn on its own.
"""

from __future__ import annotations

import numpy as np

BLOCK = 4096  # numbers drawn ahead at a time
STEP_DRAWS = 2  # the most numbers one choice draws (rules.choose)


class DrawBlock:
    """``source`` is what compiled code reads, ``(draws, pos)``; call ``ready()`` before each
    choice (or ``ready(n)`` before ``n`` of them) and ``generator()`` for any other use."""

    def __init__(self, rng: np.random.Generator, block: int | None = None) -> None:
        block = BLOCK if block is None else block
        if block < STEP_DRAWS:
            raise ValueError(f'block {block}: a choice may draw {STEP_DRAWS} numbers')
        self._rng = rng
        self.block = block
        self.draws = np.zeros(block)
        self.pos = np.array([block], dtype=np.int64)  # empty until the first ready()
        self.source = (self.draws, self.pos)
        self._start: dict | None = None  # the generator's state at the block's start

    def ready(self, n: int = 1) -> int:
        """Make room for ``n`` choices in the block (n <= block // STEP_DRAWS); returns how many
        choices are sure to fit (at least ``n``)."""
        left = (self.block - int(self.pos[0])) // STEP_DRAWS
        if left < n:
            self._sync()
            self._start = self._rng.bit_generator.state
            self.draws[:] = self._rng.random(self.block)
            self.pos[0] = 0
            left = self.block // STEP_DRAWS
        return left

    def generator(self) -> np.random.Generator:
        """The generator, where single draws would have left it (the block is then dropped)."""
        self._sync()
        return self._rng

    def _sync(self) -> None:
        if self._start is None:
            return
        self._rng.bit_generator.state = self._start
        self._rng.random(int(self.pos[0]))
        self._start = None
        self.pos[0] = self.block

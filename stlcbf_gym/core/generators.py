"""N robots' random generators, kept as their PCG64 states rather than as N Generator objects.

Each robot's generator is Gymnasium's ``seeding.np_random(seed)`` (a PCG64 ``Generator``),
so its draws are exactly a single env's with that seed. A ``Generator`` with its bit
generator and seed sequence costs about 0.7 kB; its whole state is six 64-bit words
(the 128-bit state and increment, the buffered 32-bit half-draw and its flag), 48 B.
Generators are rebuilt, a chunk of robots at a time, only for the robots that draw.
"""
from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from gymnasium.utils import seeding

#: robots whose generators exist at once while drawing
CHUNK = 1024
_LOW = (1 << 64) - 1


class RobotGenerators:
    """The generators of N robots as an (N, 6) uint64 table of PCG64 states.

    Args:
        n: N >= 1. Every robot starts with the all-zero state; :meth:`seed` each robot
            before it draws.
    """

    def __init__(self, n: int):
        self.states = np.zeros((n, 6), dtype=np.uint64)
        self._pool: list[np.random.Generator] = []

    def seed(self, index, seeds) -> None:
        """Give robot ``index[j]`` the generator ``seeding.np_random(seeds[j])`` (None: fresh
        OS entropy; Gymnasium's checks of the seed apply)."""
        for i, s in zip(np.asarray(index).tolist(), seeds):
            self._save(i, seeding.np_random(s)[0])

    def drawing(self, index) -> Iterator[tuple[np.ndarray, list[np.random.Generator]]]:
        """Yield ``(chunk, generators)`` over robots ``index`` (k,) in chunks of at most
        :data:`CHUNK`: ``generators[j]`` is robot ``chunk[j]``'s generator, which draws on
        from its kept state; the states it reaches are kept when the next chunk is asked
        for (or the loop ends or is left)."""
        index = np.asarray(index, dtype=np.int64)
        for start in range(0, len(index), CHUNK):
            chunk = index[start:start + CHUNK]
            rngs = self._load(chunk)
            try:
                yield chunk, rngs
            finally:
                for i, rng in zip(chunk.tolist(), rngs):
                    self._save(i, rng)

    def _load(self, chunk: np.ndarray) -> list[np.random.Generator]:
        while len(self._pool) < len(chunk):
            self._pool.append(np.random.Generator(np.random.PCG64(0)))
        rngs = self._pool[: len(chunk)]
        for row, rng in zip(self.states[chunk].tolist(), rngs):
            rng.bit_generator.state = {"bit_generator": "PCG64",
                                       "state": {"state": row[0] << 64 | row[1], "inc": row[2] << 64 | row[3]},
                                       "has_uint32": row[4], "uinteger": row[5]}
        return rngs

    def _save(self, i: int, rng: np.random.Generator) -> None:
        state = rng.bit_generator.state
        s, inc = state["state"]["state"], state["state"]["inc"]
        self.states[i] = (s >> 64, s & _LOW, inc >> 64, inc & _LOW, state["has_uint32"], state["uinteger"])

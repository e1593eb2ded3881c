"""Stable seeds: every random draw of the world comes from a generator keyed by a tuple.

Python's ``hash()`` is salted per process, so it is never used: keys are hashed with BLAKE2b,
and the digest seeds ``numpy.random.default_rng``. The same key gives the same stream on
every machine and in every process (DataLoader workers included).
"""

from __future__ import annotations

import hashlib

import numpy as np

__all__ = ["stable_hash", "rng_for"]


def stable_hash(*parts: object, digest_size: int = 16) -> str:
    """Hex digest of the ``repr`` of ``parts``; only ints, floats, strings and tuples of them
    should be passed, since their ``repr`` is stable across processes and platforms."""
    for p in parts:
        if not isinstance(p, int | float | str | bool | tuple):
            raise TypeError(f"stable_hash takes ints, floats, strings and tuples, got {type(p).__name__}")
    return hashlib.blake2b(repr(parts).encode(), digest_size=digest_size).hexdigest()


def rng_for(*parts: object) -> np.random.Generator:
    """A NumPy generator seeded from ``stable_hash(*parts)``."""
    return np.random.default_rng(int(stable_hash(*parts), 16))

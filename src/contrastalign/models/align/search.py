"""Derivative-free maximisation used by the aligners: grid local maxima and pattern search."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import ndimage

__all__ = ["grid_local_maxima", "pattern_search"]


def grid_local_maxima(values: np.ndarray, shape: tuple[int, ...], k: int) -> np.ndarray:
    """Flat indices of the (at most) ``k`` highest local maxima of ``values`` laid out on a grid
    of ``shape`` (3 x ... x 3 neighbourhoods, edges included), best first."""
    grid = np.asarray(values, dtype=np.float64).reshape(shape)
    peak = grid == ndimage.maximum_filter(grid, size=3, mode="nearest")
    idx = np.flatnonzero(peak.ravel())
    return idx[np.argsort(-grid.ravel()[idx], kind="stable")][:k]


def pattern_search(
    fn: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    steps: np.ndarray,
    min_fraction: float = 1 / 8,
    max_rounds: int = 200,
) -> tuple[np.ndarray, float]:
    """Maximise ``fn`` (candidates (K, D) -> (K,) scores) by compass search from ``x0`` (D,).

    Each round scores ``x`` and ``x +- steps[d]`` along every dimension with a non-zero step (in
    one call), moves to the best, and halves every step when none beats ``x``; it stops when the
    steps have shrunk to ``min_fraction`` of their start. Returns ``(x, fn(x))``."""
    x = np.asarray(x0, dtype=np.float64).copy()
    steps = np.asarray(steps, dtype=np.float64).copy()
    dims = np.flatnonzero(steps > 0)
    if len(dims) == 0:
        return x, float(fn(x[None])[0])
    floor = steps[dims] * min_fraction
    best = None
    for _ in range(max_rounds):
        cand = np.repeat(x[None], 1 + 2 * len(dims), 0)
        for j, d in enumerate(dims):
            cand[1 + 2 * j, d] -= steps[d]
            cand[2 + 2 * j, d] += steps[d]
        vals = fn(cand)
        b = int(np.argmax(vals))
        best = float(vals[b])
        if b == 0:
            steps[dims] *= 0.5
            if np.all(steps[dims] < floor):
                break
        else:
            x = cand[b]
    return x, best

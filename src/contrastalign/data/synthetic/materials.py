"""Surface appearance: a tileable noise texture and the patterns that paint primitives.

A primitive's material is two colours ``a``/``b`` (display RGB in [0, 1]), a pattern that
chooses between them from the hit point in the primitive's local frame, a pattern period (m),
and LiDAR reflectivities ``refl_a``/``refl_b`` (the pattern applies to LiDAR intensity too: a
traffic cone's band is retro-reflective). Patterns are what let the camera tell geometrically
similar classes apart (see ``assets.py``).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = [
    "PLAIN",
    "STRIPES_Z",
    "BAND_MID",
    "HAZARD",
    "WINDOWS",
    "GLASS",
    "BAND_WINDOWS",
    "RIBS",
    "NOISE_MIX",
    "CHECKER",
    "noise_tile",
    "sample_noise",
    "pattern_weight",
]

PLAIN, STRIPES_Z, BAND_MID, HAZARD, WINDOWS, GLASS, BAND_WINDOWS, RIBS, NOISE_MIX, CHECKER = range(10)
_TILE = 256


@lru_cache(maxsize=1)
def noise_tile() -> np.ndarray:
    """(256, 256) float32 tileable value noise in [0, 1] (3 octaves), fixed for every process."""
    rng = np.random.default_rng(20240611)
    out = np.zeros((_TILE, _TILE), dtype=np.float64)
    for cells, weight in ((8, 0.5), (32, 0.3), (128, 0.2)):
        grid = rng.random((cells, cells))
        # Bilinear upsampling with wrap-around keeps the tile seamless.
        coords = np.arange(_TILE) * cells / _TILE
        i0 = np.floor(coords).astype(int)
        f = coords - i0
        f = f * f * (3 - 2 * f)
        i1 = (i0 + 1) % cells
        rows = grid[i0] * (1 - f)[:, None] + grid[i1] * f[:, None]
        out += weight * (rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :])
    out = (out - out.min()) / (out.max() - out.min())
    return out.astype(np.float32)


def sample_noise(
    x: np.ndarray, y: np.ndarray, texel_m: float, offset: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """Nearest-texel lookup of ``noise_tile`` at metric (x, y), one texel = ``texel_m`` metres."""
    tile = noise_tile()
    # The tile is 256 wide, so "& 255" is the (fast) wrap-around.
    i = np.floor(x * (1.0 / texel_m) + offset[0]).astype(np.int64) & (_TILE - 1)
    j = np.floor(y * (1.0 / texel_m) + offset[1]).astype(np.int64) & (_TILE - 1)
    return tile[j, i]


def _frac(x: np.ndarray) -> np.ndarray:
    return x - np.floor(x)


def pattern_weight(
    pattern: np.ndarray,
    p_local: np.ndarray,
    n_local: np.ndarray,
    half: np.ndarray,
    period: np.ndarray,
    p_world: np.ndarray,
) -> np.ndarray:
    """Weight of colour ``b`` (0 = colour a, 1 = colour b) for K surface hits.

    Args:
        pattern: (K,) pattern ids.
        p_local: (K, 3) hit point in the primitive frame (origin at its centre, x along yaw).
        n_local: (K, 3) unit surface normal in the primitive frame.
        half: (K, 3) half-extents of the primitive's bounding box.
        period: (K,) pattern period (m).
        p_world: (K, 3) hit point in the world frame (for noise, which must not swim with motion
            of static clutter; movers do not use it).
    """
    K = len(pattern)
    w = np.zeros(K, dtype=np.float32)
    if K == 0:
        return w
    lx, ly, lz = p_local[:, 0], p_local[:, 1], p_local[:, 2]
    vertical = np.abs(n_local[:, 2]) < 0.5
    # Horizontal coordinate along a vertical face: x on the +-y faces, y on the +-x faces.
    h = np.where(np.abs(n_local[:, 1]) > np.abs(n_local[:, 0]), lx, ly)
    zf = (lz + half[:, 2]) / np.maximum(2 * half[:, 2], 1e-6)  # 0 at the bottom, 1 at the top
    per = np.maximum(period, 1e-3)
    for pid in np.unique(pattern):
        m = pattern == pid
        if pid == PLAIN:
            continue
        if pid == STRIPES_Z:
            v = _frac((lz[m] + half[m, 2]) / per[m]) < 0.5
        elif pid == BAND_MID:
            v = np.abs(zf[m] - 0.55) < 0.5 * per[m] / np.maximum(2 * half[m, 2], 1e-6)
        elif pid == HAZARD:
            v = _frac((lx[m] + ly[m] + lz[m]) / per[m]) < 0.5
        elif pid == WINDOWS:
            v = vertical[m] & (np.abs(_frac(h[m] / per[m]) - 0.5) < 0.3)
            v &= np.abs(_frac((lz[m] + half[m, 2]) / (1.2 * per[m])) - 0.55) < 0.22
        elif pid == GLASS:
            v = vertical[m] & (_frac(h[m] / per[m]) < 0.82) & (zf[m] > 0.12)
        elif pid == BAND_WINDOWS:
            v = vertical[m] & (zf[m] > 0.45) & (zf[m] < 0.85) & (_frac(h[m] / per[m]) < 0.85)
        elif pid == RIBS:
            v = vertical[m] & (_frac(h[m] / per[m]) < 0.5)
        elif pid == CHECKER:
            q = np.floor(lx[m] / per[m]) + np.floor(ly[m] / per[m]) + np.floor(lz[m] / per[m])
            v = (q % 2) == 1
        elif pid == NOISE_MIX:
            pw = p_world[m]
            w[m] = sample_noise(pw[:, 0] + 0.7 * pw[:, 2], pw[:, 1] - 0.4 * pw[:, 2], per[m].mean() * 0.05)
            continue
        else:
            raise ValueError(f"unknown surface pattern id {pid}")
        w[m] = v
    return w

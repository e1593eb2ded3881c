"""The road layout of a scene and the appearance of the ground.

The main road's centreline starts at the world origin heading +x with constant curvature
``kappa`` (1/m, 0 = straight; left turns positive). Road coordinates are (s, d): arc length
along the centreline and signed lateral offset (left positive). Right-hand traffic: lanes
with d < 0 run towards +s. Across the road, from the centreline: driving lanes, an optional
parking strip, a sidewalk, then terrain. An optional straight crossing road meets the main
road at right angles at ``s = crossing_s``. The ground is the plane z = 0 of the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contrastalign.data.synthetic.materials import sample_noise

__all__ = ["Road", "ASPHALT", "PARKING", "SIDEWALK", "TERRAIN", "MARKING"]

ASPHALT, PARKING, SIDEWALK, TERRAIN, MARKING = range(5)
_STRAIGHT = 1e-9
_LINE_HALF_W = 0.075  # lane markings are 15 cm wide
_DASH_PERIOD, _DASH_ON = 9.0, 3.0

# Display RGB and LiDAR reflectivity per ground region.
_COLOURS = {
    ASPHALT: (0.30, 0.30, 0.31),
    PARKING: (0.36, 0.35, 0.34),
    SIDEWALK: (0.60, 0.58, 0.55),
    MARKING: (0.88, 0.88, 0.86),
}
_GRASS, _SOIL = np.array((0.28, 0.42, 0.17), np.float32), np.array((0.45, 0.38, 0.26), np.float32)
_YELLOW = (0.86, 0.70, 0.18)
_REFLECTIVITY = {ASPHALT: 0.08, PARKING: 0.09, SIDEWALK: 0.16, TERRAIN: 0.12, MARKING: 0.45}
_COLOUR_TABLE = np.array([_COLOURS[ASPHALT], _COLOURS[PARKING], _COLOURS[SIDEWALK], (0, 0, 0)], np.float32)
_REFL_TABLE = np.array([_REFLECTIVITY[c] for c in (ASPHALT, PARKING, SIDEWALK, TERRAIN)], np.float32)


def _mod(x: np.ndarray, period: float) -> np.ndarray:
    """``x mod period`` in [0, period); NumPy's float ``%`` is several times slower."""
    return x - np.floor(x * (1.0 / period)) * period


@dataclass(frozen=True)
class Road:
    kappa: float
    lanes: int
    lane_width: float
    parking_width: float  # 0 = no parking strip
    sidewalk_width: float
    crossing_s: float | None = None  # None = no crossing road
    crossing_lanes: int = 1
    texture_offset: tuple[float, float] = (0.0, 0.0)

    # ------------------------------------------------------------------ cross-section
    @property
    def half_width(self) -> float:
        """|d| of the outer edge of the driving lanes."""
        return self.lanes * self.lane_width

    @property
    def parking_edge(self) -> float:
        return self.half_width + self.parking_width

    @property
    def sidewalk_edge(self) -> float:
        return self.parking_edge + self.sidewalk_width

    @property
    def crossing_half_width(self) -> float:
        return self.crossing_lanes * self.lane_width

    def lane_centre(self, lane: int, forward: bool) -> float:
        """d of lane ``lane`` (0 = next to the centreline) for traffic towards +s (forward)."""
        d = (lane + 0.5) * self.lane_width
        return -d if forward else d

    # ------------------------------------------------------------------ main road frame
    def point(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Road coordinates -> world (..., 2) xy and the centreline heading (...) at s."""
        s = np.asarray(s, dtype=np.float64)
        d = np.asarray(d, dtype=np.float64)
        k = self.kappa
        heading = k * s
        if abs(k) < _STRAIGHT:
            cx, cy = s, np.zeros_like(s)
        else:
            cx, cy = np.sin(heading) / k, (1 - np.cos(heading)) / k
        x = cx - d * np.sin(heading)
        y = cy + d * np.cos(heading)
        return np.stack([x, y], -1), heading

    def frenet(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (..., 2) xy -> (s, d). Exact for |kappa s| < pi."""
        xy = np.asarray(xy, dtype=np.float64)
        x, y = xy[..., 0], xy[..., 1]
        k = self.kappa
        if abs(k) < _STRAIGHT:
            return x.copy(), y.copy()
        R = 1.0 / k
        px, py = x, y - R  # relative to the centre of curvature (0, R)
        dist = np.hypot(px, py)
        d = R - np.sign(R) * dist
        # (p - C) / (R - d) = (sin(k s), -cos(k s)); R - d has the sign of R.
        ang = np.arctan2(px * np.sign(R), -py * np.sign(R))
        return ang / k, d

    def lane_curvature(self, d: np.ndarray) -> np.ndarray:
        """Curvature (1/m, signed as kappa) of the path at constant lateral offset d."""
        d = np.asarray(d, dtype=np.float64)
        return self.kappa / (1 - self.kappa * d)

    # ------------------------------------------------------------------ crossing road frame
    def crossing_frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Origin (2,), direction (2,) (the main road's left normal) and left normal (2,) of
        the crossing's centreline. Raises if the scene has no crossing."""
        if self.crossing_s is None:
            raise ValueError("this road has no crossing")
        origin, heading = self.point(self.crossing_s, 0.0)
        direction = np.array([-np.sin(heading), np.cos(heading)])
        normal = np.array([-direction[1], direction[0]])
        return origin, direction, normal

    def crossing_coords(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (..., 2) xy -> (a, b): along and across the crossing's centreline."""
        origin, direction, normal = self.crossing_frame()
        rel = np.asarray(xy, dtype=np.float64) - origin
        return rel @ direction, rel @ normal

    # ------------------------------------------------------------------ ground
    def _classify(self, xy: np.ndarray):
        """Road coordinates, region code and marking masks (white, yellow) of world (K, 2) xy."""
        s, d = self.frenet(xy)
        ad = np.abs(d)
        code = np.full(ad.shape, TERRAIN, dtype=np.int8)
        code[ad <= self.sidewalk_edge] = SIDEWALK
        code[ad <= self.parking_edge] = PARKING
        code[ad <= self.half_width] = ASPHALT
        main = ad <= self.half_width + _LINE_HALF_W
        if self.crossing_s is not None:
            a, b = self.crossing_coords(xy)
            ab = np.abs(b)
            cross = np.full(ab.shape, TERRAIN, dtype=np.int8)
            cross[ab <= self.crossing_half_width + self.sidewalk_width] = SIDEWALK
            cross[ab <= self.crossing_half_width] = ASPHALT
            code = np.minimum(code, cross)
            main &= ab > self.crossing_half_width
        yellow = main & (ad < _LINE_HALF_W)
        white = main & (np.abs(ad - self.half_width) < _LINE_HALF_W)
        if self.lanes > 1:
            dashed = _mod(s, _DASH_PERIOD) < _DASH_ON
            for k in range(1, self.lanes):
                white |= main & dashed & (np.abs(ad - k * self.lane_width) < _LINE_HALF_W)
        if self.crossing_s is not None:
            on_cross = (ad > self.half_width) & (code == ASPHALT)
            yellow |= on_cross & (ab < _LINE_HALF_W) & (_mod(a, _DASH_PERIOD) < _DASH_ON)
            # Stop lines across the crossing, 1 m before the main road.
            white |= on_cross & (np.abs(ad - self.parking_edge - 1.0) < 0.2)
        return s, d, code, white, yellow

    def region(self, xy: np.ndarray) -> np.ndarray:
        """(K,) region code (ASPHALT, PARKING, SIDEWALK, TERRAIN) of world (K, 2) xy."""
        return self._classify(np.asarray(xy, dtype=np.float64).reshape(-1, 2))[2]

    def reflectivity(self, xy: np.ndarray) -> np.ndarray:
        """(K,) float32 LiDAR reflectivity of the ground at world (K, 2) xy."""
        _, _, code, white, yellow = self._classify(np.asarray(xy, dtype=np.float64).reshape(-1, 2))
        refl = _REFL_TABLE[code]
        refl[white | yellow] = _REFLECTIVITY[MARKING]
        return refl

    def appearance(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground colour (K, 3) float32 in [0, 1] and LiDAR reflectivity (K,) at world (K, 2) xy."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        s, d, code, white, yellow = self._classify(xy)
        ox, oy = self.texture_offset
        fine = sample_noise(xy[:, 0], xy[:, 1], 0.06, (ox, oy))
        coarse = sample_noise(xy[:, 0], xy[:, 1], 1.3, (oy, ox))
        colour = _COLOUR_TABLE[code]
        terrain = code == TERRAIN
        mix = coarse[terrain, None]
        colour[terrain] = (1 - mix) * _GRASS + mix * _SOIL
        # Sidewalk paving: darker joints every metre.
        joint = (code == SIDEWALK) & ((_mod(s, 1.0) < 0.05) | (_mod(d, 1.0) < 0.05))
        shade = (
            (0.82 + 0.36 * fine) * (0.9 + 0.2 * coarse) * np.where(joint, np.float32(0.8), np.float32(1.0))
        )
        colour *= shade[:, None]
        colour[white] = _COLOURS[MARKING]
        colour[yellow] = _YELLOW
        refl = _REFL_TABLE[code]
        refl[white | yellow] = _REFLECTIVITY[MARKING]
        return colour, refl

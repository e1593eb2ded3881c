"""Shapes and appearance of labelled objects and clutter, built from primitives.

An object is built in its own frame: origin at the centre of its footprint on the ground, x
along the heading, z up. Its parts fill the GT box shrunk by ``inset`` (so noisy surface
points stay inside the box), and one part always contains the box's gravity centre (so a
camera ray through the projected centre hits the object unless something occludes it).

Appearance is what lets the camera separate classes that LiDAR confuses (truck /
construction vehicle / trailer / bus, bicycle / motorcycle): with probability
``separation`` an instance gets its class's palette and pattern (construction vehicles
yellow with hazard stripes, buses with a window band, trailers ribbed silver, trucks with a
livery band, bicycles bright thin frames, motorcycles dark bodies), otherwise a generic
paint. Dark instances are darker in the camera and weaker for the LiDAR.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contrastalign.data.synthetic import materials as mt
from contrastalign.data.synthetic.primitives import BOX, CONE, CYLINDER, SPHERE, Primitives

__all__ = [
    "Appearance",
    "build_object",
    "build_building",
    "build_pole",
    "build_tree",
    "build_bush",
    "build_wall",
]

GENERIC_PAINTS = np.array(
    [
        (0.85, 0.85, 0.84),  # white
        (0.62, 0.63, 0.65),  # silver
        (0.40, 0.40, 0.42),  # grey
        (0.09, 0.09, 0.10),  # black
        (0.10, 0.15, 0.35),  # dark blue
        (0.60, 0.08, 0.07),  # red
        (0.15, 0.30, 0.65),  # blue
        (0.70, 0.65, 0.50),  # beige
        (0.12, 0.30, 0.18),  # dark green
    ],
    dtype=np.float32,
)
GLASS = (0.10, 0.12, 0.15)
RUBBER = (0.06, 0.06, 0.06)
CHASSIS = (0.18, 0.18, 0.19)
SKIN = np.array([(0.87, 0.72, 0.60), (0.62, 0.45, 0.33), (0.40, 0.28, 0.20)], dtype=np.float32)
CLOTHES = np.array(
    [
        (0.75, 0.15, 0.15),
        (0.15, 0.35, 0.70),
        (0.85, 0.80, 0.20),
        (0.20, 0.55, 0.30),
        (0.85, 0.85, 0.85),
        (0.55, 0.30, 0.60),
        (0.30, 0.30, 0.32),
        (0.90, 0.50, 0.20),
    ],
    dtype=np.float32,
)
TROUSERS = np.array(
    [(0.10, 0.12, 0.25), (0.08, 0.08, 0.08), (0.35, 0.33, 0.30), (0.25, 0.30, 0.45)], dtype=np.float32
)
TRUCK_CABS = np.array(
    [(0.88, 0.88, 0.87), (0.10, 0.25, 0.60), (0.62, 0.10, 0.08), (0.15, 0.45, 0.25)], dtype=np.float32
)
TRUCK_CARGO = np.array([(0.90, 0.90, 0.88), (0.76, 0.76, 0.74)], dtype=np.float32)
BUS_PAINTS = np.array([(0.72, 0.12, 0.10), (0.10, 0.50, 0.25), (0.12, 0.30, 0.70)], dtype=np.float32)
TRAILER_PAINTS = np.array([(0.64, 0.66, 0.70), (0.45, 0.50, 0.58)], dtype=np.float32)
CV_PAINTS = np.array([(0.93, 0.68, 0.08), (0.90, 0.45, 0.05)], dtype=np.float32)
MOTO_PAINTS = np.array([(0.07, 0.07, 0.08), (0.65, 0.05, 0.05), (0.25, 0.25, 0.27)], dtype=np.float32)
BIKE_PAINTS = np.array([(0.10, 0.70, 0.80), (0.50, 0.80, 0.10), (0.80, 0.20, 0.60)], dtype=np.float32)
HELMETS = np.array([(0.90, 0.90, 0.90), (0.07, 0.07, 0.07), (0.75, 0.10, 0.10)], dtype=np.float32)
BUILDING_PAINTS = np.array(
    [(0.78, 0.72, 0.60), (0.60, 0.60, 0.60), (0.58, 0.30, 0.22), (0.85, 0.84, 0.80), (0.45, 0.50, 0.55)],
    dtype=np.float32,
)
LEAVES = ((0.10, 0.28, 0.08), (0.32, 0.52, 0.16))
BARK = (0.33, 0.24, 0.15)
CONCRETE = (0.62, 0.62, 0.60)


@dataclass(frozen=True)
class Appearance:
    """Knobs of instance appearance (``WorldConfig.appearance_*``)."""

    separation: float = 0.9
    variation: float = 0.15


class _Parts:
    """Accumulates primitives of one object (local frame) or of clutter (world frame)."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def add(
        self,
        kind: int,
        lo: tuple[float, float, float],
        hi: tuple[float, float, float],
        colour_a,
        colour_b=None,
        pattern: int = mt.PLAIN,
        period: float = 1.0,
        refl_a: float = 0.2,
        refl_b: float | None = None,
        top_radius: float = 0.0,
    ) -> None:
        """Add a primitive spanning the axis-aligned local box [lo, hi] (its bounding box)."""
        lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        half = (hi_a - lo_a) / 2
        if kind in (CYLINDER, CONE):
            half[1] = half[0] = min(half[0], half[1])
        if kind == SPHERE:
            half[:] = half.min()
        colour_b = colour_a if colour_b is None else colour_b
        refl_b = refl_a if refl_b is None else refl_b
        self.rows.append(
            ((lo_a + hi_a) / 2, half, kind, top_radius, colour_a, colour_b, pattern, period, refl_a, refl_b)
        )

    def build(self, yaw: float = 0.0, dark: bool = False) -> Primitives:
        n = len(self.rows)
        if n == 0:
            return Primitives.empty()
        centre = np.stack([r[0] for r in self.rows])
        half = np.stack([r[1] for r in self.rows])
        return Primitives(
            kind=np.array([r[2] for r in self.rows], dtype=np.int8),
            centre=centre,
            yaw=np.full(n, yaw),
            half=half,
            top_radius=np.array([r[3] for r in self.rows], dtype=np.float64),
            instance=np.full(n, -1, dtype=np.int64),
            owner=np.full(n, -1, dtype=np.int64),
            colour_a=np.clip(np.array([r[4] for r in self.rows], dtype=np.float32), 0, 1),
            colour_b=np.clip(np.array([r[5] for r in self.rows], dtype=np.float32), 0, 1),
            pattern=np.array([r[6] for r in self.rows], dtype=np.int8),
            period=np.array([r[7] for r in self.rows], dtype=np.float32),
            refl_a=np.array([r[8] for r in self.rows], dtype=np.float32),
            refl_b=np.array([r[9] for r in self.rows], dtype=np.float32),
            dark=np.full(n, dark),
        )


def _pick(rng: np.random.Generator, palette: np.ndarray) -> np.ndarray:
    return palette[rng.integers(len(palette))]


def _jitter(rng: np.random.Generator, colour, variation: float) -> np.ndarray:
    """Instance variation: a common brightness factor and a smaller per-channel tint."""
    c = np.asarray(colour, dtype=np.float32)
    gain = 1 + variation * rng.uniform(-1, 1)
    tint = 1 + 0.3 * variation * rng.uniform(-1, 1, 3)
    return np.clip(c * gain * tint, 0, 1).astype(np.float32)


def _wheels(p: _Parts, L: float, W: float, xs: list[float], r: float, half_w: float) -> None:
    for x in xs:
        for sy in (-1, 1):
            y = sy * (W / 2 - half_w)
            p.add(BOX, (x - r, y - half_w, 0.0), (x + r, y + half_w, 2 * r), RUBBER, refl_a=0.04)


def _car(p, L, W, H, rng, typed, app):
    # A car's class look is the generic paint palette itself: it is the reference the other
    # classes are told apart from.
    paint = _jitter(rng, _pick(rng, GENERIC_PAINTS), app.variation)
    rw = float(np.clip(0.19 * H, 0.28, 0.40))
    _wheels(p, L, W, [L / 2 - 0.18 * L, -L / 2 + 0.18 * L], rw, 0.11)
    p.add(BOX, (-L / 2, -W / 2, 0.8 * rw), (L / 2, W / 2, 0.55 * H), paint, refl_a=0.18)
    p.add(
        BOX,
        (-0.32 * L, -0.44 * W, 0.55 * H),
        (0.18 * L, 0.44 * W, H),
        paint,
        GLASS,
        mt.GLASS,
        0.9,
        0.18,
        0.05,
    )


def _truck(p, L, W, H, rng, typed, app):
    cab = _jitter(rng, _pick(rng, TRUCK_CABS if typed else GENERIC_PAINTS), app.variation)
    cargo = _jitter(rng, _pick(rng, TRUCK_CARGO) if typed else _pick(rng, GENERIC_PAINTS), app.variation)
    rw = float(np.clip(0.17 * H, 0.40, 0.55))
    xs = [L / 2 - 0.12 * L, -L / 2 + 0.18 * L]
    if L > 7.0:
        xs.append(-L / 2 + 0.18 * L + 2.2 * rw)
    _wheels(p, L, W, xs, rw, 0.16)
    p.add(BOX, (-L / 2 + 0.1, -0.35 * W, 0.8 * rw), (L / 2 - 0.1, 0.35 * W, 0.30 * H), CHASSIS, refl_a=0.1)
    p.add(BOX, (L / 2 - 0.22 * L, -W / 2, 0.9 * rw), (L / 2, W / 2, 0.50 * H), cab, refl_a=0.2)
    p.add(
        BOX,
        (L / 2 - 0.21 * L, -0.47 * W, 0.50 * H),
        (L / 2 - 0.01 * L, 0.47 * W, 0.82 * H),
        cab,
        GLASS,
        mt.GLASS,
        1.2,
        0.2,
        0.05,
    )
    band, band_pattern = (cab, mt.BAND_MID) if typed else (cargo, mt.PLAIN)
    p.add(
        BOX,
        (-L / 2, -W / 2, 0.25 * H),
        (L / 2 - 0.24 * L, W / 2, H),
        cargo,
        band,
        band_pattern,
        0.35 * H,
        0.25,
        0.2,
    )


def _bus(p, L, W, H, rng, typed, app):
    paint = _jitter(rng, _pick(rng, BUS_PAINTS if typed else GENERIC_PAINTS), app.variation)
    rw = float(np.clip(0.15 * H, 0.45, 0.55))
    _wheels(p, L, W, [L / 2 - 0.17 * L, -L / 2 + 0.17 * L], rw, 0.15)
    pattern = mt.BAND_WINDOWS if typed else mt.GLASS
    p.add(BOX, (-L / 2, -W / 2, 0.9 * rw), (L / 2, W / 2, H), paint, GLASS, pattern, 1.4, 0.2, 0.05)


def _trailer(p, L, W, H, rng, typed, app):
    paint = _jitter(rng, _pick(rng, TRAILER_PAINTS if typed else GENERIC_PAINTS), app.variation)
    rw = float(np.clip(0.13 * H, 0.40, 0.55))
    _wheels(p, L, W, [-L / 2 + 0.15 * L, -L / 2 + 0.15 * L + 2.1 * rw], rw, 0.16)
    for sy in (-1, 1):  # landing gear
        y = sy * 0.35 * W
        p.add(
            BOX,
            (L / 2 - 0.27 * L, y - 0.08, 0.0),
            (L / 2 - 0.25 * L, y + 0.08, 0.34 * H),
            CHASSIS,
            refl_a=0.1,
        )
    p.add(BOX, (L / 2 - 0.3, -0.1 * W, 0.30 * H), (L / 2, 0.1 * W, 0.36 * H), CHASSIS, refl_a=0.1)
    ribs = paint * 0.8 if typed else paint
    p.add(
        BOX,
        (-L / 2, -W / 2, 0.33 * H),
        (L / 2 - 0.3, W / 2, H),
        paint,
        ribs,
        mt.RIBS if typed else mt.PLAIN,
        0.5,
        0.3,
    )


def _construction(p, L, W, H, rng, typed, app):
    paint = _jitter(rng, _pick(rng, CV_PAINTS if typed else GENERIC_PAINTS), app.variation)
    stripes = (0.05, 0.05, 0.05) if typed else paint
    for sy in (-1, 1):  # tracks
        y0, y1 = sorted((sy * W / 2, sy * 0.2 * W))
        p.add(BOX, (-0.45 * L, y0, 0.0), (0.25 * L, y1, 0.22 * H), CHASSIS, refl_a=0.08)
    p.add(
        BOX,
        (-L / 2, -0.46 * W, 0.2 * H),
        (0.2 * L, 0.46 * W, 0.62 * H),
        paint,
        stripes,
        mt.HAZARD if typed else mt.PLAIN,
        0.6,
        0.25,
        0.1,
    )
    p.add(BOX, (-0.15 * L, 0.0, 0.62 * H), (0.15 * L, 0.46 * W, H), paint, GLASS, mt.GLASS, 0.8, 0.25, 0.05)
    p.add(BOX, (0.2 * L, -0.12 * W, 0.35 * H), (L / 2, 0.12 * W, 0.75 * H), paint, refl_a=0.25)
    p.add(BOX, (0.4 * L, -0.35 * W, 0.05 * H), (L / 2, 0.35 * W, 0.35 * H), CHASSIS, refl_a=0.1)


def _rider(p, L, W, H, rng, app, helmet: bool):
    r = float(min(0.17, 0.4 * W))
    jacket = _jitter(rng, _pick(rng, CLOTHES), app.variation)
    p.add(CYLINDER, (-r, -r, 0.42 * H), (r, r, 0.85 * H), jacket, refl_a=0.15)
    head_r = float(min(0.13 if helmet else 0.11, 0.07 * H))
    head = _pick(rng, HELMETS) if helmet else _pick(rng, SKIN)
    p.add(
        SPHERE, (-head_r, -head_r, H - 2 * head_r), (head_r, head_r, H), head, refl_a=0.3 if helmet else 0.2
    )
    legs = _pick(rng, TROUSERS)
    for sy in (-1, 1):
        y = sy * min(0.12, W / 2 - 0.07)
        p.add(
            CYLINDER,
            (0.05 * L - 0.06, y - 0.06, 0.25 * H),
            (0.05 * L + 0.06, y + 0.06, 0.48 * H),
            legs,
            refl_a=0.12,
        )


def _cycle(p, L, W, H, rng, typed, app, rider: bool, motor: bool):
    Hb = 0.62 * H if rider else H  # height of the machine itself
    palette = MOTO_PAINTS if motor else BIKE_PAINTS
    paint = _jitter(rng, _pick(rng, palette if typed else GENERIC_PAINTS), app.variation)
    rw = float(min(0.34 if not motor else 0.33, 0.3 * L, 0.5 * Hb))
    hw = 0.07 if motor else 0.03
    for sx in (-1, 1):
        x = sx * (L / 2 - rw)
        p.add(BOX, (x - rw, -hw, 0.0), (x + rw, hw, 2 * rw), RUBBER, refl_a=0.05)
    if motor:
        p.add(BOX, (-0.3 * L, -0.3 * W, 0.30 * Hb), (0.32 * L, 0.3 * W, 0.68 * Hb), paint, refl_a=0.2)
        p.add(BOX, (0.3 * L, -0.42 * W, 0.80 * Hb), (0.36 * L, 0.42 * W, 0.88 * Hb), CHASSIS, refl_a=0.3)
    else:
        p.add(BOX, (-0.32 * L, -0.04, 0.38 * Hb), (0.32 * L, 0.04, 0.78 * Hb), paint, refl_a=0.2)
        p.add(BOX, (0.28 * L, -0.42 * W, 0.86 * Hb), (0.32 * L, 0.42 * W, 0.92 * Hb), CHASSIS, refl_a=0.3)
    if rider:
        _rider(p, L, W, H, rng, app, helmet=motor)


def _pedestrian(p, L, W, H, rng, typed, app, moving: bool):
    m = min(L, W)
    rt = float(min(0.2, 0.42 * m))
    top = _jitter(rng, _pick(rng, CLOTHES), app.variation)
    legs = _jitter(rng, _pick(rng, TROUSERS), app.variation)
    p.add(CYLINDER, (-rt, -rt, 0.47 * H), (rt, rt, 0.83 * H), top, refl_a=0.15)
    rl = 0.42 * rt
    stride = 0.12 if moving else 0.0
    for sy, sx in ((-1, 1), (1, -1)):
        x, y = sx * stride, sy * 0.5 * rt
        p.add(CYLINDER, (x - rl, y - rl, 0.0), (x + rl, y + rl, 0.48 * H), legs, refl_a=0.12)
    ra = 0.045
    for sy in (-1, 1):
        y = sy * min(rt + 0.06, W / 2 - ra - 0.01)
        p.add(CYLINDER, (-ra, y - ra, 0.50 * H), (ra, y + ra, 0.80 * H), top, refl_a=0.15)
    rh = float(min(0.11, 0.065 * H))
    p.add(SPHERE, (-rh, -rh, H - 2 * rh), (rh, rh, H), _pick(rng, SKIN), refl_a=0.2)


def _cone(p, L, W, H, rng, typed, app):
    m = min(L, W)
    orange = _jitter(rng, (0.95, 0.40, 0.05), app.variation * 0.5) if typed else _pick(rng, GENERIC_PAINTS)
    p.add(BOX, (-L / 2, -W / 2, 0.0), (L / 2, W / 2, 0.05), RUBBER, refl_a=0.05)
    r0, r1 = 0.4 * m, 0.07 * m
    p.add(
        CONE,
        (-r0, -r0, 0.05),
        (r0, r0, H),
        orange,
        (0.95, 0.95, 0.95),
        mt.BAND_MID,
        0.15,
        0.35,
        0.85,
        top_radius=r1,
    )


def _barrier(p, L, W, H, rng, typed, app):
    base = _jitter(rng, CONCRETE, app.variation)
    if typed:
        a, b, pattern = (0.85, 0.10, 0.08), (0.92, 0.92, 0.92), mt.HAZARD
    else:
        a = b = _pick(rng, GENERIC_PAINTS)
        pattern = mt.PLAIN
    p.add(BOX, (-L / 2, -W / 2, 0.0), (L / 2, W / 2, 0.25 * H), base, refl_a=0.25)
    p.add(BOX, (-0.35 * L, -W / 2, 0.25 * H), (0.35 * L, W / 2, H), a, b, pattern, 0.5, 0.3, 0.6)


def build_object(
    label: str,
    size_lwh: np.ndarray,
    state: int,
    rider: bool,
    dark: bool,
    inset: float,
    rng: np.random.Generator,
    app: Appearance,
) -> Primitives:
    """Primitives of one labelled object in its local frame (origin on the ground at the box
    centre, x along the heading). ``state``: 0 moving, 1 stopped, 2 parked."""
    l, w, h = (float(v) for v in size_lwh)
    L, W, H = l - 2 * inset, w - 2 * inset, h - inset
    if min(L, W, H) <= 0.05:
        raise ValueError(
            f"{label} of size {l:.2f} x {w:.2f} x {h:.2f} m is too small for box_inset_m={inset}"
        )
    typed = bool(rng.random() < app.separation)
    p = _Parts()
    if label == "car":
        _car(p, L, W, H, rng, typed, app)
    elif label == "truck":
        _truck(p, L, W, H, rng, typed, app)
    elif label == "bus":
        _bus(p, L, W, H, rng, typed, app)
    elif label == "trailer":
        _trailer(p, L, W, H, rng, typed, app)
    elif label == "construction_vehicle":
        _construction(p, L, W, H, rng, typed, app)
    elif label == "pedestrian":
        _pedestrian(p, L, W, H, rng, typed, app, moving=state == 0)
    elif label in ("motorcycle", "bicycle"):
        _cycle(p, L, W, H, rng, typed, app, rider=rider, motor=label == "motorcycle")
    elif label == "traffic_cone":
        _cone(p, L, W, H, rng, typed, app)
    elif label == "barrier":
        _barrier(p, L, W, H, rng, typed, app)
    else:
        raise ValueError(f"no asset for class {label!r}")
    prims = p.build(dark=dark)
    if dark:
        # A dark finish: much darker paint and weak returns. Glass and rubber are dark anyway.
        prims = prims.replace(
            colour_a=prims.colour_a * 0.3,
            colour_b=prims.colour_b * 0.3,
            refl_a=prims.refl_a * 0.3,
            refl_b=prims.refl_b * 0.3,
        )
    return prims


# ---------------------------------------------------------------------- clutter (world frame)
def _place(p: _Parts, xy: np.ndarray, yaw: float) -> Primitives:
    prims = p.build(yaw=yaw)
    c, s = np.cos(yaw), np.sin(yaw)
    centre = prims.centre.copy()
    centre[:, 0] = xy[0] + c * prims.centre[:, 0] - s * prims.centre[:, 1]
    centre[:, 1] = xy[1] + s * prims.centre[:, 0] + c * prims.centre[:, 1]
    return prims.replace(centre=centre)


def build_building(
    xy: np.ndarray, yaw: float, lwh: tuple[float, float, float], rng: np.random.Generator
) -> Primitives:
    l, w, h = lwh
    p = _Parts()
    wall = _jitter(rng, _pick(rng, BUILDING_PAINTS), 0.1)
    p.add(
        BOX,
        (-l / 2, -w / 2, 0.0),
        (l / 2, w / 2, h),
        wall,
        GLASS,
        mt.WINDOWS,
        float(rng.uniform(2.5, 3.5)),
        0.25,
        0.1,
    )
    return _place(p, xy, yaw)


def build_pole(xy: np.ndarray, rng: np.random.Generator) -> Primitives:
    p = _Parts()
    r, h = float(rng.uniform(0.08, 0.18)), float(rng.uniform(3.5, 9.0))
    metal = _jitter(rng, (0.45, 0.46, 0.48), 0.2)
    p.add(CYLINDER, (-r, -r, 0.0), (r, r, h), metal, refl_a=0.3)
    if rng.random() < 0.5:  # a lamp or a sign at the top
        p.add(BOX, (-0.6, -0.2, h - 0.35), (0.6, 0.2, h), metal, refl_a=0.5)
    return _place(p, xy, float(rng.uniform(-np.pi, np.pi)))


def build_tree(xy: np.ndarray, rng: np.random.Generator) -> Primitives:
    p = _Parts()
    r, h = float(rng.uniform(0.12, 0.3)), float(rng.uniform(1.8, 3.5))
    p.add(CYLINDER, (-r, -r, 0.0), (r, r, h), _jitter(rng, BARK, 0.2), refl_a=0.15)
    for _ in range(int(rng.integers(1, 4))):
        R = float(rng.uniform(1.2, 2.6))
        # Roadside crowns start above 2.2 m, as trees by a road are trimmed for traffic.
        cx, cy = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6)
        cz = max(h + 0.7 * R + rng.uniform(-0.3, 0.5), 2.2 + R)
        p.add(
            SPHERE,
            (cx - R, cy - R, cz - R),
            (cx + R, cy + R, cz + R),
            LEAVES[0],
            LEAVES[1],
            mt.NOISE_MIX,
            4.0,
            0.12,
        )
    return _place(p, xy, 0.0)


def build_bush(xy: np.ndarray, rng: np.random.Generator) -> Primitives:
    p = _Parts()
    for _ in range(int(rng.integers(1, 5))):
        R = float(rng.uniform(0.4, 1.1))
        cx, cy = rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8)
        p.add(
            SPHERE,
            (cx - R, cy - R, -0.4 * R),
            (cx + R, cy + R, 1.6 * R),
            LEAVES[0],
            LEAVES[1],
            mt.NOISE_MIX,
            3.0,
            0.12,
        )
    return _place(p, xy, 0.0)


def build_wall(xy: np.ndarray, yaw: float, length: float, rng: np.random.Generator) -> Primitives:
    p = _Parts()
    w, h = float(rng.uniform(0.2, 0.4)), float(rng.uniform(0.8, 2.2))
    p.add(BOX, (-length / 2, -w / 2, 0.0), (length / 2, w / 2, h), _jitter(rng, CONCRETE, 0.15), refl_a=0.25)
    return _place(p, xy, yaw)

"""Scenes in continuous time: a seeded road layout, the ego's track, labelled objects and clutter.

A scene is generated once from its generator and is then a pure function of time:
``ego2global(t)``, ``boxes_world(t)`` and ``primitives_at(t)`` give the state at any t
(seconds; keyframe k is at ``k * keyframe_interval_s``). Objects move on CTRV tracks
(``motion.py``); vehicles in lanes follow the lane's curvature exactly. Placement is rejection
sampling: a candidate is kept only if its BEV footprint (slightly inflated) overlaps no other
object, clutter item or the ego at any time in ``[-max_lag_s, last keyframe]`` (checked every
0.1 s), so lagged renders are collision-free as well.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contrastalign.classes import ATTRIBUTE_TO_ID, CLASS_TO_ID, CLASSES, NO_ATTRIBUTE
from contrastalign.config.world import ClassSpec, WorldConfig
from contrastalign.data.synthetic import assets
from contrastalign.data.synthetic.motion import ctrv_pose, ctrv_velocity
from contrastalign.data.synthetic.primitives import Primitives
from contrastalign.data.synthetic.road import Road
from contrastalign.geometry.boxes import bev_corners
from contrastalign.geometry.transforms import make_transform, rotation_z

__all__ = ["Scene", "generate_scene", "MOVING", "STOPPED", "PARKED", "VEHICLES", "CYCLES", "EGO_FOOTPRINT"]

MOVING, STOPPED, PARKED = 0, 1, 2
VEHICLES = ("car", "truck", "bus", "trailer", "construction_vehicle")
CYCLES = ("motorcycle", "bicycle")
GROUPED = {"traffic_cone": (3, 9), "barrier": (2, 8)}  # group size range [lo, hi)
# The ego (nuScenes' Renault Zoe): footprint centre ahead of the ego origin (rear axle), l, w.
EGO_FOOTPRINT = (1.2, 4.1, 1.8)
_TIME_STEP = 0.1
_MARGIN = 0.1  # footprints are inflated by this much on each side for the overlap test
_ATTEMPTS = 8


def _rect_overlap(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Separating-axis test for rectangles A, B (..., 4, 2) (broadcast) -> (...) bool."""
    A, B = np.broadcast_arrays(A, B)
    axes = np.stack(
        [
            A[..., 1, :] - A[..., 0, :],
            A[..., 2, :] - A[..., 1, :],
            B[..., 1, :] - B[..., 0, :],
            B[..., 2, :] - B[..., 1, :],
        ],
        -2,
    )
    pa = np.einsum("...kd,...ad->...ak", A, axes)
    pb = np.einsum("...kd,...ad->...ak", B, axes)
    sep = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
    return ~sep.any(-1)


class _Occupancy:
    """BEV footprints over a time grid; answers "is this candidate free at every time?"."""

    def __init__(self, n_times: int) -> None:
        self.n_times = n_times
        self._rects: list[np.ndarray] = []  # (T, 4, 2) each (static ones repeated)
        self._boxes: list[np.ndarray] = []  # swept AABB (4,) xmin, ymin, xmax, ymax
        self._stack: tuple[np.ndarray, np.ndarray] | None = None

    def _arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if self._stack is None:
            self._stack = (np.stack(self._rects), np.stack(self._boxes))
        return self._stack

    def free(self, rects: np.ndarray) -> bool:
        if not self._rects:
            return True
        all_rects, boxes = self._arrays()
        lo, hi = rects.reshape(-1, 2).min(0), rects.reshape(-1, 2).max(0)
        near = (
            (boxes[:, 0] <= hi[0]) & (boxes[:, 2] >= lo[0]) & (boxes[:, 1] <= hi[1]) & (boxes[:, 3] >= lo[1])
        )
        if not near.any():
            return True
        return not bool(_rect_overlap(rects[None], all_rects[near]).any())

    def add(self, rects: np.ndarray) -> None:
        pts = rects.reshape(-1, 2)
        self._rects.append(rects)
        self._boxes.append(np.concatenate([pts.min(0), pts.max(0)]))
        self._stack = None


@dataclass
class Scene:
    """One seeded scene. World frame: z up, ground at z = 0; ``global`` = this world frame.

    Attributes (n labelled objects):
        labels, states, attributes: (n,) int64 class ids, MOVING/STOPPED/PARKED, attribute ids.
        sizes: (n, 3) (l, w, h) metres.
        motion: (n, 5) CTRV states (x0, y0, yaw0, v, omega) at t = 0.
        instance_ids: (n,) int64, unique within the split.
        rider: (n,) bool, cycles carrying a rider.
        dark: (n,) bool, dark-finish instances.
        object_prims: primitives of all objects in their local frames (``owner`` = object index).
        clutter: static unlabelled primitives, world frame.
        ego: (5,) CTRV state of the ego origin (rear axle).
    """

    name: str
    index: int
    night: bool
    sun: np.ndarray
    road: Road
    ego: np.ndarray
    labels: np.ndarray
    states: np.ndarray
    attributes: np.ndarray
    sizes: np.ndarray
    motion: np.ndarray
    instance_ids: np.ndarray
    rider: np.ndarray
    dark: np.ndarray
    object_prims: Primitives
    clutter: Primitives
    keyframe_interval_s: float
    frames: int
    base_timestamp_us: int

    def keyframe_time(self, frame: int) -> float:
        if not 0 <= frame < self.frames:
            raise IndexError(f"scene {self.name} has {self.frames} keyframes, asked for {frame}")
        return frame * self.keyframe_interval_s

    def timestamp_us(self, t: float) -> int:
        return int(self.base_timestamp_us + round(t * 1e6))

    def ego2global(self, t: float) -> np.ndarray:
        """(4, 4) ego -> world at time t (the ego drives on the ground plane)."""
        x, y, yaw = ctrv_pose(self.ego[None], t)
        return make_transform(rotation_z(float(yaw[0])), [float(x[0]), float(y[0]), 0.0])

    def ego_track(self, t: float, span_s: float, rate_hz: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
        """The ego poses at ``rate_hz`` from ``t - span_s`` to ``t`` inclusive, stepping back from
        t (what nuScenes' 20 Hz LIDAR_TOP sweeps give): (T,) int64 µs timestamps, increasing
        and ending at ``timestamp_us(t)``, and (T, 4, 4) ``ego2global`` at those times."""
        if not (span_s >= 0 and rate_hz > 0):
            raise ValueError(f"ego_track needs span_s >= 0 and rate_hz > 0, got {span_s}, {rate_hz}")
        n = int(np.floor(span_s * rate_hz + 1e-9))
        times = t - np.arange(n, -1, -1) / rate_hz
        # ``ego2global`` vectorised over the times (the same closed form; 20x faster than a loop).
        x, y, yaw = ctrv_pose(np.broadcast_to(self.ego, (len(times), 5)), times)
        poses = np.tile(np.eye(4), (len(times), 1, 1))
        poses[:, :3, :3] = rotation_z(yaw)
        poses[:, 0, 3], poses[:, 1, 3] = x, y
        return np.array([self.timestamp_us(float(v)) for v in times], dtype=np.int64), poses

    def ego_velocity(self, t: float) -> np.ndarray:
        return ctrv_velocity(self.ego[None], t)[0]

    def object_poses(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n,) x, y, yaw of every labelled object at time t."""
        return ctrv_pose(self.motion, t)

    def boxes_world(self, t: float) -> np.ndarray:
        """(n, 9) world boxes (x, y, z, l, w, h, yaw, vx, vy) at time t, gravity centres."""
        x, y, yaw = self.object_poses(t)
        v = ctrv_velocity(self.motion, t)
        return np.column_stack([x, y, self.sizes[:, 2] / 2, self.sizes, yaw, v])

    def primitives_at(self, t: float) -> Primitives:
        """Every primitive of the scene at time t, world frame (objects first, then clutter)."""
        x, y, yaw = self.object_poses(t)
        p = self.object_prims
        o = p.owner
        c, s = np.cos(yaw[o]), np.sin(yaw[o])
        centre = np.column_stack(
            [
                x[o] + c * p.centre[:, 0] - s * p.centre[:, 1],
                y[o] + s * p.centre[:, 0] + c * p.centre[:, 1],
                p.centre[:, 2],
            ]
        )
        moved = p.replace(centre=centre, yaw=p.yaw + yaw[o])
        return Primitives.concat([moved, self.clutter])


def _validate(cfg: WorldConfig) -> None:
    names = set(cfg.classes)
    if names != set(CLASSES):
        raise ValueError(
            f"data.world.classes must name exactly the 10 detection classes {list(CLASSES)}; "
            f"missing {sorted(set(CLASSES) - names)}, unknown {sorted(names - set(CLASSES))}"
        )
    for name, spec in cfg.classes.items():
        key = f"data.world.classes.{name}"
        if spec.frequency < 0:
            raise ValueError(f"{key}.frequency must be >= 0, got {spec.frequency}")
        if len(spec.size) != 3 or min(spec.size) <= 0:
            raise ValueError(f"{key}.size must be 3 positive numbers (l, w, h), got {list(spec.size)}")
        if not (
            0 <= spec.moving_fraction
            and 0 <= spec.stopped_fraction
            and spec.moving_fraction + spec.stopped_fraction <= 1
        ):
            raise ValueError(f"{key}: moving_fraction + stopped_fraction must lie in [0, 1]")
        if len(spec.speed) != 2 or spec.speed[0] > spec.speed[1] or spec.speed[0] < 0:
            raise ValueError(f"{key}.speed must be [min, max] with 0 <= min <= max, got {list(spec.speed)}")
        if spec.moving_fraction > 0 and spec.speed[0] <= 0.5:
            raise ValueError(f"{key}.speed[0] must exceed 0.5 m/s so that moving objects are distinguishable")
    if sum(s.frequency for s in cfg.classes.values()) <= 0:
        raise ValueError("data.world.classes: at least one class needs frequency > 0")
    if cfg.frames_per_scene < 1 or cfg.keyframe_interval_s <= 0:
        raise ValueError("data.world.frames_per_scene must be >= 1 and keyframe_interval_s > 0")
    lo, hi = cfg.lanes_per_direction
    if not 1 <= lo <= hi:
        raise ValueError(
            f"data.world.lanes_per_direction must be [min, max] with 1 <= min <= max, got {[lo, hi]}"
        )
    if cfg.ego_speed[0] < 0 or cfg.ego_speed[0] > cfg.ego_speed[1]:
        raise ValueError(
            f"data.world.ego_speed must be [min, max] with 0 <= min <= max, got {list(cfg.ego_speed)}"
        )


class _Builder:
    def __init__(self, cfg: WorldConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        T_end = (cfg.frames_per_scene - 1) * cfg.keyframe_interval_s
        self.times = np.arange(-cfg.max_lag_s, T_end + _TIME_STEP / 2, _TIME_STEP)
        self.occ = _Occupancy(len(self.times))
        self.keep_out = _Occupancy(1)  # areas clutter must avoid (the crossing road)
        self.app = assets.Appearance(cfg.appearance_class_separation, cfg.appearance_instance_variation)

    # -------------------------------------------------------------- footprints
    def footprints(self, motion: np.ndarray, l: float, w: float, forward_offset: float = 0.0) -> np.ndarray:
        """(T, 4, 2) inflated footprints of a CTRV track over the time grid."""
        x, y, yaw = ctrv_pose(motion[None], self.times)
        x = x + forward_offset * np.cos(yaw)
        y = y + forward_offset * np.sin(yaw)
        T = len(self.times)
        boxes = np.zeros((T, 7))
        boxes[:, 0], boxes[:, 1], boxes[:, 6] = x, y, yaw
        boxes[:, 3], boxes[:, 4] = l + 2 * _MARGIN, w + 2 * _MARGIN
        return bev_corners(boxes)

    def static_rect(self, xy: np.ndarray, yaw: float, l: float, w: float, T: int | None = None) -> np.ndarray:
        box = np.array([[xy[0], xy[1], 0, l + 2 * _MARGIN, w + 2 * _MARGIN, 1, yaw]])
        return np.repeat(bev_corners(box), len(self.times) if T is None else T, axis=0)

    # -------------------------------------------------------------- road + ego
    def road_and_ego(self) -> tuple[Road, np.ndarray]:
        cfg, rng = self.cfg, self.rng
        kappa = (
            0.0 if rng.random() < 0.3 else float(rng.uniform(-cfg.road_curvature_max, cfg.road_curvature_max))
        )
        lanes = int(rng.integers(cfg.lanes_per_direction[0], cfg.lanes_per_direction[1] + 1))
        stopped = rng.random() < cfg.ego_stopped_fraction
        v = 0.0 if stopped else float(rng.uniform(*cfg.ego_speed))
        T_end = self.times[-1]
        crossing_s = None
        if rng.random() < cfg.crossing_probability:
            crossing_s = float(rng.uniform(-25.0, v * T_end + 35.0))
        road = Road(
            kappa=kappa,
            lanes=lanes,
            lane_width=cfg.lane_width_m,
            parking_width=cfg.parking_width_m if rng.random() < cfg.parking_probability else 0.0,
            sidewalk_width=cfg.sidewalk_width_m,
            crossing_s=crossing_s,
            crossing_lanes=int(rng.integers(1, 3)),
            texture_offset=(float(rng.uniform(0, 256)), float(rng.uniform(0, 256))),
        )
        d = road.lane_centre(int(rng.integers(lanes)), forward=True)
        xy, heading = road.point(0.0, d)
        ego = np.array([xy[0], xy[1], float(heading), v, v * float(road.lane_curvature(d))])
        self.occ.add(self.footprints(ego, EGO_FOOTPRINT[1], EGO_FOOTPRINT[2], EGO_FOOTPRINT[0]))
        self.s_range = (v * self.times[0] - cfg.radius_m - 10.0, v * T_end + cfg.radius_m + 10.0)
        if crossing_s is not None:
            origin, direction, _ = road.crossing_frame()
            heading_c = float(np.arctan2(direction[1], direction[0]))
            width = 2 * (road.crossing_half_width + road.sidewalk_width) + 2.0
            self.keep_out.add(self.static_rect(origin, heading_c, 4 * cfg.radius_m + 80.0, width, T=1))
        return road, ego

    # -------------------------------------------------------------- clutter
    def clutter(self, road: Road) -> Primitives:
        cfg, rng = self.cfg, self.rng
        parts: list[Primitives] = []
        s_lo, s_hi = self.s_range

        def try_add(item: Primitives) -> None:
            """Keep a clutter item if its footprint (from its own primitives) is free."""
            if len(item) == 0:
                return
            corners = item.corners()[..., :2].reshape(-1, 2)
            lo, hi = corners.min(0), corners.max(0)
            rect = self.static_rect((lo + hi) / 2, 0.0, *(hi - lo - 2 * _MARGIN + 0.2))
            if self.keep_out.free(rect[:1]) and self.occ.free(rect):
                self.occ.add(rect)
                parts.append(item)

        for side in (-1, 1):
            if rng.random() >= cfg.building_probability:
                continue
            s = s_lo - 20.0
            while s < s_hi + 20.0:
                length, gap = rng.uniform(8, 30), rng.uniform(2, 12)
                depth, height, setback = rng.uniform(8, 20), rng.uniform(4, 25), rng.uniform(1, 8)
                xy, heading = road.point(s + length / 2, side * (road.sidewalk_edge + setback + depth / 2))
                rect = self.static_rect(xy, float(heading), length, depth)
                if self.keep_out.free(rect[:1]) and self.occ.free(rect):
                    self.occ.add(rect)
                    parts.append(assets.build_building(xy, float(heading), (length, depth, height), rng))
                s += length + gap
        n = rng.poisson(cfg.clutter_mean * (s_hi - s_lo) / (2 * cfg.radius_m))
        for _ in range(n):
            kind = rng.choice(4, p=[0.35, 0.3, 0.2, 0.15])
            side = rng.choice([-1, 1])
            s = rng.uniform(s_lo, s_hi)
            if kind == 0:  # pole: at the kerb or the back of the sidewalk
                d = road.parking_edge + 0.35 if rng.random() < 0.6 else road.sidewalk_edge - 0.3
                try_add(assets.build_pole(road.point(s, side * d)[0], rng))
            elif kind == 1:  # tree: back of the sidewalk or terrain
                d = (
                    road.sidewalk_edge - 0.5
                    if rng.random() < 0.4
                    else road.sidewalk_edge + rng.uniform(2, 20)
                )
                try_add(assets.build_tree(road.point(s, side * d)[0], rng))
            elif kind == 2:  # bush on the terrain
                try_add(
                    assets.build_bush(
                        road.point(s, side * (road.sidewalk_edge + rng.uniform(1.5, 18)))[0], rng
                    )
                )
            else:  # wall along the road
                length = rng.uniform(4, 15)
                xy, heading = road.point(s, side * (road.sidewalk_edge + rng.uniform(0.5, 6)))
                try_add(assets.build_wall(xy, float(heading), length, rng))
        return Primitives.concat(parts)

    # -------------------------------------------------------------- labelled objects
    def _sample_size(self, spec: ClassSpec, label: str, rider: bool) -> np.ndarray:
        rng = self.rng
        scale = 1 + spec.size_std * float(np.clip(rng.standard_normal(), -2.5, 2.5))
        size = (
            np.asarray(spec.size, dtype=np.float64)
            * scale
            * (1 + 0.03 * np.clip(rng.standard_normal(3), -2.5, 2.5))
        )
        if label in CYCLES:
            size[2] *= 1.2 if rider else 0.8  # the box holds the rider when there is one
        return size

    def _lane_track(
        self, road: Road, l: float, speed: float, lanes: list[int], edge: float = 0.0
    ) -> np.ndarray:
        rng = self.rng
        forward = bool(rng.random() < 0.5)
        lane = int(rng.choice(lanes))
        d = road.lane_centre(lane, forward) + (edge if forward else -edge) + rng.normal(0, 0.15)
        s0 = rng.uniform(*self.s_range)
        xy, heading = road.point(s0, d)
        k = float(road.lane_curvature(d))
        if forward:
            return np.array([xy[0], xy[1], float(heading), speed, speed * k])
        return np.array([xy[0], xy[1], float(heading) + np.pi, speed, -speed * k])

    def _crossing_track(self, road: Road, l: float, speed: float, stopped: bool) -> np.ndarray:
        rng = self.rng
        origin, direction, normal = road.crossing_frame()
        toward = bool(rng.random() < 0.5)  # direction of travel along the crossing
        sign = 1.0 if toward else -1.0
        lane = int(rng.integers(road.crossing_lanes))
        b = -sign * (lane + 0.5) * road.lane_width
        if stopped:  # queueing at the stop line, on the side it comes from
            a = -sign * (road.parking_edge + 1.5 + l / 2 + rng.uniform(0, 12))
        else:
            a = rng.uniform(-self.cfg.radius_m, self.cfg.radius_m)
        xy = origin + a * direction + b * normal
        heading = float(np.arctan2(direction[1], direction[0])) + (0.0 if toward else np.pi)
        return np.array([xy[0], xy[1], heading, speed, 0.0])

    def _static_at(self, road: Road, d: float, yaw_offset: float | None = None) -> np.ndarray:
        rng = self.rng
        xy, heading = road.point(rng.uniform(*self.s_range), d)
        yaw = rng.uniform(-np.pi, np.pi) if yaw_offset is None else float(heading) + yaw_offset
        return np.array([xy[0], xy[1], yaw, 0.0, 0.0])

    def propose(self, road: Road, label: str, state: int, l: float, w: float, speed: float) -> np.ndarray:
        """A CTRV track for one object (x0, y0, yaw0, v, omega) by class and motion state."""
        rng = self.rng
        side = float(rng.choice([-1.0, 1.0]))
        lanes = list(range(road.lanes))
        if label in VEHICLES:
            if state in (MOVING, STOPPED):
                if road.crossing_s is not None and rng.random() < 0.25:
                    return self._crossing_track(road, l, speed, stopped=state == STOPPED)
                return self._lane_track(road, l, speed, lanes)
            if road.parking_width > 0 and w <= road.parking_width + 0.4 and rng.random() < 0.75:
                flip = 0.0 if rng.random() < 0.9 else np.pi
                yaw = (0.0 if side < 0 else np.pi) + flip + rng.normal(0, 0.03)
                return self._static_at(road, side * (road.half_width + road.parking_width / 2), yaw)
            return self._static_at(road, side * (road.sidewalk_edge + 1.0 + l / 2 + rng.uniform(0, 10)))
        if label == "pedestrian":
            if state == MOVING and rng.random() < 0.15:  # crossing the road
                track = self._static_at(
                    road, rng.uniform(-road.half_width, road.half_width), side * np.pi / 2
                )
                track[3] = speed
                return track
            d = side * rng.uniform(road.parking_edge + 0.5, road.sidewalk_edge - 0.4)
            if state != MOVING:
                if rng.random() < 0.3:
                    d = side * (road.sidewalk_edge + rng.uniform(0.5, 8))
                return self._static_at(road, d)
            forward = rng.random() < 0.5
            track = self._static_at(road, d, (0.0 if forward else np.pi) + rng.normal(0, 0.15))
            track[3], track[4] = speed, rng.uniform(-0.15, 0.15)
            return track
        if label in CYCLES:
            if state in (MOVING, STOPPED):
                edge = road.lane_width / 2 - 0.8 if label == "bicycle" else rng.uniform(-0.5, 0.5)
                track = self._lane_track(
                    road, l, speed, [road.lanes - 1] if label == "bicycle" else lanes, edge
                )
                track[4] += rng.uniform(-0.03, 0.03) if speed > 0 else 0.0
                return track
            d = side * rng.uniform(road.parking_edge + 0.6, road.sidewalk_edge - 0.6)
            return self._static_at(road, d, side * np.pi / 2 if rng.random() < 0.6 else None)
        raise ValueError(f"no placement rule for {label!r}")

    @staticmethod
    def _on_crossing(road: Road, track: np.ndarray, size: np.ndarray) -> bool:
        if road.crossing_s is None:
            return False
        _, b = road.crossing_coords(track[:2])
        return bool(abs(b) < road.crossing_half_width + np.hypot(size[0], size[1]) / 2)

    def group(self, road: Road, label: str, n: int, l: float, w: float) -> list[np.ndarray]:
        """Tracks for a line of cones or barriers (static)."""
        rng = self.rng
        side = float(rng.choice([-1.0, 1.0]))
        where = rng.random()
        if where < 0.4:  # closing part of a lane
            d = side * (road.half_width - rng.uniform(0.3, road.lane_width))
        elif where < 0.8:  # at the kerb
            d = side * (road.parking_edge + 0.4)
        else:
            d = side * (road.sidewalk_edge + rng.uniform(0.5, 5.0))
        s0 = rng.uniform(*self.s_range)
        if label == "barrier":
            spacing = w + rng.uniform(2 * _MARGIN + 0.05, 0.5)
        else:
            spacing = rng.uniform(1.5, 3.5)
        out = []
        for i in range(n):
            xy, heading = road.point(s0 + i * spacing, d + rng.normal(0, 0.05))
            yaw = (
                float(heading) + np.pi / 2 + rng.normal(0, 0.03)
                if label == "barrier"
                else rng.uniform(-np.pi, np.pi)
            )
            out.append(np.array([xy[0], xy[1], yaw, 0.0, 0.0]))
        return out

    def objects(self, road: Road, instance_base: int) -> dict[str, np.ndarray | Primitives]:
        cfg, rng = self.cfg, self.rng
        specs = [cfg.classes[c] for c in CLASSES]
        weight = np.array([s.frequency for s in specs], dtype=np.float64) ** cfg.class_frequency_power
        weight[np.array([s.frequency for s in specs]) <= 0] = 0.0
        for name, (lo, hi) in GROUPED.items():
            weight[CLASS_TO_ID[name]] /= (lo + hi - 1) / 2  # a draw spawns a group of that mean size
        probs = weight / weight.sum()
        s_lo, s_hi = self.s_range
        target = rng.poisson(cfg.objects_mean * (s_hi - s_lo) / (2 * cfg.radius_m))
        rows: list[tuple] = []
        prims: list[Primitives] = []
        attempts = 0
        while len(rows) < target and attempts < 20 * max(target, 1):
            attempts += 1
            cid = int(rng.choice(len(CLASSES), p=probs))
            label, spec = CLASSES[cid], specs[cid]
            u = rng.random()
            state = (
                MOVING
                if u < spec.moving_fraction
                else STOPPED
                if u < spec.moving_fraction + spec.stopped_fraction
                else PARKED
            )
            rider = label in CYCLES and state != PARKED
            if label in GROUPED:
                lo, hi = GROUPED[label]
                sizes = [self._sample_size(spec, label, False) for _ in range(int(rng.integers(lo, hi)))]
                l_max, w_max = max(s[0] for s in sizes), max(s[1] for s in sizes)
                tracks = self.group(road, label, len(sizes), l_max, w_max)
                candidates = list(zip(tracks, sizes))
                state = PARKED
            else:
                size = self._sample_size(spec, label, rider)
                speed = float(rng.uniform(*spec.speed)) if state == MOVING else 0.0
                candidates = []
                for _ in range(_ATTEMPTS):
                    track = self.propose(road, label, state, size[0], size[1], speed)
                    if state == PARKED and label in VEHICLES and self._on_crossing(road, track, size):
                        continue  # parked means off the driving lanes
                    if self.occ.free(self.footprints(track, size[0], size[1])):
                        candidates = [(track, size)]
                        break
            for track, size in candidates:
                rects = self.footprints(track, size[0], size[1])
                if not self.occ.free(rects):
                    continue
                self.occ.add(rects)
                dark = bool(rng.random() < spec.dark_fraction)
                k = len(rows)
                obj = assets.build_object(label, size, state, rider, dark, cfg.box_inset_m, rng, self.app)
                prims.append(
                    obj.replace(owner=np.full(len(obj), k), instance=np.full(len(obj), instance_base + k))
                )
                rows.append(
                    (cid, state, _attribute(label, state), size, track, instance_base + k, rider, dark)
                )
        n = len(rows)
        return {
            "labels": np.array([r[0] for r in rows], dtype=np.int64),
            "states": np.array([r[1] for r in rows], dtype=np.int64),
            "attributes": np.array([r[2] for r in rows], dtype=np.int64),
            "sizes": np.array([r[3] for r in rows], dtype=np.float64).reshape(n, 3),
            "motion": np.array([r[4] for r in rows], dtype=np.float64).reshape(n, 5),
            "instance_ids": np.array([r[5] for r in rows], dtype=np.int64),
            "rider": np.array([r[6] for r in rows], dtype=bool),
            "dark": np.array([r[7] for r in rows], dtype=bool),
            "object_prims": Primitives.concat(prims),
        }


def _attribute(label: str, state: int) -> int:
    if label in VEHICLES:
        return ATTRIBUTE_TO_ID[("vehicle.moving", "vehicle.stopped", "vehicle.parked")[state]]
    if label == "pedestrian":
        return ATTRIBUTE_TO_ID["pedestrian.moving" if state == MOVING else "pedestrian.standing"]
    if label in CYCLES:
        return ATTRIBUTE_TO_ID["cycle.without_rider" if state == PARKED else "cycle.with_rider"]
    return NO_ATTRIBUTE


def generate_scene(
    cfg: WorldConfig,
    rng: np.random.Generator,
    name: str,
    index: int,
    instance_base: int,
    base_timestamp_us: int,
) -> Scene:
    """Draw one scene from ``rng`` (see the module docstring)."""
    _validate(cfg)
    b = _Builder(cfg, rng)
    night = bool(rng.random() < cfg.night_fraction)
    sun_az, sun_el = rng.uniform(-np.pi, np.pi), np.radians(rng.uniform(20, 70))
    sun = np.array([np.cos(sun_el) * np.cos(sun_az), np.cos(sun_el) * np.sin(sun_az), np.sin(sun_el)])
    road, ego = b.road_and_ego()
    clutter = b.clutter(road)
    objs = b.objects(road, instance_base)
    return Scene(
        name=name,
        index=index,
        night=night,
        sun=sun,
        road=road,
        ego=ego,
        clutter=clutter,
        keyframe_interval_s=cfg.keyframe_interval_s,
        frames=cfg.frames_per_scene,
        base_timestamp_us=base_timestamp_us,
        **objs,
    )

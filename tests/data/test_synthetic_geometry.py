"""Ray casting against the world's primitives, checked with independent distance functions.

The references here are written from the shapes' definitions (signed distance functions, and
for the cone a 2-D point-to-segment distance in its meridian plane), not from the casting code.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.config.world import WorldConfig
from contrastalign.data.synthetic import SyntheticSource
from contrastalign.data.synthetic.primitives import (
    BOX,
    CONE,
    CYLINDER,
    SPHERE,
    intersect,
    surface_normal_local,
)
from contrastalign.geometry.boxes import points_in_boxes

# ---------------------------------------------------------------- independent references


def _to_local(p, centre, yaw):
    d = p - centre
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], -1)


def _seg_dist(px, py, ax, ay, bx, by):
    """Distance from 2-D points (px, py) to the segment a-b."""
    vx, vy = bx - ax, by - ay
    L2 = np.maximum(vx * vx + vy * vy, 1e-300)
    u = np.clip(((px - ax) * vx + (py - ay) * vy) / L2, 0, 1)
    return np.hypot(px - (ax + u * vx), py - (ay + u * vy))


def surface_distance(kind, p, centre, yaw, half, top):
    """Unsigned distance from world points p (K, 3) to the surface of primitives (K,)."""
    q = _to_local(p, centre, yaw)
    if kind == BOX:
        d = np.abs(q) - half
        return np.abs(np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(-1), 0))
    if kind == SPHERE:
        return np.abs(np.linalg.norm(q, axis=-1) - half[..., 0])
    rho, z, hz, r0 = np.hypot(q[..., 0], q[..., 1]), q[..., 2], half[..., 2], half[..., 0]
    r1 = r0 if kind == CYLINDER else top
    # The solid of revolution's surface is its meridian trapezoid's bottom, side and top edges.
    return np.minimum.reduce(
        [
            _seg_dist(rho, z, 0 * r0, -hz, r0, -hz),
            _seg_dist(rho, z, r0, -hz, r1, hz),
            _seg_dist(rho, z, r1, hz, 0 * r0, hz),
        ]
    )


def inside(kind, p, centre, yaw, half, top):
    q = _to_local(p, centre, yaw)
    if kind == BOX:
        return np.all(np.abs(q) <= half, -1)
    if kind == SPHERE:
        return np.linalg.norm(q, axis=-1) <= half[..., 0]
    rho, z, hz, r0 = np.hypot(q[..., 0], q[..., 1]), q[..., 2], half[..., 2], half[..., 0]
    r1 = r0 if kind == CYLINDER else top
    return (np.abs(z) <= hz) & (rho <= r0 + (r1 - r0) * (z + hz) / (2 * hz))


# ---------------------------------------------------------------- ray / primitive properties

dims = st.floats(0.1, 5.0)
coord = st.floats(-20.0, 20.0)


@st.composite
def primitive_and_ray(draw, kind):
    half = np.array([draw(dims), draw(dims), draw(dims)])
    if kind in (CYLINDER, CONE):
        half[1] = half[0]
    if kind == SPHERE:
        half[:] = half[0]
    top = draw(st.floats(0.0, 1.0)) * half[0] if kind == CONE else 0.0
    centre = np.array([draw(coord), draw(coord), draw(st.floats(-3.0, 3.0))])
    yaw = draw(st.floats(-np.pi, np.pi))
    # Aim at a point well inside the shape from a point well outside its bounding sphere.
    frac = np.array([draw(st.floats(-0.5, 0.5)) for _ in range(3)])
    if kind == CONE:
        frac[:2] *= 0.5 * (1 + top / half[0]) * 0.5  # stay inside the narrowing cone
    target_local = frac * half
    c, s = np.cos(yaw), np.sin(yaw)
    target = centre + np.array(
        [
            c * target_local[0] - s * target_local[1],
            s * target_local[0] + c * target_local[1],
            target_local[2],
        ]
    )
    az, el = draw(st.floats(-np.pi, np.pi)), draw(st.floats(-1.2, 1.2))
    # Measured from the target, so the target's own offset from the centre is added: the origin
    # is then at least 0.5 outside the bounding sphere (hypothesis found origins inside the box).
    dist = np.linalg.norm(half) + np.linalg.norm(target_local) + draw(st.floats(0.5, 30.0))
    direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    origin = target + dist * direction
    return origin, -direction, centre, yaw, half, top


def _check_hit(kind, data):
    origin, d, centre, yaw, half, top = data
    t = intersect(kind, origin, d[None], centre[None], np.array([yaw]), half[None], np.array([top]))[0]
    assert np.isfinite(t), "a ray aimed at an interior point must hit"
    hit = origin + t * d
    assert surface_distance(kind, hit[None], centre, yaw, half, top)[0] < 1e-6 * max(1.0, t)
    # Brute force: no point of the ray before the hit is inside the shape.
    ts = np.linspace(0, t, 4000)[:-1]
    assert not inside(kind, origin + ts[:, None] * d, centre, yaw, half, top).any()
    # The outward normal: stepping along it leaves the shape, stepping against it enters.
    n_local = surface_normal_local(kind, _to_local(hit, centre, yaw)[None], half[None], np.array([top]))[0]
    assert np.linalg.norm(n_local) == pytest.approx(1.0)
    c, s = np.cos(yaw), np.sin(yaw)
    n = np.array([c * n_local[0] - s * n_local[1], s * n_local[0] + c * n_local[1], n_local[2]])
    eps = 1e-4 * min(half.min(), 1.0)
    assert not inside(kind, (hit + eps * n)[None], centre, yaw, half, top)[0]
    assert float(n @ d) <= 1e-9  # the ray meets the surface from outside


@pytest.mark.parametrize("kind", [BOX, CYLINDER, CONE, SPHERE])
def test_rays_hit_the_surface_first(kind):
    @settings(max_examples=60, deadline=None)
    @given(primitive_and_ray(kind))
    def run(data):
        _check_hit(kind, data)

    run()


@pytest.mark.parametrize("kind", [BOX, CYLINDER, CONE, SPHERE])
def test_rays_that_pass_by_miss(kind):
    @settings(max_examples=60, deadline=None)
    @given(primitive_and_ray(kind), st.floats(0.05, 10.0))
    def run(data, clearance):
        origin, d, centre, yaw, half, top = data
        # Shift the ray sideways so that it clears the bounding sphere.
        side = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
        side /= np.linalg.norm(side)
        shifted = origin + side * (2 * np.linalg.norm(half) + clearance)
        t = intersect(kind, shifted, d[None], centre[None], np.array([yaw]), half[None], np.array([top]))[0]
        assert t == np.inf

    run()


# ---------------------------------------------------------------- rendered LiDAR points

CFG = dict(
    seed=3, num_train=24, num_val=8, image_height=48, image_width=132, cache_dir=None, world=WorldConfig()
)


@pytest.fixture(scope="module")
def source():
    return SyntheticSource(CFG, "train")


@pytest.mark.parametrize("index", [0, 9, 17])
def test_lidar_points_lie_on_the_surfaces_they_hit(source, index):
    fr = source.render_frame(index, cameras=False)
    lid, prims = fr.lidar, fr.primitives
    sigma = source.world_cfg.lidar_range_noise_m
    world = lid.points[:, :3].astype(np.float64) @ fr.lidar2global[:3, :3].T + fr.lidar2global[:3, 3]
    dist = np.empty(len(world))
    ground = lid.prim == -1
    dist[ground] = np.abs(world[ground, 2])
    for kind in (BOX, CYLINDER, CONE, SPHERE):
        m = ~ground & (prims.kind[np.maximum(lid.prim, 0)] == kind)
        i = lid.prim[m]
        dist[m] = surface_distance(
            kind, world[m], prims.centre[i], prims.yaw[i], prims.half[i], prims.top_radius[i]
        )
    # float32 storage of the points adds ~1e-5 m at 70 m.
    assert np.all(dist <= np.abs(lid.range_noise) + 5e-5), (
        f"worst excess {np.max(dist - np.abs(lid.range_noise)):.4g} m"
    )
    assert np.all(np.abs(lid.range_noise) < 6 * sigma)
    assert np.std(lid.range_noise) == pytest.approx(sigma, rel=0.1)
    assert ground.mean() > 0.2 and (~ground).mean() > 0.05  # both the ground and objects are hit
    # The points' instance ids are those of the primitives they hit.
    np.testing.assert_array_equal(lid.instance[~ground], prims.instance[lid.prim[~ground]])
    assert np.all(lid.instance[ground] == -1)


def test_point_format_and_rings(source):
    fr = source.render_frame(4, cameras=False)
    p = fr.lidar.points
    assert p.dtype == np.float32 and p.shape[1] == 5
    assert np.all((p[:, 3] >= 0) & (p[:, 3] <= 255)) and np.all(p[:, 3] == np.round(p[:, 3]))
    ring = p[:, 4].astype(int)
    assert set(np.unique(ring)) <= set(range(32)) and np.all(p[:, 4] == ring)
    elev = np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))
    expected = np.linspace(-30.67, 10.67, 32)[ring]
    np.testing.assert_allclose(elev, expected, atol=1e-3)  # range noise is along the ray
    assert np.all(np.linalg.norm(p[:, :3], axis=1) <= source.world_cfg.lidar_max_range_m + 0.2)
    # Nearest ground ring of a 1.84 m high HDL-32E: about 3.1 m away, as in nuScenes.
    r0 = np.hypot(p[ring == 0, 0], p[ring == 0, 1])
    assert 2.9 < np.median(r0) < 3.4


def test_object_parts_fill_their_boxes(source):
    """Every part lies inside its object's GT box, and one part holds the box's centre."""
    for i in (0, 8, 16):
        scene = source.scene_of(i)
        t = 0.7  # between keyframes: shapes move rigidly with their boxes
        prims, boxes = scene.primitives_at(t), scene.boxes_world(t)
        objs = prims.owner >= 0
        corners = prims.take(np.flatnonzero(objs)).corners()  # (m, 8, 3) bounding boxes of the parts
        owner = prims.owner[objs]
        for k in range(len(boxes)):
            mine = owner == k
            pts = corners[mine].reshape(-1, 3)
            assert points_in_boxes(pts, boxes[k : k + 1], margin=1e-6).all(), (
                f"part outside box of object {k}"
            )
            idx = np.flatnonzero(objs)[mine]
            centre = boxes[k, :3][None]
            holds = [
                inside(
                    int(prims.kind[j]),
                    centre,
                    prims.centre[j],
                    prims.yaw[j],
                    prims.half[j],
                    prims.top_radius[j],
                )[0]
                for j in idx
            ]
            assert any(holds), f"no part of object {k} ({scene.labels[k]}) contains its centre"


@pytest.mark.parametrize("index", [2, 21])
def test_culling_never_changes_what_the_sensors_see(source, index):
    """Casting with the culled rectangles equals brute force (every primitive against every ray)
    on a strided subset of each sensor's rays."""
    from contrastalign.data.synthetic.raycast import camera_rects, cast, lidar_rects
    from contrastalign.geometry.transforms import invert_rigid

    scene = source.scene_of(index)
    t = scene.keyframe_time(index % scene.frames)
    prims = scene.primitives_at(t)
    world = source.world

    def brute(origin, dirs_subset):
        n = len(dirs_subset)
        return cast(prims, origin, dirs_subset, n, np.tile([0, 1, 0, n], (len(prims), 1)))

    lidar2world = scene.ego2global(t) @ world.rig.lidar2ego
    cams = world.cameras
    H, Wd = cams.height, cams.width
    for c in range(6):
        cam2world = lidar2world @ cams.cam2lidar[c]
        origin = cam2world[:3, 3].copy()
        dirs = cams.dirs_cam[c] @ cam2world[:3, :3].T
        depth, hit = cast(
            prims, origin, dirs, Wd, camera_rects(prims, invert_rigid(cam2world), cams.K[c], H, Wd)
        )
        sub = np.arange(c, H * Wd, 5)
        d_ref, h_ref = brute(origin, dirs[sub])
        np.testing.assert_array_equal(hit[sub], h_ref)
        np.testing.assert_array_equal(depth[sub], d_ref)
    lid = world.lidar
    phase = 0.3 * 2 * np.pi / lid.steps
    dirs = lid.directions(phase) @ lidar2world[:3, :3].T
    origin = lidar2world[:3, 3].copy()
    rects = lidar_rects(prims, invert_rigid(lidar2world), lid.elevations, phase, lid.steps, 1e6)
    depth, hit = cast(prims, origin, dirs, lid.steps, rects)
    sub = np.arange(index, len(dirs), 7)
    d_ref, h_ref = brute(origin, dirs[sub])
    np.testing.assert_array_equal(hit[sub], h_ref)
    np.testing.assert_array_equal(depth[sub], d_ref)

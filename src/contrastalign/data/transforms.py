"""Augmentation and resize/crop of a ``Sample``, keeping the calibration consistent.

Image transforms (resize, crop, flip, rotation) change the pixels and are recorded in
``post_rot``/``post_trans`` (original pixel -> augmented pixel), exactly as BEVFusion's
``ImageAug3D``; ``intrinsics`` and ``cam2lidar`` are left untouched.

LiDAR transforms (global rotation about z, uniform scale, translation, flips) move the points,
the boxes and their velocities, and are recorded in ``lidar_aug`` (original LiDAR frame ->
augmented frame), as BEVFusion's ``GlobalRotScaleTrans`` + ``RandomFlip3D``.

All randomness comes from the ``numpy.random.Generator`` passed in, so a sample's augmentation
is fixed by the seed the dataset derives from ``(seed, epoch, index)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

from contrastalign.data.sample import Sample
from contrastalign.geometry.boxes import transform_boxes

__all__ = [
    "ImageAugParams",
    "sample_image_aug",
    "apply_image_aug",
    "image_aug_matrices",
    "LidarAugParams",
    "sample_lidar_aug",
    "lidar_aug_matrix",
    "apply_lidar_aug",
    "SampleTransform",
]


# ----------------------------------------------------------------------------- images
@dataclass(frozen=True)
class ImageAugParams:
    """One camera's image transform: resize factor, crop box (x0, y0, x1, y1) in the resized
    image, horizontal flip, rotation in degrees (counter-clockwise, about the crop centre)."""

    resize: float
    crop: tuple[int, int, int, int]
    flip: bool
    rotate_deg: float


def sample_image_aug(
    rng: np.random.Generator | None,
    src_hw: tuple[int, int],
    final_hw: tuple[int, int],
    resize_lim: tuple[float, float],
    bot_pct_lim: tuple[float, float] = (0.0, 0.0),
    rot_lim_deg: tuple[float, float] = (0.0, 0.0),
    flip: bool = False,
    test_resize: float = 1.0,
) -> ImageAugParams:
    """Draw an image transform as BEVFusion's ``ImageAug3D`` does.

    Resize factors are relative to the width-fit scale ``final_w / src_w`` (so 1.0 maps the
    source width onto the model input width). With ``rng=None`` the deterministic test-time
    transform is returned: ``test_resize``, centred horizontal crop, bottom crop at the mean
    ``bot_pct_lim``, no flip, no rotation.
    """
    H, W = src_hw
    fH, fW = final_hw
    base = fW / W
    if rng is not None:
        resize = base * float(rng.uniform(*resize_lim))
        newW, newH = int(W * resize), int(H * resize)
        crop_h = int((1 - rng.uniform(*bot_pct_lim)) * newH) - fH
        crop_w = int(rng.uniform(0, max(0, newW - fW)))
        do_flip = bool(flip and rng.uniform() < 0.5)
        rotate = float(rng.uniform(*rot_lim_deg))
    else:
        resize = base * test_resize
        newW, newH = int(W * resize), int(H * resize)
        crop_h = int((1 - np.mean(bot_pct_lim)) * newH) - fH
        crop_w = int(max(0, newW - fW) / 2)
        do_flip = False
        rotate = 0.0
    return ImageAugParams(resize, (crop_w, crop_h, crop_w + fW, crop_h + fH), do_flip, rotate)


def image_aug_matrices(p: ImageAugParams) -> tuple[np.ndarray, np.ndarray]:
    """(post_rot (3, 3), post_trans (3,)) of an image transform: original -> augmented pixel."""
    rot = np.eye(2) * p.resize
    tran = -np.asarray(p.crop[:2], dtype=np.float64)
    if p.flip:
        A = np.array([[-1.0, 0.0], [0.0, 1.0]])
        b = np.array([p.crop[2] - p.crop[0], 0.0])
        rot, tran = A @ rot, A @ tran + b
    if p.rotate_deg != 0.0:
        h = p.rotate_deg / 180.0 * np.pi
        # PIL rotates counter-clockwise on screen (v points down): this is that map.
        A = np.array([[np.cos(h), np.sin(h)], [-np.sin(h), np.cos(h)]])
        centre = np.array([p.crop[2] - p.crop[0], p.crop[3] - p.crop[1]], dtype=np.float64) / 2
        b = A @ -centre + centre
        rot, tran = A @ rot, A @ tran + b
    post_rot = np.eye(3)
    post_rot[:2, :2] = rot
    post_trans = np.zeros(3)
    post_trans[:2] = tran
    return post_rot, post_trans


def apply_image_aug(img: np.ndarray, p: ImageAugParams) -> np.ndarray:
    """(H, W, 3) uint8 -> (fH, fW, 3) uint8, the pixels of ``image_aug_matrices(p)``.

    Pixel convention: the continuous coordinate u of a pixel's centre is its index (as in the
    LSS frustum grid ``linspace(0, W - 1, W_feat)``), so resize maps index i to i * resize.
    """
    H, W = img.shape[:2]
    newW, newH = int(W * p.resize), int(H * p.resize)
    pil = Image.fromarray(img)
    if (newW, newH) != (W, H):
        pil = pil.resize((newW, newH), resample=Image.BILINEAR)
    pil = pil.crop(p.crop)
    if p.flip:
        pil = pil.transpose(Image.FLIP_LEFT_RIGHT)
    if p.rotate_deg != 0.0:
        pil = pil.rotate(p.rotate_deg, resample=Image.BILINEAR)
    return np.asarray(pil, dtype=np.uint8)


# ----------------------------------------------------------------------------- LiDAR
@dataclass(frozen=True)
class LidarAugParams:
    rotation: float = 0.0  # rad, about +z
    scale: float = 1.0
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    flip_x: bool = False  # mirror x -> -x ("vertical" flip in BEVFusion's naming)
    flip_y: bool = False  # mirror y -> -y ("horizontal" flip)


def sample_lidar_aug(
    rng: np.random.Generator,
    rot_range: tuple[float, float],
    scale_range: tuple[float, float],
    translation_std: float,
    flip_x: bool,
    flip_y: bool,
) -> LidarAugParams:
    return LidarAugParams(
        rotation=float(rng.uniform(*rot_range)),
        scale=float(rng.uniform(*scale_range)),
        translation=tuple(float(v) for v in rng.normal(0.0, translation_std, size=3)),
        flip_x=bool(flip_x and rng.uniform() < 0.5),
        flip_y=bool(flip_y and rng.uniform() < 0.5),
    )


def lidar_aug_matrix(p: LidarAugParams) -> np.ndarray:
    """(4, 4) ``flip @ (translate . scale . rotate)``: original LiDAR -> augmented LiDAR."""
    c, s = np.cos(p.rotation), np.sin(p.rotation)
    T = np.eye(4)
    T[:3, :3] = p.scale * np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T[:3, 3] = p.translation
    F = np.diag([-1.0 if p.flip_x else 1.0, -1.0 if p.flip_y else 1.0, 1.0, 1.0])
    return F @ T


def apply_lidar_aug(sample: Sample, T: np.ndarray) -> Sample:
    """Move points, boxes, velocities and the GT's camera counterparts by the (4, 4) transform T
    and compose it into ``lidar_aug``. Intensity and ring are unchanged."""
    points = sample.points.copy()
    points[:, :3] = (points[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    boxes = transform_boxes(sample.boxes, T)
    counterparts = None
    if sample.counterparts is not None:
        counterparts = sample.counterparts @ T[:3, :3].T + T[:3, 3]
    return sample.replace(
        points=points, boxes=boxes, lidar_aug=T @ sample.lidar_aug, counterparts=counterparts
    )


# ----------------------------------------------------------------------------- pipeline
class SampleTransform:
    """Resize/crop to the model input size, and (in training) augment images and LiDAR.

    Args:
        final_hw: the model input image size (H, W).
        train: draw random augmentations; otherwise apply the deterministic test transform.
        augment: an ``AugmentConfig``-shaped object (``config/data.py``); None = no aug.
    """

    def __init__(self, final_hw: tuple[int, int], train: bool, augment=None):
        self.final_hw = (int(final_hw[0]), int(final_hw[1]))
        self.train = bool(train)
        self.augment = augment

    def _aug(self, name, default):
        return getattr(self.augment, name, default) if self.augment is not None else default

    def __call__(self, sample: Sample, rng: np.random.Generator | None) -> Sample:
        enabled = self.train and rng is not None and bool(self._aug("enabled", False))
        img_rng = rng if enabled else None
        images, post_rot, post_trans = [], [], []
        for c in range(len(sample.cam_names)):
            p = sample_image_aug(
                img_rng,
                sample.image_size,
                self.final_hw,
                resize_lim=tuple(self._aug("resize_lim", (1.0, 1.0))),
                bot_pct_lim=tuple(self._aug("bot_pct_lim", (0.0, 0.0))),
                rot_lim_deg=tuple(self._aug("rot_lim_deg", (0.0, 0.0))),
                flip=bool(self._aug("image_flip", False)),
                test_resize=float(self._aug("test_resize", 1.0)),
            )
            R, t = image_aug_matrices(p)
            identity = p.resize == 1.0 and p.crop == (0, 0, sample.image_size[1], sample.image_size[0])
            identity = identity and not p.flip and p.rotate_deg == 0.0
            images.append(sample.images[c] if identity else apply_image_aug(sample.images[c], p))
            # Compose with whatever image transform the sample already carries.
            post_rot.append(R @ sample.post_rot[c])
            post_trans.append(R @ sample.post_trans[c] + t)
        out = sample.replace(
            images=np.stack(images), post_rot=np.stack(post_rot), post_trans=np.stack(post_trans)
        )
        if enabled:
            lp = sample_lidar_aug(
                rng,
                rot_range=tuple(self._aug("rot_range", (0.0, 0.0))),
                scale_range=tuple(self._aug("scale_range", (1.0, 1.0))),
                translation_std=float(self._aug("translation_std", 0.0)),
                flip_x=bool(self._aug("flip_x", False)),
                flip_y=bool(self._aug("flip_y", False)),
            )
            out = apply_lidar_aug(out, lidar_aug_matrix(lp))
        return out

"""The ranges of the configs' numeric fields, checked on a composed config.

OmegaConf checks types and keys but not values, so ``k=-1`` or ``tau=2`` would train to the
end without a word. ``check_ranges(cfg)`` walks a composed config; every node typed by a schema
dataclass (``config/*.py``, most generated from the constructors by ``config/builds.py``) is checked against ``RANGES`` of its class (and its bases), and any
value outside its range fails with one line per key, naming the dotted key, the value, the range
and what the field means. ``compose_config`` and ``contrastalign-train`` call it after composition.

A field that takes an interpolation (``fusion.k: ${k}`` in a YAML) is checked where the value is written
(the knob ``k``). ``None`` (an optional field left unset) and ``???`` are skipped. For list fields,
a range applies to every element. ``NO_RANGE`` names the numeric fields that have none;
``tests/config/test_ranges.py`` checks that every int and float field of every schema is in one
of the two tables, so a new field cannot be forgotten.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from omegaconf import DictConfig, ListConfig, OmegaConf

from contrastalign.config.align import ContrastiveAlignConfig, EdgeAlignConfig
from contrastalign.config.backbone import BackboneConfig, SwinTBackboneConfig, TinyBackboneConfig
from contrastalign.config.data import AugmentConfig, NuScenesDataConfig, SyntheticDataConfig
from contrastalign.config.eval import EvalConfig
from contrastalign.config.fusion import (
    ContrastAlignFusionConfig,
    ContrastAlignLocalFusionConfig,
    GraphBEVFusionConfig,
)
from contrastalign.config.head import CenterPointHeadConfig, TransFusionHeadConfig
from contrastalign.config.lidar import PillarsConfig
from contrastalign.config.logger import LoggerConfig
from contrastalign.config.noise import NoiseConfig
from contrastalign.config.schema import Config, ImageConfig
from contrastalign.config.trainer import TrainerConfig
from contrastalign.config.view_transform import GraphLSSConfig, LSSConfig
from contrastalign.config.world import ClassSpec, WorldConfig

__all__ = ["Range", "RANGES", "NO_RANGE", "check_ranges", "range_problems"]


@dataclass(frozen=True)
class Range:
    """An interval of allowed values, with what the field means (for the error message)."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    why: str = ""

    def __contains__(self, v) -> bool:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return not (self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi))

    def __str__(self) -> str:
        if self.lo is not None and self.hi is not None:
            return f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        return f"{'<' if self.hi_open else '<='} {self.hi:g}"


def at_least(lo: float, why: str = "") -> Range:
    return Range(lo=lo, why=why)


def positive(why: str = "") -> Range:
    return Range(lo=0, lo_open=True, why=why)


def unit(why: str = "a probability") -> Range:
    return Range(0, 1, why=why)


COUNT = at_least(1, "a count")
CHANNELS = at_least(1, "a channel count")
WORKERS = at_least(0, "a number of worker processes; 0 loads in the main process")
SEED = at_least(0, "a seed (NumPy needs a non-negative one)")
WEIGHT = at_least(0, "a loss weight")
LENGTH = positive("a length (m)")
SIZE = at_least(1, "an image size in pixels")
CAMERA_DROPOUT = Range(
    0, 1, hi_open=True, why="the training-time dropout probability of the dense camera BEV"
)

# Ranges by field name, for every schema: a name means the same in every part (``out_channels``
# is a channel count wherever it appears). ``RANGES`` below adds what is particular to one schema,
# and wins where both name a field.
BY_NAME: dict[str, Range] = {
    "seed": SEED,
    "num_workers": WORKERS,
    "batch_size": COUNT,
    "image_height": SIZE,
    "image_width": SIZE,
    "num_proposals": COUNT,
    "camera_dropout": CAMERA_DROPOUT,
    "embed_dim": CHANNELS,
    "embed_hidden": CHANNELS,
    "proposal_stride": at_least(1, "a stride"),
    "layer_strides": at_least(1, "a stride"),
    "layer_nums": at_least(0, "blocks per stage"),
    "splat_radius_cells": at_least(0, "a radius (cells)"),
    "splat_sigma_scale": positive("a Gaussian width factor"),
    "peak_kernel": at_least(1, "a max-pool kernel (cells)"),
    "min_radius": at_least(0, "a radius (cells)"),
    "code_weights": at_least(0, "a loss weight"),
    "upsample_strides": positive("an upsampling factor"),
    "viz_score_threshold": unit("a score"),
    "score_threshold": unit("a score"),
    "gaussian_overlap": Range(0, 1, lo_open=True, hi_open=True, why="a box overlap"),
    "heatmap_alpha": at_least(0, "the Gaussian focal loss's exponent"),
    "heatmap_gamma": at_least(0, "the Gaussian focal loss's exponent"),
    "num_classes": Range(1, 10, why="the nuScenes detection classes"),
    "max_boxes": Range(1, 500, why="boxes per sample (the nuScenes results format allows 500)"),
}
# ... and by the end of its name: every ``*_channels`` is a channel count, every ``*_weight`` a
# loss weight.
BY_SUFFIX: tuple[tuple[str, Range], ...] = (("_channels", CHANNELS), ("_weight", WEIGHT))


def _by_name(name: str) -> Range | None:
    if name in BY_NAME:
        return BY_NAME[name]
    return next((r for suffix, r in BY_SUFFIX if name.endswith(suffix)), None)


RANGES: dict[type, dict[str, Range]] = {
    Config: {
        "tau": Range(0, 1, hi_open=True, why="the BEV IoU threshold for positive pairs (Eq. 7)"),
        "k": at_least(1, "the number of nearest camera instances (Eq. 9)"),
        "temperature": positive("the InfoNCE temperature"),
    },
    ImageConfig: {"height": SIZE, "width": SIZE},
    EvalConfig: {
        "max_samples": at_least(1, "a number of samples (null: the whole split)"),
        "first_sample": at_least(0, "a sample index"),
    },
    TrainerConfig: {
        "max_steps": at_least(1, "a number of optimiser steps"),
        "lr": positive("the learning rate"),
        "weight_decay": at_least(0, "AdamW's weight decay"),
        "pct_start": Range(0, 1, lo_open=True, hi_open=True, why="the one-cycle warm-up share of the steps"),
        "div_factor": positive("the one-cycle initial lr divisor"),
        "final_div_factor": positive("the one-cycle final lr divisor"),
        "grad_clip": at_least(0, "the gradient-norm clip; 0 disables it"),
        "threads": at_least(0, "torch threads; 0 keeps torch's default"),
        "checkpoint_every": at_least(0, "steps between checkpoints; 0: only at the end"),
        "eval_every": at_least(0, "steps between evaluations; 0 disables them"),
        "eval_samples": COUNT,
        "log_every": at_least(1, "steps between logged scalars"),
    },
    LoggerConfig: {
        "rerun_frames": at_least(0, "evaluation frames in the recording"),
        "viz_every": at_least(0, "steps between training-batch visualisations; 0 disables them"),
    },
    AugmentConfig: {
        "resize_lim": positive("image resize factors"),
        "test_resize": positive("the test-time image resize factor"),
        "bot_pct_lim": unit("a share of the image height cropped from the bottom"),
        "scale_range": positive("LiDAR scale factors"),
        "translation_std": at_least(0, "a standard deviation (m)"),
        "misalign_prob": unit(),
        "misalign_rot_deg": at_least(0, "a rotation magnitude (degrees)"),
        "misalign_trans_m": at_least(0, "a translation magnitude (m)"),
        "lag_prob": unit(),
        "lag_max_s": at_least(0, "a lag (s)"),
        "misalign_scale_max": at_least(0, "a factor on graphbev_code's noise stds"),
    },
    BackboneConfig: {"stride": at_least(1, "a feature stride")},
    TinyBackboneConfig: {"widths": CHANNELS, "blocks": at_least(1, "blocks per stage")},
    SwinTBackboneConfig: {
        "depths": at_least(1, "blocks per stage"),
        "num_heads": at_least(1, "attention heads"),
        "window_size": at_least(1, "the attention window (tokens)"),
        "patch_size": at_least(1, "the patch size (pixels)"),
        "mlp_ratio": positive("the MLP width ratio"),
        "drop_path_rate": Range(0, 1, hi_open=True, why="a stochastic-depth probability"),
        "attn_drop_rate": Range(0, 1, hi_open=True, why="a dropout probability"),
    },
    LSSConfig: {
        "image_size": SIZE,
        "feature_stride": at_least(1, "a feature stride"),
        "downsample": at_least(1, "a downsampling factor"),
    },
    GraphLSSConfig: {
        "num_neighbours": at_least(1, "the number of projected LiDAR neighbours"),
    },
    SyntheticDataConfig: {
        "num_train": at_least(0, "a number of samples"),
        "num_val": at_least(0, "a number of samples"),
    },
    NuScenesDataConfig: {
        "num_sweeps": at_least(0, "previous LiDAR sweeps per keyframe"),
        "sweep_remove_close_m": at_least(0, "a radius (m)"),
        "velocity_max_time_diff_s": positive("a time difference (s)"),
        "lag_tolerance_s": at_least(0, "a time tolerance (s)"),
    },
    WorldConfig: {
        "radius_m": LENGTH,
        "objects_mean": at_least(0, "an expected count"),
        "clutter_mean": at_least(0, "an expected count"),
        "class_frequency_power": at_least(0, "an exponent on the class frequencies"),
        "box_inset_m": at_least(0, "an inset (m)"),
        "night_fraction": unit("a share of scenes"),
        "frames_per_scene": at_least(1, "keyframes per scene"),
        "keyframe_interval_s": positive("a time interval (s)"),
        "max_lag_s": at_least(0, "a lag (s)"),
        "road_curvature_max": at_least(0, "a curvature (1/m)"),
        "crossing_probability": unit(),
        "lanes_per_direction": at_least(1, "lanes"),
        "lane_width_m": LENGTH,
        "parking_probability": unit(),
        "parking_width_m": LENGTH,
        "sidewalk_width_m": LENGTH,
        "building_probability": unit(),
        "ego_speed": at_least(0, "a speed (m/s)"),
        "ego_stopped_fraction": unit("a share of scenes"),
        "lidar_beams": at_least(1, "LiDAR rings"),
        "lidar_elevation_deg": Range(-90, 90, why="an elevation angle (degrees)"),
        "lidar_azimuth_steps": at_least(1, "rays per ring"),
        "lidar_max_range_m": LENGTH,
        "lidar_range_noise_m": at_least(0, "a standard deviation (m)"),
        "lidar_dropout": unit(),
        "lidar_range_dropout": unit(),
        "lidar_dark_dropout": unit(),
        "image_noise_day": at_least(0, "a standard deviation (0..255)"),
        "image_noise_night": at_least(0, "a standard deviation (0..255)"),
        "night_ambient": unit("a light level"),
        "night_light_range_m": LENGTH,
        "appearance_class_separation": unit("a share of instances"),
        "appearance_instance_variation": at_least(0, "a relative jitter"),
    },
    ClassSpec: {
        "frequency": at_least(0, "a class share"),
        "size": LENGTH,
        "size_std": at_least(0, "a relative standard deviation"),
        "moving_fraction": unit("a share of instances"),
        "stopped_fraction": unit("a share of instances"),
        "speed": at_least(0, "a speed (m/s)"),
        "dark_fraction": unit("a share of instances"),
    },
    ContrastAlignFusionConfig: {
        "tau": Range(0, 1, hi_open=True, why="the BEV IoU threshold for positive pairs (Eq. 7)"),
        "k": at_least(1, "the number of nearest camera instances (Eq. 9)"),
        "temperature": positive("the InfoNCE temperature"),
        "match_threshold": Range(-1, 1, why="a cosine similarity"),
        "gt_roi_jitter": at_least(0, "a jitter (std)"),
        "oracle_radius": LENGTH,
    },
    ContrastAlignLocalFusionConfig: {
        "temperature": positive("the InfoNCE and attention temperature"),
        "search_radius": at_least(0, "the candidates' search radius R (m)"),
        "offset_step": LENGTH,
        "label_sigma": LENGTH,
        "assign_radius": LENGTH,
    },
    GraphBEVFusionConfig: {
        "max_shift_cells": at_least(0, "a shift (cells)"),
    },
    PillarsConfig: {
        "pillar_size": LENGTH,
        "max_points_per_pillar": COUNT,
        "max_pillars": COUNT,
        "point_features": Range(1, 5, why="point features (x, y, z, intensity, ring)"),
    },
    TransFusionHeadConfig: {
        "num_heads": at_least(1, "attention heads"),
        "dropout": Range(0, 1, hi_open=True, why="a dropout probability"),
        "focal_alpha": unit("the focal loss's class balance"),
        "focal_gamma": at_least(0, "the focal loss's exponent"),
    },
    CenterPointHeadConfig: {
        "num_peaks": COUNT,
    },
    EdgeAlignConfig: {
        "max_lag_s": at_least(0, "the largest camera lag searched (s)"),
        "lag_step_s": positive("the lag grid's step (s)"),
        "translation_range_m": at_least(0, "the shared translation grid's half-width (m)"),
        "rotation_range_deg": Range(0, 90, why="the shared rotation grid's half-width (degrees)"),
        "edge_keep": Range(0, 1, lo_open=True, why="the share of pixels kept as image edges"),
        "blur": at_least(0, "a Gaussian blur of the image edges (px)"),
        "max_width": at_least(16, "the widest image processed at full size (px)"),
        "margin": at_least(0, "the relative score gain a spatial correction needs"),
        "min_gain": at_least(0, "the absolute score gain a correction needs"),
        "lag_margin": at_least(0, "the relative score gain a camera lag needs"),
        "evidence_ratio": at_least(0, "a camera's match rate over its chance rate, for its own correction"),
        "model_margin": at_least(
            0, "the relative gain a camera's translation fit needs over its rotation fit"
        ),
        "camera_rotation_range_deg": Range(0, 90, why="each camera's rotation grid's half-width (degrees)"),
        "aligned_rate": unit("the told share of edge points on edges above which no wide search runs"),
        "min_features": COUNT,
    },
    ContrastiveAlignConfig: {
        "embed_dim": CHANNELS,
        "image_channels": CHANNELS,
        "point_hidden": CHANNELS,
        "temperature": positive("the InfoNCE temperature of the candidate scores"),
        "margin": Range(0, 2, why="the mean-cosine gain over the told calibration a camera's estimate needs"),
        "camera_rotation_range_deg": Range(0, 90, why="each camera's rotation grid's half-width (degrees)"),
        "translation_range_m": at_least(0, "the shared translation grid's half-width (m)"),
        "max_points": COUNT,
        "min_points": COUNT,
        "max_width": at_least(16, "the widest image processed at full size (px)"),
    },
    NoiseConfig: {
        "severity": Range(1, 5, why="a benchmark severity"),
        "rot_deg": at_least(0, "a rotation magnitude (degrees)"),
        "trans_m": at_least(0, "a translation magnitude (m)"),
        "lag_s": at_least(0, "a lag (s)"),
    },
}
# List fields of numbers that have no element range, and why (every scalar int and float field
# has a range in RANGES: tests/config/test_ranges.py).
NO_RANGE: dict[str, str] = {
    "GridConfig.xbound/ybound/zbound/dbound": "[min, max, step], checked as an interval (_grid_problems)",
    "GridConfig.point_cloud_range": "[x_min, y_min, z_min, x_max, y_max, z_max], each min < max (_grid_problems)",
    "AugmentConfig.rot_lim_deg, rot_range": "rotation intervals: any sign",
    "xbound/ybound/zbound/dbound/point_cloud_range of the parts": "the grid, interpolated and checked there",
}


def _ranges_of(t: type) -> dict[str, Range]:
    out: dict[str, Range] = {}
    if dataclasses.is_dataclass(t):
        out = {f.name: r for f in dataclasses.fields(t) if (r := _by_name(f.name)) is not None}
    for cls in reversed(t.__mro__):
        out.update(RANGES.get(cls, {}))
    return out


def _interval_problems(key: str, v) -> list[str]:
    if not isinstance(v, (list, ListConfig)) or len(v) != 3:
        return []
    lo, hi, step = (float(x) for x in v)
    if not (lo < hi and step > 0):
        return [f"  {key}={list(v)}: must be [min, max, step] with min < max and step > 0 (a grid axis)"]
    return []


def _grid_problems(cfg: DictConfig) -> list[str]:
    grid = cfg.get("grid")
    if not isinstance(grid, DictConfig):
        return []
    out = []
    for name in ("xbound", "ybound", "zbound", "dbound"):
        if name in grid and not OmegaConf.is_missing(grid, name):
            out += _interval_problems(f"grid.{name}", grid[name])
    pcr = grid.get("point_cloud_range")
    if pcr is not None and len(pcr) == 6 and not all(float(pcr[i]) < float(pcr[i + 3]) for i in range(3)):
        out.append(
            f"  grid.point_cloud_range={list(pcr)}: must be [x_min, y_min, z_min, x_max, y_max, z_max] with each min < max"
        )
    return out


def range_problems(cfg: DictConfig) -> list[str]:
    """One line per value outside its range (empty when every value is in range)."""
    problems = _grid_problems(cfg)

    def walk(node, prefix: str) -> None:
        if isinstance(node, DictConfig):
            t = OmegaConf.get_type(node)
            ranges = _ranges_of(t) if isinstance(t, type) else {}
            for key in node.keys():
                key = str(key)
                if OmegaConf.is_missing(node, key) or OmegaConf.is_interpolation(node, key):
                    continue
                value = node[key]
                full = f"{prefix}{key}"
                if key in ranges and value is not None:
                    r = ranges[key]
                    values = list(value) if isinstance(value, ListConfig) else [value]
                    bad = [x for x in values if x not in r]
                    if bad:
                        shown = list(value) if isinstance(value, ListConfig) else value
                        each = "every element " if isinstance(value, ListConfig) else ""
                        where = f"in {r}" if r.lo is not None and r.hi is not None else str(r)
                        problems.append(
                            f"  {full}={shown}: {each}must be {where}" + (f", as {r.why}" if r.why else "")
                        )
                if isinstance(value, DictConfig) and key != "hydra":
                    walk(value, f"{full}.")

    walk(cfg, "")
    return problems


def check_ranges(cfg: DictConfig) -> None:
    """Raise ``ConfigError`` naming every value outside its range."""
    problems = range_problems(cfg)
    if problems:
        from contrastalign.config.compose import ConfigError

        raise ConfigError("invalid configuration: values out of range:\n" + "\n".join(problems))

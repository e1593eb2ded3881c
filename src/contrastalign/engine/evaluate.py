"""The inference loop of an evaluation: predict a split under each noise setting, gather the
ranks' results, score them (``evaluation/``: metric, breakdowns, RCE).

``run_robustness`` returns the ``metrics.json`` dict that ``evaluation/robustness.py`` describes.
The predictor is anything with ``predictor(batch) -> (detections, aux)``: the detector in eval
mode, or a test double. In a distributed run each rank evaluates a shard; results are gathered
by sample token (de-duplicating the sampler's padding), so a 2-rank evaluation equals a 1-rank one.
Predictions (LiDAR frame, as the model gives them) and ground truth are scored in the global
frame.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import numpy as np
import torch
import torch.utils.data
from tqdm import tqdm

from contrastalign.data.collate import Batch, collate
from contrastalign.data.dataset import build_dataset
from contrastalign.data.misalign import Corrupt, NoiseSetting
from contrastalign.data.source import TemporalLagUnavailable
from contrastalign.data.workers import worker_context
from contrastalign.engine import distributed as dist_utils
from contrastalign.engine.hooks import sample_frame
from contrastalign.evaluation.bootstrap import match_table
from contrastalign.evaluation.metrics import SampleGroundTruth, SamplePredictions
from contrastalign.evaluation.robustness import add_rce, evaluate_setting

__all__ = ["Predictor", "eval_frame", "predict_split", "gather_results", "run_robustness"]


Predictor = Callable[[Batch], tuple[list, dict]]


def _lidar2global(meta: dict) -> np.ndarray:
    return np.asarray(meta["ego2global"], dtype=np.float64) @ np.asarray(meta["lidar2ego"], dtype=np.float64)


def _gt_from_meta(meta: dict) -> SampleGroundTruth:
    """The sample's GT in the global frame, as the devkit evaluates (the nuScenes LiDAR frame is
    tilted by ~2 degrees; evaluating in it would shift TP errors slightly, docs/evaluation.md)."""
    gt = SampleGroundTruth(
        boxes=meta["boxes"],
        labels=meta["labels"],
        attributes=meta["attributes"],
        num_pts=np.asarray(meta["num_lidar_pts"]) + np.asarray(meta["num_radar_pts"]),
        ego_xy=meta["ego_xy"],
    )
    return gt.transformed(_lidar2global(meta), np.asarray(meta["ego2global"])[:2, 3])


def _pred_dict(det) -> dict:
    d = det.numpy() if hasattr(det, "numpy") else det
    return {k: np.asarray(d[k]) for k in ("boxes", "scores", "labels")}


def eval_frame(batch: Batch, i: int, det: dict, aux: dict, setting: str) -> dict:
    """The ``viz.logger.EvalFrame`` of sample ``i`` of a batch."""
    imgs = (batch.images[i].permute(0, 2, 3, 1).clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()
    return sample_frame(
        batch,
        i,
        aux,
        images=imgs,
        intrinsics=batch.intrinsics[i].cpu().numpy(),
        cam2lidar=batch.cam2lidar[i].cpu().numpy(),
        post_rot=batch.post_rot[i].cpu().numpy(),
        post_trans=batch.post_trans[i].cpu().numpy(),
        lidar_aug=batch.lidar_aug[i].cpu().numpy(),
        gt_boxes=batch.meta[i]["boxes"],
        gt_labels=batch.meta[i]["labels"],
        pred_boxes=det["boxes"],
        pred_scores=det["scores"],
        pred_labels=det["labels"],
        setting=setting,
        timestamp=int(batch.meta[i]["timestamp"]),
    )


@torch.no_grad()
def predict_split(
    predictor: Predictor,
    dataset,
    device: torch.device,
    batch_size: int = 2,
    num_workers: int = 0,
    max_samples: int | None = None,
    progress: bool = True,
    desc: str = "eval",
    on_frame: Callable[[int, dict], None] | None = None,
    frames: int = 0,
    first_sample: int = 0,
) -> dict[str, dict]:
    """Run the predictor over (this rank's shard of) samples ``[first_sample, first_sample +
    max_samples)`` of ``dataset`` (to its end when ``max_samples`` is None).

    Returns token -> {"gt": SampleGroundTruth, "pred": SamplePredictions, "night": bool,
    "index": int (the dataset index)}, in this rank's order; GT and predictions are in the
    global frame. ``gather_results`` merges the ranks' shards in dataset order.
    ``on_frame(frame_index, EvalFrame)`` is called for the first ``frames`` samples (rank 0).
    """
    first = int(first_sample)
    if first < 0 or (first > 0 and first >= len(dataset)):
        raise ValueError(
            f"eval.first_sample={first} is outside the {len(dataset)} samples of this split; "
            "raise data.num_val (or num_train) or lower eval.first_sample"
        )
    end = len(dataset) if max_samples is None else min(len(dataset), first + int(max_samples))
    subset = torch.utils.data.Subset(dataset, range(first, end))
    ws, rk = dist_utils.world_size(), dist_utils.rank()
    sampler = (
        torch.utils.data.DistributedSampler(subset, num_replicas=ws, rank=rk, shuffle=False)
        if ws > 1
        else None
    )
    # A private generator: evaluating must not consume the global RNG (exact resume).
    loader = torch.utils.data.DataLoader(
        subset,
        batch_size=batch_size,
        sampler=sampler,
        shuffle=False,
        num_workers=num_workers,
        multiprocessing_context=worker_context(num_workers),
        collate_fn=collate,
        generator=torch.Generator().manual_seed(0),
    )
    out: dict[str, dict] = {}
    # The dataset index of each sample, in the order the loader yields them (the sampler does not
    # shuffle): gathering the ranks' shards restores dataset order with it.
    order = list(sampler) if sampler is not None else list(range(len(subset)))
    seen = 0
    for batch in tqdm(
        loader, desc=desc, unit="batch", disable=not progress or rk != 0, leave=False, position=1
    ):
        dets, aux = predictor(batch.to(device))
        for i, det in enumerate(dets):
            meta = batch.meta[i]
            d = _pred_dict(det)
            out[meta["token"]] = {
                "gt": _gt_from_meta(meta),
                "pred": SamplePredictions(
                    boxes=d["boxes"], scores=d["scores"], labels=d["labels"]
                ).transformed(_lidar2global(meta)),
                "night": bool(meta["night"]),
                "index": first + order[seen],
            }
            if on_frame is not None and rk == 0 and seen < frames:
                on_frame(seen, eval_frame(batch, i, d, aux, desc))
            seen += 1
    return out


def gather_results(results: dict[str, dict]) -> dict[str, dict]:
    """Every rank's ``predict_split`` results, merged in dataset order.

    The metric breaks score ties by sample order (the devkit's results-file order), so the
    shards are put back in the order a single rank would have produced; the sampler's padding
    duplicates carry identical values and collapse onto one entry."""
    merged: dict[str, dict] = {}
    for part in dist_utils.all_gather_objects(results):
        merged.update(part)
    return dict(sorted(merged.items(), key=lambda item: item[1].get("index", 0)))


def run_robustness(
    predictor: Predictor,
    cfg,
    settings: Sequence[NoiseSetting],
    device: torch.device,
    logger=None,
    frames: int = 0,
    progress: bool = True,
    split: str = "val",
    dataset_fn: Callable[[Corrupt | None], object] | None = None,
    on_results: Callable[[NoiseSetting, dict[str, dict]], None] | None = None,
    score: bool = True,
    tables: dict | None = None,
) -> dict:
    """Evaluate ``predictor`` on ``split`` under each setting; returns the metrics.json dict
    (complete on rank 0; other ranks return an empty dict).

    ``tables``, if given, receives each setting's ``bootstrap.MatchTable`` under the setting's
    key (``clean``, ``spatial/<name>``, ``temporal/<name>``; rank 0): what ``per_sample.npz``
    holds for the report's paired bootstrap intervals.

    ``dataset_fn(corruption)`` builds the evaluation dataset (default: ``build_dataset(cfg, split,
    train=False, corruption=corruption)``); ``cfg`` needs ``eval`` (batch_size, num_workers,
    max_samples, seed, breakdown). ``on_results(setting, results)`` receives each setting's
    gathered ``predict_split`` results on rank 0 (e.g. to write a nuScenes results file).
    ``score=False`` only predicts (a split without annotations): no metric, no RCE; the dict
    then holds ``skipped`` alone."""
    if not any(s.kind == "clean" for s in settings):
        settings = [NoiseSetting(seed=int(cfg.eval.seed))] + list(settings)
    metrics: dict = {"spatial": {}, "temporal": {}, "RCE": {"spatial": {}, "temporal": {}}, "skipped": {}}
    bar = tqdm(settings, desc="settings", unit="setting", disable=not progress or dist_utils.rank() != 0)
    for idx, setting in enumerate(bar):
        bar.set_postfix(setting=setting.name)
        corruption = None if setting.kind == "clean" else Corrupt(setting)
        if dataset_fn is not None:
            dataset = dataset_fn(corruption)
        else:
            dataset = build_dataset(cfg, split, train=False, corruption=corruption)
        on_frame = None
        if logger is not None:
            base = idx * max(frames, 1)

            def on_frame(i, frame, _base=base):
                logger.log_eval_frame(_base + i, frame)

        try:
            local = predict_split(
                predictor,
                dataset,
                device,
                batch_size=int(cfg.eval.batch_size),
                num_workers=int(cfg.eval.num_workers),
                max_samples=cfg.eval.max_samples,
                first_sample=int(cfg.eval.get("first_sample", 0)),
                progress=progress,
                desc=setting.name,
                on_frame=on_frame,
                frames=frames,
            )
        except TemporalLagUnavailable as e:
            msg = f"{setting.name}: {e}"
            warnings.warn(f"skipping noise setting {msg}", stacklevel=2)
            metrics["skipped"][setting.name] = str(e)
            continue
        results = gather_results(local)
        if dist_utils.rank() != 0:
            continue
        if on_results is not None:
            on_results(setting, results)
        if not score:
            continue
        entry = evaluate_setting(results, with_breakdown=bool(cfg.eval.breakdown))
        entry["setting"] = setting.name
        if tables is not None:
            key = "clean" if setting.kind == "clean" else f"{setting.kind}/{setting.name}"
            tables[key] = match_table(
                {t: r["gt"] for t, r in results.items()}, {t: r["pred"] for t, r in results.items()}
            )
        if setting.kind == "clean":
            metrics["clean"] = entry
        else:
            metrics[setting.kind][setting.name] = entry
    if dist_utils.rank() != 0:
        return {}
    if not score:
        return {"skipped": metrics["skipped"]}
    return add_rce(metrics, {s.name for s in settings if s.graded_severity is not None})

"""Results files for the devkit's ``DetectionEval``, written by this library (main venv, torch).

Run by ``tools/parity/run.sh`` before ``compare.py --results-dir DIR``. On the real keyframes of
nuscenes-mini2 it writes, into DIR:

- ``noisy_ties.json``: noisy copies of the GT as LiDAR-frame detections (what a model outputs),
  with scores quantised to 4 levels (ties), moved to the global frame and written by the
  library's API (``Prediction.to_global``, ``write_results``), with the samples listed in
  reverse token order (so the file's order differs from the sorted one);
- ``model.json``: the predictions of a detector checkpoint (untrained, so random but a real
  forward pass on the real frames), written by ``contrastalign-eval ... results_json=``;

and, for each, ``<name>.metrics.json`` from ``contrastalign-score``. ``compare.py`` then runs the
devkit's own ``DetectionEval`` on every results file and checks its numbers against those.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
# The model of model.json: the tests' tiny sizes (a forward pass on 2 frames takes seconds).
TINY = [
    "image.height=64",
    "image.width=176",
    "grid.xbound=[-51.2,51.2,1.6]",
    "grid.ybound=[-51.2,51.2,1.6]",
    "grid.dbound=[1.0,52.0,2.0]",
    "trainer.threads=1",
]


def _bin(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def noisy_predictions(source, rng: np.random.Generator):
    """Per sample (reverse token order): a Prediction of noisy GT copies in the LiDAR frame."""
    from contrastalign.api import Prediction

    out = []
    for i in sorted(range(len(source)), key=lambda i: source.sample_tokens[i], reverse=True):
        sample = source[i]
        boxes, labels = [], []
        for b, lab in zip(sample.boxes, sample.labels):
            for _ in range(1 + int(rng.random() < 0.3)):  # some objects detected twice
                if rng.random() < 0.15:
                    continue
                p = np.nan_to_num(np.array(b, dtype=np.float64))
                p[:2] += rng.normal(0, rng.uniform(0.05, 1.5), 2)
                p[2] += rng.normal(0, 0.2)
                p[3:6] *= rng.uniform(0.85, 1.15, 3)
                p[6] += rng.normal(0, 0.3) + (np.pi if rng.random() < 0.1 else 0.0)
                p[7:9] = rng.normal(0, 1.5, 2)
                boxes.append(p)
                labels.append(int(lab) if rng.random() > 0.05 else int(rng.integers(10)))
        for _ in range(8):  # false positives
            p = np.array(
                [*rng.uniform(-45, 45, 2), rng.uniform(-2, 1), 4.5, 1.9, 1.7, rng.uniform(-3, 3), 0, 0]
            )
            boxes.append(p)
            labels.append(int(rng.integers(10)))
        scores = np.ceil(rng.uniform(0, 1, len(boxes)) * 4) / 4  # 4 levels: many ties
        pred = Prediction(
            sample.token, np.array(boxes).reshape(-1, 9), scores, np.array(labels, dtype=np.int64)
        )
        out.append((sample, pred))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mini2", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    sys.path.insert(0, str(REPO / "src"))
    from contrastalign.config.compose import compose_config
    from contrastalign.data.nuscenes import NuScenesSource
    from contrastalign.engine.checkpoint import save_checkpoint
    from contrastalign.evaluation.nuscenes_results import results_meta, write_results
    from contrastalign.models.detector import build_detector

    args.out.mkdir(parents=True, exist_ok=True)
    data = [f"data.root={args.mini2}", "data.version=v1.0-mini"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    # 1. Noisy GT copies with tied scores, through the API's conversion and the library's writer.
    source = NuScenesSource(args.mini2, "v1.0-mini")
    pairs = noisy_predictions(source, np.random.default_rng(args.seed))
    meta = results_meta(use_camera=False, use_lidar=True)
    write_results(
        args.out / "noisy_ties.json", {s.token: p.to_global(s).as_metric_input() for s, p in pairs}, meta
    )
    # 2. A detector checkpoint's predictions on the real frames, through contrastalign-eval.
    import torch

    torch.manual_seed(args.seed)
    cfg = compose_config(TINY)
    from omegaconf import OmegaConf

    ckpt = save_checkpoint(
        {
            "model": build_detector(cfg).state_dict(),
            "config": OmegaConf.to_yaml(cfg, resolve=True),
            "overrides": TINY,
            "step": 0,
        },
        args.out / "model" / "checkpoints" / "last.pt",
    )
    ev = [f"checkpoint={ckpt}", "data=nuscenes", *data, "eval.noise=[clean]", "eval.num_workers=0"]
    subprocess.run(
        [_bin("contrastalign-eval"), *ev, f"results_json={args.out / 'model.json'}"], check=True, env=env
    )
    for name in ("noisy_ties", "model"):
        cmd = [_bin("contrastalign-score"), f"results_json={args.out / (name + '.json')}", *data]
        subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    print(f"parity: results files and their contrastalign-score metrics in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

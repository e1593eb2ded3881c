"""Forward + backward latency of the LiDAR pillar encoder, the BEV decoder and both heads.

    .venv/bin/python benchmarks/lidar_head_latency.py              # CPU, 1 thread
    .venv/bin/python benchmarks/lidar_head_latency.py --device cuda  # on a GPU

Two sizes:
- ``demo``: BEV 128 x 128 (+-51.2 m at 0.8 m), 0.4 m pillars, small channels;
- ``nuscenes``: BEV 180 x 180 (+-54 m at 0.6 m), 0.3 m pillars, a 256-channel LiDAR BEV and
  BEVFusion's decoder (256 -> 512 channels) and head widths.
The point cloud is the first real nuScenes LiDAR sweep of ``../shared/data/nuscenes-mini2``
(about 34.7k points) when present, else 34.7k uniform points; 30 random GT boxes within 50 m.
Each part is timed alone on its own input (forward, loss where there is one, backward), batch 1,
median of ``--repeats`` after one warm-up. Writes ``benchmarks/results/lidar_head_latency.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from contrastalign.data.collate import Batch
from contrastalign.models.heads.bev_decoder import BEVDecoder
from contrastalign.models.heads.centerpoint import CenterPointHead
from contrastalign.models.heads.transfusion import TransFusionHead
from contrastalign.models.lidar.encoders import PillarEncoder

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "lidar_head_latency.json"
NUSC = ROOT.parent / "shared" / "data" / "nuscenes-mini2" / "samples" / "LIDAR_TOP"

PRESETS = {
    "demo": {
        "half": 51.2,
        "cell": 0.8,
        "pillars": dict(
            pfn_channels=32,
            backbone_channels=[32, 64],
            layer_nums=[1, 2],
            layer_strides=[2, 2],
            fpn_channels=[32, 32],
            upsample_strides=[1, 2],
            max_pillars=20000,
        ),
        "fused_channels": 64,
        "decoder": dict(
            out_channels=[64, 128],
            layer_nums=[2, 2],
            layer_strides=[1, 2],
            fpn_out_channels=[64, 64],
            upsample_strides=[1, 2],
        ),
        "transfusion": dict(
            hidden_channels=64, num_proposals=100, num_heads=8, ffn_channels=128, head_channels=32
        ),
        "centerpoint": dict(shared_channels=32, head_channels=32),
    },
    "nuscenes": {
        "half": 54.0,
        "cell": 0.6,
        "pillars": dict(
            pfn_channels=64,
            backbone_channels=[64, 128, 256],
            layer_nums=[3, 5, 5],
            layer_strides=[2, 2, 2],
            fpn_channels=[128, 64, 64],
            upsample_strides=[1, 2, 4],
            max_pillars=30000,
        ),
        "fused_channels": 256,
        "decoder": dict(
            out_channels=[128, 256],
            layer_nums=[5, 5],
            layer_strides=[1, 2],
            fpn_out_channels=[256, 256],
            upsample_strides=[1, 2],
        ),
        "transfusion": dict(
            hidden_channels=128, num_proposals=200, num_heads=8, ffn_channels=256, head_channels=64
        ),
        "centerpoint": dict(shared_channels=64, head_channels=64),
    },
}


def point_cloud(n_default: int = 34720) -> tuple[np.ndarray, str]:
    files = sorted(NUSC.glob("*.pcd.bin")) if NUSC.is_dir() else []
    if files:
        return np.fromfile(files[0], dtype=np.float32).reshape(-1, 5), files[0].name
    rng = np.random.default_rng(0)
    pts = np.zeros((n_default, 5), np.float32)
    pts[:, :2] = rng.uniform(-54, 54, (n_default, 2))
    pts[:, 2] = rng.uniform(-2, 2, n_default)
    pts[:, 3] = rng.uniform(0, 255, n_default)
    pts[:, 4] = rng.integers(0, 32, n_default)
    return pts, "uniform random"


def gt_boxes(n: int = 30) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(1)
    boxes = np.zeros((n, 9), np.float32)
    r, a = rng.uniform(3, 50, n), rng.uniform(-math.pi, math.pi, n)
    boxes[:, 0], boxes[:, 1] = r * np.cos(a), r * np.sin(a)
    boxes[:, 3:6] = rng.uniform([0.5, 0.5, 1.0], [10, 3, 3.5], (n, 3))
    boxes[:, 6] = rng.uniform(-math.pi, math.pi, n)
    boxes[:, 7:9] = rng.normal(0, 2, (n, 2))
    return torch.from_numpy(boxes), torch.from_numpy(rng.integers(0, 10, n))


def make_batch(points: np.ndarray, device: str) -> Batch:
    boxes, labels = gt_boxes()
    return Batch(
        points=torch.from_numpy(points)[None],
        points_mask=torch.ones(1, len(points), dtype=torch.bool),
        images=torch.zeros(1, 6, 3, 8, 8),
        intrinsics=torch.eye(3).repeat(1, 6, 1, 1),
        cam2lidar=torch.eye(4).repeat(1, 6, 1, 1),
        post_rot=torch.eye(3).repeat(1, 6, 1, 1),
        post_trans=torch.zeros(1, 6, 3),
        lidar_aug=torch.eye(4)[None],
        image_valid=torch.ones(1, 6, dtype=torch.bool),
        gt_boxes=[boxes],
        gt_labels=[labels],
    ).to(device)


def timed(step, repeats: int, device: str) -> dict:
    def once() -> float:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t = time.perf_counter()
        step()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return time.perf_counter() - t

    once()  # warm-up
    times = [once() for _ in range(repeats)]
    return {"median_s": statistics.median(times), "min_s": min(times), "runs": len(times)}


def bench_preset(name: str, preset: dict, batch: Batch, repeats: int, device: str) -> dict:
    half, cell = preset["half"], preset["cell"]
    bound = [-half, half, cell]
    pcr = [-half, -half, -5.0, half, half, 3.0]
    H = int(round(2 * half / cell))
    C = preset["fused_channels"]
    enc = PillarEncoder(pcr, bound, bound, **preset["pillars"]).to(device).train()
    dec = BEVDecoder(C, **preset["decoder"]).to(device).train()
    tf = (
        TransFusionHead(dec.out_channels, bound, bound, decoder=None, **preset["transfusion"])
        .to(device)
        .train()
    )
    cp = (
        CenterPointHead(dec.out_channels, bound, bound, decoder=None, **preset["centerpoint"])
        .to(device)
        .train()
    )
    fused = torch.randn(1, C, H, H, device=device, requires_grad=True)
    decoded = torch.randn(1, dec.out_channels, H, H, device=device, requires_grad=True)

    def run_encoder():
        enc(batch).sum().backward()

    def run_decoder():
        dec(fused).sum().backward()

    def run_head(head):
        def step():
            sum(head.loss(head(decoded), batch).values()).backward()

        return step

    parts = {
        "pillars": run_encoder,
        "decoder": run_decoder,
        "transfusion": run_head(tf),
        "centerpoint": run_head(cp),
    }
    out = {
        "bev": [H, H],
        "cell_m": cell,
        "pillar_m": enc.pillar_size[0],
        "lidar_channels": enc.out_channels,
        "fused_channels": C,
        "decoder_channels": dec.out_channels,
        "params": {
            "pillars": sum(p.numel() for p in enc.parameters()),
            "decoder": sum(p.numel() for p in dec.parameters()),
            "transfusion": sum(p.numel() for p in tf.parameters()),
            "centerpoint": sum(p.numel() for p in cp.parameters()),
        },
        "forward_backward": {},
    }
    for part, step in parts.items():
        out["forward_backward"][part] = timed(step, repeats, device)
        print(f"{name:9s} {part:12s} {out['forward_backward'][part]['median_s'] * 1e3:9.1f} ms", flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=list(PRESETS))
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    points, source = point_cloud()
    batch = make_batch(points, args.device)
    results = {
        "what": "forward + loss + backward latency, batch 1, one part at a time",
        "device": args.device if args.device == "cpu" else torch.cuda.get_device_name(),
        "threads": args.threads,
        "torch": torch.__version__,
        "machine": platform.platform(),
        "points": {"source": source, "count": int(len(points))},
        "presets": {},
    }
    for name in args.presets:
        results["presets"][name] = bench_preset(name, PRESETS[name], batch, args.repeats, args.device)
    if {"demo", "nuscenes"} <= set(results["presets"]):
        d, n = (results["presets"][k]["forward_backward"] for k in ("demo", "nuscenes"))
        results["nuscenes_over_demo"] = {k: n[k]["median_s"] / d[k]["median_s"] for k in d}
        print("nuscenes / demo:", {k: round(v, 1) for k, v in results["nuscenes_over_demo"].items()})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""Forward and backward latency of the camera branch: each image backbone (+ FPN), LSS, DepthLSS.

    .venv/bin/python benchmarks/camera_latency.py                 # demo + nuscenes, 1 thread and all
    .venv/bin/python benchmarks/camera_latency.py --presets demo --threads all
    .venv/bin/python benchmarks/camera_latency.py --device cuda   # on a GPU

Presets (batch 1 = 6 images; the synthetic world's nuScenes scene-0061 rig):
- ``demo``: 128 x 352 images, stride 8 (16 x 44 features), dbound [1, 52, 1] (D = 51), camera
  BEV C = 32 on 128 x 128 at 0.8 m, downsample 1; view transforms fed 64-channel features (tiny).
- ``nuscenes``: 256 x 704, stride 8 (32 x 88), dbound [1, 60, 0.5] (D = 118), C = 80 on 180 x 180
  at 0.6 m, pooled at 0.3 m then downsampled 2x; 256-channel features (BEVFusion).
Every backbone is timed at both sizes (tiny: 64 neck channels, the others 256). Train mode:
``forward`` builds the graph, ``backward`` is ``loss.backward()`` of a mean-square loss;
``forward_eval`` is ``no_grad`` in eval mode. DepthLSS gets the first real nuScenes sweep of
``../shared/data/nuscenes-mini2`` (34.7k points) when present, else 34.7k uniform points.
Minimum of ``--repeats`` after one warm-up (a shared machine's load only adds time). Writes
``benchmarks/results/camera_latency.json``. The 2-core development machine is shared: noisy.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from contrastalign.data.collate import Batch
from contrastalign.data.synthetic.rig import load_rig
from contrastalign.models.camera.depth_lss import DepthLSSTransform
from contrastalign.models.camera.encoder import ImageEncoder
from contrastalign.models.camera.lss import LSSTransform

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "camera_latency.json"
NUSC = ROOT.parent / "shared" / "data" / "nuscenes-mini2" / "samples" / "LIDAR_TOP"

PRESETS = {
    "demo": dict(
        image=(128, 352), dbound=(1.0, 52.0, 1.0), C=32, bound=51.2, cell=0.8, downsample=1, feat_ch=64
    ),
    "nuscenes": dict(
        image=(256, 704), dbound=(1.0, 60.0, 0.5), C=80, bound=54.0, cell=0.6, downsample=2, feat_ch=256
    ),
}
BACKBONES = ["tiny", "resnet18", "resnet50", "swin_t"]
VIEW_TRANSFORMS = [("lss", "fast"), ("lss", "fused"), ("depth_lss", "fast"), ("depth_lss", "fused")]


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def lidar_points() -> tuple[np.ndarray, str]:
    files = sorted(NUSC.glob("*.pcd.bin")) if NUSC.is_dir() else []
    if files:
        return np.fromfile(files[0], dtype=np.float32).reshape(-1, 5), files[0].name
    rng = np.random.default_rng(0)
    pts = np.zeros((34688, 5), dtype=np.float32)
    pts[:, :2] = rng.uniform(-50, 50, (34688, 2))
    pts[:, 2] = rng.uniform(-2, 2, 34688)
    return pts, "uniform"


def make_batch(p: dict, points: np.ndarray, device: torch.device) -> Batch:
    rig = load_rig()
    H, W = p["image"]
    f = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32), device=device)  # noqa: E731
    n = len(points)
    return Batch(
        points=f(points[None]),
        points_mask=torch.ones(1, n, dtype=torch.bool, device=device),
        images=torch.rand(1, 6, 3, H, W, device=device),
        intrinsics=f(rig.intrinsics(H, W)[None]),
        cam2lidar=f(rig.cam2lidar[None]),
        post_rot=f(np.tile(np.eye(3), (1, 6, 1, 1))),
        post_trans=torch.zeros(1, 6, 3, device=device),
        lidar_aug=f(np.eye(4)[None]),
        image_valid=torch.ones(1, 6, dtype=torch.bool, device=device),
        gt_boxes=[],
        gt_labels=[],
    )


def time_module(run, module: torch.nn.Module, device: torch.device, repeats: int) -> dict:
    """Minimum seconds of a train-mode forward, its backward, and an eval-mode no-grad forward."""
    fwd, bwd, ev = [], [], []
    for i in range(repeats + 1):
        module.train()
        module.zero_grad(set_to_none=True)
        sync(device)
        t0 = time.perf_counter()
        out = run()
        sync(device)
        t1 = time.perf_counter()
        out.float().square().mean().backward()
        sync(device)
        t2 = time.perf_counter()
        del out
        module.eval()
        with torch.no_grad():
            t3 = time.perf_counter()
            run()
            sync(device)
            t4 = time.perf_counter()
        if i:  # the first round is the warm-up
            fwd.append(t1 - t0)
            bwd.append(t2 - t1)
            ev.append(t4 - t3)
    return {
        "forward": min(fwd),
        "backward": min(bwd),
        "forward_backward": min(fwd) + min(bwd),
        "forward_eval": min(ev),
    }


def run_preset(name: str, p: dict, device: torch.device, repeats: int, points: np.ndarray) -> dict:
    batch = make_batch(p, points, device)
    images = batch.images.flatten(0, 1)
    res: dict = {"backbones": {}, "view_transforms": {}}
    for arch in BACKBONES:
        torch.manual_seed(0)
        enc = ImageEncoder(arch, out_channels=64 if arch == "tiny" else 256, stride=8).to(device)
        r = time_module(lambda enc=enc: enc(images), enc, device, repeats)
        r["params_M"] = sum(q.numel() for q in enc.parameters()) / 1e6
        res["backbones"][arch] = r
        print(f"  {arch:9s} " + "  ".join(f"{k} {v:.3f}" for k, v in r.items()), flush=True)
    H, W = p["image"]
    feats = torch.randn(1, 6, p["feat_ch"], H // 8, W // 8, device=device)
    for kind, pool in VIEW_TRANSFORMS:
        cls = LSSTransform if kind == "lss" else DepthLSSTransform
        torch.manual_seed(0)
        vt = cls(
            in_channels=p["feat_ch"],
            out_channels=p["C"],
            image_size=p["image"],
            feature_stride=8,
            xbound=(-p["bound"], p["bound"], p["cell"]),
            ybound=(-p["bound"], p["bound"], p["cell"]),
            dbound=p["dbound"],
            downsample=p["downsample"],
            bev_pool=pool,
        ).to(device)
        r = time_module(lambda vt=vt: vt(feats, batch).bev, vt, device, repeats)
        r["params_M"] = sum(q.numel() for q in vt.parameters()) / 1e6
        res["view_transforms"][f"{kind}[{pool}]"] = r
        print(f"  {kind}[{pool}] " + "  ".join(f"{k} {v:.3f}" for k, v in r.items()), flush=True)
    res["sizes"] = {
        "image": list(p["image"]),
        "features": [H // 8, W // 8],
        "D": vt.D,
        "bev": [vt.grid.H, vt.grid.W],
    }
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", default="demo,nuscenes")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", default="1,all", help="comma list of thread counts; 'all' = every core")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    device = torch.device(args.device)
    n_all = torch.get_num_threads()
    threads = (
        [n_all]
        if device.type == "cuda"
        else sorted({n_all if t == "all" else int(t) for t in args.threads.split(",")})
    )
    points, source = lidar_points()
    out = {
        "what": "camera branch latency (s), batch 1 = 6 images, minimum over repeats after a warm-up",
        "device": str(device) if device.type != "cuda" else torch.cuda.get_device_name(device),
        "torch": torch.__version__,
        "machine": platform.platform(),
        "points": {"source": source, "count": int(len(points))},
        "note": "shared 2-core CPU: timings are noisy" if device.type == "cpu" else "",
        "runs": {},
    }
    for t in threads:
        torch.set_num_threads(t)
        for name in args.presets.split(","):
            print(f"[{t} thread(s)] {name}", flush=True)
            out["runs"][f"{name}/threads={t}"] = run_preset(name, PRESETS[name], device, args.repeats, points)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

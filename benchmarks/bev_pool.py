"""BEV pooling: the implementations against each other and against the memory-traffic floor.

    .venv/bin/python benchmarks/bev_pool.py                    # both presets, 1 thread and all threads
    .venv/bin/python benchmarks/bev_pool.py --presets demo --repeats 5
    .venv/bin/python benchmarks/bev_pool.py --device cuda      # on a GPU

Presets (batch 1, 6 cameras, the nuScenes scene-0061 rig of the synthetic world, no augmentation):
- ``demo``: 128 x 352 images, 16 x 44 features, dbound [1, 52, 1] (D = 51), C = 32, a 128 x 128
  BEV at 0.8 m (+-51.2 m) -> P = 6 x 51 x 16 x 44 = 215k frustum points.
- ``nuscenes``: 256 x 704, 32 x 88, dbound [1, 60, 0.5] (D = 118), C = 80, pooled at 0.3 m on
  360 x 360 (BEVFusion pools there and downsamples 2x to 180 x 180) -> P = 2.0M.

Timed (minimum of ``--repeats`` after a warm-up: other users of a shared machine only add time), each with the ratio to ``naive`` of the same run:
- ``pool``: (P, C) features given -> BEV, for ``naive``, ``sort_interval``, ``fast`` without the
  cache (builds the index each call) and ``fast`` cached (``PoolIndex.pool``); forward, and
  forward + backward.
- ``splat``: depth (P,) and context (pixels, C) given -> BEV: the outer-product volume then the
  cached ``fast`` pool, against the cached ``fused`` sparse splat (no volume).
- ``geometry``: frustum geometry + voxel coords + plan build, the work a cache hit skips.

The floor is the bytes a pass must move divided by the copy bandwidth of a large
``tensor.copy_`` measured in the same run (2 x bytes per copy: read + write):
- pooling a materialised volume: read the features (P C 4 B) and one int64 index per point, write
  the BEV once;
- the fused splat: read the depths (P 4 B), one int64 column index per kept point, the context and
  write the BEV once.
Writes ``benchmarks/results/bev_pool.json``. The 2-core development machine is shared: timings
are noisy.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch

from contrastalign.data.synthetic.rig import load_rig
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.camera.bev_pool import (
    PoolIndex,
    SplatPlan,
    bev_pool_fast,
    bev_pool_naive,
    bev_pool_sort_interval,
    metric_to_coords,
)
from contrastalign.models.camera.lss import frustum_to_lidar, make_frustum

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "bev_pool.json"

PRESETS = {
    "demo": dict(image=(128, 352), feature=(16, 44), dbound=(1.0, 52.0, 1.0), C=32, bound=51.2, cell=0.8),
    "nuscenes": dict(image=(256, 704), feature=(32, 88), dbound=(1.0, 60.0, 0.5), C=80, bound=54.0, cell=0.3),
}


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def timeit(fn, device: torch.device, repeats: int) -> float:
    fn()
    sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t0)
    # The minimum: on a shared machine the other users' load only ever adds time.
    return min(times)


def copy_bandwidth(device: torch.device, repeats: int, mib: int = 512) -> float:
    """Bytes/s of a large tensor copy (counting the read and the write)."""
    src = torch.empty(mib * 2**20 // 4, device=device).uniform_()
    dst = torch.empty_like(src)
    t = timeit(lambda: dst.copy_(src), device, repeats)
    return 2 * src.numel() * 4 / t


def geometry(p: dict, device: torch.device) -> torch.Tensor:
    rig = load_rig()
    H, W = p["image"]
    K = torch.tensor(rig.intrinsics(H, W), dtype=torch.float32, device=device)[None]
    c2l = torch.tensor(rig.cam2lidar, dtype=torch.float32, device=device)[None]
    fr = make_frustum(p["image"], p["feature"], p["dbound"], device=device)
    eye3 = torch.eye(3, device=device).repeat(1, 6, 1, 1)
    return frustum_to_lidar(
        fr, K, c2l, eye3, torch.zeros(1, 6, 3, device=device), torch.eye(4, device=device)[None]
    )


def run_preset(name: str, p: dict, device: torch.device, repeats: int) -> dict:
    grid = BEVGrid(
        (-p["bound"], p["bound"], p["cell"]), (-p["bound"], p["bound"], p["cell"]), (-10.0, 10.0, 20.0)
    )
    B, Z, H, W = 1, grid.Z, grid.H, grid.W
    h, w = p["feature"]
    C = p["C"]
    D = make_frustum(p["image"], p["feature"], p["dbound"]).shape[0]
    n_pix = 6 * h * w
    gen = torch.Generator(device=device).manual_seed(0)
    depth = torch.rand(6, D, h, w, device=device, generator=gen).softmax(1)
    context = torch.randn(n_pix, C, device=device, generator=gen)
    feats = (depth.reshape(6, D, h, w, 1) * context.view(6, 1, h, w, C)).reshape(-1, C)
    pixel = torch.arange(n_pix, device=device).view(6, 1, h * w).expand(6, D, h * w).reshape(-1)
    P = feats.shape[0]

    def build_coords():
        return metric_to_coords(geometry(p, device).reshape(1, -1, 3), grid)

    coords = build_coords()
    index = PoolIndex.from_coords(coords, B, Z, H, W)
    plan = SplatPlan.from_coords(coords, pixel, n_pix, B, Z, H, W)
    rep_big = max(1, repeats // 2) if name == "nuscenes" else repeats

    pool = {
        "naive": lambda f: bev_pool_naive(f, coords, B, Z, H, W),
        "sort_interval": lambda f: bev_pool_sort_interval(f, coords, B, Z, H, W),
        "fast_uncached": lambda f: bev_pool_fast(f, coords, B, Z, H, W),
        "fast_cached": index.pool,
    }
    res: dict = {"P": P, "C": C, "D": D, "bev": [H, W], "kept_fraction": index.num_kept / P}
    with torch.no_grad():
        # float64 reference through the fused plan (tested against a loop), without a float64 volume.
        ref = plan.splat(depth.reshape(-1).double(), context.double())
        res["max_abs_error_vs_float64"] = {
            k: float((fn(feats).double() - ref).abs().max()) for k, fn in pool.items()
        } | {"fused": float((plan.splat(depth.reshape(-1), context).double() - ref).abs().max())}
        res["bev_max_abs"] = float(ref.abs().max())
        res["pool_forward_s"] = {
            k: timeit(lambda fn=fn: fn(feats), device, repeats) for k, fn in pool.items()
        }
        res["splat_forward_s"] = {
            "volume+fast_cached": timeit(
                lambda: index.pool(
                    (depth.reshape(6, D, h, w, 1) * context.view(6, 1, h, w, C)).reshape(-1, C)
                ),
                device,
                repeats,
            ),
            "fused": timeit(lambda: plan.splat(depth.reshape(-1), context), device, repeats),
        }
        res["geometry_s"] = {
            "frustum_geometry+coords": timeit(build_coords, device, repeats),
            "PoolIndex.from_coords": timeit(
                lambda: PoolIndex.from_coords(coords, B, Z, H, W), device, repeats
            ),
            "SplatPlan.from_coords": timeit(
                lambda: SplatPlan.from_coords(coords, pixel, n_pix, B, Z, H, W), device, repeats
            ),
        }

    g_out = torch.randn(B, Z * C, H, W, device=device, generator=gen)
    fb = {}
    for k, fn in pool.items():
        f = feats.detach().requires_grad_()
        fb[k] = timeit(lambda fn=fn, f=f: torch.autograd.grad(fn(f), f, g_out), device, rep_big)
    res["pool_fwd_bwd_s"] = fb
    d_ = depth.detach().requires_grad_()
    c_ = context.detach().requires_grad_()

    def volume_fb():
        vol = d_.reshape(6, D, h, w, 1) * c_.view(6, 1, h, w, C)
        return torch.autograd.grad(index.pool(vol.reshape(-1, C)), (d_, c_), g_out)

    res["splat_fwd_bwd_s"] = {
        "volume+fast_cached": timeit(volume_fb, device, rep_big),
        "fused": timeit(
            lambda: torch.autograd.grad(plan.splat(d_.reshape(-1), c_), (d_, c_), g_out), device, rep_big
        ),
    }

    for key in ("pool_forward_s", "pool_fwd_bwd_s"):
        res[key.replace("_s", "_vs_naive")] = {k: v / res[key]["naive"] for k, v in res[key].items()}

    bw = copy_bandwidth(device, repeats)
    cells = B * Z * H * W
    bytes_pool = P * C * 4 + P * 8 + cells * C * 4
    bytes_fused = P * 4 + plan.col.numel() * 8 + n_pix * C * 4 + cells * C * 4
    res["copy_bandwidth_GBps"] = bw / 1e9
    res["floor"] = {
        "pool_bytes": bytes_pool,
        "pool_floor_s": bytes_pool / bw,
        "fast_cached_vs_pool_floor": res["pool_forward_s"]["fast_cached"] / (bytes_pool / bw),
        "fused_bytes": bytes_fused,
        "fused_floor_s": bytes_fused / bw,
        "fused_vs_fused_floor": res["splat_forward_s"]["fused"] / (bytes_fused / bw),
        "fused_vs_pool_floor": res["splat_forward_s"]["fused"] / (bytes_pool / bw),
    }
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", default="demo,nuscenes")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", default="1,all", help="comma list of thread counts; 'all' = every core")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    device = torch.device(args.device)
    n_all = torch.get_num_threads()
    threads = sorted({n_all if t == "all" else int(t) for t in args.threads.split(",")})
    if device.type == "cuda":
        threads = [n_all]
    out = {
        "what": "BEV pooling: minimum seconds over repeats, ratio to naive in the same run, and the memory-traffic floor",
        "device": str(device) if device.type != "cuda" else torch.cuda.get_device_name(device),
        "torch": torch.__version__,
        "machine": platform.platform(),
        "note": "shared 2-core CPU: timings are noisy" if device.type == "cpu" else "",
        "runs": {},
    }
    for t in threads:
        torch.set_num_threads(t)
        for name in args.presets.split(","):
            print(f"[{t} thread(s)] {name} ...", flush=True)
            r = run_preset(name, PRESETS[name], device, args.repeats)
            out["runs"][f"{name}/threads={t}"] = r
            pf, fl = r["pool_forward_s"], r["floor"]
            print(
                "  pool fwd (s): "
                + ", ".join(
                    f"{k} {v:.4f} ({r['pool_forward_vs_naive'][k]:.2f}x naive)" for k, v in pf.items()
                )
            )
            print(
                "  pool fwd+bwd (s): "
                + ", ".join(
                    f"{k} {v:.4f} ({r['pool_fwd_bwd_vs_naive'][k]:.2f}x)"
                    for k, v in r["pool_fwd_bwd_s"].items()
                )
            )
            print(f"  splat fwd (s): {r['splat_forward_s']}  fwd+bwd: {r['splat_fwd_bwd_s']}")
            print(f"  geometry (s): {r['geometry_s']}")
            print(
                f"  copy {r['copy_bandwidth_GBps']:.1f} GB/s; pool floor {fl['pool_floor_s']:.4f} s, "
                f"fast cached = {fl['fast_cached_vs_pool_floor']:.2f}x floor; "
                f"fused = {fl['fused_vs_pool_floor']:.2f}x the pool floor, {fl['fused_vs_fused_floor']:.2f}x its own"
            )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

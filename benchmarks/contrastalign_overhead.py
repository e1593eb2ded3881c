"""ContrastAlign's cost over ``concat``: end to end, split by stage, and its scaling with proposals.

    .venv/bin/python benchmarks/contrastalign_overhead.py                  # demo + nuscenes, 1 thread
    .venv/bin/python benchmarks/contrastalign_overhead.py --quick          # demo, 1 repeat, N <= 200
    .venv/bin/python benchmarks/contrastalign_overhead.py --presets demo --repeats 5
    .venv/bin/python benchmarks/contrastalign_overhead.py --device cuda

Everything runs at ``--threads`` (default 1: the shared 2-core machine), batch 1, median of
``--repeats`` after one warm-up, on the first synthetic val sample at the preset's image size.

1. ``end_to_end``: the detector's eval forward (``no_grad``) with each fusion, timed
   round-robin on one detector whose fusion module is swapped (the backbone, view transform,
   LiDAR branch and head are the same objects), ratio to ``concat``. ``contrastalign[dense]``
   is ContrastAlign with ``instance_conv="dense"`` (the fuser on the concatenated dense
   instance map, as before the sparse instance convolution). ``--train-presets`` (default demo)
   also times the training step (forward + backward of the summed losses).
2. ``stages``: the ContrastAlign fusion run stage by stage (the same calls, in the same order, as
   ``ContrastAlignFusion.forward``; checked: the stage-wise BEV equals the module's), in eval and
   in train mode: proposal heads, proposal decoding (peaks), [train: the heads' losses, GT RoIs],
   RoI sampling, the RoI MLPs, [train: IoU (Eq. 7 positives and the duplicate exclusion), KNN
   negatives (Eq. 9), InfoNCE], retrieval, the fuser with the instance channels (splat + conv),
   the visualisation record, [train: backward]. ``concat_fuser`` is ``concat``'s whole fusion on
   the same BEVs: ``fuser - concat_fuser`` is what the instance channels add to the fuser.
3. ``levers``: the two changes made for speed, each against what it replaced, with the largest
   difference of their outputs: the instance channels convolved on their footprints against the
   dense splat + convolution, and ``avg_pool_bev`` against ``F.avg_pool2d`` (the proposal heads'
   stride-2 input), forward and forward + backward.
4. ``scaling``: N LiDAR x N camera proposals, N in ``--scaling-n`` (50 to 500), in the layout
   ``benchmarks/iou.py`` calls ``scene``, at the nuScenes fusion sizes (random BEVs): each
   N-dependent stage's time, its log-log slope over N, and the number of operators it
   dispatches (``torch.profiler``). A count that does not grow with N means no Python loop runs
   over instances; the N x M work is the IoU's bounding-box pre-check and the KNN distance
   matrices, all single tensor operations.

Writes ``benchmarks/results/contrastalign_overhead.json`` (``--out``). The shared 2-core
development machine makes timings noisy: each run records the load average around it and
``cpu_over_wall``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from hydra.utils import instantiate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, Timer, finish_context, loglog_slope, machine, ms, run_context, write_json  # noqa: E402
from iou import scene_boxes  # noqa: E402

from contrastalign.config.compose import compose_config  # noqa: E402
from contrastalign.data.collate import Batch, collate  # noqa: E402
from contrastalign.data.dataset import build_dataset  # noqa: E402
from contrastalign.geometry.iou import rotated_iou_bev  # noqa: E402
from contrastalign.models.detector import FusionDetector, build_detector  # noqa: E402
from contrastalign.models.fusion.contrastalign import (  # noqa: E402
    ContrastAlignFusion,
    _graph_anchor,
    info_nce,
    knn_negatives,
    positive_pairs,
    retrieve,
)
from contrastalign.models.fusion.instances import (  # noqa: E402
    avg_pool_bev,
    conv_splat_instances,
    sample_roi_features,
    splat_instances,
)

OUT = RESULTS / "contrastalign_overhead.json"
PRESETS = ("demo", "nuscenes")
HEAD = "transfusion"
VARIANTS = ("concat", "contrastalign", "contrastalign[dense]", "instances_only", "contrastalign_local")
SCALING_N = (50, 100, 200, 500)


def preset_config(preset: str, fusion: str):
    return compose_config([f"preset={preset}", f"fusion={fusion}", f"head={HEAD}"])


def build(preset: str, device: torch.device):
    """One detector, the fusion variants on its channel counts, and a val batch of 1."""
    cfg = preset_config(preset, "contrastalign")
    batch = collate([build_dataset(cfg, "val", train=False)[0]]).to(device)
    torch.manual_seed(0)
    model = build_detector(cfg).to(device)
    chans = dict(
        camera_channels=model.view_transform.out_channels, lidar_channels=model.lidar_encoder.out_channels
    )
    fusions = {"contrastalign": model.fusion}
    for name in ("concat", "instances_only", "contrastalign_local"):
        torch.manual_seed(0)
        fusions[name] = instantiate(preset_config(preset, name).fusion, **chans).to(device)
    return cfg, model, fusions, batch


def bevs(model: FusionDetector, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    model.eval()
    with torch.no_grad():
        B, N = batch.images.shape[:2]
        feats = model.image_encoder(batch.images.flatten(0, 1))
        feats = feats.view(B, N, *feats.shape[1:])
        return model.view_transform(feats, batch).bev, model.lidar_encoder(batch)


# ----------------------------------------------------------------------------- 1. end to end
def end_to_end(model, fusions, batch, timer: Timer, train: bool) -> dict:
    """Eval forward (or training step) per fusion variant, round-robin, ratio to concat."""
    variants = {
        "concat": (fusions["concat"], None),
        "contrastalign": (fusions["contrastalign"], "sparse"),
        "contrastalign[dense]": (fusions["contrastalign"], "dense"),
        "instances_only": (fusions["instances_only"], "sparse"),
        "contrastalign_local": (fusions["contrastalign_local"], "sparse"),
    }

    def run(mark):
        for name, (fusion, conv) in variants.items():
            if conv is not None:
                fusion.instance_conv = conv
            model.fusion = fusion
            model.train(train)
            if train:
                model.zero_grad(set_to_none=True)
                sum(model(batch).values()).backward()
            else:
                with torch.no_grad():
                    model(batch)
            mark(name)

    t = timer.stages(run)
    fusions["contrastalign"].instance_conv = "sparse"
    model.fusion = fusions["contrastalign"]
    out = {}
    for name in variants:
        out[name] = {
            "wall": t[name],
            "cpu": t[f"{name}_cpu"],
            "ratio_to_concat": t[name] / t["concat"],
            "ratio_to_concat_cpu": t[f"{name}_cpu"] / t["concat_cpu"],
        }
    return out


# ----------------------------------------------------------------------------- 2. stages
def contrastive_split(f: ContrastAlignFusion, rois_l, rois_c, z_l_all, z_c_all, mark) -> torch.Tensor:
    """``ContrastAlignFusion.contrastive_loss`` with a mark after each of its three parts."""
    zl, zp, zn, nv = [], [], [], []
    for b in range(len(z_l_all)):
        li = rois_l.valid[b].nonzero().squeeze(1)
        ci = rois_c.valid[b].nonzero().squeeze(1)
        bl, bc = rois_l.boxes[b, li], rois_c.boxes[b, ci]
        pi, pj, _ = positive_pairs(bl, bc, f.tau)
        exclude = None
        if len(pi) and len(ci):
            exclude = rotated_iou_bev(bc[pj].detach().float(), bc.detach().float()) > f.tau
        mark("iou")
        neg = knn_negatives(bc[:, :2], pj, f.k, exclude)
        mark("knn")
        z_c = z_c_all[b, ci]
        zl.append(z_l_all[b, li[pi]])
        zp.append(z_c[pj])
        zn.append(z_c[neg.clamp(min=0)] if len(ci) else z_c.new_zeros(len(pi), f.k, z_c.shape[-1]))
        nv.append(neg >= 0)
    loss = info_nce(torch.cat(zl), torch.cat(zp), torch.cat(zn), torch.cat(nv), f.temperature, f.loss_form)
    mark("infonce")
    return loss


def fusion_by_stage(f: ContrastAlignFusion, cam, lid, batch, train: bool, mark) -> tuple[torch.Tensor, dict]:
    """``ContrastAlignFusion.forward``, one stage at a time (keep in step with it; ``stages``
    checks the result against the module's own forward)."""
    losses = {}
    c = cam.detach().requires_grad_(train)
    l_ = lid.detach().requires_grad_(train)
    preds_l = f.lidar_instance(l_)
    preds_c = f.camera_instance(c)
    mark("proposal_heads")
    props_l = f.lidar_instance.proposals(preds_l)
    props_c = f.camera_instance.proposals(preds_c)
    mark("proposal_decoding")
    rois_l, rois_c = props_l, props_c
    if train:
        losses.update(f._proposal_losses(preds_l, preds_c, batch))
        mark("proposal_losses")
        if f.gt_rois:
            rois_l, rois_c = f.training_rois(props_l, props_c, batch)
        mark("gt_rois")
    f_l = sample_roi_features(l_, rois_l.boxes, f.grid)
    f_c = sample_roi_features(c, rois_c.boxes, f.grid)
    mark("roi_sampling")
    z_l_all, z_c_all = f.embed_lidar(f_l), f.embed_camera(f_c)
    z_l, z_c = z_l_all[:, : props_l.num], z_c_all[:, : props_c.num]
    v_c = f.value_camera(f_c[:, : props_c.num])
    mark("roi_mlps")
    if train:
        losses["loss_align"] = f.loss_weight * contrastive_split(f, rois_l, rois_c, z_l_all, z_c_all, mark)
    gathered, weight, matches = f.retrieval(props_l, props_c, z_l, z_c, v_c)
    gathered = gathered + _graph_anchor(v_c, z_l, z_c)
    mark("retrieval")
    values = torch.cat([gathered * weight[..., None], weight[..., None]], -1)
    fused = f._fuse([c, l_], [(values, props_l.boxes, (weight > 0).to(weight.dtype))])
    mark("fuser")
    f._viz(props_l, props_c, matches, None)
    mark("viz")
    if train:
        (fused.square().mean() + sum(losses.values())).backward()
        mark("backward")
    return fused, losses


def stages(fusions, cam, lid, batch, timer: Timer, train: bool) -> dict:
    f: ContrastAlignFusion = fusions["contrastalign"]
    concat = fusions["concat"]
    f.train(train)
    concat.train(train)
    # The stage-wise run must be the module's forward: same BEV (same RNG for the GT jitter).
    with torch.set_grad_enabled(train):
        torch.manual_seed(0)
        want = f(cam, lid, batch).bev
        torch.manual_seed(0)
        got, _ = fusion_by_stage(f, cam, lid, batch, False, lambda _: None)
    err = float((want - got).detach().abs().max())
    if err > 1e-4 * float(want.detach().abs().max()):
        raise SystemExit(f"fusion_by_stage drifted from ContrastAlignFusion.forward (max diff {err:.3g})")

    def run(mark):
        f.zero_grad(set_to_none=True)
        with torch.set_grad_enabled(train):
            fusion_by_stage(f, cam, lid, batch, train, mark)
            mark("_gap")
            c = cam.detach().requires_grad_(train)
            l_ = lid.detach().requires_grad_(train)
            out = concat(c, l_, batch).bev
            mark("concat_fuser")
            if train:
                out.square().mean().backward()
                mark("concat_backward")
            mark("_gap")
            f(cam, lid, batch)
            mark("module_forward")

    t = timer.stages(run)
    t = {k: v for k, v in t.items() if not k.startswith("_gap")}
    names = [
        k
        for k in t
        if not k.endswith("_cpu") and k not in ("concat_fuser", "concat_backward", "module_forward")
    ]
    t["sum_of_stages"] = sum(t[k] for k in names if k != "backward")
    t["fuser_minus_concat"] = t["fuser"] - t["concat_fuser"]
    t["check_max_abs_diff"] = err
    return t


# ----------------------------------------------------------------------------- 3. levers
def levers(f: ContrastAlignFusion, cam, lid, timer: Timer) -> dict:
    """Sparse instance convolution vs dense splat + conv; avg_pool_bev vs F.avg_pool2d."""
    out = {}
    torch.manual_seed(0)
    B, _, H, W = lid.shape
    n = f.lidar_instance.num_proposals
    boxes = torch.zeros(B, n, 9, device=lid.device)
    boxes[..., 0] = torch.empty(B, n, device=lid.device).uniform_(f.grid.xbound[0], f.grid.xbound[1])
    boxes[..., 1] = torch.empty(B, n, device=lid.device).uniform_(f.grid.ybound[0], f.grid.ybound[1])
    boxes[..., 3:5] = torch.empty(B, n, 2, device=lid.device).uniform_(0.5, 5.0)
    boxes[..., 6] = torch.empty(B, n, device=lid.device).uniform_(-math.pi, math.pi)
    values = torch.randn(B, n, f.instance_channels + 1, device=lid.device)
    weights = torch.rand(B, n, device=lid.device)
    conv = f.fuser[0]
    c0 = cam.shape[1] + lid.shape[1]
    k = conv.weight[:, c0 : c0 + values.shape[-1]].detach()

    def dense(v, kk):
        return F.conv2d(
            splat_instances(v, boxes, weights, f.grid, f.splat_sigma_scale, f.splat_radius_cells),
            kk,
            padding=1,
        )

    def sparse(v, kk):
        return conv_splat_instances(v, boxes, weights, f.grid, kk, f.splat_sigma_scale, f.splat_radius_cells)

    with torch.no_grad():
        diff = float((dense(values, k) - sparse(values, k)).abs().max())
        scale = float(dense(values, k).abs().max())
    row = {"instances": n, "channels_in": int(values.shape[-1]), "channels_out": int(k.shape[0])}
    for name, fn in (("dense", dense), ("sparse", sparse)):
        with torch.no_grad():
            row[f"{name}_forward"] = timer.once(lambda fn=fn: fn(values, k))["wall"]
        v, kk = values.clone().requires_grad_(), k.clone().requires_grad_()
        g = torch.randn(B, k.shape[0], H, W, device=lid.device)
        row[f"{name}_fwd_bwd"] = timer.once(
            lambda fn=fn, v=v, kk=kk: torch.autograd.grad(fn(v, kk), (v, kk), g)
        )["wall"]
    row["speedup_forward"] = row["dense_forward"] / row["sparse_forward"]
    row["speedup_fwd_bwd"] = row["dense_fwd_bwd"] / row["sparse_fwd_bwd"]
    row["max_abs_diff"], row["output_max_abs"] = diff, scale
    out["instance_conv"] = row

    pool = {}
    for name, x0 in (("lidar_bev", lid), ("camera_bev", cam)):
        s = max(f.lidar_instance.stride, 2)
        r = {"shape": list(x0.shape), "stride": s}
        x = x0.detach().clone().requires_grad_()
        g = torch.randn_like(F.avg_pool2d(x0, s))
        for impl, fn in (
            ("avg_pool2d", lambda t: F.avg_pool2d(t, s)),
            ("avg_pool_bev", lambda t: avg_pool_bev(t, s)),
        ):
            with torch.no_grad():
                r[f"{impl}_forward"] = timer.once(lambda fn=fn: fn(x0))["wall"]
            r[f"{impl}_fwd_bwd"] = timer.once(lambda fn=fn: torch.autograd.grad(fn(x), x, g))["wall"]
        with torch.no_grad():
            r["max_abs_diff"] = float((F.avg_pool2d(x0, s) - avg_pool_bev(x0, s)).abs().max())
        r["speedup_forward"] = r["avg_pool2d_forward"] / r["avg_pool_bev_forward"]
        r["speedup_fwd_bwd"] = r["avg_pool2d_fwd_bwd"] / r["avg_pool_bev_fwd_bwd"]
        pool[name] = r
    out["avg_pool"] = pool
    return out


# ----------------------------------------------------------------------------- 4. scaling
def op_count(fn) -> int:
    """Operators ``fn()`` dispatches (top-level aten calls seen by the profiler)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    return sum(1 for e in prof.events() if e.name.startswith("aten::") and e.cpu_parent is None)


def scaling(device: torch.device, sizes, repeats: int) -> dict:
    """N-dependent stages at the nuScenes fusion sizes, N LiDAR x N camera proposals."""
    cfg = preset_config("nuscenes", "contrastalign")
    # The channel counts the detector would pass (the LiDAR encoder is cheap to build).
    lid_ch, cam_ch = int(instantiate(cfg.lidar).out_channels), int(cfg.view_transform.out_channels)
    torch.manual_seed(0)
    f: ContrastAlignFusion = instantiate(cfg.fusion, camera_channels=cam_ch, lidar_channels=lid_ch).to(device)
    f.eval()
    H, W = f.grid.H, f.grid.W
    lid = torch.randn(1, lid_ch, H, W, device=device)
    cam = torch.randn(1, cam_ch, H, W, device=device)
    conv = f.fuser[0]
    k_inst = conv.weight[:, cam_ch + lid_ch :].detach()
    rng = np.random.default_rng(0)
    timer = Timer(device, repeats, 1)
    rows = []
    for n in sizes:
        bl, bc = scene_boxes(n, rng)
        pad = lambda b: F.pad(b, (0, 2)).to(device)  # noqa: E731  (x, y, z, l, w, h, yaw) -> + (vx, vy)
        bl, bc = pad(bl), pad(bc)
        with torch.no_grad():
            f_l = sample_roi_features(lid, bl[None], f.grid)
            f_c = sample_roi_features(cam, bc[None], f.grid)
            z_l, z_c = f.embed_lidar(f_l)[0], f.embed_camera(f_c)[0]
            pi, pj, _ = positive_pairs(bl, bc, f.tau)
            exclude = rotated_iou_bev(bc[pj], bc) > f.tau
            neg = knn_negatives(bc[:, :2], pj, f.k, exclude)
            values = torch.randn(1, n, f.instance_channels + 1, device=device)
            weights = torch.ones(1, n, device=device)
        parts = {
            "roi_sampling": lambda: (
                sample_roi_features(lid, bl[None], f.grid),
                sample_roi_features(cam, bc[None], f.grid),
            ),
            "roi_mlps": lambda: (f.embed_lidar(f_l), f.embed_camera(f_c), f.value_camera(f_c)),
            "iou_positive_pairs": lambda: positive_pairs(bl, bc, f.tau),
            "iou_exclusion": lambda: rotated_iou_bev(bc[pj], bc) > f.tau,
            "knn_negatives": lambda: knn_negatives(bc[:, :2], pj, f.k, exclude),
            "infonce": lambda: info_nce(
                z_l[pi], z_c[pj], z_c[neg.clamp(min=0)], neg >= 0, f.temperature, f.loss_form
            ),
            "retrieval": lambda: retrieve(z_l, z_c, bl[:, :2], bc[:, :2], f.k, f.match_threshold),
            "instance_conv": lambda: conv_splat_instances(
                values, bl[None], weights, f.grid, k_inst, f.splat_sigma_scale, f.splat_radius_cells
            ),
        }
        row = {"n": n, "positives": int(len(pi))}
        with torch.no_grad():
            for name, fn in parts.items():
                row[name] = timer.once(fn)["wall"]
                row[f"{name}_ops"] = op_count(fn)
        rows.append(row)
        print(
            f"    N = {n:4d}: "
            + "  ".join(f"{k} {row[k] * 1e3:.2f} ms ({row[k + '_ops']} ops)" for k in parts),
            flush=True,
        )
    slopes = {k: loglog_slope([r["n"] for r in rows], [r[k] for r in rows]) for k in rows[0] if k in parts}
    ops_constant = {k: len({r[f"{k}_ops"] for r in rows}) == 1 for k in parts}
    return {"rows": rows, "loglog_slope": slopes, "op_count_constant_in_n": ops_constant}


# ----------------------------------------------------------------------------- main
def print_table(title: str, res: dict) -> None:
    print(f"  {title}")
    for name, r in res.items():
        print(
            f"    {name:22s} {ms(r['wall'])} (cpu {ms(r['cpu'])})  x{r['ratio_to_concat']:.3f} concat",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", default=",".join(PRESETS), help=f"comma list of {PRESETS}")
    ap.add_argument("--train-presets", default="demo", help="presets whose full training step is also timed")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scaling-n", default=",".join(map(str, SCALING_N)))
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--quick", action="store_true", help="demo, 1 repeat, N <= 200: a smoke run")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    if args.quick:
        args.presets, args.train_presets, args.repeats, args.scaling_n = "demo", "demo", 1, "50,200"
    out_path = args.out or (OUT.with_suffix(".quick.json") if args.quick else OUT)
    presets = [p for p in args.presets.split(",") if p]
    if set(presets) - set(PRESETS):
        raise SystemExit(f"--presets: unknown {sorted(set(presets) - set(PRESETS))}; choose from {PRESETS}")
    device = torch.device(args.device)
    if device.type == "cpu":
        torch.set_num_threads(args.threads)
    timer = Timer(device, args.repeats, 1)
    result = {
        "what": "ContrastAlign vs concat: seconds (median of repeats after warm-up), batch 1; ratios within one run",
        **machine(device),
        "note": "shared 2-core CPU: timings are noisy; each run records the load average around it"
        if device.type == "cpu"
        else "",
        "runs": {},
    }
    for preset in presets:
        print(f"[{args.threads} thread(s)] {preset}", flush=True)
        ctx = run_context(args.threads)
        cfg, model, fusions, batch = build(preset, device)
        cam, lid = bevs(model, batch)
        res: dict = {
            "sizes": {
                "bev": list(cam.shape[-2:]),
                "camera_channels": int(cam.shape[1]),
                "lidar_channels": int(lid.shape[1]),
                "num_proposals": int(cfg.fusion.num_proposals),
                "proposal_stride": int(cfg.fusion.proposal_stride),
                "proposal_channels": int(cfg.fusion.proposal_channels),
                "instance_channels": int(cfg.fusion.instance_channels),
                "fusion_out_channels": int(cfg.fusion.out_channels),
            }
        }
        res["end_to_end_eval"] = end_to_end(model, fusions, batch, timer, train=False)
        print_table("end-to-end eval forward", res["end_to_end_eval"])
        if preset in args.train_presets.split(","):
            res["end_to_end_train"] = end_to_end(model, fusions, batch, timer, train=True)
            print_table("end-to-end training step (forward + backward)", res["end_to_end_train"])
        for mode in ("eval", "train"):
            s = stages(fusions, cam, lid, batch, timer, train=(mode == "train"))
            res[f"stages_{mode}"] = s
            print(f"  stages ({mode}):")
            for k, v in s.items():
                if not k.endswith("_cpu") and k != "check_max_abs_diff":
                    print(f"    {k:22s} {ms(v)}", flush=True)
        res["levers"] = levers(fusions["contrastalign"], cam, lid, timer)
        ic = res["levers"]["instance_conv"]
        print(
            f"  instance conv: dense {ms(ic['dense_forward'])} / sparse {ms(ic['sparse_forward'])} "
            f"(x{ic['speedup_forward']:.1f}; fwd+bwd x{ic['speedup_fwd_bwd']:.1f}), max diff {ic['max_abs_diff']:.2g}"
        )
        for name, r in res["levers"]["avg_pool"].items():
            print(
                f"  avg pool {name}: avg_pool2d {ms(r['avg_pool2d_forward'])} / avg_pool_bev "
                f"{ms(r['avg_pool_bev_forward'])} (x{r['speedup_forward']:.1f}; fwd+bwd x{r['speedup_fwd_bwd']:.1f})"
            )
        res["context"] = finish_context(ctx)
        result["runs"][f"{preset}/threads={args.threads}"] = res
        del model, fusions
        write_json(out_path, result)
    print("scaling with the number of proposals (nuScenes sizes):", flush=True)
    ctx = run_context(args.threads)
    sc = scaling(device, [int(n) for n in args.scaling_n.split(",")], max(args.repeats, 3))
    sc["context"] = finish_context(ctx)
    print("    log-log slopes: " + ", ".join(f"{k} {v:.2f}" for k, v in sc["loglog_slope"].items()))
    print(
        "    operator count constant in N: "
        + ", ".join(f"{k} {v}" for k, v in sc["op_count_constant_in_n"].items())
    )
    result["scaling"] = sc
    write_json(out_path, result)
    print(f"wrote {out_path}  (load average now {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()

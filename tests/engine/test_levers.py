"""Speed levers (engine/levers.py): the same function with NHWC convolution stacks, the dense
stacks that compile, and the bf16 choice."""

from __future__ import annotations

import copy

import pytest
import torch

from contrastalign.config.compose import compose_config
from contrastalign.data.collate import collate
from contrastalign.data.dataset import build_dataset
from contrastalign.engine.levers import (
    apply_channels_last,
    apply_compile,
    dense_stacks,
    native_bf16,
    resolve_autocast,
)
from contrastalign.models.detector import build_detector

TINY = [
    "data.num_train=2",
    "image.height=64",
    "image.width=176",
    "grid.xbound=[-51.2,51.2,1.6]",
    "grid.ybound=[-51.2,51.2,1.6]",
    "grid.dbound=[1.0,52.0,2.0]",
]


def _pair(fusion):
    cfg = compose_config([f"fusion={fusion}", *TINY])
    ds = build_dataset(cfg, "train")
    torch.manual_seed(0)
    model = build_detector(cfg)
    return model, copy.deepcopy(model), collate([ds[0], ds[1]])


@pytest.mark.parametrize("fusion", ["concat", "contrastalign", "contrastalign_local"])
def test_channels_last_computes_the_same_function(fusion):
    """The dense outputs (camera, LiDAR and fused BEVs, heatmap) and the gradient of the dense
    heatmap loss (no discrete assignment in it, so float rounding cannot flip a choice) agree
    with the NCHW model; an NHWC model's checkpoint loads into an eager one."""
    eager, nhwc, batch = _pair(fusion)
    names = apply_channels_last(nhwc)
    assert {"image_encoder", "lidar_encoder.backbone", "fusion.fuser", "head.decoder"} <= set(names)
    conv = nhwc.head.decoder.backbone.blocks[0][0].weight
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    outs = []
    for m in (eager, nhwc):
        m.eval()
        with torch.no_grad():
            outs.append(m(batch)[1])
    for key in ("camera", "lidar", "fused", "heatmap"):
        torch.testing.assert_close(outs[1][key].contiguous(), outs[0][key], rtol=1e-3, atol=1e-4, msg=key)
    if fusion == "concat":
        grads = []
        for m in (eager, nhwc):
            m.train()
            m.zero_grad(set_to_none=True)
            m(batch)["loss_heatmap"].backward()
            grads.append({n: p.grad for n, p in m.named_parameters()})
        for n, g in grads[0].items():
            if g is not None and g.norm() > 0:
                # Sums over whole images in another order: relative to the gradient's size, the
                # difference is at rounding level (the same model at 1 and 2 threads differs by
                # up to 4e-3 through the batch norms' backward).
                rel = float((grads[1][n] - g).norm() / g.norm())
                assert rel < 3e-2, (n, rel)
    eager.load_state_dict(nhwc.state_dict())  # its BN statistics moved in training: compare anew
    eager.eval(), nhwc.eval()
    with torch.no_grad():
        want = nhwc(batch)[1]["fused"].contiguous()
        torch.testing.assert_close(eager(batch)[1]["fused"], want, rtol=1e-3, atol=1e-4)


def test_dense_stacks_follow_the_model():
    cfg = compose_config(["fusion=lidar_only", *TINY])
    names = set(dense_stacks(build_detector(cfg)))
    assert "image_encoder" not in names and "lidar_encoder.backbone" in names


@pytest.mark.slow  # inductor compiles each stack: about a minute on 2 cores
def test_compile_keeps_the_state_dict_and_the_function(tmp_path):
    eager, compiled, batch = _pair("concat")
    names = apply_compile(compiled, cache_dir=tmp_path / "inductor")
    assert names and set(compiled.state_dict()) == set(eager.state_dict())
    for m in (eager, compiled):
        m.eval()
    with torch.no_grad():
        a, b = eager(batch)[1]["fused"], compiled(batch)[1]["fused"]
    torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-4)


def test_auto_autocast_is_bf16_only_where_native():
    cpu = torch.device("cpu")
    assert resolve_autocast("auto", cpu) == ("bf16" if native_bf16(cpu) else "none")
    for name in ("none", "bf16", "fp16"):
        assert resolve_autocast(name, cpu) == name


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU; none on this machine")
def test_the_levers_on_a_gpu():
    """channels_last and the auto precision on CUDA: the same fused BEV as the eager fp32 model
    (channels_last), and a finite training step under the precision ``auto`` resolves to."""
    eager, nhwc, batch = _pair("concat")
    dev = torch.device("cuda")
    eager, nhwc, batch = eager.to(dev).eval(), nhwc.to(dev), batch.to(dev)
    apply_channels_last(nhwc)
    nhwc.eval()
    with torch.no_grad():
        a, b = eager(batch)[1]["fused"], nhwc(batch)[1]["fused"].contiguous()
    torch.testing.assert_close(b, a, rtol=1e-2, atol=1e-3)  # cuDNN picks other algorithms per layout
    choice = resolve_autocast("auto", dev)
    assert choice == ("bf16" if torch.cuda.is_bf16_supported() else "none")
    nhwc.train()
    dtype = torch.bfloat16 if choice == "bf16" else None
    with torch.autocast("cuda", dtype=dtype, enabled=dtype is not None):
        loss = sum(nhwc(batch).values())
    loss.backward()
    assert torch.isfinite(loss)
    grads = [p.grad for p in nhwc.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)

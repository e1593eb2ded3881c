"""Published Swin-T weights load into ``backbone=swin_t``: a torchvision ``swin_t`` state dict and
an mmdetection one (BEVFusion's nuImages backbone, inside a detector checkpoint), written here
with those libraries' key names and shapes (read from their sources) and random values. Every
parameter is filled, the leftovers are named, and the patch-merging reorder is checked against
``nn.Unfold``, which mmdetection's merging uses."""

from __future__ import annotations

import warnings

import pytest
import torch
from torch import nn

from contrastalign.models.camera.backbone_weights import PretrainedFormat, detect_format, swin_from_mmdet
from contrastalign.models.camera.backbones import PatchMerging
from contrastalign.models.camera.encoder import ImageEncoder, PretrainedWeightsError

EMBED, DEPTHS, HEADS, WINDOW = 96, (2, 2, 6, 2), (3, 6, 12, 24), 7


def _block_shapes(dim: int, heads: int) -> dict[str, tuple]:
    return {
        "norm1.weight": (dim,),
        "norm1.bias": (dim,),
        "qkv.weight": (3 * dim, dim),
        "qkv.bias": (3 * dim,),
        "proj.weight": (dim, dim),
        "proj.bias": (dim,),
        "relative_position_bias_table": ((2 * WINDOW - 1) ** 2, heads),
        "norm2.weight": (dim,),
        "norm2.bias": (dim,),
        "fc1.weight": (4 * dim, dim),
        "fc1.bias": (4 * dim,),
        "fc2.weight": (dim, 4 * dim),
        "fc2.bias": (dim,),
    }


def torchvision_swin_t() -> dict[str, tuple]:
    """Key -> shape of torchvision's ``swin_t()`` state dict (torchvision/models/swin_transformer.py:
    ``features`` = [patch embed (Conv2d, Permute, LayerNorm), stage, PatchMerging, ...], ``norm``,
    ``head``; blocks with ``norm1``, ``attn`` (ShiftedWindowAttention), ``norm2``, ``mlp`` (MLP:
    Linear, GELU, Dropout, Linear, Dropout))."""
    out = {"features.0.0.weight": (EMBED, 3, 4, 4), "features.0.0.bias": (EMBED,)}
    out.update({"features.0.2.weight": (EMBED,), "features.0.2.bias": (EMBED,)})
    names = {
        "qkv": "attn.qkv",
        "proj": "attn.proj",
        "relative_position_bias_table": "attn.relative_position_bias_table",
    }
    names.update({"fc1": "mlp.0", "fc2": "mlp.3"})
    dim = EMBED
    for i, (d, h) in enumerate(zip(DEPTHS, HEADS)):
        for j in range(d):
            for k, shape in _block_shapes(dim, h).items():
                part, _, leaf = k.rpartition(".")
                name = names.get(k, names.get(part, part)) + (f".{leaf}" if part else "")
                out[f"features.{2 * i + 1}.{j}.{name}"] = shape
            out[f"features.{2 * i + 1}.{j}.attn.relative_position_index"] = (WINDOW**4,)
        if i < 3:
            out[f"features.{2 * i + 2}.reduction.weight"] = (2 * dim, 4 * dim)
            out[f"features.{2 * i + 2}.norm.weight"] = (4 * dim,)
            out[f"features.{2 * i + 2}.norm.bias"] = (4 * dim,)
            dim *= 2
    out.update({"norm.weight": (dim,), "norm.bias": (dim,), "head.weight": (1000, dim), "head.bias": (1000,)})
    return out


def mmdet_swin_t(out_indices=(1, 2, 3)) -> dict[str, tuple]:
    """Key -> shape of mmdetection's ``SwinTransformer`` (mmdet/models/backbones/swin.py: stages of
    SwinBlockSequence with blocks (norm1, attn.w_msa, norm2, ffn.layers) and a PatchMerging
    ``downsample``, ``patch_embed`` (projection, norm), a ``norm{i}`` per out index). BEVFusion's
    camera backbone: out_indices (1, 2, 3)."""
    out = {"patch_embed.projection.weight": (EMBED, 3, 4, 4), "patch_embed.projection.bias": (EMBED,)}
    out.update({"patch_embed.norm.weight": (EMBED,), "patch_embed.norm.bias": (EMBED,)})
    names = {"qkv": "attn.w_msa.qkv", "proj": "attn.w_msa.proj"}
    names.update({"relative_position_bias_table": "attn.w_msa.relative_position_bias_table"})
    names.update({"fc1": "ffn.layers.0.0", "fc2": "ffn.layers.1"})
    dim = EMBED
    for i, (d, h) in enumerate(zip(DEPTHS, HEADS)):
        for j in range(d):
            for k, shape in _block_shapes(dim, h).items():
                part, _, leaf = k.rpartition(".")
                name = names.get(k, names.get(part, part)) + (f".{leaf}" if part else "")
                out[f"stages.{i}.blocks.{j}.{name}"] = shape
            out[f"stages.{i}.blocks.{j}.attn.w_msa.relative_position_index"] = (WINDOW**2, WINDOW**2)
        if i < 3:
            out[f"stages.{i}.downsample.norm.weight"] = (4 * dim,)
            out[f"stages.{i}.downsample.norm.bias"] = (4 * dim,)
            out[f"stages.{i}.downsample.reduction.weight"] = (2 * dim, 4 * dim)
        if i in out_indices:
            out[f"norm{i}.weight"], out[f"norm{i}.bias"] = (dim,), (dim,)
        dim *= 2 if i < 3 else 1
    return out


def _mmdet_index() -> torch.Tensor:
    """mmdetection's WindowMSA relative_position_index: double_step_seq, summed with its
    transpose, flipped."""
    seq = (
        torch.arange(0, (2 * WINDOW - 1) * WINDOW, 2 * WINDOW - 1)[:, None] + torch.arange(WINDOW)[None]
    ).reshape(1, -1)
    return (seq + seq.T).flip(1).contiguous()


def _random(shapes: dict[str, tuple], seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    out = {}
    for k, shape in shapes.items():
        if k.endswith("relative_position_index"):
            out[k] = _mmdet_index() if len(shape) == 2 else _mmdet_index().reshape(-1)
        else:
            out[k] = torch.randn(shape, generator=g)
    return out


def _encoder(path) -> tuple[ImageEncoder, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        enc = ImageEncoder("swin_t", pretrained=str(path))  # stride 8: levels 1-3 (BEVFusion's out_indices)
    return enc, [str(w.message) for w in caught]


def _values(t: torch.Tensor) -> torch.Tensor:
    return t.flatten().sort().values


def test_our_names_are_torchvisions():
    own = ImageEncoder("swin_t").backbone
    tv = torchvision_swin_t()
    trunk = {k: tuple(v.shape) for k, v in own.state_dict().items()}
    assert {k: v for k, v in tv.items() if not k.startswith("head.")} == {
        k: v for k, v in trunk.items() if not k.startswith(("norm1.", "norm2."))
    }


def test_torchvision_state_dict_loads(tmp_path):
    tv = _random(torchvision_swin_t(), seed=0)
    torch.save(tv, tmp_path / "swin_t.pth")
    enc, msgs = _encoder(tmp_path / "swin_t.pth")
    own = enc.backbone.state_dict()
    for k, v in own.items():
        if k in tv:
            assert torch.equal(v, tv[k]), k
    (msg,) = [m for m in msgs if "backbone.pretrained" in m]
    assert "torchvision names" in msg and "head.weight" in msg and "head.bias" in msg
    assert "kept at their initialisation" in msg and "norm1.weight" in msg and "norm2.bias" in msg


def test_mmdet_detector_checkpoint_loads_every_parameter(tmp_path):
    mm = _random(mmdet_swin_t(), seed=1)
    extra = {
        "neck.lateral_convs.0.conv.weight": torch.zeros(256, 192, 1, 1),
        "img_head.cls.weight": torch.zeros(3),
    }
    ckpt = {"state_dict": {**{f"backbone.{k}": v for k, v in mm.items()}, **extra}, "meta": {"epoch": 36}}
    torch.save(ckpt, tmp_path / "swint-nuimages.pth")
    enc, msgs = _encoder(tmp_path / "swint-nuimages.pth")
    own = enc.backbone.state_dict()
    # Every parameter and buffer of the trunk holds values from the file: equal to one of its
    # tensors (the patch-merging ones as a permutation), none left at its random initialisation.
    by_shape: dict[tuple, list[torch.Tensor]] = {}
    for v in mm.values():
        by_shape.setdefault(tuple(v.flatten().shape), []).append(_values(v))
    for k, v in own.items():
        if k.endswith("relative_position_index"):
            assert torch.equal(v, _mmdet_index().reshape(-1)), k
            continue
        assert any(torch.equal(_values(v), c) for c in by_shape[tuple(v.flatten().shape)]), (
            f"{k} was not filled"
        )
    (msg,) = [m for m in msgs if "backbone.pretrained" in m]
    assert "mmdetection names" in msg
    assert "neck.lateral_convs.0.conv.weight" in msg and "img_head.cls.weight" in msg
    # Same names, same values (not only the same multiset) where nothing is reordered.
    assert torch.equal(own["features.5.3.attn.qkv.weight"], mm["stages.2.blocks.3.attn.w_msa.qkv.weight"])
    assert torch.equal(own["features.7.1.mlp.3.bias"], mm["stages.3.blocks.1.ffn.layers.1.bias"])
    assert torch.equal(own["norm.weight"], mm["norm3.weight"]) and torch.equal(
        own["norm1.bias"], mm["norm1.bias"]
    )


def test_merging_after_conversion_equals_unfold_merging():
    """mmdetection's PatchMerging: nn.Unfold(2, stride 2) -> LayerNorm(4C) -> Linear(4C, 2C)."""
    torch.manual_seed(0)
    C, H, W = 6, 6, 10
    norm, red = nn.LayerNorm(4 * C), nn.Linear(4 * C, 2 * C, bias=False)
    nn.init.normal_(norm.weight)
    nn.init.normal_(norm.bias)
    x = torch.randn(2, H * W, C)
    with torch.no_grad():
        cols = nn.Unfold(kernel_size=2, stride=2)(x.view(2, H, W, C).permute(0, 3, 1, 2)).transpose(1, 2)
        ref = red(norm(cols))
        mm = {
            "stages.0.downsample.reduction.weight": red.weight,
            "stages.0.downsample.norm.weight": norm.weight,
            "stages.0.downsample.norm.bias": norm.bias,
        }
        converted, left = swin_from_mmdet(mm)
        assert left == []
        ours = PatchMerging(C)
        ours.load_state_dict({k.removeprefix("features.2."): v for k, v in converted.items()})
        torch.testing.assert_close(ours(x, H, W), ref)
        # Without the reorder the output differs (the test can fail).
        plain = PatchMerging(C)
        plain.load_state_dict(
            {"reduction.weight": red.weight, "norm.weight": norm.weight, "norm.bias": norm.bias}
        )
        assert not torch.allclose(plain(x, H, W), ref, atol=1e-3)


def test_format_detection_and_a_wrong_file(tmp_path):
    assert (
        detect_format({"backbone.stages.0.blocks.0.norm1.weight": torch.zeros(1)}) == PretrainedFormat.MMDET
    )
    assert detect_format({"features.0.0.weight": torch.zeros(1)}) == PretrainedFormat.TORCHVISION
    # A ResNet's weights do not fit Swin: the missing keys fail the strict load.
    from contrastalign.models.camera.backbones import build_backbone

    torch.save(build_backbone("resnet18").state_dict(), tmp_path / "r18.pth")
    with pytest.raises(PretrainedWeightsError, match="missing keys"):
        ImageEncoder("swin_t", pretrained=str(tmp_path / "r18.pth"))

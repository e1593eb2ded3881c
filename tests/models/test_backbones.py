"""Image backbones + FPN: shapes and strides, published parameter counts, Swin's window masks,
gradients, pretrained loading and the ``backbone/`` configs."""

from __future__ import annotations

import math
import warnings

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.models.camera.backbones import (
    SwinBlock,
    WindowAttention,
    build_backbone,
    window_attention_mask,
)
from contrastalign.models.camera.encoder import ImageEncoder, PretrainedWeightsError

ARCHS = ["tiny", "resnet18", "resnet50", "swin_t"]


def encoder(arch: str, **kw) -> ImageEncoder:
    kw.setdefault("out_channels", 32)
    return ImageEncoder(arch, **kw)


@pytest.mark.parametrize("arch", ARCHS)
def test_levels_and_output_shapes(arch):
    torch.manual_seed(0)
    enc = encoder(arch).eval()
    x = torch.rand(2, 3, 70, 100)  # neither side a multiple of 8 (nor of Swin's 7-token window)
    with torch.no_grad():
        levels = enc.backbone((x - enc.mean) / enc.std)
        out = enc(x)
    for f, c, s in zip(levels, enc.backbone.out_channels, enc.backbone.strides):
        assert f.shape == (2, c, math.ceil(70 / s), math.ceil(100 / s))
    assert out.shape == (2, 32, 9, 13) and enc.stride == 8 and enc.out_channels == 32
    assert torch.isfinite(out).all()


@pytest.mark.parametrize(("arch", "stride"), [("tiny", 16), ("resnet18", 16), ("swin_t", 32), ("tiny", 4)])
def test_other_strides(arch, stride):
    enc = encoder(arch, stride=stride).eval()
    with torch.no_grad():
        out = enc(torch.rand(1, 3, 64, 96))
    assert out.shape == (1, 32, math.ceil(64 / stride), math.ceil(96 / stride))


def test_stride_must_be_a_level():
    with pytest.raises(
        ValueError, match=r"backbone.stride=2 is not a level of tiny \(its strides are \[4, 8, 16\]\)"
    ):
        encoder("tiny", stride=2)
    with pytest.raises(ValueError, match="backbone.arch='vgg'"):
        encoder("vgg")
    with pytest.raises(ValueError, match="does not take"):
        encoder("resnet18", depths=[2, 2])


def test_parameter_counts_match_the_published_architectures():
    """torchvision ResNet-18/50 and Swin-T (ImageNet-1k) counts, less their classifier heads."""

    def n(m):
        return sum(p.numel() for p in m.parameters())

    assert n(build_backbone("resnet18")) == 11_689_512 - (512 * 1000 + 1000)
    assert n(build_backbone("resnet50")) == 25_557_032 - (2048 * 1000 + 1000)
    # Swin-T: 28,288,354 with its head and one final LayerNorm; here a LayerNorm per level.
    swin = 28_288_354 - (768 * 1000 + 1000) - 2 * 768 + 2 * (96 + 192 + 384 + 768)
    assert n(build_backbone("swin_t")) == swin


def test_bad_input_is_named():
    with pytest.raises(ValueError, match=r"\(N, 3, H, W\)"):
        encoder("tiny")(torch.rand(2, 6, 3, 32, 32))


# ---------------------------------------------------------------- Swin windows
def _group(i: int, shift: int, window: int) -> int:
    """Shifted-window membership along one axis, in original (unshifted, unpadded) coordinates."""
    return (i - shift) // window


@settings(max_examples=40, deadline=None)
@given(H=st.integers(1, 15), W=st.integers(1, 15), window=st.integers(2, 7), shift_frac=st.integers(0, 1))
def test_window_mask_matches_brute_force(H, W, window, shift_frac):
    shift = window // 2 if shift_frac else 0
    mask = window_attention_mask(H, W, window, shift)
    Hp, Wp = math.ceil(H / window) * window, math.ceil(W / window) * window
    if mask is None:
        assert shift == 0 and (Hp, Wp) == (H, W)
        return
    assert mask.shape == ((Hp // window) * (Wp // window), window * window, window * window)
    for win in range(mask.shape[0]):
        wr, wc = divmod(win, Wp // window)
        # Original coordinates of the tokens of this window of the rolled, padded map.
        pos = [
            ((wr * window + a + shift) % Hp, (wc * window + b + shift) % Wp)
            for a in range(window)
            for b in range(window)
        ]
        for q, (qi, qj) in enumerate(pos):
            for k, (ki, kj) in enumerate(pos):
                real = qi < H and qj < W and ki < H and kj < W
                same = (_group(qi, shift, window), _group(qj, shift, window)) == (
                    _group(ki, shift, window),
                    _group(kj, shift, window),
                )
                if real:
                    assert (mask[win, q, k].item() == 0.0) == same
                elif (qi < H and qj < W) != (ki < H and kj < W):
                    assert mask[win, q, k].item() == float("-inf")  # real tokens never see padding


@pytest.mark.parametrize("shift", [0, 2])
def test_swin_block_mixes_only_within_its_windows(shift):
    """Perturb one token; exactly the tokens of its (shifted) window change."""
    torch.manual_seed(0)
    H, W, window = 6, 9, 4  # padded to 8 x 12
    blk = SwinBlock(dim=8, num_heads=2, window=window, shift=shift).double().eval()
    mask = window_attention_mask(H, W, window, shift)
    x = torch.randn(1, H * W, 8, dtype=torch.float64)
    # Not a constant shift: LayerNorm would remove that before attention.
    delta = torch.randn(8, dtype=torch.float64)
    with torch.no_grad():
        y = blk(x, H, W, mask)
        for t in range(H * W):
            x2 = x.clone()
            x2[0, t] += delta
            changed = (blk(x2, H, W, mask) - y).abs().amax(-1)[0] > 1e-9
            ti, tj = divmod(t, W)
            expect = torch.tensor(
                [
                    (_group(s // W, shift, window), _group(s % W, shift, window))
                    == (_group(ti, shift, window), _group(tj, shift, window))
                    for s in range(H * W)
                ]
            )
            assert torch.equal(changed, expect), f"token {t}"


def test_relative_position_index_is_a_bijection_of_offsets():
    w = 5
    attn = WindowAttention(dim=4, window=w, num_heads=1)
    idx = attn.relative_position_index.view(w * w, w * w)  # stored flat, as torchvision's
    seen: dict[tuple[int, int], int] = {}
    for a in range(w * w):
        for b in range(w * w):
            off = (a // w - b // w, a % w - b % w)
            assert seen.setdefault(off, int(idx[a, b])) == int(idx[a, b])
    assert len(seen) == (2 * w - 1) ** 2 and sorted(seen.values()) == list(range((2 * w - 1) ** 2))
    assert attn.state_dict()["relative_position_index"].shape == (w**4,)  # saved, as torchvision's


# ---------------------------------------------------------------- gradients
@pytest.mark.parametrize("arch", ARCHS)
def test_every_parameter_gets_a_gradient(arch):
    torch.manual_seed(0)
    kw = {"drop_path_rate": 0.0} if arch == "swin_t" else {}  # a dropped branch has no gradient
    enc = encoder(arch, **kw).train()
    enc(torch.rand(2, 3, 64, 64)).square().mean().backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


# ---------------------------------------------------------------- pretrained weights
# A narrow Swin keeps the files small; the loading path is the same as Swin-T's.
SMALL = {"tiny": {}, "swin_t": {"embed_dim": 24, "num_heads": [1, 2, 3, 4]}}


@pytest.mark.parametrize("arch", ["tiny", "swin_t"])
def test_pretrained_round_trip(arch, tmp_path):
    torch.manual_seed(0)
    src = encoder(arch, **SMALL[arch]).eval()
    path = tmp_path / "trunk.pth"
    torch.save(src.backbone.state_dict(), path)
    torch.manual_seed(1)
    dst = encoder(arch, pretrained=str(path), **SMALL[arch]).eval()
    for (k, a), (_, b) in zip(src.backbone.state_dict().items(), dst.backbone.state_dict().items()):
        assert torch.equal(a, b), k
    # Wrapped checkpoints ({"state_dict": ...}) load too.
    torch.save({"state_dict": src.backbone.state_dict(), "meta": {"epoch": 3}}, tmp_path / "ckpt.pth")
    wrapped = encoder(arch, pretrained=str(tmp_path / "ckpt.pth"), **SMALL[arch]).eval()
    x = torch.rand(1, 3, 32, 48)
    with torch.no_grad():
        torch.testing.assert_close(src.backbone(x)[-1], wrapped.backbone(x)[-1])


def test_pretrained_mismatches_are_listed(tmp_path):
    sd = encoder("tiny").backbone.state_dict()
    path = tmp_path / "bad.pth"
    bad = dict(sd)
    bad.pop("stem.0.weight")
    bad["head.fc.weight"] = torch.zeros(3)
    bad["stages.0.0.conv1.weight"] = torch.zeros(1, 2, 3, 3)
    torch.save(bad, path)
    with pytest.raises(PretrainedWeightsError) as e:
        encoder("tiny", pretrained=str(path))
    msg = str(e.value)
    assert str(path) in msg and "stem.0.weight" in msg and "head.fc.weight" in msg
    assert "stages.0.0.conv1.weight: file (1, 2, 3, 3) vs model (32, 16, 3, 3)" in msg
    # strict=false forgives missing/unexpected keys, never a shape mismatch.
    with pytest.raises(PretrainedWeightsError, match="shape mismatches"):
        encoder("tiny", pretrained=str(path), strict=False)


def test_pretrained_non_strict_warns_and_loads_the_rest(tmp_path):
    torch.manual_seed(0)
    src = encoder("tiny")
    sd = dict(src.backbone.state_dict())
    sd.pop("stem.0.weight")
    sd["fc.weight"] = torch.zeros(10, 128)
    path = tmp_path / "partial.pth"
    torch.save(sd, path)
    with pytest.raises(PretrainedWeightsError, match="backbone.strict=false"):
        encoder("tiny", pretrained=str(path))
    torch.manual_seed(1)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        dst = encoder("tiny", pretrained=str(path), strict=False)
    assert any("stem.0.weight" in str(x.message) and "fc.weight" in str(x.message) for x in w)
    assert torch.equal(dst.backbone.stages[2][0].conv2.weight, src.backbone.stages[2][0].conv2.weight)
    assert not torch.equal(dst.backbone.stem[0].weight, src.backbone.stem[0].weight)


def test_pretrained_missing_or_unreadable_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="backbone.pretrained: no file at"):
        encoder("tiny", pretrained=str(tmp_path / "nope.pth"))
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(PretrainedWeightsError, match="could not read"):
        encoder("tiny", pretrained=str(tmp_path / "junk.pth"))


# ---------------------------------------------------------------- configs
@pytest.mark.parametrize("option", ARCHS)
def test_backbone_configs_instantiate(option):
    from hydra.utils import instantiate

    from contrastalign.config.compose import compose_config

    prefix = "" if compose_config().get("backbone") is not None else "+"
    cfg = compose_config([f"{prefix}backbone={option}"])
    assert cfg.backbone.arch == option and cfg.backbone.stride == 8
    enc = instantiate(cfg.backbone)
    assert isinstance(enc, ImageEncoder) and enc.stride == 8
    assert enc.out_channels == (64 if option == "tiny" else 256)
    if option == "swin_t":
        stages = enc.backbone.features[1::2]  # torchvision's layout: stages at odd indices
        blocks = [len(s) for s in stages]
        heads = [s[0].attn.num_heads for s in stages]
        assert blocks == [2, 2, 6, 2] and heads == [3, 6, 12, 24] and enc.backbone.out_channels[0] == 96

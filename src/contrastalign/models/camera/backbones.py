"""Image backbones, written here (no torchvision, no downloads): tiny, ResNet-18/50, Swin-T.

Every backbone maps normalised images (N, 3, H, W) to a list of feature maps, finest first,
and exposes ``out_channels`` (per level) and ``strides`` (per level, image pixels per feature
pixel). Sizes round up: a level of stride s is (ceil(H / s), ceil(W / s)).

- ``TinyResNet``: a small ResNet-style CNN for CPU training (levels at strides 4, 8, 16).
- ``ResNet``: the standard ResNet-18 (BasicBlock, [2, 2, 2, 2]) and ResNet-50 (Bottleneck,
  [3, 4, 6, 3], stride on the 3x3 conv), BN, levels ``layer1..layer4`` at strides 4..32.
  Parameter names follow torchvision's, so a torchvision state dict saved to a local file
  loads (its ``fc.*`` keys are unexpected; use ``strict: false``).
- ``SwinTransformer``: Swin-T (Liu et al. 2021): patch size 4, embed dim 96, depths
  (2, 2, 6, 2), heads (3, 6, 12, 24), window 7, relative position bias, shifted windows with
  the attention mask, patch merging; a LayerNorm on each output level that is used (the
  encoder calls ``select_outputs``); levels at strides 4..32. Parameter names follow
  torchvision's ``swin_t``; ``models/camera/backbone_weights.py`` converts mmdetection's (BEVFusion's
  nuImages-pretrained backbone), and ``backbone.pretrained`` loads either.
  Feature maps not divisible by the window are padded, and the padded tokens are masked out
  of attention (the reference implementation lets real tokens attend to the zero padding).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "BasicBlock",
    "Bottleneck",
    "ResNet",
    "TinyResNet",
    "SwinTransformer",
    "window_attention_mask",
    "build_backbone",
    "BACKBONES",
]


# ====================================================================== ResNets
def _conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)


def _shortcut(cin: int, cout: int, stride: int) -> nn.Module | None:
    if stride == 1 and cin == cout:
        return None
    return nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout))


class BasicBlock(nn.Module):
    """Two 3x3 conv-BN with an identity (or 1x1 projection) shortcut. (N, cin, H, W) ->
    (N, width, H / stride, W / stride)."""

    expansion = 1

    def __init__(self, cin: int, width: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = _conv3x3(cin, width, stride)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = _conv3x3(width, width)
        self.bn2 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _shortcut(cin, width, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (carrying the stride, "ResNet v1.5"), 1x1 expand by 4.
    (N, cin, H, W) -> (N, 4 width, H / stride, W / stride)."""

    expansion = 4

    def __init__(self, cin: int, width: int, stride: int = 1) -> None:
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = _conv3x3(width, width, stride)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _shortcut(cin, cout, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


def _init_cnn(module: nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


class ResNet(nn.Module):
    """ResNet trunk without the classifier: conv7x7/2-BN-ReLU, maxpool/2, four stages.

    Args:
        block: ``BasicBlock`` or ``Bottleneck``.
        layers: blocks per stage, e.g. (2, 2, 2, 2) for ResNet-18, (3, 4, 6, 3) for ResNet-50.
        widths: base widths of the stages (64, 128, 256, 512).

    forward: (N, 3, H, W) -> [layer1 (stride 4), layer2 (8), layer3 (16), layer4 (32)].
    """

    def __init__(
        self,
        block: type[BasicBlock] | type[Bottleneck],
        layers: Sequence[int],
        widths: Sequence[int] = (64, 128, 256, 512),
    ) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        cin = 64
        self.out_channels: list[int] = []
        for i, (n, width) in enumerate(zip(layers, widths)):
            blocks = []
            for j in range(n):
                blocks.append(block(cin, width, 2 if (j == 0 and i > 0) else 1))
                cin = width * block.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
            self.out_channels.append(cin)
        self.strides = [4 * 2**i for i in range(len(layers))]
        self.num_stages = len(layers)
        _init_cnn(self)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        outs = []
        for i in range(self.num_stages):
            x = getattr(self, f"layer{i + 1}")(x)
            outs.append(x)
        return outs


class TinyResNet(nn.Module):
    """A small ResNet-style CNN for CPU training.

    conv3x3/2-BN-ReLU stem of ``widths[0]``, then one stage per remaining width, each starting
    with a stride-2 ``BasicBlock`` and having ``blocks[i]`` blocks.

    forward: (N, 3, H, W) -> one map per stage, at strides 4, 8, 16, ... (``widths[1:]``).
    """

    def __init__(self, widths: Sequence[int] = (16, 32, 64, 128), blocks: Sequence[int] = (1, 1, 1)) -> None:
        super().__init__()
        widths, blocks = [int(w) for w in widths], [int(b) for b in blocks]
        if len(blocks) != len(widths) - 1 or not blocks or min(blocks) < 1:
            raise ValueError(
                f"backbone.blocks must give >= 1 block for each stage width widths[1:] = {widths[1:]}, got {blocks}"
            )
        self.stem = nn.Sequential(_conv3x3(3, widths[0], 2), nn.BatchNorm2d(widths[0]), nn.ReLU(inplace=True))
        stages = []
        cin = widths[0]
        for width, n in zip(widths[1:], blocks):
            stages.append(
                nn.Sequential(
                    *[BasicBlock(cin if j == 0 else width, width, 2 if j == 0 else 1) for j in range(n)]
                )
            )
            cin = width
        self.stages = nn.ModuleList(stages)
        self.out_channels = widths[1:]
        self.strides = [4 * 2**i for i in range(len(stages))]
        _init_cnn(self)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(x)
        outs = []
        for stage in self.stages:
            x = stage(x)
            outs.append(x)
        return outs


# ====================================================================== Swin
def window_attention_mask(
    H: int, W: int, window: int, shift: int, device: torch.device | str | None = None
) -> torch.Tensor | None:
    """Additive attention mask of (shifted) window attention on an (H, W) map padded up to
    multiples of ``window``.

    Returns (nW, window², window²) with 0 where query and key may attend and -inf where they
    may not: keys from another region of a shifted window (the parts that the cyclic shift
    wrapped around), and padded positions. None when neither occurs (no shift, no padding).
    Windows are ordered row-major over the padded, shifted map.
    """
    Hp, Wp = math.ceil(H / window) * window, math.ceil(W / window) * window
    if shift == 0 and (Hp, Wp) == (H, W):
        return None
    labels = torch.zeros(Hp, Wp, dtype=torch.long, device=device)
    if shift > 0:
        cuts = (slice(0, -window), slice(-window, -shift), slice(-shift, None))
        for i, hs in enumerate(cuts):
            for j, ws in enumerate(cuts):
                labels[hs, ws] = 3 * i + j
    pad = torch.zeros(Hp, Wp, dtype=torch.bool, device=device)
    pad[H:, :] = True
    pad[:, W:] = True
    # The labels above are in shifted coordinates; padding is known in original coordinates.
    pad = torch.roll(pad, shifts=(-shift, -shift), dims=(0, 1))
    labels = torch.where(pad, torch.full_like(labels, -1), labels)
    lw = (
        labels.view(Hp // window, window, Wp // window, window)
        .permute(0, 2, 1, 3)
        .reshape(-1, window * window)
    )
    allowed = lw[:, :, None] == lw[:, None, :]
    zero = torch.zeros((), device=device)
    return torch.where(allowed, zero, torch.full_like(zero, float("-inf")))


def _window_partition(x: torch.Tensor, window: int) -> torch.Tensor:
    """(B, Hp, Wp, C) -> (B, nW, window², C), windows row-major."""
    B, Hp, Wp, C = x.shape
    x = x.view(B, Hp // window, window, Wp // window, window, C).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(B, -1, window * window, C)


def _window_reverse(w: torch.Tensor, window: int, Hp: int, Wp: int) -> torch.Tensor:
    """(B, nW, window², C) -> (B, Hp, Wp, C)."""
    B, _, _, C = w.shape
    x = w.view(B, Hp // window, Wp // window, window, window, C).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(B, Hp, Wp, C)


class DropPath(nn.Module):
    """Stochastic depth: drop the whole residual branch of a sample with probability p."""

    def __init__(self, p: float = 0.0) -> None:
        super().__init__()
        self.p = float(p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        mask = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(keep)
        return x * mask / keep


class WindowAttention(nn.Module):
    """Multi-head self-attention inside windows, with a learned relative position bias.

    forward: (B, nW, window², C) tokens, optional (nW, window², window²) additive mask ->
    same shape.
    """

    def __init__(
        self, dim: int, window: int, num_heads: int, qkv_bias: bool = True, attn_drop: float = 0.0
    ) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"Swin stage width {dim} is not divisible by its {num_heads} heads")
        self.num_heads = num_heads
        self.window = window
        self.attn_drop = attn_drop
        self.relative_position_bias_table = nn.Parameter(torch.zeros((2 * window - 1) ** 2, num_heads))
        nn.init.trunc_normal_(self.relative_position_bias_table, std=0.02)
        ij = torch.stack(torch.meshgrid(torch.arange(window), torch.arange(window), indexing="ij")).flatten(1)
        rel = (ij[:, :, None] - ij[:, None, :]).permute(1, 2, 0) + (window - 1)  # (w², w², 2), >= 0
        # (window^4,) flattened, a saved buffer, as torchvision's (so its state dicts load strictly).
        self.register_buffer(
            "relative_position_index", (rel[..., 0] * (2 * window - 1) + rel[..., 1]).flatten()
        )
        self.qkv = nn.Linear(dim, 3 * dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        B, nW, N, C = x.shape
        h = self.num_heads
        qkv = self.qkv(x).view(B, nW, N, 3, h, C // h).permute(3, 0, 1, 4, 2, 5)  # (3, B, nW, h, N, d)
        q, k, v = qkv.unbind(0)
        bias = self.relative_position_bias_table[self.relative_position_index]
        bias = bias.view(N, N, h).permute(2, 0, 1)  # (h, N, N)
        if mask is not None:
            bias = bias.unsqueeze(0) + mask.unsqueeze(1).to(bias.dtype)  # (nW, h, N, N)
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=bias.to(q.dtype), dropout_p=self.attn_drop if self.training else 0.0
        )
        return self.proj(out.transpose(2, 3).reshape(B, nW, N, C))


class SwinBlock(nn.Module):
    """LayerNorm -> (shifted) window attention -> residual; LayerNorm -> MLP -> residual.

    forward: (B, H*W, C) tokens of an (H, W) map and the stage's mask -> (B, H*W, C).
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        window: int,
        shift: int,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        drop_path: float = 0.0,
        attn_drop: float = 0.0,
    ) -> None:
        super().__init__()
        if not 0 <= shift < window:
            raise ValueError(f"Swin shift must lie in [0, window={window}), got {shift}")
        self.window, self.shift = window, shift
        self.norm1 = nn.LayerNorm(dim)
        self.attn = WindowAttention(dim, window, num_heads, qkv_bias, attn_drop)
        self.stochastic_depth = DropPath(drop_path)
        self.norm2 = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        # torchvision's MLP layout (Linear, GELU, Dropout, Linear, Dropout): mlp.0 and mlp.3.
        self.mlp = nn.Sequential(
            nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(0.0), nn.Linear(hidden, dim), nn.Dropout(0.0)
        )

    def forward(self, x: torch.Tensor, H: int, W: int, mask: torch.Tensor | None) -> torch.Tensor:
        B, L, C = x.shape
        w, s = self.window, self.shift
        y = self.norm1(x).view(B, H, W, C)
        Hp, Wp = math.ceil(H / w) * w, math.ceil(W / w) * w
        y = F.pad(y, (0, 0, 0, Wp - W, 0, Hp - H))
        if s:
            y = torch.roll(y, shifts=(-s, -s), dims=(1, 2))
        y = _window_reverse(self.attn(_window_partition(y, w), mask), w, Hp, Wp)
        if s:
            y = torch.roll(y, shifts=(s, s), dims=(1, 2))
        y = y[:, :H, :W].reshape(B, L, C)
        x = x + self.stochastic_depth(y)
        return x + self.stochastic_depth(self.mlp(self.norm2(x)))


class PatchMerging(nn.Module):
    """2x2 neighbourhood concat -> LayerNorm(4C) -> Linear(4C, 2C). (B, H*W, C) of an (H, W)
    map -> (B, ceil(H/2) * ceil(W/2), 2C); odd sizes are zero-padded."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(4 * dim)
        self.reduction = nn.Linear(4 * dim, 2 * dim, bias=False)

    def forward(self, x: torch.Tensor, H: int, W: int) -> torch.Tensor:
        B, _, C = x.shape
        x = x.view(B, H, W, C)
        x = F.pad(x, (0, 0, 0, W % 2, 0, H % 2))
        x = torch.cat([x[:, 0::2, 0::2], x[:, 1::2, 0::2], x[:, 0::2, 1::2], x[:, 1::2, 1::2]], -1)
        return self.reduction(self.norm(x.reshape(B, -1, 4 * C)))


class SwinStage(nn.ModuleList):
    """``depth`` blocks alternating regular and shifted (by window // 2) windows; the blocks are
    its children ``0 .. depth-1``, as in torchvision's stage ``Sequential``."""

    def __init__(
        self,
        dim: int,
        depth: int,
        num_heads: int,
        window: int,
        mlp_ratio: float,
        qkv_bias: bool,
        drop_paths: Sequence[float],
        attn_drop: float,
    ) -> None:
        super().__init__(
            SwinBlock(
                dim,
                num_heads,
                window,
                0 if i % 2 == 0 else window // 2,
                mlp_ratio,
                qkv_bias,
                drop_paths[i],
                attn_drop,
            )
            for i in range(depth)
        )
        self.window = window

    def forward(self, x: torch.Tensor, H: int, W: int) -> torch.Tensor:
        masks = {s: window_attention_mask(H, W, self.window, s, x.device) for s in {b.shift for b in self}}
        for blk in self:
            x = blk(x, H, W, masks[blk.shift])
        return x


class _Permute(nn.Module):
    """(N, C, H, W) -> (N, H, W, C) (torchvision's ``Permute([0, 2, 3, 1])`` in the patch embedding)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.permute(0, 2, 3, 1)


class SwinTransformer(nn.Module):
    """Swin Transformer trunk (defaults: Swin-T, the paper's and BEVFusion's camera backbone).

    Parameter names are torchvision's ``swin_t`` (``features.0`` the patch embedding,
    ``features.1, 3, 5, 7`` the stages, ``features.2, 4, 6`` the patch mergings, ``norm`` the last
    stage's LayerNorm), so a torchvision state dict loads; the other levels' output LayerNorms,
    which torchvision has not, are ``norm0 .. norm2`` (mmdetection's names).
    ``models/camera/backbone_weights.py`` converts mmdetection's Swin naming (BEVFusion's nuImages
    backbone) to these names.

    forward: (N, 3, H, W) -> one (N, embed_dim 2^i, ceil(H / (patch 2^i)), ...) map per stage,
    each after its own LayerNorm; strides 4, 8, 16, 32 for patch size 4.
    """

    def __init__(
        self,
        embed_dim: int = 96,
        depths: Sequence[int] = (2, 2, 6, 2),
        num_heads: Sequence[int] = (3, 6, 12, 24),
        window_size: int = 7,
        patch_size: int = 4,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        drop_path_rate: float = 0.2,
        attn_drop_rate: float = 0.0,
    ) -> None:
        super().__init__()
        depths, num_heads = [int(d) for d in depths], [int(h) for h in num_heads]
        if len(depths) != len(num_heads):
            raise ValueError(
                f"backbone.depths {depths} and backbone.num_heads {num_heads} must have equal length"
            )
        self.patch_size = int(patch_size)
        self.num_stages = len(depths)
        layers: list[nn.Module] = [
            nn.Sequential(
                nn.Conv2d(3, embed_dim, self.patch_size, stride=self.patch_size),
                _Permute(),
                nn.LayerNorm(embed_dim),
            )
        ]
        # Stochastic depth rises linearly over all blocks (Swin's schedule).
        dpr = torch.linspace(0, drop_path_rate, sum(depths)).tolist()
        self.out_channels: list[int] = []
        dim, k = embed_dim, 0
        for i, (d, h) in enumerate(zip(depths, num_heads)):
            layers.append(
                SwinStage(dim, d, h, int(window_size), mlp_ratio, qkv_bias, dpr[k : k + d], attn_drop_rate)
            )
            k += d
            self.out_channels.append(dim)
            if i < len(depths) - 1:
                setattr(self, f"norm{i}", nn.LayerNorm(dim))
                layers.append(PatchMerging(dim))
                dim *= 2
        self.features = nn.Sequential(*layers)
        self.norm = nn.LayerNorm(dim)
        self.strides = [self.patch_size * 2**i for i in range(len(depths))]
        self.apply(self._init)

    @staticmethod
    def _init(m: nn.Module) -> None:
        if isinstance(m, nn.Linear):
            nn.init.trunc_normal_(m.weight, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)

    def output_norm_name(self, level: int) -> str:
        """The attribute of level ``level``'s output LayerNorm (``norm`` for the last level)."""
        return "norm" if level == self.num_stages - 1 else f"norm{level}"

    def select_outputs(self, levels: Sequence[int]) -> None:
        """Drop the output LayerNorms of levels nobody reads (BEVFusion's ``out_indices``), so
        that every parameter takes part in the loss (DDP refuses unused parameters)."""
        keep = set(int(i) for i in levels)
        for i in range(self.num_stages):
            if i not in keep:
                setattr(self, self.output_norm_name(i), nn.Identity())

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        p = self.patch_size
        H, W = x.shape[-2:]
        x = F.pad(x, (0, (-W) % p, 0, (-H) % p))
        x = self.features[0](x)  # (N, H, W, C), normalised
        N, H, W, C = x.shape
        x = x.reshape(N, H * W, C)
        outs = []
        for i in range(self.num_stages):
            x = self.features[2 * i + 1](x, H, W)
            norm = getattr(self, self.output_norm_name(i))
            outs.append(norm(x).transpose(1, 2).reshape(N, -1, H, W).contiguous())
            if i < self.num_stages - 1:
                x = self.features[2 * i + 2](x, H, W)
                H, W = (H + 1) // 2, (W + 1) // 2
        return outs


# ====================================================================== by name
def _resnet18() -> ResNet:
    return ResNet(BasicBlock, (2, 2, 2, 2))


def _resnet50() -> ResNet:
    return ResNet(Bottleneck, (3, 4, 6, 3))


BACKBONES = {
    "tiny": TinyResNet,
    "resnet18": _resnet18,
    "resnet50": _resnet50,
    "swin_t": SwinTransformer,
}


def build_backbone(arch: str, **kwargs) -> nn.Module:
    """The backbone named ``arch`` (``backbone.arch``), built with its config's extra fields."""
    if arch not in BACKBONES:
        raise ValueError(f"backbone.arch={arch!r} is not a backbone; choose one of {sorted(BACKBONES)}")
    try:
        return BACKBONES[arch](**kwargs)
    except TypeError as e:
        raise ValueError(f"backbone.arch={arch!r} does not take the options {sorted(kwargs)}: {e}") from e

"""fp16 autocast trains with a GradScaler: gradients that underflow in fp16 without it come out
finite and non-zero (equal to fp32's), and the scaler's state survives a checkpoint and a resume.
On CPU; the same on a GPU when there is one."""

from __future__ import annotations

import pytest
import torch

from contrastalign.engine.checkpoint import load_checkpoint, save_checkpoint
from contrastalign.engine.distributed import DistInfo
from contrastalign.engine.optim import build_optimizer, build_scheduler
from contrastalign.engine.trainer import ResumableSampler, Trainer

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
# A loss this small has gradients below fp16's smallest subnormal (6e-8) at the fp16 outputs.
LOSS_SCALE = 1e-9


class _Batch:
    def __init__(self, x):
        self.x = x
        self.batch_size = len(x)

    def to(self, device, non_blocking=False):
        return _Batch(self.x.to(device))


class _Tiny(torch.nn.Module):
    # Tanh, not ReLU: fp16's rounding of a pre-activation near 0 flips a ReLU, and that unit's
    # gradients then differ from fp32's by the whole unit (up to 23 % of the largest gradient
    # over 200 inputs), which no tolerance separates from a scaler bug.
    def __init__(self):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(8, 32), torch.nn.Tanh(), torch.nn.Linear(32, 4))

    def forward(self, batch):
        # The loss itself in fp32 (as the heads' losses are), its gradient flowing into fp16.
        return {"loss": LOSS_SCALE * self.net(batch.x).float().pow(2).sum()}


def _trainer(device: str, dtype, steps: int = 4) -> Trainer:
    torch.manual_seed(0)
    model = _Tiny().to(device)
    opt = build_optimizer(model, 1e-3, 0.0)
    sched = build_scheduler(opt, 1e-3, steps)
    data = [torch.randn(8) for _ in range(8)]
    sampler = ResumableSampler(data, 1, 0, shuffle=False, seed=0)
    kw = {"batch_size": 4, "num_workers": 0, "collate_fn": lambda items: _Batch(torch.stack(items))}
    dist = DistInfo(device=torch.device(device))
    return Trainer(model, opt, sched, data, sampler, kw, max_steps=steps, autocast_dtype=dtype, dist=dist)


def _grads(t: Trainer) -> list[torch.Tensor]:
    return [p.grad.detach().float().cpu().clone() for p in t.model.parameters()]


@pytest.mark.parametrize("device", DEVICES)
def test_fp16_step_gives_the_fp32_gradients(device):
    # Its own generator: the global one's state depends on which tests ran before in the worker.
    x = torch.randn(4, 8, generator=torch.Generator().manual_seed(0))
    ref = _trainer(device, None)
    ref.run_step(_Batch(x))
    g32 = _grads(ref)
    assert all(torch.isfinite(g).all() and g.abs().max() > 0 for g in g32)

    # Without a scaler, fp16 autocast loses these gradients entirely (the reason for the scaler).
    plain = _trainer(device, None).model
    with torch.autocast(device_type=device, dtype=torch.float16):
        loss = plain(_Batch(x.to(device)))["loss"]
    loss.backward()
    assert all(p.grad.abs().max() == 0 for p in plain.parameters())

    t = _trainer(device, torch.float16)
    assert t.scaler.is_enabled()
    t.run_step(_Batch(x))
    g16 = _grads(t)
    for a, b in zip(g16, g32):
        assert torch.isfinite(a).all() and a.abs().max() > 0
        # fp16's rounding through two layers: at most 0.8 % of the largest gradient over 200
        # inputs; a scaler that did not unscale, or did not scale, is off by 100 % or more.
        torch.testing.assert_close(a, b, rtol=2e-2, atol=2e-2 * float(b.abs().max()))


@pytest.mark.parametrize("dtype", [None, torch.bfloat16])
def test_no_scaler_without_fp16(dtype):
    t = _trainer("cpu", dtype)
    assert not t.scaler.is_enabled() and t.state_dict()["scaler"] == {}


def test_scaler_state_is_checkpointed_and_resumed(tmp_path):
    a = _trainer("cpu", torch.float16, steps=6)
    a.max_steps = 3
    a.train()
    # An overflowing step lowers the scale: make one, so the state differs from a fresh scaler's.
    a.scaler.update(new_scale=1024.0)
    state = a.state_dict()
    assert state["scaler"]["scale"] == 1024.0
    path = save_checkpoint(state, tmp_path / "last.pt")
    b = _trainer("cpu", torch.float16, steps=6)
    assert b.scaler.get_scale() == 65536.0
    b.resume(path, state=load_checkpoint(path))
    assert b.scaler.get_scale() == 1024.0
    assert b.scaler.state_dict() == a.scaler.state_dict()

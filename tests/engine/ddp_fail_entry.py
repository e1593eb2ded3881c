"""``contrastalign-train`` with one rank failing, for tests/engine/test_ddp.py (test-only).

    torchrun --standalone --nproc_per_node=2 tests/engine/ddp_fail_entry.py OVERRIDES...

The rank named by ``CONTRASTALIGN_TEST_FAIL_RANK`` raises ``RuntimeError`` in its second
training forward; the other ranks are then blocked in DDP's gradient all-reduce.
"""

from __future__ import annotations

import os

import contrastalign.models.detector as detector
from contrastalign.cli.train import main

FAIL_RANK = int(os.environ.get("CONTRASTALIGN_TEST_FAIL_RANK", "1"))
MESSAGE = "injected failure on rank {rank} (tests/engine/ddp_fail_entry.py)"


def _patch() -> None:
    original = detector.FusionDetector.forward
    calls = {"n": 0}

    def forward(self, batch):
        if self.training:
            calls["n"] += 1
            if calls["n"] == 2:
                raise RuntimeError(MESSAGE.format(rank=FAIL_RANK))
        return original(self, batch)

    detector.FusionDetector.forward = forward


if __name__ == "__main__":
    if int(os.environ.get("RANK", "0")) == FAIL_RANK:
        _patch()
    main()

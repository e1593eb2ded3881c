"""``contrastalign-train`` with one injected fault (test-only; tests/reliability/test_training_faults.py).

    CONTRASTALIGN_TEST_FAULT=kill_before_rename python tests/reliability/fault_entry.py OVERRIDES...

Faults (``CONTRASTALIGN_TEST_FAULT``; ``CONTRASTALIGN_TEST_FAULT_AT`` = N, 1-based, default 2):
- ``kill_before_rename``: the N-th checkpoint write SIGKILLs the process after the new file is
  complete and fsynced, before it is renamed over the old one (the worst moment for a crash);
- ``kill_worker``: a data-loader worker process SIGKILLs itself on the N-th sample it loads (as
  the kernel's OOM killer would).
"""

from __future__ import annotations

import os
import signal

import torch.utils.data

import contrastalign.data.dataset as dataset_module
import contrastalign.engine.trainer as trainer_module
from contrastalign.cli.train import main

FAULT = os.environ.get("CONTRASTALIGN_TEST_FAULT", "")
AT = int(os.environ.get("CONTRASTALIGN_TEST_FAULT_AT", "2"))


def _kill_self(*_args) -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _kill_before_rename() -> None:
    original = trainer_module.save_checkpoint
    calls = {"n": 0}

    def save_checkpoint(state, path, _before_rename=None):
        calls["n"] += 1
        return original(state, path, _before_rename=_kill_self if calls["n"] == AT else _before_rename)

    trainer_module.save_checkpoint = save_checkpoint


def _kill_worker() -> None:
    original = dataset_module.DetectionDataset.__getitem__
    calls = {"n": 0}  # per process: each worker counts its own loads

    def getitem(self, index):
        if torch.utils.data.get_worker_info() is not None:  # never the main process
            calls["n"] += 1
            if calls["n"] == AT:
                _kill_self()
        return original(self, index)

    dataset_module.DetectionDataset.__getitem__ = getitem


FAULTS = {"kill_before_rename": _kill_before_rename, "kill_worker": _kill_worker}

if __name__ == "__main__":
    if FAULT not in FAULTS:
        raise SystemExit(f"CONTRASTALIGN_TEST_FAULT must be one of {sorted(FAULTS)}, got {FAULT!r}")
    FAULTS[FAULT]()
    main()

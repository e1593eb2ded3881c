"""The multiprocessing context of DataLoader workers.

Inside a joblib/loky launcher job (``hydra/launcher=joblib``), the process-wide default start
method is loky's, whose ``Process`` cannot start torch DataLoader workers ("'Process' object has
no attribute 'env'"). ``worker_context`` names a standard context explicitly: the platform's
usual one (``fork`` on Linux, ``spawn`` elsewhere) unless the default is already standard.
"""

from __future__ import annotations

import multiprocessing as mp
import sys

__all__ = ["worker_context"]

_STANDARD = ("fork", "spawn", "forkserver")


def worker_context(num_workers: int):
    """The ``multiprocessing_context`` to give a DataLoader with ``num_workers`` workers (None
    for 0 workers or when the default start method is a standard one)."""
    if int(num_workers) <= 0:
        return None
    method = mp.get_start_method(allow_none=True)
    if method in _STANDARD or method is None and mp.get_context().get_start_method() in _STANDARD:
        return None
    return mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")

"""On-disk cache of samples: one compressed ``.npz`` per sample, written atomically.

A file's name carries a fingerprint of everything that shapes the output (generator
version, rig, image size, seed and every world knob), so changing any of them never reads a
stale file. Writes go to a temporary file in the same folder and are renamed into place, so
a crash or a concurrent writer never leaves a partial file under the final name. A file that
cannot be read back (truncated, not a zip, a missing field, a failed ``Sample`` check) is
regenerated, with a warning.
"""

from __future__ import annotations

import os
import tempfile
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path

import numpy as np

from contrastalign.data.sample import Sample, SampleError

__all__ = ["SampleCache", "sample_to_arrays", "sample_from_arrays"]

_STRINGS = ("scene", "token")
_SCALARS = ("timestamp", "night")


def sample_to_arrays(sample: Sample) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for f in fields(Sample):
        v = getattr(sample, f.name)
        if f.name == "cam_names":
            out[f.name] = np.array(list(v), dtype=np.str_)
        elif f.name in _STRINGS or f.name in _SCALARS:
            out[f.name] = np.array(v)
        elif v is not None:
            out[f.name] = np.asarray(v)
    return out


def sample_from_arrays(data: dict[str, np.ndarray]) -> Sample:
    kw: dict = {}
    for f in fields(Sample):
        if f.name not in data:
            continue
        v = data[f.name]
        if f.name == "cam_names":
            kw[f.name] = tuple(str(s) for s in v)
        elif f.name in _STRINGS:
            kw[f.name] = str(v)
        elif f.name == "timestamp":
            kw[f.name] = int(v)
        elif f.name == "night":
            kw[f.name] = bool(v)
        else:
            kw[f.name] = v
    return Sample(**kw)


class SampleCache:
    """Samples under ``root``, named ``<split>-<index>-<variant>-<fingerprint>.npz``."""

    def __init__(self, root: str | Path, fingerprint: str) -> None:
        self.root = Path(root)
        self.fingerprint = fingerprint

    def path(self, split: str, index: int, variant: str) -> Path:
        return self.root / f"{split}-{index:06d}-{variant}-{self.fingerprint[:16]}.npz"

    def load(self, path: Path) -> Sample | None:
        """The cached sample, or None if absent or unreadable (then with a warning)."""
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            return sample_from_arrays(data)
        except (OSError, ValueError, EOFError, KeyError, TypeError, zipfile.BadZipFile, SampleError) as e:
            warnings.warn(
                f"cache file {path} is unreadable ({type(e).__name__}: {e}); regenerating it",
                RuntimeWarning,
                stacklevel=3,
            )
            return None

    def save(self, path: Path, sample: Sample) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez_compressed(f, **sample_to_arrays(sample))
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def get_or_create(self, path: Path, make: Callable[[], Sample]) -> Sample:
        sample = self.load(path)
        if sample is None:
            sample = make()
            self.save(path, sample)
        return sample

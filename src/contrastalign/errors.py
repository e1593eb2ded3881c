"""Error types shared by layers that must not import each other (``engine/`` and ``models/``)."""

from __future__ import annotations

__all__ = ["CheckpointError"]


class CheckpointError(RuntimeError):
    """A checkpoint could not be read or does not fit; the message names the file."""

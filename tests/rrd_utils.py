"""Read a rerun recording back (``rerun.chunk.RrdReader``) for tests."""

from __future__ import annotations

import subprocess
from collections import defaultdict
from pathlib import Path

import rerun.chunk as rc


def entity_components(path: str | Path) -> dict[str, set[str]]:
    """entity path -> set of component column names (e.g. 'Points3D:positions')."""
    out: dict[str, set[str]] = defaultdict(set)
    for chunk in rc.RrdReader(str(path)).stream():
        names = chunk.to_record_batch().schema.names
        out[chunk.entity_path].update(n for n in names if ":" in n)
    return dict(out)


def column_values(path: str | Path, entity: str, column: str, timeline: str | None = None) -> list:
    """All values of one component column at one entity, in file order; with ``timeline``, only
    those logged on that timeline (e.g. ``frame`` for evaluation frames, ``step`` for training)."""
    vals = []
    for chunk in rc.RrdReader(str(path)).stream():
        if chunk.entity_path != entity:
            continue
        rb = chunk.to_record_batch()
        if column not in rb.schema.names:
            continue
        if timeline is None:
            vals.extend(rb.column(column).to_pylist())
        elif timeline in rb.schema.names:
            times = rb.column(timeline).to_pylist()
            vals.extend(v for v, t in zip(rb.column(column).to_pylist(), times) if t is not None)
    return vals


def rrd_verify(path: str | Path, rerun_bin: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [rerun_bin, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120
    )

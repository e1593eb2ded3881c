"""Configs stored by older versions of this library, brought to today's names.

A checkpoint's stored, resolved config is its evaluation config (``engine/run.py``), so a module
that moved or a key that was renamed since it was trained would otherwise make it unusable.
``upgrade_config`` rewrites, in place, each ``_target_`` of a moved class and each renamed key,
and says what it changed. Nothing else is touched: the values are the ones trained with.
"""

from __future__ import annotations

__all__ = ["MOVED_MODULES", "RENAMED_KEYS", "upgrade_config"]

# Module paths before the regrouping of models/ by branch (2026-12-21) -> today's.
MOVED_MODULES = {
    "contrastalign.models.image_encoder": "contrastalign.models.camera.encoder",
    "contrastalign.models.image_backbones": "contrastalign.models.camera.backbones",
    "contrastalign.models.necks": "contrastalign.models.camera.neck",
    "contrastalign.models.view_transforms.lss": "contrastalign.models.camera.lss",
    "contrastalign.models.view_transforms.depth_lss": "contrastalign.models.camera.depth_lss",
    "contrastalign.models.view_transforms.graph_depth": "contrastalign.models.camera.graph_depth",
    "contrastalign.models.lidar_encoders": "contrastalign.models.lidar.encoders",
}
# (section, class name, old key, new key): GraphBEV's neighbour count was the knob ``k``.
RENAMED_KEYS = (("view_transform", "GraphDepthLSSTransform", "k", "num_neighbours"),)


def upgrade_config(cfg: dict) -> list[str]:
    """Rename moved targets and renamed keys of a stored config (a plain dict), in place.

    Returns one line per change (empty for a config of today's version)."""
    notes = []
    for section, node in cfg.items():
        if not isinstance(node, dict):
            continue
        target = node.get("_target_")
        if isinstance(target, str):
            module, _, name = target.rpartition(".")
            if module in MOVED_MODULES:
                node["_target_"] = f"{MOVED_MODULES[module]}.{name}"
                notes.append(f"{section}._target_: {target} -> {node['_target_']}")
        for sec, cls, old, new in RENAMED_KEYS:
            if section == sec and str(node.get("_target_", "")).endswith(f".{cls}") and old in node:
                node[new] = node.pop(old)
                notes.append(f"{section}.{old} -> {section}.{new}")
    return notes

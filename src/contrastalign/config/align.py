"""Schemas of the ``align/`` group, generated from the stages in ``models/align/``: ``none``
(the told calibration), ``edges`` (``EdgeAlign``: ``EdgeAligner``'s arguments plus
``run_in_training``) and ``contrastive`` (``ContrastiveAlign``: ``ContrastiveAligner``'s
arguments plus ``run_in_training``). docs/methods.md, "Sensor-level alignment"."""

from __future__ import annotations

from hydra.core.config_store import ConfigStore

from contrastalign.config.builds import builds
from contrastalign.models.align.contrastive import ContrastiveAlign, ContrastiveAligner
from contrastalign.models.align.edges import EdgeAligner
from contrastalign.models.align.stage import EdgeAlign, NoAlign

NoAlignConfig = builds(NoAlign)
EdgeAlignConfig = builds(EdgeAlign, also=(EdgeAligner,))
ContrastiveAlignConfig = builds(ContrastiveAlign, also=(ContrastiveAligner,))

_OPTIONS = {"none": NoAlignConfig, "edges": EdgeAlignConfig, "contrastive": ContrastiveAlignConfig}


def register(cs: ConfigStore) -> None:
    for option, schema in _OPTIONS.items():
        cs.store(group="align", name=f"{option}_schema", node=schema)

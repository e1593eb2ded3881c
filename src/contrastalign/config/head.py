"""Schemas of the ``head/`` group (``transfusion``, ``centerpoint``) and of a head's ``decoder``,
generated from the constructors in ``models/heads/``. ``in_channels`` comes from the fusion."""

from __future__ import annotations

from hydra.core.config_store import ConfigStore

from contrastalign.config.builds import builds
from contrastalign.models.heads.bev_decoder import BEVDecoder
from contrastalign.models.heads.centerpoint import CenterPointHead
from contrastalign.models.heads.transfusion import TransFusionHead

# A head's ``decoder`` is the keyword arguments of a BEVDecoder (or null: no decoder).
BEVDecoderConfig = builds(BEVDecoder, name="BEVDecoderConfig", exclude=("in_channels",), with_target=False)
_DECODER = {"decoder": BEVDecoderConfig | None}
TransFusionHeadConfig = builds(
    TransFusionHead, name="TransFusionHeadConfig", exclude=("in_channels",), types_=_DECODER
)
CenterPointHeadConfig = builds(
    CenterPointHead, name="CenterPointHeadConfig", exclude=("in_channels",), types_=_DECODER
)


def register(cs: ConfigStore) -> None:
    cs.store(group="head", name="transfusion_schema", node=TransFusionHeadConfig)
    cs.store(group="head", name="centerpoint_schema", node=CenterPointHeadConfig)

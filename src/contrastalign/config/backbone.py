"""Schemas of the ``backbone/`` group (the image encoder: trunk + GeneralizedLSSFPN), generated
from ``ImageEncoder``'s constructor and, for the options with trunk parameters, the trunk's
(``models/camera/``). Defaults and their sources live there."""

from __future__ import annotations

from hydra.core.config_store import ConfigStore

from contrastalign.config.builds import builds
from contrastalign.models.camera.backbones import SwinTransformer, TinyResNet
from contrastalign.models.camera.encoder import ImageEncoder

# resnet18 / resnet50: the encoder's own parameters (the ResNets take none).
BackboneConfig = builds(ImageEncoder, name="BackboneConfig")
TinyBackboneConfig = builds(
    ImageEncoder, name="TinyBackboneConfig", also=(TinyResNet,), bases=(BackboneConfig,)
)
SwinTBackboneConfig = builds(
    ImageEncoder, name="SwinTBackboneConfig", also=(SwinTransformer,), bases=(BackboneConfig,)
)


def register(cs: ConfigStore) -> None:
    cs.store(group="backbone", name="tiny_schema", node=TinyBackboneConfig)
    cs.store(group="backbone", name="resnet18_schema", node=BackboneConfig)
    cs.store(group="backbone", name="resnet50_schema", node=BackboneConfig)
    cs.store(group="backbone", name="swin_t_schema", node=SwinTBackboneConfig)

"""The embedded synthetic multi-sensor world (the project's default data). See docs/data.md.

``SyntheticSource(cfg, split)`` is the entry point; ``SyntheticWorld`` renders scenes at any
time and exposes the lower-level buffers (LiDAR hit primitives, camera object ids) for tests.
"""

from contrastalign.data.synthetic.rig import Rig, load_rig
from contrastalign.data.synthetic.scene import Scene
from contrastalign.data.synthetic.source import GENERATOR_VERSION, SyntheticSource
from contrastalign.data.synthetic.world import FrameRender, GroundTruth, SyntheticWorld

__all__ = [
    "SyntheticSource",
    "SyntheticWorld",
    "FrameRender",
    "GroundTruth",
    "Scene",
    "Rig",
    "load_rig",
    "GENERATOR_VERSION",
]

"""contrastalign: LiDAR-camera BEV fusion 3D detection that stays robust under sensor misalignment.

The Python API (``contrastalign.api``), imported on first use so that ``import
contrastalign.evaluation`` needs no torch (tools/parity runs it beside nuscenes-devkit):

    from contrastalign import estimate_alignment, load_detector
    det = load_detector("outputs/.../checkpoints/last.pt")
    out = det.predict(samples)
    est = estimate_alignment(samples[0])    # the calibration estimated from the sample's own data
"""

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "load_detector",
    "Detector",
    "Prediction",
    "estimate_alignment",
    "score_results",
    "write_results",
]

_LAZY = {
    "load_detector": "contrastalign.api",
    "Detector": "contrastalign.api",
    "Prediction": "contrastalign.api",
    "estimate_alignment": "contrastalign.api",
    "score_results": "contrastalign.engine.score",
    "write_results": "contrastalign.evaluation.nuscenes_results",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'contrastalign' has no attribute {name!r}")

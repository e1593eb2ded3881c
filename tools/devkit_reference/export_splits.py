"""Write ``src/contrastalign/data/nuscenes_splits.json`` from nuscenes-devkit's official split lists.

Run in the devkit venv (outside the repo; the devkit pins numpy<2)::

    python3 -m venv /tmp/devkit-venv
    /tmp/devkit-venv/bin/pip install nuscenes-devkit==1.2.0 "opencv-python-headless<4.12"
    /tmp/devkit-venv/bin/python tools/devkit_reference/export_splits.py

The scene lists are data (which scene belongs to which split), stored with attribution.
"""

from __future__ import annotations

import json
from importlib.metadata import version
from pathlib import Path

from nuscenes.utils import splits

OUT = Path(__file__).resolve().parents[2] / "src" / "contrastalign" / "data" / "nuscenes_splits.json"
NAMES = ("train", "val", "test", "mini_train", "mini_val")


def main() -> None:
    data = {
        "source": (
            f"nuscenes-devkit {version('nuscenes-devkit')}, python-sdk/nuscenes/utils/splits.py "
            "(https://github.com/nutonomy/nuscenes-devkit, Apache-2.0; (c) Motional). "
            "Written by tools/devkit_reference/export_splits.py."
        ),
        "splits": {name: list(getattr(splits, name)) for name in NAMES},
    }
    OUT.write_text(json.dumps(data, indent=1) + "\n")
    print(OUT, {k: len(v) for k, v in data["splits"].items()})


if __name__ == "__main__":
    main()

#!/usr/bin/env bash
# make parity: our NumPy nuScenes metric against nuscenes-devkit 1.2.0, in its own venv.
# The devkit pins numpy<2 (the main venv needs numpy>=2 for rerun), so it lives in .venv-devkit
# (gitignored), built on first use and reused while it imports and has the pinned version.
#   bash tools/parity/run.sh [--seeds N] [--tol T]      (arguments go to compare.py)
#   PYTHON=python3.11 bash tools/parity/run.sh          (interpreter for building the venv)
set -euo pipefail
cd "$(dirname "$0")/../.."

VENV="${DEVKIT_VENV:-.venv-devkit}"
PYTHON="${PYTHON:-python3}"
DEVKIT_PIN="nuscenes-devkit==1.2.0"
# opencv-python-headless 4.12 needs numpy>=2, which the devkit refuses.
OPENCV_PIN="opencv-python-headless<4.12"

venv_ok() {
    [ -x "$VENV/bin/python" ] && "$VENV/bin/python" - <<'PY' >/dev/null 2>&1
import importlib.metadata as md
assert md.version("nuscenes-devkit") == "1.2.0"
import numpy, cv2  # noqa: F401
from nuscenes.eval.detection.evaluate import DetectionEval  # noqa: F401
PY
}

if ! venv_ok; then
    echo "parity: building $VENV with $DEVKIT_PIN (one-off, under a minute)"
    rm -rf "$VENV"
    if ! "$PYTHON" -m venv "$VENV"; then
        echo "parity: '$PYTHON -m venv' failed; install the venv module (e.g. apt-get install python3-venv)" >&2
        exit 2
    fi
    PIP=("$VENV/bin/python" -m pip install --quiet --disable-pip-version-check)
    # The tested versions first; if this platform cannot meet them, let pip resolve freely.
    if ! "${PIP[@]}" -c tools/parity/constraints.txt "$DEVKIT_PIN" "$OPENCV_PIN"; then
        echo "parity: the pinned set in tools/parity/constraints.txt did not install; retrying unpinned" >&2
        "${PIP[@]}" "$DEVKIT_PIN" "$OPENCV_PIN"
    fi
    if ! venv_ok; then
        echo "parity: $VENV was built but cannot import nuscenes-devkit 1.2.0; see the pip output above" >&2
        exit 2
    fi
fi

export MPLBACKEND=Agg
# Results files written by this library (its own venv, with torch) for the devkit's DetectionEval
# to score: needs the real frames of nuscenes-mini2 and the main venv (make install).
MAIN_PY="${MAIN_PY:-.venv/bin/python}"
MINI2="${CONTRASTALIGN_NUSC_MINI2:-../shared/data/nuscenes-mini2}"
EXTRA=()
if [ -d "$MINI2/v1.0-mini" ] && [ -x "$MAIN_PY" ]; then
    RESULTS_DIR="$(mktemp -d)"
    trap 'rm -rf "$RESULTS_DIR"' EXIT
    "$MAIN_PY" tools/parity/write_results.py --mini2 "$MINI2" --out "$RESULTS_DIR" >/dev/null
    EXTRA=(--results-dir "$RESULTS_DIR")
else
    echo "parity: results-file check skipped (needs $MINI2 and $MAIN_PY)"
fi
"$VENV/bin/python" tools/parity/compare.py "${EXTRA[@]}" "$@"

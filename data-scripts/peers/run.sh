#!/usr/bin/env bash
# Run the classical registration peers (SIFT + RANSAC, FPFH + RANSAC + ICP, Open3D RGB-D
# odometry, identity) on one sequence. Creates its own virtual environment on first use:
#   $XDG_CACHE_HOME/anchorreg/peers-venv (or ~/.cache/anchorreg/peers-venv),
# or the directory in $PEERS_VENV. All arguments go to `python -m peers`, e.g.
#   data-scripts/peers/run.sh data/samples/sun3d-office-fragment --out out/peers/sun3d --gap 20
#   data-scripts/peers/run.sh --test        # the self-checks (tests/)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${PEERS_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/anchorreg/peers-venv}"
packages=(numpy pillow opencv-python-headless open3d)

# Open3D's wheel links against these system libraries.
missing=()
libs="$(ldconfig -p 2>/dev/null || true)"
for lib in libusb-1.0.so.0 libGL.so.1; do
    if [[ "$libs" != *"$lib"* ]]; then missing+=("$lib"); fi
done
if ((${#missing[@]})); then
    echo "missing system libraries: ${missing[*]} (needed by open3d); install them with" >&2
    echo "  sudo apt-get update && sudo apt-get install -y libusb-1.0-0 libgl1" >&2
    exit 1
fi

if [[ ! -x "$venv/bin/python" ]]; then
    python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c "import numpy, PIL, cv2, open3d" 2>/dev/null; then
    "$venv/bin/python" -m pip install --quiet --upgrade pip
    "$venv/bin/python" -m pip install --quiet "${packages[@]}"
fi

export PYTHONPATH="$here${PYTHONPATH:+:$PYTHONPATH}"
if [[ "${1:-}" == "--test" ]]; then
    shift
    exec "$venv/bin/python" -m unittest discover -s "$here/tests" -t "$here" "$@"
fi
exec "$venv/bin/python" -m peers "$@"

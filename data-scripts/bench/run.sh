#!/usr/bin/env bash
# The Python peers of the Sinkhorn bench (PyTorch running SuperGlue's code, POT's
# exp-domain Sinkhorn), as children of `crates/network/benches/sinkhorn_vs_libtorch.rs`.
# Creates its own virtual environment with numpy and POT on first use:
#   $XDG_CACHE_HOME/anchorreg/bench-venv (or ~/.cache/anchorreg/bench-venv),
# or the directory in $BENCH_VENV. PyTorch is the libtorch install that `cargo xtask`
# points tch at ($LIBTORCH is its `torch` package directory), so both sides run the same
# libtorch. All arguments go to sinkhorn_peers.py.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${BENCH_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/anchorreg/bench-venv}"
packages=(numpy POT)

if [[ ! -x "$venv/bin/python" ]]; then
    python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c "import numpy, ot" 2>/dev/null; then
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "${packages[@]}"
fi
if [[ -n "${LIBTORCH:-}" ]]; then
    export PYTHONPATH="$(dirname "$LIBTORCH")${PYTHONPATH:+:$PYTHONPATH}"
fi
exec "$venv/bin/python" "$here/sinkhorn_peers.py" "$@"

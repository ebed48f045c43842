#!/usr/bin/env bash
# Creates (or completes) the Python venv that the peer scripts run in: .venv-peer at the
# repository root, with numpy and filterpy (scripts/compare_state_peer.py), scipy
# (scripts/compare_fusion_scipy.py), scikit-image (scripts/compare_egress_mcp.py) and
# opencv-python-headless (scripts/compare_flow_opencv.py, `pinpoint bench flow`).
#
# Idempotent and quiet: a venv that already imports them all is left as it is and
# nothing is printed. Packages come from the configured package index (PIP_FIND_LINKS, e.g.
# /opt/wheels, is honoured when set). Not needed by the test suite or CI.
#
# Usage: scripts/peer-venv.sh [--upgrade]
#   --upgrade   reinstall numpy, filterpy, scipy, scikit-image and opencv-python-headless
#               at their newest versions.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$repo/.venv-peer"
python="${PYTHON:-python3}"
packages=(numpy filterpy scipy scikit-image opencv-python-headless)

upgrade=0
for arg in "$@"; do
    case "$arg" in
        --upgrade) upgrade=1 ;;
        -h | --help)
            sed -n '2,13p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
            exit 0
            ;;
        *)
            echo "peer-venv.sh: unknown argument '$arg' (try --help)" >&2
            exit 2
            ;;
    esac
done

if ! command -v "$python" > /dev/null 2>&1; then
    echo "peer-venv.sh: $python not found; install Python 3 (with its venv module)" >&2
    exit 1
fi

if [ ! -x "$venv/bin/python" ]; then
    rm -rf "$venv"
    if ! "$python" -m venv "$venv" > /dev/null; then
        echo "peer-venv.sh: '$python -m venv' failed (on Debian: apt-get install python3-venv)" >&2
        rm -rf "$venv"
        exit 1
    fi
fi

if [ "$upgrade" = 0 ] && "$venv/bin/python" -c 'import numpy, filterpy.kalman, scipy.sparse.linalg, skimage.graph, cv2' > /dev/null 2>&1; then
    exit 0
fi

pip_args=(install --quiet --disable-pip-version-check)
[ "$upgrade" = 1 ] && pip_args+=(--upgrade)
if ! "$venv/bin/python" -m pip "${pip_args[@]}" "${packages[@]}"; then
    echo "peer-venv.sh: installing ${packages[*]} into $venv failed (see pip's message above)" >&2
    exit 1
fi
if ! "$venv/bin/python" -c 'import numpy, filterpy.kalman, scipy.sparse.linalg, skimage.graph, cv2' > /dev/null 2>&1; then
    echo "peer-venv.sh: $venv still cannot import numpy, filterpy.kalman, scipy.sparse.linalg, skimage.graph and cv2" >&2
    exit 1
fi

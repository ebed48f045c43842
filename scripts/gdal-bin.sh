#!/usr/bin/env bash
# Makes sure `gdaldem` (Debian's gdal-bin) is installed, for scripts/compare_slope_gdaldem.py.
#
# Idempotent and quiet: when gdaldem is already on PATH nothing is done and nothing is printed.
# Otherwise installs gdal-bin with apt-get (running `apt-get update` first when the package is
# not known yet), says so, and checks that gdaldem then runs. Needs root (or sudo). Not needed
# by the test suite or CI.
#
# Usage: scripts/gdal-bin.sh
set -euo pipefail

for arg in "$@"; do
    case "$arg" in
        -h | --help)
            sed -n '2,8p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
            exit 0
            ;;
        *)
            echo "gdal-bin.sh: unknown argument '$arg' (try --help)" >&2
            exit 2
            ;;
    esac
done

if command -v gdaldem > /dev/null 2>&1; then
    exit 0
fi

if ! command -v apt-get > /dev/null 2>&1; then
    echo "gdal-bin.sh: gdaldem is not installed and there is no apt-get here;" \
        "install GDAL's command-line tools (gdal-bin) by hand" >&2
    exit 1
fi

sudo=()
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo > /dev/null 2>&1; then
        sudo=(sudo)
    else
        echo "gdal-bin.sh: installing gdal-bin needs root, and sudo is not available;" \
            "run 'apt-get install -y gdal-bin' as root" >&2
        exit 1
    fi
fi

export DEBIAN_FRONTEND=noninteractive
echo "gdal-bin.sh: gdaldem not found; installing Debian's gdal-bin with apt-get" >&2
if ! apt-cache show gdal-bin > /dev/null 2>&1; then
    if ! "${sudo[@]}" apt-get update -q >&2; then
        echo "gdal-bin.sh: 'apt-get update' failed; check the network and the apt sources" >&2
        exit 1
    fi
fi
if ! "${sudo[@]}" apt-get install -y -q --no-install-recommends gdal-bin >&2; then
    echo "gdal-bin.sh: 'apt-get install -y gdal-bin' failed (see above)" >&2
    exit 1
fi
# (gdaldem --version prints the version but exits 1 in GDAL 3.6; gdalinfo's exits 0.)
if ! command -v gdaldem > /dev/null 2>&1 || ! version="$(gdalinfo --version 2>&1)"; then
    echo "gdal-bin.sh: gdal-bin is installed but gdaldem / gdalinfo do not run" >&2
    exit 1
fi
echo "gdal-bin.sh: installed gdal-bin ($version)" >&2

#!/usr/bin/env bash
# Makes sure Debian's headless-capable Chromium and its WebDriver (packages chromium and
# chromium-driver: /usr/bin/chromium, /usr/bin/chromedriver) are installed, with a font, for
# the dashboard test (tests/tests/dashboard.rs), which skips without them.
#
# Idempotent and quiet: when both binaries are already there nothing is done and nothing is
# printed. Otherwise installs them with apt-get (running `apt-get update` first when the
# packages are not known yet), says so, and checks that both then run. Needs root (or sudo).
#
# Usage: scripts/chromium.sh
set -euo pipefail

for arg in "$@"; do
    case "$arg" in
        -h | --help)
            sed -n '2,9p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
            exit 0
            ;;
        *)
            echo "chromium.sh: unknown argument '$arg' (try --help)" >&2
            exit 2
            ;;
    esac
done

if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
    exit 0
fi

if ! command -v apt-get > /dev/null 2>&1; then
    echo "chromium.sh: chromium / chromedriver are not installed and there is no apt-get here;" \
        "install Chromium and its ChromeDriver by hand" >&2
    exit 1
fi

sudo=()
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo > /dev/null 2>&1; then
        sudo=(sudo)
    else
        echo "chromium.sh: installing chromium needs root, and sudo is not available;" \
            "run 'apt-get install -y chromium chromium-driver' as root" >&2
        exit 1
    fi
fi

# Without the recommends (printer tools, notification daemon, ...), but with a font so that
# the page's text renders.
packages=(chromium chromium-driver fonts-dejavu-core)
export DEBIAN_FRONTEND=noninteractive
echo "chromium.sh: installing Debian's ${packages[*]} with apt-get" >&2
if ! apt-cache show chromium-driver > /dev/null 2>&1; then
    if ! "${sudo[@]}" apt-get update -qq >&2; then
        echo "chromium.sh: 'apt-get update' failed; check the network and the apt sources" >&2
        exit 1
    fi
fi
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
if ! "${sudo[@]}" apt-get install -y -qq --no-install-recommends "${packages[@]}" > "$log" 2>&1; then
    cat "$log" >&2
    echo "chromium.sh: 'apt-get install -y ${packages[*]}' failed (see above)" >&2
    exit 1
fi
if ! version="$(/usr/bin/chromium --version 2>/dev/null)" \
    || ! driver="$(/usr/bin/chromedriver --version 2>/dev/null)"; then
    echo "chromium.sh: chromium is installed but /usr/bin/chromium or /usr/bin/chromedriver does not run" >&2
    exit 1
fi
echo "chromium.sh: installed ${version}; ${driver}" >&2

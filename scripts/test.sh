#!/usr/bin/env bash
# Run the whole test suite on a fresh machine: installs LIGGGHTS (Debian package
# `liggghts`) when it is missing, so that the DEM end-to-end test runs instead of skipping.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v liggghts >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ]; then
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq liggghts >/dev/null
    else
        sudo apt-get update -qq
        sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq liggghts >/dev/null
    fi
fi
export DEROM_REQUIRE_LIGGGHTS=1
cargo test --workspace "$@"

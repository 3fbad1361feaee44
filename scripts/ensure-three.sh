#!/usr/bin/env bash
# The viewer's 3D tab imports three.js, which the service serves from node_modules/three (package.json pins
# it, package-lock.json pins its digest). Install it from the npm registry when it is missing or another
# version; install npm from Debian first when this is root and npm is missing. Never fails the build: without
# three the service still runs, and the 3D tab says how to install it.
set -euo pipefail
cd "$(dirname "$0")/.."
wanted=$(sed -n 's/.*"three": "\([^"]*\)".*/\1/p' package.json | head -n 1)
if [ -f node_modules/three/package.json ] && grep -q "\"version\": \"$wanted\"" node_modules/three/package.json; then
    exit 0
fi
if ! command -v npm >/dev/null 2>&1; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "npm is missing and this is not root: run 'sudo apt-get install -y npm' then 'npm ci'; the 3D view stays off" >&2
        exit 0
    fi
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq && apt-get install -y -qq npm >/dev/null || {
        echo "could not install npm; the 3D view stays off until 'npm ci' runs" >&2
        exit 0
    }
fi
# --ignore-scripts: three has no install scripts, and nothing else may run; ci: exactly the lock file's tarball.
npm ci --ignore-scripts --no-audit --no-fund --loglevel=error || echo "npm ci failed; the 3D view stays off" >&2

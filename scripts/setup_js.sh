#!/usr/bin/env bash
# Installs the JavaScript tools of the 3D Tiles tests (tests/pipelines/test_tileset.py): the Khronos glTF validator
# and a real 3D Tiles client (3d-tiles-renderer on three.js), pinned in tools/js/package.json and
# tools/js/package-lock.json, into tools/js/node_modules (git ignores it). Node.js and npm come from Debian's
# packages where none is on the PATH. Idempotent: a second run only checks; `npm ci` runs again only when
# node_modules is missing or older than package-lock.json.
# Needs root (or sudo) and apt-get when node is missing, and the npm registry; elsewhere it says so and exits 1
# (the validator and client tests are then skipped with their reason).
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
  bash scripts/apt_install.sh "the 3D Tiles tests need Node.js and npm" nodejs npm
  { command -v node >/dev/null 2>&1 && command -v npm >/dev/null 2>&1; } \
    || { echo "setup: node or npm is still missing after apt-get" >&2; exit 1; }
fi

tools=tools/js
if [ ! -d "$tools/node_modules" ] || [ "$tools/package-lock.json" -nt "$tools/node_modules" ]; then
  echo "setup: installing the JavaScript test tools in $tools (npm ci)" >&2
  (cd "$tools" && npm ci --no-audit --no-fund --loglevel=error >/dev/null)
  touch "$tools/node_modules"  # npm ci keeps the folder's old time where it only replaces what is inside
fi

#!/usr/bin/env bash
# Installs a headless-capable browser for the report-page test (tests/test_report_page.py): Debian's
# `chromium` package, where no `chromium` is on the PATH. Idempotent: a second run only checks.
# Needs root (or sudo) and apt-get; elsewhere it says so and exits 1 (the test then skips with its reason).
set -euo pipefail

if command -v chromium >/dev/null 2>&1; then
  exit 0
fi
cd "$(dirname "$0")/.."
bash scripts/apt_install.sh "the report-page test needs a browser" chromium
command -v chromium >/dev/null 2>&1 || { echo "setup: chromium is still missing after apt-get" >&2; exit 1; }

#!/usr/bin/env bash
# Installs a headless-capable browser for the report-page test (tests/test_report_page.py): Debian's
# `chromium` package, where no `chromium` is on the PATH. Idempotent: a second run only checks.
# Needs root (or sudo) and apt-get; elsewhere it says so and exits 1 (the test then skips with its reason).
set -euo pipefail

if command -v chromium >/dev/null 2>&1; then
  exit 0
fi
echo "setup: the report-page test needs a browser; installing Debian's chromium with apt-get" >&2
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  SUDO=()
elif command -v apt-get >/dev/null 2>&1 && command -v sudo >/dev/null 2>&1; then
  SUDO=(sudo)
else
  echo "setup: cannot install chromium here (no apt-get or no root); install it with your system's package" >&2
  echo "       manager to run the browser test (it is skipped without one)." >&2
  exit 1
fi
"${SUDO[@]}" apt-get update -qq >/dev/null
"${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null
command -v chromium >/dev/null 2>&1 || { echo "setup: chromium is still missing after apt-get" >&2; exit 1; }

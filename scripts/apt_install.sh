#!/usr/bin/env bash
# apt_install.sh WHAT PACKAGE...: installs Debian packages with apt-get, as root or through sudo; WHAT says what they
# are for. Without apt-get or root it says so and exits 1 (the callers say what is then skipped).
set -euo pipefail
what=$1
shift
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  SUDO=()
elif command -v apt-get >/dev/null 2>&1 && command -v sudo >/dev/null 2>&1; then
  SUDO=(sudo)
else
  echo "setup: cannot install $* here (no apt-get or no root); install them with your system's package manager" >&2
  echo "       ($what)." >&2
  exit 1
fi
echo "setup: $what: installing Debian's $* with apt-get" >&2
"${SUDO[@]}" apt-get update -qq >/dev/null
"${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@" >/dev/null

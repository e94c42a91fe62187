#!/usr/bin/env bash
# Installs what this project needs and is missing: the system library Open3D links
# against (libusb-1.0-0) and the Python package with its dependencies.
# Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."

# grep reads the whole list (no -q): with pipefail, an early exit would SIGPIPE ldconfig and fail the test
have_libusb() { ldconfig -p 2>/dev/null | grep 'libusb-1.0.so.0' >/dev/null; }

if ! have_libusb; then
  bash scripts/apt_install.sh "Open3D needs the system library libusb-1.0-0" libusb-1.0-0 libgomp1
  have_libusb || { echo "setup: libusb-1.0-0 is still missing after apt-get" >&2; exit 1; }
fi

stamp=.setup-stamp
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup: installing the Python package and its dependencies (pip)" >&2
  python -m pip install -q -e ".[test]"
  # The CGAL baselines are optional: a machine where the wheel does not install still works.
  python -m pip install -q "cgal>=6.0" >/dev/null 2>&1 \
    || echo "setup: the optional 'cgal' package did not install; CGAL baselines will be skipped" >&2
  touch "$stamp"
fi
# Chromium (Debian's package) runs the report page's browser test; without it that test is skipped.
bash scripts/setup_browser.sh || echo "setup: chromium did not install; the report page's browser test will be skipped" >&2
bash scripts/setup_js.sh || echo "setup: the JavaScript test tools did not install; the 3D Tiles client tests will be skipped" >&2
python -c "import open3d, torch, trimesh" \
  || { echo "setup: the Python dependencies do not import; see the error above" >&2; exit 1; }

#!/usr/bin/env bash
# Installs everything hannes-imitation and its tests need on a fresh Debian machine:
#   system        Mesa EGL / OSMesa for headless MuJoCo rendering (apt-get, when missing)
#   .venv/        the project (editable) with its dev tools and the policy's (torch, diffusers)
#   .venv-zarr2/  zarr-python 2.x alone, used by the tests to prove the stores the project
#                 writes open with the authors' zarr version (and vice versa)
# Safe to run again; it only adds what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}

# Headless rendering for the MuJoCo simulation: EGL through Mesa's software renderer (and OSMesa
# as the alternative). Installed when missing and apt-get is usable (as root, as in CI).
# Headless Chromium renders the HTML dataset report in its test.
SYSTEM_PACKAGES="libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 chromium chromium-driver"
missing=$(for p in $SYSTEM_PACKAGES; do dpkg -s "$p" >/dev/null 2>&1 || echo "$p"; done)
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq && apt-get install -y -qq $missing >/dev/null
  else
    echo "please install these system packages first: $missing" >&2
    exit 1
  fi
fi

if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
# torch first, pinned: the build on this machine's disk (a later range would pull a multi-GB one).
.venv/bin/python -m pip install --quiet torch==2.14.1 torchvision==0.29.1
.venv/bin/python -m pip install --quiet -e ".[dev,policy,interop]"

if [ ! -x .venv-zarr2/bin/python ]; then
  "$PYTHON" -m venv .venv-zarr2
fi
.venv-zarr2/bin/python -m pip install --quiet "zarr>=2.16,<3" numpy
echo "setup done: .venv (project) and .venv-zarr2 (zarr-python 2 for compatibility tests)"

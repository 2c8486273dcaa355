#!/usr/bin/env bash
# Installs everything hannes-imitation and its tests need on a fresh Debian machine:
#   .venv/        the project (editable) with its dev tools
#   .venv-zarr2/  zarr-python 2.x alone, used by the tests to prove the stores the project
#                 writes open with the authors' zarr version (and vice versa)
# Safe to run again; it only adds what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}

if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e ".[dev]"

if [ ! -x .venv-zarr2/bin/python ]; then
  "$PYTHON" -m venv .venv-zarr2
fi
.venv-zarr2/bin/python -m pip install --quiet "zarr>=2.16,<3" numpy
echo "setup done: .venv (project) and .venv-zarr2 (zarr-python 2 for compatibility tests)"

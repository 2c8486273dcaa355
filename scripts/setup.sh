#!/usr/bin/env bash
# Installs everything hannes-imitation and its tests need on a fresh Debian machine:
#   system        Mesa EGL / OSMesa for headless MuJoCo rendering (apt-get, when missing)
#   .venv/        the project (editable) with its dev tools and the policy's (torch, diffusers)
#   .venv-zarr2/  zarr-python 2.x alone, used by the tests to prove the stores the project
#                 writes open with the authors' zarr version (and vice versa)
#   .venv-lerobot/ LeRobot (its dataset code) alone, used by the tests to prove LeRobot reads
#                 our exports and that datasets LeRobot writes import here
# Safe to run again; it only adds what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}

# Headless rendering for the MuJoCo simulation: EGL through Mesa's software renderer (and OSMesa
# as the alternative). Installed when missing and apt-get is usable (as root, as in CI).
# Headless Chromium renders the HTML dataset report in its test. FFmpeg's shared libraries are
# what torchcodec (LeRobot's video decoder, in .venv-lerobot) loads.
SYSTEM_PACKAGES="libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 chromium chromium-driver ffmpeg"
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

# LeRobot 0.4.4 pins torch<2.11 and torchvision<0.26; the torch on this machine's disk is newer
# (and the pinned one is a multi-GB download). So: the same local torch as .venv, then lerobot
# without its dependencies, then the packages its dataset code (LeRobotDataset: read, write,
# decode with torchcodec) imports, within lerobot's own ranges. Training, robots, hub upload
# (diffusers, wandb, rerun, pynput, pyserial, cmake) are left out: the tests use none of them.
# pip then reports lerobot's unmet pins ("dependency conflicts"): expected, not a failure.
# torchcodec 1.0.0 is the build that matches torch 2.14 and decodes with Debian's FFmpeg.
if [ ! -x .venv-lerobot/bin/python ]; then
  "$PYTHON" -m venv .venv-lerobot
fi
if ! .venv-lerobot/bin/python -c "import lerobot.datasets.lerobot_dataset, torchcodec.decoders" \
  >/dev/null 2>&1; then
  .venv-lerobot/bin/python -m pip install --quiet --upgrade pip
  .venv-lerobot/bin/python -m pip install --quiet torch==2.14.1 torchvision==0.29.1
  .venv-lerobot/bin/python -m pip install --quiet --no-deps lerobot==0.4.4
  .venv-lerobot/bin/python -m pip install --quiet \
    "datasets>=4.0,<5" "huggingface-hub>=0.34.2,<0.36" "av>=15,<16" "draccus==0.10.0" \
    "einops>=0.8,<0.9" "jsonlines>=4,<5" "deepdiff>=7.0.1,<9" "termcolor>=2.4,<4" \
    "imageio>=2.34,<3" "opencv-python-headless>=4.9,<4.13" "gymnasium>=1.1.1,<2" \
    "accelerate>=1.10,<2" "packaging>=24.2,<26" "setuptools>=71,<81" pandas pyarrow \
    torchcodec==1.0.0
fi
echo "setup done: .venv (project), .venv-zarr2 (zarr-python 2) and .venv-lerobot (LeRobot 0.4.4)" \
  "for the compatibility tests"

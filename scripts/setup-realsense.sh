#!/usr/bin/env bash
# Makes the Python that writes the RealSense `.bag` fixtures: a venv under
# .cache/venv-pyrealsense2 with pyrealsense2 (librealsense's own recorder, bundled in the
# wheel) and rosbags (a third-party bag writer, for the lz4/bz2 re-compressed copies).
# pyrealsense2 loads Debian's libusb-1.0-0 at import, so that is installed when missing (CI
# runs as root). pyrealsense2 stays at 2.57: the 2.58 and 2.59 wheels record only ROS 2 .db3
# files. Idempotent and safe to run from several tests at once (one flock); prints the
# venv's python on its last line.
set -euo pipefail
cd "$(dirname "$0")/.."
PYREALSENSE2_VERSION=2.57.7.10387
ROSBAGS_VERSION=0.11.9
venv=.cache/venv-pyrealsense2
mkdir -p .cache
exec 9>.cache/venv-pyrealsense2.lock
flock 9
if ! ldconfig -p | grep -q 'libusb-1.0\.so\.0'; then
  { apt-get install -y -q libusb-1.0-0 || { apt-get update -q && apt-get install -y -q libusb-1.0-0; }; } >&2
fi
stamp="$venv/.installed-$PYREALSENSE2_VERSION-$ROSBAGS_VERSION"
if [ ! -f "$stamp" ]; then
  rm -rf "$venv"
  python3 -m venv "$venv" >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    "pyrealsense2==$PYREALSENSE2_VERSION" "rosbags==$ROSBAGS_VERSION" >&2
  touch "$stamp"
fi
echo "$PWD/$venv/bin/python"

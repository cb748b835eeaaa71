#!/usr/bin/env bash
# Installs the Debian packages changedet needs, only those that are missing; quiet when
# everything is present. Idempotent. Needs root (or sudo) only when something is missing.
set -euo pipefail

packages=(
  build-essential cmake pkg-config
  libopencv-dev libeigen3-dev libflann-dev
  catch2 pybind11-dev python3-dev python3-numpy python3-pytest python3-matplotlib
  python3-pandas python3-tqdm python3-nbclient python3-nbformat python3-ipykernel
  python3-dask python3-distributed
  opencv-doc libonnx-testdata python3-opencv
  librosbag-storage-dev libroscpp-core-dev
  libzstd-dev liblz4-dev libsqlite3-dev python3-lz4
  python3-rosbag python3-sensor-msgs python3-nav-msgs python3-geometry-msgs
)
if [ "${CHANGEDET_WITH_CLANG:-0}" = 1 ]; then
  packages+=(clang libclang-rt-14-dev)
fi

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
[ ${#missing[@]} -eq 0 ] && exit 0

echo "install-deps: installing ${missing[*]}" >&2
SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null

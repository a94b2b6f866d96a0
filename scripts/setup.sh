#!/usr/bin/env bash
# Sets up a fresh Debian machine for lhtwin: the firmware toolchains and emulator from
# Debian's packages, the Python packages from PyPI, and the project itself (which builds
# the firmware's decoder core into the Python binding).  Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES="build-essential cmake ninja-build gcc-arm-none-eabi libnewlib-arm-none-eabi \
qemu-system-arm clang libclang-rt-14-dev valgrind"

missing=""
for p in $APT_PACKAGES; do
  dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
done
if [ -n "$missing" ]; then
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends $missing
fi

python3 -m pip install --upgrade pip >/dev/null
python3 -m pip install -e ".[test]"
echo "setup done: try 'lhtwin --help'"

#!/usr/bin/env bash
# Sets up a fresh Debian machine (Python 3.11) for this project: the Debian packages the tests
# and the firmware need, a virtual environment in .venv, the project and its test tools in it,
# and the firmware built. Safe to run again; it only adds what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(
    mosquitto                      # the MQTT broker the runners and the tests use
    gcc-avr avr-libc binutils-avr  # the Arduino UNO firmware toolchain
    simavr libsimavr-dev libsimavr2 libsimavrparts1 libelf-dev pkg-config  # the AVR emulator
    make gcc libc6-dev openssl     # gcc: the planner's C kernels; openssl: the TLS broker test
    ffmpeg                         # edge serve's stream test: Debian's ffmpeg streams video to loopback UDP
)

PYTHON=${PYTHON:-python3}
# Debian's own Python needs python3-venv for "python3 -m venv" (ensurepip is split off there).
if ! "$PYTHON" -c "import ensurepip" >/dev/null 2>&1; then
    APT_PACKAGES+=(python3-venv)
fi
# The planner's C kernels (flight/_kernels.c) build against Python's headers; Debian's own
# Python ships them in python3-dev.
if [ ! -f "$("$PYTHON" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')/Python.h" ]; then
    APT_PACKAGES+=(python3-dev)
fi

missing=()
for p in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    echo "setup: installing Debian packages: ${missing[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[dev]"

if [ -f firmware/Makefile ]; then
    make -s -C firmware
fi
echo "setup: done (.venv ready)"

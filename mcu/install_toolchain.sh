#!/usr/bin/env bash
# Install the MCU toolchain (arm-none-eabi-gcc, newlib, qemu-system-arm) where we are root and apt exists;
# otherwise say what to install and exit 0, so callers (CI, make mcu) go on and the MCU test skips with the reason.
set -u
PKGS="gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
if command -v arm-none-eabi-gcc >/dev/null && command -v qemu-system-arm >/dev/null; then
    exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    export DEBIAN_FRONTEND=noninteractive
    if apt-get update -qq && apt-get install -y -qq $PKGS >/dev/null; then
        exit 0
    fi
    echo "mcu: apt-get could not install $PKGS; the MCU test will be skipped" >&2
else
    echo "mcu: not root or no apt-get: install $PKGS (Debian/Ubuntu) to build and run the MCU target;" \
         "the MCU test will be skipped" >&2
fi
exit 0

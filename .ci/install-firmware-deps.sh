#!/bin/sh
# Install the AVR toolchain and simavr needed to build the stimulator firmware
# (assets/firmware) and run its simulator tests (tests/device/firmware_sim.rs).
# Non-interactive and idempotent: safe to run repeatedly. Needs root (or sudo).
set -eu
export DEBIAN_FRONTEND=noninteractive
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
$SUDO env DEBIAN_FRONTEND=noninteractive apt-get update
$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y gcc-avr avr-libc simavr libsimavr-dev

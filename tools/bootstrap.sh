#!/usr/bin/env bash
# Install everything twsbr needs on a fresh Debian/Ubuntu machine: the AVR, ARM and
# simavr toolchains and clang for the fuzz targets from apt (when missing) and the Python
# package into .venv/.
# Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

# the fuzz targets (tests/fuzz/): clang-14; libclang-rt-14-dev has the libFuzzer, ASan and UBSan
# runtimes -fsanitize=fuzzer links (libfuzzer-14-dev is not needed: it only ships a standalone
# libFuzzer.a); llvm puts llvm-symbolizer on the PATH for the sanitizers' stack traces
APT_PACKAGES=(gcc make gcc-avr avr-libc binutils-avr simavr libsimavr-dev libsimavrparts1
              libelf-dev avrdude gcc-arm-none-eabi libnewlib-arm-none-eabi
              clang-14 libclang-rt-14-dev llvm
              arduino-core-avr arduino-mk)  # the last two: the Arduino export's compile test (docs/board.md)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  echo "bootstrap: apt-get install ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.twsbr-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e '.[test]'
  touch "$stamp"
fi

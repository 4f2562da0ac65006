#!/usr/bin/env bash
# The system packages that `make test` needs besides gcc and python3 (Debian 12 names), installed with
# apt-get when one is missing: as root directly, otherwise through `sudo -n` when that works; else the
# apt-get command is printed and the exit status is 1. `--check` only lists what is missing (exit 1 if any).
#   gcc-arm-none-eabi, libnewlib-arm-none-eabi   Cortex-M builds (tests/test_target.py, test_firmware.py, ...)
#   qemu-system-arm                              running those images
#   clang, libclang-rt-14-dev                    libFuzzer and the sanitizers (tests/test_fuzz*.py)
#   cppcheck                                     the static check (tests/test_static_cppcheck.py)
#   cmake                                        the drop-in library's CMake build (tests/test_dropin.py)
set -euo pipefail

need=()
command -v arm-none-eabi-gcc >/dev/null || need+=(gcc-arm-none-eabi)
[ -f /usr/lib/arm-none-eabi/lib/thumb/v7-m/nofp/libc_nano.a ] || need+=(libnewlib-arm-none-eabi)
command -v qemu-system-arm >/dev/null || need+=(qemu-system-arm)
command -v clang >/dev/null || need+=(clang)
[ -n "$(ls /usr/lib/llvm-*/lib/clang/*/lib/linux/libclang_rt.fuzzer-x86_64.a 2>/dev/null)" ] || need+=(libclang-rt-14-dev)
command -v cppcheck >/dev/null || need+=(cppcheck)
command -v cmake >/dev/null || need+=(cmake)

if [ ${#need[@]} -eq 0 ]; then
  exit 0
fi
cmd=(apt-get install -y -qq --no-install-recommends "${need[@]}")
if [ "${1:-}" = "--check" ]; then
  echo "sysdeps: missing ${need[*]} (make sysdeps installs them)" >&2
  exit 1
fi
echo "sysdeps: installing ${need[*]}"
if [ "$(id -u)" -eq 0 ]; then
  sudo=()
elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
  sudo=(sudo -n)
else
  echo "sysdeps: ${need[*]} missing and not root: run  sudo apt-get update && sudo ${cmd[*]}" >&2
  exit 1
fi
export DEBIAN_FRONTEND=noninteractive
"${sudo[@]}" apt-get update -qq
"${sudo[@]}" env DEBIAN_FRONTEND=noninteractive "${cmd[@]}" >/dev/null

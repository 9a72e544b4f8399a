#!/usr/bin/env bash
# Refuse early, with the fix, on a machine the ROS 2 Jazzy wheels do not support.
set -euo pipefail
python=${1:-python3}

fail() { echo "psr_ros setup: $1" >&2; echo "  fix: $2" >&2; exit 1; }

command -v "$python" >/dev/null 2>&1 \
  || fail "no '$python' on PATH" "install CPython 3.11, or run: make setup PYTHON=/path/to/python3.11"
version=$("$python" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
[ "$version" = "3.11" ] \
  || fail "'$python' is Python $version; the ROS 2 Jazzy wheels are built for CPython 3.11 only" \
          "install CPython 3.11 and run: make setup PYTHON=/path/to/python3.11"
"$python" -c 'import venv, ensurepip' 2>/dev/null \
  || fail "'$python' lacks the venv/ensurepip modules" "install your distribution's python3.11-venv package"
[ "$(uname -s)" = "Linux" ] && [ "$(uname -m)" = "x86_64" ] \
  || fail "platform $(uname -s)/$(uname -m) is unsupported; the wheels are manylinux_2_28 x86_64" \
          "use a Linux x86_64 machine, or a real ROS 2 Jazzy install with colcon (see README)"
glibc=$(getconf GNU_LIBC_VERSION 2>/dev/null | awk '{print $2}')
glibc=${glibc:-0.0}
[ "$(printf '%s\n2.28\n' "$glibc" | sort -V | head -n1)" = "2.28" ] \
  || fail "glibc $glibc is older than 2.28 (manylinux_2_28)" "use a newer Linux distribution"
for tool in cmake make cc c++; do
  command -v "$tool" >/dev/null 2>&1 \
    || fail "'$tool' is missing; it builds the psr_interfaces messages" \
            "install it (Debian/Ubuntu: apt-get install cmake build-essential)"
done

#!/usr/bin/env bash
# Build msg_defs/psr_interfaces with its own CMakeLists (the route colcon takes on a real ROS 2
# install) against the ROS 2 wheels in a venv, and install it into that venv's prefix: the
# libraries land in <venv>/lib (on the wheels' library path), the Python package in
# site-packages and the package in the venv's ament index.
set -euo pipefail
venv=$(cd "${1:?usage: build_interfaces.sh VENV BUILD_DIR}" && pwd)
build=${2:?usage: build_interfaces.sh VENV BUILD_DIR}
source_dir=$(cd "$(dirname "$0")/../msg_defs/psr_interfaces" && pwd)

mkdir -p "$build"
export AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv"
cmake -S "$source_dir" -B "$build" -DCMAKE_INSTALL_PREFIX="$venv" \
  -DPython3_EXECUTABLE="$venv/bin/python" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release \
  > "$build/configure.log" 2>&1 || { tail -n 40 "$build/configure.log" >&2; exit 1; }
cmake --build "$build" -j "$(nproc)" > "$build/build.log" 2>&1 \
  || { grep -E -m 20 'error|Error' "$build/build.log" >&2; exit 1; }
cmake --install "$build" > "$build/install.log" 2>&1 || { tail -n 20 "$build/install.log" >&2; exit 1; }

#!/usr/bin/env bash
# Installs everything the project needs on a fresh Debian machine (idempotent: skips what is present).
#   system: lavapipe (software Vulkan) for the wgpu backend, Xvfb for the app's screenshot test, node/npm for the
#           Khronos glTF validator, Blender for the import check; Rust toolchain components; Python: torch, numpy, safetensors, matplotlib, pytest.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
dpkg -s mesa-vulkan-drivers >/dev/null 2>&1 || need_apt+=(mesa-vulkan-drivers)
dpkg -s libvulkan1 >/dev/null 2>&1 || need_apt+=(libvulkan1)
dpkg -s xvfb >/dev/null 2>&1 || need_apt+=(xvfb)
dpkg -s xauth >/dev/null 2>&1 || need_apt+=(xauth)
command -v node >/dev/null 2>&1 || need_apt+=(nodejs)
command -v npm >/dev/null 2>&1 || need_apt+=(npm)
command -v python3 >/dev/null 2>&1 || need_apt+=(python3 python3-pip)
for pkg in libxkbcommon-x11-0 libx11-xcb1 libxcursor1 libxrandr2 libxi6 libgl1 libegl1; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "install-deps: apt-get install ${need_apt[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

# Blender's own glTF / BVH importers check that the exports (and their standing bind pose) import as written
# (its glTF importer needs Debian's python3-numpy, which --no-install-recommends leaves out)
if ! command -v blender >/dev/null 2>&1 || ! dpkg -s python3-numpy >/dev/null 2>&1; then
  echo "install-deps: apt-get install blender python3-numpy"
  export DEBIAN_FRONTEND=noninteractive
  [ ${#need_apt[@]} -gt 0 ] || apt-get update -qq
  apt-get install -y -qq --no-install-recommends blender python3-numpy >/dev/null
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "install-deps: cargo not found; install Rust 1.95+ (rustup) first" >&2
  exit 1
fi

# rustfmt and clippy for `cargo xtask lint` (part of `cargo xtask test`)
if ! cargo fmt --version >/dev/null 2>&1 || ! cargo clippy --version >/dev/null 2>&1; then
  if command -v rustup >/dev/null 2>&1; then
    echo "install-deps: rustup component add rustfmt clippy"
    rustup component add rustfmt clippy
  else
    echo "install-deps: cargo fmt / cargo clippy missing and no rustup to add them" >&2
    exit 1
  fi
fi

if ! python3 -c "import torch, numpy, safetensors, matplotlib, pytest" >/dev/null 2>&1; then
  echo "install-deps: pip install -r python/requirements.txt"
  python3 -m pip install -q -r python/requirements.txt
fi

if [ -f tests/gltf-validator/package.json ] && { [ ! -d tests/gltf-validator/node_modules/gltf-validator ] || [ ! -d tests/gltf-validator/node_modules/three ]; }; then
  echo "install-deps: npm install (Khronos glTF validator, three.js for the playback check)"
  (cd tests/gltf-validator && npm install --no-audit --no-fund --silent)
fi
echo "install-deps: done"

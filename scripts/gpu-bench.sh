#!/usr/bin/env bash
# GPU benchmark for a machine with a real accelerator (one command, no network needed once built):
#   scripts/gpu-bench.sh [OUT_DIR]
# Environment: MODI_BIN (a built binary), MODI_BENCH_BATCHES (default 1,4,...,4096), MODI_BENCH_ENCODE_BATCHES
# (default 1,16,256), MODI_BENCH_SECONDS (2), MODI_BENCH_ROUNDS (3).
# Builds `modi` in release mode unless MODI_BIN points at a built binary, prints the adapter wgpu picks
# (vulkaninfo / nvidia-smi when present), runs `modi bench` on the official-size network at B = 1 ... 4096 on the GPU
# backend through wgpu (Vulkan) beside the CPU backend and the official --conv3fast PyTorch path (CPU, when torch is
# installed), with the machine's bandwidth / FMA roofline, and writes OUT_DIR/gpu-bench.txt (default: $OUT or .).
# The GPU must be the adapter wgpu chooses: WGPU_ADAPTER_NAME / WGPU_BACKEND select another (wgpu's own variables).
set -euo pipefail
cd "$(dirname "$0")/.."
out_dir="${1:-${OUT:-.}}"
mkdir -p "$out_dir"
report="$out_dir/gpu-bench.txt"
batches="${MODI_BENCH_BATCHES:-1,4,16,64,256,1024,4096}"
seconds="${MODI_BENCH_SECONDS:-2}"
rounds="${MODI_BENCH_ROUNDS:-3}"
encode_batches="${MODI_BENCH_ENCODE_BATCHES:-1,16,256}"
bin="${MODI_BIN:-}"
if [ -z "$bin" ]; then
    cargo build --release -p modi-cli --bin modi
    bin=target/release/modi
fi
[ -x "$bin" ] || { echo "gpu-bench: $bin is not an executable modi binary" >&2; exit 2; }
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
    XDG_RUNTIME_DIR="$(mktemp -d)"
    chmod 700 "$XDG_RUNTIME_DIR"
    export XDG_RUNTIME_DIR
fi
backends="cpu,gpu"
if python3 -c "import torch" 2>/dev/null; then
    backends="cpu,gpu,torch-fast"
fi
tmp="$report.tmp-$$"
trap 'rm -f "$tmp"' EXIT
{
    echo "# modi GPU benchmark, $(date -u +%Y-%m-%dT%H:%M:%SZ), $(git rev-parse --short HEAD 2>/dev/null || echo 'no git')"
    command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
    command -v vulkaninfo >/dev/null && vulkaninfo --summary 2>/dev/null | grep -E "deviceName|driverName|apiVersion" || true
    echo "# modi bench --batches $batches --seconds $seconds --rounds $rounds --backends $backends --machine"
    "$bin" bench --batches "$batches" --seconds "$seconds" --rounds "$rounds" --backends "$backends" --machine
    echo "# encoder"
    "$bin" bench --encode --batches "$encode_batches" --seconds "$seconds" --rounds 1 --backends cpu,gpu
} 2>&1 | tee "$tmp"
# The GPU row must exist and be measured, or the run is not a GPU benchmark.
if ! grep -E "^gpu" "$tmp" | grep -vq unavailable; then
    echo "gpu-bench: no GPU row was measured (see the 'unavailable' line above)" >&2
    exit 1
fi
mv "$tmp" "$report"
trap - EXIT
echo "wrote $report"

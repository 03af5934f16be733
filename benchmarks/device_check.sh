#!/usr/bin/env bash
# The GPU check, ready for when an accelerator is lent: CUDA-marked tests, the metrics and generation-speed
# benchmarks on the GPU beside the CPU, and a few hundred training steps of each stage at the paper's sizes in
# bf16-mixed, printed as one table (benchmarks/device_check.py does the work). At most ~8 minutes on a GPU; on a
# CPU-only machine every GPU part prints a SKIP line and the rest runs in about a minute or two.
#
#   bash benchmarks/device_check.sh [--tiny] [--steps 300] [--out DIR]      (PYTHON=... to pick the interpreter)
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python}"
if ! "$PYTHON" -c "import fourd" 2>/dev/null; then
  echo "device_check: '$PYTHON' cannot import fourd; install the project first (pip install -e .)" >&2
  exit 2
fi
# 8 minutes for the whole check; the driver gives each part a share of it as its own timeout
exec timeout --signal=INT 480 "$PYTHON" benchmarks/device_check.py --budget 450 "$@"

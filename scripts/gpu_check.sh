#!/usr/bin/env bash
# The mapping benchmark on a machine with a CUDA GPU, as one run that prints every figure:
# device selection, then the `paper` preset, the `budget` default and `cpu_wide` on CUDA, on the
# generated room_plain and lighting_occluders scenes (80 mapping / 50 query frames).
#   bash scripts/gpu_check.sh [OUT]        (OUT defaults to runs/gpu_curve)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY="${PYTHON:-python3}"
OUT_DIR="${1:-runs/gpu_curve}"
"$PY" - <<'PY'
import torch
from acesel_ros.core.encoder import resolve_device
print("torch", torch.__version__, "cuda available:", torch.cuda.is_available(),
      torch.cuda.get_device_name(0) if torch.cuda.is_available() else "")
print("device auto ->", resolve_device("auto"))
PY
PYTHONUNBUFFERED=1 "$PY" -m acesel_lab.diagnostics.minutes_curve --device cuda --out "$OUT_DIR" \
    --method paper=paper --method budget=budget --method ace=cpu_wide \
    --scene room_plain:0 --scene lighting_occluders:0
